"""The transport-independent half of a robot station's task ports (``station.TASK_PORTS``
beyond the scan's), shared by the ROS (``station.ros_task``) and the LCM
(``station.lcm_task``) stations: the receiver's state, its pure ``step`` (grasp goals, base-goal
tracking, the named faults), and the LeafSystem (``TaskBridge``) that runs it on a transport.

A transport (``source``) offers:

* ``drain(t)`` -> (odometries, hands, events, errors) received since the last call (by Diagram
  time ``t`` where the transport can tell): odometry [x, y, yaw, vx, vy, wz, stamp] and hand
  [q, v, effort, stamp] arrays, grasp events (``("status", [(goal_id, status), ...])`` and
  ``("result", goal_id, status, effort, stalled)``, status codes as actionlib's GoalStatus)
  and error strings (a malformed message; the first one becomes the fault);
* ``send_goal(goal_id, effort)``, ``cancel(goal_id)``: the grasp goal (effort as on the port);
* ``publish_base(positions, duration_s)``: a base goal over the base's three joints;
* ``grasp_engaged``: set by the bridge, true while a grasp goal is held.

The configs (RosStationConfig, LcmStationConfig) carry the same field names for the shared
settings (``TASK_LIMIT_FIELDS``, ``base_speed_mps``, ...); the fault texts name the transport's
topics or channels through a ``FaultWording``.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from kiip_drake import station as ports
from kiip_drake.station.stamp_matching import _Immutable, export_station_ports

# actionlib_msgs/GoalStatus codes (the LCM station uses the same numbers).
PENDING, ACTIVE, PREEMPTED, SUCCEEDED, ABORTED, REJECTED = range(6)
STATUS_NAMES = ("PENDING", "ACTIVE", "PREEMPTED", "SUCCEEDED", "ABORTED", "REJECTED",
                "PREEMPTING", "RECALLING", "RECALLED", "LOST")

# Settings every task station's config has, each a positive number (units in the names).
TASK_LIMIT_FIELDS = ("base_speed_mps", "base_yaw_rate_radps", "odometry_startup_timeout_s",
                     "odometry_timeout_s", "grasp_answer_timeout_s", "grasp_result_timeout_s",
                     "base_goal_tolerance_m", "base_goal_tolerance_rad", "base_goal_time_factor",
                     "base_goal_slack_s")


def check_task_fields(config, owner: str) -> None:
    """Raises ValueError naming the field and its value when one of the shared task settings
    of ``config`` (a ``owner``, e.g. "LcmStationConfig") is out of range."""
    if len(config.base_joints) != 3 or not all(config.base_joints):
        raise ValueError(f"{owner}.base_joints={config.base_joints!r}: expected the base "
                         "controller's three joints (x, y, yaw)")
    if config.grasp_effort_sign not in (-1.0, 1.0):
        raise ValueError(f"{owner}.grasp_effort_sign={config.grasp_effort_sign} must be -1 or 1")
    for name in TASK_LIMIT_FIELDS:
        value = getattr(config, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{owner}.{name}={value!r} must be a positive number")
    if not 0.001 <= config.task_poll_period_s <= config.command_period_s:
        raise ValueError(f"{owner}.task_poll_period_s={config.task_poll_period_s} must be in "
                         f"[0.001, command_period_s={config.command_period_s}] s")
    if not 0.0 < config.trajectory_speed_fraction <= 1.0:
        raise ValueError(f"{owner}.trajectory_speed_fraction={config.trajectory_speed_fraction} "
                         "must be in (0, 1]")
    if not 0.0 < config.min_trajectory_duration_s <= 10.0:
        raise ValueError(f"{owner}.min_trajectory_duration_s={config.min_trajectory_duration_s}"
                         " must be in (0, 10] s")


@dc.dataclass(frozen=True)
class FaultWording:
    """How a transport's fault texts name its parts: the station ("station (ros)"), the
    odometry ("odometry on /hsrb/odom"), the grasp ("grasp action /hsrb/..."), why a goal
    was not answered when no status ever came (``no_server``) or when statuses came but not
    for it (``not_listed``), and who rejects a goal (``rejected_by``)."""

    station: str
    odometry: str
    grasp: str
    no_server: str
    not_listed: str
    rejected_by: str


def base_goal(target, odometry, config):
    """(positions, duration_s) of the base trajectory goal to ``target`` (x, y, yaw) from the
    odometry: the yaw unwrapped to within pi of the measured one."""
    x, y, yaw = (float(v) for v in target)
    yaw0 = float(odometry[2])
    yaw = yaw0 + math.remainder(yaw - yaw0, 2.0 * math.pi)
    f = config.trajectory_speed_fraction
    dist = math.hypot(x - odometry[0], y - odometry[1])
    duration = max(config.min_trajectory_duration_s, dist / (f * config.base_speed_mps),
                   abs(yaw - yaw0) / (f * config.base_yaw_rate_radps))
    return [x, y, yaw], duration


# --- the receiver's state and its pure step ---------------------------------------------------

@dc.dataclass(frozen=True)
class GraspGoal(_Immutable):
    """The grasp goal the station holds: its id, the port's effort (N*m), when it was sent
    (Diagram time), the server's last status of it (-1 none yet) and its result, if any:
    (effort, stalled)."""

    goal_id: str
    effort: float
    sent_s: float
    status: int = -1
    result: tuple | None = None


@dc.dataclass(frozen=True)
class TaskState(_Immutable):
    start_s: float | None = None
    odometry: np.ndarray | None = None
    last_odometry_s: float | None = None
    hand: np.ndarray | None = None
    goal: GraspGoal | None = None
    goals_sent: int = 0
    server_seen: bool = False        # a status message of the grasp's server has arrived
    base_target: tuple | None = None   # the base pose commanded (x, y, yaw)
    base_deadline_s: float | None = None   # by when the odometry must reach it (None: reached)
    # A goal cancelled before the server ever listed it: the server still owes an answer
    # (a planner that gives up on a grasp quickly must not hide a dead grasp server).
    unanswered: GraspGoal | None = None
    fault: str = ""


def grasp_events(goal: GraspGoal | None, events, server_seen: bool):
    """Applies the grasp server's status and result events to ``goal``: (goal, server_seen)."""
    for event in events:
        if event[0] == "status":
            server_seen = True
            for goal_id, status in event[1]:
                if goal is not None and goal_id == goal.goal_id and goal.result is None:
                    goal = dc.replace(goal, status=int(status))
        elif event[0] == "result":
            server_seen = True
            _, goal_id, status, effort, stalled = event
            if goal is not None and goal_id == goal.goal_id:
                goal = dc.replace(goal, status=int(status), result=(effort, bool(stalled)))
    return goal, server_seen


