"""Motions of the pile task: the poses the planner uses (perceive, scan way in and out, the
look poses away from home, the carry and release poses over a bin) and the two motion kinds in
the planner's state (an arm trajectory, a base path), as pure functions of the robot's model.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform

from kiip_drake.motion import HAND, HsrIk, MotionError
from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.scene import bin_boxes

# The robot's pose for looking at the pile: arm up and to the right, out of the camera's view.
PERCEIVE_ARM = [0.0, 0.0, -1.57, -1.57, 0.0]
# Base speeds along a path: peak speed, m/s (the HSR's odometry limit is 0.2 m/s), and yaw
# speed, rad/s.
BASE_SPEED_M_S = 0.15
BASE_YAW_SPEED_RAD_S = 0.5


def perceive_pose(ik: HsrIk, pile: PileConfig) -> np.ndarray:
    """The pose for looking at the pile from home: PERCEIVE_ARM, the head aimed just above the
    table at the drop centre, the hand at 0."""
    q = np.r_[PERCEIVE_ARM, 0.0, 0.0, 0.0]
    return ik.aim_head_at(q, [*pile.drop_center_m, pile.table_height_m + 0.02])


def bins_view_pose(ik: HsrIk, pile: PileConfig, camera_info, *, min_range_m: float = 0.55,
                   margin_px: float = 10.0) -> np.ndarray:
    """The pose for looking at all the bins from home: the arm straight up (out of the view of
    the table), the torso raised (arm lift in 5 cm steps) until every bin's inner corners are
    in the image and at least ``min_range_m`` from the camera (its depth range starts at
    0.5 m: from the pile view the nearest bins are closer than that), the head aimed at the
    corners' centroid. Raises MotionError when no lift sees them all."""
    corners = np.array([[b.center_m[0] + sx * b.inner_size_m[0] / 2,
                         b.center_m[1] + sy * b.inner_size_m[1] / 2, pile.table_height_m]
                        for b in pile.bins for sx in (-1, 1) for sy in (-1, 1)])
    target = corners.mean(axis=0)
    w, h = camera_info.width(), camera_info.height()
    for lift in np.arange(0.0, ik.q_upper[0] + 1e-9, 0.05):
        q = ik.aim_head_at(np.r_[lift, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], target)
        p_C = ik.X_WC(q).inverse().multiply(corners.T).T
        u = camera_info.focal_x() * p_C[:, 0] / p_C[:, 2] + camera_info.center_x()
        v = camera_info.focal_y() * p_C[:, 1] / p_C[:, 2] + camera_info.center_y()
        if (np.all(p_C[:, 2] >= min_range_m) and np.all((u > margin_px) & (u < w - margin_px))
                and np.all((v > margin_px) & (v < h - margin_px))):
            return q
    raise MotionError(f"no torso height lets the head camera see all {len(pile.bins)} bins "
                      f"from at least {min_range_m} m")


def with_hand(q, hand_rad: float) -> np.ndarray:
    q = np.array(q, float)
    q[HAND] = hand_rad
    return q


@dc.dataclass(frozen=True)
class ArmMotion:
    """A joint trajectory (8 MEASURED_JOINTS) started at ``t0_s``; holds its ends."""

    traj: object
    t0_s: float

    def value(self, t: float) -> np.ndarray:
        tt = np.clip(t - self.t0_s, self.traj.start_time(), self.traj.end_time())
        return self.traj.value(tt).ravel()

    @property
    def end_s(self) -> float:
        return self.t0_s + self.traj.end_time()


@dc.dataclass(frozen=True)
class BaseMotion:
    """A base path: straight legs (x, y, yaw) each on a smooth rest-to-rest profile (cubic
    smoothstep), timed to stay within the base's speed limits, from ``t0_s``."""

    waypoints: tuple
    times_s: tuple                      # leg start times, then the end

    @staticmethod
    def through(path, *, t0: float, speed_m_s: float = BASE_SPEED_M_S,
                yaw_speed_rad_s: float = BASE_YAW_SPEED_RAD_S) -> "BaseMotion":
        pts = tuple(np.asarray(p, float) for p in path)
        times = [t0]
        for a, b in zip(pts[:-1], pts[1:]):
            T = max(0.5, 1.5 * np.linalg.norm(b[:2] - a[:2]) / speed_m_s,
                    1.5 * abs(b[2] - a[2]) / yaw_speed_rad_s)
            times.append(times[-1] + T + 0.2)     # 0.2 s to settle at each waypoint
        return BaseMotion(pts, tuple(times))

    @property
    def end_s(self) -> float:
        return self.times_s[-1]

    def value(self, t: float) -> np.ndarray:
        pts, ts = self.waypoints, self.times_s
        if len(pts) == 1 or t >= ts[-1]:
            return pts[-1].copy()
        for k in range(len(pts) - 1):
            if t < ts[k + 1]:
                T = ts[k + 1] - ts[k] - 0.2
                u = float(np.clip((t - ts[k]) / T, 0.0, 1.0))
                return pts[k] + (pts[k + 1] - pts[k]) * (3 * u * u - 2 * u ** 3)
        return pts[-1].copy()


