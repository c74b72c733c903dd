"""How high the arm must go on its way over the table with an object in the hand.

The ways from the pick to the scan pose and from the scan to a bin (or a set-down spot) used to
go through the target pose raised 0.3 m on the arm lift, whatever lay on the table. At the
lift's 0.2 m/s (``../shared/hsr_kinematics.md``, played at ``planner.SPEED_FRACTION`` of it),
going 0.3 m up and down again costs about 2 x 2.8 s of robot time per move. Here the raise is
the lowest of ``PATH_RAISES_M`` whose joint path keeps the gripper, the held object and the
forearm clear of the table, the bins' walls and what the last look from home saw on the table:
``TableTops`` is a height map of those from the robot's own measurements (the look's object
points, the table and bins as the pile's configuration places them), and
``path_clearance_m`` samples the path as ``motion.joint_path`` plays it (straight lines in
joint space between rest-to-rest waypoints).

A height map rather than a collision query of Drake's (a SceneGraph of the seen points):
the question is only "how far above the highest thing under it is each point", the seen
points are a single top surface from one look, and a numpy lookup of a 1 cm grid answers it
for a few thousand points per sample in well under a millisecond.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from kiip_drake.motion import HsrIk
from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.scene import bin_boxes
from kiip_drake.task.motion_plan import scan_raised_q

# Raises tried on the arm lift (m), lowest first; the last is the old fixed raise, used when no
# lower one is clear (or when the lift's upper limit caps them all).
PATH_RAISES_M = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)
# The least height of a gripper or held-object point above what lies under it, m ...
PATH_CLEARANCE_M = 0.03
# ... and of a point on the forearm's axis (its links are about 8 cm thick), m.
FOREARM_CLEARANCE_M = 0.07
# Samples per straight joint-space segment of a path.
PATH_SAMPLES = 24
# The height map's cell, m; a seen point raises its cell and the cells next to it.
CELL_M = 0.01
# Around the table top the map goes on this far at the table's height (an object's edge, the
# hand passing just beside the table), m; beyond that the floor is far below.
TABLE_MARGIN_M = 0.03
# Lattice step of the gripper's collision boxes for the check, m.
GRIPPER_STEP_M = 0.01


@dc.dataclass(frozen=True)
class TableTops:
    """The highest of the table top, the bins' walls and the seen object points in each
    ``CELL_M`` cell over the table (and ``TABLE_MARGIN_M`` around it), W; -inf elsewhere."""

    lo_xy: np.ndarray
    z: np.ndarray          # (nx, ny)

    @staticmethod
    def of(pile: PileConfig, objects_W) -> "TableTops":
        """From the last look's object points ``objects_W`` (n, 3). The held object's own
        points, where it lay before the pick, stay in: the way out of the scan passes over
        the pile, and its neighbours there are what they touch (a map without the points
        near it would lose them too)."""
        c = np.asarray(pile.table_center_m, float)
        half = np.asarray(pile.table_size_m, float) / 2 + TABLE_MARGIN_M
        lo = c - half
        n = np.ceil(2 * half / CELL_M).astype(int)
        z = np.full(n, float(pile.table_height_m))
        for b in pile.bins:
            for w in bin_boxes(b, pile.table_height_m):
                wc, ws = np.asarray(w.center_W, float), np.asarray(w.size, float)
                i0 = np.floor((wc[:2] - ws[:2] / 2 - lo) / CELL_M).astype(int)
                i1 = np.floor((wc[:2] + ws[:2] / 2 - lo) / CELL_M).astype(int) + 1
                i0, i1 = np.clip(i0, 0, n), np.clip(i1, 0, n)
                z[i0[0]:i1[0], i0[1]:i1[1]] = np.maximum(z[i0[0]:i1[0], i0[1]:i1[1]],
                                                         wc[2] + ws[2] / 2)
        p = np.asarray(objects_W, float).reshape(-1, 3)
        if len(p):
            ij = np.floor((p[:, :2] - lo) / CELL_M).astype(int)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    k = ij + [di, dj]
                    ok = np.all((k >= 0) & (k < n), axis=1)
                    np.maximum.at(z, (k[ok, 0], k[ok, 1]), p[ok, 2])
        return TableTops(lo, z)

    def top(self, p_W) -> np.ndarray:
        """The height under each point of ``p_W`` (n, 3), W z; -inf off the map."""
        p = np.asarray(p_W, float).reshape(-1, 3)
        ij = np.floor((p[:, :2] - self.lo_xy) / CELL_M).astype(int)
        ok = np.all((ij >= 0) & (ij < self.z.shape), axis=1)
        out = np.full(len(p), -np.inf)
        out[ok] = self.z[ij[ok, 0], ij[ok, 1]]
        return out


def gripper_points_G(ik: HsrIk, q, step_m: float = GRIPPER_STEP_M) -> np.ndarray:
    """The gripper's collision boxes (hand at ``q``'s hand angle) sampled on a lattice, G."""
    ik.X_WG(q)                                   # poses the kinematics at q
    pts = []
    for X_GB, half in ik.kin.gripper_boxes_G():
        axes = [np.linspace(-e, e, max(2, int(np.ceil(2 * e / step_m)) + 1)) for e in half]
        box = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        pts.append(X_GB.multiply(box.T).T)
    return np.concatenate(pts)


def held_points_G(ik: HsrIk, q_grasp, seg_W, table_height_m: float) -> np.ndarray:
    """The object as the look from home saw it, held rigidly as the grasp at ``q_grasp`` holds
    it, in G: its seen points (5 mm voxels) and, under each, a column down to the table top
    every 1 cm (the side the camera did not see)."""
    p = np.asarray(seg_W, float).reshape(-1, 3)
    if not len(p):
        return np.zeros((0, 3))
    p = np.unique(np.round(p / 0.005), axis=0) * 0.005
    cols = [p]
    for dz in np.arange(0.01, max(0.0, float(p[:, 2].max() - table_height_m)) + 1e-9, 0.01):
        below = p - [0.0, 0.0, dz]
        cols.append(below[below[:, 2] >= table_height_m])
    X_GW = ik.X_WG(q_grasp).inverse()
    return X_GW.multiply(np.concatenate(cols).T).T


def path_clearance_m(ik: HsrIk, qs, points_G, tops: TableTops,
                     samples: int = PATH_SAMPLES) -> float:
    """The least height, m, of the points ``points_G`` (held in G) above ``tops`` along the
    joint path through ``qs`` (straight in joint space between them), and of the forearm's
    axis less the difference of FOREARM_CLEARANCE_M and PATH_CLEARANCE_M; inf when nothing
    passes over the map."""
    worst = np.inf
    pts = np.asarray(points_G, float).reshape(-1, 3)
    extra = FOREARM_CLEARANCE_M - PATH_CLEARANCE_M
    for a, b in zip(qs[:-1], qs[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        for s in np.linspace(0.0, 1.0, samples):
            q = a + s * (b - a)
            X_WG = ik.X_WG(q)
            p = X_WG.multiply(pts.T).T
            h = p[:, 2] - tops.top(p)
            arm = _forearm_W(ik)
            h_arm = arm[:, 2] - tops.top(arm) - extra
            worst = min(worst, float(np.min(h)) if len(h) else np.inf, float(np.min(h_arm)))
    return worst


def _forearm_W(ik: HsrIk) -> np.ndarray:
    """Points along the forearm's axis (arm_flex_link to wrist_flex_link, every 3 cm), W, at
    the kinematics' last pose."""
    X_WB = ik.X_WB()
    a = (X_WB @ ik.kin.X_AB("world", "arm_flex_link")).translation()
    b = (X_WB @ ik.kin.X_AB("world", "wrist_flex_link")).translation()
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.03)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def lowest_raise(ik: HsrIk, legs, points_G, tops: TableTops) -> float:
    """The lowest raise of PATH_RAISES_M whose way keeps PATH_CLEARANCE_M
    (``path_clearance_m``), else the highest. ``legs(r)``: the way with raise ``r``
    (``motion_plan.scan_raised_q``) as [(base pose (x, y, yaw) or None for where it is,
    joint path), ...]. The kinematics' base pose is put back as it was."""
    base0 = np.array(ik.base_pose, float)
    try:
        for r in PATH_RAISES_M:
            clear = np.inf
            for base, qs in legs(r):
                ik.base_pose = base0 if base is None else np.asarray(base, float)
                clear = min(clear, path_clearance_m(ik, qs, points_G, tops))
                if clear < PATH_CLEARANCE_M:
                    break
            if clear >= PATH_CLEARANCE_M:
                return r
        return PATH_RAISES_M[-1]
    finally:
        ik.base_pose = base0
