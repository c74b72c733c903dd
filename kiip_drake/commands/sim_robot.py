"""``kiip sim-robot``: the simulated HSR speaking the real robot's interface.

Runs the simulated station (MakeSimStation holding an object at a sampled grasp, starting at
the protocol's first scan pose) in real time and exposes it the way the robot does: joint states
at 100 Hz and head depth frames at 30 Hz out, arm / head / gripper position commands in, over
ROS 1 (``--ros``: the HSR's topics) or LCM (``--lcm``: the LCM station's channels). A
``kiip scan --backend ros|lcm`` then scans against it exactly as against the robot.

With ``--scenario SCENARIO [--seed N] [--truth-json T]`` it is the whole pile task's robot
instead (``task.sim_robot``): the dynamic pile simulation of ``kiip run`` for that scenario and
seed behind every topic and action of the ROS task station (``--ros``: joint states, depth,
odometry, arm / head / base / gripper commands, the grasp action) or every channel of the LCM
one (``--lcm``), publishing its clock (``/clock``, or ``HSR_CLOCK`` over LCM: both sides can
run on simulation time, ``/use_sim_time`` or ``use_sim_clock``); its topics or channels are
``--station-config``'s, else the scenario's own ``!Ros`` / ``!Lcm`` station's, else the
defaults. On SIGINT/SIGTERM it writes T, where
each object ended up (ground truth: ``bin:LABEL``, ``table``, ``floor``, ``hand``). Its
faults: ``odometry-stop:S``, ``joint-stop:S`` (S s after the first command), ``grasp-silent``
(no grasp action server), ``base-offset:M`` (the base settles M m behind every goal).

``--fault`` injects the failures the hardware stations must report (for their tests):
``depth-stop:S`` (no depth after S s), ``depth-drop:P`` (drop a fraction P of the frames),
``depth-encoding:ENC`` (label the frames ENC), ``depth-size:WxH`` (publish a WxH crop),
``joint-stale:S`` (joint-state stamps S s old), ``joint-out-of-order`` (swap consecutive joint
states), ``arm-jitter:RAD`` (the arm oscillates by RAD at 2 Hz: it never settles),
``arm-stuck`` (arm commands are ignored).
"""

import argparse
import dataclasses as dc
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake import station as ports
from kiip_drake.robot import HAND_JOINTS, MEASURED_JOINTS
from kiip_drake.systems.joint_state import NUM_BODY, STATE_SIZE, split_state
from kiip_drake.validate import (InputError, input_file_arg, output_file_arg, parse_float,
                                 parse_int, seed_arg)


@dc.dataclass
class SimRobotFaults:
    """Failures the simulated robot can be told to produce (see the module docstring)."""

    depth_stop_after_s: float = math.inf
    depth_drop_fraction: float = 0.0
    depth_encoding: str = ""
    depth_size_px: list[int] = dc.field(default_factory=list)
    joint_stamp_offset_s: float = 0.0
    joint_out_of_order: bool = False
    arm_jitter_rad: float = 0.0
    arm_stuck: bool = False
    seed: int = 0


FAULT_FORMS = ("depth-stop:S (seconds >= 0), depth-drop:P (a fraction in [0, 1]), "
               "depth-encoding:ENC, depth-size:WxH (pixels >= 1), joint-stale:S (seconds >= 0), "
               "joint-out-of-order, arm-jitter:RAD (radians in (0, 0.5]) or arm-stuck")


