"""The Toyota HSR (hsrb4s) model: the one place that knows joint names, frames and couplings.

Frames (Drake monogram notation, ``X_AB`` = pose of B in A): B base_link, G hand_palm_link (the
gripper frame: +z is the approach direction, the fingers close along +-y), C head_rgbd_sensor_link
(optical frame: +z out of the lens, +x right, +y down). Units: m, rad, m/s, rad/s.

Mimic joints in Drake 1.51.1 (found by trying it on ``models/hsr.urdf``):
  * The URDF parser turns each of the 7 ``<mimic>`` elements into a coupler constraint
    (``plant.num_constraints() == 7``) on a continuous plant (``time_step=0``), silently, with no
    warning. Positions stay independent coordinates: ``SetPositions`` and forward kinematics do not
    apply the couplings.
  * Simulating that continuous plant with the default integrator (RK3) throws "Continuous time does
    not support constraints"; only the CENIC integrator honours the couplings in continuous time
    (checked on a two-joint model). Call ``plant.RemoveConstraint`` before ``Finalize`` to simulate
    a continuous plant with another integrator.
  * A discrete plant with a SAP-family approximation (``sap``, ``similar``, or ``lagged``; lagged is
    the default for discrete plants) enforces them (checked: torso = 0.5 arm_lift, the fingers
    follow hand_motor). With ``tamsi`` the parser warns, once per joint, that the mimic element
    "will be ignored", and adds no constraint.
  So the couplings are also enforced here, in code: ``HsrCoupling.full_positions``.

Notes for dynamic simulation: ``hand_{l,r}_distal_joint = -hand_motor - 0.087`` leaves the distal
joints' own limits (-1.24...0.798, as in Toyota's URDF) for hand_motor > 1.153 (S7's "open" command
is 1.2); kinematics never read those limits, but a SAP plant enforces both the limits and the
coupling. The spring joints are unactuated and have no stiffness in the URDF, so a dynamic plant
should lock them or add a spring.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import DiagramBuilder

HSR_URDF: Path = Path(__file__).resolve().parent.parent / "models" / "hsr.urdf"
HSR_PACKAGE = "kiip_hsr"

BODY_JOINTS = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint",
               "wrist_roll_joint", "head_pan_joint", "head_tilt_joint")
HAND_JOINTS = ("hand_motor_joint",)
MEASURED_JOINTS = BODY_JOINTS + HAND_JOINTS
GRIPPER_FRAME = "hand_palm_link"
CAMERA_FRAME = "head_rgbd_sensor_link"
BASE_JOINT = "base_planar_joint"
FINGER_SIDES = ("l", "r")
GRIPPER_BODIES: tuple[str, ...] = (GRIPPER_FRAME,) + tuple(
    f"hand_{s}_{part}_link" for s in FINGER_SIDES
    for part in ("proximal", "spring_proximal", "mimic_distal", "distal"))
FINGERTIP_FRAMES = ("hand_l_finger_tip_frame", "hand_r_finger_tip_frame")

TORSO_PER_ARM_LIFT = 0.5   # torso_lift_joint = 0.5 * arm_lift_joint
DISTAL_OFFSET = -0.087     # hand_{l,r}_distal_joint = -hand_motor_joint - 0.087 [rad]
LIMIT_TOLERANCE = 1e-6
# How far past a position limit a *measured* joint may read and still be used, clamped to the
# limit, for the kinematics (m for arm_lift_joint, rad for the rest): encoders and compliant
# joints read a little beyond the URDF's limits -- over ROS the simulated HSR's hand, closing
# on an object that had slipped out, read hand_motor_joint -0.8029 against -0.798, and the
# strict check stopped the episode. Farther out than this is a fault (ValueError).
MEASURED_LIMIT_SLACK = 0.02
MEASURED_LIMIT_SLACK_PRISMATIC_M = 0.005
# odom_x, odom_y [m/s], odom_t [rad/s] velocity limits (hsrb_moveit_config joint_limits.yaml).
BASE_VELOCITY_LIMITS = np.array([0.2, 0.2, 1.0])


def add_hsr(plant: MultibodyPlant, urdf: Path | str = HSR_URDF) -> ModelInstanceIndex:
    """Parses the HSR URDF into ``plant`` (not yet finalized) and returns its model instance.

    Registers the ``kiip_hsr`` package from the package.xml beside the URDF (when there is one),
    and sets the planar base joint's velocity limits, which Drake's URDF parser does not read.
    Raises FileNotFoundError / RuntimeError naming the path if the URDF is missing or unreadable.
    """
    path = Path(urdf).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"HSR URDF not found: {path}")
    parser = Parser(plant)
    package_xml = path.parent / "package.xml"
    if package_xml.is_file() and not parser.package_map().Contains(HSR_PACKAGE):
        parser.package_map().AddPackageXml(str(package_xml))
    try:
        (model_instance,) = parser.AddModels(str(path))
    except (RuntimeError, ValueError) as e:
        raise RuntimeError(f"cannot load the HSR URDF {path}: {e}") from e
    if plant.HasJointNamed(BASE_JOINT, model_instance):
        plant.GetJointByName(BASE_JOINT, model_instance).set_velocity_limits(
            -BASE_VELOCITY_LIMITS, BASE_VELOCITY_LIMITS)
    return model_instance


def measured_joint_limits(plant: MultibodyPlant, model_instance: ModelInstanceIndex
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_lower, q_upper, v_upper) of MEASURED_JOINTS as read from the plant [m or rad, m/s or rad/s]."""
    joints = [plant.GetJointByName(n, model_instance) for n in MEASURED_JOINTS]
    return (np.array([j.position_lower_limits()[0] for j in joints]),
            np.array([j.position_upper_limits()[0] for j in joints]),
            np.array([j.velocity_upper_limits()[0] for j in joints]))


