"""The pile scene: table, bins and objects for the dynamic station, a seeded pile made by
dropping the objects one by one and letting them settle, and ground-truth checks on it.

Everything here that reads the simulation's plant is ground truth (for building the scene,
reporting and tests); the robot's perception lives in ``pile.perception``.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from kiip_drake.objects.catalogue import get_object
from kiip_drake.pile.config import BinConfig, PileConfig
from kiip_drake.station.dynamic import (DynamicScene, SceneObject, StaticBox,
                                        coarse_collision_parts)

FLOOR_SIZE_M = 4.0
# Where objects wait (on the floor, behind the robot) before they are dropped on the pile.
PARK_X_M, PARK_Y0_M, PARK_PITCH_M = -1.2, -1.0, 0.12


def bin_boxes(b: BinConfig, table_top_m: float) -> list[StaticBox]:
    """An open box on the table top: four walls (the table is its floor)."""
    cx, cy = b.center_m
    ix, iy = b.inner_size_m
    t, h = b.wall_thickness_m, b.wall_height_m
    z = table_top_m + h / 2
    color = (0.2, 0.25, 0.3, 1.0)
    name = f"bin_{b.label.replace('/', '_')}"
    return [StaticBox(f"{name}_xm", (cx - ix / 2 - t / 2, cy, z), (t, iy + 2 * t, h), color),
            StaticBox(f"{name}_xp", (cx + ix / 2 + t / 2, cy, z), (t, iy + 2 * t, h), color),
            StaticBox(f"{name}_ym", (cx, cy - iy / 2 - t / 2, z), (ix, t, h), color),
            StaticBox(f"{name}_yp", (cx, cy + iy / 2 + t / 2, z), (ix, t, h), color)]


def choose_objects(scenario, pile: PileConfig, seed: int) -> list[SceneObject]:
    """The pile's objects: ``pile.num_objects`` of the scenario's objects (cycling through
    them in a seeded order; 0 = one of each), named obj0, obj1, ... in drop order."""
    entries = list(scenario.objects)
    n = pile.num_objects or len(entries)
    rng = np.random.default_rng([seed, 7])
    order = []
    while len(order) < n:
        order += list(rng.permutation(len(entries)))
    out = []
    for i, k in enumerate(order[:n]):
        e = entries[k]
        out.append(SceneObject(f"obj{i}", get_object(e.name), scenario.label_of(e)))
    return out


def make_scene(pile: PileConfig, objects: list[SceneObject]) -> DynamicScene:
    top = pile.table_height_m
    tx, ty = pile.table_center_m
    sx, sy = pile.table_size_m
    boxes = [StaticBox("floor", (0.0, 0.0, -0.05), (FLOOR_SIZE_M, FLOOR_SIZE_M, 0.1),
                       (0.45, 0.45, 0.45, 1.0)),
             StaticBox("table", (tx, ty, top - pile.table_thickness_m / 2),
                       (sx, sy, pile.table_thickness_m), (0.62, 0.48, 0.33, 1.0))]
    for b in pile.bins:
        boxes += bin_boxes(b, top)
    return DynamicScene(boxes, objects)


def _coarse_parts(model) -> list:
    """The model's coarse collision parts, computed once per model object (kept alive with
    it in the cache, so an id is never reused while cached)."""
    hit = _COARSE_CACHE.get(id(model))
    if hit is None or hit[0] is not model:
        hit = _COARSE_CACHE[id(model)] = (model, coarse_collision_parts(model))
    return hit[1]


_COARSE_CACHE: dict = {}


def lowest_z_O(model, R_WO: RotationMatrix) -> float:
    """min over the object's collision parts of z_W - z_WO (the support in -z)."""
    return -max(_support(p, R_WO.inverse().multiply(np.array([0, 0, -1.0])))
                for p in _coarse_parts(model))


def highest_z_O(model, R_WO: RotationMatrix) -> float:
    return max(_support(p, R_WO.inverse().multiply(np.array([0, 0, 1.0])))
               for p in _coarse_parts(model))


def _support(part, d_O):
    R = part.X_OP.rotation().matrix()
    d_P = R.T @ d_O
    c = part.X_OP.translation() @ d_O
    if part.shape == "box":
        return c + float(np.abs(d_P) @ (0.5 * np.asarray(part.dims)))
    if part.shape == "cylinder":
        r, h = part.dims
        return c + r * np.hypot(d_P[0], d_P[1]) + 0.5 * h * abs(d_P[2])
    if part.shape == "sphere":
        return c + part.dims[0]
    return c + float(np.max(np.abs(d_P) * part.half_extents_P()) * 3)


def park_pose(model, index: int) -> RigidTransform:
    """A resting pose on the floor behind the robot for an object not (yet) in play."""
    z = -lowest_z_O(model, RotationMatrix()) + 0.0005
    return RigidTransform([PARK_X_M, PARK_Y0_M + PARK_PITCH_M * index, z])


def random_rotation(rng) -> RotationMatrix:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    from pydrake.common.eigen_geometry import Quaternion
    return RotationMatrix(Quaternion(q))


@dc.dataclass
class PileReport:
    """How the pile was built: final object poses, settling time and whether it settled."""

    poses: list
    settled: bool
    sim_time_s: float
    max_speed_m_s: float


