"""Pushes that singulate an object the hand cannot grasp where it lies (issue 16: "singulate what
cannot be grasped"): the closed fingers come down beside the object, low over the surface it
rests on, and move it a few centimetres across the table, away from what hems it in; then the
robot looks again.

A push moves the closed hand with the fingers' broad side first (66 mm across both fingers
along y_G: the push along x_G, the closing axis across it) or else their narrow side (40 mm
along x_G: the push along y_G); the closing axis stays horizontal. The fingertips go as low as
the scene lets them (6 mm over the table, or over what the object lies on), and the fingers'
face at the object's height must be where the plan has it once the IK has tilted the hand. Directions are ranked by
what they sweep into: the object's footprint moved along the push must not run into other
objects' points, off the table or over a bin; among those, pushes away from the neighbours
come first. The fingers' start must be clear of the whole scene (they come straight down
there), the fingers must not run into another object along the path, and the IK must reach
the start, every 1 cm of the path, and the retreat without a jump of the arm.

Everything here is computed from the robot's view (``perception.SceneView``) and its own
kinematics: no ground truth.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from kiip_drake.motion import HAND, HsrIk
from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.grasp import (_CORNERS, PointIndex, _box_hits, _collisions, _ideal_X_WG,
                                   _keys, expected_approach)
from kiip_drake.pile.grasp_config import pad_center_G
from kiip_drake.pile.perception import SceneView, Segment

# The fingers' gap while pushing, m: closed, without squeezing each other.
PUSH_GAP_M = 0.002
# An object whose lowest seen point is more than this over the table, with at least
# MIN_UNDER_POINTS of other objects' points seen below it in its footprint, lies on something.
LYING_ON_M = 0.008
MIN_UNDER_POINTS = 10
# An object's side is seen near its lowest seen point with at least this many points there
# whose normals are near-horizontal.
MIN_SIDE_POINTS = 5
# The fingers' face (as the IK has the hand) at most this far from where the plan has it, m.
FRONT_TOL_M = 0.006
# A spreading push (``push_candidates(spread=True)``): the other objects' points this near the
# pushed object's centre, m, are taken as shoved along with it.
SPREAD_SHOVED_M = 0.06
_GROW = np.array([[a, b] for a in (-1, 0, 1) for b in (-1, 0, 1)], float)


@dc.dataclass(frozen=True)
class PushConfig:
    """How pushes are sampled (m)."""

    num_directions: int = 12
    distance_m: float = 0.05          # how far the object is to move
    clearance_m: float = 0.012        # the fingers come down this far from the object
    # The fingertips go as low as the scene lets them: this far over the table, or else this
    # far over the object's lowest seen point (it may lie on something).
    tip_above_table_m: float = 0.006
    tip_above_support_m: float = 0.006
    # The fingertips this far below the object's top where the scene lets them (an object
    # seen only from above shows its top alone: "over its lowest seen point" is then a few mm
    # under its top, and the fingers passed over the LEGO studs, 1.7 mm, and the body's top
    # edge: 4 of 6 such pushes in the 10-seed benchmark at 63fbba0 moved nothing) ...
    contact_m: float = 0.009
    # ... and no less than this (else too flat to push: on the table the fingers 6 mm over
    # it meet a LEGO plate's body, 9.6 mm, from below its studs).
    min_contact_m: float = 0.004
    # Over what the object lies on: the fingertips at least this far over its top (the other
    # objects' points seen just around and under the object's footprint).
    tip_over_support_m: float = 0.003
    step_m: float = 0.01              # IK waypoints along the push
    retreat_m: float = 0.02           # straight up from the end first
    max_step_rad: float = 0.25        # largest joint change between waypoints near the table
    above_m: float = 0.08             # the fingers come down from this high
    footprint_voxel_m: float = 0.005  # the swept footprint's grid
    table_margin_m: float = 0.03      # the pushed footprint stays this far inside the table
    max_swept_points: int = 15        # other objects' points the pushed footprint may meet
    # A spreading push (``push_candidates(spread=True)``, the last resort before giving up on
    # a nest): the pushed footprint may meet this many of the other objects' points, about
    # two LEGO structures' worth seen from above (150-350 points each); they are pushed along
    # with it and must stay on the table, clear of the bins.
    max_spread_swept_points: int = 600
    collision_margin_m: float = 0.002
    max_collision_points: int = 8
    max_ik_tries: int = 6


@dc.dataclass
class PushPlan:
    """A push of the object at ``object_xy`` along ``direction_W`` (unit, horizontal) by
    ``distance_m``: the pads' centre from ``start_W`` to ``end_W`` with the hand at
    ``hand_rad``; joint waypoints to come down (``q_above``, ``q_start``), along the push
    (``q_path``), and away (``q_retreat``: straight up, ``q_lift``). ``swept`` counts the other objects'
    points in the pushed footprint; ``score``: higher is better."""

    object_xy: np.ndarray
    direction_W: np.ndarray
    distance_m: float
    start_W: np.ndarray
    end_W: np.ndarray
    hand_rad: float
    swept: int
    score: float
    closing_W: np.ndarray = None       # the hand's y_G: across the push or along it
    front_m: float = 0.0               # the fingers' face ahead of the pads' centre along d
    q_above: np.ndarray = None
    q_start: np.ndarray = None
    q_path: tuple = ()
    q_retreat: np.ndarray = None
    q_lift: np.ndarray = None

    def describe(self) -> str:
        ang = math.degrees(math.atan2(self.direction_W[1], self.direction_W[0]))
        r = lambda p: [round(float(v), 3) for v in p]      # noqa: E731
        return (f"push the object at {r(self.object_xy)} m {ang:.0f} deg by "
                f"{self.distance_m * 100:.0f} cm, fingers from {r(self.start_W)} to "
                f"{r(self.end_W)} m"
                f" ({self.swept} points in the way, score {self.score:.2f})")

    @property
    def waypoints(self) -> tuple:
        return (self.q_above, self.q_start, *self.q_path, self.q_retreat, self.q_lift)


def swept_hits(seg_xy: np.ndarray, others_xy: np.ndarray, d: np.ndarray, distance_m: float,
               voxel: float) -> int:
    """How many of ``others_xy`` (the other objects' points, x, y) lie in the footprint
    ``seg_xy`` moved along ``d`` by one voxel up to ``distance_m`` (on a ``voxel`` grid, the
    footprint grown by one voxel)."""
    if not len(others_xy) or not len(seg_xy):
        return 0
    grow = _GROW * voxel
    shifts = np.arange(voxel, distance_m + 0.5 * voxel, voxel)
    moved = np.concatenate([seg_xy + t * d[:2] + g for t in shifts for g in grow])
    return int(np.sum(np.isin(_xy_keys(others_xy, voxel), np.unique(_xy_keys(moved, voxel)))))


def _xy_keys(xy: np.ndarray, voxel: float) -> np.ndarray:
    return _keys(np.column_stack([xy, np.zeros(len(xy))]), voxel)


def on_table(xy: np.ndarray, pile: PileConfig, margin_m: float) -> bool:
    """Whether every point (x, y) is on the table top at least ``margin_m`` inside its edges
    and outside every bin (with the same margin)."""
    c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
    if not np.all(np.abs(xy - c) <= s / 2 - margin_m):
        return False
    for b in pile.bins:
        bc = np.asarray(b.center_m)
        half = np.asarray(b.inner_size_m) / 2 + b.wall_thickness_m + margin_m
        if np.any(np.all(np.abs(xy - bc) <= half, axis=1)):
            return False
    return True


def push_candidates(seg: Segment, view: SceneView, ik: HsrIk, q_seed, pile: PileConfig, *,
                    config: PushConfig | None = None, tried=(), spread: bool = False,
                    rejected: list | None = None) -> list[PushPlan]:
    """The best reachable push of the segment's object, as a list of one (empty when none;
    directions are tried best first, up to ``max_ik_tries`` of them). ``tried``:
    directions (unit, W) already pushed at this place (not again within 30 deg);
    ``rejected`` collects (direction in degrees, reason) of the directions turned down.

    ``spread``: a push into the neighbours, for a nest where every way out runs into another
    object (seeds 200 and 203 of session 24: the topmost segment hemmed in on all sides, no
    grasp and no push, three objects left on the table). The pushed footprint may then meet
    up to ``max_spread_swept_points`` of the other objects' points, which it pushes along:
    those and whatever else lies within SPREAD_SHOVED_M of the object, moved as far, must stay
    on the table and off the bins. The fingers must still come down clear of the scene, but
    along the push they may run into the neighbours (in a nest they are within a finger's
    width of the object)."""
    cfg = config or PushConfig()
    max_swept = cfg.max_spread_swept_points if spread else cfg.max_swept_points
    rejected = [] if rejected is None else rejected
    kin = ik.kin
    hand = kin.hand_motor_for_width(PUSH_GAP_M)
    point_G = pad_center_G(kin, hand)            # sets the hand's angle in kin
    boxes = kin.gripper_boxes_G()
    box_pts_G = np.concatenate([X.multiply((_CORNERS * half).T).T for X, half in boxes])
    tip_G = float(box_pts_G[:, 2].max())         # the fingertips' end along z_G
    table_z = view.table_z_m
    z = seg.p_W[:, 2]
    support = max(table_z, float(np.percentile(z, 2)))
    seg_xy = seg.p_W[:, :2]
    own = np.unique(np.concatenate([_xy_keys(seg_xy + g, cfg.footprint_voxel_m)
                                    for g in _GROW * cfg.footprint_voxel_m]))
    # On the table (no other object's points seen under or at the edge of its footprint,
    # below its lowest seen point: the camera, from above, may see only its top): as low as
    # the table lets the fingers go, else over the lowest seen point; lying on something:
    # over that only (lower, the fingers would shove what it lies on).
    rest = view.objects_W if seg.mask is None else view.objects_W[~seg.mask]
    under = rest[(rest[:, 2] < support - 0.003)
                 & np.isin(_xy_keys(rest[:, :2], cfg.footprint_voxel_m), own)]
    on_the_table = support <= table_z + LYING_ON_M or len(under) < MIN_UNDER_POINTS
    table_floor = table_z + cfg.tip_above_table_m
    if on_the_table:
        z_high = max(min(support + cfg.tip_above_support_m, seg.top_z_m - cfg.min_contact_m),
                     table_floor)
    else:
        # What it lies on: the other objects' points seen under its footprint (their 90th
        # percentile: its top). The fingertips go over that, and over the object's lowest seen
        # point; but when no side of the object is seen there (no near-horizontal normals
        # within 4 mm of it: its lowest seen point is a face seen from above, its body goes on
        # below), at least ``contact_m`` below its top. (The points up to the lowest seen
        # point, rather than those under it, refused the episode test's bridge, whose legs
        # are other segments: "too flat".)
        support_top = float(np.percentile(under[:, 2], 90))
        near_bottom = seg.p_W[:, 2] < support + 0.004
        side_seen = np.sum(near_bottom & (np.abs(seg.n_W[:, 2]) < 0.5)) >= MIN_SIDE_POINTS
        want = min(support + cfg.tip_above_support_m,
                   seg.top_z_m - (cfg.min_contact_m if side_seen else cfg.contact_m))
        z_high = max(want, support_top + cfg.tip_over_support_m, table_floor)
    heights = sorted({min(table_z + cfg.tip_above_table_m, z_high), z_high}) if on_the_table \
        else [z_high]
    heights = [h for h in heights if seg.top_z_m - h >= cfg.min_contact_m]
    if not heights:
        under_what = "the table" if on_the_table else "what it lies on"
        rest_z = table_z if on_the_table else z_high - cfg.tip_over_support_m
        rejected.append(("every direction", f"too flat to push: its top is "
                         f"{(seg.top_z_m - rest_z) * 1000:.0f} mm over {under_what}"))
        return []
    c = seg_xy.mean(axis=0)
    # What the pushed object would run into: other objects' points higher than the fingertips
    # at their highest (the one it lies on, below them, is not in the way), and not over the
    # object's own footprint (its parts the segment left out, or what it lies on).
    others = rest[(np.linalg.norm(rest[:, :2] - c, axis=1) < 0.2) & (rest[:, 2] > z_high)]
    others = others[~np.isin(_xy_keys(others[:, :2], cfg.footprint_voxel_m), own)]
    # (Indexed: the collision counts below query them a few hundred times.)
    # (With the bins' walls: the fingers' start and descent beside a bin must miss them.)
    around = np.concatenate([view.p_W, view.bins_W])
    scene = PointIndex(around[np.linalg.norm(around[:, :2] - c, axis=1) < 0.2])
    # What the fingers themselves must not run into along the push: every other object (not
    # for a spreading push, whose fingers run into the neighbours by design: a nest's are
    # within a finger's width; only their descent must be clear).
    obstacles = None if spread else PointIndex(rest[np.linalg.norm(rest[:, :2] - c, axis=1)
                                                    < 0.2])
    near = others[np.linalg.norm(others[:, :2] - c, axis=1) < 0.1]
    toward = (near[:, :2] - c) / np.maximum(np.linalg.norm(near[:, :2] - c, axis=1),
                                            1e-6)[:, None]
    # A spreading push shoves the neighbours too, with the object and with the fingers: what
    # lies within SPREAD_SHOVED_M of the object must stay on the table, pushed as far as it.
    shoved = others[np.linalg.norm(others[:, :2] - c, axis=1) < SPREAD_SHOVED_M] if spread \
        else None
    raw = []
    for k in range(cfg.num_directions):
        a = 2 * math.pi * k / cfg.num_directions
        d = np.array([math.cos(a), math.sin(a), 0.0])
        deg = f"{math.degrees(a):.0f} deg"
        if any(float(d @ np.asarray(t, float)) > math.cos(math.radians(30)) for t in tried):
            continue
        moved = seg_xy + cfg.distance_m * d[:2]
        if not on_table(moved, pile, cfg.table_margin_m):
            rejected.append((deg, "it would go off the table or over a bin"))
            continue
        n_swept = swept_hits(seg_xy, others[:, :2], d, cfg.distance_m, cfg.footprint_voxel_m)
        if n_swept > max_swept:
            rejected.append((deg, f"{n_swept} points of other objects in the way"))
            continue
        if spread and not on_table(shoved[:, :2] + cfg.distance_m * d[:2], pile, 0.0):
            rejected.append((deg, "it would push other objects off the table or into a bin"))
            continue
        e_lo = float(np.percentile((seg_xy - c) @ d[:2], 1))
        found, n_hit = None, 0
        # The fingers' broad side first (66 mm across, closing axis across the push), then
        # their narrow side (40 mm; the closing axis along the push).
        for closing, z_tip in [(cl, h) for cl in (np.array([-d[1], d[0], 0.0]), d.copy())
                               for h in heights]:
            # The pads' centre over the object's centre with the lowest finger point at z_tip
            # (the hand tilts sideways off the wrist plane: the IK's expected frame), and how
            # far the fingers' front face is ahead of it along d.
            p = np.array([c[0], c[1], z_tip + tip_G - point_G[2]])
            pts = _ideal_X_WG(p, closing, point_G, ik.X_WB()).multiply(box_pts_G.T).T
            shift = z_tip - float(pts[:, 2].min())
            p[2] += shift
            pts[:, 2] += shift
            front = _front(pts, p, d, seg.top_z_m)
            start = p + d * (e_lo - cfg.clearance_m - front)
            n_hit = max(_box_hits(boxes, _ideal_X_WG(start + [0, 0, h], closing, point_G,
                                                     ik.X_WB()), scene, cfg.collision_margin_m)
                        for h in (0.0, 0.02, 0.04))
            if n_hit <= cfg.max_collision_points:
                found = (closing, start)
                break
        if found is None:
            rejected.append((deg, f"the closed fingers would come down on {n_hit} points"))
            continue
        closing, start = found
        align = float(np.mean(toward @ d[:2])) if len(toward) else 0.0
        score = -align - 0.02 * n_swept
        raw.append(PushPlan(c.copy(), d, cfg.distance_m, start,
                            start + d * (cfg.clearance_m + cfg.distance_m), hand, n_swept, score,
                            closing_W=closing, front_m=front))
    raw.sort(key=lambda r: -r.score)
    out = []
    for tries, plan in enumerate(raw):
        if out or tries >= cfg.max_ik_tries:
            break
        if _solve_path(plan, ik, q_seed, scene, obstacles, table_z, seg.top_z_m, cfg,
                       rejected):
            out.append(plan)
    return out


def lowest_finger_z(ik: HsrIk, q) -> float:
    """The lowest point of the gripper's boxes in W at q (the hand at q's angle)."""
    return float(_gripper_points(ik, q)[:, 2].min())


def _front(pts_W, p_W, d, top_z: float) -> float:
    """How far ahead of ``p_W`` along d the gripper's points ``pts_W`` reach at the object's
    height (at most 5 mm over its top): the face that meets it."""
    band = pts_W[:, 2] <= top_z + 0.005
    return float(np.max((pts_W[band if band.any() else slice(None)] - p_W) @ d))


def _gripper_points(ik: HsrIk, q) -> np.ndarray:
    X_WG = ik.X_WG(q)
    return np.concatenate([(X_WG @ X_GB).multiply((_CORNERS * half).T).T
                           for X_GB, half in ik.kin.gripper_boxes_G()])


def _solve_path(plan: PushPlan, ik: HsrIk, q_seed, scene, obstacles, table_z: float,
                top_z: float, cfg: PushConfig, rejected) -> bool:
    """Fills in the plan's joint waypoints (IK, each seeded by the one before); False (and a
    reason in ``rejected``) when a waypoint is out of reach or the descent hits the scene.
    The IK may tilt the hand within its tolerance, which lowers a finger's corner: a low
    waypoint whose fingers come within ``tip_above_table_m`` / 2 of the table is raised by
    the difference and solved again, and the fingers' face at the object's height must stay
    within FRONT_TOL_M of where the plan has it (else the push would start too near or too far,
    or meet the object high). Along the push the fingers must not run into ``obstacles`` (the
    other objects' points; None: not checked)."""
    d, closing = plan.direction_W, plan.closing_W
    point_G = pad_center_G(ik.kin, plan.hand_rad)
    deg = f"{math.degrees(math.atan2(d[1], d[0])):.0f} deg"
    seed = np.array(q_seed, float)
    seed[HAND] = plan.hand_rad

    def solve(p, tol=0.003):
        nonlocal seed
        r = ik.solve_grasp(p, expected_approach(p, ik.X_WB()), closing, q_seed=seed,
                           point_G=point_G, position_tol_m=tol, angle_tol_rad=0.3,
                           closing_tol_rad=0.25)
        if r is None:
            return None
        q = r.q.copy()
        q[HAND] = plan.hand_rad
        seed = q
        return q

    travel = float(np.linalg.norm(plan.end_W - plan.start_W))
    n = max(1, int(math.ceil(travel / cfg.step_m)))
    points = [plan.start_W + [0, 0, cfg.above_m], plan.start_W] + [
        plan.start_W + d * travel * (i / n) for i in range(1, n + 1)]
    points += [plan.end_W + [0, 0, cfg.retreat_m], plan.end_W + [0, 0, cfg.above_m]]
    qs = []
    for k, p in enumerate(points):
        low = p[2] <= plan.start_W[2] + 0.005
        q = solve(p, tol=0.002 if low else 0.004)
        if q is not None and low:
            short = table_z + cfg.tip_above_table_m - lowest_finger_z(ik, q)
            if short > 0.5 * cfg.tip_above_table_m:
                seed = qs[-1] if qs else seed
                points[k] = p = p + [0.0, 0.0, short]
                q = solve(p, tol=0.002)
        if q is None:
            rejected.append((deg, f"no IK at {[round(float(v), 3) for v in p]}"))
            return False
        # Low over the table the arm must move smoothly from one waypoint to the next: a
        # jump (the IK switching to another arm configuration at a joint limit) would swing
        # the hand through the scene.
        if 1 <= k < len(points) - 1 and qs and np.max(np.abs(q - qs[-1])[:5]) > cfg.max_step_rad:
            rejected.append((deg, f"the arm would jump {np.max(np.abs(q - qs[-1])[:5]):.2f} rad "
                                  f"between waypoints at {[round(float(v), 3) for v in p]}"))
            return False
        qs.append(q)
    for f in np.linspace(0.0, 1.0, 5):
        n_hit = _collisions(ik, qs[1] + f * (qs[0] - qs[1]), scene, cfg.collision_margin_m)
        if n_hit > cfg.max_collision_points:
            rejected.append((deg, f"the fingers coming down (as the IK has them) would hit "
                                  f"{n_hit} points {f * cfg.above_m * 100:.0f} cm up"))
            return False
    front = _front(_gripper_points(ik, qs[1]), points[1], d, top_z)
    if abs(front - plan.front_m) > FRONT_TOL_M:
        rejected.append((deg, f"the IK tilts the hand: its face at the object's height is "
                              f"{(front - plan.front_m) * 1000:+.0f} mm off the plan"))
        return False
    for q in qs[1:2 + n] if obstacles is not None else ():
        n_hit = _collisions(ik, q, obstacles, cfg.collision_margin_m)
        if n_hit > cfg.max_collision_points:
            rejected.append((deg, f"the fingers would run into {n_hit} points of other "
                                  "objects along the push"))
            return False
    plan.start_W, plan.end_W = points[1].copy(), points[1 + n].copy()    # as raised
    plan.q_above, plan.q_start = qs[0], qs[1]
    plan.q_path = tuple(qs[2:2 + n])
    plan.q_retreat, plan.q_lift = qs[-2], qs[-1]
    return True
