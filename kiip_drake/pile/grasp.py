"""Grasp candidates on the topmost object from the scene cloud: antipodal closing axes from the
segment's normals and footprint, checked for collision against the scene cloud and for reach
by IK.

A candidate closes the HSR's fingers along a horizontal axis c across the segment, from above
(approach -z_W, tilted as far as the IK needs: the HSR's wrist moves in the plane y_B = 0.078 m
only). Along c the object's width is read from the segment's points in the slab the pads sweep;
the pads' centre goes 12 mm below the segment's top but keeps the fingertips above the table.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from kiip_drake.motion import HAND, HsrIk
from kiip_drake.objects.grasp import max_grasp_width_m
from kiip_drake.pile.grasp_config import PAD_HALF, GraspConfig, pad_center_G
from kiip_drake.pile.perception import SceneView, Segment

@dc.dataclass
class GraspCandidate:
    """A grasp: pad centre ``p_W``, closing axis ``closing_W`` (horizontal), ``width_m`` of the
    object along it, hand angles to approach (``hand_open_rad``) and to squeeze
    (``hand_close_rad``), the expected hand angle on the object (``hand_expected_rad``),
    its score, and (after the reach check) joint solutions for pre-grasp, grasp and lift."""

    p_W: np.ndarray
    closing_W: np.ndarray
    width_m: float
    hand_open_rad: float
    hand_close_rad: float
    hand_expected_rad: float
    score: float
    point_G: np.ndarray = None
    q_pregrasp: np.ndarray = None
    q_grasp: np.ndarray = None
    q_lift: np.ndarray = None
    tilt_rad: float = 0.0

    def describe(self) -> str:
        ang = math.degrees(math.atan2(self.closing_W[1], self.closing_W[0]))
        return (f"pad centre {np.round(self.p_W, 3).tolist()} m, closing axis {ang:.0f} deg, "
                f"width {self.width_m * 1000:.1f} mm, tilt {math.degrees(self.tilt_rad):.0f} "
                f"deg, score {self.score:.2f}")


def closing_directions(seg: Segment, n: int) -> list[np.ndarray]:
    """Horizontal closing axes: the footprint's principal axes and ``n`` evenly spread ones,
    plus the dominant horizontal normal of the segment's visible side faces (antipodal
    contacts), deduplicated (mod 180 deg, within 10 deg)."""
    xy = seg.p_W[:, :2] - seg.p_W[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    base = math.atan2(vecs[1, 0], vecs[0, 0])      # the minor axis first
    angles = [base, base + math.pi / 2]
    side = seg.n_W[np.abs(seg.n_W[:, 2]) < 0.4]
    if len(side) > 20:
        a = np.mod(np.arctan2(side[:, 1], side[:, 0]), math.pi)
        hist, edges = np.histogram(a, bins=18, range=(0, math.pi))
        angles.append(0.5 * (edges[np.argmax(hist)] + edges[np.argmax(hist) + 1]))
    angles += [base + k * math.pi / n for k in range(1, n)]
    out = []
    for t in angles:
        t = float(np.mod(t, math.pi))
        if all(min(abs(t - u), math.pi - abs(t - u)) > math.radians(10) for u in out):
            out.append(t)
    return [np.array([math.cos(t), math.sin(t), 0.0]) for t in out]


def _collisions(ik, q, points_W, margin) -> int:
    """Number of scene points inside the gripper's boxes (grown by ``margin``) at q (the base
    at ``ik.base_pose``)."""
    X_WG = ik.X_WG(q)                  # sets the hand at q: the finger boxes follow it
    return _box_hits(ik.kin.gripper_boxes_G(), X_WG, points_W, margin)


# The HSR's wrist centre moves in the plane y_B = WRIST_PLANE_Y_M only, this far above the
# pads' centre along the approach: a grasp off that plane comes in tilted (see HsrIk).
WRIST_PLANE_Y_M = 0.078
# A re-grasp's candidates closing within this of the way the object was held before lose
# this much score (the best antipodal, centred candidate scores about 1).
UNLIKE_ANGLE_RAD = np.radians(30.0)
UNLIKE_PENALTY = 1.0
WRIST_TO_PADS_M = 0.215


def expected_approach(p_W, X_WB: RigidTransform | None = None) -> np.ndarray:
    """The approach direction the IK will need for pads at p_W: tilted sideways so that the
    wrist stays in its plane (y_B = WRIST_PLANE_Y_M in the base frame; X_WB: the base's pose,
    default the world origin)."""
    X_WB = X_WB or RigidTransform()
    p_B = X_WB.inverse().multiply(np.asarray(p_W, float))
    s = np.clip((p_B[1] - WRIST_PLANE_Y_M) / WRIST_TO_PADS_M, -0.7, 0.7)
    return X_WB.rotation().multiply(np.array([0.0, s, -np.sqrt(1.0 - s * s)]))


def _ideal_X_WG(p_W, c_W, point_G, X_WB: RigidTransform | None = None) -> RigidTransform:
    """The expected grasp frame: z_G along ``expected_approach``, y_G along c_W made
    perpendicular to it, point_G at p_W."""
    z = expected_approach(p_W, X_WB)
    y = np.asarray(c_W, float) - (np.asarray(c_W, float) @ z) * z
    y /= np.linalg.norm(y)
    R = RotationMatrix(np.column_stack([np.cross(y, z), y, z]))
    return RigidTransform(R, np.asarray(p_W) - R.multiply(np.asarray(point_G)))


_UNIT = np.array([[x, y, z] for x in (-1, -0.33, 0.33, 1) for y in (-1, 0, 1)
                  for z in (-1, -0.33, 0.33, 1)])


def _hidden_hits(boxes_G, X_WG, view, seg_keys, voxel=0.003) -> int:
    """Sample points of the gripper's boxes that lie in space the camera could not see,
    hidden behind something other than the target itself (behind the target is taken as
    free: its far side is where the far finger goes)."""
    if view.depth is None:
        return 0
    pts = np.concatenate([(X_WG @ X_GB).multiply((_UNIT * half).T).T for X_GB, half in boxes_G])
    hidden, front = view.occluded(pts)
    if not hidden.any():
        return 0
    keys = _keys(front[hidden], voxel)
    by_target = np.isin(keys, seg_keys)
    # Hidden behind the table top itself is below the table: the box is under it.
    return int(np.sum(~by_target))


def _keys(p, voxel):
    i = np.floor(p / voxel).astype(np.int64) + 2 ** 20
    return (i[:, 0] << 42) | (i[:, 1] << 21) | i[:, 2]


def _dilated_keys(p, voxel, r=1):
    offs = np.array([[a, b, c] for a in range(-r, r + 1) for b in range(-r, r + 1)
                     for c in range(-r, r + 1)]) * voxel
    return np.unique(np.concatenate([_keys(p + o, voxel) for o in offs]))


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


class PointIndex:
    """A scene cloud (N, 3) in W, sorted into 1 cm columns over the table, for the hundreds of
    ``_box_hits`` queries one choice of grasp or push makes against the same cloud.

    Why not a k-d tree (Open3D's KDTreeFlann): the hand's boxes fill little of their bounding
    sphere, which over a pile holds ten thousand or more points; an axis-aligned box around
    them holds a few times fewer. The columns give those with one search per row of cells."""

    CELL_M = 0.01

    def __init__(self, points_W):
        pts = np.asarray(points_W, float).reshape(-1, 3)
        self._lo = pts[:, :2].min(axis=0) if len(pts) else np.zeros(2)
        ij = np.floor((pts[:, :2] - self._lo) / self.CELL_M).astype(np.int64)
        self._ny = int(ij[:, 1].max()) + 1 if len(pts) else 1
        keys = ij[:, 0] * self._ny + ij[:, 1]
        order = np.argsort(keys, kind="stable")
        self.points = np.ascontiguousarray(pts[order])
        self._keys = keys[order]

    def __len__(self):
        return len(self.points)

    def in_box(self, lo_W, hi_W) -> np.ndarray:
        """The points with lo_W <= p <= hi_W (3,) (all of those, and some more beside them in
        x and y: the cells that the box's footprint touches)."""
        if not len(self.points):
            return self.points
        i0, j0 = np.floor((np.asarray(lo_W[:2]) - self._lo) / self.CELL_M).astype(np.int64)
        i1, j1 = np.floor((np.asarray(hi_W[:2]) - self._lo) / self.CELL_M).astype(np.int64)
        j0, j1 = max(j0, 0), min(j1, self._ny - 1)
        rows = np.arange(max(i0, 0), i1 + 1)
        if j0 > j1 or not len(rows):
            return self.points[:0]
        starts = np.searchsorted(self._keys, rows * self._ny + j0, side="left")
        ends = np.searchsorted(self._keys, rows * self._ny + j1, side="right")
        idx = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends) if b > a] or
                             [np.zeros(0, np.int64)])
        pts = self.points[idx]
        return pts[(pts[:, 2] >= lo_W[2]) & (pts[:, 2] <= hi_W[2])]


