"""The LCM station backend: the robot's joint states and head depth frames arrive over LCM, and
the arm (and optionally the gripper) commands leave over LCM, behind the same ports as the
simulated station (``kiip_drake.station.STATION_PORTS``).

Messages (Drake's lcmtypes):
  * joint state: ``lcmt_robot_state`` (utime in us, joint names and float positions; no
    velocities: the receiver differentiates the two joint states that bracket a frame);
  * depth: ``lcmt_image_array`` whose first PIXEL_FORMAT_DEPTH image is used: CHANNEL_TYPE_FLOAT32
    in metres or CHANNEL_TYPE_UINT16 in millimetres, uncompressed or zlib; header.utime is the
    frame's stamp and header.seq its sequence number;
  * arm command: ``lcmt_robot_state`` with the 7 BODY_JOINTS (arm and head) positions;
    gripper command: ``lcmt_robot_state`` with hand_motor_joint (only with command_gripper).

Drake's LcmSubscriberSystem / LcmPublisherSystem do the transport (with an LcmInterfaceSystem
pumping the DrakeLcm); StampMatcher (``stamp_matching``) pairs frames with joint states.
LcmSubscriberSystem keeps only the newest message, and the matcher looks every poll_period_s
(1/120 s by default), so a joint state is missed only when two arrive within one poll; a miss
just widens an interpolation interval.

An LCM log (the ``lcm`` package's EventLog format, as written by ``lcm-logger`` or by
``LcmLogRecorder``) replays through the same Diagram with ``MakeLcmStation(log_path=...)``:
``LcmLogSource`` systems stand in for the subscribers and present each channel's newest message
received strictly before the current time (relative to the log's first event), which is what
the subscribers present live; a log recorded in-process by LcmLogRecorder therefore replays to
the same grid.
"""

import dataclasses as dc
import zlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from drake import lcmt_image, lcmt_image_array, lcmt_robot_state

from kiip_drake.robot import BODY_JOINTS, HAND_JOINTS, MEASURED_JOINTS
from kiip_drake.station.stamp_matching import (
    DepthFrame, HardwareCameraConfig, HardwareStation, JointSample, StampMatcher,
    StampMatchingConfig, StationInputError, export_station_ports, positions_by_name)
from kiip_drake.station.task_receiver import check_task_fields


