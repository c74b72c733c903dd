# Test side of the household experiment: the same five objects picked up at 20 new random grasps
# each (a different seed from household_learn.yaml, so no grasp repeats).
description: five household objects, 20 test grasps each
seed: 1000
grasps_per_object: 20
objects:
  - name: household/mug
  - name: household/paper_cup
  - name: household/soda_can
  - name: household/small_bottle
  - name: household/juice_box
protocol: {}
station: !Sim
  fidelity: kinematic
