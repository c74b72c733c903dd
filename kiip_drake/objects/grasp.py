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
from kiip_drake.pile.grasp_config import PAD_HALF, GraspConfig, pad_center_G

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
    """The widest pad-to-pad opening the gripper reaches, m: bisection on whether
    ``hand_motor_for_width`` accepts the width (it does within ``pad_gap_range``; asking the
    range once is the same test without solving for the angle 30 times)."""
    w_min, w_max = kinematics.pad_gap_range()
    lo, hi = MIN_GRASP_WIDTH_M, upper_m
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if w_min <= mid <= w_max:
            lo = mid
        else:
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


# --- top-down grasps of an object resting on a table (how a pile pick holds it) ------------

def center_of_mass_O(obj: ObjectModel) -> np.ndarray:
    """The volume-weighted centre of the parts' centres (uniform density; overlaps counted
    twice, which the catalogue's compounds barely have), in O."""
    vols = np.array([p.volume_m3() for p in obj.parts])
    centres = np.array([p.X_OP.translation() for p in obj.parts])
    return vols @ centres / vols.sum()


def _cross2(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _hull_2d(p: np.ndarray) -> np.ndarray:
    """Convex hull (H, 2) of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = np.unique(np.round(p, 6), axis=0)
    if len(pts) < 3:
        return pts

    def half(seq):
        out = []
        for q in seq:
            while len(out) >= 2 and _cross2(out[-1] - out[-2], q - out[-2]) <= 0:
                out.pop()
            out.append(q)
        return out[:-1]
    return np.array(half(pts) + half(pts[::-1]))


def _inside_margin(hull: np.ndarray, q: np.ndarray) -> float:
    """Signed distance of q inside the counter-clockwise polygon ``hull`` (negative outside)."""
    if len(hull) < 3:
        return -np.inf
    e = np.roll(hull, -1, axis=0) - hull
    n = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
    return float(np.min(np.sum((q - hull) * n, axis=1)))


def resting_poses(obj: ObjectModel, *, min_margin_m: float = 0.002, spacing_m: float = 0.002,
                  plane_tol_m: float = 0.0005, merge_deg: float = 5.0,
                  height_scale_m: float = 0.005):
    """The object's stable resting poses on a flat table: [(down_O (3,) unit, weight)], the
    down direction in O of each pose and its share of the poses, largest first.

    The candidates are the facets of the convex hull of the object's surface points (open3d's
    qhull): a facet is a resting face when the centre of mass projects at least
    ``min_margin_m`` inside it; facets within ``merge_deg`` are one face. A face's weight is
    its support area times exp(-(centre-of-mass height - the lowest one) / ``height_scale_m``)
    -- a stand-in for how often a dropped object ends on it: a flat LEGO cross lies flat, a
    tower on its side. (Of 15 structures picked in three lego_clutter episodes, 13 lay within
    11 deg of a face weighted >= 0.1; two leant on others, on faces weighted 0.01-0.02.)"""
    import open3d as o3d

    P = obj.sample_surface_O(spacing_m)
    com = center_of_mass_O(obj)
    hull, _ = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)).compute_convex_hull()
    V = np.asarray(hull.vertices)
    T = np.asarray(hull.triangles)
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    # Outward: away from the hull's interior (its vertex mean).
    n *= np.where(np.sum(n * (V[T[:, 0]] - V.mean(axis=0)), axis=1) < 0, -1.0, 1.0)[:, None]
    poses = []
    done = np.zeros(len(T), bool)
    for t in range(len(T)):
        if done[t]:
            continue
        d = n[t]
        h = V @ d
        same = (n @ d > math.cos(math.radians(1.0))) & (np.abs(V[T[:, 0]] @ d - h.max())
                                                       < plane_tol_m)
        done |= same
        contact = V[h >= h.max() - plane_tol_m]
        u = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        poly = _hull_2d(np.stack([contact @ u, contact @ v], 1))
        if _inside_margin(poly, np.array([com @ u, com @ v])) < min_margin_m:
            continue
        x, y = poly[:, 0], poly[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        height = float(h.max() - com @ d)           # centre of mass above the table
        for p in poses:                             # LEGO play: faces a fraction of a degree
            if p[0] @ d > math.cos(math.radians(merge_deg)):   # apart are one face
                p[1] += area
                p[2] = min(p[2], height)
                break
        else:
            poses.append([d.copy(), area, height])
    if not poses:
        raise GraspError(f"object {obj.spec!r} has no stable resting pose")
    low = min(p[2] for p in poses)
    w = np.array([a * math.exp(-(hgt - low) / height_scale_m) for _, a, hgt in poses])
    order = np.argsort(-w)
    return [(poses[i][0] / np.linalg.norm(poses[i][0]), float(w[i] / w.sum())) for i in order]


@dc.dataclass(frozen=True)
class TopDownSettings:
    """How a pile pick holds an object (defaults: kiip_drake.pile.grasp.GraspConfig's): the
    pads close along a horizontal axis across the object's top, their centre
    ``depth_below_top_m`` below its top but the fingertips ``tip_above_table_m`` above the
    table and at least ``min_pad_overlap_m`` of pad on the object; the width is read in a
    slab of ``slab_half_width_m`` about the closing line. ``max_tilt_deg``: random tilt of
    the approach off vertical (the IK's sideways tilt, the object settling in the fingers, or
    resting on another object)."""

    depth_below_top_m: float = 0.014
    tip_above_table_m: float = 0.008
    min_pad_overlap_m: float = 0.004
    slab_half_width_m: float = 0.012
    max_width_m: float = 0.07
    open_clearance_m: float = 0.009
    max_tilt_deg: float = 8.0
    # resting_poses' height_scale_m: how strongly low resting poses are preferred.
    pose_height_scale_m: float = 0.005

    @classmethod
    def from_pile(cls) -> "TopDownSettings":
        c = GraspConfig()
        return cls(**{f.name: getattr(c, f.name) for f in dc.fields(cls)
                      if hasattr(c, f.name)})


def sample_top_down_grasp(obj: ObjectModel, kinematics, rng: np.random.Generator, *,
                          settings: TopDownSettings | None = None,
                          max_tries: int = 200) -> Grasp:
    """A grasp as a pick from a table makes it (kiip_drake/pile/grasp.py): the object rests in
    one of its ``resting_poses`` (drawn by weight), at a random yaw; the pads close along a
    random horizontal axis through the top face's centroid or a point spread over the top face
    (an arm of a cross or an L), as deep as the table allows; then a small random tilt.
    Such grasps hold a flat object at the fingertips, at the far end of the KIIP crop -- other
    scans than ``sample_grasp``'s, which put the object 3..33 mm from the palm."""
    s = settings or TopDownSettings.from_pile()
    max_w = max_grasp_width_m(kinematics)
    poses = resting_poses(obj, height_scale_m=s.pose_height_scale_m)
    P_O, N_O = obj.sample_surface_normals_O(0.002)
    for _ in range(max_tries):
        k = rng.choice(len(poses), p=[w for _, w in poses])
        down = poses[k][0]
        R_WO = _rotation_taking(down, np.array([0.0, 0.0, -1.0]))
        R_WO = RotationMatrix.MakeZRotation(rng.uniform(0, 2 * math.pi)).matrix() @ R_WO
        P = P_O @ R_WO.T
        N = N_O @ R_WO.T
        P = P - [0.0, 0.0, P[:, 2].min()]          # resting on the table, z = 0
        z_top_all = P[:, 2].max()
        top = P[P[:, 2] > z_top_all - 0.012, :2]
        c0 = top.mean(axis=0)
        centres = [c0]
        for _ in range(4):
            dmin = np.min([np.linalg.norm(top - c, axis=1) for c in centres], axis=0)
            j = int(np.argmax(dmin))
            if dmin[j] < 0.012:
                break
            centres.append(top[j] + 0.004 * (c0 - top[j]) / max(np.linalg.norm(c0 - top[j]),
                                                                  1e-9))
        base = centres[rng.integers(len(centres))]
        t = rng.uniform(0, math.pi)
        c = np.array([math.cos(t), math.sin(t), 0.0])
        b = np.array([-c[1], c[0], 0.0])
        rel = P[:, :2] - base
        in_slab = np.abs(rel @ b[:2]) <= s.slab_half_width_m
        if in_slab.sum() < 10:
            continue
        sv = rel[in_slab] @ c[:2]
        s_lo, s_hi = np.percentile(sv, 0.5), np.percentile(sv, 99.5)
        width = float(s_hi - s_lo)
        if width < MIN_GRASP_WIDTH_M or width > s.max_width_m or \
                width + 0.002 + 2 * s.open_clearance_m > max_w:
            continue
        # Antipodal: the faces at the two ends of the slab face along +-c.
        ends = in_slab.copy()
        ends[in_slab] = (sv < s_lo + 0.003) | (sv > s_hi - 0.003)
        side = N[ends][np.abs(N[ends][:, 2]) < 0.5]
        if len(side) < 5 or np.mean(np.abs(side @ c)) < 0.7:
            continue
        centre = base + c[:2] * 0.5 * (s_lo + s_hi)
        z_top = float(np.percentile(P[in_slab, 2], 98))
        z = max(z_top - s.depth_below_top_m, s.tip_above_table_m + PAD_HALF[2])
        if z > z_top + PAD_HALF[2] - s.min_pad_overlap_m:
            continue                                # too flat to hold
        hand_motor = kinematics.hand_motor_for_width(width)
        point_G = pad_center_G(kinematics, hand_motor)
        # G: z_G down (the approach), y_G along the closing axis (either way round).
        y = c * (1.0 if rng.random() < 0.5 else -1.0)
        zg = np.array([0.0, 0.0, -1.0])
        R_WG = np.column_stack([np.cross(y, zg), y, zg])
        tilt = _axis_angle_matrix(rng.normal(size=3), math.radians(
            rng.uniform(0, s.max_tilt_deg)))
        R_WG = tilt @ R_WG
        p_W = np.array([centre[0], centre[1], z])
        R_GO = R_WG.T @ R_WO
        # p_G = R_GW (p_W - p_W(pad)) + point_G; the object's origin in W is -shift.
        o_W = -np.array([0.0, 0.0, (P_O @ R_WO.T)[:, 2].min()])
        t_GO = R_WG.T @ (o_W - p_W) + point_G
        return Grasp(RigidTransform(RotationMatrix(R_GO), t_GO), width, float(hand_motor))
    raise GraspError(f"object {obj.spec!r}: no top-down grasp from a resting pose fits the "
                     f"HSR gripper ({max_tries} tries)")


def _axis_angle_matrix(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