def grasp_fault(goal: GraspGoal | None, t: float, server_seen: bool, config,
                wording: FaultWording, answer_only: bool = False) -> str:
    """The fault of a grasp goal at time ``t``: not answered in time, no result in time
    (unless ``answer_only``: a cancelled goal owes only its answer), or rejected."""
    if goal is None:
        return ""
    what = f"{wording.grasp}: goal {goal.goal_id} (effort {goal.effort:g} N*m)"
    waited = t - goal.sent_s
    if goal.status < 0 and goal.result is None and waited > config.grasp_answer_timeout_s:
        why = wording.no_server if not server_seen else wording.not_listed
        return (f"{what} not answered within {config.grasp_answer_timeout_s} s "
                f"(grasp_answer_timeout_s): {why}")
    if answer_only:
        return ""
    if goal.result is None and waited > config.grasp_result_timeout_s:
        status = STATUS_NAMES[goal.status] if 0 <= goal.status < len(STATUS_NAMES) else "?"
        return (f"{what} has no result within {config.grasp_result_timeout_s} s "
                f"(grasp_result_timeout_s; last status {status})")
    if goal.status == REJECTED:
        return f"{what} was rejected by {wording.rejected_by}"
    return ""


def odometry_fault(s: TaskState, t: float, start: float, config, wording: FaultWording) -> str:
    if s.last_odometry_s is None:
        if t - start > config.odometry_startup_timeout_s:
            return f"no {wording.odometry} within {config.odometry_startup_timeout_s} s of start"
        return ""
    if t - s.last_odometry_s > config.odometry_timeout_s:
        return (f"{wording.odometry} stale: none for {t - s.last_odometry_s:.2f} s "
                f"(odometry_timeout_s = {config.odometry_timeout_s})")
    return ""


