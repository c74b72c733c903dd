"""The ROS station's task ports (``station.TASK_PORTS`` beyond the scan's), over the HSR's own
topics and actions (topic names in ``RosStationConfig``; the defaults are the HSR's):

* ``base.pose_commanded`` (x, y, yaw in the odometry frame): trajectory_msgs/JointTrajectory
  goals over the omni base controller's virtual joints (``base_joints``: odom_x, odom_y,
  odom_t) on ``/hsrb/omni_base_controller/command``, one point, re-sent every
  ``command_period_s`` with time_from_start from the distance to go (at
  ``trajectory_speed_fraction`` of ``base_speed_mps`` / ``base_yaw_rate_radps``; the yaw goal is
  unwrapped to the nearest turn), nothing before the first odometry;
* ``base.odometry`` [x, y, yaw, vx, vy, wz, stamp] from ``/hsrb/odom`` (nav_msgs/Odometry):
  the pose's yaw from its quaternion, the twist (in the child frame, base_footprint, as ROS
  publishes it) rotated into the odometry frame, as the dynamic station reports it; the header
  stamp. NaN before the first message;
* ``hand.effort_commanded`` (N*m, 0 = position control): while it is positive a goal of the
  grasp action ``/hsrb/gripper_controller/grasp`` (tmc_control_msgs/GripperApplyEffort, effort
  ``grasp_effort_sign`` * the port's: the HSR closes on a negative effort) is held, re-sent
  when the effort changes, and ``hand.position_commanded`` is not published (the grasp
  controller has the hand); back at 0 the goal is cancelled and the position command, on the
  gripper command topic, opens the hand;
* ``hand.state_measured`` [q, v, effort, stamp] of ``hand_joint`` from ``/hsrb/joint_states``
  (NaN before the first).

The action client speaks actionlib's protocol itself (Debian has no python3-actionlib here):
it publishes ``<action>/goal`` and ``<action>/cancel`` and follows ``<action>/status`` and
``<action>/result``; the message classes are generated (``station.ros_msgs``).

Named faults, on the station's ``station.fault`` (the first of the stamp matcher's and these,
``station (ros): ...``): no odometry within ``odometry_startup_timeout_s`` of start or for
``odometry_timeout_s`` (stale odometry); a grasp goal the action server does not report within
``grasp_answer_timeout_s`` (no server: no status ever published, or one that ignores the goal;
also when the goal was cancelled meanwhile),
or has no result within ``grasp_result_timeout_s``, or rejects; a base pose commanded and held
that the odometry does not reach (within ``base_goal_tolerance_m`` / ``_rad``) by
``base_goal_time_factor`` times its goal's duration plus ``base_goal_slack_s`` (timed from when
it was commanded, or from when the base left it after reaching it); a negative or NaN effort.
After a fault the base is held where the odometry last put it, and the grasp is left as it is
(dropping a held object is not a safe stop).

The receiver (``RosTaskBridge``, a ``task_receiver.TaskBridge``: the pure step and the faults
are shared with the LCM station) keeps all of its state in one abstract state changed by a
periodic unrestricted update every ``task_poll_period_s``: ``step`` is a pure function of the
old state, the poll's time and messages and the commanded effort (tests drive it by hand); the
goals and cancels it asks for are sent after it, in the update.
"""

import dataclasses as dc
import math
import threading

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from kiip_drake.station import task_receiver
from kiip_drake.station._rospy_path import import_ros
from kiip_drake.station.ros import (ARM_JOINTS, HEAD_JOINTS, ReceiptQueue, RosInterface,
                                    RosStationConfig, add_ros_scan_systems, ensure_node,
                                    make_trajectory, release_until)
from kiip_drake.station.stamp_matching import HardwareStation
from kiip_drake.station.task_receiver import (  # noqa: F401 -- re-exported, the old home
    ABORTED, ACTIVE, PENDING, PREEMPTED, REJECTED, STATUS_NAMES, SUCCEEDED, FaultWording,
    FirstFault, GraspGoal, TaskBridge, TaskState, base_goal, export_task_ports)
from kiip_drake.systems.joint_state import split_state

# --- message codecs ---------------------------------------------------------------------------

