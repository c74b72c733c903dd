# The paper's LEGO evaluation (Section 4.2): the five structures rebuilt from new pieces are
# dropped into a dense pile on a table; the robot grabs the topmost object, scans it with KIIP,
# classifies it and drops it into the bin of its class, until the table is clear
# (`kiip run scenarios/lego_clutter.yaml`, `kiip demo`). Labels are the structures' (a
# lego/tower@rebuilt is a lego/tower). The grasp section below is what `kiip collect` uses for
# sampled in-hand scans of the same objects (kinematic fidelity).
description: rebuilt LEGO structures in a pile (the evaluation pile)
seed: 1
grasps_per_object: 20
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
  - name: lego/ell@rebuilt
  - name: lego/cross@rebuilt
  - name: lego/bridge@rebuilt
# The crop: the paper's 10 cm cube, moved 3 cm further from the palm (z_G 0.03-0.13 m instead
# of 0-0.10). A pile pick holds an object from above at the fingertips (z_G 0.059-0.092 m), so
# the paper's cube cut off whatever hangs more than 8 mm past them -- most of a flat structure
# (issue "The pile, for real"); the palm side of the cube held nothing but finger. The
# classifier learns from scans with this protocol (learning.pile_learning.learn(protocol=)).
protocol: {crop_center_G_m: [0.0, 0.0, 0.08]}
station:
  fidelity: dynamic               # contact physics: the pile, grasps by friction
pile:                             # kiip_drake/pile/config.py (PileConfig)
  num_objects: 5                  # one of each
  table_center_m: [0.45, 0.06]    # the table top in the robot's base frame
  table_size_m: [0.46, 0.52]
  table_height_m: 0.40
  drop_center_m: [0.43, 0.06]     # the pile: drops within +-drop_spread_m of this
  drop_spread_m: 0.02
  bins:                           # open boxes on the table: classes left, discard right
    - {label: lego/tower, center_m: [0.26, 0.245], inner_size_m: [0.066, 0.10]}
    - {label: lego/pyramid, center_m: [0.335, 0.245], inner_size_m: [0.066, 0.10]}
    - {label: lego/ell, center_m: [0.41, 0.245], inner_size_m: [0.066, 0.10]}
    - {label: lego/cross, center_m: [0.485, 0.245], inner_size_m: [0.066, 0.10]}
    - {label: lego/bridge, center_m: [0.56, 0.245], inner_size_m: [0.066, 0.10]}
    - {label: discard, center_m: [0.335, -0.115], inner_size_m: [0.15, 0.11]}   # room for 5
  min_confidence: 0.5
  max_attempts_per_object: 3
  max_rescans: 1
  # A scan stops once the classifier is sure: from the 10th view (counted from the first that
  # saw the object) at confidence >= 0.95, the same class as after the view before
  # (task.decisions.scan_can_stop). Off from session 19 to 27: paired at 548a88c over seeds
  # 0-9, 72, 78 it put 49/60 in their own bin against 55/60 with full scans (ells stopped at
  # view 10 as towers at 1.00; benchmarks/results/pile_stop_548a88c.txt). With the classifier
  # trained on the shipped bank of pile scans (session 24), session 28 measured it again, paired
  # over 26 seeds (0-9 against 6f4d2b9, and new piles 240-255; benchmarks/results/
  # pile_stop_bd29c97.txt, pile_unseen_stop_bd29c97.txt, pile_unseen250_stop_bd29c97.txt and
  # their full-scan pairs): 127/130 in their own bin against 124/130, 130/130 in a bin against
  # 125/130, grasps 140/161 against 143/159, 57.5 s of robot time per object against 68.6;
  # 121 of 140 scans stopped, at 10.6 views on average. stop_scan_min_views: 0 takes all 20.
  stop_scan_min_views: 10
  stop_scan_confidence: 0.95
