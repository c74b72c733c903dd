# A LEGO structure not among the paper's five (benchmarks/lego_new/README.md).
name: lego_new/table
color: [0.55, 0.35, 0.2, 1]
lego:
  - {size: [2, 2], at: [0, 0, 0]}
  - {size: [2, 2], at: [4, 0, 0]}
  - {size: [2, 2], at: [0, 4, 0]}
  - {size: [2, 2], at: [4, 4, 0]}
  - {size: [6, 6], at: [0, 0, 1]}
