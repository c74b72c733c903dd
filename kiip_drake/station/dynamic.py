# No `from __future__ import annotations`: Drake's yaml_load_typed needs real types.
"""The simulated HSR station in DYNAMIC fidelity: MultibodyPlant contact simulation of the robot,
a table, bins and free objects, behind the same ports as the kinematic station
(``station.STATION_PORTS``), plus the task's ports (``station.TASK_PORTS``: base, grasp effort,
hand state) and the ground-truth ports (``station.SIM_ONLY_PORTS``), so ``scan.AddKiipSystems``
and the task planner run on it unchanged.

Physics (see the note on <mimic> in kiip_drake/robot.py):
  * A discrete plant (``time_step_s``, default 2 ms) with a SAP-family contact approximation
    (``lagged`` by default), which also enforces the URDF's mimic couplings (torso = 0.5
    arm_lift, the fingers follow hand_motor) as coupler constraints.
  * Position control: each of the 8 URDF actuators (robot.MEASURED_JOINTS) is a PD controller
    inside SAP (implicit, so stiff gains are stable) tracking a desired state from
    ``JointCommandInterpolator``, which moves a set-point towards the commanded positions no
    faster than the joint velocity limits (the same semantics as the kinematic station's
    driver). The robot's own weight is switched off (``GravityField.set_enabled``): it stands
    for the real HSR's gravity compensation; the objects keep their weight.
  * The grip is a force, not a weld: the HSR's grasp action is ``hand.effort_commanded``
    (N*m): while it is positive the hand's PD set-point stays effort / kp closed of the measured
    angle, so the motor squeezes whatever is between the fingers with that torque (clipped to
    ``hand_effort_limit_Nm``); friction holds the object. ``hand.position_commanded`` opens it.
  * The omni base follows ``base.pose_commanded`` (x, y, yaw) through ``BaseHolder`` (a
    stiff spring applied as generalized forces, with heavy joint damping, which SAP treats
    implicitly), and ``base.odometry`` is sampled from the plant at 50 Hz. Kinematic
    shortcut: the two unactuated finger spring joints get the position limits [0, 0] (rigid
    fingers, as in the kinematics model). Drake 1.51.1 segfaults when a plant with the
    HSR's coupler constraints has a ``Joint.Lock``-ed joint and any contact (checked with
    lagged, sap and similar), so joint locking is not used.
  * Contact: hydroelastic with point-contact fallback. Objects are compliant-hydroelastic
    compounds of COARSE boxes (``coarse_collision_parts``: LEGO studs and other parts under
    5 mm are visual only, and bricks that together form a box are merged); the hand's boxes,
    the table and the bins are rigid-hydroelastic; the floor is a rigid box. The robot's
    self-collisions are filtered out (its joints' limits keep it apart in this model).
  * The head camera is a continuous RgbdSensor (renders only when its port is evaluated),
    followed by the seeded DepthNoise, exactly as in the kinematic station. It renders from a
    SceneGraph of its own (``station.render_scene``), posed from the plant's body poses only
    when it renders: in the plant's SceneGraph every contact query (each step) would move
    every VTK actor.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (AddCompliantHydroelasticProperties, AddContactMaterial,
                              AddRigidHydroelasticProperties, Box, CollisionFilterDeclaration,
                              GeometrySet, MakeRenderEngineVtk, ProximityProperties,
                              RenderEngineVtkParams, RoleAssign)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction,
                                     MultibodyPlant, MultibodyPlantConfig)
from pydrake.multibody.tree import BodyIndex, PdControllerGains, SpatialInertia, UnitInertia
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder, Demultiplexer, MatrixGain, Multiplexer
from pydrake.systems.sensors import CameraConfig, RgbdSensor

from kiip_drake import station as ports
from kiip_drake.objects.spec import ObjectModel, Part
from kiip_drake.robot import (BASE_JOINT, CAMERA_FRAME, FINGER_SIDES, GRIPPER_BODIES,
                              GRIPPER_FRAME, MEASURED_JOINTS, HsrCoupling, add_hsr,
                              measured_joint_limits)
from kiip_drake.station.depth_noise import DepthNoise, DepthNoiseConfig
from kiip_drake.station.render_scene import add_render_scene
from kiip_drake.station.sim import ClockStamp, head_camera_config
from kiip_drake.station.sleep import SleepingObjectForces
from kiip_drake.systems.joint_state import NUM_BODY, NUM_MEASURED, STATE_SIZE

# Parts whose largest dimension is at most this are visual only (LEGO studs: 4.8 mm).
SMALL_PART_M = 0.005
# Boxes whose union is a box to within this are merged into one collision box.
MERGE_TOLERANCE_M = 0.0008
# Where the grasp centre sits in G: between the pads, ~2.5 cm in from the tips (closed).
GRASP_CENTER_G = np.array([0.0, 0.0, 0.065])
# A held object's origin is at most this far from the grasp centre (cheat port).
HELD_RADIUS_M = 0.06
# A finger's contact squeezes an object when the force it puts on the object points within
# this angle of the closing direction (from that finger towards the other). Under closed
# fingers or against their outer faces it points elsewhere, and the object is not held.
SQUEEZE_MAX_ANGLE_RAD = np.radians(60.0)
# ... and is at least this strong, N (a held LEGO structure weighs 0.05-0.2 N; a contact
# surface that merely grazes a finger carries ~1e-17 N).
SQUEEZE_MIN_FORCE_N = 1e-3
# ... and an object pressed by both fingers is squeezed only if some contact of one finger
# lies at least this far from some contact of the other along the closing axis, m. The
# thinnest collision part of the catalogue's LEGO structures is 9.6 mm, and no object is
# narrower than its thinnest part in any direction; pads whose contacts are closer than this
# have sunk more than 2 mm into each side of the object's compliant contact surface
# (``object_hydroelastic_modulus_Pa``), which a rigid LEGO brick would not allow: it squeezes
# out. Pile seed 55 at 1717c7f: the hand closed to hand_motor -0.029 rad on a pyramid's edge,
# the distal pads' contact centroids 3.3 mm apart (11 mm 0.16 s before; the spring joints at
# 0, read from the plant), and the robot reported it slipped out while the truth had it held.
SQUEEZE_MIN_GAP_M = 0.005


@dc.dataclass
class JointGains:
    """PD gains of one actuated joint: kp in N/m or N*m/rad, kd in N*s/m or N*m*s/rad."""
    kp: float = 1000.0
    kd: float = 20.0


def _default_gains():
    return {"arm_lift_joint": JointGains(1e5, 2e3), "arm_flex_joint": JointGains(1e4, 150.0),
            "arm_roll_joint": JointGains(2e3, 20.0), "wrist_flex_joint": JointGains(2e3, 20.0),
            "wrist_roll_joint": JointGains(2e3, 10.0), "head_pan_joint": JointGains(500.0, 10.0),
            "head_tilt_joint": JointGains(500.0, 10.0)}


@dc.dataclass
class DynamicStationConfig:
    """The dynamic-fidelity simulated station. Units are in the field names."""

    time_step_s: float = 0.002
    contact_model: str = "hydroelastic_with_fallback"
    discrete_contact_approximation: str = "lagged"
    camera: CameraConfig = dc.field(default_factory=head_camera_config)
    noise: DepthNoiseConfig = dc.field(default_factory=DepthNoiseConfig)
    # Update period of arm.state_measured, s (as the kinematic station's driver).
    state_period_s: float = 0.01
    # Update period of the controllers' set-point (JointCommandInterpolator), s.
    command_period_s: float = 0.004
    # Update period of base.odometry (the HSR's /hsrb/odom runs at 50 Hz), s.
    odometry_period_s: float = 0.02
    gains: dict[str, JointGains] = dc.field(default_factory=_default_gains)
    # The gripper: a soft PD on hand_motor_joint whose torque is clipped, so a close command
    # past the object squeezes it with at most hand_effort_limit_Nm.
    hand_kp_Nm_per_rad: float = 6.0
    hand_kd_Nms_per_rad: float = 0.08
    hand_effort_limit_Nm: float = 1.2
    # Objects: compliant hydroelastic boxes.
    object_hydroelastic_modulus_Pa: float = 2e6
    object_dissipation_s_per_m: float = 5.0
    friction_coefficient: float = 0.8
    robot_friction_coefficient: float = 1.0
    # A depth frame reuses the last clean render while every plant position is within this of
    # the render's (m, rad or quaternion components; station.depth_noise.DepthNoise
    # scene_tolerance): at a scan pose the arm moves 5-30 um between frames, far under the
    # depth noise, so a pose's frames share one render. 0: every frame rendered.
    render_reuse_tolerance: float = 1e-4

    def validate(self):
        if not 1e-4 <= self.time_step_s <= 0.01:
            raise ValueError(f"dynamic station time_step_s={self.time_step_s} must be in "
                             "[1e-4, 0.01] s")
        if self.discrete_contact_approximation not in ("sap", "similar", "lagged"):
            raise ValueError(f"discrete_contact_approximation "
                             f"{self.discrete_contact_approximation!r}: expected 'sap', "
                             "'similar' or 'lagged' (SAP-family: they enforce the HSR's mimic "
                             "couplings and joint locking)")
        if not self.time_step_s <= self.state_period_s <= 0.1:
            raise ValueError(f"state_period_s={self.state_period_s} must be in "
                             f"[time_step_s, 0.1] s")
        for name in self.gains:
            if name not in MEASURED_JOINTS[:NUM_BODY]:
                raise ValueError(f"gains for unknown joint {name!r}; expected some of "
                                 f"{MEASURED_JOINTS[:NUM_BODY]}")
        if not 0 < self.hand_effort_limit_Nm <= 100:
            raise ValueError(f"hand_effort_limit_Nm={self.hand_effort_limit_Nm} must be in "
                             "(0, 100] N*m")
        if not 0.0 <= self.render_reuse_tolerance <= 1e-3:
            raise ValueError(f"render_reuse_tolerance={self.render_reuse_tolerance} must be "
                             "in [0, 1e-3] (m or rad)")
        self.noise.validate()


@dc.dataclass
class StaticBox:
    """A welded box (table top, bin wall, floor): centre and size in the world, m."""
    name: str
    center_W: tuple
    size: tuple
    color: tuple = (0.6, 0.45, 0.3, 1.0)
    yaw_rad: float = 0.0


@dc.dataclass
class SceneObject:
    """A free object of the scene: plant model-instance name, model and true label."""
    name: str
    model: ObjectModel
    label: str


@dc.dataclass
class DynamicScene:
    """What the station contains besides the robot."""
    static_boxes: list
    objects: list


# ------------------------------------------------------------------------------------------
# Coarse collision geometry of compound objects
# ------------------------------------------------------------------------------------------

def _axis_aligned_box(part: Part, tol: float = 1e-6):
    """(lo, hi) in O of a box part whose axes are O's (up to axis permutation), else None."""
    if part.shape != "box":
        return None
    R = np.abs(part.X_OP.rotation().matrix())
    if not np.allclose(np.sort(R, axis=0)[-1], 1.0, atol=tol):
        return None
    half = R @ (0.5 * np.asarray(part.dims))
    c = part.X_OP.translation()
    return c - half, c + half


