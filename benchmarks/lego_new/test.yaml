# scenarios/lego_test.yaml's protocol on learn.yaml's structures rebuilt from other bricks:
# 20 random grasps each, labelled as the structure they rebuild.
description: five new LEGO structures rebuilt, 20 test grasps each
seed: 1000
grasps_per_object: 20
objects:
  - {name: stairs@rebuilt.yaml, label: lego_new/stairs}
  - {name: tee@rebuilt.yaml, label: lego_new/tee}
  - {name: wall@rebuilt.yaml, label: lego_new/wall}
  - {name: zed@rebuilt.yaml, label: lego_new/zed}
  - {name: table@rebuilt.yaml, label: lego_new/table}
protocol: {}
station: !Sim
  fidelity: kinematic
