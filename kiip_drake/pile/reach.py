"""Where the omni base goes to reach an object on the table, and how it gets there.

The HSR's arm reaches top-down only about 0.25-0.5 m in front of the base's centre, and only
near the wrist's plane (y_B = WRIST_PLANE_Y_M; tilted grasps within about 0.1 m of it). From
the home pose (base at the world origin, facing the table's near edge) that covers the middle
of the table. An object elsewhere is reached from one of the table's four sides: the base
stands ``standoff_m`` from that edge (as it does at home), facing the table, with its wrist
plane through the object. Which side: the one that needs the shortest reach, within
``max_reach_m`` (``reach_poses`` orders them; the caller checks each with the IK).

The path there (``base_path``) keeps the base's disc (the HSR's base is round, radius 0.22 m;
its column and the arm sit within the disc at the table's height) ``lane_m`` from the table
while it travels: it backs away from its side, goes round the corners of that lane, turns to
the new heading there, and drives in to the standoff. Poses are (x, y, yaw) in W.
"""

from __future__ import annotations

import math

import numpy as np

from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.grasp import WRIST_PLANE_Y_M

# The table's sides, in order round it (counter-clockwise seen from above), and the heading
# of a base that faces the table from each.
SIDES = ("near", "right", "far", "left")
_YAW = {"near": 0.0, "right": math.pi / 2, "far": math.pi, "left": -math.pi / 2}


def _box(pile: PileConfig):
    c, s = np.asarray(pile.table_center_m, float), np.asarray(pile.table_size_m, float)
    return c - s / 2, c + s / 2


def side_of(pose, pile: PileConfig) -> str:
    """The table side a base pose is on (the side whose outward region it is in; the
    nearest one if several)."""
    lo, hi = _box(pile)
    x, y = pose[0], pose[1]
    d = {"near": lo[0] - x, "right": lo[1] - y, "far": x - hi[0], "left": y - hi[1]}
    return max(d, key=d.get)


def facing_pose(side: str, p_xy, pile: PileConfig, *, standoff_m: float = 0.22) -> np.ndarray:
    """The base pose on ``side`` that faces the table from ``standoff_m`` off its edge with
    the wrist plane through ``p_xy``."""
    lo, hi = _box(pile)
    x, y = float(p_xy[0]), float(p_xy[1])
    w = WRIST_PLANE_Y_M
    if side == "near":
        return np.array([lo[0] - standoff_m, y - w, 0.0])
    if side == "right":         # facing +y: the base's y axis is -x_W
        return np.array([x + w, lo[1] - standoff_m, math.pi / 2])
    if side == "far":           # facing -x: the base's y axis is -y_W
        return np.array([hi[0] + standoff_m, y + w, math.pi])
    if side == "left":          # facing -y: the base's y axis is +x_W
        return np.array([x - w, hi[1] + standoff_m, -math.pi / 2])
    raise ValueError(f"side {side!r} is not one of {SIDES}")


def forward_reach_m(pose, p_xy) -> float:
    """How far in front of the base's centre (along its heading) the point is."""
    return float(math.cos(pose[2]) * (p_xy[0] - pose[0]) + math.sin(pose[2]) * (p_xy[1] - pose[1]))


def reach_poses(p_xy, pile: PileConfig, *, home=(0.0, 0.0, 0.0), max_reach_m: float = 0.5,
                min_reach_m: float = 0.2, max_shift_m: float = 0.3,
                standoff_m: float = 0.22,
                drive_weight: float = 0.2) -> list[tuple[str, np.ndarray]]:
    """Base poses to reach the table point ``p_xy`` from, best first: (side, pose) for each
    side where the point is between ``min_reach_m`` and ``max_reach_m`` in front of the
    base, ordered by that reach (shorter is better: the arm comes down more vertically)
    plus ``drive_weight`` times the distance driven. On the home side the base only slides
    sideways, at most ``max_shift_m``."""
    out = []
    home = np.asarray(home, float)
    for side in SIDES:
        pose = facing_pose(side, p_xy, pile, standoff_m=standoff_m)
        if side == "near":
            pose[0] = home[0]
            if abs(pose[1] - home[1]) > max_shift_m:
                continue
        r = forward_reach_m(pose, p_xy)
        if not min_reach_m <= r <= max_reach_m:
            continue
        drive = path_length(base_path(home, pose, pile, standoff_m=standoff_m))
        out.append((r + drive_weight * drive, side, pose))
    out.sort(key=lambda t: t[0])
    return [(side, pose) for _, side, pose in out]


