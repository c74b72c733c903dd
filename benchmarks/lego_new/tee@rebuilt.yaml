# tee.yaml's shape built again from other bricks (the test side, as the paper's
# rebuilt structures).
name: lego_new/tee@rebuilt
color: [0.6, 0.2, 0.7, 1]
lego:
  - {size: [2, 2], at: [0, 4, 0]}
  - {size: [4, 2], at: [2, 4, 0]}
  - {size: [2, 3], at: [2, 0, 1]}
  - {size: [2, 3], at: [2, 3, 1]}