def yaw_of(qx, qy, qz, qw) -> float:
    """The rotation about z of a quaternion (the ZYX yaw)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def decode_odometry(msg) -> np.ndarray:
    """nav_msgs/Odometry -> [x, y, yaw, vx, vy, wz, stamp], the velocities in the odometry
    frame (ROS gives the twist in the child frame)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = yaw_of(q.x, q.y, q.z, q.w)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([p.x, p.y, yaw, c * lin.x - s * lin.y, s * lin.x + c * lin.y, ang.z,
                     msg.header.stamp.to_sec()])


def decode_hand(msg, joint: str):
    """sensor_msgs/JointState -> [q, v, effort, stamp] of ``joint``, or None without it (v and
    effort NaN when the message has none)."""
    try:
        i = list(msg.name).index(joint)
    except ValueError:
        return None
    if i >= len(msg.position):
        return None
    v = msg.velocity[i] if i < len(msg.velocity) else math.nan
    e = msg.effort[i] if i < len(msg.effort) else math.nan
    return np.array([msg.position[i], v, e, msg.header.stamp.to_sec()])


def ros_wording(config: RosStationConfig) -> FaultWording:
    """The ROS station's fault texts: its topics and the grasp action."""
    ns = config.grasp_action
    return FaultWording(
        station="station (ros)", odometry=f"odometry on {config.odometry_topic}",
        grasp=f"grasp action {ns}",
        no_server=f"no action server (no status ever published on {ns}/status)",
        not_listed="the action server never listed it", rejected_by="the action server")


def step(s: TaskState, t: float, odometries, hands, events, errors, effort: float,
         config: RosStationConfig, base_target=None, effort_tolerance: float = 1e-6):
    """``task_receiver.step`` with the ROS station's fault texts."""
    return task_receiver.step(s, t, odometries, hands, events, errors, effort, config,
                              base_target, effort_tolerance, wording=ros_wording(config))


# --- the rospy side ---------------------------------------------------------------------------

class RosTaskInterface:
    """Subscribes the odometry, the joint states (for the hand) and the grasp action's status
    and result, decoding into queues; publishes base goals and the action's goals and cancels.
    ``grasp_engaged`` is true while a grasp goal is held (the gripper's position command is
    then not published)."""

    def __init__(self, config: RosStationConfig):
        rospy = ensure_node(config.node_name, config.master_wait_s)
        nav, sensor, traj, tmc, actionlib = import_ros(
            "nav_msgs.msg", "sensor_msgs.msg", "trajectory_msgs.msg", "tmc_control_msgs.msg",
            "actionlib_msgs.msg")
        self._rospy, self._config = rospy, config
        self._traj, self._tmc, self._actionlib = traj, tmc, actionlib
        self._odometry, self._hands, self._events, self._errors = (
            ReceiptQueue(rospy.get_time) for _ in range(4))
        self.time_origin_s = None   # as RosInterface's
        self.grasp_engaged = False
        self._lock = threading.Lock()
        ns = config.grasp_action
        self._subs = [
            rospy.Subscriber(config.odometry_topic, nav.Odometry, self._on_odometry,
                             queue_size=100, tcp_nodelay=True),
            rospy.Subscriber(config.joint_state_topic, sensor.JointState, self._on_joints,
                             queue_size=200, tcp_nodelay=True),
            rospy.Subscriber(f"{ns}/status", actionlib.GoalStatusArray, self._on_status,
                             queue_size=20),
            rospy.Subscriber(f"{ns}/result", tmc.GripperApplyEffortActionResult,
                             self._on_result, queue_size=20)]
        self._base_pub = rospy.Publisher(config.base_command_topic, traj.JointTrajectory,
                                         queue_size=5)
        self._goal_pub = rospy.Publisher(f"{ns}/goal", tmc.GripperApplyEffortActionGoal,
                                         queue_size=10)
        self._cancel_pub = rospy.Publisher(f"{ns}/cancel", actionlib.GoalID, queue_size=10)

    def _on_odometry(self, msg):
        try:
            self._odometry.put(decode_odometry(msg))
        except Exception as e:  # noqa: BLE001 -- a malformed message must become a fault
            self._errors.put(f"undecodable odometry on {self._config.odometry_topic}: {e}")

    def _on_joints(self, msg):
        hand = decode_hand(msg, self._config.hand_joint)
        if hand is not None:
            self._hands.put(hand)

    def _on_status(self, msg):
        self._events.put(("status", [(s.goal_id.id, s.status) for s in msg.status_list]))

    def _on_result(self, msg):
        self._events.put(("result", msg.status.goal_id.id, msg.status.status,
                          msg.result.effort, msg.result.stalled))

    def drain(self, t=None):
        """(odometries, hands, events, errors) received by ROS time ``time_origin_s`` +
        ``t`` (all so far without an origin or ``t``)."""
        until = None if t is None else release_until(self.time_origin_s, t)
        return tuple(q.take(until) for q in (self._odometry, self._hands, self._events,
                                             self._errors))

    def send_goal(self, goal_id: str, effort: float):
        msg = self._tmc.GripperApplyEffortActionGoal()
        now = self._rospy.Time.now()
        msg.header.stamp = msg.goal_id.stamp = now
        msg.goal_id.id = goal_id
        msg.goal.effort = self._config.grasp_effort_sign * effort
        self._goal_pub.publish(msg)

    def cancel(self, goal_id: str):
        msg = self._actionlib.GoalID()
        msg.stamp, msg.id = self._rospy.Time.now(), goal_id
        self._cancel_pub.publish(msg)

    def publish_base(self, positions, duration_s):
        self._base_pub.publish(make_trajectory(
            self._traj.JointTrajectory, self._traj.JointTrajectoryPoint, self._rospy,
            self._config.base_joints, positions, duration_s))

    def close(self):
        for x in self._subs + [self._base_pub, self._goal_pub, self._cancel_pub]:
            x.unregister()


