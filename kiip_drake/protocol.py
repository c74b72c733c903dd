# Note: no `from __future__ import annotations` here: Drake's yaml_dump_typed needs real types.
"""The KIIP scanning protocol (Venkataraman, Griffin, Corso) as one typed config.

Defaults are the paper's: 13 wrist-roll positions at pitch 0, then roll 0 with pitch 20, 40,
60 deg, then roll 180 deg with pitch 0, 20, 40, 60 deg (20 poses); 10 depth frames per pose
combined by a per-pixel median; a 10 cm crop cube extending from the gripper; a 30^3 grid; voxels
with fewer than 4 points are empty.

One deliberate departure: the paper spreads the 13 rolls "linearly across +-180 deg", but the
HSR's wrist_roll_joint spans -1.92..3.67 rad (-110..210 deg), so by default the rolls are spread
over the joint's whole range (``roll_range_rad``). Pitch is an offset added to wrist_flex_joint's
scan-pose value.
"""


import dataclasses as dc
import hashlib
import math

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from kiip_drake.config import load_typed

# HSR wrist_roll_joint limits (hsrb4s), rad.
WRIST_ROLL_LIMITS_RAD = (-1.92, 3.67)


@dc.dataclass
class KiipProtocol:
    """Everything that defines a KIIP scan. Units are in the field names."""

    # --- wrist poses ---
    roll_count: int = 13
    # The wrist_roll_joint values spanned by the roll sweep (inclusive), rad.
    roll_range_rad: list[float] = dc.field(
        default_factory=lambda: list(WRIST_ROLL_LIMITS_RAD))
    # The poses after the roll sweep, each [roll_deg, pitch_deg] (pitch = wrist_flex offset).
    pitch_poses_deg: list[list[float]] = dc.field(default_factory=lambda: [
        [0.0, 20.0], [0.0, 40.0], [0.0, 60.0],
        [180.0, 0.0], [180.0, 20.0], [180.0, 40.0], [180.0, 60.0]])
    # Arm joints of the scan pose (pitch 0, roll is set by each pose):
    # arm_lift_joint (m), arm_flex_joint, arm_roll_joint, wrist_flex_joint (rad).
    # The default holds the forearm level and the hand pointing to the robot's right, so the
    # roll axis (z_G) is nearly perpendicular to the camera ray and the crop centre is ~0.6 m
    # from the camera (its minimum range is 0.5 m); pitch then turns z_G towards the camera.
    scan_arm_lift_m: float = 0.2
    scan_arm_flex_rad: float = -1.57
    scan_arm_roll_rad: float = -1.57
    scan_wrist_flex_rad: float = -1.57

    # --- motion / settling ---
    settle_position_tol_rad: float = 0.005
    settle_velocity_tol_rad_s: float = 0.01
    settle_time_s: float = 0.1
    pose_timeout_s: float = 10.0
    # Frames whose measured joint speed exceeds this are rejected as taken during motion.
    max_capture_speed_rad_s: float = 0.02
    # A depth frame and the joint state used with it may differ in stamp by at most this.
    max_stamp_skew_s: float = 0.02

    # --- depth filtering ---
    frames_per_pose: int = 10
    # A pixel of the median image needs at least this many valid samples (of frames_per_pose).
    min_valid_samples: int = 5

    # --- crop and grid (gripper frame G = hand_palm_link) ---
    crop_edge_m: float = 0.10
    # Centre of the crop cube in G: "extending directly from the gripper" along +z_G.
    crop_center_G_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.05])
    grid_size: int = 30
    occupancy_min_points: int = 4
    # Points within this distance of the gripper's own collision boxes are removed.
    gripper_margin_m: float = 0.004
    # A view with fewer points than this in the crop is empty (a real view of even the smallest
    # LEGO structure has hundreds; sensor noise at the finger edges leaves a handful). A view can
    # legitimately come out empty (a thin sliver of the object behind a finger, lost to depth
    # dropouts); more empty views than max_empty_views make the scan a fault (the object is
    # missing: never grasped, dropped, or out of sight), and so do all views empty.
    min_view_points: int = 30
    max_empty_views: int = 2

    @property
    def voxel_size_m(self) -> float:
        return self.crop_edge_m / self.grid_size

    @property
    def grid_origin_G(self) -> np.ndarray:
        """The corner of voxel (0, 0, 0) in G, m."""
        return np.asarray(self.crop_center_G_m, float) - 0.5 * self.crop_edge_m

    @property
    def crop_min_G(self) -> np.ndarray:
        return self.grid_origin_G

    @property
    def crop_max_G(self) -> np.ndarray:
        return self.grid_origin_G + self.crop_edge_m

    @property
    def num_poses(self) -> int:
        return self.roll_count + len(self.pitch_poses_deg)

    def wrist_poses(self) -> np.ndarray:
        """(num_poses, 2) array of [wrist_roll_joint (rad), wrist_flex offset (rad)]."""
        lo, hi = self.roll_range_rad
        rolls = np.linspace(lo, hi, self.roll_count) if self.roll_count > 1 else np.array([lo])
        poses = [(r, 0.0) for r in rolls]
        poses += [(math.radians(r), math.radians(p)) for r, p in self.pitch_poses_deg]
        return np.array(poses, dtype=float)

    def body_targets(self, head_pan_rad=0.0, head_tilt_rad=0.0) -> np.ndarray:
        """(num_poses, 7) commanded BODY_JOINTS positions, one row per wrist pose. The head
        angles are scalars or one per pose."""
        poses = self.wrist_poses()
        n = len(poses)
        rows = np.zeros((n, 7))
        rows[:, :4] = [self.scan_arm_lift_m, self.scan_arm_flex_rad, self.scan_arm_roll_rad,
                       self.scan_wrist_flex_rad]
        rows[:, 3] += poses[:, 1]
        rows[:, 4] = poses[:, 0]
        rows[:, 5] = np.broadcast_to(head_pan_rad, n)
        rows[:, 6] = np.broadcast_to(head_tilt_rad, n)
        return rows

    def digest(self) -> str:
        """A short hash of the protocol, for dataset manifests."""
        return hashlib.sha256(yaml_dump_typed(self).encode()).hexdigest()[:16]

    def validate(self) -> None:
        """Raises ValueError naming the field, its value and what is expected."""
        def need(ok, field, expected):
            if not ok:
                raise ValueError(f"protocol field '{field}' = {getattr(self, field)!r}: "
                                 f"expected {expected}")
        need(self.roll_count >= 1, "roll_count", "an integer >= 1")
        need(len(self.roll_range_rad) == 2
             and all(math.isfinite(v) for v in self.roll_range_rad)
             and self.roll_range_rad[0] <= self.roll_range_rad[1], "roll_range_rad",
             "[lower, upper] in radians with lower <= upper")
        lo, hi = WRIST_ROLL_LIMITS_RAD
        need(lo - 1e-9 <= self.roll_range_rad[0] and self.roll_range_rad[1] <= hi + 1e-9,
             "roll_range_rad", f"within wrist_roll_joint's limits [{lo}, {hi}] rad "
             "(values in degrees?)")
        for pose in self.pitch_poses_deg:
            need(len(pose) == 2 and all(math.isfinite(v) for v in pose), "pitch_poses_deg",
                 "a list of [roll_deg, pitch_deg] pairs")
            need(abs(pose[1]) <= 110 and abs(pose[0]) <= 360, "pitch_poses_deg",
                 "roll within +-360 deg and pitch within +-110 deg (values in degrees)")
        need(self.frames_per_pose >= 1, "frames_per_pose", "an integer >= 1")
        need(1 <= self.min_valid_samples <= self.frames_per_pose, "min_valid_samples",
             f"an integer in [1, frames_per_pose={self.frames_per_pose}]")
        need(0.01 <= self.crop_edge_m <= 0.5, "crop_edge_m",
             "an edge length in metres in [0.01, 0.5] (a value in cm or mm?)")
        need(len(self.crop_center_G_m) == 3
             and all(abs(v) <= 0.5 for v in self.crop_center_G_m), "crop_center_G_m",
             "[x, y, z] in metres, each within +-0.5 m")
        need(2 <= self.grid_size <= 256, "grid_size", "an integer in [2, 256]")
        need(self.occupancy_min_points >= 1, "occupancy_min_points", "an integer >= 1")
        need(self.min_view_points >= 1, "min_view_points", "an integer >= 1")
        need(self.max_empty_views >= 0, "max_empty_views", "an integer >= 0")
        need(0.0 <= self.gripper_margin_m <= 0.02, "gripper_margin_m",
             "a distance in metres in [0, 0.02]")
        need(0.0 < self.scan_arm_lift_m <= 0.69 or self.scan_arm_lift_m == 0.0,
             "scan_arm_lift_m", "arm_lift_joint in metres within [0, 0.69]")
        for name in ("settle_position_tol_rad", "settle_velocity_tol_rad_s",
                     "max_capture_speed_rad_s", "max_stamp_skew_s"):
            need(0.0 < getattr(self, name) < 1.0, name, "a positive tolerance below 1")
        need(0.0 <= self.settle_time_s <= 10.0, "settle_time_s", "seconds in [0, 10]")
        need(0.0 < self.pose_timeout_s <= 600.0, "pose_timeout_s", "seconds in (0, 600]")


def load_protocol(path) -> KiipProtocol:
    """Loads a protocol YAML file (keys merge into the paper's defaults)."""
    return load_typed(KiipProtocol, path=path)
