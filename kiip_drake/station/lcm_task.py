"""The LCM station's task ports (``station.TASK_PORTS`` beyond the scan's), over LCM channels
with Drake's lcmtypes (channel names in ``LcmStationConfig``; the defaults below). The ROS
station (``station.ros_task``) does the same over the HSR's topics; both run the shared
receiver (``station.task_receiver``: the same step, timeouts and fault texts but for the
names of the channels).

Drake has no lcmtype for a mobile base or a grasp action. Every message is therefore an
``lcmt_robot_state`` (values by name, so a missing or misnamed value is a named fault, not a
silent mix-up) or, for the base goal, an ``lcmt_robot_plan`` (Drake's joint trajectory).
A name ``<joint>`` is that joint's position, ``<joint>.velocity`` its velocity and
``<joint>.effort`` its effort (N*m for the hand). Station -> robot:

* ``HSR_BASE_COMMAND`` (``base_command_channel``), ``lcmt_robot_plan``: utime = when it was
  sent (the station's wall clock, us), one state whose joint_name are ``base_joints`` (odom_x,
  odom_y, odom_t: the omni base controller's virtual joints) with the goal x, y (m) and yaw
  (rad, unwrapped to within pi of the odometry's) in the odometry frame, and whose utime is the
  goal's time_from_start (us; from the distance to go at ``trajectory_speed_fraction`` of
  ``base_speed_mps`` / ``base_yaw_rate_radps``). Re-sent every ``command_period_s`` while
  ``base.pose_commanded`` is connected, nothing before the first odometry;
* ``HSR_GRIPPER_EFFORT`` (``grasp_command_channel``), ``lcmt_robot_state``: a grasp goal.
  utime = the goal's id (the station's wall clock in us when it was sent, strictly increasing),
  one value ``hand_motor_joint.effort`` = ``grasp_effort_sign`` * hand.effort_commanded (the
  HSR closes on a negative effort). Sent once when hand.effort_commanded becomes positive or
  changes; an effort of 0 with a goal's id cancels that goal (sent when the port goes back to
  0 before the goal's result);
* ``HSR_GRIPPER_COMMAND`` (the scan's ``gripper_command_channel``), ``lcmt_robot_state`` of
  ``hand_motor_joint``: hand.position_commanded every ``command_period_s``, except while a grasp
  goal is held (the grasp has the hand).

Robot -> station:

* ``HSR_BASE_ODOMETRY`` (``odometry_channel``), ``lcmt_robot_state``: utime = the
  measurement's stamp (us), values ``odom_x``, ``odom_y``, ``odom_t`` and their
  ``.velocity`` (the virtual joints' rates: the velocity in the odometry frame) ->
  ``base.odometry`` [x, y, yaw, vx, vy, wz, stamp s];
* ``HSR_GRIPPER_STATE`` (``hand_state_channel``), ``lcmt_robot_state``: utime = stamp,
  values ``hand_motor_joint``, ``hand_motor_joint.velocity``, ``hand_motor_joint.effort`` (the
  robot's sign) -> ``hand.state_measured`` [q, v, effort, stamp s];
* ``HSR_GRIPPER_GRASP_STATUS`` (``grasp_status_channel``), ``lcmt_robot_state``: utime = the
  id of the goal it is about (0: none yet, a heartbeat), values ``status`` (actionlib's
  GoalStatus code: 1 ACTIVE, 2 PREEMPTED, 3 SUCCEEDED, 4 ABORTED, 5 REJECTED), and with a
  final status ``hand_motor_joint.effort`` (the effort reached, robot's sign) and ``stalled``
  (1: the fingers stopped on an object, 0: they did not). The robot answers a goal with ACTIVE
  when it takes it and with the final status when it ends.

Named faults on ``station.fault`` (the first of the stamp matcher's and these,
``station (lcm): ...``): no odometry within ``odometry_startup_timeout_s`` of start or for
``odometry_timeout_s``; a grasp goal the robot does not acknowledge within
``grasp_answer_timeout_s`` (no status ever, or none for that goal), or that has no result
within ``grasp_result_timeout_s``, or that the robot rejects; a base pose commanded and held
that the odometry does not reach (within ``base_goal_tolerance_m`` / ``_rad``) by
``base_goal_time_factor`` times its goal's duration plus ``base_goal_slack_s``; a negative or
NaN effort; a message that does not decode, lacks a value by name, or holds NaN or inf.
After a fault the base is held where the odometry last put it (the grasp is left as it is);
``safe_stop(root_context)`` also holds the arm and head where they were last measured.

LCM is not reliable over udpm: a lost goal becomes the "not answered" fault, and a lost cancel
is overtaken by the gripper's position command, which the robot must let take the hand over.
The station's handlers run when its LcmInterfaceSystem pumps the DrakeLcm, once per step.
"""