class GripperGate:
    """The trajectory commander's sink for a task station: the gripper's position goals are
    dropped while the grasp action holds the hand."""

    def __init__(self, sink, task: RosTaskInterface):
        self._sink, self._task = sink, task

    def publish(self, group, names, positions, duration_s):
        if group == "gripper" and self._task.grasp_engaged:
            return
        self._sink.publish(group, names, positions, duration_s)


# --- the Drake side ---------------------------------------------------------------------------

class RosTaskBridge(TaskBridge):
    """The task ports of the ROS station, on a RosTaskInterface (``task_receiver.TaskBridge``
    with the ROS station's fault texts).

    .. pydrake_system::

        name: RosTaskBridge
        input_ports:
        - base_pose_commanded
        - hand_effort_commanded
        output_ports:
        - odometry
        - hand_state
        - fault
        - grasp_engaged
    """

    def __init__(self, source, config: RosStationConfig):
        super().__init__(source, config, ros_wording(config))


def MakeRosTaskStation(config: RosStationConfig | None = None, *, name="ros_task_station"):
    """The live ROS station with the task's ports: ``station.TASK_PORTS``, ``station.fault``
    (the stamp matcher's or the task bridge's) and ``station.stats``. Publishes the gripper's
    position command (``command_gripper`` on) except while a grasp goal is held. Call the
    returned station's ``close()`` when done. ``set_time_origin(t0_s)`` ties Diagram time 0
    to ROS time ``t0_s`` (each poll then takes the messages received by then: see
    ``RosInterface.time_origin_s``); ``safe_stop(root_context)`` is
    ``hold_where_measured``."""
    config = dc.replace(config or RosStationConfig(), command_gripper=True)
    config.validate()
    builder = DiagramBuilder()
    task = RosTaskInterface(config)
    scan = RosInterface(config)
    matcher, commander, _ = add_ros_scan_systems(builder, config, interface=scan,
                                                 sink=GripperGate(scan, task))
    bridge = builder.AddNamedSystem("task_bridge", RosTaskBridge(task, config))
    export_task_ports(builder, matcher, bridge, commander.body_input, commander.hand_input)
    diagram = builder.Build()
    diagram.set_name(name)

    def close():
        scan.close()
        task.close()

    station = HardwareStation(diagram, config.camera.camera_info(), matcher, config,
                              close=close)
    station.bridge = bridge

    def set_time_origin(t0_s):
        scan.time_origin_s = task.time_origin_s = t0_s

    station.set_time_origin = set_time_origin
    station.safe_stop = lambda root_context: hold_where_measured(
        root_context, matcher=matcher, bridge=bridge, scan=scan, task=task, config=config)
    return station


