"""The ROS 1 station backend: the HSR's own topics behind the simulated station's ports.

Subscribes (topic names configurable, defaults are the HSR's):
  * ``/hsrb/joint_states`` (sensor_msgs/JointState: names, positions, velocities, header stamp);
  * ``/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw`` (sensor_msgs/Image, ``16UC1``
    millimetres or ``32FC1`` metres, of the camera config's size).
Publishes trajectory_msgs/JointTrajectory goals (one point, time_from_start from the distance to
go at ``trajectory_speed_fraction`` of the joint velocity limits) every ``command_period_s``:
  * ``/hsrb/arm_trajectory_controller/command``: arm_lift, arm_flex, arm_roll, wrist_flex,
    wrist_roll;
  * ``/hsrb/head_trajectory_controller/command``: head_pan, head_tilt (the scan aims the head at
    every pose; the HSR's head has its own controller);
  * ``/hsrb/gripper_controller/command``: hand_motor_joint, only with ``command_gripper``.

rospy runs its callbacks in its own threads: they decode each message (and check the image's
encoding and size) into a thread-safe queue that the Diagram's StampMatcher drains every poll
(see ``stamp_matching``); a watchdog thread asks the master for its pid every
``master_check_period_s`` and reports a fault when it has not answered for
``master_timeout_s`` (roscore died: the existing connections would keep working, but nothing
could reconnect). One slow answer on a loaded machine is not a fault; a master that refuses the
connection (its port closed: it died) is one at once. The scan's Simulator runs
in real time (``run_scan(realtime_rate=1)``).

A rosbag (ROS 1 bag, e.g. from ``rosbag record``) replays through the same Diagram with
``MakeRosStation(bag_path=...)``: messages are delivered when the Diagram time passes their
record time (relative to the bag's start), as fast as the simulation runs.

rospy comes from Debian (see ``_rospy_path``); it is imported only when a ROS station or the
simulated robot's ROS transport is built.
"""

import collections
import dataclasses as dc
import math
import os
import threading
import time
import xmlrpc.client

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from kiip_drake.robot import BODY_JOINTS, HAND_JOINTS, MEASURED_JOINTS, HsrKinematics
from kiip_drake.robot import measured_joint_limits
from kiip_drake.station._rospy_path import import_ros
from kiip_drake.station.stamp_matching import (
    DepthFrame, HardwareCameraConfig, HardwareStation, JointSample, StampMatcher,
    StampMatchingConfig, StationInputError, check_depth_size, export_station_ports,
    positions_by_name)
from kiip_drake.station.task_receiver import check_task_fields
from kiip_drake.systems.joint_state import NUM_BODY, STATE_SIZE, split_state

ARM_JOINTS = BODY_JOINTS[:5]
HEAD_JOINTS = BODY_JOINTS[5:]