def coarse_collision_parts(obj: ObjectModel, *, small_part_m: float = SMALL_PART_M,
                           merge_tol_m: float = MERGE_TOLERANCE_M) -> list[Part]:
    """The parts of ``obj`` used as collision geometry in dynamic fidelity: parts no larger
    than ``small_part_m`` in every dimension (LEGO studs) are dropped, and axis-aligned boxes
    whose union is a box (within ``merge_tol_m``: bricks side by side or stacked, with their
    0.1 mm play) are merged, repeatedly. Other parts are kept as they are."""
    keep, boxes = [], []
    for p in obj.parts:
        if p.shape != "mesh" and np.max(2 * p.half_extents_P()) <= small_part_m:
            continue
        aabb = _axis_aligned_box(p)
        if aabb is None:
            keep.append(p)
        else:
            boxes.append(aabb)
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                (lo1, hi1), (lo2, hi2) = boxes[i], boxes[j]
                same = np.abs(lo1 - lo2) <= merge_tol_m
                same &= np.abs(hi1 - hi2) <= merge_tol_m
                if same.sum() != 2:
                    continue
                k = int(np.argmin(same))   # the one axis where they differ: must abut
                if abs(hi1[k] - lo2[k]) <= merge_tol_m or abs(hi2[k] - lo1[k]) <= merge_tol_m:
                    lo, hi = np.minimum(lo1, lo2), np.maximum(hi1, hi2)
                    boxes[i] = (lo, hi)
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    out = [Part("box", tuple(hi - lo), RigidTransform(0.5 * (lo + hi))) for lo, hi in boxes]
    return out + keep