def hold_where_measured(root_context, *, matcher, bridge, scan, task, config) -> list[str]:
    """The safe stop of a task station whose Diagram stops advancing: one last goal for the
    arm and the head at their newest measured positions and for the base at its newest
    odometry (reached within ``min_trajectory_duration_s``); the grasp is left as it is
    (dropping a held object is not safe). Returns what it commanded ("arm", "head",
    "base"), nothing for a part never measured."""
    held = []
    q, _, stamp = split_state(matcher.latest_joint_output.Eval(
        matcher.GetMyContextFromRoot(root_context)))
    duration = config.min_trajectory_duration_s
    if math.isfinite(stamp) and np.all(np.isfinite(q)):
        scan.publish("arm", ARM_JOINTS, q[:5], duration)
        scan.publish("head", HEAD_JOINTS, q[5:7], duration)
        held += ["arm", "head"]
    odometry = bridge.odometry_output.Eval(bridge.GetMyContextFromRoot(root_context))
    if np.all(np.isfinite(odometry[:3])):
        task.publish_base(odometry[:3], duration)
        held.append("base")
    return held


# --- the simulated robot's side of the task topics -------------------------------------------

def encode_odometry(Odometry, rospy, stamp_s, x, y, yaw, vx, vy, wz,
                    frame_id="odom", child_frame_id="base_footprint"):
    """nav_msgs/Odometry of a planar pose and its velocity in the odometry frame (the twist is
    written in the child frame, as ROS has it): ``decode_odometry``'s inverse."""
    msg = Odometry()
    msg.header.stamp = rospy.Time.from_sec(stamp_s)
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y = float(x), float(y)
    q.z, q.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    lin = msg.twist.twist.linear
    lin.x, lin.y = c * vx + s * vy, -s * vx + c * vy
    msg.twist.twist.angular.z = float(wz)
    return msg


