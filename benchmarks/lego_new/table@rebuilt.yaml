# table.yaml's shape built again from other bricks (the test side, as the paper's
# rebuilt structures).
name: lego_new/table@rebuilt
color: [0.55, 0.35, 0.2, 1]
lego:
  - {size: [1, 2], at: [0, 0, 0]}
  - {size: [1, 2], at: [1, 0, 0]}
  - {size: [1, 2], at: [4, 0, 0]}
  - {size: [1, 2], at: [5, 0, 0]}
  - {size: [2, 1], at: [0, 4, 0]}
  - {size: [2, 1], at: [0, 5, 0]}
  - {size: [2, 1], at: [4, 4, 0]}
  - {size: [2, 1], at: [4, 5, 0]}
  - {size: [6, 3], at: [0, 0, 1]}
  - {size: [6, 3], at: [0, 3, 1]}