def _object_inertia(obj: ObjectModel) -> SpatialInertia:
    density = obj.mass_kg / obj.volume_m3()
    inertia = None
    for part in obj.parts:
        m = density * part.volume_m3()
        if part.shape == "box":
            unit = UnitInertia.SolidBox(*part.dims)
        elif part.shape == "cylinder":
            unit = UnitInertia.SolidCylinder(part.dims[0], part.dims[1], [0, 0, 1])
        elif part.shape == "sphere":
            unit = UnitInertia.SolidSphere(part.dims[0])
        else:
            unit = UnitInertia.SolidBox(*(2 * part.half_extents_P()))
        M = SpatialInertia(m, np.zeros(3), unit).ReExpress(part.X_OP.rotation()).Shift(
            -part.X_OP.translation())
        if inertia is None:
            inertia = M
        else:
            inertia += M
    return inertia


def add_dynamic_object(plant: MultibodyPlant, obj: ObjectModel, name: str,
                       config: DynamicStationConfig):
    """Adds ``obj`` as one free rigid body: every part as a visual (the camera sees studs), the
    coarse parts as compliant-hydroelastic collision geometry. Returns the body."""
    instance = plant.AddModelInstance(name)
    body = plant.AddRigidBody(name, instance, _object_inertia(obj))
    for k, part in enumerate(coarse_collision_parts(obj)):
        props = ProximityProperties()
        AddContactMaterial(dissipation=config.object_dissipation_s_per_m,
                           friction=CoulombFriction(config.friction_coefficient,
                                                    config.friction_coefficient),
                           properties=props)
        AddCompliantHydroelasticProperties(
            resolution_hint=0.005, hydroelastic_modulus=config.object_hydroelastic_modulus_Pa,
            properties=props)
        plant.RegisterCollisionGeometry(body, part.X_OP, part.drake_shape(), f"{name}_c{k}",
                                        props)
    for k, part in enumerate(obj.parts):
        plant.RegisterVisualGeometry(body, part.X_OP, part.drake_shape(), f"{name}_v{k}",
                                     np.asarray(obj.color))
    return body


def _rigid_props(friction: float, size_m: float) -> ProximityProperties:
    """Rigid hydroelastic properties for a box of largest edge ``size_m``: a box's rigid
    surface mesh is exact at any resolution, so the coarsest one is used (a fine hint on a
    4 m floor would make hundreds of thousands of triangles)."""
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(friction, friction), properties=props)
    AddRigidHydroelasticProperties(resolution_hint=float(size_m), properties=props)
    return props


# ------------------------------------------------------------------------------------------
# Systems
# ------------------------------------------------------------------------------------------

class JointCommandInterpolator(LeafSystem):
    """The position controller's set-point: moves towards the commanded joint positions at no
    more than the joint velocity limits, and outputs the plant's PD desired state.

    .. pydrake_system::

        name: JointCommandInterpolator
        input_ports:
        - body_position_commanded
        - hand_position_commanded
        output_ports:
        - desired_state
        - setpoint

    Every ``period_s`` each of the 8 MEASURED_JOINTS set-points steps towards its command
    (clipped to the position limits) by at most ``velocity_limits * period_s``; its velocity is
    that step over the period. ``desired_state`` is [q_d; v_d] in the order of the plant's
    actuators (``actuator_order``: index into MEASURED_JOINTS for each actuator), as
    ``MultibodyPlant.get_desired_state_input_port`` wants; ``setpoint`` is [q_s (8), v_s (8)]
    over MEASURED_JOINTS. A NaN command raises ValueError naming the joint.

    The hand has a second mode, the HSR's grasp action: while ``hand_effort_commanded`` (N*m,
    optional, 0 when unconnected) is positive, the hand's set-point is held
    ``effort / hand_kp`` closed of its measured angle (from ``plant_state`` at
    ``hand_q_index``), so that the hand's PD applies that closing torque, whatever the fingers
    meet; the position command is ignored until the effort returns to 0.
    """

    def __init__(self, *, lower, upper, velocity_limits, actuator_order, period_s,
                 initial_q=None, num_plant_states=0, hand_q_index=-1, hand_kp=1.0):
        super().__init__()
        self._hand_q_index = int(hand_q_index)
        self._hand_kp = float(hand_kp)
        self.hand_effort_input = self.DeclareVectorInputPort("hand_effort_commanded", 1)
        self.plant_state_input = self.DeclareVectorInputPort("plant_state",
                                                             max(1, num_plant_states))
        self._lower, self._upper = np.asarray(lower, float), np.asarray(upper, float)
        self._vmax = np.asarray(velocity_limits, float)
        self._order = np.asarray(actuator_order, int)
        self._period = float(period_s)
        self.body_command_input = self.DeclareVectorInputPort("body_position_commanded",
                                                              NUM_BODY)
        self.hand_command_input = self.DeclareVectorInputPort("hand_position_commanded", 1)
        q0 = np.zeros(NUM_MEASURED) if initial_q is None else np.asarray(initial_q, float)
        self._xd = self.DeclareDiscreteState(BasicVector(
            np.concatenate([np.clip(q0, self._lower, self._upper), np.zeros(NUM_MEASURED)])))
        ticket = {self.discrete_state_ticket(self._xd)}
        self.desired_state_output = self.DeclareVectorOutputPort(
            "desired_state", 2 * len(self._order), self._calc_desired,
            prerequisites_of_calc=ticket)
        self.setpoint_output = self.DeclareStateOutputPort("setpoint", self._xd)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)

    def set_setpoint(self, context, q) -> None:
        """Puts the set-point at ``q`` (8,) with zero velocity (initialising a context)."""
        q = np.clip(np.asarray(q, float), self._lower, self._upper)
        context.get_mutable_discrete_state(self._xd).SetFromVector(
            np.concatenate([q, np.zeros(NUM_MEASURED)]))

    def _update(self, context, discrete_state):
        q = context.get_discrete_state(self._xd).get_value()[:NUM_MEASURED]
        cmd = np.concatenate([self.body_command_input.Eval(context),
                              self.hand_command_input.Eval(context)])
        bad = ~np.isfinite(cmd)
        if bad.any():
            raise ValueError(f"commanded position of {MEASURED_JOINTS[int(np.argmax(bad))]} "
                             f"is {cmd[bad][0]}")
        cmd = np.clip(cmd, self._lower, self._upper)
        step = np.clip(cmd - q, -self._vmax * self._period, self._vmax * self._period)
        x = np.concatenate([q + step, step / self._period])
        effort = (float(self.hand_effort_input.Eval(context)[0])
                  if self.hand_effort_input.HasValue(context) else 0.0)
        if not np.isfinite(effort) or effort < 0:
            raise ValueError(f"hand_effort_commanded is {effort}, expected a closing effort "
                             ">= 0 N*m (0: position control)")
        if effort > 0 and self._hand_q_index >= 0:
            hand = NUM_MEASURED - 1
            q_hand = float(self.plant_state_input.Eval(context)[self._hand_q_index])
            x[hand] = max(q_hand - effort / self._hand_kp, self._lower[hand] - 1.0)
            x[NUM_MEASURED + hand] = 0.0
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)

    def _calc_desired(self, context, output):
        x = context.get_discrete_state(self._xd).get_value()
        q, v = x[:NUM_MEASURED], x[NUM_MEASURED:]
        output.SetFromVector(np.concatenate([q[self._order], v[self._order]]))


