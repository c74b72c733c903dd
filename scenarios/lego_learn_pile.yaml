# The pile's training scans: the five LEGO structures of lego_learn.yaml, picked from above off
# a table as the pile episode picks them (grasp_selection: top-down) and scanned with the pile's
# crop (scenarios/lego_clutter.yaml's protocol: the 10 cm cube 3 cm out from the palm). What
# `kiip demo` and `kiip run --learn` collect (learning.pile_learning.learn); for a checkpoint
# that `kiip run scenarios/lego_clutter.yaml --model M` accepts (its crop must be the pile's):
#   kiip collect scenarios/lego_learn_pile.yaml --out pile_train
#   kiip train pile_train --network ol-e2e --out pile.pt
description: five LEGO structures, 8 top-down grasps each, the pile's crop
seed: 0
grasps_per_object: 8
grasp_selection: top-down
objects:
  - name: lego/tower
  - name: lego/pyramid
  - name: lego/ell
  - name: lego/cross
  - name: lego/bridge
protocol: {crop_center_G_m: [0.0, 0.0, 0.08]}
station: !Sim
  fidelity: kinematic
