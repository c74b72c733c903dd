# Test side of the LEGO experiment (the paper's evaluation): the five structures rebuilt from
# new pieces, each at 20 random grasps. Labels are the structures' (lego/tower@rebuilt is a
# lego/tower).
description: rebuilt LEGO structures, 20 test grasps each
seed: 1000
grasps_per_object: 20
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
  - name: lego/ell@rebuilt
  - name: lego/cross@rebuilt
  - name: lego/bridge@rebuilt
protocol: {}
station: !Sim
  fidelity: kinematic