class MeasuredStateSampler(LeafSystem):
    """arm.state_measured of the dynamic station: samples the plant's measured joints.

    .. pydrake_system::

        name: MeasuredStateSampler
        input_ports:
        - plant_state
        output_ports:
        - state_measured

    Every ``period_s`` the positions and velocities of the 8 MEASURED_JOINTS are read from the
    plant's state vector (``q_indices``, ``v_indices`` into it) and held with the sample time as
    the stamp: [q (8), v (8), stamp].
    """

    def __init__(self, *, num_plant_states, q_indices, v_indices, period_s, initial_q=None):
        super().__init__()
        self._qi, self._vi = np.asarray(q_indices, int), np.asarray(v_indices, int)
        self.plant_state_input = self.DeclareVectorInputPort("plant_state", num_plant_states)
        x0 = np.zeros(STATE_SIZE)
        if initial_q is not None:
            x0[:NUM_MEASURED] = initial_q
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self.state_output = self.DeclareStateOutputPort("state_measured", self._xd)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state):
        x = self.plant_state_input.Eval(context)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([x[self._qi], x[self._vi], [context.get_time()]]))


class SignalSampler(LeafSystem):
    """Samples chosen entries of a vector input every ``period_s`` and holds them with the
    sample time as the stamp: ``[u[indices], stamp]`` (base odometry and the gripper's
    measured state of the dynamic station, as the robot's drivers publish them).

    .. pydrake_system::

        name: SignalSampler
        input_ports:
        - u
        output_ports:
        - y
    """

    def __init__(self, *, input_size, indices, period_s, initial=None, names=("u", "y")):
        super().__init__()
        self._idx = np.asarray(indices, int)
        self.signal_input = self.DeclareVectorInputPort(names[0], int(input_size))
        x0 = np.zeros(len(self._idx) + 1)
        if initial is not None:
            x0[:len(self._idx)] = initial
        self._xd = self.DeclareDiscreteState(BasicVector(x0))
        self.sample_output = self.DeclareStateOutputPort(names[1], self._xd)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    def _update(self, context, discrete_state):
        u = self.signal_input.Eval(context)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            np.concatenate([u[self._idx], [context.get_time()]]))

    def set_initial(self, context, values, stamp_s: float) -> None:
        context.get_mutable_discrete_state(self._xd).SetFromVector(
            np.concatenate([np.asarray(values, float), [float(stamp_s)]]))


def collision_geometry_bodies(plant) -> dict:
    """{collision GeometryId: body index} over every body of the (finalized) plant, the
    world's (table, bins, floor) too: what an object rests on is as much HeldObjectTruth's
    business as what squeezes it."""
    return {gid: int(b.index()) for b in (plant.get_body(BodyIndex(i))
                                          for i in range(plant.num_bodies()))
            for gid in plant.GetCollisionGeometriesForBody(b)}


def squeezed_objects(sides: dict, touching: set, supported: set) -> set:
    """The objects squeezed between the fingers, from their contacts: ``sides`` {object:
    the fingers ("l", "r") that press it towards the other finger}, ``touching`` {frozenset
    of two objects in contact}, ``supported`` {objects touching anything but the fingers, the
    palm and other objects}.

    An object pressed by both fingers is squeezed. When none is, two or more objects that came
    up together, each pressed by one finger and pressed against each other, are: a group of
    objects in contact (all the objects that touch any of them), pressed by both fingers
    between them, none of them resting on anything else. (With the hand still down in the
    pile, the objects beside the fingers are part of the pile, which rests on the table.)"""
    both = {i for i, s in sides.items() if s >= {"l", "r"}}
    if both:
        return both
    linked: dict = {}
    for pair in touching:
        a, b = tuple(pair)
        linked.setdefault(a, set()).add(b)
        linked.setdefault(b, set()).add(a)
    out, seen = set(), set()
    for start in set(sides) | set(linked):
        if start in seen:
            continue
        group, todo = set(), [start]           # the objects in contact with it, all of them
        while todo:
            i = todo.pop()
            if i not in group:
                group.add(i)
                todo += list(linked.get(i, set()) - group)
        seen |= group
        if (len(group) > 1 and not group & supported
                and set().union(*(sides.get(i, set()) for i in group)) >= {"l", "r"}):
            out |= {i for i in group if i in sides}
    return out


def squeeze_gap_m(left_W, right_W, towards_r_W) -> float:
    """The widest distance along the closing axis (``towards_r_W``, a unit vector from the
    left finger towards the right one) from a left finger's contact point to a right one's, m:
    the width of what the pads hold between them (less what they sank into it)."""
    left = np.asarray(left_W, float).reshape(-1, 3) @ np.asarray(towards_r_W, float)
    right = np.asarray(right_W, float).reshape(-1, 3) @ np.asarray(towards_r_W, float)
    return float(right.max() - left.min())