@dc.dataclass
class LcmStationConfig:
    """The ``!Lcm`` station backend."""

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    joint_state_channel: str = "HSR_JOINT_STATE"
    depth_channel: str = "HSR_HEAD_DEPTH"
    arm_command_channel: str = "HSR_ARM_COMMAND"
    gripper_command_channel: str = "HSR_GRIPPER_COMMAND"
    # Publish hand.position_commanded on gripper_command_channel. Off by default: on the robot
    # the object is held by the grasp controller, and the scan must not change the grip.
    command_gripper: bool = False
    command_period_s: float = 0.02
    camera: HardwareCameraConfig = dc.field(default_factory=HardwareCameraConfig)
    matching: StampMatchingConfig = dc.field(default_factory=StampMatchingConfig)
    # --- the task's ports (station.lcm_task: base, odometry, grasp, hand state) -------------
    # Message types and fields: see station.lcm_task's docstring.
    base_command_channel: str = "HSR_BASE_COMMAND"          # lcmt_robot_plan
    odometry_channel: str = "HSR_BASE_ODOMETRY"             # lcmt_robot_state
    grasp_command_channel: str = "HSR_GRIPPER_EFFORT"       # lcmt_robot_state
    grasp_status_channel: str = "HSR_GRIPPER_GRASP_STATUS"  # lcmt_robot_state
    hand_state_channel: str = "HSR_GRIPPER_STATE"           # lcmt_robot_state
    # The robot's clock: an lcmt_header whose utime is its time in us (kiip sim-robot --lcm
    # --scenario publishes it). With use_sim_clock the runner (kiip run --backend lcm) runs on
    # it, as a ROS node on /clock under /use_sim_time (a simulation slower than real time);
    # without, on this machine's wall clock (a real robot's stamps are its wall clock).
    clock_channel: str = "HSR_CLOCK"
    use_sim_clock: bool = False
    # The base's virtual joints (as the omni base controller's): x, y, yaw.
    base_joints: list[str] = dc.field(default_factory=lambda: ["odom_x", "odom_y", "odom_t"])
    hand_joint: str = "hand_motor_joint"
    # The grasp command's effort = grasp_effort_sign * hand.effort_commanded: the HSR closes on
    # a negative effort; the station's port is a positive closing effort.
    grasp_effort_sign: float = -1.0
    # Base goals: duration from the distance to go at these speeds (times
    # trajectory_speed_fraction), at least min_trajectory_duration_s.
    base_speed_mps: float = 0.2
    base_yaw_rate_radps: float = 0.5
    trajectory_speed_fraction: float = 0.5
    min_trajectory_duration_s: float = 0.2
    # The task ports' receiver polls its messages at this period, s.
    task_poll_period_s: float = 0.01
    # Faults: no odometry within this long of start, or none for this long, s.
    odometry_startup_timeout_s: float = 5.0
    odometry_timeout_s: float = 0.5
    # Faults: a grasp command the robot has not acknowledged on grasp_status_channel within
    # this long, or that has no result within the second, s.
    grasp_answer_timeout_s: float = 1.0
    grasp_result_timeout_s: float = 5.0
    # Faults: a base pose commanded and held that the odometry has not come within these
    # tolerances of by base_goal_time_factor times its goal's duration plus base_goal_slack_s.
    base_goal_tolerance_m: float = 0.05
    base_goal_tolerance_rad: float = 0.05
    base_goal_time_factor: float = 1.5
    base_goal_slack_s: float = 3.0

    def validate(self):
        if not 1e-3 <= self.command_period_s <= 1.0:
            raise ValueError(f"command_period_s={self.command_period_s} must be in [0.001, 1] s")
        for name in ("joint_state_channel", "depth_channel", "arm_command_channel",
                     "gripper_command_channel", "base_command_channel", "odometry_channel",
                     "grasp_command_channel", "grasp_status_channel", "hand_state_channel",
                     "clock_channel", "hand_joint"):
            if not getattr(self, name):
                raise ValueError(f"LcmStationConfig.{name} must not be empty")
        seen = {}
        for name in CHANNEL_FIELDS:
            channel = getattr(self, name)
            if channel in seen:
                raise ValueError(f"LcmStationConfig.{name}={channel!r} is also its "
                                 f"{seen[channel]}; each channel needs its own name")
            seen[channel] = name
        check_task_fields(self, "LcmStationConfig")
        self.matching.validate()


# The station's channels, each its own.
CHANNEL_FIELDS = ("joint_state_channel", "depth_channel", "arm_command_channel",
                  "gripper_command_channel", "base_command_channel", "odometry_channel",
                  "grasp_command_channel", "grasp_status_channel", "hand_state_channel",
                  "clock_channel")


# --- message codecs ---------------------------------------------------------------------------

def encode_robot_state(utime: int, names, positions) -> lcmt_robot_state:
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(names)
    msg.joint_name = list(names)
    msg.joint_position = [float(x) for x in positions]
    return msg


# Value names in an lcmt_robot_state beyond a joint's position (station.lcm_task).
VELOCITY, EFFORT = ".velocity", ".effort"


def encode_hand_state(stamp_s, joint, q, v, effort) -> lcmt_robot_state:
    """The hand state message of the task's channels: ``joint``, its velocity and effort."""
    return encode_robot_state(round(stamp_s * 1e6), [joint, joint + VELOCITY, joint + EFFORT],
                              [q, v, effort])


def decode_joint_state(msg, channel: str) -> JointSample:
    q = positions_by_name(msg.joint_name, msg.joint_position, MEASURED_JOINTS,
                          f"lcmt_robot_state on {channel}")
    return JointSample(msg.utime * 1e-6, q, None)


