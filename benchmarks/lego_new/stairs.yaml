# A LEGO structure not among the paper's five (benchmarks/lego_new/README.md).
name: lego_new/stairs
color: [0.85, 0.45, 0.1, 1]
lego:
  - {size: [6, 2], at: [0, 0, 0]}
  - {size: [4, 2], at: [2, 0, 1]}
  - {size: [2, 2], at: [4, 0, 2]}