class HeldObjectTruth(LeafSystem):
    """Ground truth for the cheat ports: which object is in the hand, and its pose in G.

    .. pydrake_system::

        name: HeldObjectTruth
        input_ports:
        - body_poses
        - contact_results (optional)
        output_ports:
        - X_GO
        - object_label
        - held_index

    The held object is the one squeezed between the fingers (``squeezed_objects`` on the
    plant's contact results): pressed by a link of each finger towards the other (the contact
    force on it within SQUEEZE_MAX_ANGLE_RAD of the closing axis and at least
    SQUEEZE_MIN_FORCE_N: not an object under closed fingers or at their outer faces; the two
    fingers' contacts at least SQUEEZE_MIN_GAP_M apart: not pressed through), or lifted
    together with another, each pressed by one finger (pile seed 54 at b31e5fb: an ell and a
    tower came up together and were reported held by nothing); of several, the one whose
    origin is nearest to the grasp centre (GRASP_CENTER_G). With the contact results connected
    and none squeezed, none is held: a miss is checked with the hand still down in the pile, where
    a neighbour's origin may lie within HELD_RADIUS_M of the grasp centre (pile seed 45 at
    2264bd7 named a pyramid held by an attempt whose fingers had closed on nothing, and the
    truth check failed). Without contact results, the nearest origin within HELD_RADIUS_M.
    (Nearest origin alone can name the wrong one when two objects come up together, or when a
    long object is held at one end next to another's centre.) With none, X_GO is identity and
    the label "".
    Simulation only: perception never reads these ports.
    """

    def __init__(self, plant, gripper_body, object_bodies, labels, *, finger_bodies=(),
                 geometry_bodies=None):
        """``finger_bodies``: (left links, right links) of the hand, each list starting at
        the finger's root (knuckle) link (ValueError for an empty one); ``geometry_bodies``:
        {collision GeometryId: body index} for hydroelastic contacts."""
        super().__init__()
        self._G = gripper_body.index()
        self._bodies = [b.index() for b in object_bodies]
        self._labels = list(labels)
        self._side = {}
        self._roots = {}
        for side, links in zip("lr", finger_bodies):
            if not links:
                raise ValueError(f"finger_bodies: no links for the {side!r} finger")
            self._roots[side] = int(links[0].index())
            for b in links:
                self._side[int(b.index())] = side
        self._geometry_bodies = dict(geometry_bodies or {})
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.contact_results_input = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate())
        self.X_GO_output = self.DeclareAbstractOutputPort(
            "X_GO", lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(self.held(c)[1]))
        self.label_output = self.DeclareAbstractOutputPort(
            "object_label", lambda: AbstractValue.Make(""),
            lambda c, o: o.set_value(self.held(c)[2]))
        self.held_index_output = self.DeclareVectorOutputPort(
            "held_index", 1, lambda c, o: o.SetAtIndex(0, self.held(c)[0]))

    def _sees_contacts(self, context) -> bool:
        """Whether the fingers' contacts are known (finger links given, contact results
        connected)."""
        return bool(self._side) and self.contact_results_input.HasValue(context)

    def squeezed(self, context) -> set:
        """Indices of the objects squeezed between the fingers (``squeezed_objects`` on the
        contact results)."""
        if not self._sees_contacts(context):
            return set()
        cr = self.contact_results_input.Eval(context)
        index = {int(b): i for i, b in enumerate(self._bodies)}
        inward = self._closing_directions_W(context)
        cos_max = np.cos(SQUEEZE_MAX_ANGLE_RAD)
        sides: dict = {}
        points: dict = {}               # (object, side): the squeezing contacts' points in W
        touching: set = set()
        supported: set = set()

        def note(a, b, f_b_W, p_W):
            """Bodies a and b in contact at p_W; f_b_W: the contact's force on b (on a:
            -f_b_W)."""
            if a is None or b is None:
                # A geometry of no known body against an object: something it rests on.
                known = a if b is None else b
                if known is not None and int(known) in index:
                    supported.add(index[int(known)])
                return
            a, b = int(a), int(b)
            if a in index and b in index:
                touching.add(frozenset((index[a], index[b])))
                return
            for x, y, f in ((a, b, -f_b_W), (b, a, f_b_W)):
                if x not in index:
                    continue
                if y in self._side:
                    side = self._side[y]
                    along = float(f @ inward[side])
                    if along >= SQUEEZE_MIN_FORCE_N and along > cos_max * np.linalg.norm(f):
                        sides.setdefault(index[x], set()).add(side)
                        points.setdefault((index[x], side), []).append(p_W)
                elif y != int(self._G):
                    supported.add(index[x])      # the table, a bin, the floor, ...

        for k in range(cr.num_point_pair_contacts()):
            info = cr.point_pair_contact_info(k)
            note(info.bodyA_index(), info.bodyB_index(), np.asarray(info.contact_force()),
                 np.asarray(info.contact_point()))
        for k in range(cr.num_hydroelastic_contacts()):
            info = cr.hydroelastic_contact_info(k)
            surface = info.contact_surface()
            # F_Ac_W is the force on the body of geometry M.
            note(self._geometry_bodies.get(surface.id_M()),
                 self._geometry_bodies.get(surface.id_N()),
                 -np.asarray(info.F_Ac_W().translational()), np.asarray(surface.centroid()))
        for i, got in list(sides.items()):
            if got >= {"l", "r"} and squeeze_gap_m(points[i, "l"], points[i, "r"],
                                                   inward["l"]) < SQUEEZE_MIN_GAP_M:
                del sides[i]                 # pressed through, not held (SQUEEZE_MIN_GAP_M)
        return squeezed_objects(sides, touching, supported)

    def _closing_directions_W(self, context) -> dict:
        """{side: unit vector in W along the gripper's closing axis y_G, from that finger
        towards the other}, the sides told apart by the y_G of their root links (the first of
        each side's finger_bodies: the knuckle, fixed on the palm's side whatever the hand's
        angle; the HSR's distal links cross y_G = 0 when the hand closes past -0.78 rad)."""
        poses = self.body_poses_input.Eval(context)
        X_WG = poses[int(self._G)]
        X_GW = X_WG.inverse()
        y = {side: X_GW.multiply(poses[b].translation())[1] for side, b in self._roots.items()}
        y_W = X_WG.rotation().matrix()[:, 1]
        towards_r = 1.0 if y["r"] >= y["l"] else -1.0
        return {"l": towards_r * y_W, "r": -towards_r * y_W}

    def held(self, context):
        """(index into the objects or -1, X_GO, label)."""
        poses = self.body_poses_input.Eval(context)
        X_WG = poses[int(self._G)]
        X_GW = X_WG.inverse()
        candidates = self.squeezed(context)
        if not candidates and self._sees_contacts(context):
            return -1, RigidTransform(), ""
        best, best_d = -1, (np.inf if candidates else HELD_RADIUS_M)
        for i, b in enumerate(self._bodies):
            if candidates and i not in candidates:
                continue
            d = np.linalg.norm(X_GW.multiply(poses[int(b)].translation()) - GRASP_CENTER_G)
            if d < best_d:
                best, best_d = i, d
        if best < 0:
            return -1, RigidTransform(), ""
        return best, X_GW @ poses[int(self._bodies[best])], self._labels[best]