def encode_depth(depth_m: np.ndarray, utime: int, seq: int, *, depth_format="16U",
                 compress=True, pixel_format=lcmt_image.PIXEL_FORMAT_DEPTH,
                 frame_name="head_rgbd_sensor_link") -> lcmt_image_array:
    """An lcmt_image_array holding one depth image: "16U" (mm, 0 = no return) or "32F" (m)."""
    depth_m = np.asarray(depth_m, np.float32)
    h, w = depth_m.shape
    image = lcmt_image()
    image.header.utime, image.header.seq, image.header.frame_name = int(utime), int(seq), frame_name
    image.width, image.height = w, h
    if depth_format == "16U":
        mm = np.where(np.isfinite(depth_m) & (depth_m > 0), np.rint(depth_m * 1000.0), 0.0)
        raw = np.clip(mm, 0, 65535).astype("<u2").tobytes()
        image.channel_type, image.row_stride = lcmt_image.CHANNEL_TYPE_UINT16, 2 * w
    elif depth_format == "32F":
        raw = depth_m.astype("<f4").tobytes()
        image.channel_type, image.row_stride = lcmt_image.CHANNEL_TYPE_FLOAT32, 4 * w
    else:
        raise ValueError(f"depth_format {depth_format!r}: expected '16U' or '32F'")
    image.pixel_format = pixel_format
    image.bigendian = False
    if compress:
        raw = zlib.compress(raw, 1)
        image.compression_method = lcmt_image.COMPRESSION_METHOD_ZLIB
    else:
        image.compression_method = lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    image.data, image.size = raw, len(raw)
    msg = lcmt_image_array()
    msg.header.utime, msg.header.seq, msg.header.frame_name = int(utime), int(seq), frame_name
    msg.num_images, msg.images = 1, [image]
    return msg


_DEPTH_TYPES = {lcmt_image.CHANNEL_TYPE_FLOAT32: ("f4", 1.0, "32-bit float metres"),
                lcmt_image.CHANNEL_TYPE_UINT16: ("u2", 1e-3, "16-bit millimetres")}


def decode_depth(msg, channel: str, check_size) -> DepthFrame:
    """The depth image of an lcmt_image_array as metres; raises a fatal StationInputError for
    anything but a FLOAT32 (m) or UINT16 (mm) depth image, uncompressed or zlib, of the camera's
    size (``check_size(depth, what)``)."""
    what = f"on {channel}"
    images = [im for im in msg.images if im.pixel_format == lcmt_image.PIXEL_FORMAT_DEPTH]
    if not images:
        raise StationInputError(
            f"lcmt_image_array {what} has no PIXEL_FORMAT_DEPTH image (pixel formats "
            f"{[im.pixel_format for im in msg.images]}); expected a depth image")
    im = images[0]
    if im.channel_type not in _DEPTH_TYPES:
        raise StationInputError(
            f"depth image {what} has channel_type {im.channel_type}; expected "
            f"CHANNEL_TYPE_FLOAT32 (metres) or CHANNEL_TYPE_UINT16 (millimetres)")
    kind, scale, _ = _DEPTH_TYPES[im.channel_type]
    data = im.data
    if im.compression_method == lcmt_image.COMPRESSION_METHOD_ZLIB:
        data = zlib.decompress(data)
    elif im.compression_method != lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED:
        raise StationInputError(f"depth image {what} has compression_method "
                                f"{im.compression_method}; expected none or zlib")
    dtype = np.dtype((">" if im.bigendian else "<") + kind)
    if im.row_stride < im.width * dtype.itemsize or len(data) < im.row_stride * im.height:
        raise StationInputError(f"depth image {what}: {len(data)} bytes do not hold "
                                f"{im.width}x{im.height} pixels at row_stride {im.row_stride}")
    rows = np.frombuffer(data, np.uint8, im.row_stride * im.height).reshape(im.height, -1)
    pixels = rows[:, :im.width * dtype.itemsize].copy().view(dtype).reshape(im.height, im.width)
    depth = pixels.astype(np.float32)
    if scale != 1.0:
        depth *= np.float32(scale)
    check_size(depth, what)
    return DepthFrame(msg.header.utime * 1e-6, depth, int(msg.header.seq))


