# The paper's LEGO experiment (Table 2), training side: five LEGO structures, 16 grasps each
# (80 scans); subsets of 1, 2, 4, 8, 16 grasps per structure are used for training.
description: five LEGO structures, 16 grasps each
seed: 0
grasps_per_object: 16
grasp_selection: spread     # training grasps spread over the grasp-axis families
objects:
  - name: lego/tower
  - name: lego/pyramid
  - name: lego/ell
  - name: lego/cross
  - name: lego/bridge
protocol: {}
station: !Sim
  fidelity: kinematic