class BaseHolder:
    """The omni base's drive: holds the planar base (x, y, yaw) at the commanded pose (the
    station's ``base.pose_commanded`` input, the HSR's omni_base_controller) as a linear
    spring-damper applied through the plant's generalized-force input, built from Drake's C++
    systems (it is evaluated at every time step):

        generalized_force = -K_p (q_b - q_ref) - K_d v_b   on the base's three coordinates,

    i.e. MatrixGain(-[K_p, K_d] selection) on the plant state plus MatrixGain(K_p) on the
    reference (``reference_input``)."""

    def __init__(self, builder, *, num_plant_states, num_velocities, q_indices, v_indices,
                 kp=(2e4, 2e4, 2e3), kd=(500.0, 500.0, 50.0)):
        self.q_indices = np.asarray(q_indices, int)
        self.v_indices = np.asarray(v_indices, int)
        nq = num_plant_states - num_velocities
        K = np.zeros((num_velocities, num_plant_states))
        R = np.zeros((num_velocities, 3))
        for k in range(3):
            K[self.v_indices[k], self.q_indices[k]] = -kp[k]
            K[self.v_indices[k], nq + self.v_indices[k]] = -kd[k]
            R[self.v_indices[k], k] = kp[k]
        self.state_gain = builder.AddNamedSystem("base_holder_state_gain", MatrixGain(K))
        ref_gain = builder.AddNamedSystem("base_holder_reference_gain", MatrixGain(R))
        self.adder = builder.AddNamedSystem("base_holder_sum", Adder(2, num_velocities))
        builder.Connect(self.state_gain.get_output_port(), self.adder.get_input_port(0))
        builder.Connect(ref_gain.get_output_port(), self.adder.get_input_port(1))
        self.reference_input = ref_gain.get_input_port()
        self.plant_state_input = self.state_gain.get_input_port()
        self.force_output = self.adder.get_output_port()


# ------------------------------------------------------------------------------------------
# The station
# ------------------------------------------------------------------------------------------

@dc.dataclass
class DynamicStation:
    """The built dynamic station and its handles. ``plant`` is the simulation's plant:
    perception must never read it (ground truth and tests only)."""

    diagram: object
    plant: MultibodyPlant
    scene_graph: object
    hsr_instance: object
    object_bodies: list
    scene: DynamicScene
    interpolator: JointCommandInterpolator
    sampler: MeasuredStateSampler
    sensor: RgbdSensor
    noise: DepthNoise
    truth: HeldObjectTruth
    base_holder: BaseHolder
    odometry: SignalSampler
    hand_sampler: SignalSampler
    camera_info: object
    coupling: HsrCoupling
    config: DynamicStationConfig
    # The weight-cancelling forces of sleeping objects (station.sleep; none sleep unless a
    # station.sleep.ObjectSleep puts them to sleep).
    sleep_forces: SleepingObjectForces | None = None

    def initialize(self, root_context, *, q_measured=None, object_poses=None,
                   plant_state=None, base_pose=(0.0, 0.0, 0.0), setpoint_q=None):
        """Sets a fresh ``root_context`` (of ``diagram`` or a Diagram containing it): the
        robot at ``q_measured`` (8,) with the couplings applied and at rest, the base at
        ``base_pose`` (x, y, yaw), the objects at ``object_poses`` (list of RigidTransform);
        or the whole plant state ``plant_state`` [q; v] copied from another context of an
        identical station. The controller's set-point and the measured states (joints,
        odometry, hand) start at the robot's joints (connect ``base.pose_commanded`` to a
        source that starts at ``base_pose``) (the set-point at ``setpoint_q`` when
        given: e.g. a hand command that keeps squeezing a held object)."""
        plant_ctx = self.plant.GetMyMutableContextFromRoot(root_context)
        if plant_state is not None:
            self.plant.SetPositionsAndVelocities(plant_ctx, plant_state)
            q_full = self.plant.GetPositions(plant_ctx)
            q_measured = q_full[self.coupling.measured_indices]
            base_pose = q_full[self.base_holder.q_indices]
        else:
            q_full = self.coupling.full_positions(q_measured,
                                                  self.plant.GetPositions(plant_ctx))
            q_full[self.base_holder.q_indices] = base_pose
            self.plant.SetPositions(plant_ctx, q_full)
            self.plant.SetVelocities(plant_ctx, np.zeros(self.plant.num_velocities()))
            for body, X in zip(self.object_bodies, object_poses or []):
                self.plant.SetFreeBodyPose(plant_ctx, body, X)
        q_measured = np.clip(q_measured, self.coupling.q_lower, self.coupling.q_upper)
        t = root_context.get_time()
        self.odometry.set_initial(self.odometry.GetMyMutableContextFromRoot(root_context),
                                  np.r_[base_pose, np.zeros(3)], t)
        self.hand_sampler.set_initial(self.hand_sampler.GetMyMutableContextFromRoot(
            root_context), [q_measured[-1], 0.0, 0.0], t)
        self.interpolator.set_setpoint(self.interpolator.GetMyMutableContextFromRoot(
            root_context), q_measured if setpoint_q is None else setpoint_q)
        sampler_ctx = self.sampler.GetMyMutableContextFromRoot(root_context)
        x = np.zeros(STATE_SIZE)
        x[:NUM_MEASURED] = q_measured
        x[-1] = root_context.get_time()
        sampler_ctx.get_mutable_discrete_state(0).SetFromVector(x)

    def object_poses(self, root_context) -> list:
        plant_ctx = self.plant.GetMyContextFromRoot(root_context)
        return [self.plant.EvalBodyPoseInWorld(plant_ctx, b) for b in self.object_bodies]