# --- station systems --------------------------------------------------------------------------

class LcmStampMatcher(StampMatcher):
    """StampMatcher fed by LcmSubscriberSystems (or LcmLogSources).

    .. pydrake_system::

        name: LcmStampMatcher
        input_ports:
        - joint_state_message
        - depth_message
        output_ports:
        - state_measured
        - depth_image_32f
        - depth_stamp
        - latest_joint_state
        - fault
        - stats

    A message is new when its key differs from the last one seen (kept in the state's cursor):
    (utime, num_joints) for joint states and (utime, seq) for depth. Default-constructed messages
    (no joints / no images: nothing received yet) are ignored.
    """

    def __init__(self, camera_info, config: LcmStationConfig):
        super().__init__(camera_info, config.matching, joint_source=config.joint_state_channel,
                         depth_source=config.depth_channel, name="station (lcm)")
        self._channels = (config.joint_state_channel, config.depth_channel)
        self.joint_message_input = self.DeclareAbstractInputPort(
            "joint_state_message", AbstractValue.Make(lcmt_robot_state()))
        self.depth_message_input = self.DeclareAbstractInputPort(
            "depth_message", AbstractValue.Make(lcmt_image_array()))

    def _receive(self, context, state):
        joint_key, depth_key = state.cursor or (None, None)
        joints, frames = [], []
        j = self.joint_message_input.Eval(context)
        if j.num_joints > 0 and (j.utime, j.num_joints) != joint_key:
            joint_key = (j.utime, j.num_joints)
            try:
                joints.append(decode_joint_state(j, self._channels[0]))
            except StationInputError as e:
                joints.append(e)
        d = self.depth_message_input.Eval(context)
        if d.num_images > 0 and (d.header.utime, d.header.seq) != depth_key:
            depth_key = (d.header.utime, d.header.seq)
            try:
                frames.append(decode_depth(d, self._channels[1], self.check_frame))
            except StationInputError as e:
                frames.append(e)
            except (ValueError, zlib.error) as e:
                frames.append(StationInputError(f"undecodable depth image on "
                                                f"{self._channels[1]}: {e}"))
        return joints, frames, [], (joint_key, depth_key)


class JointCommandEncoder(LeafSystem):
    """Encodes a joint position command as an lcmt_robot_state (utime = context time).

    .. pydrake_system::

        name: JointCommandEncoder
        input_ports:
        - position_commanded
        output_ports:
        - lcmt_robot_state
    """

    def __init__(self, joint_names):
        super().__init__()
        self._names = list(joint_names)
        self.command_input = self.DeclareVectorInputPort("position_commanded", len(self._names))
        self.message_output = self.DeclareAbstractOutputPort(
            "lcmt_robot_state", lambda: AbstractValue.Make(lcmt_robot_state()), self._calc)

    def _calc(self, context, output):
        output.set_value(encode_robot_state(round(context.get_time() * 1e6), self._names,
                                            self.command_input.Eval(context)))


class LcmLog:
    """The events of an LCM log file (lcm.EventLog format), by channel, with times in seconds
    relative to the first event."""

    def __init__(self, path, channels):
        import lcm  # the `lcm` pip package

        self.path = str(path)
        self.events = {c: ([], []) for c in channels}
        first = None
        log = lcm.EventLog(self.path, "r")
        try:
            for event in log:
                first = event.timestamp if first is None else first
                if event.channel in self.events:
                    times, data = self.events[event.channel]
                    times.append(event.timestamp - first)
                    data.append(event.data)
        finally:
            log.close()
        if first is None:
            raise ValueError(f"LCM log {self.path} has no events")

    def duration_s(self) -> float:
        return max((t[-1] for t, _ in self.events.values() if t), default=0) * 1e-6


