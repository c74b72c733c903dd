"""The pile's grasp settings and the hand's pad geometry, shared by the pile's grasp planner
(``pile.grasp``) and the training grasps that imitate it (``objects.grasp``'s top-down
grasps), so that neither imports the other."""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from kiip_drake.systems.joint_state import NUM_MEASURED

HAND = NUM_MEASURED - 1
PAD_HALF = np.array([0.02, 0.005, 0.016])   # distal pad box half extents (robot URDF), m


@dc.dataclass
class GraspConfig:
    """Grasp sampling settings (m, rad)."""

    slab_half_width_m: float = 0.012      # points within this of the closing line count
    open_clearance_m: float = 0.009       # each pad starts this far outside the object
    # Wider grasps would scoop several objects. 65 mm since session 29 (70 before): in the
    # kept pile reports of sessions 20-28, each pile's grasp counted once, grasps of 65-71 mm
    # lifted 6 of 12, and 2 of the 6 held two objects, binned as one (seeds 238 and 242), against
    # 15 of 17 at 60-65 mm (an ell lying flat is gripped across at up to 61 mm). No single
    # LEGO structure is wider than about 50 mm across the pads' slab but that ell.
    max_width_m: float = 0.065
    depth_below_top_m: float = 0.014      # pad centre below the segment's top
    tip_above_table_m: float = 0.008
    min_pad_overlap_m: float = 0.004
    min_width_m: float = 0.006
    pregrasp_m: float = 0.08              # approach distance along the approach axis
    lift_m: float = 0.12
    collision_margin_m: float = 0.001
    max_collision_points: int = 8
    max_hidden_points: int = 6             # gripper sample points in unseen space
    num_directions: int = 12
    max_feasible: int = 2                 # stop after this many reachable candidates
    max_ik_tries: int = 24                # ... or after this many reach checks


def pad_center_G(kin, hand_motor_rad: float) -> np.ndarray:
    """Midpoint of the two distal pads' box centres in G at ``hand_motor_rad``."""
    q = kin.q_measured.copy()
    q[HAND] = hand_motor_rad
    kin.set_measured(q)
    centres = [X.translation() for X, half in kin.gripper_boxes_G()
               if np.allclose(np.sort(half), np.sort(PAD_HALF), atol=1e-4)]
    return np.mean(centres, axis=0) * np.array([0.0, 0.0, 1.0])