def _set_robot_contact(plant, scene_graph, hsr, config):
    """The hand's collision boxes are rigid hydroelastic (patch contact: torsional
    friction), the rest of the robot stays point contact; the robot's friction is set and
    its self-collisions are filtered."""
    inspector = scene_graph.model_inspector()
    robot_geoms = []
    for body_index in plant.GetBodyIndices(hsr):
        body = plant.get_body(body_index)
        for gid in plant.GetCollisionGeometriesForBody(body):
            robot_geoms.append(gid)
            props = ProximityProperties(inspector.GetProximityProperties(gid))
            if body.name() in GRIPPER_BODIES:
                shape = inspector.GetShape(gid)
                hint = max(shape.width(), shape.depth(), shape.height()) if isinstance(
                    shape, Box) else 0.01
                AddRigidHydroelasticProperties(resolution_hint=hint, properties=props)
            if props.HasProperty("material", "coulomb_friction"):
                props.UpdateProperty("material", "coulomb_friction", CoulombFriction(
                    config.robot_friction_coefficient, config.robot_friction_coefficient))
            else:
                props.AddProperty("material", "coulomb_friction", CoulombFriction(
                    config.robot_friction_coefficient, config.robot_friction_coefficient))
            scene_graph.AssignRole(plant.get_source_id(), gid, props, RoleAssign.kReplace)
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeWithin(GeometrySet(robot_geoms)))


def _add_odometry_and_hand_samplers(builder, plant, hsr, base_joint, order, config):
    """base.odometry (x, y, yaw, vx, vy, wz, stamp at 50 Hz, as /hsrb/odom) and
    hand.state_measured (the hand's angle, speed and motor effort, as joint_states)."""
    nq = plant.num_positions()
    nx = nq + plant.num_velocities()
    hand_q = plant.GetJointByName("hand_motor_joint", hsr).position_start()
    bq, bv = base_joint.position_start(), nq + base_joint.velocity_start()
    odometry = builder.AddNamedSystem("base_odometry", SignalSampler(
        input_size=nx, indices=[bq, bq + 1, bq + 2, bv, bv + 1, bv + 2],
        period_s=config.odometry_period_s, names=("plant_state", "odometry")))
    builder.Connect(plant.get_state_output_port(), odometry.signal_input)
    # The hand's measured angle, speed and the effort its motor applies (joint_states).
    hand_actuator = order.index(NUM_MEASURED - 1)
    n_act = len(order)
    hand_mux = builder.AddNamedSystem("hand_signals", Multiplexer([nx, n_act]))
    builder.Connect(plant.get_state_output_port(), hand_mux.get_input_port(0))
    builder.Connect(plant.get_net_actuation_output_port(hsr), hand_mux.get_input_port(1))
    hand_sampler = builder.AddNamedSystem("hand_state_sampler", SignalSampler(
        input_size=nx + n_act, indices=[hand_q, nq + plant.GetJointByName(
            "hand_motor_joint", hsr).velocity_start(), nx + hand_actuator],
        period_s=config.state_period_s, names=("signals", "hand_state")))
    builder.Connect(hand_mux.get_output_port(0), hand_sampler.signal_input)
    return odometry, hand_sampler


