# stairs.yaml's shape built again from other bricks (the test side, as the paper's
# rebuilt structures).
name: lego_new/stairs@rebuilt
color: [0.85, 0.45, 0.1, 1]
lego:
  - {size: [4, 2], at: [0, 0, 0]}
  - {size: [2, 2], at: [4, 0, 0]}
  - {size: [2, 2], at: [2, 0, 1]}
  - {size: [2, 2], at: [4, 0, 1]}
  - {size: [1, 2], at: [4, 0, 2]}
  - {size: [1, 2], at: [5, 0, 2]}
