# The paper's LEGO evaluation set: the five structures rebuilt from new pieces, each picked up
# at a random grasp (as the robot takes the topmost object of a pile). Labels are the
# structures' (lego/tower@rebuilt is a lego/tower). The pile itself (dynamic fidelity) comes
# with the pick-observe-classify episode; here the grasps are sampled directly.
description: rebuilt LEGO structures at random grasps (the evaluation pile)
seed: 1
grasps_per_object: 20
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
  - name: lego/ell@rebuilt
  - name: lego/cross@rebuilt
  - name: lego/bridge@rebuilt
protocol: {}
station:
  fidelity: kinematic