from __future__ import annotations

import collections
import dataclasses as dc
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake import lcmt_robot_plan, lcmt_robot_state

from kiip_drake.robot import BODY_JOINTS
from kiip_drake.station.lcm import (EFFORT, VELOCITY, LcmStationConfig, add_lcm_scan_systems,
                                    encode_hand_state, encode_robot_state)
from kiip_drake.station.stamp_matching import (HardwareStation, StationInputError,
                                               positions_by_name)
from kiip_drake.station.task_receiver import (ABORTED, ACTIVE, PREEMPTED, REJECTED,
                                              STATUS_NAMES, SUCCEEDED, FaultWording,
                                              TaskBridge, export_task_ports)
from kiip_drake.systems.joint_state import split_state

STATUS, STALLED = "status", "stalled"
RECALLED, LOST = 8, 9
# The statuses that end a goal (and carry its result).
FINAL_STATUSES = frozenset({PREEMPTED, SUCCEEDED, ABORTED, REJECTED, RECALLED, LOST})


def lcm_wording(config: LcmStationConfig) -> FaultWording:
    """The LCM station's fault texts: its channels."""
    return FaultWording(
        station="station (lcm)", odometry=f"odometry on {config.odometry_channel}",
        grasp=f"grasp command on {config.grasp_command_channel}",
        no_server=f"no grasp status ever received on {config.grasp_status_channel}",
        not_listed=f"the robot's grasp status on {config.grasp_status_channel} never named it",
        rejected_by="the robot")


# --- message codecs ---------------------------------------------------------------------------

def values_by_name(msg, wanted, what: str) -> np.ndarray:
    """The values named ``wanted`` of an lcmt_robot_state; StationInputError naming the
    missing names, or the NaN / inf ones."""
    if msg.num_joints != len(msg.joint_name) or msg.num_joints != len(msg.joint_position):
        raise StationInputError(f"{what}: num_joints {msg.num_joints} but {len(msg.joint_name)}"
                                f" names and {len(msg.joint_position)} values")
    values = positions_by_name(msg.joint_name, msg.joint_position, wanted, what)
    bad = {n: float(v) for n, v in zip(wanted, values) if not math.isfinite(v)}
    if bad:
        raise StationInputError(f"{what} has non-finite values {bad}")
    return values


def encode_base_goal(utime: int, joints, positions, duration_s: float) -> lcmt_robot_plan:
    point = encode_robot_state(round(duration_s * 1e6), joints, positions)
    msg = lcmt_robot_plan()
    msg.utime, msg.num_states, msg.plan = int(utime), 1, [point]
    return msg


def decode_base_goal(msg, joints, what: str):
    """(positions, duration_s) of an lcmt_robot_plan's last state over ``joints``."""
    if msg.num_states < 1 or len(msg.plan) < msg.num_states:
        raise StationInputError(f"{what}: a base goal needs at least one state, got "
                                f"num_states {msg.num_states} and {len(msg.plan)} states")
    point = msg.plan[msg.num_states - 1]
    return list(values_by_name(point, joints, what)), point.utime * 1e-6


def encode_odometry(stamp_s, joints, x, y, yaw, vx, vy, wz) -> lcmt_robot_state:
    names = list(joints) + [j + VELOCITY for j in joints]
    return encode_robot_state(round(stamp_s * 1e6), names, [x, y, yaw, vx, vy, wz])


def decode_odometry(msg, joints, what: str) -> np.ndarray:
    """-> [x, y, yaw, vx, vy, wz, stamp s]."""
    values = values_by_name(msg, list(joints) + [j + VELOCITY for j in joints], what)
    return np.r_[values, msg.utime * 1e-6]


