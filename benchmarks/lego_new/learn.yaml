# scenarios/lego_learn.yaml's protocol on five LEGO structures that are not the paper's
# (`kiip reproduce lego --train-scenario benchmarks/lego_new/learn.yaml --test-scenario
# benchmarks/lego_new/test.yaml`): 16 grasps each, spread over the grasp-axis families.
description: five new LEGO structures, 16 grasps each
seed: 0
grasps_per_object: 16
grasp_selection: spread
objects:
  - {name: stairs.yaml, label: lego_new/stairs}
  - {name: tee.yaml, label: lego_new/tee}
  - {name: wall.yaml, label: lego_new/wall}
  - {name: zed.yaml, label: lego_new/zed}
  - {name: table.yaml, label: lego_new/table}
protocol: {}
station: !Sim
  fidelity: kinematic