def _box_hits(boxes_G, X_WG, points_W, margin) -> int:
    """Number of ``points_W`` (N, 3 array or a ``PointIndex``) inside the boxes ``boxes_G``
    ((X_GB, half extents) in G, each grown by ``margin``) with G at X_WG, counting only points
    within 0.15 m of (0, 0, 0.05) in G (the hand's reach).

    Speed: the planner calls this a few hundred times per choice of grasp, each time with the
    whole cloud around the object (tens of thousands of points), and transforming every point
    into every box took 80% of that choice. So the points are first cut, in W and with a 1 mm
    allowance so that no counted point is lost to rounding: to the boxes' bounding sphere for
    an array, to the boxes' axis-aligned bounding box for a ``PointIndex`` (built once per
    choice). Only those go through the exact per-box test, unchanged; the count does not
    depend on the order the cut returns them in."""
    if not len(points_W) or not boxes_G:
        return 0
    pts = np.vstack([X_GB.multiply(((half + margin) * _CORNERS).T).T for X_GB, half in boxes_G])
    if isinstance(points_W, PointIndex):
        corners_W = X_WG.multiply(pts.T).T
        points_W = points_W.in_box(corners_W.min(axis=0) - 1e-3, corners_W.max(axis=0) + 1e-3)
    else:
        c_G = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        r = float(np.max(np.linalg.norm(pts - c_G, axis=1))) + 1e-3
        d = points_W - X_WG.multiply(c_G)
        points_W = points_W[np.einsum("ij,ij->i", d, d) <= r * r]
    if not len(points_W):
        return 0
    X_GW = X_WG.inverse()
    p_G = points_W @ X_GW.rotation().matrix().T + X_GW.translation()
    near = p_G[np.linalg.norm(p_G - [0, 0, 0.05], axis=1) < 0.15]
    hits = 0
    for X_GB, half in boxes_G:
        p_B = np.abs((near - X_GB.translation()) @ X_GB.rotation().matrix())
        lim = half + margin
        # Column by column: np.all(..., axis=1) over (N, 3) took three quarters of the test.
        hits += int(np.count_nonzero((p_B[:, 0] <= lim[0]) & (p_B[:, 1] <= lim[1])
                                     & (p_B[:, 2] <= lim[2])))
    return hits