def parse_fault(text: str, faults: SimRobotFaults) -> SimRobotFaults:
    """Applies one ``--fault NAME[:VALUE]`` to ``faults``; raises ValueError naming it and the
    accepted forms and ranges (NaN, infinities and out-of-range values are refused)."""
    name, _, value = str(text).partition(":")
    what = f"--fault {text!r}: value"
    try:
        if name == "depth-stop":
            return dc.replace(faults, depth_stop_after_s=parse_float(value, what=what,
                                                                     minimum=0.0))
        if name == "depth-drop":
            return dc.replace(faults, depth_drop_fraction=parse_float(
                value, what=what, minimum=0.0, maximum=1.0))
        if name == "depth-encoding" and value.strip():
            return dc.replace(faults, depth_encoding=value)
        if name == "depth-size":
            parts = value.lower().split("x")
            if len(parts) != 2:
                raise InputError(f"--fault {text!r}: expected depth-size:WxH, e.g. "
                                 "depth-size:320x240")
            w, h = (parse_int(x, what=what, minimum=1, maximum=100_000) for x in parts)
            return dc.replace(faults, depth_size_px=[w, h])
        if name == "joint-stale":
            return dc.replace(faults, joint_stamp_offset_s=-parse_float(value, what=what,
                                                                        minimum=0.0))
        if name == "joint-out-of-order" and not value:
            return dc.replace(faults, joint_out_of_order=True)
        if name == "arm-jitter":
            return dc.replace(faults, arm_jitter_rad=parse_float(
                value, what=what, minimum=0.0, open_minimum=True, maximum=0.5))
        if name == "arm-stuck" and not value:
            return dc.replace(faults, arm_stuck=True)
    except InputError as e:
        raise InputError(f"{e}; --fault takes {FAULT_FORMS}") from None
    raise InputError(f"--fault {text!r}: unknown fault; expected {FAULT_FORMS}")


def fault_arg(text: str) -> str:
    """argparse ``type=`` of --fault: the text, once ``parse_fault`` (the held object's) or
    ``task.sim_robot.parse_pile_fault`` (the pile's, with --scenario) accepts it."""
    from kiip_drake.task.sim_robot import PILE_FAULT_NAMES, PileFaults, parse_pile_fault

    try:
        if str(text).partition(":")[0] in PILE_FAULT_NAMES:
            parse_pile_fault(text, PileFaults())
        else:
            parse_fault(text, SimRobotFaults())
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def duration_arg(text: str) -> float:
    """argparse ``type=`` of --duration-s: seconds > 0 (``inf``: until a signal)."""
    try:
        return parse_float(text, what="--duration-s", minimum=0.0, open_minimum=True,
                           allow_inf=True)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


class FaultInjector:
    """Wraps a robot transport (LcmRobotTransport, RosRobotTransport) and applies
    SimRobotFaults to what passes through. It is the test double's wire, not a Drake system:
    the one message it holds back (joint-out-of-order) lives here."""

    WRIST_ROLL = MEASURED_JOINTS.index("wrist_roll_joint")

    def __init__(self, transport, faults: SimRobotFaults):
        self.transport, self.faults = transport, faults
        self._held = None
        self.frames_dropped = 0

    def latest_command(self) -> dict:
        cmd = self.transport.latest_command()
        if self.faults.arm_stuck:
            cmd = {k: v for k, v in cmd.items() if k in HAND_JOINTS}
        return cmd

    def publish_joint_state(self, t, stamp_s, names, q, v):
        f = self.faults
        q, v = np.array(q, float), np.array(v, float)
        if f.arm_jitter_rad:
            w = 2 * math.pi * 2.0
            q[self.WRIST_ROLL] += f.arm_jitter_rad * math.sin(w * t)
            v[self.WRIST_ROLL] += f.arm_jitter_rad * w * math.cos(w * t)
        args = (stamp_s + f.joint_stamp_offset_s, names, q, v)
        if f.joint_out_of_order:
            if self._held is None:
                self._held = args
                return
            self.transport.publish_joint_state(*args)
            args, self._held = self._held, None
        self.transport.publish_joint_state(*args)

    def publish_depth(self, t, stamp_s, seq, depth_m):
        f = self.faults
        if t > f.depth_stop_after_s or (
                f.depth_drop_fraction > 0
                and np.random.default_rng([f.seed, seq]).random() < f.depth_drop_fraction):
            self.frames_dropped += 1
            return
        if f.depth_size_px:
            w, h = f.depth_size_px
            depth_m = np.full((h, w), np.inf, np.float32) if (
                h > depth_m.shape[0] or w > depth_m.shape[1]) else depth_m[:h, :w]
        self.transport.publish_depth(stamp_s, seq, depth_m, encoding=f.depth_encoding or None)