def track_base_goal(s: TaskState, t: float, target, config, wording: FaultWording):
    """(base_target, base_deadline_s, fault) after this poll: a new commanded pose gets a
    deadline from its goal's duration; a pose reached within the tolerances has none; a pose
    the base had reached and has left (pushed, slipping) gets a new one from there."""
    if s.odometry is None or target is None or not np.all(np.isfinite(target)):
        return s.base_target, s.base_deadline_s, ""
    target = tuple(float(v) for v in target)
    deadline = s.base_deadline_s
    x, y, yaw = s.odometry[:3]
    off_m = math.hypot(target[0] - x, target[1] - y)
    off_rad = abs(math.remainder(target[2] - yaw, 2.0 * math.pi))
    if off_m <= config.base_goal_tolerance_m and off_rad <= config.base_goal_tolerance_rad:
        return target, None, ""
    if target != s.base_target or deadline is None:
        _, duration = base_goal(target, s.odometry, config)
        deadline = t + config.base_goal_time_factor * duration + config.base_goal_slack_s
    if t > deadline:
        return target, deadline, (
            f"base goal ({target[0]:.3f}, {target[1]:.3f}, {target[2]:.3f}) not reached by "
            f"its deadline ({config.base_goal_time_factor} x its duration + "
            f"{config.base_goal_slack_s} s): the {wording.odometry} is at "
            f"({x:.3f}, {y:.3f}, {yaw:.3f}), {off_m:.3f} m and {off_rad:.3f} rad away "
            f"(base_goal_tolerance_m = {config.base_goal_tolerance_m}, "
            f"base_goal_tolerance_rad = {config.base_goal_tolerance_rad})")
    return target, deadline, ""


def step(s: TaskState, t: float, odometries, hands, events, errors, effort: float, config,
         base_target=None, effort_tolerance: float = 1e-6, *, wording: FaultWording):
    """One poll at Diagram time ``t`` with the commanded grasp ``effort`` and base pose
    ``base_target`` (None: not connected): (new state, actions), the actions ("send", goal_id,
    effort N*m of the port) and ("cancel", goal_id) for the caller to carry out. Faults are
    sticky: once set, the state only keeps its start time."""
    start = t if s.start_s is None else s.start_s
    if s.fault:
        return dc.replace(s, start_s=start), []
    odometry, last_odometry = s.odometry, s.last_odometry_s
    if odometries:
        odometry, last_odometry = odometries[-1], t
    hand = hands[-1] if hands else s.hand
    goal, server_seen = grasp_events(s.goal, events, s.server_seen)
    unanswered, _ = grasp_events(s.unanswered, events, server_seen)
    if unanswered is not None and (unanswered.status >= 0 or unanswered.result is not None):
        unanswered = None   # the server has listed it after all
    actions, sent, fault = [], s.goals_sent, ""
    for e in errors:
        fault = fault or str(e)
    if not (math.isfinite(effort) and effort >= 0):
        fault = fault or (f"hand.effort_commanded is {effort}, expected a closing effort >= 0 "
                          "N*m (0 = position control)")
    elif effort > 0 and (goal is None or abs(goal.effort - effort) > effort_tolerance):
        sent += 1
        goal = GraspGoal(f"kiip_grasp_{sent}_{t:.3f}", float(effort), t)
        actions.append(("send", goal.goal_id, goal.effort))
    elif effort == 0 and goal is not None:
        if goal.result is None:
            actions.append(("cancel", goal.goal_id))
            if goal.status < 0:
                unanswered = goal
        goal = None
    new = dc.replace(s, start_s=start, odometry=odometry, last_odometry_s=last_odometry,
                     hand=hand, goal=goal, goals_sent=sent, server_seen=server_seen,
                     unanswered=unanswered)
    fault = (fault or odometry_fault(new, t, start, config, wording)
             or grasp_fault(goal, t, server_seen, config, wording)
             or grasp_fault(unanswered, t, server_seen, config, wording, answer_only=True))
    target, deadline, base_fault = track_base_goal(new, t, base_target, config, wording)
    fault = fault or base_fault
    return dc.replace(new, base_target=target, base_deadline_s=deadline,
                      fault=f"{wording.station}: {fault}" if fault else ""), actions


# --- the Drake side ---------------------------------------------------------------------------