def floor_views(pile: PileConfig) -> list[np.ndarray]:
    """Points on the floor the head looks at to find objects that left the table: beside the
    table on the robot's right and left, and beyond its far edge."""
    c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
    return [np.array([c[0], c[1] - s[1] / 2 - 0.25, 0.0]),
            np.array([c[0], c[1] + s[1] / 2 + 0.25, 0.0]),
            np.array([c[0] + s[0] / 2 + 0.3, c[1], 0.0])]


def floor_clusters(p_W, pile: PileConfig, base_xy) -> list[np.ndarray]:
    """Object-sized clusters on the floor around the table (centroids, W), away from the
    robot's own base."""
    c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
    off_table = np.any(np.abs(p_W[:, :2] - c) > s / 2 + 0.02, axis=1)
    near = np.linalg.norm(p_W[:, :2] - c, axis=1) < np.linalg.norm(s) / 2 + 0.4
    robot = np.linalg.norm(p_W[:, :2] - np.asarray(base_xy)[:2], axis=1) < 0.32
    pts = p_W[off_table & near & ~robot & (p_W[:, 2] > 0.008) & (p_W[:, 2] < 0.2)]
    if len(pts) < 20:
        return []
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    labels = np.asarray(pcd.cluster_dbscan(0.006, 10))
    return [pts[labels == k].mean(axis=0) for k in range(labels.max() + 1)
            if np.sum(labels == k) >= 30]


def look_pose(ik: HsrIk, q_perceive_home, p_W, *, min_range_m: float = 0.65) -> np.ndarray:
    """The perceive pose (arm up, out of view) with the head aimed at ``p_W``, the torso raised
    (arm lift in 0.1 m steps) until the camera is at least ``min_range_m`` from the point: the
    depth camera sees nothing nearer than 0.5 m, and from a side of the table the base stands
    close to what it looks at."""
    q = np.array(q_perceive_home, float)
    for lift in np.arange(0.0, ik.q_upper[0] + 1e-9, 0.1):
        q[0] = lift
        q = ik.aim_head_at(q, p_W)
        if np.linalg.norm(ik.X_WC(q).translation() - np.asarray(p_W)) >= min_range_m:
            break
    return q


def scan_raised_q(ik: HsrIk, scan_q, raise_m: float = 0.3) -> np.ndarray:
    """A scan pose ``scan_q`` (the first, on the way in; where the scan ended, on the way out)
    with the arm lifted by ``raise_m``: clear of the table and the pile."""
    q = np.array(scan_q, float)
    q[0] = min(q[0] + raise_m, ik.q_upper[0])
    return q


# When the held object's footprint at the release (its grid's voxels as the release pose
# holds them) comes nearer than this to the bin's inner walls, m, the release's closing
# direction is chosen among every PLACE_TURN_STEP_DEG about the approach axis for the most
# room, and the footprint is centred (PLACE_CENTRING_STEPS moves of the pads at most).
PLACE_MIN_ROOM_M = 0.01
PLACE_TURN_STEP_DEG = 30.0
PLACE_CENTRING_STEPS = 3
# ... and the gripper's boxes (the hand closed on the object, half open, open) may then go no
# deeper into a bin's wall than at the release without the grid, or this deep, m. (Without
# the grid the finger boxes, 40 mm along the closing axis from the pads, already reach into
# the walls' top by up to 5 mm: benchmarks.placement.)
PLACE_WALL_TOL_M = 0.003
# ... raising the release by up to this, m, to keep them clear of it.
PLACE_MAX_RAISE_M = 0.015


