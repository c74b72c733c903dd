"""Sleeping objects: a simulation shortcut of the dynamic station, the way physics engines put
resting bodies to sleep (Bullet's deactivation, PhysX's sleeping). An object that has been at
rest for ``rest_time_s``, with nothing moving near it, sleeps: its velocity is set to zero, a
force that cancels its weight is applied at its centre of mass (``SleepingObjectForces``, on the
plant's applied-spatial-force input), and its contacts with the static scene and with the other
sleeping objects are filtered out (a transient collision filter in the SceneGraph context), so
neither the contact solver nor the contact-surface queries spend time on it. It wakes -- its
filters removed, its weight back -- as soon as a robot link or a moving object comes within
``wake_margin_m`` of it (bounding spheres of the collision geometry), when it moves at all
(something touched it), or when the simulation moves it (``wake``).

Why: a resting 5-object pile costs more to simulate than the robot itself (its resting
hydroelastic contacts are rebuilt and solved at every 2 ms step), while for most of an
episode the robot works far from it (scanning, carrying, dropping, looking at the bins).

Nothing on the robot's side sees this: a sleeping object stays where it rested, is rendered
there, and no robot link gets near it without waking it first (the margin is far larger than
what the fastest link moves between two checks). Why not Drake's own means: MultibodyPlant has
no sleeping, and locking the object's floating joint (Joint::Lock) crashes Drake 1.51 as soon
as any hydroelastic contact surface touches geometry on the world body while some joint is
locked (its locked-contact filter looks up the world body's tree, which does not exist).

Driving it: ``due(root_context)`` (cheap; the episode's Simulator monitor calls it) says
whether some object should fall asleep or wake; ``apply(root_context)`` then makes the change,
between two ``AdvanceTo`` calls.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.geometry import Box, Capsule, CollisionFilterDeclaration, Cylinder, GeometrySet, \
    Sphere
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem

_ZERO_V = SpatialVelocity(np.zeros(3), np.zeros(3))


class SleepingObjectForces(LeafSystem):
    """The weight-cancelling forces on the sleeping objects (module docstring): output
    ``forces`` (list of ExternallyAppliedSpatialForce) for the objects whose indices are in
    the abstract state (a frozenset; ``set_sleeping``). Recomputed only when the set changes."""

    def __init__(self, plant, object_bodies):
        super().__init__()
        g = np.asarray(plant.gravity_field().gravity_vector(), float)
        self._forces = []
        for b in object_bodies:
            f = ExternallyAppliedSpatialForce()
            f.body_index = b.index()
            f.p_BoBq_B = b.default_com()
            f.F_Bq_W = SpatialForce(np.zeros(3), -b.default_mass() * g)
            self._forces.append(f)
        self._state = self.DeclareAbstractState(AbstractValue.Make(frozenset()))
        self.forces_output = self.DeclareAbstractOutputPort(
            "forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc, prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _calc(self, context, output):
        asleep = context.get_abstract_state(self._state).get_value()
        output.set_value([self._forces[i] for i in sorted(asleep)])

    def set_sleeping(self, context, indices) -> None:
        context.get_mutable_abstract_state(self._state).set_value(frozenset(indices))


@dc.dataclass(frozen=True)
class SleepConfig:
    """When an object falls asleep and wakes (module docstring)."""

    # At rest: slower than this in translation (m/s) and rotation (rad/s) ...
    rest_speed_m_s: float = 0.003
    rest_angular_rad_s: float = 0.03
    # ... for this long without a break, s.
    rest_time_s: float = 0.3
    # A sleeping object wakes when a robot link or a moving object is this close (bounding
    # spheres), m; it falls asleep only with nothing that close plus the hysteresis.
    wake_margin_m: float = 0.02
    sleep_hysteresis_m: float = 0.01
    # An awake object faster than this wakes the sleeping objects it comes near, m/s.
    moving_speed_m_s: float = 0.01

    def validate(self):
        for name in ("rest_speed_m_s", "rest_angular_rad_s", "rest_time_s", "wake_margin_m",
                     "moving_speed_m_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"SleepConfig.{name} = {v!r}: must be a positive number")
        if not (np.isfinite(self.sleep_hysteresis_m) and self.sleep_hysteresis_m >= 0):
            raise ValueError(f"SleepConfig.sleep_hysteresis_m = {self.sleep_hysteresis_m!r}: "
                             "must be >= 0")
        if self.moving_speed_m_s < self.rest_speed_m_s:
            raise ValueError(f"SleepConfig.moving_speed_m_s = {self.moving_speed_m_s} must be "
                             f">= rest_speed_m_s = {self.rest_speed_m_s}")


def _shape_points(shape) -> np.ndarray:
    """The 8 corners (in the geometry's frame) of the box that holds ``shape``."""
    kind, dims = _robot_shape(shape)
    h = dims if kind == "box" else np.array([dims[0], dims[0], dims[1]])
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h


def _bounding_sphere(inspector, geometry_ids):
    """(centre in the body frame (3,), radius) holding every geometry of ``geometry_ids``."""
    pts = []
    for g in geometry_ids:
        X_BG = inspector.GetPoseInFrame(g)
        pts.append(X_BG.multiply(_shape_points(inspector.GetShape(g)).T).T)
    pts = np.vstack(pts)
    c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    return c, float(np.max(np.linalg.norm(pts - c, axis=1)))


def _robot_shape(shape):
    """('box', half extents) or ('cylinder', (radius, half length)) holding ``shape`` (a
    sphere as the cylinder around it)."""
    if isinstance(shape, Box):
        return "box", np.array([shape.width(), shape.depth(), shape.height()]) / 2
    if isinstance(shape, Sphere):
        return "cylinder", (shape.radius(), shape.radius())
    if isinstance(shape, (Cylinder, Capsule)):
        cap = shape.radius() if isinstance(shape, Capsule) else 0.0
        return "cylinder", (shape.radius(), shape.length() / 2 + cap)
    raise ValueError(f"sleeping objects: no bounds for a {type(shape).__name__} collision "
                     "geometry (Box, Sphere, Cylinder, Capsule are handled)")


def _distance_to(shape, X_WG, p_W) -> np.ndarray:
    """Distances (N,) from the points ``p_W`` (N, 3) to the solid ``shape`` (``_robot_shape``)
    posed at X_WG; 0 inside."""
    p = X_WG.inverse().multiply(p_W.T).T
    kind, dims = shape
    if kind == "box":
        return np.linalg.norm(p - np.clip(p, -dims, dims), axis=1)
    r, half = dims
    radial = np.maximum(np.linalg.norm(p[:, :2], axis=1) - r, 0.0)
    axial = np.maximum(np.abs(p[:, 2]) - half, 0.0)
    return np.hypot(radial, axial)


class RobotSolids:
    """The robot's collision geometry (``[(body index, X_BG, _robot_shape(...)), ...]``) as
    arrays, for the distance from a few points to the nearest of them in a handful of numpy
    operations (``distances``): ``ObjectSleep.due`` asks 60 times per simulated second, and a
    Python loop over the geometries (a RigidTransform product, an inverse and a transform of
    the points for each) took 8% of a pile episode's wall time. Same distances as
    ``_distance_to`` per geometry, up to rounding."""

    def __init__(self, solids):
        self.bodies = sorted({bi for bi, _, _ in solids})
        slot = {b: k for k, b in enumerate(self.bodies)}
        self._slot = np.array([slot[bi] for bi, _, _ in solids], int)
        self._R_BG = np.array([X.rotation().matrix() for _, X, _ in solids]).reshape(-1, 3, 3)
        self._p_BG = np.array([X.translation() for _, X, _ in solids]).reshape(-1, 3)
        kinds = [shape[0] for _, _, shape in solids]
        self._box = np.flatnonzero([k == "box" for k in kinds])
        self._cyl = np.flatnonzero([k == "cylinder" for k in kinds])
        self._half = np.array([solids[i][2][1] for i in self._box], float).reshape(-1, 1, 3)
        dims = np.array([solids[i][2][1] for i in self._cyl], float).reshape(-1, 2)
        self._radius, self._half_len = dims[:, :1], dims[:, 1:]

    def distances(self, poses, p_W) -> np.ndarray:
        """(N,) distance from each of ``p_W`` (N, 3) to the nearest solid (0 inside; inf when
        there are none), with ``poses`` the plant's body poses (RigidTransform per index)."""
        p_W = np.asarray(p_W, float).reshape(-1, 3)
        if not len(self._slot):
            return np.full(len(p_W), np.inf)
        R_WB = np.array([poses[b].rotation().matrix() for b in self.bodies])[self._slot]
        p_WB = np.array([poses[b].translation() for b in self.bodies])[self._slot]
        R_WG = R_WB @ self._R_BG
        p_WG = np.einsum("gij,gj->gi", R_WB, self._p_BG) + p_WB
        local = np.einsum("gji,gnj->gni", R_WG, p_W[None] - p_WG[:, None])   # R^T (p - t)
        d = np.full(local.shape[:2], np.inf)
        lb = local[self._box]
        d[self._box] = np.linalg.norm(lb - np.clip(lb, -self._half, self._half), axis=2)
        lc = local[self._cyl]
        radial = np.maximum(np.linalg.norm(lc[..., :2], axis=2) - self._radius, 0.0)
        axial = np.maximum(np.abs(lc[..., 2]) - self._half_len, 0.0)
        d[self._cyl] = np.hypot(radial, axial)
        return d.min(axis=0)


class ObjectSleep:
    """Puts the resting objects of a dynamic station's plant to sleep and wakes them (module
    docstring). ``object_bodies``: the free bodies that may sleep; every other body with
    collision geometry that is not welded to the world (the robot) wakes them."""

    def __init__(self, plant, scene_graph, object_bodies, forces: SleepingObjectForces,
                 config: SleepConfig | None = None):
        self.config = config or SleepConfig()
        self.config.validate()
        self._plant, self._sg, self._forces = plant, scene_graph, forces
        self._bodies = list(object_bodies)
        inspector = scene_graph.model_inspector()
        self._idx = [int(b.index()) for b in self._bodies]
        index = {b: i for i, b in enumerate(self._idx)}
        self._geoms = [plant.GetCollisionGeometriesForBody(b) for b in self._bodies]
        spheres = [_bounding_sphere(inspector, g) for g in self._geoms]
        self._c_B = np.array([c for c, _ in spheres])
        self._r = np.array([r for _, r in spheres])
        static = set(int(b.index()) for b in plant.GetBodiesWeldedTo(plant.world_body()))
        self._static_geoms = [g for bi in sorted(static) for g in
                              plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(bi)))]
        # The robot's collision geometry, for exact point-to-shape distances.
        self._robot = RobotSolids([
            (bi, inspector.GetPoseInFrame(g), _robot_shape(inspector.GetShape(g)))
            for bi in range(plant.num_bodies()) if bi not in index and bi not in static
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(bi)))])
        self.asleep: set = set()
        self._rest_since = [None] * len(self._bodies)
        self._pending = (set(), set())
        self._filter_id = None
        self.sleeps = self.wakes = 0
        self._slept_s = 0.0
        self._asleep_since = {}

    # --- the decision ----------------------------------------------------------------------
    def _state(self, root_context):
        ctx = self._plant.GetMyContextFromRoot(root_context)
        poses = self._plant.get_body_poses_output_port().Eval(ctx)
        vels = self._plant.get_body_spatial_velocities_output_port().Eval(ctx)
        p = np.array([poses[b].multiply(c) for b, c in zip(self._idx, self._c_B)])
        v = np.array([np.linalg.norm(vels[b].translational()) for b in self._idx])
        w = np.array([np.linalg.norm(vels[b].rotational()) for b in self._idx])
        robot = self._robot.distances(poses, p)        # each object's distance to the robot
        return p, v, w, robot

    def _nearest_gap(self, i, p, v, robot):
        """The smallest gap between object i's bounding sphere and a robot link or a moving
        awake object's sphere, m (inf when there is none)."""
        gaps = [robot[i]]
        for j in range(len(self._bodies)):
            if j != i and j not in self.asleep and v[j] > self.config.moving_speed_m_s:
                gaps.append(float(np.linalg.norm(p[j] - p[i]) - self._r[j]))
        return min(gaps) - self._r[i]

    def due(self, root_context) -> bool:
        """Whether an object should fall asleep or wake now (``apply`` does it)."""
        c, t = self.config, root_context.get_time()
        p, v, w, robot = self._state(root_context)
        to_sleep, to_wake = set(), set()
        for i in range(len(self._bodies)):
            gap = self._nearest_gap(i, p, v, robot)
            if i in self.asleep:
                if gap < c.wake_margin_m or v[i] > c.rest_speed_m_s or \
                        w[i] > c.rest_angular_rad_s:
                    to_wake.add(i)
                continue
            if v[i] > c.rest_speed_m_s or w[i] > c.rest_angular_rad_s:
                self._rest_since[i] = None
                continue
            if self._rest_since[i] is None:
                self._rest_since[i] = t
            if t - self._rest_since[i] >= c.rest_time_s and \
                    gap > c.wake_margin_m + c.sleep_hysteresis_m:
                to_sleep.add(i)
        self._pending = (to_sleep, to_wake)
        return bool(to_sleep or to_wake)

    # --- the change ------------------------------------------------------------------------
    def apply(self, root_context) -> None:
        """Makes the change ``due`` found."""
        to_sleep, to_wake = self._pending
        self._pending = (set(), set())
        if not (to_sleep or to_wake):
            return
        plant_ctx = self._plant.GetMyMutableContextFromRoot(root_context)
        t = root_context.get_time()
        for i in to_wake:
            self._rest_since[i] = None
            self._slept_s += t - self._asleep_since.pop(i, t)
        for i in to_sleep:
            self._plant.SetFreeBodySpatialVelocity(plant_ctx, self._bodies[i], _ZERO_V)
            self._asleep_since[i] = t
        self.asleep = (self.asleep - to_wake) | to_sleep
        self._forces.set_sleeping(self._forces.GetMyMutableContextFromRoot(root_context),
                                  self.asleep)
        self._set_filter(root_context)
        self.sleeps += len(to_sleep)
        self.wakes += len(to_wake)

    def wake(self, root_context, i: int) -> None:
        """Wakes object i at once (the simulation is about to move it)."""
        if i in self.asleep:
            self._pending = (set(), {i})
            self.apply(root_context)

    def wake_all(self, root_context) -> None:
        if self.asleep:
            self._pending = (set(), set(self.asleep))
            self.apply(root_context)

    def _set_filter(self, root_context) -> None:
        cfm = self._sg.collision_filter_manager(self._sg.GetMyMutableContextFromRoot(
            root_context))
        if self._filter_id is not None:
            cfm.RemoveDeclaration(self._filter_id)
            self._filter_id = None
        geoms = [g for i in sorted(self.asleep) for g in self._geoms[i]]
        if geoms:
            self._filter_id = cfm.ApplyTransient(CollisionFilterDeclaration().ExcludeWithin(
                GeometrySet(geoms + self._static_geoms)))

    def profile(self, t_s: float) -> dict:
        """Counts for the episode's profile: falls asleep, wakes, object-seconds asleep."""
        asleep_s = self._slept_s + sum(t_s - t0 for t0 in self._asleep_since.values())
        return {"sleep.sleeps": float(self.sleeps), "sleep.wakes": float(self.wakes),
                "sleep.object_s": float(asleep_s)}