class RosTaskRobotTransport:
    """The robot's side of the task topics, for a simulated HSR (``kiip sim-robot``; with
    RosRobotTransport for the joint states, depth and arm / head / gripper commands): publishes
    the odometry, keeps the newest base goal, and serves the grasp action (status at 5 Hz, as
    actionlib's servers; a new goal preempts the held one; a cancel preempts it; the simulation
    ends a goal with ``finish_grasp``). As on the HSR, the grip outlives its goal: the hand
    keeps squeezing with the goal's effort (``grasp_command``) until a cancel or a position
    command on the gripper command topic takes it over."""

    def __init__(self, config: RosStationConfig, *, node_name="kiip_sim_robot",
                 status_period_s=0.2, serve_grasp=True):
        rospy = ensure_node(node_name, config.master_wait_s)
        nav, traj, tmc, al = import_ros("nav_msgs.msg", "trajectory_msgs.msg",
                                        "tmc_control_msgs.msg", "actionlib_msgs.msg")
        self._rospy, self._config, self._nav, self._tmc, self._al = rospy, config, nav, tmc, al
        self._lock = threading.Lock()
        self._base = None          # (positions, duration_s) of the newest base goal
        self._goal = None          # (goal_id, effort as on the station's port)
        self._grip = 0.0           # the effort the hand squeezes with (port sign), 0: released
        self._status = {}          # goal_id -> status, the goals the server has seen
        self.goals_received, self.cancels_received = 0, 0
        # False: a silent grasp action (a fault to test): goals are counted, never answered,
        # and no status is published (as when the gripper's action server is down).
        self.serve_grasp = bool(serve_grasp)
        ns = config.grasp_action
        self._odom_pub = rospy.Publisher(config.odometry_topic, nav.Odometry, queue_size=50,
                                         tcp_nodelay=True)
        self._status_pub = rospy.Publisher(f"{ns}/status", al.GoalStatusArray, queue_size=10)
        self._result_pub = rospy.Publisher(f"{ns}/result", tmc.GripperApplyEffortActionResult,
                                           queue_size=10)
        self._subs = [
            rospy.Subscriber(config.base_command_topic, traj.JointTrajectory, self._on_base,
                             queue_size=10),
            rospy.Subscriber(f"{ns}/goal", tmc.GripperApplyEffortActionGoal, self._on_goal,
                             queue_size=10),
            rospy.Subscriber(f"{ns}/cancel", al.GoalID, self._on_cancel, queue_size=10),
            rospy.Subscriber(config.gripper_command_topic, traj.JointTrajectory,
                             self._on_gripper_position, queue_size=10)]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._status_loop, args=(status_period_s,),
                                        daemon=True, name="kiip-grasp-status")
        self._thread.start()

    def _on_base(self, msg):
        if not msg.points:
            return
        by_name = dict(zip(msg.joint_names, msg.points[-1].positions))
        if all(j in by_name for j in self._config.base_joints):
            with self._lock:
                self._base = ([by_name[j] for j in self._config.base_joints],
                              msg.points[-1].time_from_start.to_sec())

    def _on_goal(self, msg):
        with self._lock:
            self.goals_received += 1
            if not self.serve_grasp:
                return
            if self._goal is not None:
                self._end(PREEMPTED, 0.0, False)
            self._goal = (msg.goal_id.id, self._config.grasp_effort_sign * msg.goal.effort)
            self._grip = self._goal[1]
            self._status[msg.goal_id.id] = ACTIVE
        self._publish_status()

    def _on_cancel(self, msg):
        with self._lock:
            self.cancels_received += 1
            if self._goal is not None and msg.id in (self._goal[0], ""):
                self._end(PREEMPTED, 0.0, False)
                self._grip = 0.0

    def _on_gripper_position(self, msg):
        with self._lock:
            if self._goal is None:   # a position command takes the hand over from the grip
                self._grip = 0.0

    def _end(self, status, effort, stalled):
        """Ends the held goal with a result (under the lock)."""
        goal_id = self._goal[0]
        msg = self._tmc.GripperApplyEffortActionResult()
        msg.header.stamp = msg.status.goal_id.stamp = self._rospy.Time.now()
        msg.status.goal_id.id, msg.status.status = goal_id, status
        msg.result.effort, msg.result.stalled = float(effort), bool(stalled)
        self._status[goal_id] = status
        self._goal = None
        self._result_pub.publish(msg)

    def _status_loop(self, period_s):
        while not self._stop.wait(period_s):
            self._publish_status()

    def _publish_status(self):
        if not self.serve_grasp:
            return
        msg = self._al.GoalStatusArray()
        msg.header.stamp = self._rospy.Time.now()
        with self._lock:
            for goal_id, status in list(self._status.items())[-10:]:
                s = self._al.GoalStatus()
                s.goal_id.id, s.status = goal_id, status
                msg.status_list.append(s)
        self._status_pub.publish(msg)

    def latest_base_goal(self):
        """(x, y, yaw) and duration_s of the newest base goal, or None before any."""
        with self._lock:
            return self._base

    def grasp_command(self) -> float:
        """The effort the hand squeezes with, as on the station's port (N*m > 0): a held
        goal's, or a finished goal's until it is released; 0 when it is not gripping."""
        with self._lock:
            return float(self._grip)

    def grasp_goal_held(self) -> bool:
        """True while a grasp goal is held (not yet finished, preempted or cancelled)."""
        with self._lock:
            return self._goal is not None

    def finish_grasp(self, effort_Nm: float, stalled: bool) -> bool:
        """Ends the held goal as SUCCEEDED with the hand's effort (the port's sign) and whether
        it stalled on an object; False when no goal is held."""
        with self._lock:
            if self._goal is None:
                return False
            self._end(SUCCEEDED, self._config.grasp_effort_sign * effort_Nm, stalled)
            return True

    def publish_odometry(self, stamp_s, x, y, yaw, vx, vy, wz):
        self._odom_pub.publish(encode_odometry(self._nav.Odometry, self._rospy, stamp_s, x, y,
                                               yaw, vx, vy, wz))

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        for x in self._subs + [self._odom_pub, self._status_pub, self._result_pub]:
            x.unregister()
