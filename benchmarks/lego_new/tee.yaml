# A LEGO structure not among the paper's five (benchmarks/lego_new/README.md).
name: lego_new/tee
color: [0.6, 0.2, 0.7, 1]
lego:
  - {size: [6, 2], at: [0, 4, 0]}
  - {size: [2, 6], at: [2, 0, 1]}