def object_speeds(station, root_context) -> tuple[np.ndarray, np.ndarray]:
    """(linear speed m/s, angular speed rad/s) of every object (ground truth)."""
    ctx = station.plant.GetMyContextFromRoot(root_context)
    lin, ang = [], []
    for b in station.object_bodies:
        V = station.plant.EvalBodySpatialVelocityInWorld(ctx, b)
        lin.append(np.linalg.norm(V.translational()))
        ang.append(np.linalg.norm(V.rotational()))
    return np.array(lin), np.array(ang)


def settle(simulator, station, pile: PileConfig, *, min_s: float, max_s: float,
           only=None) -> bool:
    """Advances until every object (or those in ``only``) is slower than the pile's settle
    thresholds (checked every 0.1 s after ``min_s``), at most ``max_s``. True if settled."""
    ctx = simulator.get_mutable_context()
    t_end = ctx.get_time() + max_s
    simulator.AdvanceTo(ctx.get_time() + min_s)
    while True:
        lin, ang = object_speeds(station, ctx)
        sel = np.arange(len(lin)) if only is None else np.asarray(only, int)
        if np.all(lin[sel] < pile.settle_speed_m_s) and np.all(ang[sel] < pile.settle_spin_rad_s):
            return True
        if ctx.get_time() >= t_end - 1e-9:
            return False
        simulator.AdvanceTo(min(t_end, ctx.get_time() + 0.1))


def build_pile(simulator: Simulator, station, pile: PileConfig, rng) -> PileReport:
    """Drops the station's objects one by one onto the pile centre (each ``drop_height_m``
    above the pile's current top, at a random orientation, within ``drop_spread_m``) and lets
    each settle. The objects start parked on the floor (``park_pose``); the simulator's context
    must have been initialised (``DynamicStation.initialize``)."""
    ctx = simulator.get_mutable_context()
    plant = station.plant
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    models = [o.model for o in station.scene.objects]
    t0 = ctx.get_time()
    top = pile.table_height_m
    dropped = []
    settled = True
    for i, (body, model) in enumerate(zip(station.object_bodies, models)):
        R = random_rotation(rng)
        xy = np.asarray(pile.drop_center_m) + rng.uniform(-pile.drop_spread_m,
                                                          pile.drop_spread_m, 2)
        z = top + pile.drop_height_m - lowest_z_O(model, R)
        plant.SetFreeBodyPose(pctx, body, RigidTransform(R, [xy[0], xy[1], z]))
        plant.SetFreeBodySpatialVelocity(pctx, body, _zero_velocity())
        dropped.append(i)
        settled &= settle(simulator, station, pile, min_s=0.25, max_s=pile.settle_time_s * 3,
                          only=dropped)
        top = max(top, max(_top_z(station, ctx, j) for j in dropped))
    settled &= settle(simulator, station, pile, min_s=0.1, max_s=pile.settle_time_s)
    lin, _ = object_speeds(station, ctx)
    return PileReport(station.object_poses(ctx), settled, ctx.get_time() - t0,
                      float(lin.max()) if len(lin) else 0.0)


def _zero_velocity():
    from pydrake.multibody.math import SpatialVelocity
    return SpatialVelocity(np.zeros(3), np.zeros(3))


def _top_z(station, root_context, i) -> float:
    X = station.object_poses(root_context)[i]
    return X.translation()[2] + highest_z_O(station.scene.objects[i].model, X.rotation())


def object_bottom_z(station, root_context, i) -> float:
    X = station.object_poses(root_context)[i]
    return X.translation()[2] + lowest_z_O(station.scene.objects[i].model, X.rotation())


def top_z(station, root_context, i) -> float:
    """Height of object i's highest point (ground truth), m."""
    return _top_z(station, root_context, i)


def on_table(pile: PileConfig, p_W, *, margin_m=0.0) -> bool:
    """Whether a point lies over the table top (x, y within it, z at or above its top)."""
    c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
    return bool(np.all(np.abs(np.asarray(p_W[:2]) - c) <= s / 2 + margin_m)
                and p_W[2] >= pile.table_height_m - 0.01)


def bin_of_point(pile: PileConfig, p_W) -> str | None:
    """The label of the bin whose inside holds the point p_W, else None."""
    for b in pile.bins:
        c, s = np.asarray(b.center_m), np.asarray(b.inner_size_m)
        if (np.all(np.abs(np.asarray(p_W[:2]) - c) <= s / 2 + 0.002)
                and pile.table_height_m - 0.01 <= p_W[2] <= pile.table_height_m
                + b.wall_height_m + 0.06):
            return b.label
    return None


def where_is(pile: PileConfig, station, root_context, i) -> str:
    """Ground truth location of object i: 'bin:<label>', 'table', 'floor', 'hand' or 'lost'."""
    X = station.object_poses(root_context)[i]
    p = X.translation()
    held, _, _ = station.truth.held(station.truth.GetMyContextFromRoot(root_context))
    if held == i:
        return "hand"
    b = bin_of_point(pile, p)
    if b is not None:
        return f"bin:{b}"
    if on_table(pile, p):
        return "table"
    if p[2] < pile.table_height_m - 0.05 and p[2] > -0.05:
        return "floor"
    return "lost"
