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
# The finger pads: contacts must lie between PAD_LENGTH_M and PAD_END_MARGIN_M below the tips.
PAD_LENGTH_M = 0.030
PAD_END_MARGIN_M = 0.004


class GraspError(ObjectSpecError):
    """An object that the HSR gripper cannot hold."""


@dc.dataclass(frozen=True)
class Grasp:
    """``X_GO``: object pose in the gripper frame; ``width_m``: distance between the contact
    faces; ``hand_motor_rad``: hand_motor_joint angle that closes the pads on them."""

    X_GO: RigidTransform
    width_m: float
    hand_motor_rad: float


@dc.dataclass(frozen=True)
class AntipodalPair:
    """Two opposite contacts of an object, in O: ``axis`` (unit, from the ``q`` contact to the
    ``p`` contact), the object's ``width_m`` along it (its support planes, so nothing of the
    object sticks out past the pads), and the contact points."""

    axis: np.ndarray
    width_m: float
    p_contact: np.ndarray
    q_contact: np.ndarray
    support_plus_m: float   # max over the object of x . axis


def antipodal_pairs(obj: ObjectModel, rng: np.random.Generator, *, num_directions=300,
                    spacing_m=0.002, cone_half_angle_deg=12.0, contact_tol_m=0.0015,
                    max_lateral_offset_m=0.008) -> list[AntipodalPair]:
    """Antipodal contact pairs on the outer surface of ``obj`` (any compound of primitives).

    Candidate closing axes are the normals of random surface points. A candidate is kept when
    its point is extreme along its own normal (it touches the pad's plane), and the opposite
    support plane holds a surface point whose normal is within ``cone_half_angle_deg`` of the
    reverse axis (a friction-cone test) no further than ``max_lateral_offset_m`` from the first
    contact's line (both contacts under the pads).
    """
    P, N = obj.sample_surface_normals_O(spacing_m)
    picks = rng.choice(len(P), size=min(num_directions, len(P)), replace=False)
    D = N[picks]                              # (M, 3) candidate axes
    proj = P @ D.T                            # (N, M)
    s_plus, s_minus = proj.max(axis=0), (-proj).max(axis=0)
    cos_cone = math.cos(math.radians(cone_half_angle_deg))
    pairs = []
    for m, i in enumerate(picks):
        if proj[i, m] < s_plus[m] - contact_tol_m:
            continue
        d = D[m]
        opposite = (proj[:, m] <= -s_minus[m] + contact_tol_m) & (N @ d <= -cos_cone)
        if not opposite.any():
            continue
        Q = P[opposite]
        lateral = (Q - P[i]) - np.outer((Q - P[i]) @ d, d)
        dist = np.linalg.norm(lateral, axis=1)
        j = int(np.argmin(dist))
        if dist[j] > max_lateral_offset_m:
            continue
        pairs.append(AntipodalPair(d.copy(), float(s_plus[m] + s_minus[m]), P[i].copy(),
                                   Q[j].copy(), float(s_plus[m])))
    return pairs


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


# Grasp-axis families (``axis_families``): representatives closer than this are one family.
FAMILY_SEPARATION_DEG = 25.0
MAX_FAMILIES = 8


def axis_families(axes: np.ndarray, *, separation_deg: float = FAMILY_SEPARATION_DEG,
                  max_families: int = MAX_FAMILIES) -> np.ndarray:
    """Representative closing axes (F, 3) of the unit ``axes`` (M, 3), sign ignored, in
    farthest-point order: the first axis, then each time the axis whose angle to the nearest
    representative is largest, until that angle is below ``separation_deg``. A cylinder gives
    a diameter, its axis, the perpendicular diameter, ...; a box its three face normals."""
    axes = np.asarray(axes, float)
    reps = [0]
    near = np.abs(axes @ axes[0])                 # |cos| to the nearest representative
    cos_sep = math.cos(math.radians(separation_deg))
    while len(reps) < max_families:
        j = int(np.argmin(near))
        if near[j] >= cos_sep:
            break
        reps.append(j)
        near = np.maximum(near, np.abs(axes @ axes[j]))
    return axes[reps]