@dc.dataclass
class RosStationConfig:
    """The ``!Ros`` station backend."""

    joint_state_topic: str = "/hsrb/joint_states"
    depth_topic: str = "/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw"
    arm_command_topic: str = "/hsrb/arm_trajectory_controller/command"
    head_command_topic: str = "/hsrb/head_trajectory_controller/command"
    gripper_command_topic: str = "/hsrb/gripper_controller/command"
    # Publish hand.position_commanded on gripper_command_topic. Off by default: on the robot
    # the object is held by the grasp controller, and the scan must not change the grip.
    command_gripper: bool = False
    command_period_s: float = 0.1
    trajectory_speed_fraction: float = 0.5
    min_trajectory_duration_s: float = 0.2
    node_name: str = "kiip_scan"
    # Wait at most this long for the ROS master when the station is built, s.
    master_wait_s: float = 5.0
    master_check_period_s: float = 0.5
    # The master is reported dead once it has not answered for this long, s (a refused
    # connection is reported at once). One check timing out on a loaded machine is not a fault.
    master_timeout_s: float = 5.0
    camera: HardwareCameraConfig = dc.field(default_factory=HardwareCameraConfig)
    matching: StampMatchingConfig = dc.field(default_factory=StampMatchingConfig)
    # --- the task's ports (station.ros_task: base, odometry, grasp, hand state) -------------
    odometry_topic: str = "/hsrb/odom"                               # nav_msgs/Odometry
    base_command_topic: str = "/hsrb/omni_base_controller/command"   # JointTrajectory
    # The omni base controller's virtual joints (rosparam .../base_coordinates): x, y, yaw.
    base_joints: list[str] = dc.field(default_factory=lambda: ["odom_x", "odom_y", "odom_t"])
    grasp_action: str = "/hsrb/gripper_controller/grasp"   # tmc_control_msgs/GripperApplyEffort
    hand_joint: str = "hand_motor_joint"
    # goal.effort = grasp_effort_sign * hand.effort_commanded: the HSR closes on a negative
    # effort (hsrb_interface's grasp), the station's port is a positive closing effort.
    grasp_effort_sign: float = -1.0
    # Base trajectory goals: duration from the distance to go at these speeds (times
    # trajectory_speed_fraction), at least min_trajectory_duration_s.
    base_speed_mps: float = 0.2
    base_yaw_rate_radps: float = 0.5
    # The task ports' receiver polls its messages at this period, s.
    task_poll_period_s: float = 0.01
    # Faults: no odometry within this long of start, or none for this long, s.
    odometry_startup_timeout_s: float = 5.0
    odometry_timeout_s: float = 0.5
    # Faults: a grasp goal whose status the action server has not reported within this long
    # (no server, or one that ignores it), or that has no result within the second, s.
    grasp_answer_timeout_s: float = 1.0
    grasp_result_timeout_s: float = 5.0
    # Faults: a base pose commanded and held that the odometry has not come within these
    # tolerances of by base_goal_time_factor times its goal's duration plus base_goal_slack_s.
    base_goal_tolerance_m: float = 0.05
    base_goal_tolerance_rad: float = 0.05
    base_goal_time_factor: float = 1.5
    base_goal_slack_s: float = 3.0

    def validate(self):
        for name in ("joint_state_topic", "depth_topic", "arm_command_topic",
                     "head_command_topic", "gripper_command_topic", "node_name",
                     "odometry_topic", "base_command_topic", "grasp_action", "hand_joint"):
            if not getattr(self, name):
                raise ValueError(f"RosStationConfig.{name} must not be empty")
        if not 0.005 <= self.command_period_s <= 1.0:
            raise ValueError(f"command_period_s={self.command_period_s} must be in [0.005, 1] s")
        check_task_fields(self, "RosStationConfig")
        if not 0.0 < self.master_wait_s <= 120 or not 0.05 <= self.master_check_period_s <= 10:
            raise ValueError("master_wait_s must be in (0, 120] s and master_check_period_s in "
                             "[0.05, 10] s")
        if not self.master_check_period_s <= self.master_timeout_s <= 60:
            raise ValueError(f"master_timeout_s={self.master_timeout_s} must be in "
                             f"[master_check_period_s={self.master_check_period_s}, 60] s")
        self.matching.validate()


# --- message codecs ---------------------------------------------------------------------------

DEPTH_ENCODINGS = {"16UC1": ("u2", 1e-3), "32FC1": ("f4", 1.0)}


def decode_joint_state(msg, topic: str) -> JointSample:
    q = positions_by_name(msg.name, msg.position, MEASURED_JOINTS, f"JointState on {topic}")
    v = None
    if len(msg.velocity) == len(msg.name):
        v = positions_by_name(msg.name, msg.velocity, MEASURED_JOINTS, f"JointState on {topic}")
    return JointSample(msg.header.stamp.to_sec(), q, v, int(msg.header.seq))