class HsrCoupling:
    """Maps the 8 measured joint positions to a full position vector of ``plant``, applying the
    HSR's mimic couplings (torso, fingers) in code."""

    def __init__(self, plant: MultibodyPlant, model_instance: ModelInstanceIndex):
        self.plant = plant
        self.model_instance = model_instance

        def start(name: str) -> int:
            return plant.GetJointByName(name, model_instance).position_start()

        self.num_positions = plant.num_positions()
        self.measured_indices = np.array([start(n) for n in MEASURED_JOINTS])
        self.q_lower, self.q_upper, self.v_upper = measured_joint_limits(plant, model_instance)
        self.limit_slack = np.array([MEASURED_LIMIT_SLACK_PRISMATIC_M if n == "arm_lift_joint"
                                     else MEASURED_LIMIT_SLACK for n in MEASURED_JOINTS])
        self._torso = start("torso_lift_joint")
        self._proximal = [start(f"hand_{s}_proximal_joint") for s in FINGER_SIDES]
        self._spring = [start(f"hand_{s}_spring_proximal_joint") for s in FINGER_SIDES]
        self._mimic_distal = [start(f"hand_{s}_mimic_distal_joint") for s in FINGER_SIDES]
        self._distal = [start(f"hand_{s}_distal_joint") for s in FINGER_SIDES]
        base = plant.GetJointByName(BASE_JOINT, model_instance)
        self._base = np.arange(base.position_start(), base.position_start() + base.num_positions())

    def check_measured(self, q_measured) -> np.ndarray:
        """Returns q_measured as a float (8,) array, clamped to the position limits when it
        is at most ``slack`` past them (``MEASURED_LIMIT_SLACK``: what an encoder reads past a
        limit); raises ValueError naming the shape, or the joint whose value is NaN/inf or
        farther outside its limits."""
        q = np.asarray(q_measured, dtype=float)
        if q.shape != (len(MEASURED_JOINTS),):
            raise ValueError(f"q_measured must have shape ({len(MEASURED_JOINTS)},) for "
                             f"{MEASURED_JOINTS}, got shape {q.shape}")
        if np.all(np.isfinite(q) & (q >= self.q_lower - LIMIT_TOLERANCE)
                  & (q <= self.q_upper + LIMIT_TOLERANCE)):
            return q   # the common case, without the loop below that names the bad joint
        for name, value, lo, hi, slack in zip(MEASURED_JOINTS, q, self.q_lower, self.q_upper,
                                              self.limit_slack):
            if not np.isfinite(value):
                raise ValueError(f"{name} position is {value}")
            if value < lo - slack or value > hi + slack:
                raise ValueError(f"{name} position {value:.6g} is outside its limits "
                                 f"[{lo:.6g}, {hi:.6g}] by more than {slack:g}")
        return np.clip(q, self.q_lower, self.q_upper)

    def full_positions(self, q_measured, q_full=None) -> np.ndarray:
        """The plant's full position vector (``plant.num_positions()``) for the measured joints.

        The 8 measured joints are placed by name; torso_lift = 0.5 * arm_lift; proximal = hand_motor;
        distal = -hand_motor - 0.087; spring = 0; mimic_distal = -spring; base planar joint (x, y,
        yaw) = 0, so base_link coincides with the world frame. Other models' positions are taken from
        ``q_full`` unchanged (or the plant's default positions when q_full is None).
        """
        q = self.check_measured(q_measured)
        if q_full is None:
            out = np.array(self.plant.GetDefaultPositions(), dtype=float)
        else:
            out = np.array(q_full, dtype=float)
            if out.shape != (self.num_positions,):
                raise ValueError(f"q_full must have shape ({self.num_positions},), got {out.shape}")
        out[self.measured_indices] = q
        arm_lift, hand_motor = q[MEASURED_JOINTS.index("arm_lift_joint")], q[-1]
        out[self._torso] = TORSO_PER_ARM_LIFT * arm_lift
        out[self._base] = 0.0
        for prox, spring, mimic, distal in zip(self._proximal, self._spring, self._mimic_distal,
                                               self._distal):
            out[prox] = hand_motor
            out[spring] = 0.0
            out[mimic] = -out[spring]
            out[distal] = -hand_motor + DISTAL_OFFSET
        return out