class TaskBridge(LeafSystem):
    """The task ports of a robot station on a transport ``source`` (see the module's
    docstring), with ``wording`` for its faults.

    .. pydrake_system::

        name: TaskBridge
        input_ports:
        - base_pose_commanded
        - hand_effort_commanded
        output_ports:
        - odometry
        - hand_state
        - fault
        - grasp_engaged

    A periodic unrestricted update every ``task_poll_period_s`` runs ``step`` on the
    transport's messages and carries out the goals and cancels it asks for; a periodic publish
    every ``command_period_s`` sends the base goal to the pose commanded (nothing before the
    first odometry). After a fault the base is held where the odometry last put it, and the
    grasp is left as it is (dropping a held object is not a safe stop). ``odometry`` and
    ``hand_state`` are NaN before their first message; ``grasp_engaged`` is 1 while a grasp
    goal is held (the gripper's position command must then not be sent), else 0.
    """

    def __init__(self, source, config, wording: FaultWording):
        super().__init__()
        self._source, self._config, self._wording = source, config, wording
        self._index = self.DeclareAbstractState(AbstractValue.Make(TaskState()))
        ticket = {self.abstract_state_ticket(self._index)}
        self.base_input = self.DeclareVectorInputPort("base_pose_commanded", 3)
        self.effort_input = self.DeclareVectorInputPort("hand_effort_commanded", 1)
        self.odometry_output = self.DeclareVectorOutputPort(
            "odometry", 7, lambda c, o: o.SetFromVector(self._or_nan(self._get(c).odometry, 7)),
            prerequisites_of_calc=ticket)
        self.hand_output = self.DeclareVectorOutputPort(
            "hand_state", 4, lambda c, o: o.SetFromVector(self._or_nan(self._get(c).hand, 4)),
            prerequisites_of_calc=ticket)
        self.fault_output = self.DeclareAbstractOutputPort(
            "fault", lambda: AbstractValue.Make(""),
            lambda c, o: o.set_value(self._get(c).fault), prerequisites_of_calc=ticket)
        self.engaged_output = self.DeclareVectorOutputPort(
            "grasp_engaged", 1, lambda c, o: o.SetAtIndex(0, float(self._get(c).goal is not None)),
            prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.task_poll_period_s, 0.0,
                                                    self._update)
        self.DeclarePeriodicPublishEvent(config.command_period_s, 0.0, self._publish_base)

    @staticmethod
    def _or_nan(value, n):
        return np.full(n, np.nan) if value is None else value

    def _get(self, context) -> TaskState:
        return context.get_abstract_state(self._index).get_value()

    def _update(self, context, state):
        effort = (float(self.effort_input.Eval(context)[0])
                  if self.effort_input.HasValue(context) else 0.0)
        target = (self.base_input.Eval(context) if self.base_input.HasValue(context)
                  else None)
        t = context.get_time()
        new, actions = step(self._get(context), t, *self._source.drain(t), effort,
                            self._config, base_target=target, wording=self._wording)
        for action in actions:
            if action[0] == "send":
                self._source.send_goal(action[1], action[2])
            else:
                self._source.cancel(action[1])
        self._source.grasp_engaged = new.goal is not None
        state.get_mutable_abstract_state(self._index).set_value(new)

    def _publish_base(self, context):
        s = self._get(context)
        if s.odometry is None:
            return
        if s.fault:   # hold the base where the odometry last put it
            target = s.odometry[:3]
        elif self.base_input.HasValue(context):
            target = self.base_input.Eval(context)
        else:
            return
        if np.all(np.isfinite(target)):
            self._source.publish_base(*base_goal(target, s.odometry, self._config))


class FirstFault(LeafSystem):
    """``station.fault`` of a station with several receivers: the first non-empty of its
    ``n`` string inputs ("" while all are healthy)."""

    def __init__(self, n: int):
        super().__init__()
        self.fault_inputs = [self.DeclareAbstractInputPort(f"fault_{i}", AbstractValue.Make(""))
                             for i in range(n)]
        self.DeclareAbstractOutputPort("fault", lambda: AbstractValue.Make(""), self._calc)

    def _calc(self, context, output):
        faults = [p.Eval(context) for p in self.fault_inputs]
        output.set_value(next((f for f in faults if f), ""))


def export_task_ports(builder, matcher, bridge, body_input, hand_input) -> None:
    """Exports a hardware task station's ports (``station.TASK_PORTS``): the scan's (from the
    stamp matcher and the arm/head and hand command inputs) and the task bridge's (base,
    grasp effort, odometry, hand state), with ``fault`` the first of the matcher's and the
    bridge's faults (FirstFault). The LCM and the ROS task stations share it."""
    faults = builder.AddNamedSystem("first_fault", FirstFault(2))
    builder.Connect(matcher.fault_output, faults.fault_inputs[0])
    builder.Connect(bridge.fault_output, faults.fault_inputs[1])
    export_station_ports(builder, matcher, body_input, hand_input,
                         fault_output=faults.get_output_port(0))
    builder.ExportInput(bridge.base_input, ports.BASE_POSE_COMMANDED)
    builder.ExportInput(bridge.effort_input, ports.HAND_EFFORT_COMMANDED)
    builder.ExportOutput(bridge.odometry_output, ports.BASE_ODOMETRY)
    builder.ExportOutput(bridge.hand_output, ports.HAND_STATE_MEASURED)