class SimRobotBridge(LeafSystem):
    """Connects the simulated station to a robot transport: publishes its joint state and depth
    frames, and feeds the newest commanded positions to its command inputs.

    .. pydrake_system::

        name: SimRobotBridge
        input_ports:
        - state_measured
        - depth_image_32f
        - depth_stamp
        output_ports:
        - body_position_commanded
        - hand_position_commanded

    Periodic publish events send the joint state every ``joint_period_s`` and the depth frame
    every ``depth_period_s`` (rendered only then), stamped ``stamp_offset_s`` + the station's
    stamps (the sim time), with frame sequence numbers round(t / depth_period_s). A periodic
    discrete update every ``command_period_s`` stores the newest command (joint name ->
    position; joints never commanded keep ``initial_q``); the outputs are that state.
    """

    def __init__(self, wire: FaultInjector, initial_q, *, stamp_offset_s=0.0,
                 joint_period_s=0.01, depth_period_s=1.0 / 30.0, command_period_s=0.01):
        super().__init__()
        self._wire, self.stamp_offset_s, self._depth_period = wire, stamp_offset_s, depth_period_s
        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F()))
        self.stamp_input = self.DeclareVectorInputPort("depth_stamp", 1)
        self._target = self.DeclareDiscreteState(BasicVector(np.asarray(initial_q, float)))
        self.body_output = self.DeclareVectorOutputPort(
            "body_position_commanded", NUM_BODY,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._target).value()[:NUM_BODY]),
            prerequisites_of_calc={self.discrete_state_ticket(self._target)})
        self.hand_output = self.DeclareVectorOutputPort(
            "hand_position_commanded", 1,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._target).value()[NUM_BODY:]),
            prerequisites_of_calc={self.discrete_state_ticket(self._target)})
        self.DeclarePeriodicDiscreteUpdateEvent(command_period_s, 0.0, self._take_command)
        self.DeclarePeriodicPublishEvent(joint_period_s, 0.0, self._publish_joints)
        self.DeclarePeriodicPublishEvent(depth_period_s, 0.0, self._publish_depth)

    def _take_command(self, context, discrete_state):
        target = context.get_discrete_state(self._target).value().copy()
        cmd = self._wire.latest_command()
        for i, name in enumerate(MEASURED_JOINTS):
            if name in cmd and math.isfinite(cmd[name]):
                target[i] = cmd[name]
        discrete_state.get_mutable_vector(self._target).SetFromVector(target)

    def _publish_joints(self, context):
        q, v, stamp = split_state(self.state_input.Eval(context))
        self._wire.publish_joint_state(context.get_time(), self.stamp_offset_s + stamp,
                                       list(MEASURED_JOINTS), q, v)

    def _publish_depth(self, context):
        t = context.get_time()
        image = self.depth_input.Eval(context)
        stamp = float(self.stamp_input.Eval(context)[0])
        self._wire.publish_depth(t, self.stamp_offset_s + stamp, round(t / self._depth_period),
                                 np.array(image.data[:, :, 0], np.float32))


@dc.dataclass
class SimRobot:
    station: object          # the SimStation
    bridge: SimRobotBridge
    wire: FaultInjector
    grasp: object
    initial_q: np.ndarray


