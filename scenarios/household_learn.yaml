# The paper's household experiment (Table 1): five household objects, 8 grasps each for
# training. Test scans come from the same objects under other grasp seeds (seed: 1).
description: five household objects, 8 grasps each
seed: 0
grasps_per_object: 8
grasp_selection: spread     # training grasps spread over the grasp-axis families
objects:
  - name: household/mug
  - name: household/paper_cup
  - name: household/soda_can
  - name: household/small_bottle
  - name: household/juice_box
protocol: {}            # the paper's protocol (kiip_drake/protocol.py)
station: !Sim
  fidelity: kinematic
