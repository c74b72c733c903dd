"""Motion for the HSR arm: Drake InverseKinematics for hand poses, and joint-space trajectories
inside the joint position and velocity limits, plus the LeafSystem that plays them into a
station's command ports.

Frames: W world (= base_link while the base sits at the origin), G hand_palm_link (+z the
approach direction, fingers close along +-y). A grasp is "grasp centre at p_W, approach a_W,
closing axis c_W"; the grasp centre is GRASP_CENTER_G in G (between the finger pads).
Units: m, rad, s.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.framework import LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from kiip_drake.robot import (BASE_JOINT, BODY_JOINTS, CAMERA_FRAME, GRIPPER_FRAME,
                              MEASURED_JOINTS, HsrKinematics)
from kiip_drake.station.dynamic import GRASP_CENTER_G
from kiip_drake.systems.joint_state import NUM_BODY, NUM_MEASURED

HAND = NUM_MEASURED - 1
HEAD_PAN, HEAD_TILT = 5, 6
ARM = slice(0, 5)


class MotionError(RuntimeError):
    """A pose the arm cannot reach, or a path outside the joint limits."""


@dc.dataclass
class IkResult:
    q: np.ndarray          # (8,) MEASURED_JOINTS
    position_error_m: float
    angle_error_rad: float


class HsrIk:
    """Inverse kinematics of the HSR's arm on the kinematics plant (``robot.HsrKinematics``):
    the base, head and hand are held at given values, the torso coupling (torso = 0.5 arm_lift)
    is a linear constraint, and the five arm joints are solved for within their limits."""

    def __init__(self, kinematics: HsrKinematics | None = None):
        self.kin = kinematics or HsrKinematics()
        self.plant = self.kin.plant
        self._G = self.plant.GetFrameByName(GRIPPER_FRAME)
        self._C = self.plant.GetFrameByName(CAMERA_FRAME)
        inst = self.kin.model_instance
        self._idx = {n: self.plant.GetJointByName(n, inst).position_start()
                     for n in MEASURED_JOINTS}
        self._torso = self.plant.GetJointByName("torso_lift_joint", inst).position_start()
        base = self.plant.GetJointByName(BASE_JOINT, inst)
        self._base = np.arange(base.position_start(), base.position_start() + 3)
        self.q_lower = self.kin.coupling.q_lower
        self.q_upper = self.kin.coupling.q_upper
        self.v_upper = self.kin.coupling.v_upper
        self._arm_idx = np.array([self._idx[n] for n in MEASURED_JOINTS[:5]])
        # The planar base's pose in W (x, y, yaw): the robot's odometry. Every solve and every
        # X_WG / X_WC holds the base there (W = base_link while it is all zeros).
        self.base_pose = np.zeros(3)

    def X_WB(self) -> RigidTransform:
        x, y, yaw = self.base_pose
        return RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])

    def _full(self, q8):
        q = self.kin.coupling.full_positions(np.clip(q8, self.q_lower, self.q_upper))
        q[self._base] = self.base_pose
        return q

    def solve_grasp(self, p_W, approach_W, closing_W, *, q_seed, point_G=GRASP_CENTER_G,
                    position_tol_m=0.002, angle_tol_rad=0.6, closing_tol_rad=0.35,
                    symmetric_closing=True) -> IkResult | None:
        """Arm joints that put ``point_G`` at ``p_W`` with z_G within ``angle_tol_rad`` of
        ``approach_W`` and y_G within ``closing_tol_rad`` of +-``closing_W`` (the gripper is
        symmetric), nearest to the ideal directions and to ``q_seed``; other joints as in
        ``q_seed``. (The HSR's wrist centre moves in the plane y_B = 0.078 m only, so a grasp
        off that plane needs a tilted approach.) Returns None when nothing is found."""
        best = None
        signs = (1.0, -1.0) if symmetric_closing else (1.0,)
        for sign in signs:
            r = self._solve(p_W, approach_W, sign * np.asarray(closing_W, float), q_seed,
                            point_G, position_tol_m, angle_tol_rad, closing_tol_rad)
            if r is not None and (best is None or _arm_dist(r.q, q_seed) < _arm_dist(best.q,
                                                                                     q_seed)):
                best = r
        return best

    def _solve(self, p_W, a_W, c_W, q_seed, point_G, pos_tol, ang_tol, close_tol):
        plant = self.plant
        ik = InverseKinematics(plant, with_joint_limits=True)
        q = ik.q()
        prog = ik.get_mutable_prog()
        full_seed = self._full(q_seed)
        fixed = [i for i in range(plant.num_positions())
                 if i not in set(self._arm_idx) | {self._torso}]
        prog.AddBoundingBoxConstraint(full_seed[fixed], full_seed[fixed], q[fixed])
        lift = self._idx["arm_lift_joint"]
        prog.AddLinearEqualityConstraint(q[self._torso] - 0.5 * q[lift] == 0)
        p_W = np.asarray(p_W, float)
        ik.AddPositionConstraint(self._G, np.asarray(point_G, float), plant.world_frame(),
                                 p_W - pos_tol, p_W + pos_tol)
        ik.AddAngleBetweenVectorsConstraint(plant.world_frame(), np.asarray(a_W, float),
                                            self._G, np.array([0.0, 0.0, 1.0]), 0.0, ang_tol)
        ik.AddAngleBetweenVectorsConstraint(plant.world_frame(), np.asarray(c_W, float),
                                            self._G, np.array([0.0, 1.0, 0.0]), 0.0, close_tol)
        ik.AddAngleBetweenVectorsCost(plant.world_frame(), np.asarray(a_W, float), self._G,
                                      np.array([0.0, 0.0, 1.0]), 1.0)
        ik.AddAngleBetweenVectorsCost(plant.world_frame(), np.asarray(c_W, float), self._G,
                                      np.array([0.0, 1.0, 0.0]), 1.0)
        w = np.ones(len(self._arm_idx))
        prog.AddQuadraticErrorCost(np.diag(w) * 0.01, full_seed[self._arm_idx], q[self._arm_idx])
        for guess in _seeds(q_seed, self):
            prog.SetInitialGuess(q, self._full(guess))
            result = Solve(prog)
            if result.is_success():
                sol = result.GetSolution(q)
                q8 = sol[[self._idx[n] for n in MEASURED_JOINTS]]
                q8 = np.clip(q8, self.q_lower, self.q_upper)
                return self._check(q8, p_W, a_W, point_G)
        return None

    def _check(self, q8, p_W, a_W, point_G) -> IkResult:
        X = self.X_WG(q8)
        err = float(np.linalg.norm(X.multiply(np.asarray(point_G)) - p_W))
        z = X.rotation().matrix()[:, 2]
        ang = float(np.arccos(np.clip(z @ (np.asarray(a_W) / np.linalg.norm(a_W)), -1, 1)))
        return IkResult(q8, err, ang)

    def X_WG(self, q8) -> RigidTransform:
        self.kin.set_measured(np.clip(q8, self.q_lower, self.q_upper))
        return self.X_WB() @ self.kin.X_AB("world", GRIPPER_FRAME)

    def X_WC(self, q8) -> RigidTransform:
        self.kin.set_measured(np.clip(q8, self.q_lower, self.q_upper))
        return self.X_WB() @ self.kin.X_AB("world", CAMERA_FRAME)

    def aim_head_at(self, q8, p_W, *, cone_rad=1e-3) -> np.ndarray:
        """q8 with (head_pan, head_tilt) that put the world point ``p_W`` on the head camera's
        optical axis (Drake IK with a gaze constraint). Raises MotionError when out of range."""
        plant = self.plant
        ik = InverseKinematics(plant, with_joint_limits=True)
        q = ik.q()
        prog = ik.get_mutable_prog()
        full = self._full(q8)
        head = [self._idx["head_pan_joint"], self._idx["head_tilt_joint"]]
        pinned = [i for i in range(plant.num_positions()) if i not in head]
        prog.AddBoundingBoxConstraint(full[pinned], full[pinned], q[pinned])
        ik.AddGazeTargetConstraint(self._C, np.zeros(3), np.array([0, 0, 1.0]),
                                   plant.world_frame(), np.asarray(p_W, float), cone_rad)
        prog.SetInitialGuess(q, full)
        result = Solve(prog)
        if not result.is_success():
            raise MotionError(f"the head cannot look at p_W={list(np.round(p_W, 3))}")
        sol = result.GetSolution(q)
        out = np.array(q8, float)
        out[HEAD_PAN], out[HEAD_TILT] = sol[head[0]], sol[head[1]]
        return out


def _arm_dist(q, q_ref):
    return float(np.sum((np.asarray(q)[ARM] - np.asarray(q_ref)[ARM]) ** 2))


def _seeds(q_seed, ik: HsrIk):
    yield np.asarray(q_seed, float)
    # A hand-down posture over the table and a forward-reaching one.
    for arm in ([0.25, -1.57, 0.0, -1.57, 0.0], [0.1, -2.0, 0.0, -1.1, 0.0],
                [0.3, -1.2, 0.0, -1.9, 0.0], [0.2, -1.57, -1.57, -1.0, 0.0]):
        q = np.asarray(q_seed, float).copy()
        q[ARM] = arm
        yield q


# ------------------------------------------------------------------------------------------
# Trajectories
# ------------------------------------------------------------------------------------------

def segment_duration_s(q0, q1, v_max, *, speed_fraction=0.6, min_s=0.15) -> float:
    """Duration of a rest-to-rest cubic segment from q0 to q1 whose peak speed (1.5 dq / T)
    stays below speed_fraction * v_max on every joint."""
    dq = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
    return float(max(min_s, np.max(1.5 * dq / (speed_fraction * np.asarray(v_max)))))


def joint_path(waypoints, v_max, *, speed_fraction=0.6, dwell_s=None,
               lower=None, upper=None) -> PiecewisePolynomial:
    """A (8,) joint trajectory through ``waypoints`` (list of (8,) q), stopping at each (cubic
    Hermite segments with zero end velocities, each timed by ``segment_duration_s``), with an
    optional dwell after each waypoint (list of s or None). Starts at t = 0. Raises MotionError
    naming the waypoint and joint when one is outside [lower, upper]."""
    qs = [np.asarray(w, float) for w in waypoints]
    if lower is not None:
        for i, q in enumerate(qs):
            bad = (q < lower - 1e-6) | (q > upper + 1e-6)
            if bad.any():
                j = int(np.argmax(bad))
                raise MotionError(f"waypoint {i}: {MEASURED_JOINTS[j]} = {q[j]:.4f} is outside "
                                  f"[{lower[j]:.4f}, {upper[j]:.4f}]")
    times, knots = [0.0], [qs[0]]
    for i in range(1, len(qs)):
        times.append(times[-1] + segment_duration_s(qs[i - 1], qs[i], v_max,
                                                    speed_fraction=speed_fraction))
        knots.append(qs[i])
        d = (dwell_s or [0.0] * len(qs))[i] if dwell_s else 0.0
        if d:
            times.append(times[-1] + d)
            knots.append(qs[i])
    if len(times) == 1:
        times.append(0.1)
        knots.append(qs[0])
    K = np.array(knots).T
    return PiecewisePolynomial.CubicHermite(np.array(times), K, np.zeros_like(K))


def max_speed_ratio(traj: PiecewisePolynomial, v_max, samples: int = 400) -> float:
    """max over time and joints of |qdot| / v_max along ``traj`` (<= 1 means inside the
    velocity limits)."""
    ts = np.linspace(traj.start_time(), traj.end_time(), samples)
    d = traj.derivative(1)
    return float(max(np.max(np.abs(d.value(t).ravel()) / np.asarray(v_max)) for t in ts))


@dc.dataclass
class _Playback:
    traj: object = None
    t0_s: float = 0.0
    hold_q: np.ndarray = dc.field(default_factory=lambda: np.zeros(NUM_MEASURED))


class TrajectoryCommandSource(LeafSystem):
    """Plays a joint trajectory into a station's arm.position_commanded and
    hand.position_commanded.

    .. pydrake_system::

        name: TrajectoryCommandSource
        output_ports:
        - body_position_commanded
        - hand_position_commanded

    The trajectory (8 MEASURED_JOINTS over time) and its start time are an abstract state set
    with ``play`` or ``hold`` between simulation runs; before its start and after its end the
    output holds its first / last value (``hold``: a constant q).
    """

    def __init__(self, initial_q=None):
        super().__init__()
        q0 = np.zeros(NUM_MEASURED) if initial_q is None else np.asarray(initial_q, float)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Playback(hold_q=q0)))
        ticket = {self.abstract_state_ticket(self._state), self.time_ticket()}
        self.body_output = self.DeclareVectorOutputPort(
            "body_position_commanded", NUM_BODY, lambda c, o: o.SetFromVector(self.q(c)[:7]),
            prerequisites_of_calc=ticket)
        self.hand_output = self.DeclareVectorOutputPort(
            "hand_position_commanded", 1, lambda c, o: o.SetFromVector(self.q(c)[7:]),
            prerequisites_of_calc=ticket)

    def q(self, context) -> np.ndarray:
        s = context.get_abstract_state(self._state).get_value()
        if s.traj is None:
            return s.hold_q
        t = np.clip(context.get_time() - s.t0_s, s.traj.start_time(), s.traj.end_time())
        return s.traj.value(t).ravel()

    def play(self, context, traj, t0_s: float) -> None:
        q_end = traj.value(traj.end_time()).ravel()
        context.get_mutable_abstract_state(self._state).set_value(
            _Playback(traj, float(t0_s), q_end))

    def hold(self, context, q) -> None:
        context.get_mutable_abstract_state(self._state).set_value(
            _Playback(None, 0.0, np.asarray(q, float).copy()))
