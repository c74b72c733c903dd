"""The simulated HSR of the whole pile task behind the robot's interface (``kiip sim-robot
--ros|--lcm --scenario SCENARIO --seed N``): the dynamic pile simulation that
``task.episode.run_episode`` runs for the same scenario and seed (the same objects, station and
pile: ``task.diagram.make_pile_station``, ``task.episode.park_objects`` and ``drop_pile``),
without the robot's side, behind every topic and action of the ROS task station
(``station.ros_task.MakeRosTaskStation``) or every channel of the LCM one
(``station.lcm_task.MakeLcmTaskStation``):

* out: the joint states (100 Hz, the hand's motor effort in ``effort``; the other joints'
  efforts are not simulated: NaN; over LCM the hand's state also on its own channel), the head
  depth image (30 Hz), the odometry (50 Hz) and the robot's clock (every ``clock_period_s`` of
  simulated time: ``/clock``, rosgraph_msgs/Clock, over ROS; an ``lcmt_header`` whose utime is
  the time in us on ``LcmStationConfig.clock_channel`` over LCM);
* in: the arm, head and gripper trajectory commands, the omni base's trajectory goals
  (followed linearly from where the base's set-point is to the goal's point by its
  time_from_start, as a trajectory controller would), and the grasp goals (ROS: the action
  ``/hsrb/gripper_controller/grasp``, ``station.ros_task.RosTaskRobotTransport``; LCM:
  ``station.lcm_task.LcmTaskRobotTransport``): while a goal is held the hand squeezes with its
  effort, and the goal ends (SUCCEEDED) once the hand has stopped moving, ``stalled`` when the
  fingers stopped on something before closing fully.

Every stamp, and the clock, is ``stamp_offset_s`` + the simulation's time, with the offset
set so that they start at the wall clock when the pile has been dropped (the robot is "up"):
both sides run on simulation time (ROS: ``/use_sim_time`` true; LCM: ``use_sim_clock``; the
simulation may be slower than real time), or on the wall clock while the simulation keeps up
with it. ``PileServer`` is the simulation stepped by its caller: ``serve_pile`` paces it to
the wall clock, ``LockstepClock`` steps it from the runner's own loop (the robot and the
runner in one process over ``memq://``, deterministic).

Nothing is published while the pile is dropped. The ground truth (``final_locations``: where
each object is, in the report's vocabulary, ``pile.scene.where_is``) is for the operator's
truth file, never for the robot's topics.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from drake import lcmt_header
from kiip_drake import station as ports
from kiip_drake.robot import MEASURED_JOINTS
from kiip_drake.systems.joint_state import NUM_BODY, STATE_SIZE, split_state

# A grasp goal ends once the hand has been slower than this for GRASP_STILL_S, rad/s and s,
# and at least GRASP_MIN_S after it arrived (the fingers must have started to move), s.
GRASP_STILL_RAD_S = 0.05
GRASP_STILL_S = 0.2
GRASP_MIN_S = 0.3
# The fingers stalled on something when they stopped this far short of fully closed, rad.
STALL_MARGIN_RAD = 0.05


@dc.dataclass
class PileFaults:
    """Failures the simulated pile robot can be told to produce (``--fault``, for the hardware
    runner's tests): its odometry or joint states stop ``*_stop_after_s`` of robot time after
    the first command came (a controller connected), its grasp action is silent (no server),
    or its base settles ``base_offset_m`` behind (-x) every goal once it is up (a base that
    does not reach its goals)."""

    odometry_stop_after_s: float = math.inf
    joint_stop_after_s: float = math.inf
    grasp_silent: bool = False
    base_offset_m: float = 0.0


PILE_FAULT_NAMES = ("odometry-stop", "joint-stop", "grasp-silent", "base-offset")
PILE_FAULT_FORMS = ("odometry-stop:S, joint-stop:S (seconds >= 0 after the first command), "
                    "grasp-silent (no grasp action server), base-offset:M (metres in (0, 1]: "
                    "the base settles that far behind every goal)")


def parse_pile_fault(text: str, faults: PileFaults) -> PileFaults:
    """Applies one ``--fault NAME[:VALUE]`` of the pile robot; raises InputError naming it
    and the accepted forms."""
    from kiip_drake.validate import InputError, parse_float

    name, _, value = str(text).partition(":")
    what = f"--fault {text!r}: value"
    try:
        if name == "odometry-stop":
            return dc.replace(faults, odometry_stop_after_s=parse_float(value, what=what,
                                                                        minimum=0.0))
        if name == "joint-stop":
            return dc.replace(faults, joint_stop_after_s=parse_float(value, what=what,
                                                                     minimum=0.0))
        if name == "grasp-silent" and not value:
            return dc.replace(faults, grasp_silent=True)
        if name == "base-offset":
            return dc.replace(faults, base_offset_m=parse_float(
                value, what=what, minimum=0.0, open_minimum=True, maximum=1.0))
    except InputError as e:
        raise InputError(f"{e}; with --scenario, --fault takes {PILE_FAULT_FORMS}") from None
    raise InputError(f"--fault {text!r}: not a fault of the pile robot (--scenario); expected "
                     f"{PILE_FAULT_FORMS}")


@dc.dataclass(frozen=True)
class BaseTrack:
    """The base's set-point: from ``start`` (x, y, yaw) at ``t0_s`` to ``goal`` after
    ``duration_s`` (linearly), for the newest base goal ``source`` (positions, duration)."""

    start: tuple = (0.0, 0.0, 0.0)
    goal: tuple = (0.0, 0.0, 0.0)
    t0_s: float = 0.0
    duration_s: float = 0.0
    source: tuple | None = None

    def value(self, t: float) -> np.ndarray:
        a = 1.0 if self.duration_s <= 0 else min(1.0, max(0.0, (t - self.t0_s) /
                                                           self.duration_s))
        return np.asarray(self.start) + a * (np.asarray(self.goal) - np.asarray(self.start))


@dc.dataclass(frozen=True)
class GraspWatch:
    """While a grasp goal is held: when it was first seen (s) and since when the hand has
    been still (s, None: moving)."""

    since_s: float | None = None
    still_since_s: float | None = None


def grasp_outcome(watch: GraspWatch, t: float, hand, closed_rad: float):
    """(new watch, result or None) for a held grasp goal at time ``t`` with the hand's
    measured [q, v, effort, stamp]: the result (effort N*m, stalled) once the hand has been
    still for GRASP_STILL_S, at least GRASP_MIN_S after the goal came."""
    since = t if watch.since_s is None else watch.since_s
    still = watch.still_since_s
    if abs(hand[1]) < GRASP_STILL_RAD_S:
        still = t if still is None else still
    else:
        still = None
    watch = GraspWatch(since, still)
    if t - since >= GRASP_MIN_S and still is not None and t - still >= GRASP_STILL_S:
        return GraspWatch(), (float(hand[2]), bool(hand[0] > closed_rad + STALL_MARGIN_RAD))
    return watch, None


class TaskRobotBridge(LeafSystem):
    """Connects the dynamic station to the robot's transports (``scan``:
    ``station.ros.RosRobotTransport`` or ``station.lcm.LcmRobotTransport``; ``task``:
    ``station.ros_task.RosTaskRobotTransport`` or ``station.lcm_task.LcmTaskRobotTransport``;
    ``clock``: a callable publishing the robot's clock at a time in s; ``pump``: a callable
    that delivers the commands received, or None when the transports' own threads do, as
    rospy's).

    .. pydrake_system::

        name: TaskRobotBridge
        input_ports:
        - state_measured
        - depth_image_32f
        - depth_stamp
        - odometry
        - hand_state
        output_ports:
        - body_position_commanded
        - hand_position_commanded
        - hand_effort_commanded
        - base_pose_commanded

    A periodic unrestricted update every ``command_period_s`` takes the newest commands (joint
    positions by name; joints never commanded keep ``initial_q``), the base goal and the grasp
    effort, and ends a held grasp goal when the hand has stopped (``grasp_outcome``). Periodic
    publish events send the joint states, depth frames, odometry, the clock and, where the
    task transport has one (LCM: ``publish_status``), the grasp status heartbeat. Nothing is
    taken or sent before ``go_live(stamp_offset_s)``.
    """

    def __init__(self, scan, task, clock, initial_q, *, hand_closed_rad: float,
                 faults: PileFaults | None = None, pump=None, joint_period_s=0.01,
                 depth_period_s=1.0 / 30.0, odometry_period_s=0.02, clock_period_s=0.01,
                 command_period_s=0.01, status_period_s=0.1):
        super().__init__()
        self._scan, self._task, self._clock, self._pump = scan, task, clock, pump
        self._closed = float(hand_closed_rad)
        self._depth_period = depth_period_s
        self.faults = faults or PileFaults()
        self.stamp_offset_s = 0.0
        self.live = False
        self.first_command_s = math.inf   # when the first command came (sim time, s)
        self.grasps_finished = 0
        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F()))
        self.stamp_input = self.DeclareVectorInputPort("depth_stamp", 1)
        self.odometry_input = self.DeclareVectorInputPort("odometry", 7)
        self.hand_input = self.DeclareVectorInputPort("hand_state", 4)
        q0 = np.asarray(initial_q, float)
        self._s = self.DeclareAbstractState(AbstractValue.Make(
            (q0.copy(), BaseTrack(), GraspWatch(), 0.0)))
        ticket = {self.abstract_state_ticket(self._s)}
        self.body_output = self.DeclareVectorOutputPort(
            "body_position_commanded", NUM_BODY,
            lambda c, o: o.SetFromVector(self._get(c)[0][:NUM_BODY]),
            prerequisites_of_calc=ticket)
        self.hand_output = self.DeclareVectorOutputPort(
            "hand_position_commanded", 1,
            lambda c, o: o.SetFromVector(self._get(c)[0][NUM_BODY:]),
            prerequisites_of_calc=ticket)
        self.effort_output = self.DeclareVectorOutputPort(
            "hand_effort_commanded", 1, lambda c, o: o.SetAtIndex(0, self._get(c)[3]),
            prerequisites_of_calc=ticket)
        self.base_output = self.DeclareVectorOutputPort(
            "base_pose_commanded", 3,
            lambda c, o: o.SetFromVector(self._get(c)[1].value(c.get_time()) - [
                self.faults.base_offset_m if self.live else 0.0, 0.0, 0.0]),
            prerequisites_of_calc=ticket | {self.time_ticket()})
        self.DeclarePeriodicUnrestrictedUpdateEvent(command_period_s, 0.0, self._take_commands)
        publishers = [(joint_period_s, self._publish_joints),
                      (depth_period_s, self._publish_depth),
                      (odometry_period_s, self._publish_odometry),
                      (clock_period_s, self._publish_clock)]
        if hasattr(task, "publish_status"):   # over ROS the action server's thread does it
            publishers.append((status_period_s, self._publish_status))
        for period, handler in publishers:
            self.DeclarePeriodicPublishEvent(period, 0.0, handler)

    def _get(self, context):
        return context.get_abstract_state(self._s).get_value()

    def go_live(self, stamp_offset_s: float) -> None:
        """Starts taking commands and publishing, stamped ``stamp_offset_s`` + sim time."""
        self.stamp_offset_s = float(stamp_offset_s)
        self.live = True

    def _stopped(self, context, after_s: float) -> bool:
        return context.get_time() - self.first_command_s > after_s

    def _take_commands(self, context, state):
        if not self.live:
            return
        if self._pump is not None:
            self._pump()
        t = context.get_time()
        target, track, watch, _ = self._get(context)
        target = target.copy()
        cmd = self._scan.latest_command()
        for i, name in enumerate(MEASURED_JOINTS):
            if name in cmd and math.isfinite(cmd[name]):
                target[i] = cmd[name]
        goal = self._task.latest_base_goal()
        if (cmd or goal is not None) and math.isinf(self.first_command_s):
            self.first_command_s = t
        if goal is not None and goal != track.source:
            positions, duration = goal
            track = BaseTrack(tuple(track.value(t)), tuple(float(v) for v in positions), t,
                              max(0.0, float(duration)), goal)
        if self._task.grasp_goal_held():
            watch, result = grasp_outcome(watch, t, self.hand_input.Eval(context),
                                          self._closed)
            if result is not None and self._task.finish_grasp(*result):
                self.grasps_finished += 1
        else:
            watch = GraspWatch()
        state.get_mutable_abstract_state(self._s).set_value(
            (target, track, watch, self._task.grasp_command()))

    def _publish_joints(self, context):
        if not self.live or self._stopped(context, self.faults.joint_stop_after_s):
            return
        q, v, stamp = split_state(self.state_input.Eval(context))
        effort = np.full(len(MEASURED_JOINTS), np.nan)
        effort[-1] = self.hand_input.Eval(context)[2]
        self._scan.publish_joint_state(self.stamp_offset_s + stamp, list(MEASURED_JOINTS), q,
                                       v, effort=effort)

    def _publish_depth(self, context):
        if not self.live:
            return
        image = self.depth_input.Eval(context)
        stamp = float(self.stamp_input.Eval(context)[0])
        self._scan.publish_depth(self.stamp_offset_s + stamp,
                                 round(context.get_time() / self._depth_period),
                                 np.array(image.data[:, :, 0], np.float32))

    def _publish_odometry(self, context):
        if not self.live or self._stopped(context, self.faults.odometry_stop_after_s):
            return
        odometry = self.odometry_input.Eval(context)
        self._task.publish_odometry(self.stamp_offset_s + odometry[6], *odometry[:6])

    def _publish_clock(self, context):
        if self.live:
            self._clock(self.stamp_offset_s + context.get_time())

    def _publish_status(self, context):
        del context
        if self.live:
            self._task.publish_status()


class ClockPublisher:
    """/clock (rosgraph_msgs/Clock) of the simulated robot."""

    def __init__(self, rospy):
        from kiip_drake.station._rospy_path import import_ros

        (rosgraph_msgs,) = import_ros("rosgraph_msgs.msg")
        self._rospy, self._Clock = rospy, rosgraph_msgs.Clock
        self._pub = rospy.Publisher("/clock", rosgraph_msgs.Clock, queue_size=10,
                                    tcp_nodelay=True)

    def __call__(self, t_s: float) -> None:
        msg = self._Clock()
        msg.clock = self._rospy.Time.from_sec(t_s)
        self._pub.publish(msg)

    def close(self):
        self._pub.unregister()


class LcmClockPublisher:
    """The simulated robot's clock over LCM: an ``lcmt_header`` on ``channel`` whose utime is
    the robot's time in us (seq counts the messages)."""

    def __init__(self, lcm, channel: str):
        self._lcm, self._channel, self._seq = lcm, channel, 0

    def __call__(self, t_s: float) -> None:
        msg = lcmt_header()
        msg.seq, msg.utime, msg.frame_name = self._seq, round(t_s * 1e6), ""
        self._seq += 1
        self._lcm.Publish(self._channel, msg.encode())


@dc.dataclass
class RobotLink:
    """The simulated robot's transports for one interface: ``scan`` (joint states, depth, arm
    / head / gripper commands), ``task`` (odometry, base goals, the grasp), ``clock`` (publishes
    the robot's time, s), ``pump`` (delivers what was received; None when the transports' own
    threads do) and ``closers`` (called in reverse order when the robot stops)."""

    name: str
    scan: object
    task: object
    clock: object
    pump: object = None
    closers: list = dc.field(default_factory=list)

    def close(self) -> None:
        for close in reversed(self.closers):
            close()


def ros_robot_link(config, *, depth_encoding="16UC1", faults: PileFaults | None = None):
    """The robot's ROS topics and actions (``config``: a RosStationConfig); initialises this
    process's rospy node."""
    from kiip_drake.station.ros import RosRobotTransport, ensure_node
    from kiip_drake.station.ros_task import RosTaskRobotTransport

    scan = RosRobotTransport(config, depth_encoding=depth_encoding)
    link = RobotLink("ros", scan, None, None, closers=[scan.close])
    try:
        link.task = RosTaskRobotTransport(config, serve_grasp=not (faults or PileFaults()
                                                                   ).grasp_silent)
        link.closers.append(link.task.close)
        link.clock = ClockPublisher(ensure_node("kiip_sim_robot", config.master_wait_s))
        link.closers.append(link.clock.close)
    except BaseException:
        link.close()
        raise
    return link


def lcm_robot_link(config, *, lcm=None, depth_format="16U",
                   faults: PileFaults | None = None):
    """The robot's LCM channels (``config``: an LcmStationConfig) on ``lcm`` (a DrakeLcm, or
    one made from ``config.lcm_url``; for ``memq://`` pass the one the station uses too)."""
    from pydrake.lcm import DrakeLcm

    from kiip_drake.station.lcm import LcmRobotTransport
    from kiip_drake.station.lcm_task import LcmTaskRobotTransport

    lcm = lcm if lcm is not None else DrakeLcm(config.lcm_url)
    task = LcmTaskRobotTransport(lcm, config,
                                 serve_grasp=not (faults or PileFaults()).grasp_silent)
    scan = LcmRobotTransport(lcm, config, depth_format=depth_format)
    return RobotLink("lcm", scan, task, LcmClockPublisher(lcm, config.clock_channel),
                     pump=lambda: lcm.HandleSubscriptions(0), closers=[scan.close, task.close])


@dc.dataclass
class PileRobot:
    """The built simulated robot: its Diagram, station, bridge, objects and pile."""

    diagram: object
    station: object
    bridge: TaskRobotBridge
    objects: list
    pile: object
    q_home: np.ndarray

    def final_locations(self, root_context) -> list[dict]:
        """Ground truth: every object's name, true label and location (``bin:LABEL``,
        ``table``, ``floor``, ``hand`` or ``lost``: ``pile.scene.where_is``)."""
        from kiip_drake.pile.scene import where_is

        return [dict(name=o.name, label=o.label,
                     final_location=where_is(self.pile, self.station, root_context, i))
                for i, o in enumerate(self.objects)]


def sim_station_config(config):
    """The scenario's simulated station (``!Sim {fidelity: dynamic}``), or the default one
    for a robot scenario (``!Ros``, ``!Lcm``: the camera and noise defaults)."""
    from kiip_drake.station.sim import SimStationConfig

    if isinstance(config, SimStationConfig):
        if config.fidelity != "dynamic":
            raise ValueError(f"station fidelity {config.fidelity!r} cannot simulate a pile; "
                             "use `station: !Sim {fidelity: dynamic}`")
        return config
    return SimStationConfig(fidelity="dynamic")


def build_pile_robot(scenario, *, seed: int, scan, task, clock, pump=None,
                     depth_period_s=1.0 / 30.0, faults: PileFaults | None = None) -> PileRobot:
    """The dynamic station of ``scenario``'s pile with seed ``seed`` (the objects and station
    ``run_episode`` builds) and a TaskRobotBridge on the transports, in one Diagram."""
    from pydrake.systems.framework import DiagramBuilder

    from kiip_drake.pile.config import PileConfig
    from kiip_drake.robot import HsrKinematics, measured_joint_limits
    from kiip_drake.task.diagram import make_pile_station

    pile = scenario.pile or PileConfig()
    pile.validate()
    kin = HsrKinematics()
    objects, station, q_home = make_pile_station(sim_station_config(scenario.station),
                                                 scenario=scenario, pile=pile, seed=seed,
                                                 kin=kin)
    lower, _, _ = measured_joint_limits(kin.plant, kin.model_instance)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    bridge = builder.AddNamedSystem("task_robot_bridge", TaskRobotBridge(
        scan, task, clock, q_home, hand_closed_rad=float(lower[-1]), faults=faults, pump=pump,
        depth_period_s=depth_period_s))
    d = station.diagram
    for port, into in ((ports.ARM_STATE_MEASURED, bridge.state_input),
                       (ports.DEPTH_IMAGE, bridge.depth_input),
                       (ports.DEPTH_STAMP, bridge.stamp_input),
                       (ports.BASE_ODOMETRY, bridge.odometry_input),
                       (ports.HAND_STATE_MEASURED, bridge.hand_input)):
        builder.Connect(d.GetOutputPort(port), into)
    ports.connect_body_command(builder, bridge.body_output, d)
    builder.Connect(bridge.hand_output, d.GetInputPort(ports.HAND_POSITION_COMMANDED))
    builder.Connect(bridge.effort_output, d.GetInputPort(ports.HAND_EFFORT_COMMANDED))
    builder.Connect(bridge.base_output, d.GetInputPort(ports.BASE_POSE_COMMANDED))
    diagram = builder.Build()
    diagram.set_name("kiip_sim_pile_robot")
    return PileRobot(diagram, station, bridge, objects, pile, q_home)


def write_truth(path, robot: PileRobot, root_context) -> None:
    """Writes the truth file atomically: {"objects": [{name, label, final_location}],
    "sim_time_s"}."""
    import json

    from kiip_drake.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(dict(
        objects=robot.final_locations(root_context),
        sim_time_s=float(root_context.get_time())), indent=1))


