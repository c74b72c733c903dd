# wall.yaml's shape built again from other bricks (the test side, as the paper's
# rebuilt structures).
name: lego_new/wall@rebuilt
color: [0.5, 0.5, 0.5, 1]
lego:
  - {size: [2, 1], at: [0, 0, 0]}
  - {size: [4, 1], at: [2, 0, 0]}
  - {size: [4, 1], at: [0, 0, 1]}
  - {size: [2, 1], at: [4, 0, 1]}
  - {size: [3, 1], at: [0, 0, 2]}
  - {size: [3, 1], at: [3, 0, 2]}