@dc.dataclass(frozen=True)
class Placement:
    """Joint poses over a bin: ``carry`` 20 cm over its walls, ``release`` 2.5 cm over them.
    ``room_m``: the least room the held object's footprint leaves in the bin's inner box at
    the release (None without a grid); ``shift_m``: how far the pads were moved from over the
    bin's centre to centre the footprint (x, y); ``turned``: the closing direction was chosen
    for room; ``raised_m``: how much higher than 2.5 cm the release holds the pads, to keep
    the gripper off the walls."""

    carry: np.ndarray
    release: np.ndarray
    room_m: float | None = None
    shift_m: tuple = (0.0, 0.0)
    turned: bool = False
    raised_m: float = 0.0


def place_poses(ik: HsrIk, pile: PileConfig, b, point_G, scan_q0, hand_rad,
                held_G=None, open_rad: float = 1.0) -> Placement:
    """The carry and release poses over bin ``b``: the pad centre ``point_G`` 20 cm and
    2.5 cm over its walls, the hand leaning towards the bin. Raises MotionError when out of
    reach. With ``held_G`` (the held object's voxel centres in G, from its scan's grid), when
    the object's footprint at that release comes nearer than PLACE_MIN_ROOM_M to the bin's
    inner walls: the wrist is turned about the approach axis for the most room, the pads are
    moved to centre the footprint, and the release is raised as far as keeps the gripper's
    boxes no deeper in a wall than before (``_Fit``). Why: held as the release held them
    before (pads over the bin's centre, any closing direction), 38% of the ells among the
    shipped banks' 248 pile grids had voxels beyond the inner walls, up to 11 mm, their lowest
    voxel at about the walls' top (median 3.7 cm above the bin floor; the walls are 4 cm): the
    object came down on a wall, and could fall either side of it (pile seed 6 at 2432e2f: an
    ell reported in its bin lay in the next one). With the grid none of the ells, 1% of all
    (``python -m benchmarks.placement``, benchmarks/results/placement.txt)."""
    top = pile.table_height_m + b.wall_height_m
    side = 1.0 if b.center_m[1] >= 0.078 else -1.0
    a = np.array([0.0, 0.6 * side, -0.8])
    seed = with_hand(np.r_[[0.45, -1.8, 0.0, -1.0, 0.0], np.asarray(scan_q0)[5:7], 0.0],
                     hand_rad)
    over = np.array([b.center_m[0], b.center_m[1], top])
    dzs = (0.20, 0.025)

    def unreachable(k):
        return f"bin {b.label!r} at {b.center_m} is out of reach ({dzs[k]:.2f} m over its walls)"

    carry, release = _held_poses(ik, [over + [0, 0, dz] for dz in dzs], a, point_G, seed,
                                 hand_rad, 1.0, unreachable)
    if held_G is None or not len(held_G):
        return Placement(carry, release)
    fit = _Fit(ik, pile, b, np.asarray(held_G, float), point_G, a, over, dzs, hand_rad,
               (hand_rad, 0.5 * (hand_rad + open_rad), open_rad))
    fit.tol = max(fit.wall_depth(release), PLACE_WALL_TOL_M)
    best = (carry, release, 0.0)
    turned = False
    if fit.room(release)[0] < PLACE_MIN_ROOM_M:
        a_n = a / np.linalg.norm(a)
        e1 = np.cross(a_n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a_n, e1)
        for th in np.radians(np.arange(0.0, 360.0, PLACE_TURN_STEP_DEG)):
            got = fit.poses(np.zeros(2), np.cos(th) * e1 + np.sin(th) * e2, 0.2, seed)
            if got is not None and fit.room(got[1])[0] > fit.room(best[1])[0] + 1e-4:
                best, turned = got, True
    # Centred, unless it is PLACE_MIN_ROOM_M clear of the walls already: the pads moved by the
    # footprint's offset from the bin's centre, again from where that put it (the IK's wrist
    # moves with the target), at most PLACE_CENTRING_STEPS times (half a step where the whole
    # one is not clear); the closing direction kept.
    shift = np.zeros(2)
    for _ in range(PLACE_CENTRING_STEPS if fit.margin(best[1]) < PLACE_MIN_ROOM_M else 0):
        q = best[1]
        err = np.asarray(b.center_m, float) - fit.room(q)[1]
        if np.linalg.norm(err) < 0.002:
            break
        c_W = ik.X_WG(q).rotation().matrix()[:, 1]
        for step in (err, 0.5 * err):
            got = fit.poses(shift + step, c_W, 0.3, q)
            if got is not None:
                break
        if got is None or fit.margin(got[1]) <= fit.margin(q):
            break
        shift, best = shift + step, got
    carry, release, raised = best
    return Placement(carry, release, fit.room(release)[0], (float(shift[0]), float(shift[1])),
                     turned, raised)