def MakeDynamicStation(*, scene: DynamicScene, config: DynamicStationConfig | None = None,
                       initial_q=None, name="dynamic_station") -> DynamicStation:
    """Builds the dynamic station: the HSR (base at the world origin), the scene's static boxes
    and free objects. Exports ``station.STATION_PORTS``, the cheat ports ``X_GO`` and
    ``object_label``, and ``body_poses``, ``plant_state``, ``query_object`` (ground truth)."""
    config = config or DynamicStationConfig()
    config.validate()
    builder = DiagramBuilder()
    plant_config = MultibodyPlantConfig(
        time_step=config.time_step_s, contact_model=config.contact_model,
        discrete_contact_approximation=config.discrete_contact_approximation)
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    hsr = add_hsr(plant)
    plant.mutable_gravity_field().set_enabled(hsr, False)
    base_joint = plant.GetJointByName(BASE_JOINT, hsr)
    base_joint.set_default_damping_vector([2e3, 2e3, 200.0])
    for side in FINGER_SIDES:
        spring = plant.GetJointByName(f"hand_{side}_spring_proximal_joint", hsr)
        spring.set_position_limits([0.0], [0.0])

    world = plant.world_body()
    for box in scene.static_boxes:
        X = RigidTransform(RotationMatrix.MakeZRotation(box.yaw_rad), np.asarray(box.center_W))
        plant.RegisterCollisionGeometry(world, X, Box(*box.size), box.name,
                                        _rigid_props(config.friction_coefficient,
                                                     max(box.size)))
        plant.RegisterVisualGeometry(world, X, Box(*box.size), box.name + "_visual",
                                     np.asarray(box.color))
    bodies = [add_dynamic_object(plant, o.model, o.name, config) for o in scene.objects]

    # Actuators: PD inside SAP; the hand's torque is clipped (the grip force).
    # (GetJointActuatorIndices(model_instance) is empty before Finalize: use all of them.)
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_mutable_joint_actuator(index)
        if actuator.model_instance() != hsr:
            continue
        joint = actuator.joint().name()
        if joint == "hand_motor_joint":
            actuator.set_controller_gains(PdControllerGains(
                p=config.hand_kp_Nm_per_rad, d=config.hand_kd_Nms_per_rad))
            actuator.set_effort_limit(config.hand_effort_limit_Nm)
        else:
            g = config.gains.get(joint, JointGains())
            actuator.set_controller_gains(PdControllerGains(p=g.kp, d=g.kd))
    plant.Finalize()

    _set_robot_contact(plant, scene_graph, hsr, config)

    cam = config.camera
    camera_body = plant.GetBodyByName(CAMERA_FRAME, hsr)
    # The camera renders from a SceneGraph of its own (station.render_scene: the plant's
    # SceneGraph would move every VTK actor at every plant step).
    render_graph, render_frames = add_render_scene(
        builder, plant, scene_graph, renderer_name=cam.renderer_name,
        render_engine=MakeRenderEngineVtk(RenderEngineVtkParams()), extra_bodies=[camera_body])

    coupling = HsrCoupling(plant, hsr)
    lower, upper, vmax = measured_joint_limits(plant, hsr)
    order = [MEASURED_JOINTS.index(plant.get_joint_actuator(i).joint().name())
             for i in plant.GetJointActuatorIndices(hsr)]
    q0 = np.zeros(NUM_MEASURED) if initial_q is None else np.asarray(initial_q, float)
    nq = plant.num_positions()
    nx = nq + plant.num_velocities()
    hand_q = plant.GetJointByName("hand_motor_joint", hsr).position_start()
    interpolator = builder.AddNamedSystem("joint_command_interpolator", JointCommandInterpolator(
        lower=lower, upper=upper, velocity_limits=vmax, actuator_order=order,
        period_s=config.command_period_s, initial_q=q0, num_plant_states=nx,
        hand_q_index=hand_q, hand_kp=config.hand_kp_Nm_per_rad))
    builder.Connect(interpolator.desired_state_output, plant.get_desired_state_input_port(hsr))
    builder.Connect(plant.get_state_output_port(), interpolator.plant_state_input)

    q_idx = [plant.GetJointByName(n, hsr).position_start() for n in MEASURED_JOINTS]
    v_idx = [nq + plant.GetJointByName(n, hsr).velocity_start() for n in MEASURED_JOINTS]
    sampler = builder.AddNamedSystem("measured_state_sampler", MeasuredStateSampler(
        num_plant_states=nq + plant.num_velocities(), q_indices=q_idx, v_indices=v_idx,
        period_s=config.state_period_s, initial_q=q0))
    builder.Connect(plant.get_state_output_port(), sampler.plant_state_input)

    base_holder = BaseHolder(
        builder, num_plant_states=nq + plant.num_velocities(),
        num_velocities=plant.num_velocities(),
        q_indices=np.arange(base_joint.position_start(), base_joint.position_start() + 3),
        v_indices=np.arange(base_joint.velocity_start(), base_joint.velocity_start() + 3))
    builder.Connect(plant.get_state_output_port(), base_holder.plant_state_input)
    builder.Connect(base_holder.force_output, plant.get_applied_generalized_force_input_port())
    sleep_forces = builder.AddNamedSystem("sleeping_object_forces",
                                          SleepingObjectForces(plant, bodies))
    builder.Connect(sleep_forces.forces_output, plant.get_applied_spatial_force_input_port())
    odometry, hand_sampler = _add_odometry_and_hand_samplers(builder, plant, hsr, base_joint,
                                                             order, config)

    color_camera, depth_camera = cam.MakeCameras()
    sensor = builder.AddNamedSystem("head_rgbd", RgbdSensor(
        parent_id=render_frames[int(camera_body.index())],
        X_PB=RigidTransform(), color_camera=color_camera, depth_camera=depth_camera))
    builder.Connect(render_graph.get_query_output_port(), sensor.query_object_input_port())
    info = depth_camera.core().intrinsics()
    noise_config = dc.replace(config.noise, min_depth_m=cam.z_near, max_depth_m=cam.z_far)
    noise = builder.AddNamedSystem("depth_noise", DepthNoise(
        noise_config, info, scene_positions_size=nq,
        scene_tolerance=config.render_reuse_tolerance))
    builder.Connect(sensor.depth_image_32F_output_port(), noise.depth_image_input)
    if config.render_reuse_tolerance > 0:
        positions = builder.AddNamedSystem("plant_positions", Demultiplexer([nq, nx - nq]))
        builder.Connect(plant.get_state_output_port(), positions.get_input_port(0))
        builder.Connect(positions.get_output_port(0), noise.scene_positions_input)
    clock = builder.AddNamedSystem("depth_clock", ClockStamp())
    fingers = tuple([plant.GetBodyByName(f"hand_{side}_{part}_link", hsr) for part in
                     ("proximal", "spring_proximal", "mimic_distal", "distal")
                     if plant.HasBodyNamed(f"hand_{side}_{part}_link", hsr)]
                    for side in ("l", "r"))
    truth = builder.AddNamedSystem("held_object_truth", HeldObjectTruth(
        plant, plant.GetBodyByName(GRIPPER_FRAME, hsr), bodies,
        [o.label for o in scene.objects], finger_bodies=fingers,
        geometry_bodies=collision_geometry_bodies(plant)))
    builder.Connect(plant.get_body_poses_output_port(), truth.body_poses_input)
    builder.Connect(plant.get_contact_results_output_port(), truth.contact_results_input)

    ports.export_body_command_inputs(builder, interpolator.body_command_input)
    builder.ExportInput(interpolator.hand_command_input, ports.HAND_POSITION_COMMANDED)
    builder.ExportInput(interpolator.hand_effort_input, ports.HAND_EFFORT_COMMANDED)
    builder.ExportInput(base_holder.reference_input, ports.BASE_POSE_COMMANDED)
    builder.ExportOutput(sampler.state_output, ports.ARM_STATE_MEASURED)
    builder.ExportOutput(noise.get_output_port(0), ports.DEPTH_IMAGE)
    builder.ExportOutput(clock.get_output_port(0), ports.DEPTH_STAMP)
    builder.ExportOutput(odometry.sample_output, ports.BASE_ODOMETRY)
    builder.ExportOutput(hand_sampler.sample_output, ports.HAND_STATE_MEASURED)
    # Ground truth (simulation only; see station.SIM_ONLY_PORTS).
    builder.ExportOutput(truth.X_GO_output, ports.CHEAT_X_GO)
    builder.ExportOutput(truth.label_output, ports.CHEAT_LABEL)
    builder.ExportOutput(truth.held_index_output, ports.TRUTH_HELD_OBJECT)
    builder.ExportOutput(plant.get_body_poses_output_port(), ports.TRUTH_BODY_POSES)
    builder.ExportOutput(plant.get_body_spatial_velocities_output_port(),
                         ports.TRUTH_BODY_VELOCITIES)
    builder.ExportOutput(plant.get_state_output_port(), ports.TRUTH_PLANT_STATE)
    builder.ExportOutput(scene_graph.get_query_output_port(), ports.QUERY_OBJECT)
    diagram = builder.Build()
    diagram.set_name(name)
    return DynamicStation(diagram, plant, scene_graph, hsr, bodies, scene, interpolator,
                          sampler, sensor, noise, truth, base_holder, odometry, hand_sampler,
                          info, coupling, config, sleep_forces)