def decode_hand_state(msg, joint, what: str) -> np.ndarray:
    """-> [q, v, effort, stamp s]."""
    values = values_by_name(msg, [joint, joint + VELOCITY, joint + EFFORT], what)
    return np.r_[values, msg.utime * 1e-6]


def encode_grasp_command(goal_utime: int, joint, effort) -> lcmt_robot_state:
    return encode_robot_state(goal_utime, [joint + EFFORT], [effort])


def encode_grasp_status(goal_utime: int, joint, status: int, effort=math.nan,
                        stalled=False) -> lcmt_robot_state:
    if status not in FINAL_STATUSES:
        return encode_robot_state(goal_utime, [STATUS], [status])
    return encode_robot_state(goal_utime, [STATUS, joint + EFFORT, STALLED],
                              [status, effort, float(bool(stalled))])


def decode_grasp_status(msg, joint, what: str, goal_id_of) -> tuple:
    """A task_receiver grasp event: ("status", [(goal_id, status)]), ("status", []) for a
    heartbeat before any goal, or ("result", goal_id, status, effort, stalled) for a final
    status. ``goal_id_of(utime)`` names the station's goal of that id."""
    status = values_by_name(msg, [STATUS], what)[0]
    if status != int(status) or not 0 <= status < len(STATUS_NAMES):
        raise StationInputError(f"{what} has status {status}; expected an actionlib "
                                f"GoalStatus code 0..{len(STATUS_NAMES) - 1}")
    status = int(status)
    if msg.utime == 0:
        return ("status", [])
    goal_id = goal_id_of(msg.utime)
    if status not in FINAL_STATUSES:
        return ("status", [(goal_id, status)])
    effort, stalled = values_by_name(msg, [joint + EFFORT, STALLED], what)
    if stalled not in (0.0, 1.0):
        raise StationInputError(f"{what} has stalled = {stalled}; expected 0 or 1")
    return ("result", goal_id, status, float(effort), bool(stalled))


def _decoder(channel, lcm_type, decode, sink, errors, closed):
    """An LCM handler: decodes ``lcm_type`` bytes with ``decode(msg, what)`` into ``sink``;
    anything malformed becomes a named error in ``errors``."""
    what = f"{lcm_type.__name__} on {channel}"

    def handle(data):
        if closed():
            return
        try:
            msg = lcm_type.decode(data)
        except Exception as e:  # noqa: BLE001 -- a malformed message must become a fault
            errors.append(f"undecodable message on {channel} (expected {lcm_type.__name__}): "
                          f"{type(e).__name__}: {e}")
            return
        try:
            sink.append(decode(msg, what))
        except StationInputError as e:
            errors.append(str(e))
    return handle


# --- the station's side -----------------------------------------------------------------------