@dc.dataclass
class _Fit:
    """place_poses' search for a release that holds the object's footprint (``held_G``) in
    bin ``b`` with the gripper no deeper in a wall than ``tol``."""

    ik: HsrIk
    pile: PileConfig
    b: object
    held_G: np.ndarray
    point_G: np.ndarray
    approach_W: np.ndarray
    over: np.ndarray
    dzs: tuple
    hand_rad: float
    hands: tuple
    tol: float = np.inf

    def __post_init__(self):
        self.walls = wall_boxes(self.pile)

    def room(self, q) -> tuple:
        return _footprint_room(self.ik.X_WG(q), self.held_G, self.b)

    def margin(self, q) -> float:
        return _footprint_margin(self.ik.X_WG(q), self.held_G, self.b)

    def wall_depth(self, q) -> float:
        return gripper_wall_depth(self.ik, q, self.hands, self.walls)

    def poses(self, shift, closing_W, closing_tol_rad, q_seed):
        """(carry, release, raised) with the pads moved by ``shift`` (x, y), y_G within
        ``closing_tol_rad`` of ``closing_W``, the release raised (up to PLACE_MAX_RAISE_M)
        until the gripper is no deeper in a wall than ``tol``; None if out of reach or not
        clear."""
        raised = 0.0
        for _ in range(2):
            pts = [self.over + [shift[0], shift[1], dz] for dz in (self.dzs[0],
                                                                   self.dzs[1] + raised)]
            got = _release_then_carry(self.ik, pts, self.approach_W, self.point_G, q_seed,
                                      self.hand_rad, closing_W, closing_tol_rad)
            if got is None:
                return None
            depth = self.wall_depth(got[1])
            if depth <= self.tol:
                return (*got, raised)
            raised += depth - self.tol + 0.001
            if raised > PLACE_MAX_RAISE_M:
                return None
        return None


def wall_boxes(pile: PileConfig) -> list:
    """(centre, half extents) of every bin wall (pile.scene.bin_boxes: what the scene has)."""
    return [(np.asarray(w.center_W, float), np.asarray(w.size, float) / 2)
            for b in pile.bins for w in bin_boxes(b, pile.table_height_m)]


def gripper_wall_depth(ik: HsrIk, q, hand_rads, walls, step_m: float = 0.003) -> float:
    """How far below a bin wall's top the gripper's collision boxes reach into the wall, m,
    with the arm at ``q`` and the hand at each of ``hand_rads`` (the boxes sampled on a
    ``step_m`` lattice; 0 when none is in a wall)."""
    deepest = 0.0
    for h in hand_rads:
        X_WG = ik.X_WG(with_hand(q, h))
        for X_GB, half in ik.kin.gripper_boxes_G():
            axes = [np.arange(-e, e + 1e-9, step_m) if e > step_m else np.zeros(1) for e in half]
            p = X_WG.multiply(X_GB.multiply(
                np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).T)).T
            for c, e in walls:
                inside = np.all(np.abs(p - c) <= e, axis=1)
                if inside.any():
                    deepest = max(deepest, float(c[2] + e[2] - p[inside, 2].min()))
    return deepest


def _release_then_carry(ik: HsrIk, points_W, approach_W, point_G, q_seed, hand_rad, c_W,
                        closing_tol_rad):
    """(carry, release) holding the pads at ``points_W`` (carry's, release's), the release
    solved first from ``q_seed`` with y_G within ``closing_tol_rad`` of ``c_W``, the carry
    from the release with that closing too where it reaches that way, else with any; None
    when the release is out of reach."""
    seed = with_hand(q_seed, hand_rad)
    r = ik.solve_grasp(np.asarray(points_W[1], float), approach_W, c_W, q_seed=seed,
                       point_G=point_G, angle_tol_rad=1.0, closing_tol_rad=closing_tol_rad,
                       symmetric_closing=False)
    if r is None:
        return None
    release = with_hand(r.q, hand_rad)
    for tol in (closing_tol_rad, 1.6):
        c = ik.solve_grasp(np.asarray(points_W[0], float), approach_W, c_W, q_seed=release,
                           point_G=point_G, angle_tol_rad=1.0, closing_tol_rad=tol,
                           symmetric_closing=tol > 1.5)
        if c is not None:
            return with_hand(c.q, hand_rad), release
    return None