def grasp_candidates(seg: Segment, view: SceneView, ik: HsrIk, q_seed, *,
                     config: GraspConfig | None = None, skip=(), unlike=(),
                     rejected: list | None = None) -> list[GraspCandidate]:
    """Reachable, collision-free grasps of the segment, best first (an empty list when none).

    Closing axes come from ``closing_directions``; for each, the grasp centre is the middle of
    the segment's extent along the axis in the pads' slab, tried through the top face's
    centroid and through up to four points spread over the top face. The pads go as deep as
    they can (``depth_below_top_m``, then shallower in 6 mm steps, keeping
    ``min_pad_overlap_m`` of contact) without the open hand touching the scene cloud (checked
    straight down first, then at the IK solution and along the approach). Reach: IK for the
    grasp, a pre-grasp ``pregrasp_m`` above it and a lift ``lift_m`` above it.

    ``q_seed``: the current measured joints (the head and base stay as they are); ``skip``:
    (pad centre, closing axis) of grasps already tried on this object (not again: within 6 mm
    and 16 deg of one of them); ``unlike``: closing axes (W) to avoid -- how the object was
    held before a re-grasp, or attempts here whose fingers came down on something: candidates
    within UNLIKE_ANGLE_RAD of one lose UNLIKE_PENALTY of their score, so that another way of
    holding it comes first when there is one;
    ``rejected``, when given, collects (description, reason) of the candidates turned down."""
    rejected = [] if rejected is None else rejected
    cfg = config or GraspConfig()
    kin = ik.kin
    max_w = max_grasp_width_m(kin)
    top_region = seg.top_face()
    c0 = top_region[:, :2].mean(axis=0)
    # The top face's principal axes: boxy objects squeezed off them turn in the hand.
    d = top_region[:, :2] - c0
    _, axes = np.linalg.eigh(d.T @ d)
    # The bins' walls are in the way too: until session 23 they were not in the cloud, and 12
    # of the 15 grasps planned within 4 cm of a bin in the benchmark reports were blocked, a
    # finger coming down on a wall.
    cloud = np.concatenate([view.p_W, view.objects_W, view.bins_W])
    near = PointIndex(cloud[np.linalg.norm(cloud[:, :2] - c0, axis=1) < 0.12])
    seg_keys = _dilated_keys(seg.p_W, 0.003)
    raw, penalised = [], set()
    # Grasp centres: the top face's centroid and up to four more spread over the top face
    # (farthest-point sampling, >= 12 mm apart): a cross or an L is best held by an arm.
    centres = [c0]
    pts = top_region[:, :2]
    for _ in range(4):
        dmin = np.min([np.linalg.norm(pts - c, axis=1) for c in centres], axis=0)
        k = int(np.argmax(dmin))
        if dmin[k] < 0.012:
            break
        # Pull the sample 4 mm inwards so the pads' slab is on the object.
        centres.append(pts[k] + 0.004 * (c0 - pts[k]) / max(np.linalg.norm(c0 - pts[k]), 1e-9))
    for c in closing_directions(seg, cfg.num_directions):
        b = np.array([-c[1], c[0], 0.0])
        for base in centres:
            rel = seg.p_W[:, :2] - base
            in_slab = np.abs(rel @ b[:2]) <= cfg.slab_half_width_m
            if in_slab.sum() < 10:
                continue
            sv = rel[in_slab] @ c[:2]
            s_lo, s_hi = np.percentile(sv, 0.5), np.percentile(sv, 99.5)
            width = float(s_hi - s_lo) + 0.002
            desc = (f"c {np.round(c[:2], 2).tolist()} at {np.round(base, 3).tolist()} "
                    f"w {width:.3f}")
            if (width < cfg.min_width_m or width > cfg.max_width_m
                    or width + 2 * cfg.open_clearance_m > max_w):
                rejected.append((desc, "width out of range"))
                continue
            centre = base + c[:2] * 0.5 * (s_lo + s_hi)
            z_top = float(np.percentile(seg.p_W[in_slab, 2], 98))
            h_open = kin.hand_motor_for_width(min(width + 2 * cfg.open_clearance_m, max_w))
            h_exp = kin.hand_motor_for_width(width)
            point_G = pad_center_G(kin, h_exp)
            q = kin.q_measured.copy()
            q[HAND] = h_open
            kin.set_measured(q)
            boxes = kin.gripper_boxes_G()
            z_min = view.table_z_m + cfg.tip_above_table_m + PAD_HALF[2]
            z_max = z_top + PAD_HALF[2] - cfg.min_pad_overlap_m
            found = None
            last_hidden = 0
            for k, depth in enumerate((cfg.depth_below_top_m, cfg.depth_below_top_m - 0.006,
                                       cfg.depth_below_top_m - 0.012,
                                       cfg.depth_below_top_m - 0.018)):
                z = max(z_top - depth, z_min)
                if z > z_max:
                    break
                p = np.array([centre[0], centre[1], z])
                # The hand is not symmetric under a half turn about its approach axis (the
                # fingers sit 17 mm off the palm's centre along x_G): try both ways round.
                for sign in (1.0, -1.0):
                    X_WG = _ideal_X_WG(p, sign * c, point_G, ik.X_WB())
                    n_hit = _box_hits(boxes, X_WG, near, cfg.collision_margin_m)
                    if n_hit > cfg.max_collision_points:
                        continue
                    n_hidden = _hidden_hits(boxes, X_WG, view, seg_keys)
                    if n_hidden <= cfg.max_hidden_points:
                        found = (p, k, sign)
                        break
                    last_hidden = n_hidden
                if found:
                    break
            if found is None:
                rejected.append((desc, "the open hand would hit the scene at every depth" + (
                    f" (or go where the camera cannot see: {last_hidden} points hidden "
                    "behind other objects)" if last_hidden else "")))
                continue
            p, k, sign = found
            if any(np.linalg.norm(p - np.asarray(tp)) < 0.006 and abs(c @ tc) > 0.96
                   for tp, tc in skip):
                continue
            # Antipodal quality: the visible faces at the two extremes face along +-c.
            ends = in_slab.copy()
            ends[in_slab] = (sv < s_lo + 0.003) | (sv > s_hi - 0.003)
            n_end = seg.n_W[ends]
            side = n_end[np.abs(n_end[:, 2]) < 0.5]
            antipodal = float(np.mean(np.abs(side @ c))) if len(side) >= 5 else 0.5
            offset = float(np.linalg.norm(centre - c0))
            misalign = float(np.arccos(np.clip(np.max(np.abs(axes.T @ c[:2])), -1, 1)))
            score = antipodal - 6.0 * offset - 5.0 * width - 0.15 * k - 1.2 * misalign
            if any(abs(c @ np.asarray(u, float)) > np.cos(UNLIKE_ANGLE_RAD) for u in unlike):
                score -= UNLIKE_PENALTY
                penalised.add(len(raw))
            raw.append((score, p, sign * c, width, h_open, h_exp, point_G, desc))
    # The same candidates without the ``unlike`` penalty.
    plain = [(sc + UNLIKE_PENALTY * (k in penalised), *rest)
             for k, (sc, *rest) in enumerate(raw)]
    raw.sort(key=lambda r: -r[0])
    out = _reachable(raw, ik, kin, q_seed, near, cfg, rejected)
    if not out and penalised:
        # Only ``max_ik_tries`` candidates are tried: with the penalised ones pushed past them
        # and none of the others reachable, try them in their own order after all.
        plain.sort(key=lambda r: -r[0])
        out = _reachable(plain, ik, kin, q_seed, near, cfg, rejected)
    out.sort(key=lambda g: -g.score)
    return out