def add_sim_robot(builder, *, transport, object_model, grasp_seed=0, grasp=None, protocol=None,
                  station_config=None, faults=None, stamp_offset_s=0.0) -> SimRobot:
    """Adds the simulated station and a SimRobotBridge on ``transport`` to ``builder``. The arm
    starts at ``protocol``'s first scan pose holding ``object_model`` at the grasp sampled with
    ``grasp_seed`` (the same grasp ``scan.build_sim_scan`` samples)."""
    from kiip_drake.objects.grasp import sample_grasp
    from kiip_drake.protocol import KiipProtocol
    from kiip_drake.robot import HsrKinematics
    from kiip_drake.scan_pose import scan_start_q
    from kiip_drake.station.sim import MakeSimStation, SimStationConfig

    protocol = protocol or KiipProtocol()
    protocol.validate()
    kin = HsrKinematics()
    if grasp is None:
        grasp = sample_grasp(object_model, kin, np.random.default_rng(grasp_seed))
    q0, _ = scan_start_q(protocol, kin, grasp.hand_motor_rad)
    station = MakeSimStation(object_model=object_model, grasp=grasp,
                             config=station_config or SimStationConfig(), initial_q=q0,
                             name="sim_robot_station")
    builder.AddSystem(station.diagram)
    wire = FaultInjector(transport, faults or SimRobotFaults())
    bridge = builder.AddNamedSystem("sim_robot_bridge", SimRobotBridge(
        wire, q0, stamp_offset_s=stamp_offset_s))
    d = station.diagram
    builder.Connect(d.GetOutputPort(ports.ARM_STATE_MEASURED), bridge.state_input)
    builder.Connect(d.GetOutputPort(ports.DEPTH_IMAGE), bridge.depth_input)
    builder.Connect(d.GetOutputPort(ports.DEPTH_STAMP), bridge.stamp_input)
    ports.connect_body_command(builder, bridge.body_output, d)
    builder.Connect(bridge.hand_output, d.GetInputPort(ports.HAND_POSITION_COMMANDED))
    return SimRobot(station, bridge, wire, grasp, q0)


# --- the command ------------------------------------------------------------------------------