def _footprint_room(X_WG: RigidTransform, held_G, b) -> tuple:
    """(the least room, m, the held points' x-y bounding box would leave in bin ``b``'s inner
    box centred in it; the box's centre, x y) with the gripper at ``X_WG``."""
    p = X_WG.multiply(held_G.T).T[:, :2]
    lo, hi = p.min(axis=0), p.max(axis=0)
    return float(np.min(np.asarray(b.inner_size_m) - (hi - lo)) / 2), (lo + hi) / 2


def _footprint_margin(X_WG: RigidTransform, held_G, b) -> float:
    """The least distance, m, from the held points (x, y) to bin ``b``'s inner walls with the
    gripper at ``X_WG``: negative when some lie beyond them."""
    p = X_WG.multiply(held_G.T).T[:, :2]
    return float(np.min(np.asarray(b.inner_size_m) / 2 - np.abs(p - np.asarray(b.center_m))))


def _held_poses(ik: HsrIk, points_W, approach_W, point_G, seed, hand_rad, angle_tol_rad,
                unreachable, *, closing_W=(1.0, 0.0, 0.0), closing_tol_rad=1.6) -> tuple:
    """Joint poses that hold the pad centre ``point_G`` at each of ``points_W`` in turn (z_G
    within ``angle_tol_rad`` of ``approach_W``, y_G within ``closing_tol_rad`` of
    ``closing_W``: by default any closing direction), each IK seeded by the last. Raises
    MotionError(``unreachable(k)``) at the first point k out of reach."""
    poses = []
    for k, p in enumerate(points_W):
        r = ik.solve_grasp(np.asarray(p, float), approach_W, np.asarray(closing_W, float),
                           q_seed=seed, point_G=point_G, angle_tol_rad=angle_tol_rad,
                           closing_tol_rad=closing_tol_rad,
                           symmetric_closing=closing_tol_rad > 1.5)
        if r is None:
            raise MotionError(unreachable(k))
        seed = with_hand(r.q, hand_rad)
        poses.append(seed)
    return tuple(poses)


def occupied_points_G(protocol, occupancy) -> np.ndarray:
    """The centres of a scan's occupied voxels in the gripper frame G."""
    idx = np.argwhere(np.asarray(occupancy) > 0)
    return protocol.grid_origin_G + (idx + 0.5) * protocol.voxel_size_m


# Set-down spots for a re-grasp: a grid over the table top this far apart, m, at least
# SET_DOWN_EDGE_M from the table's edges and SET_DOWN_BIN_M from a bin's walls.
SET_DOWN_STEP_M = 0.02
SET_DOWN_EDGE_M = 0.06
SET_DOWN_BIN_M = 0.05
# A set-down spot is kept only where the held object's footprint (its grid's voxels as the
# release holds them, x y) stays this far from the bins' outer walls, the table's edges and
# every object point of the last look, m: room for the open fingers to grasp or push it there
# again. Pile seed 1 at 72b3a87: a pair 97 mm long ("more than one object in the hand?"), set
# down with its pads 5.5 cm from the pyramid bin's wall (SET_DOWN_BIN_M counts from the pads),
# lay within 1 cm of the wall and had no grasp and no push there: given up.
SET_DOWN_FOOTPRINT_CLEAR_M = 0.035
# The held object is let go this far above the table (its lowest point, as its grid shows
# it), m, plus SET_DOWN_CUT_M when the grid runs to the crop's far end (it may reach lower).
SET_DOWN_CLEAR_M = 0.012
SET_DOWN_CUT_M = 0.03


