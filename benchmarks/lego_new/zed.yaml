# A LEGO structure not among the paper's five (benchmarks/lego_new/README.md).
name: lego_new/zed
color: [0.1, 0.7, 0.7, 1]
lego:
  - {size: [4, 2], at: [0, 0, 0]}
  - {size: [2, 4], at: [2, 0, 1]}
  - {size: [4, 2], at: [2, 2, 2]}