def register(subparsers):
    p = subparsers.add_parser(
        "sim-robot", help="run the simulated HSR behind the real robot's ROS or LCM interface",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--ros", action="store_true", help="ROS 1 topics (needs a roscore)")
    which.add_argument("--lcm", action="store_true", help="LCM channels")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--object", help="the held object (box:a,b,c | ... ): the in-hand scan")
    what.add_argument("--scenario", type=input_file_arg,
                      help="a scenario with a 'pile:' section: the whole pile task "
                      "(kiip_drake/task/sim_robot.py)")
    p.add_argument("--seed", type=seed_arg, default=None,
                   help="with --scenario: the pile seed (default: the scenario's seed)")
    p.add_argument("--truth-json", type=output_file_arg(".json"), default=None,
                   help="with --scenario: on exit (SIGINT/SIGTERM, --duration-s) write where "
                   "every object ended up (ground truth) here")
    p.add_argument("--depth-rate-hz", type=depth_rate_arg, default=None,
                   help="with --scenario: publish the head depth at this rate (default 30, "
                   "the Xtion's; lower renders less, for slow machines)")
    p.add_argument("--realtime-rate", type=nonnegative_float_arg, default=None,
                   help="with --scenario: run at most this fast relative to the wall clock "
                   "(0: as fast as possible; default 1)")
    p.add_argument("--grasp-seed", type=seed_arg, default=0)
    p.add_argument("--noise-seed", type=seed_arg, default=0)
    p.add_argument("--no-noise", action="store_true", help="ideal depth (no sensor noise)")
    p.add_argument("--protocol", type=Path, help="protocol YAML: the robot starts at its first "
                   "scan pose")
    p.add_argument("--station-config", type=Path,
                   help="RosStationConfig / LcmStationConfig YAML (topics, channels)")
    p.add_argument("--lcm-url", help="LCM URL (default: the config's)")
    p.add_argument("--depth-encoding", choices=("16UC1", "32FC1"), default="16UC1",
                   help="depth frames in millimetres (16UC1, the Xtion's) or metres (32FC1)")
    p.add_argument("--duration-s", type=duration_arg, default=math.inf,
                   help="stop after this much robot time (default: until SIGINT/SIGTERM)")
    p.add_argument("--fault", action="append", default=[], type=fault_arg,
                   help="inject a fault (repeatable): depth-stop:S, "
                   "depth-drop:P, depth-encoding:ENC, depth-size:WxH, joint-stale:S, "
                   "joint-out-of-order, arm-jitter:RAD, arm-stuck")
    p.set_defaults(func=run)


def run(args) -> int:
    stop = {"signal": None}

    def on_signal(signum, frame):
        del frame
        stop["signal"] = signum

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return _run(args, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def nonnegative_float_arg(text: str) -> float:
    """argparse ``type=`` of --realtime-rate: a finite number >= 0."""
    try:
        return parse_float(text, what="--realtime-rate", minimum=0.0)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def depth_rate_arg(text: str) -> float:
    """argparse ``type=`` of --depth-rate-hz: a rate in [1, 60] Hz."""
    try:
        return parse_float(text, what="--depth-rate-hz", minimum=1.0, maximum=60.0)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _run(args, stop) -> int:
    if args.scenario is not None:
        return _run_pile(args, stop)
    for name in ("seed", "truth_json", "depth_rate_hz", "realtime_rate"):
        if getattr(args, name) is not None:
            print(f"kiip sim-robot: error: --{name.replace('_', '-')} needs --scenario",
                  file=sys.stderr)
            return 2
    return _run_held_object(args, stop)


def _run_pile(args, stop) -> int:
    """``--scenario``: the whole pile task's simulated robot (task.sim_robot) behind the ROS
    task station's topics (``--ros``) or the LCM one's channels (``--lcm``)."""
    from kiip_drake.config import ConfigError
    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.sim_robot import (PileFaults, lcm_robot_link, parse_pile_fault,
                                           ros_robot_link, serve_pile)

    if args.protocol or args.no_noise:
        print("kiip sim-robot: error: --protocol and --no-noise are for the held object "
              "(--object); the pile's scenario sets its protocol and noise", file=sys.stderr)
        return 2
    try:
        faults = PileFaults()
        for f in args.fault:
            faults = parse_pile_fault(f, faults)
        scenario = load_scenario(args.scenario)
        if scenario.pile is None:
            raise ValueError(f"{args.scenario} has no 'pile:' section")
        config = _pile_station_config(args, scenario)
    except (ConfigError, InputError, ValueError, FileNotFoundError) as e:
        print(f"kiip sim-robot: error: {e}", file=sys.stderr)
        return 2
    seed = scenario.seed if args.seed is None else args.seed
    try:
        if args.ros:
            link = ros_robot_link(config, depth_encoding=args.depth_encoding, faults=faults)
        else:
            link = lcm_robot_link(config, faults=faults, depth_format=(
                "32F" if args.depth_encoding == "32FC1" else "16U"))
        return serve_pile(scenario, seed=seed, link=link, stop=stop,
                          truth_path=args.truth_json,
                          realtime_rate=1.0 if args.realtime_rate is None else args.realtime_rate,
                          duration_s=args.duration_s,
                          depth_period_s=1.0 / (args.depth_rate_hz or 30.0), faults=faults)
    except (ValueError, RuntimeError, ImportError) as e:
        print(f"kiip sim-robot: error: {e}", file=sys.stderr)
        return 2


def _pile_station_config(args, scenario):
    """The pile robot's topics or channels: ``--station-config``, else the scenario's own
    station when it is of the kind asked for (``!Ros`` with --ros, ``!Lcm`` with --lcm),
    else the defaults; ``--lcm-url`` replaces the LCM URL. Validated; ValueError naming the
    option for an LCM URL no other process can reach."""
    from kiip_drake.config import load_typed
    from kiip_drake.station.lcm import LcmStationConfig
    from kiip_drake.station.ros import RosStationConfig

    kind = RosStationConfig if args.ros else LcmStationConfig
    if args.station_config:
        config = load_typed(kind, path=args.station_config)
    elif isinstance(scenario.station, kind):
        config = dc.replace(scenario.station)
    else:
        config = kind()
    if args.lcm_url:
        if args.ros:
            raise ValueError("--lcm-url is for --lcm")
        config.lcm_url = args.lcm_url
    if args.lcm and config.lcm_url.startswith("memq:"):
        raise ValueError(f"LCM URL {config.lcm_url!r}: memq:// reaches only this process, so "
                         "no kiip run could talk to this robot; use a udpm:// URL (in one "
                         "process, task.sim_robot.PileServer with LockstepClock does it: "
                         "tests/test_hardware_task_lcm.py)")
    config.validate()
    return config


def _run_held_object(args, stop) -> int:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from kiip_drake.config import ConfigError, load_typed
    from kiip_drake.objects import ObjectSpecError
    from kiip_drake.protocol import KiipProtocol, load_protocol
    from kiip_drake.station.sim import SimStationConfig

    try:
        from kiip_drake.objects.catalogue import get_object
    except ImportError:  # without the catalogue: primitive specs only
        from kiip_drake.objects import parse_object_spec as get_object

    transport = None
    try:
        faults = SimRobotFaults()
        for f in args.fault:
            faults = parse_fault(f, faults)
        obj = get_object(args.object)
        protocol = load_protocol(args.protocol) if args.protocol else KiipProtocol()
        config = SimStationConfig()
        config.noise.enabled = not args.no_noise
        config.noise.seed = args.noise_seed
        if args.ros:
            from kiip_drake.station.ros import RosRobotTransport, RosStationConfig
            sc = (load_typed(RosStationConfig, path=args.station_config) if args.station_config
                  else RosStationConfig())
            transport = RosRobotTransport(sc, depth_encoding=args.depth_encoding)
        else:
            from pydrake.lcm import DrakeLcm

            from kiip_drake.station.lcm import LcmRobotTransport, LcmStationConfig
            sc = (load_typed(LcmStationConfig, path=args.station_config) if args.station_config
                  else LcmStationConfig())
            lcm = DrakeLcm(args.lcm_url or sc.lcm_url)
            transport = LcmRobotTransport(
                lcm, sc, depth_format="32F" if args.depth_encoding == "32FC1" else "16U")
        builder = DiagramBuilder()
        robot = add_sim_robot(builder, transport=transport, object_model=obj,
                              grasp_seed=args.grasp_seed, protocol=protocol,
                              station_config=config, faults=faults)
        diagram = builder.Build()
    except (ObjectSpecError, ConfigError, ValueError, FileNotFoundError, RuntimeError,
            ImportError) as e:
        print(f"kiip sim-robot: error: {e}", file=sys.stderr)
        if transport is not None:
            transport.close()
        return 2
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    # The stamps are wall-clock: sim time 0 is when Initialize starts the real-time clock.
    robot.bridge.stamp_offset_s = time.time()
    simulator.Initialize()
    print(f"kiip sim-robot: {'ros' if args.ros else 'lcm'} robot holding {obj.spec} (grasp seed "
          f"{args.grasp_seed}, hand {robot.grasp.hand_motor_rad:.3f} rad) is up", file=sys.stderr,
          flush=True)
    wall0 = time.monotonic()
    try:
        t = 0.0
        while stop["signal"] is None and t < args.duration_s:
            t = min(t + 0.05, args.duration_s)
            simulator.AdvanceTo(t)
            if args.lcm:
                lcm.HandleSubscriptions(0)
    finally:
        transport.close()
        lag = (time.monotonic() - wall0) - simulator.get_context().get_time()
        print(f"kiip sim-robot: stopped at t={simulator.get_context().get_time():.2f} s "
              f"({lag:+.2f} s behind real time; {transport.commands_received} commands "
              f"received, {robot.wire.frames_dropped} frames dropped by faults)",
              file=sys.stderr, flush=True)
    return 0


# --- `kiip scan --backend lcm|ros` ------------------------------------------------------------
# The hardware half of ``kiip scan`` lives here, beside its counterpart, so that
# commands/scan.py only dispatches to it.

def run_hardware_scan(args) -> int:
    """``kiip scan --backend lcm|ros``: scans with the LCM or ROS station (live in real time,
    or replaying ``--replay``) and writes the same scan file as in simulation (X_GO unknown:
    NaN). Exit code 0 for a complete scan, 1 for a faulted one, 2 for bad arguments."""
    import types

    from kiip_drake.commands import progress_printer
    from kiip_drake.config import ConfigError, load_typed
    from kiip_drake.protocol import KiipProtocol, load_protocol
    from kiip_drake.scan import build_station_scan, run_scan
    from kiip_drake.scanfile import save_scan

    station = None
    try:
        try:
            from kiip_drake.objects.catalogue import get_object
            obj = get_object(args.object)
        except Exception:  # noqa: BLE001 -- on the robot --object is only a label
            obj = types.SimpleNamespace(spec=args.object)
        protocol = load_protocol(args.protocol) if args.protocol else KiipProtocol()
        if args.backend == "lcm":
            from kiip_drake.station.lcm import LcmStationConfig, MakeLcmStation
            config = (load_typed(LcmStationConfig, path=args.station_config)
                      if args.station_config else LcmStationConfig())
            if args.lcm_url:
                config.lcm_url = args.lcm_url
        else:
            from kiip_drake.station.ros import MakeRosStation, RosStationConfig
            config = (load_typed(RosStationConfig, path=args.station_config)
                      if args.station_config else RosStationConfig())
        if args.gripper_rad is not None:
            config.command_gripper = True
        if args.replay is not None and not args.replay.is_file():
            raise FileNotFoundError(f"--replay {args.replay}: no such file")
        if args.backend == "lcm":
            station = MakeLcmStation(config, log_path=args.replay)
        else:
            station = MakeRosStation(config, bag_path=args.replay)
        from kiip_drake.viz.scan_meshcat import session_from_args
        viz = session_from_args(args)   # --meshcat / --html (a no-op session without them)
        scan = build_station_scan(station=station, protocol=protocol,
                                  hand_motor_rad=args.gripper_rad or 0.0, object_model=obj,
                                  add_systems=viz.add_systems)
    except (ConfigError, ValueError, FileNotFoundError, RuntimeError, ImportError) as e:
        print(f"kiip scan: error: {e}", file=sys.stderr)
        if station is not None:
            station.close()
        return 2
    source = f"replaying {args.replay}" if args.replay else "live"
    print(f"scanning {obj.spec} over {args.backend} ({source}, {protocol.num_poses} wrist poses)",
          file=sys.stderr, flush=True)
    try:
        with viz.running():
            # The live robot runs in real time; a replay as fast as possible (or as
            # --realtime-rate / --meshcat say).
            result = run_scan(scan, progress=progress_printer(),
                              realtime_rate=viz.realtime_rate if args.replay else 1.0)
    finally:
        station.close()
    out = save_scan(args.out, result)
    print(f"wrote {out}: {int(result.occupancy.sum())} occupied voxels, "
          f"{'complete' if result.complete else 'INCOMPLETE'}, {result.sim_time_s:.1f} s robot "
          f"time in {result.wall_time_s:.2f} s wall")
    stats = result.station_stats or {}
    print("station: " + ", ".join(f"{k} {v}" for k, v in stats.items()))
    print(f"depth filter rejected [motion, stale, duplicate] = "
          f"{[int(x) for x in result.frames_rejected]}")
    for fault in result.faults:
        print(f"FAULT: {fault}", file=sys.stderr)
    viz.hold()
    return 0 if result.complete else 1
