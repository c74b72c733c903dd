# zed.yaml's shape built again from other bricks (the test side, as the paper's
# rebuilt structures).
name: lego_new/zed@rebuilt
color: [0.1, 0.7, 0.7, 1]
lego:
  - {size: [4, 1], at: [0, 0, 0]}
  - {size: [4, 1], at: [0, 1, 0]}
  - {size: [1, 4], at: [2, 0, 1]}
  - {size: [1, 4], at: [3, 0, 1]}
  - {size: [4, 1], at: [2, 2, 2]}
  - {size: [4, 1], at: [2, 3, 2]}