def _lane_corner(a: str, b: str, lo, hi, lane_m: float) -> np.ndarray:
    """The lane's corner between adjacent sides a and b."""
    xs = {"near": lo[0] - lane_m, "far": hi[0] + lane_m}
    ys = {"right": lo[1] - lane_m, "left": hi[1] + lane_m}
    x = xs.get(a, xs.get(b))
    y = ys.get(a, ys.get(b))
    return np.array([x, y])


def _onto_lane(pose, side: str, lo, hi, lane_m: float) -> np.ndarray:
    """The pose moved straight away from the table, out to the lane of its side."""
    p = np.array(pose, float)
    if side == "near":
        p[0] = min(p[0], lo[0] - lane_m)
    elif side == "far":
        p[0] = max(p[0], hi[0] + lane_m)
    elif side == "right":
        p[1] = min(p[1], lo[1] - lane_m)
    else:
        p[1] = max(p[1], hi[1] + lane_m)
    return p


def base_path(start, goal, pile: PileConfig, *, lane_m: float = 0.3,
              standoff_m: float = 0.22) -> list[np.ndarray]:
    """Waypoints (x, y, yaw) from ``start`` to ``goal`` round the table: straight when both
    are on the same side (a slide along it), otherwise out to the lane, round its corners the
    shorter way, a turn in place to the goal's heading on the goal side's lane, and in."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    lo, hi = _box(pile)
    a, b = side_of(start, pile), side_of(goal, pile)
    if a == b:
        return [start, goal]
    ia, ib = SIDES.index(a), SIDES.index(b)
    ccw = (ib - ia) % 4
    step = 1 if ccw <= 2 else -1
    if ccw == 2:
        # Opposite sides: go round the way with the shorter lane.
        p_a = _onto_lane(start, a, lo, hi, lane_m)
        p_b = _onto_lane(goal, b, lo, hi, lane_m)
        lengths = []
        for s in (1, -1):
            seq = [SIDES[(ia + k * s) % 4] for k in range(3)]
            pts = [p_a[:2]] + [_lane_corner(seq[k], seq[k + 1], lo, hi, lane_m)
                               for k in range(2)] + [p_b[:2]]
            lengths.append(sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        step = 1 if lengths[0] <= lengths[1] else -1
    out = [start]
    p = _onto_lane(start, a, lo, hi, lane_m)
    out.append(p)
    k = ia
    while SIDES[k % 4] != b:
        nxt = (k + step) % 4
        c = _lane_corner(SIDES[k % 4], SIDES[nxt], lo, hi, lane_m)
        out.append(np.array([c[0], c[1], start[2]]))
        k = nxt
    entry = _onto_lane(goal, b, lo, hi, lane_m)
    out.append(np.array([entry[0], entry[1], start[2]]))
    out.append(entry)                       # the turn in place
    out.append(goal)
    # Drop repeated waypoints.
    clean = [out[0]]
    for w in out[1:]:
        if np.linalg.norm(w - clean[-1]) > 1e-9:
            clean.append(w)
    return clean


def path_length(path) -> float:
    return float(sum(np.linalg.norm(np.asarray(b)[:2] - np.asarray(a)[:2])
                     for a, b in zip(path[:-1], path[1:])))


def min_clearance_m(path, pile: PileConfig, *, samples_per_m: int = 200) -> float:
    """The smallest distance from the base's centre to the table's footprint along the path
    (straight segments): at least the base's radius means the disc never goes under the table
    top's edge further than at the standoff."""
    lo, hi = _box(pile)
    best = np.inf
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(np.linalg.norm(np.asarray(b)[:2] - np.asarray(a)[:2]) * samples_per_m))
        for t in np.linspace(0.0, 1.0, n):
            p = (1 - t) * np.asarray(a)[:2] + t * np.asarray(b)[:2]
            d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
            best = min(best, float(np.linalg.norm(d)) if np.any(d > 0) else
                       -float(np.min(np.minimum(p - lo, hi - p))))
    return best