class LcmTaskInterface:
    """The task ports' transport over LCM (a ``task_receiver`` source): subscribes the
    odometry, hand state and grasp status channels on ``lcm``, decoding into queues; publishes
    base goals and grasp goals and cancels. ``grasp_engaged`` is set by the bridge."""

    def __init__(self, lcm, config: LcmStationConfig):
        self._lcm, self._config = lcm, config
        self._odometry, self._hands, self._events, self._errors = (
            collections.deque() for _ in range(4))
        self._goal_ids = {}       # utime -> the station's goal id
        self._utimes = {}         # goal id -> utime
        self._last_utime = 0
        self._closed = False
        self.grasp_engaged = False
        closed = lambda: self._closed  # noqa: E731
        c = config
        for channel, lcm_type, decode, sink in (
                (c.odometry_channel, lcmt_robot_state,
                 lambda m, w: decode_odometry(m, c.base_joints, w), self._odometry),
                (c.hand_state_channel, lcmt_robot_state,
                 lambda m, w: decode_hand_state(m, c.hand_joint, w), self._hands),
                (c.grasp_status_channel, lcmt_robot_state,
                 lambda m, w: decode_grasp_status(m, c.hand_joint, w, self._goal_id),
                 self._events)):
            lcm.Subscribe(channel, _decoder(channel, lcm_type, decode, sink, self._errors,
                                            closed))

    def _goal_id(self, utime) -> str:
        return self._goal_ids.get(utime, f"(not this station's: utime {utime})")

    def _publish(self, channel, msg):
        self._lcm.Publish(channel, msg.encode())

    def drain(self, t=None):
        """(odometries, hands, events, errors) received since the last call (``t`` unused:
        the handlers run when the Diagram's LcmInterfaceSystem pumps, at Diagram time)."""
        del t
        take = lambda q: [q.popleft() for _ in range(len(q))]  # noqa: E731
        return (take(self._odometry), take(self._hands), take(self._events),
                take(self._errors))

    def _now_us(self) -> int:
        self._last_utime = max(time.time_ns() // 1000, self._last_utime + 1)
        return self._last_utime

    def send_goal(self, goal_id: str, effort: float):
        utime = self._now_us()
        self._goal_ids[utime], self._utimes[goal_id] = goal_id, utime
        self._publish(self._config.grasp_command_channel, encode_grasp_command(
            utime, self._config.hand_joint, self._config.grasp_effort_sign * effort))

    def cancel(self, goal_id: str):
        self._publish(self._config.grasp_command_channel, encode_grasp_command(
            self._utimes[goal_id], self._config.hand_joint, 0.0))

    def publish_base(self, positions, duration_s):
        self._publish(self._config.base_command_channel, encode_base_goal(
            self._now_us(), self._config.base_joints, positions, duration_s))

    def close(self):
        # pydrake's DrakeLcm.Subscribe returns no handle to unsubscribe: the handlers go quiet.
        self._closed = True


class GatedCommandPublisher(LeafSystem):
    """Publishes its ``message`` input (an lcmt_robot_state) on ``channel`` every
    ``period_s``, except while its ``engaged`` input is 1 (a grasp goal holds the hand).

    .. pydrake_system::

        name: GatedCommandPublisher
        input_ports:
        - message
        - engaged
    """

    def __init__(self, lcm, channel: str, period_s: float):
        super().__init__()
        self._lcm, self._channel = lcm, channel
        self.message_input = self.DeclareAbstractInputPort(
            "message", AbstractValue.Make(lcmt_robot_state()))
        self.engaged_input = self.DeclareVectorInputPort("engaged", 1)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        if self.engaged_input.Eval(context)[0] == 0.0:
            self._lcm.Publish(self._channel, self.message_input.Eval(context).encode())


def hold_where_measured(root_context, *, station, task: LcmTaskInterface, lcm,
                        config: LcmStationConfig) -> list[str]:
    """The safe stop of an LCM task station whose Diagram stops advancing: one last arm and
    head command at their newest measured positions and a base goal at the newest odometry
    (within ``min_trajectory_duration_s``); the grasp is left as it is (dropping a held object
    is not safe). Returns what it commanded ("arm", "head", "base"), nothing for a part
    never measured."""
    held = []
    matcher, bridge = station.matcher, station.bridge
    q, _, stamp = split_state(matcher.latest_joint_output.Eval(
        matcher.GetMyContextFromRoot(root_context)))
    if math.isfinite(stamp) and np.all(np.isfinite(q[:len(BODY_JOINTS)])):
        msg = encode_robot_state(time.time_ns() // 1000, BODY_JOINTS, q[:len(BODY_JOINTS)])
        lcm.Publish(config.arm_command_channel, msg.encode())
        held += ["arm", "head"]
    odometry = bridge.odometry_output.Eval(bridge.GetMyContextFromRoot(root_context))
    if np.all(np.isfinite(odometry[:3])):
        task.publish_base(odometry[:3], config.min_trajectory_duration_s)
        held.append("base")
    return held


def MakeLcmTaskStation(config: LcmStationConfig | None = None, *, lcm=None,
                       name="lcm_task_station") -> HardwareStation:
    """The live LCM station with the task's ports: everything ``MakeLcmStation`` exports
    (``station.STATION_PORTS``, ``station.fault``, ``station.stats``) plus
    ``station.TASK_PORTS``, on ``lcm`` (a DrakeLcm; made from ``config.lcm_url`` when None;
    the robot's own for memq://, which reaches only the DrakeLcm it was made on).
    ``station.fault`` is the stamp matcher's or the task bridge's, whichever came first. The
    gripper's position command is published (whatever ``command_gripper`` says) except while a
    grasp goal is held. The station has ``bridge`` (the TaskBridge), ``lcm``,
    ``safe_stop(root_context)`` (``hold_where_measured``), ``set_time_origin`` (as the ROS
    station's; nothing to do here) and ``close()``."""
    config = dc.replace(config or LcmStationConfig(), command_gripper=True)
    config.validate()
    lcm = lcm if lcm is not None else DrakeLcm(config.lcm_url)
    builder = DiagramBuilder()
    matcher, arm, hand, _ = add_lcm_scan_systems(
        builder, dc.replace(config, command_gripper=False), lcm=lcm)
    task = LcmTaskInterface(lcm, config)
    bridge = builder.AddNamedSystem("task_bridge", TaskBridge(task, config, lcm_wording(config)))
    gripper = builder.AddNamedSystem("gripper_command_publisher", GatedCommandPublisher(
        lcm, config.gripper_command_channel, config.command_period_s))
    builder.Connect(hand.message_output, gripper.message_input)
    builder.Connect(bridge.engaged_output, gripper.engaged_input)
    export_task_ports(builder, matcher, bridge, arm.command_input, hand.command_input)
    diagram = builder.Build()
    diagram.set_name(name)
    station = HardwareStation(diagram, config.camera.camera_info(), matcher, config,
                              close=task.close)
    station.bridge, station.lcm = bridge, lcm
    # The runner ties Diagram time to the robot's clock; over LCM there is nothing to tie:
    # messages are taken when the Diagram's LcmInterfaceSystem pumps, at Diagram time.
    station.set_time_origin = lambda t0_s: None
    station.safe_stop = lambda root_context: hold_where_measured(
        root_context, station=station, task=task, lcm=lcm, config=config)
    return station


# --- the simulated robot's side of the task channels ------------------------------------------

class LcmTaskRobotTransport:
    """The robot's side of the task channels, for a simulated HSR (with LcmRobotTransport for
    the joint states, depth and arm / head / gripper commands), as RosTaskRobotTransport is
    over ROS: keeps the newest base goal, serves grasp goals (a new goal preempts the held one;
    an effort of 0 cancels it; an opening effort is rejected; the simulation ends a goal with
    ``finish_grasp`` or ``abort_grasp``), and publishes
    the odometry, the hand state and the grasp status (ACTIVE when a goal is taken, its final
    status when it ends, and ``publish_status()`` for a heartbeat). As on the HSR, the grip
    outlives its goal: the hand keeps squeezing with the goal's effort (``grasp_command``)
    until a cancel or a position command on the gripper command channel takes it over.
    ``serve_grasp=False`` is a silent gripper driver (a fault to test): goals are counted,
    never answered. Handlers run when ``lcm`` is pumped (``HandleSubscriptions``)."""

    def __init__(self, lcm, config: LcmStationConfig, *, serve_grasp=True):
        self._lcm, self._config = lcm, config
        self._base = None          # (positions, duration_s) of the newest base goal
        self._goal = None          # (utime, effort as on the station's port) of the held goal
        self._last = None          # (utime, status, effort, stalled) of the newest goal
        self._grip = 0.0           # the effort the hand squeezes with (port sign), 0: released
        self.goals_received, self.cancels_received, self.bad_messages = 0, 0, []
        self.statuses = {}         # goal utime -> its newest status
        self.serve_grasp = bool(serve_grasp)
        self._closed = False
        lcm.Subscribe(config.base_command_channel, self._on_base)
        lcm.Subscribe(config.grasp_command_channel, self._on_grasp)
        lcm.Subscribe(config.gripper_command_channel, self._on_gripper_position)

    def _decode(self, lcm_type, data, channel):
        if self._closed:
            return None
        try:
            return lcm_type.decode(data)
        except Exception as e:  # noqa: BLE001 -- the robot ignores what it cannot read
            self.bad_messages.append(f"{channel}: {type(e).__name__}: {e}")
            return None

    def _on_base(self, data):
        channel = self._config.base_command_channel
        msg = self._decode(lcmt_robot_plan, data, channel)
        if msg is None:
            return
        try:
            self._base = decode_base_goal(msg, self._config.base_joints, f"base goal on {channel}")
        except StationInputError as e:
            self.bad_messages.append(str(e))

    def _on_grasp(self, data):
        channel = self._config.grasp_command_channel
        msg = self._decode(lcmt_robot_state, data, channel)
        if msg is None:
            return
        try:
            effort = values_by_name(msg, [self._config.hand_joint + EFFORT],
                                    f"grasp command on {channel}")[0]
        except StationInputError as e:
            self.bad_messages.append(str(e))
            return
        effort = self._config.grasp_effort_sign * effort   # the station's port sign
        if effort == 0.0:
            self.cancels_received += 1
            if self._goal is not None and msg.utime in (self._goal[0], 0):
                self._end(PREEMPTED, 0.0, False)
                self._grip = 0.0
            return
        if self._goal is not None and msg.utime == self._goal[0]:
            return   # the same goal again
        self.goals_received += 1
        if not self.serve_grasp:
            return
        if self._goal is not None:
            self._end(PREEMPTED, 0.0, False)
        if effort < 0:
            self._answer(msg.utime, REJECTED, 0.0, False)
            return
        self._goal, self._grip = (msg.utime, effort), effort
        self._answer(msg.utime, ACTIVE)

    def _on_gripper_position(self, data):
        if self._goal is None and not self._closed:   # a position command takes the hand over from the grip
            self._grip = 0.0

    def _answer(self, utime, status, effort=math.nan, stalled=False):
        self.statuses[utime] = status
        self._last = (utime, status, effort, stalled)
        self._publish_status(*self._last)

    def _publish_status(self, utime, status, effort=math.nan, stalled=False):
        self._lcm.Publish(self._config.grasp_status_channel, encode_grasp_status(
            utime, self._config.hand_joint, status,
            self._config.grasp_effort_sign * effort, stalled).encode())

    def _end(self, status, effort, stalled):
        """Ends the held goal with a final status and result."""
        utime = self._goal[0]
        self._goal = None
        self._answer(utime, status, effort, stalled)

    def publish_status(self):
        """The heartbeat: the newest goal's status again (utime 0 before any goal)."""
        if self.serve_grasp:
            self._publish_status(*(self._last or (0, 0)))

    def latest_base_goal(self):
        """(x, y, yaw) and duration_s of the newest base goal, or None before any."""
        return self._base

    def grasp_command(self) -> float:
        """The effort the hand squeezes with, as on the station's port (N*m > 0): a held
        goal's, or a finished goal's until it is released; 0 when it is not gripping."""
        return float(self._grip)

    def grasp_goal_held(self) -> bool:
        """True while a grasp goal is held (not yet finished, preempted or cancelled)."""
        return self._goal is not None

    def finish_grasp(self, effort_Nm: float, stalled: bool) -> bool:
        """Ends the held goal as SUCCEEDED with the hand's effort (the port's sign) and whether
        it stalled on an object; False when no goal is held."""
        if self._goal is None:
            return False
        self._end(SUCCEEDED, effort_Nm, stalled)
        return True

    def abort_grasp(self) -> bool:
        """Ends the held goal as ABORTED (the hand could not apply it); False without one."""
        if self._goal is None:
            return False
        self._end(ABORTED, 0.0, False)
        return True

    def publish_odometry(self, stamp_s, x, y, yaw, vx, vy, wz):
        """Odometry: pose and velocity in the odometry frame, stamped ``stamp_s``."""
        self._lcm.Publish(self._config.odometry_channel, encode_odometry(
            stamp_s, self._config.base_joints, x, y, yaw, vx, vy, wz).encode())

    def publish_hand_state(self, stamp_s, q, v, effort):
        """The hand joint's position (rad), velocity (rad/s) and effort (N*m, robot's sign)."""
        self._lcm.Publish(self._config.hand_state_channel, encode_hand_state(
            stamp_s, self._config.hand_joint, q, v, effort).encode())

    def close(self):
        # pydrake's DrakeLcm.Subscribe returns no handle to unsubscribe: the handlers go quiet.
        self._closed = True