class PileServer:
    """The simulated pile robot on ``link``, stepped by its caller: ``start()`` parks the
    objects, drops the pile and goes live (stamps from then on are ``stamp_offset_s`` + sim
    time); ``advance_to(t)`` simulates up to sim time t; ``robot_time_s`` is the time its
    stamps and clock give now; ``final_locations()`` the ground truth.

    ``sleeping``: resting objects sleep (``station.sleep``, as in ``run_episode`` with
    ``pile.sleep_resting_objects``), checked every ``SLEEP_CHECK_S`` of sim time. Off for
    ``kiip sim-robot --ros``: with it, CI twice saw /clock stop for 5 s at the first grasp's
    approach (cause not found yet)."""

    SLEEP_CHECK_S = 1.0 / 60.0

    def __init__(self, scenario, *, seed: int, link: RobotLink, depth_period_s=1.0 / 30.0,
                 faults: PileFaults | None = None, sleeping: bool = False):
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import EventStatus

        from kiip_drake.station.sleep import ObjectSleep

        self.seed, self.link = seed, link
        self.robot = build_pile_robot(scenario, seed=seed, scan=link.scan, task=link.task,
                                      clock=link.clock, pump=link.pump,
                                      depth_period_s=depth_period_s, faults=faults)
        self.simulator = Simulator(self.robot.diagram)
        self.context = self.simulator.get_mutable_context()
        self.drop = None
        self.sleep = None
        if sleeping:
            st = self.robot.station
            self.sleep = ObjectSleep(st.plant, st.scene_graph, st.object_bodies, st.sleep_forces)
            next_check = [0.0]

            def monitor(root):
                if root.get_time() < next_check[0] or not self.robot.bridge.live:
                    return EventStatus.DidNothing()
                next_check[0] = root.get_time() + self.SLEEP_CHECK_S
                if self.sleep.due(root):
                    return EventStatus.ReachedTermination(self.robot.bridge, "sleep or wake")
                return EventStatus.DidNothing()

            self._monitor = monitor

    def start(self, stamp_offset_s: float | None = None):
        """Drops the pile and goes live, stamped from ``stamp_offset_s`` (default: so that the
        stamps start at the wall clock now). Returns the drop's report."""
        import time

        from kiip_drake.task.episode import drop_pile, park_objects

        robot = self.robot
        park_objects(robot.station, self.context, robot.q_home, robot.objects)
        self.simulator.Initialize()
        self.drop = drop_pile(self.simulator, robot.station, robot.pile, self.seed)
        t = self.context.get_time()
        robot.bridge.go_live(time.time() - t if stamp_offset_s is None else stamp_offset_s)
        if self.sleep is not None:
            self.simulator.set_monitor(self._monitor)
        return self.drop

    def describe(self) -> str:
        objects = ", ".join(f"{o.name}={o.label}" for o in self.robot.objects)
        settled = "settled" if self.drop is not None and self.drop.settled else "NOT settled"
        return (f"{self.link.name} pile robot with {len(self.robot.objects)} objects "
                f"({objects}; pile {settled})")

    @property
    def robot_time_s(self) -> float:
        return self.robot.bridge.stamp_offset_s + self.context.get_time()

    def advance_to(self, t_s: float) -> None:
        while self.context.get_time() < t_s:
            self.simulator.AdvanceTo(t_s)
            if self.sleep is not None:
                self.sleep.apply(self.context)

    def _all_awake(self) -> None:
        if self.sleep is not None:
            self.sleep.wake_all(self.context)

    def final_locations(self) -> list[dict]:
        """Where every object is (ground truth), with every object awake first."""
        self._all_awake()
        return self.robot.final_locations(self.context)

    def write_truth(self, path) -> None:
        self._all_awake()
        write_truth(path, self.robot, self.context)