def sample_grasp(obj: ObjectModel, kinematics, rng: np.random.Generator,
                 max_width_m: float | None = None, max_tries: int = 50,
                 axis_family: int | None = None) -> Grasp:
    """Samples a grasp of ``obj`` for the HSR gripper (``kinematics``: robot.HsrKinematics).

    An antipodal pair whose width fits between the pads is put on y_G, the object is rolled
    about y_G at random, and inserted so that its near side is 3..33 mm from the palm with the
    contacts under the finger pads (pairs and rolls that cannot satisfy that are resampled).
    Raises GraspError naming the object and its widths when nothing fits the fingers.

    ``axis_family`` k (None: any pair): only pairs of the k-th (mod F) of the object's F
    grasp-axis families (``axis_families`` of its feasible pairs, found with a fixed seed so
    every grasp of the object agrees on them; a pair belongs to its nearest representative).
    Consecutive k then grasp the object by different axes -- how a learner spreads its few
    training grasps over an object instead of drawing them at random.
    """
    if max_width_m is None:
        max_width_m = max_grasp_width_m(kinematics)
    pairs = antipodal_pairs(obj, rng if axis_family is None else np.random.default_rng(0))
    feasible = [c for c in pairs if MIN_GRASP_WIDTH_M <= c.width_m <= max_width_m]
    if not feasible:
        widths = sorted({round(c.width_m, 3) for c in pairs})
        shown = ", ".join(f"{w:.3f}" for w in widths[:6]) or "none found"
        raise GraspError(f"object {obj.spec!r} does not fit the HSR gripper: its antipodal "
                         f"widths are {shown} m, the fingers hold widths in "
                         f"[{MIN_GRASP_WIDTH_M}, {max_width_m:.3f}] m")
    if axis_family is None:
        grasp = _place(obj, kinematics, rng, feasible, max_width_m, max_tries)
    else:
        axes = np.array([c.axis for c in feasible])
        reps = axis_families(axes)
        family = np.argmax(np.abs(axes @ reps.T), axis=1)
        grasp = None
        # A family whose pairs cannot be placed under the pads gives way to the next one.
        for f in (np.arange(len(reps)) + axis_family) % len(reps):
            grasp = _place(obj, kinematics, rng, [c for c, g in zip(feasible, family)
                                                   if g == f], max_width_m, max_tries)
            if grasp is not None:
                break
    if grasp is not None:
        return grasp
    raise GraspError(f"object {obj.spec!r}: no antipodal pair of width <= {max_width_m:.3f} m "
                     f"puts its contacts under the finger pads without the object touching "
                     f"the palm ({max_tries} tries)")


def _place(obj, kinematics, rng, candidates, max_width_m, max_tries):
    """A grasp on one of ``candidates`` (AntipodalPair) with a random roll and insertion, or
    None after ``max_tries`` draws that do not fit under the pads."""
    if not candidates:
        return None
    for _ in range(max_tries):
        c = candidates[rng.integers(len(candidates))]
        # Exact support planes (the pair was found on surface samples).
        s_plus = obj.support_extent(c.axis)
        width = s_plus + obj.support_extent(-c.axis)
        if width > max_width_m:
            continue
        hand_motor = kinematics.hand_motor_for_width(width)
        z_tip = fingertip_z_G(kinematics, hand_motor)
        # Orientation: the closing axis onto +y_G, then a random roll about y_G.
        R_align = _rotation_taking(c.axis, np.array([0.0, 1.0, 0.0]))
        R_GO = RotationMatrix.MakeYRotation(rng.uniform(0, 2 * math.pi)).matrix() @ R_align
        # Translation: support planes at y = +-width/2; contacts' midpoint at x ~ 0.
        mid_G = R_GO @ (0.5 * (c.p_contact + c.q_contact))
        t = np.array([-mid_G[0] + rng.uniform(-0.004, 0.004), 0.5 * width - s_plus, 0.0])
        below = obj.support_extent(R_GO.T @ np.array([0, 0, -1.0]))
        # Near side of the object: PALM..PALM+spread from the palm; contact under the pads.
        lo = max(PALM_CLEARANCE_M + below, z_tip - PAD_LENGTH_M - mid_G[2])
        hi = min(PALM_CLEARANCE_M + MAX_INSERTION_SPREAD_M + below,
                 z_tip - PAD_END_MARGIN_M - mid_G[2])
        if hi < lo:
            continue
        t[2] = rng.uniform(lo, hi)
        return Grasp(RigidTransform(RotationMatrix(R_GO), t), float(width), float(hand_motor))
    return None