def _reachable(raw, ik, kin, q_seed, near, cfg, rejected) -> list:
    """The scored candidates ``raw`` (best first) that the IK reaches, with a pre-grasp and
    a lift, and whose approach does not sweep the open hand through the scene ``near``."""
    out = []
    approach = np.array([0.0, 0.0, -1.0])
    h_close = max(kin.coupling.q_lower[HAND], kin.hand_motor_for_width(0.0) - 0.1)
    for tries, (score, p, c, width, h_open, h_exp, point_G, desc) in enumerate(raw):
        if len(out) >= cfg.max_feasible or tries >= cfg.max_ik_tries:
            break
        seed = np.array(q_seed, float)
        seed[HAND] = h_open
        g = ik.solve_grasp(p, approach, c, q_seed=seed, point_G=point_G, closing_tol_rad=0.1,
                           symmetric_closing=False)
        if g is None:
            rejected.append((desc, "no IK solution"))
            continue
        a_W = ik.X_WG(g.q).rotation().matrix()[:, 2]
        c_G = ik.X_WG(g.q).rotation().matrix()[:, 1]
        pre = ik.solve_grasp(p + [0, 0, cfg.pregrasp_m], a_W, c_G, q_seed=g.q,
                             point_G=point_G, angle_tol_rad=0.4, closing_tol_rad=0.4,
                             position_tol_m=0.004, symmetric_closing=False)
        lift_seed = g.q.copy()
        lift_seed[HAND] = h_close
        lift = ik.solve_grasp(p + [0, 0, cfg.lift_m], a_W, c_G, q_seed=lift_seed,
                              point_G=point_G, angle_tol_rad=0.4, closing_tol_rad=0.4,
                              position_tol_m=0.004, symmetric_closing=False)
        if pre is None or lift is None:
            rejected.append((desc, "no IK for the pre-grasp or the lift"))
            continue
        q_grasp, q_pre = g.q.copy(), pre.q.copy()
        q_grasp[HAND] = q_pre[HAND] = h_open
        hit = None
        for f in np.linspace(0.0, 1.0, 5):
            n = _collisions(ik, q_grasp + f * (q_pre - q_grasp), near, cfg.collision_margin_m)
            if n > cfg.max_collision_points:
                hit = (f"the open hand (tilted {np.degrees(g.angle_error_rad):.0f} deg by the "
                       f"IK) hits {n} scene points {f * cfg.pregrasp_m * 100:.0f} cm before "
                       "the grasp")
                break
        if hit:
            rejected.append((desc, hit))
            continue
        q_lift = lift.q.copy()
        q_lift[HAND] = h_close
        out.append(GraspCandidate(p, c, width, h_open, h_close, h_exp,
                                  score - 0.5 * g.angle_error_rad, point_G, q_pre, q_grasp,
                                  q_lift, g.angle_error_rad))
    return out