def set_down_candidates(pile: PileConfig, wrist_plane_y_m: float) -> np.ndarray:
    """Spots (x, y) on the table top where a held object may be set down to re-grasp it,
    clear of the table's edges and the bins, nearest first to the line the wrist reaches
    with a vertical hand (y = ``wrist_plane_y_m`` with the base at home), then to the pile's
    drop centre (short moves; whether a spot is free is for the look to tell)."""
    c, size = np.asarray(pile.table_center_m, float), np.asarray(pile.table_size_m, float)
    lo, hi = c - size / 2 + SET_DOWN_EDGE_M, c + size / 2 - SET_DOWN_EDGE_M
    xs = np.arange(lo[0], hi[0] + 1e-9, SET_DOWN_STEP_M)
    ys = np.arange(lo[1], hi[1] + 1e-9, SET_DOWN_STEP_M)
    pts = np.array([(x, y) for x in xs for y in ys])
    ok = np.ones(len(pts), bool)
    for b in pile.bins:
        half = np.asarray(b.inner_size_m) / 2 + b.wall_thickness_m + SET_DOWN_BIN_M
        ok &= ~np.all(np.abs(pts - np.asarray(b.center_m)) <= half, axis=1)
    pts = pts[ok]
    d_plane = np.round(np.abs(pts[:, 1] - wrist_plane_y_m) / SET_DOWN_STEP_M)
    d_pile = np.linalg.norm(pts - np.asarray(pile.drop_center_m), axis=1)
    return pts[np.lexsort((d_pile, d_plane))]


def footprint_clearance_m(pile: PileConfig, footprint_xy, objects_xy=()) -> float:
    """The least distance, m, from the points ``footprint_xy`` (n, 2) to a bin's outer walls
    (0 over a bin), to the table's edges (0 off the table) and to ``objects_xy``; inf for
    no points."""
    p = np.asarray(footprint_xy, float).reshape(-1, 2)
    if not len(p):
        return np.inf
    c, half = np.asarray(pile.table_center_m, float), np.asarray(pile.table_size_m, float) / 2
    least = float(np.clip(np.min(half - np.abs(p - c)), 0.0, None))
    for b in pile.bins:
        h = np.asarray(b.inner_size_m, float) / 2 + b.wall_thickness_m
        out = np.maximum(np.abs(p - np.asarray(b.center_m, float)) - h, 0.0)
        least = min(least, float(np.min(np.linalg.norm(out, axis=1))))
    o = np.asarray(objects_xy, float).reshape(-1, 2)
    if len(o):
        o = np.unique(np.round(o / 0.005), axis=0) * 0.005     # 5 mm cells: fewer pairs
        d = np.linalg.norm(p[:, None, :] - o[None, :, :], axis=2)
        least = min(least, float(d.min()))
    return least


def set_down_height_m(protocol, occupancy, point_G) -> float:
    """How far above the table the pad centre (``point_G``) is held to let the object go:
    the grid's farthest occupied voxel along the approach axis (z_G, the grid's k axis) below
    the pads, plus SET_DOWN_CLEAR_M, plus SET_DOWN_CUT_M when it touches the crop's far end.
    Raises ValueError on an empty grid (nothing seen: the object's extent is not known)."""
    occ = np.asarray(occupancy) > 0
    ks = np.flatnonzero(occ.any(axis=(0, 1)))
    if not len(ks):
        raise ValueError("an empty grid: the held object's extent is not known")
    far_z = protocol.grid_origin_G[2] + (ks.max() + 1) * protocol.voxel_size_m
    h = max(far_z - float(point_G[2]), 0.0) + SET_DOWN_CLEAR_M
    return h + (SET_DOWN_CUT_M if ks.max() == occ.shape[2] - 1 else 0.0)


def set_down_poses(ik: HsrIk, spot_W, height_m: float, point_G, approach_W, hand_rad,
                   q_seed) -> tuple:
    """(over, release) joint poses that hold the pad centre ``height_m`` + 8 cm and
    ``height_m`` above the table point ``spot_W`` along ``approach_W`` (any closing
    direction). Raises MotionError when out of reach."""
    spot = np.asarray(spot_W, float)
    dzs = (height_m + 0.08, height_m)
    return _held_poses(ik, [spot + [0.0, 0.0, dz] for dz in dzs], approach_W, point_G,
                       with_hand(q_seed, hand_rad), hand_rad, 0.3,
                       lambda k: f"the set-down spot {np.round(spot[:2], 3).tolist()} is out "
                       f"of reach ({dzs[k]:.3f} m over the table)")


def occupied_points_W(protocol, occupancy, X_WG: RigidTransform) -> np.ndarray:
    """The centres of a scan's occupied voxels (gripper frame G) put in W by X_WG."""
    p_G = occupied_points_G(protocol, occupancy)
    return X_WG.multiply(p_G.T).T if len(p_G) else np.zeros((0, 3))