class LcmLogSource(LeafSystem):
    """Plays one channel of an LcmLog: outputs the newest message received strictly before the
    context time (log time relative to its first event), as an LcmSubscriberSystem would show it
    live; a default-constructed message before the first.

    .. pydrake_system::

        name: LcmLogSource
        output_ports:
        - message
    """

    def __init__(self, log: LcmLog, channel: str, lcm_type):
        super().__init__()
        self._times, self._data = (np.asarray(log.events[channel][0], np.int64),
                                   log.events[channel][1])
        self._type = lcm_type
        self._memo = (None, lcm_type())
        self.message_output = self.DeclareAbstractOutputPort(
            "message", lambda: AbstractValue.Make(lcm_type()), self._calc,
            prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        # Received strictly before t: event time < t - 0.5 us (times are whole microseconds).
        k = int(np.searchsorted(self._times, context.get_time() * 1e6 - 0.5, side="left")) - 1
        if k < 0:
            output.set_value(self._type())
            return
        if self._memo[0] != k:  # decoding is a pure function of k: memoise it
            self._memo = (k, self._type.decode(self._data[k]))
        output.set_value(self._memo[1])


class LcmLogRecorder(LeafSystem):
    """Records every message on a DrakeLcm to an LCM log file (lcm.EventLog format), stamped with
    the Diagram time at which it was received, for in-process runs whose clock is the Diagram's
    (``lcm-logger`` does the same for a live robot, with wall-clock stamps).

    .. pydrake_system::

        name: LcmLogRecorder

    Messages are handled while the Simulator computes its next step, right after the step that
    published them; a per-step publish event keeps the time of the last completed step, so each
    message is stamped with the time it was published. ``close()`` ends the file.
    """

    def __init__(self, lcm, path):
        import lcm as lcm_pkg

        super().__init__()
        self._log = lcm_pkg.EventLog(str(path), "w", overwrite=True)
        self._now_us = 0
        self.count = 0
        lcm.SubscribeAllChannels(self._on_message)
        self.DeclarePerStepPublishEvent(self._tick)

    def _tick(self, context):
        self._now_us = round(context.get_time() * 1e6)

    def _on_message(self, channel, data):
        if self._log is not None:
            self._log.write_event(self._now_us, channel, bytes(data))
            self.count += 1

    def close(self):
        if self._log is not None:
            self._log.close()
            self._log = None


def add_lcm_scan_systems(builder, config: LcmStationConfig, *, lcm=None, log_path=None):
    """Adds the scan's part of an LCM station to ``builder``: the joint-state and depth
    subscribers on ``lcm`` (a DrakeLcm; made from ``config.lcm_url`` when None) pumped by an
    LcmInterfaceSystem, or, with ``log_path``, LcmLogSources playing that log (the commands
    then go to a private memq:// bus); the stamp matcher; the arm command's encoder and
    publisher; the gripper's encoder (published only with ``config.command_gripper``).
    Returns (matcher, arm encoder, hand encoder, the DrakeLcm the commands go to)."""
    camera_info = config.camera.camera_info()
    if log_path is not None:
        log = LcmLog(log_path, [config.joint_state_channel, config.depth_channel])
        joint_src = builder.AddNamedSystem("joint_state_log", LcmLogSource(
            log, config.joint_state_channel, lcmt_robot_state))
        depth_src = builder.AddNamedSystem("depth_log", LcmLogSource(
            log, config.depth_channel, lcmt_image_array))
        lcm = bus = DrakeLcm("memq://")
    else:
        lcm = lcm if lcm is not None else DrakeLcm(config.lcm_url)
        bus = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
        joint_src = builder.AddNamedSystem("joint_state_subscriber", LcmSubscriberSystem.Make(
            config.joint_state_channel, lcmt_robot_state, bus))
        depth_src = builder.AddNamedSystem("depth_subscriber", LcmSubscriberSystem.Make(
            config.depth_channel, lcmt_image_array, bus))
    matcher = builder.AddNamedSystem("stamp_matcher", LcmStampMatcher(camera_info, config))
    builder.Connect(joint_src.get_output_port(0), matcher.joint_message_input)
    builder.Connect(depth_src.get_output_port(0), matcher.depth_message_input)
    arm = builder.AddNamedSystem("arm_command_encoder", JointCommandEncoder(BODY_JOINTS))
    arm_pub = builder.AddNamedSystem("arm_command_publisher", LcmPublisherSystem.Make(
        config.arm_command_channel, lcmt_robot_state, bus, publish_period=config.command_period_s))
    builder.Connect(arm.message_output, arm_pub.get_input_port())
    hand = builder.AddNamedSystem("gripper_command_encoder", JointCommandEncoder(HAND_JOINTS))
    if config.command_gripper:
        hand_pub = builder.AddNamedSystem("gripper_command_publisher", LcmPublisherSystem.Make(
            config.gripper_command_channel, lcmt_robot_state, bus,
            publish_period=config.command_period_s))
        builder.Connect(hand.message_output, hand_pub.get_input_port())
    return matcher, arm, hand, lcm


def MakeLcmStation(config: LcmStationConfig | None = None, *, lcm=None, log_path=None,
                   name="lcm_station") -> HardwareStation:
    """Builds the LCM station: subscribers for joint states and depth on ``lcm`` (a DrakeLcm;
    made from ``config.lcm_url`` when None), or, with ``log_path``, LcmLogSources playing that
    log (the commands then go to a private memq:// bus). Exports ``station.STATION_PORTS`` plus
    ``station.fault`` and ``station.stats``."""
    config = config or LcmStationConfig()
    config.validate()
    builder = DiagramBuilder()
    matcher, arm, hand, _ = add_lcm_scan_systems(builder, config, lcm=lcm, log_path=log_path)
    export_station_ports(builder, matcher, arm.command_input, hand.command_input)
    diagram = builder.Build()
    diagram.set_name(name)
    return HardwareStation(diagram, config.camera.camera_info(), matcher, config)


# --- the simulated robot's side of the LCM interface -----------------------------------------

class LcmRobotTransport:
    """What ``kiip sim-robot --lcm`` speaks: publishes joint states and depth frames and keeps
    the newest commanded joint positions (see commands/sim_robot.py for the bridge system)."""

    def __init__(self, lcm, config: LcmStationConfig, *, depth_format="16U", compress=True):
        self._lcm, self._config = lcm, config
        self._format, self._compress = depth_format, compress
        self._command = {}
        self.commands_received = 0
        for channel in (config.arm_command_channel, config.gripper_command_channel):
            lcm.Subscribe(channel, self._on_command)

    def _on_command(self, data):
        msg = lcmt_robot_state.decode(data)
        self._command.update(zip(msg.joint_name, msg.joint_position))
        self.commands_received += 1

    def latest_command(self) -> dict:
        return dict(self._command)

    def publish_joint_state(self, stamp_s, names, q, v, effort=None):
        """Joint positions on the joint-state channel (lcmt_robot_state has no velocities);
        with velocities and efforts (as RosRobotTransport's), also the hand joint's position,
        velocity and effort on the task's hand-state channel (``hand_state_channel``)."""
        msg = encode_robot_state(round(stamp_s * 1e6), names, q)
        self._lcm.Publish(self._config.joint_state_channel, msg.encode())
        names = list(names)
        if effort is not None and v is not None and self._config.hand_joint in names:
            i = names.index(self._config.hand_joint)
            self._lcm.Publish(self._config.hand_state_channel, encode_hand_state(
                stamp_s, self._config.hand_joint, q[i], v[i], effort[i]).encode())

    def publish_depth(self, stamp_s, seq, depth_m, encoding=None):
        pixel_format = lcmt_image.PIXEL_FORMAT_DEPTH
        fmt = self._format
        if encoding is not None:   # a fault: publish what the label says
            fmt = {"16UC1": "16U", "32FC1": "32F"}.get(encoding, fmt)
            if encoding not in ("16UC1", "32FC1"):
                pixel_format = lcmt_image.PIXEL_FORMAT_RGB
        msg = encode_depth(depth_m, round(stamp_s * 1e6), seq, depth_format=fmt,
                           compress=self._compress, pixel_format=pixel_format)
        self._lcm.Publish(self._config.depth_channel, msg.encode())

    def error(self) -> str:
        return ""

    def close(self):
        pass