_HSR_MODELS: dict = {}


def _hsr_model(urdf) -> tuple:
    """(diagram, plant, scene_graph, model_instance) of the URDF at ``urdf``, finalized and
    built once per resolved path and file version (read-only afterwards: users make their own
    Contexts)."""
    path = Path(urdf).expanduser().resolve()
    stat = path.stat() if path.is_file() else None
    key = (str(path), stat and (stat.st_mtime_ns, stat.st_size))
    if key not in _HSR_MODELS:
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        model_instance = add_hsr(plant, urdf)
        plant.Finalize()
        _HSR_MODELS[key] = (builder.Build(), plant, scene_graph, model_instance)
    return _HSR_MODELS[key]


class HsrKinematics:
    """Forward kinematics of the HSR at *measured* joint positions, on its own plant.

    Has a MultibodyPlant(time_step=0) + SceneGraph built from the URDF (base_link = world) and
    its own Contexts; the perception systems use it, never the simulation's plant. The state
    starts at all 8 measured joints = 0. The finalized plant is shared by every HsrKinematics of
    the same URDF in a process (parsing it costs ~60 ms, and a scan makes three); each instance
    has its own Contexts, so instances never see each other's joint positions.
    """

    def __init__(self, urdf: Path | str = HSR_URDF):
        self._diagram, self.plant, self.scene_graph, self.model_instance = _hsr_model(urdf)
        self._diagram_context = self._diagram.CreateDefaultContext()
        self._context = self.plant.GetMyMutableContextFromRoot(self._diagram_context)
        self._scratch = self.plant.CreateDefaultContext()   # for solves; never the "measured" state
        self.coupling = HsrCoupling(self.plant, self.model_instance)
        self._frames: dict = {}
        self._distal_box_corners = None   # built by _pad_gap on first use
        self._hand_motor_memo: dict = {}
        self._G = self._frame(GRIPPER_FRAME)
        # Collision boxes of the gripper: (body name, body frame, X_body_box, half extents [m]).
        inspector = self.scene_graph.model_inspector()
        self._gripper_boxes = []
        for name in GRIPPER_BODIES:
            body = self.plant.GetBodyByName(name, self.model_instance)
            for geometry_id in self.plant.GetCollisionGeometriesForBody(body):
                shape = inspector.GetShape(geometry_id)
                if isinstance(shape, Box):
                    half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
                    self._gripper_boxes.append(
                        (name, body.body_frame(), inspector.GetPoseInFrame(geometry_id), half))
        self.q_measured = np.zeros(len(MEASURED_JOINTS))
        self.set_measured(self.q_measured)

    def _frame(self, name: str):
        if name not in self._frames:
            self._frames[name] = (self.plant.world_frame() if name == "world" else
                                  self.plant.GetFrameByName(name, self.model_instance))
        return self._frames[name]

    def set_measured(self, q_measured) -> None:
        """Sets the 8 MEASURED_JOINTS positions [m, rad] (limits checked, a reading a little past
        one clamped to it, couplings applied)."""
        q_full = self.coupling.full_positions(q_measured)  # checked, clamped when a little past
        self.plant.SetPositions(self._context, q_full)
        self.q_measured = q_full[self.coupling.measured_indices].copy()   # the clamped reading

    def X_AB(self, frame_A: str, frame_B: str) -> RigidTransform:
        """Pose of frame B in frame A at the last set_measured ("world" = base_link here)."""
        return self.plant.CalcRelativeTransform(self._context, self._frame(frame_A),
                                                self._frame(frame_B))

    def gripper_boxes_G(self) -> list[tuple[RigidTransform, np.ndarray]]:
        """Every collision Box of GRIPPER_BODIES as (X_G_box, half_extents (3,) [m]) in hand_palm_link
        at the last set_measured: the finger boxes follow hand_motor."""
        return [(self.plant.CalcRelativeTransform(self._context, self._G, frame) @ X_body_box,
                 half.copy()) for _, frame, X_body_box, half in self._gripper_boxes]

    def _pad_gap(self, hand_motor: float) -> float:
        """Gap [m] along y_G between the two distal links' boxes (inner pad faces) at hand_motor
        (springs at 0), evaluated on the scratch context."""
        q = self.q_measured.copy()
        q[-1] = hand_motor
        self.plant.SetPositions(self._scratch, self.coupling.full_positions(q))
        if self._distal_box_corners is None:
            # Per finger side: the distal link's frame and its boxes' (X_box, corners (3, 8)).
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                                for sz in (-1, 1)])
            self._distal_box_corners = [
                (side, self._frame(f"hand_{side}_distal_link"),
                 [(X_box, (corners * half).T) for name, _, X_box, half in self._gripper_boxes
                  if name == f"hand_{side}_distal_link"]) for side in FINGER_SIDES]
        y_G = {}
        for side, frame, boxes in self._distal_box_corners:
            X_G_distal = self.plant.CalcRelativeTransform(self._scratch, self._G, frame)
            y_G[side] = np.concatenate([(X_G_distal @ X_box).multiply(c)[1] for X_box, c in boxes])
        # The left finger sits at -y_G, the right one at +y_G.
        return float(y_G["r"].min() - y_G["l"].max())

    def pad_gap_range(self) -> tuple[float, float]:
        """(narrowest, widest) pad gap [m] that hand_motor_for_width can reach at the current
        measured joints: hand_motor at its lower and upper limit (not below 0, where the pads
        would pass through each other)."""
        w_lo, w_hi = self._pad_gap_at_limits()
        return max(w_lo, 0.0), w_hi

    def _pad_gap_at_limits(self) -> tuple[float, float]:
        """The pad gap [m] at hand_motor's lower and upper limit (the lower one may be
        negative: the pads pass through each other); the gap grows with hand_motor."""
        j = MEASURED_JOINTS.index("hand_motor_joint")
        return self._pad_gap(self.coupling.q_lower[j]), self._pad_gap(self.coupling.q_upper[j])

    def hand_motor_for_width(self, width_m: float) -> float:
        """hand_motor angle [rad] at which the inner faces of the two distal pads are width_m [m]
        apart (along y_G, at their closest points; spring joints at 0). Raises ValueError naming
        width_m and the achievable range when hand_motor's limits can't reach it."""
        # The answer depends on the width and on the other measured joints (through the
        # rounding of the kinematics), so it is remembered for exactly those: grasp sampling
        # asks for the same few widths (an object's support widths) again and again.
        key = (self.q_measured[:-1].tobytes(), float(width_m))
        if key in self._hand_motor_memo:
            return self._hand_motor_memo[key]
        j = MEASURED_JOINTS.index("hand_motor_joint")
        lo, hi = self.coupling.q_lower[j], self.coupling.q_upper[j]
        w_lo_raw, w_hi = self._pad_gap_at_limits()
        w_min = max(w_lo_raw, 0.0)                 # as pad_gap_range
        if not np.isfinite(width_m) or width_m < w_min or width_m > w_hi:
            raise ValueError(f"width_m = {width_m} m is outside the achievable pad gap "
                             f"[{w_min:.4f}, {w_hi:.4f}] m (hand_motor_joint {lo}..{hi} rad)")
        # The gap is smooth and monotonic in hand_motor within its limits: regula falsi with
        # the Illinois modification keeps the root bracketed and needs 6-10 evaluations of the
        # gap where plain bisection needed 60 (a grasp choice asks for ~120 widths).
        f_lo, f_hi = w_lo_raw - width_m, w_hi - width_m
        h, side = 0.5 * (lo + hi), 0
        for _ in range(100):
            if f_lo >= 0.0 or f_hi <= 0.0 or hi - lo < 1e-13:
                h = lo if f_lo >= 0.0 else hi if f_hi <= 0.0 else 0.5 * (lo + hi)
                break
            h = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            if not lo < h < hi:
                h = 0.5 * (lo + hi)
            f = self._pad_gap(h) - width_m
            if abs(f) <= 1e-12:
                break
            if f < 0.0:
                lo, f_lo = h, f
                if side == -1:
                    f_hi *= 0.5
                side = -1
            else:
                hi, f_hi = h, f
                if side == 1:
                    f_lo *= 0.5
                side = 1
        if len(self._hand_motor_memo) > 4096:
            self._hand_motor_memo.clear()
        self._hand_motor_memo[key] = float(h)
        return self._hand_motor_memo[key]