def decode_depth(msg, topic: str, check_size) -> DepthFrame:
    """sensor_msgs/Image -> DepthFrame (metres); raises a fatal StationInputError for an
    encoding other than 16UC1 (mm) / 32FC1 (m), inconsistent data, or the wrong size."""
    what = f"on {topic}"
    if msg.encoding not in DEPTH_ENCODINGS:
        raise StationInputError(f"depth image {what} has encoding {msg.encoding!r}; expected "
                                "'16UC1' (millimetres) or '32FC1' (metres)")
    kind, scale = DEPTH_ENCODINGS[msg.encoding]
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    data = msg.data if isinstance(msg.data, (bytes, bytearray)) else bytes(msg.data)
    if msg.step < msg.width * dtype.itemsize or len(data) < msg.step * msg.height:
        raise StationInputError(f"depth image {what}: {len(data)} bytes do not hold "
                                f"{msg.width}x{msg.height} {msg.encoding} at step {msg.step}")
    rows = np.frombuffer(data, np.uint8, msg.step * msg.height).reshape(msg.height, msg.step)
    pixels = rows[:, :msg.width * dtype.itemsize].copy().view(dtype).reshape(msg.height,
                                                                            msg.width)
    depth = pixels.astype(np.float32)
    if scale != 1.0:
        depth *= np.float32(scale)
    check_size(depth, what)
    return DepthFrame(msg.header.stamp.to_sec(), depth, int(msg.header.seq))


def encode_depth(Image, rospy, depth_m, stamp_s, encoding="16UC1",
                 frame_id="head_rgbd_sensor_rgb_frame"):
    depth_m = np.asarray(depth_m, np.float32)
    msg = Image()
    msg.header.stamp = rospy.Time.from_sec(stamp_s)
    msg.header.frame_id = frame_id
    msg.height, msg.width = depth_m.shape
    msg.is_bigendian = 0
    if encoding == "32FC1":
        msg.data = depth_m.astype("<f4").tobytes()
        msg.step = 4 * msg.width
    else:
        mm = np.where(np.isfinite(depth_m) & (depth_m > 0), np.rint(depth_m * 1000.0), 0.0)
        msg.data = np.clip(mm, 0, 65535).astype("<u2").tobytes()
        msg.step = 2 * msg.width
    msg.encoding = encoding
    return msg


def make_trajectory(JointTrajectory, JointTrajectoryPoint, rospy, names, positions, duration_s):
    msg = JointTrajectory()
    msg.header.stamp = rospy.Time(0)   # start now
    msg.joint_names = list(names)
    point = JointTrajectoryPoint()
    point.positions = [float(x) for x in positions]
    point.velocities = [0.0] * len(names)
    point.time_from_start = rospy.Duration.from_sec(duration_s)
    msg.points = [point]
    return msg


# --- rospy plumbing ---------------------------------------------------------------------------

def master_uri() -> str:
    return os.environ.get("ROS_MASTER_URI", "http://localhost:11311")


class _TimeoutTransport(xmlrpc.client.Transport):
    def __init__(self, timeout_s):
        super().__init__()
        self._timeout = timeout_s

    def make_connection(self, host):
        conn = super().make_connection(host)
        conn.timeout = self._timeout
        return conn


def master_pid(uri: str | None = None, timeout_s: float = 1.0) -> int:
    """The ROS master's pid; raises OSError (or xmlrpc errors) when it does not answer."""
    proxy = xmlrpc.client.ServerProxy(uri or master_uri(), transport=_TimeoutTransport(timeout_s))
    code, msg, pid = proxy.getPid("/kiip_master_check")
    if code != 1:
        raise OSError(f"ROS master answered getPid with code {code}: {msg}")
    return int(pid)


