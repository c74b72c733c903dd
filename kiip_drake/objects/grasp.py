"""Seeded antipodal grasp sampling: where the object sits in the gripper frame G.

The HSR closes its fingers along +-y_G and approaches along +z_G (hand_palm_link). A grasp puts an
antipodal axis of the object (two parallel contact faces, or a diameter) on y_G, turns the object
by a random roll about that closing axis, and inserts it to a random depth between the palm and
the fingertips. This is the train/test variation the paper gets by letting the robot pick objects
up where they lie.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from kiip_drake.objects.spec import ObjectModel, ObjectSpecError

# Keep this far from the palm face (z_G = 0) and use at least this much of the pads, m.
PALM_CLEARANCE_M = 0.003
MIN_PAD_CONTACT_M = 0.008
# Objects narrower than this slip between the closed pads.
MIN_GRASP_WIDTH_M = 0.006
# Spread of the random insertion depth, m.
MAX_INSERTION_SPREAD_M = 0.03


class GraspError(ObjectSpecError):
    """An object that the HSR gripper cannot hold."""


@dc.dataclass(frozen=True)
class Grasp:
    """``X_GO``: object pose in the gripper frame; ``width_m``: distance between the contact
    faces; ``hand_motor_rad``: hand_motor_joint angle that closes the pads on them."""

    X_GO: RigidTransform
    width_m: float
    hand_motor_rad: float


def antipodal_axes(obj: ObjectModel, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """Candidate closing axes (unit vectors in O) with their widths, m.

    Primitives have exact antipodal pairs: box face pairs, a cylinder's diameters (a random one
    of them) and its two caps, a sphere's diameters. Single-part objects only for now.
    """
    if len(obj.parts) != 1:
        raise GraspError(f"object {obj.spec!r}: antipodal grasps are implemented for single "
                         f"primitives only, this one has {len(obj.parts)} parts")
    part = obj.parts[0]
    R = part.X_OP.rotation().matrix()
    if part.shape == "box":
        return [(R[:, i], part.dims[i]) for i in range(3)]
    if part.shape == "cylinder":
        r, h = part.dims
        phi = rng.uniform(0, 2 * math.pi)
        radial = R @ np.array([math.cos(phi), math.sin(phi), 0.0])
        return [(radial, 2 * r), (R[:, 2], h)]
    v = rng.normal(size=3)
    return [(v / np.linalg.norm(v), 2 * part.dims[0])]


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation matrix R with R a = b for unit vectors a, b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:  # opposite: turn by pi about any axis perpendicular to a.
        perp = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return 2 * np.outer(perp, perp) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def fingertip_z_G(kinematics, hand_motor_rad: float) -> float:
    """Height of the fingertips above the palm (z_G of hand_l_finger_tip_frame), m."""
    q = np.zeros(8)
    q[7] = hand_motor_rad
    kinematics.set_measured(q)
    return float(kinematics.X_AB("hand_palm_link", "hand_l_finger_tip_frame").translation()[2])


def max_grasp_width_m(kinematics, upper_m: float = 0.2) -> float:
    """The widest pad-to-pad opening the gripper reaches, m (bisection on
    ``hand_motor_for_width``, which raises beyond the reachable range)."""
    lo, hi = MIN_GRASP_WIDTH_M, upper_m
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        try:
            kinematics.hand_motor_for_width(mid)
            lo = mid
        except ValueError:
            hi = mid
    return lo


def sample_grasp(obj: ObjectModel, kinematics, rng: np.random.Generator,
                 max_width_m: float | None = None) -> Grasp:
    """Samples a grasp of ``obj`` for the HSR gripper (``kinematics``: robot.HsrKinematics).

    Raises GraspError naming the object and the widths when no antipodal axis fits between the
    fingers.
    """
    if max_width_m is None:
        max_width_m = max_grasp_width_m(kinematics)
    axes = antipodal_axes(obj, rng)
    feasible = [(a, w) for a, w in axes if MIN_GRASP_WIDTH_M <= w <= max_width_m]
    if not feasible:
        widths = ", ".join(f"{w:.3f}" for _, w in axes)
        raise GraspError(f"object {obj.spec!r} does not fit the HSR gripper: its antipodal "
                         f"widths are {widths} m, the fingers hold widths in "
                         f"[{MIN_GRASP_WIDTH_M}, {max_width_m:.3f}] m")
    axis_O, width = feasible[rng.integers(len(feasible))]
    hand_motor = kinematics.hand_motor_for_width(width)
    # Orientation: closing axis onto y_G, then a random roll about y_G.
    R_align = _rotation_taking(axis_O / np.linalg.norm(axis_O), np.array([0.0, 1.0, 0.0]))
    roll = rng.uniform(0, 2 * math.pi)
    R_GO = RotationMatrix.MakeYRotation(roll).matrix() @ R_align
    # Extents of the object along -z_G (towards the palm) and +z_G (past the fingertips).
    R_OG = R_GO.T
    below = obj.support_extent(R_OG @ np.array([0, 0, -1.0]))
    # Insertion depth: the object's near face between the palm clearance and either 3 cm
    # deeper or the last MIN_PAD_CONTACT_M of the pads, whichever is shallower.
    z_tip = fingertip_z_G(kinematics, hand_motor)
    near_lo = PALM_CLEARANCE_M
    near_hi = max(near_lo, min(z_tip - MIN_PAD_CONTACT_M, PALM_CLEARANCE_M + MAX_INSERTION_SPREAD_M))
    z_c = rng.uniform(near_lo, near_hi) + below
    x_c = rng.uniform(-0.004, 0.004)
    return Grasp(RigidTransform(RotationMatrix(R_GO), [x_c, 0.0, z_c]), float(width),
                 float(hand_motor))