class LockstepClock:
    """The runner's clock (``task.hardware``) when the simulated robot runs in the runner's
    own process (``memq://``): each ``now()`` first simulates the robot ``step_s`` further,
    then gives its time, so the robot and the task Diagram take turns, deterministically, at
    whatever speed the machine has. It never stalls."""

    def __init__(self, server: PileServer, step_s: float = 0.01):
        self._server, self._step_s = server, float(step_s)

    def now(self) -> float:
        s = self._server
        s.advance_to(s.context.get_time() + self._step_s)
        return s.robot_time_s

    def wait_until_running(self, timeout_s: float) -> float:
        del timeout_s
        return self.now()


def serve_pile(scenario, *, seed: int, link: RobotLink, stop, truth_path=None,
               realtime_rate=1.0, duration_s=math.inf, depth_period_s=1.0 / 30.0,
               faults: PileFaults | None = None, log=None) -> int:
    """Runs the simulated pile robot on ``link`` (``ros_robot_link`` or ``lcm_robot_link``),
    at most ``realtime_rate`` times as fast as the wall clock, until ``stop["signal"]`` is set
    (by a signal handler) or ``duration_s`` of robot time have passed; then writes the truth
    file ``truth_path`` (if given). Closes the link. Returns 0."""
    import sys
    import time

    log = log or sys.stderr
    try:
        server = PileServer(scenario, seed=seed, link=link, depth_period_s=depth_period_s,
                            faults=faults)
        server.start()
        server.simulator.set_target_realtime_rate(realtime_rate)
        print(f"kiip sim-robot: {server.describe()} is up", file=log, flush=True)
        # No sleeping objects here (station.sleep): with them, CI twice saw /clock stop for
        # 5 s at the first grasp's approach (cause not found yet); run_episode has them.
        context = server.context
        wall0, t0 = time.monotonic(), context.get_time()
        try:
            while stop["signal"] is None and context.get_time() - t0 < duration_s:
                server.advance_to(min(context.get_time() + 0.05, t0 + duration_s))
        finally:
            if truth_path is not None:
                server.write_truth(truth_path)
            ran = context.get_time() - t0
            task = link.task
            print(f"kiip sim-robot: stopped after {ran:.2f} s robot time in "
                  f"{time.monotonic() - wall0:.2f} s wall; {link.scan.commands_received} "
                  f"trajectory commands, {task.goals_received} grasp goals "
                  f"({server.robot.bridge.grasps_finished} finished), {task.cancels_received} "
                  f"cancels received" + (f"; wrote {truth_path}" if truth_path else ""),
                  file=log, flush=True)
    finally:
        link.close()
    return 0