def wait_for_master(timeout_s: float) -> None:
    """Returns once the ROS master answers; raises RuntimeError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            master_pid(timeout_s=min(1.0, timeout_s))
            return
        except (OSError, xmlrpc.client.Error) as e:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no ROS master at {master_uri()} within {timeout_s} s "
                                   f"({type(e).__name__}: {e}); is roscore running, and are "
                                   "ROS_MASTER_URI / ROS_IP set?") from None
            time.sleep(0.1)


_NODE_LOCK = threading.Lock()


def ensure_node(name: str, master_wait_s: float):
    """Initialises this process's rospy node once (rospy allows one per process); returns the
    rospy module."""
    (rospy,) = import_ros("rospy")
    with _NODE_LOCK:
        if not rospy.core.is_initialized():
            wait_for_master(master_wait_s)
            rospy.init_node(name, anonymous=True, disable_signals=True, log_level=rospy.WARN)
    return rospy


class _MasterWatchdog:
    """Asks the master for its pid every ``period_s``; ``error`` is set once it refuses the
    connection, or has not answered for ``timeout_s``."""

    def __init__(self, period_s, timeout_s):
        self.error = ""
        self._stop = threading.Event()
        self._uri = master_uri()
        self._thread = threading.Thread(target=self._run, args=(period_s, timeout_s),
                                        daemon=True, name="kiip-ros-master-watchdog")
        self._thread.start()

    def _run(self, period_s, timeout_s):
        last_answer = time.monotonic()
        while not self._stop.wait(period_s):
            try:
                master_pid(self._uri, timeout_s=timeout_s)
                last_answer = time.monotonic()
            except (OSError, xmlrpc.client.Error) as e:
                silent = time.monotonic() - last_answer
                if isinstance(e, ConnectionRefusedError) or silent >= timeout_s:
                    self.error = (f"the ROS master at {self._uri} stopped answering "
                                  f"({type(e).__name__}: {e}; no answer for {silent:.1f} s, "
                                  f"master_timeout_s = {timeout_s}); roscore died?")
                    return

    def stop(self):
        self._stop.set()


class ReceiptQueue:
    """A thread-safe queue of decoded messages, each with its ROS receive time (``now()``,
    rospy.get_time, read in the callback): ``take(until_s)`` pops those received at or before
    ROS time ``until_s`` (all of them with None), in their order."""

    def __init__(self, now):
        self._q, self._now = collections.deque(), now

    def put(self, item) -> None:
        self._q.append((self._now(), item))

    def take(self, until_s=None) -> list:
        out = []
        while self._q and (until_s is None or self._q[0][0] <= until_s):
            out.append(self._q.popleft()[1])
        return out

    def clear(self) -> None:
        self._q.clear()


def release_until(time_origin_s, t):
    """The ROS time up to which a poll at Diagram time ``t`` takes messages: ``time_origin_s``
    (the ROS time of Diagram time 0) + t, or None (everything) without an origin."""
    return None if time_origin_s is None else time_origin_s + t


class RosInterface:
    """The live station's rospy side: subscribers that decode into queues, trajectory
    publishers, and the master watchdog. One per station; ``close()`` unregisters."""

    def __init__(self, config: RosStationConfig, check_size=None):
        rospy = ensure_node(config.node_name, config.master_wait_s)
        if check_size is None:
            w, h = config.camera.width_px, config.camera.height_px
            check_size = lambda depth, what: check_depth_size(depth, what, w, h)  # noqa: E731
        (sensor_msgs, trajectory_msgs) = import_ros("sensor_msgs.msg", "trajectory_msgs.msg")
        self._rospy, self._config, self._check_size = rospy, config, check_size
        self._Trajectory = trajectory_msgs.JointTrajectory
        self._Point = trajectory_msgs.JointTrajectoryPoint
        self._joints, self._frames = ReceiptQueue(rospy.get_time), ReceiptQueue(rospy.get_time)
        # The ROS time of Diagram time 0 (task.hardware's runner sets it): a poll at Diagram
        # time t then takes only the messages received by ROS time origin + t, so a Diagram
        # that lags behind the robot still sees them at the times they came. None: every
        # message received so far.
        self.time_origin_s = None
        # Per topic: [messages received, first header.seq, last header.seq] since construction.
        self.received = {config.joint_state_topic: [0, -1, -1], config.depth_topic: [0, -1, -1]}
        self._subs = [
            rospy.Subscriber(config.joint_state_topic, sensor_msgs.JointState, self._on_joint,
                             queue_size=1000, tcp_nodelay=True),
            rospy.Subscriber(config.depth_topic, sensor_msgs.Image, self._on_depth,
                             queue_size=10, buff_size=1 << 23, tcp_nodelay=True)]
        self._pubs = {
            "arm": rospy.Publisher(config.arm_command_topic, self._Trajectory, queue_size=5),
            "head": rospy.Publisher(config.head_command_topic, self._Trajectory, queue_size=5)}
        if config.command_gripper:
            self._pubs["gripper"] = rospy.Publisher(config.gripper_command_topic,
                                                    self._Trajectory, queue_size=5)
        self._watchdog = _MasterWatchdog(config.master_check_period_s, config.master_timeout_s)

    def _count(self, topic, msg):
        c = self.received[topic]
        c[0] += 1
        c[1] = msg.header.seq if c[1] < 0 else c[1]
        c[2] = msg.header.seq

    def _on_joint(self, msg):
        self._count(self._config.joint_state_topic, msg)
        try:
            self._joints.put(decode_joint_state(msg, self._config.joint_state_topic))
        except StationInputError as e:
            self._joints.put(e)

    def _on_depth(self, msg):
        self._count(self._config.depth_topic, msg)
        try:
            self._frames.put(decode_depth(msg, self._config.depth_topic, self._check_size))
        except StationInputError as e:
            self._frames.put(e)
        except Exception as e:  # noqa: BLE001 -- a malformed message must become a fault
            self._frames.put(StationInputError(
                f"undecodable depth image on {self._config.depth_topic}: {e}"))

    def discard_pending(self):
        """Forgets the messages received so far (e.g. between two scans)."""
        self._joints.clear()
        self._frames.clear()

    def drain(self, t):
        until = release_until(self.time_origin_s, t)
        joints, frames = self._joints.take(until), self._frames.take(until)
        errors = [self._watchdog.error] if self._watchdog.error else []
        return joints, frames, errors

    def set_size_check(self, check_size):
        self._check_size = check_size

    def publish(self, group, names, positions, duration_s):
        pub = self._pubs.get(group)
        if pub is not None:
            pub.publish(make_trajectory(self._Trajectory, self._Point, self._rospy, names,
                                        positions, duration_s))

    def close(self):
        self._watchdog.stop()
        for x in self._subs + list(self._pubs.values()):
            x.unregister()


class RosBagSource:
    """Replays the joint-state and depth topics of a ROS 1 bag: ``drain(t)`` returns the
    messages recorded before bag start + t (read lazily, one message ahead)."""

    def __init__(self, path, config: RosStationConfig, check_size):
        (rosbag,) = import_ros("rosbag")
        self._config, self._check_size = config, check_size
        self._bag = rosbag.Bag(str(path))
        self._t0 = self._bag.get_start_time()
        self._it = self._bag.read_messages(topics=[config.joint_state_topic, config.depth_topic])
        self._next = next(self._it, None)
        if self._next is None:
            raise ValueError(f"bag {path} has no messages on {config.joint_state_topic} or "
                             f"{config.depth_topic}")

    def drain(self, t):
        joints, frames = [], []
        c = self._config
        while self._next is not None and self._next.timestamp.to_sec() - self._t0 < t:
            topic, msg = self._next.topic, self._next.message
            try:
                if topic == c.joint_state_topic:
                    joints.append(decode_joint_state(msg, topic))
                else:
                    frames.append(decode_depth(msg, topic, self._check_size))
            except StationInputError as e:
                (joints if topic == c.joint_state_topic else frames).append(e)
            self._next = next(self._it, None)
        return joints, frames, []

    def publish(self, group, names, positions, duration_s):
        pass   # replay: the commands go nowhere

    def close(self):
        self._bag.close()


# --- station systems --------------------------------------------------------------------------

class RosStampMatcher(StampMatcher):
    """StampMatcher fed by a RosInterface (live) or a RosBagSource (replay).

    .. pydrake_system::

        name: RosStampMatcher
        output_ports:
        - state_measured
        - depth_image_32f
        - depth_stamp
        - latest_joint_state
        - fault
        - stats
    """

    def __init__(self, camera_info, config: RosStationConfig):
        super().__init__(camera_info, config.matching, joint_source=config.joint_state_topic,
                         depth_source=config.depth_topic, name="station (ros)")
        self.source = None   # set by MakeRosStation (the source needs check_frame)

    def _receive(self, context, state):
        joints, frames, errors = self.source.drain(context.get_time())
        return joints, frames, errors, state.cursor


class RosTrajectoryCommander(LeafSystem):
    """Publishes the commanded body joints as JointTrajectory goals for the arm and head
    controllers (and the hand for the gripper controller) every ``command_period_s``.

    .. pydrake_system::

        name: RosTrajectoryCommander
        input_ports:
        - body_position_commanded
        - hand_position_commanded
        - latest_joint_state

    Each goal is one point reached after max(min_duration_s, max_i |target_i - q_i| /
    (speed_fraction * v_max_i)), from the newest measured joint state; nothing is published
    before the first joint state. Publishing is stateless, so a lost goal is re-sent.
    """

    def __init__(self, sink, *, command_period_s, speed_fraction, min_duration_s,
                 velocity_limits):
        super().__init__()
        self._sink = sink
        self._fraction, self._min = speed_fraction, min_duration_s
        self._vmax = np.asarray(velocity_limits, float)
        self.body_input = self.DeclareVectorInputPort("body_position_commanded", NUM_BODY)
        self.hand_input = self.DeclareVectorInputPort("hand_position_commanded", 1)
        self.latest_input = self.DeclareVectorInputPort("latest_joint_state", STATE_SIZE)
        self.DeclarePeriodicPublishEvent(command_period_s, 0.0, self._publish)

    def _duration(self, target, q, vmax):
        return max(self._min, float(np.max(np.abs(target - q) / (self._fraction * vmax))))

    def _publish(self, context):
        q, _, stamp = split_state(self.latest_input.Eval(context))
        if not math.isfinite(stamp):
            return
        target = np.r_[self.body_input.Eval(context), self.hand_input.Eval(context)]
        if not np.all(np.isfinite(target)):
            return
        for group, sl, names in (("arm", slice(0, 5), ARM_JOINTS),
                                 ("head", slice(5, 7), HEAD_JOINTS),
                                 ("gripper", slice(7, 8), HAND_JOINTS)):
            self._sink.publish(group, names, target[sl],
                               self._duration(target[sl], q[sl], self._vmax[sl]))


def add_ros_scan_systems(builder, config: RosStationConfig, *, bag_path=None, interface=None,
                         sink=None):
    """Adds the scan's systems of a ROS station to ``builder``: the stamp matcher (fed by a live
    RosInterface, ``interface``, or the bag at ``bag_path``) and the trajectory commander
    (publishing through ``sink``, the source by default). Returns (matcher, commander,
    source)."""
    camera_info = config.camera.camera_info()
    matcher = builder.AddNamedSystem("stamp_matcher", RosStampMatcher(camera_info, config))
    if bag_path is not None:
        source = RosBagSource(bag_path, config, matcher.check_frame)
    elif interface is not None:
        source = interface
        interface.set_size_check(matcher.check_frame)
    else:
        source = RosInterface(config, matcher.check_frame)
    matcher.source = source
    kin = HsrKinematics()
    _, _, vmax = measured_joint_limits(kin.plant, kin.model_instance)
    commander = builder.AddNamedSystem("trajectory_commander", RosTrajectoryCommander(
        sink or source, command_period_s=config.command_period_s,
        speed_fraction=config.trajectory_speed_fraction,
        min_duration_s=config.min_trajectory_duration_s, velocity_limits=vmax))
    builder.Connect(matcher.latest_joint_output, commander.latest_input)
    return matcher, commander, source


def MakeRosStation(config: RosStationConfig | None = None, *, bag_path=None, interface=None,
                   name="ros_station") -> HardwareStation:
    """Builds the ROS station: live over rospy (initialising this process's node; the master
    must answer within ``master_wait_s``), or replaying ``bag_path``. ``interface`` reuses a
    RosInterface (its subscriptions) made with the same config, e.g. for several scans in one
    process; it is then not closed with the station. Exports ``station.STATION_PORTS`` plus
    ``station.fault`` and ``station.stats``; call the returned station's ``close()`` when done.
    (``ros_task.MakeRosTaskStation`` adds the task's ports.)"""
    config = config or RosStationConfig()
    config.validate()
    builder = DiagramBuilder()
    matcher, commander, source = add_ros_scan_systems(builder, config, bag_path=bag_path,
                                                      interface=interface)
    export_station_ports(builder, matcher, commander.body_input, commander.hand_input)
    diagram = builder.Build()
    diagram.set_name(name)
    return HardwareStation(diagram, config.camera.camera_info(), matcher, config,
                           close=(lambda: None) if interface is not None else source.close)


# --- the simulated robot's side of the ROS interface -----------------------------------------

class RosRobotTransport:
    """What ``kiip sim-robot --ros`` speaks: publishes /hsrb/joint_states and the depth topic,
    and keeps the newest positions commanded on the arm, head and gripper topics."""

    def __init__(self, config: RosStationConfig, *, depth_encoding="16UC1",
                 node_name="kiip_sim_robot"):
        rospy = ensure_node(node_name, config.master_wait_s)
        (sensor_msgs, trajectory_msgs) = import_ros("sensor_msgs.msg", "trajectory_msgs.msg")
        self._rospy, self._msgs = rospy, sensor_msgs
        self._encoding = depth_encoding
        self._lock = threading.Lock()
        self._command = {}
        self.commands_received = 0
        self._joint_pub = rospy.Publisher(config.joint_state_topic, sensor_msgs.JointState,
                                          queue_size=50, tcp_nodelay=True)
        self._depth_pub = rospy.Publisher(config.depth_topic, sensor_msgs.Image, queue_size=5)
        self._subs = [rospy.Subscriber(topic, trajectory_msgs.JointTrajectory, self._on_command,
                                       queue_size=10)
                      for topic in (config.arm_command_topic, config.head_command_topic,
                                    config.gripper_command_topic)]
        self._watchdog = _MasterWatchdog(config.master_check_period_s, config.master_timeout_s)

    def _on_command(self, msg):
        if not msg.points:
            return
        point = msg.points[-1]
        with self._lock:
            self._command.update(zip(msg.joint_names, point.positions))
            self.commands_received += 1

    def latest_command(self) -> dict:
        with self._lock:
            return dict(self._command)

    def publish_joint_state(self, stamp_s, names, q, v, effort=None):
        msg = self._msgs.JointState()
        msg.header.stamp = self._rospy.Time.from_sec(stamp_s)
        msg.name = list(names)
        msg.position = [float(x) for x in q]
        msg.velocity = [float(x) for x in v]
        if effort is not None:   # the motors' efforts (the hand's tells a grip), N*m or N
            msg.effort = [float(x) for x in effort]
        self._joint_pub.publish(msg)

    def publish_depth(self, stamp_s, seq, depth_m, encoding=None):
        del seq   # rospy numbers header.seq itself
        msg = encode_depth(self._msgs.Image, self._rospy, depth_m, stamp_s,
                           encoding=self._encoding)
        if encoding is not None:
            msg.encoding = encoding   # a fault: a label that does not match the data
        self._depth_pub.publish(msg)

    def error(self) -> str:
        return self._watchdog.error

    def close(self):
        self._watchdog.stop()
        for x in self._subs + [self._joint_pub, self._depth_pub]:
            x.unregister()
