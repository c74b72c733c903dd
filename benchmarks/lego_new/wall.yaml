# A LEGO structure not among the paper's five (benchmarks/lego_new/README.md).
name: lego_new/wall
color: [0.5, 0.5, 0.5, 1]
lego:
  - {size: [6, 1], at: [0, 0, 0]}
  - {size: [6, 1], at: [0, 0, 1]}
  - {size: [6, 1], at: [0, 0, 2]}
