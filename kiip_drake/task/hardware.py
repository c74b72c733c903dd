"""Runs the task Diagram on the robot (``kiip run --backend ros|lcm``): the same Diagram as in
simulation (``task.diagram.build_task_diagram``) on the ROS task station
(``station.ros_task.MakeRosTaskStation``) or the LCM one (``station.lcm_task``), advanced by
one Simulator paced to the robot's clock.

* Time. The Diagram's time is the robot's time since an origin: ROS time
  (``rospy.get_time()``: the simulated robot's ``/clock`` under ``/use_sim_time``, else the
  wall clock), or over LCM the newest ``lcmt_header`` on ``clock_channel`` with
  ``use_sim_clock`` (the simulated robot's), else the wall clock. The runner advances the
  Simulator to "now" and waits for the clock to move on, so every timeout of the station
  (stale odometry, a silent grasp action, ...) is measured on the robot's clock, and each poll
  of the ROS station takes the messages received by its time (``set_time_origin``). When the
  Diagram falls behind (a slow handler), the origin moves on instead of the Diagram catching up
  in a burst (``Pacing``). The stamps on the station's ports are the robot's; the planner and
  the KIIP systems only compare them with each other, never with the Diagram's time. A robot
  clock that stops moving for ``clock_stall_s`` of wall time (no more ``/clock``) is a fault.
  With the simulated robot in this process (``memq://``), ``task.sim_robot.LockstepClock``
  is the clock: the robot and the Diagram take turns.
* Start. The runner waits for the first joint state and odometry (``robot_wait_s``), holds
  the robot where they put it (arm, head, hand and base), and starts the planner there; the
  odometry frame is the pile's world frame (``pile.config``: the table and bins are given in
  it).
* Stop. When the planner is done, on a named fault (``station.fault``, the planner's own, a
  stalled clock, ``max_episode_s``), or on SIGINT/SIGTERM (``interrupts.Interrupted``), the
  Diagram stops advancing and the robot is held where it was last measured
  (``station.safe_stop``: arm, head and base; the grasp is left as it is). The report is
  written with everything the robot did so far, and the station is closed, in every case.
* The report. The robot knows objects only as what it picked: one record per lifted item
  (``item1``, ...) and per part of the pile it saw go along into a bin (``carried1``, ...),
  with no true label and no final location (no ground truth on the robot), plus the fault,
  the floor sightings and the places it gave up on.
"""

from __future__ import annotations

import dataclasses as dc
import math
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from kiip_drake.station.stamp_matching import STATION_FAULT
from kiip_drake.task.diagram import build_task_diagram
from kiip_drake.task.report import (IN_BIN_OUTCOMES, LOST_AT_SCAN, Attempt, EpisodeResult,
                                    ObjectRecord, hand_samples, push_reports, view_answers)

# The runner looks at the planner's status and the station's fault this often, s (Diagram).
CHECK_PERIOD_S = 1.0 / 30.0
# While the Diagram has caught up with ROS time, the runner sleeps this long, s (wall).
IDLE_SLEEP_S = 0.002


class RobotFault(RuntimeError):
    """A fault the runner finds itself (the robot never answered, ROS time stopped)."""


class WatchedClock:
    """A robot's clock (``read()``: its time in s, 0 until it starts), watched: ``now()``
    raises RobotFault when it has not moved for ``stall_s`` of wall time while the runner was
    polling it; the fault texts name the clock (``what``) and what its stopping means
    (``stopped``, ``never``).

    A gap of more than ``BUSY_GAP_S`` between two calls (the runner busy in a long step, e.g.
    a grasp choice's IK on a loaded machine) restarts the watch: the clock messages of that
    time may still wait in a receive thread (rospy's), which needs the GIL the step held."""

    BUSY_GAP_S = 0.5

    def __init__(self, read, stall_s: float, *, what: str, stopped: str, never: str):
        self._read, self._stall_s = read, stall_s
        self._what, self._stopped, self._never = what, stopped, never
        self._last, self._wall = None, time.monotonic()
        self._called = None

    def now(self) -> float:
        t = self._read()
        wall = time.monotonic()
        busy = self._called is not None and wall - self._called > self.BUSY_GAP_S
        self._called = wall
        if t != self._last or busy:
            self._last, self._wall = t, wall
        elif wall - self._wall > self._stall_s:
            raise RobotFault(f"{self._what} stopped at {t:.3f} s: it has not moved for "
                             f"{wall - self._wall:.1f} s of wall time (clock_stall_s = "
                             f"{self._stall_s}); {self._stopped}")
        return t

    def wait_until_running(self, timeout_s: float) -> float:
        """The first non-zero time (zero until the first clock message)."""
        deadline = time.monotonic() + timeout_s
        while (t := self._read()) <= 0.0:
            if time.monotonic() >= deadline:
                raise RobotFault(f"{self._what} is still 0 after {timeout_s} s: {self._never}")
            time.sleep(0.01)
        self._last, self._wall = t, time.monotonic()
        return t


class RosClock(WatchedClock):
    """ROS time (``rospy.get_time()``), watched."""

    def __init__(self, rospy, stall_s: float):
        super().__init__(rospy.get_time, stall_s, what="ROS time",
                         stopped="with /use_sim_time, no /clock is coming (the simulated "
                         "robot stopped?)",
                         never="/use_sim_time is set but nothing publishes /clock")


class LcmClock(WatchedClock):
    """The robot's clock over LCM (``use_sim_clock``): the utime of the newest
    ``lcmt_header`` on ``channel``, watched; each reading first pumps ``lcm`` (the station's
    DrakeLcm: its handlers store what came, the Diagram takes it at its next step)."""

    def __init__(self, lcm, channel: str, stall_s: float):
        from drake import lcmt_header

        self._utime = 0

        def on_clock(data):
            self._utime = max(self._utime, lcmt_header.decode(data).utime)

        def read():
            lcm.HandleSubscriptions(0)
            return self._utime * 1e-6

        lcm.Subscribe(channel, on_clock)
        super().__init__(read, stall_s, what=f"the robot's clock on {channel}",
                         stopped="with use_sim_clock, no clock message is coming (the "
                         "simulated robot stopped?)",
                         never=f"use_sim_clock is set but nothing publishes {channel}")


class WallClock:
    """This machine's wall clock (``time.time()``), for a robot whose stamps are its wall
    clock (LCM without ``use_sim_clock``). It cannot stall."""

    def now(self) -> float:
        return time.time()

    def wait_until_running(self, timeout_s: float) -> float:
        del timeout_s
        return time.time()


def wait_for_robot(config, timeout_s: float):
    """(q (8,) over robot.MEASURED_JOINTS, odometry [x, y, yaw, vx, vy, wz, stamp]) from the
    first joint state and odometry message; RobotFault naming the topic that stays silent
    for ``timeout_s`` (wall time)."""
    from kiip_drake.station._rospy_path import import_ros
    from kiip_drake.station.ros import decode_joint_state
    from kiip_drake.station.ros_task import decode_odometry

    rospy, sensor, nav = import_ros("rospy", "sensor_msgs.msg", "nav_msgs.msg")
    got = {}
    for topic, kind in ((config.joint_state_topic, sensor.JointState),
                        (config.odometry_topic, nav.Odometry)):
        try:
            got[topic] = rospy.wait_for_message(topic, kind, timeout=timeout_s)
        except rospy.ROSException:
            raise RobotFault(f"no message on {topic} within {timeout_s} s (robot_wait_s): "
                             "is the robot (or kiip sim-robot --ros) running, and "
                             "ROS_MASTER_URI / ROS_IP set?") from None
    q = decode_joint_state(got[config.joint_state_topic], config.joint_state_topic).q
    return q, decode_odometry(got[config.odometry_topic])


def wait_for_lcm_robot(lcm, config, timeout_s: float, clock):
    """As ``wait_for_robot``, over LCM (``config``: an LcmStationConfig): the first joint
    state and odometry on ``lcm``, pumping it (and reading ``clock``, which steps a robot in
    this process) until both came or ``timeout_s`` of wall time passed."""
    from drake import lcmt_robot_state

    from kiip_drake.station.lcm import decode_joint_state
    from kiip_drake.station.lcm_task import decode_odometry
    from kiip_drake.station.stamp_matching import StationInputError

    got, listening = {}, [True]
    decoders = {config.joint_state_channel: lambda m, c: decode_joint_state(m, c).q,
                config.odometry_channel: lambda m, c: decode_odometry(m, config.base_joints,
                                                                      f"odometry on {c}")}

    def handler(channel):
        def handle(data):
            if listening[0] and channel not in got:
                try:
                    got[channel] = decoders[channel](lcmt_robot_state.decode(data), channel)
                except (StationInputError, ValueError) as e:
                    got[channel] = RobotFault(f"the first message on {channel} is bad: {e}")
        return handle

    for channel in decoders:
        lcm.Subscribe(channel, handler(channel))
    deadline = time.monotonic() + timeout_s
    try:
        while len(got) < len(decoders):
            if time.monotonic() >= deadline:
                silent = [c for c in decoders if c not in got]
                raise RobotFault(f"no message on {', '.join(silent)} within {timeout_s} s "
                                 f"(robot_wait_s) on {config.lcm_url}: is the robot (or kiip "
                                 "sim-robot --lcm --scenario) running on that LCM URL?")
            clock.now()
            lcm.HandleSubscriptions(5)
    finally:
        listening[0] = False      # pydrake's Subscribe gives no handle to unsubscribe
    for value in got.values():
        if isinstance(value, RobotFault):
            raise value
    return got[config.joint_state_channel], got[config.odometry_channel]


def robot_link(station, clock_stall_s: float, clock=None):
    """(clock, wait(timeout_s) -> (q, odometry)) of the station's robot: ROS time and the
    first messages on its topics for a ROS station; for an LCM one ``LcmClock`` (with
    ``use_sim_clock``) or ``WallClock``, and the first messages on its channels. ``clock``
    replaces the station's (``task.sim_robot.LockstepClock``)."""
    from kiip_drake.station.lcm import LcmStationConfig
    from kiip_drake.station._rospy_path import import_ros

    config = station.config
    if isinstance(config, LcmStationConfig):
        if clock is None:
            clock = (LcmClock(station.lcm, config.clock_channel, clock_stall_s)
                     if config.use_sim_clock else WallClock())
        return clock, lambda timeout_s: wait_for_lcm_robot(station.lcm, config, timeout_s,
                                                           clock)
    if clock is None:
        (rospy,) = import_ros("rospy")
        clock = RosClock(rospy, clock_stall_s)
    return clock, lambda timeout_s: wait_for_robot(config, timeout_s)


def robot_records(memory) -> tuple[list, list]:
    """(ObjectRecords, Attempts) of what the robot knows: an ``item<k>`` per object it
    lifted (``task.memory.Item``) and a ``carried<k>`` per part of the pile it saw go along
    with a pick (``CarriedReport``: outcome carried into its bin, or misplaced when the bin
    is unknown); no ground truth (true labels, final locations and held objects unknown)."""
    records, of_attempt = [], {}
    for item in memory.items:
        first = of_attempt.get(item.regrasp_of)
        if first is not None:
            # The same object, picked again after it was set down to re-grasp it.
            r = records[first]
            kept = r if item.outcome in LOST_AT_SCAN else item
            records[first] = dc.replace(
                r, predicted=kept.predicted, confidence=kept.confidence, unknown=kept.unknown,
                attempts=r.attempts + 1, regrasps=r.regrasps + 1, scans=r.scans + item.scans,
                scan_sim_s=r.scan_sim_s + item.scan_sim_s,
                scan_wall_s=r.scan_wall_s + item.scan_wall_s, bin=item.bin,
                outcome=item.outcome, why=item.why)
            of_attempt[item.attempt] = first
            continue
        of_attempt[item.attempt] = len(records)
        records.append(ObjectRecord(
            len(records), f"item{len(records) + 1}", "", predicted=item.predicted,
            confidence=item.confidence, unknown=item.unknown, attempts=1, scans=item.scans,
            scan_sim_s=item.scan_sim_s, scan_wall_s=item.scan_wall_s, bin=item.bin,
            outcome=item.outcome, why=item.why))
    for k, c in enumerate(memory.carried):
        records.append(ObjectRecord(len(records), f"carried{k + 1}", "", bin=c.bin or "",
                                    outcome="carried" if c.bin else "misplaced"))
    attempts = [Attempt(a.index, -1, -1, a.success, a.reason, a.grasp,
                        a.hand_after_close_rad, a.hand_after_lift_rad, a.purpose, a.regrip,
                        hand_samples(a.scan_hand_rad), view_answers(a.scan_view_answers))
                for a in memory.attempts]
    return records, attempts


@dc.dataclass
class RobotRun:
    """A run on the robot: its report (``result``, robot-side only), the fault that stopped
    it ("" when the planner finished), how it ended and what the safe stop held."""

    result: EpisodeResult
    fault: str = ""
    stopped: str = ""
    backend: str = "ros"
    held: list = dc.field(default_factory=list)
    floor_sightings: list = dc.field(default_factory=list)
    given_up: list = dc.field(default_factory=list)

    def totals(self) -> dict:
        """What the robot can count: the objects it put in each bin (by its own placement
        checks), its attempts, and the times (no ground truth, so no accuracy)."""
        r = self.result
        in_bins = {}
        for o in r.objects:
            if o.outcome in IN_BIN_OUTCOMES:
                in_bins[o.bin] = in_bins.get(o.bin, 0) + 1
        ok = sum(a.success for a in r.attempts)
        return dict(objects=len(r.objects), in_bins=in_bins, placed=sum(in_bins.values()),
                    attempts=len(r.attempts), successful_attempts=ok, pushes=len(r.pushes),
                    grasp_success_rate=(ok / len(r.attempts)) if r.attempts else math.nan,
                    sim_time_s=r.sim_time_s, wall_time_s=r.wall_time_s)

    def to_json(self) -> dict:
        doc = self.result.to_json()
        doc.update(backend=self.backend, ground_truth=False, fault=self.fault, stopped=self.stopped,
                   safe_stop_held=list(self.held), floor_sightings=self.floor_sightings,
                   given_up=self.given_up, totals=self.totals())
        return doc

    def print_table(self, stream=None) -> None:
        """The robot's table: one line per object it handled, then its totals."""
        out = stream or sys.stdout
        print(f"\n{'object':<10}{'predicted':<16}{'conf':>6}{'scans':>6}{'re-grasps':>10}"
              f"{'scan robot s':>13}"
              f"  bin / outcome (robot side; no ground truth on the robot)", file=out)
        for o in self.result.objects:
            conf = "" if math.isnan(o.confidence) else f"{o.confidence:.2f}"
            pred = (o.predicted + ("?" if o.unknown else "")) or "-"
            print(f"{o.name:<10}{pred:<16}{conf:>6}{o.scans:>6}{o.regrasps:>10}"
                  f"{o.scan_sim_s:>13.1f}  "
                  f"{o.bin or '-'} / {o.outcome}{': ' + o.why if o.why else ''}", file=out)
        t = self.totals()
        bins = ", ".join(f"{k} {v}" for k, v in sorted(t["in_bins"].items())) or "none"
        print(f"\ntotals: {t['placed']} objects in bins ({bins}); grasp attempts "
              f"{t['attempts']} of which {t['successful_attempts']} lifted an object; "
              f"{t['pushes']} push(es); "
              f"{t['sim_time_s']:.0f} s robot time in {t['wall_time_s']:.0f} s wall; "
              f"{'FAULT: ' + self.fault if self.fault else self.stopped}", file=out)


def _robot_run(systems, context, *, name, seed, wall0, t_run, fault, stopped, held,
               backend):
    planner = systems.planner
    mem = planner.memory(planner.GetMyContextFromRoot(context))
    records, attempts = robot_records(mem)
    profile = {f"planner.{k}_s": float(v) for k, v in sorted(planner.wall_times().items())}
    # The grids the robot classified, unlabelled (no ground truth on the robot): for a bank
    # of its own pile scans once a person has labelled them (kiip run --save-scans).
    scans = [dict(attempt=it.attempt, object=-1, true_label="", predicted=it.predicted,
                  confidence=float(it.confidence), unknown=bool(it.unknown),
                  occupancy=np.asarray(it.grid, np.uint8))
             for it in mem.items if it.grid is not None]
    result = EpisodeResult(name, seed, records, attempts, list(mem.events), None, 0.0,
                           float(t_run), time.perf_counter() - wall0, {}, profile, scans,
                           push_reports(mem))
    floor = [dict(p_W=[float(v) for v in f.p_W], why=f.why) for f in mem.floor_sightings]
    given_up = [dict(p_W=[float(v) for v in g.p_W], look=g.look, attempt=g.attempt, why=g.why)
                for g in mem.given_up]
    return RobotRun(result, fault, stopped, backend, held, floor, given_up)


def _fault_of(systems, context) -> str:
    sd = systems.station.diagram
    fault = sd.GetOutputPort(STATION_FAULT).Eval(sd.GetMyContextFromRoot(context))
    if fault:
        return fault
    status = systems.planner.status(systems.planner.GetMyContextFromRoot(context))
    return f"planner: {status.fault}" if status.fault else ""


@dc.dataclass
class Pacing:
    """The Diagram's clock on ROS time: Diagram time t is ROS time ``t0_s`` + t. When the
    Diagram falls more than ``max_lag_s`` behind (a slow handler: a grasp choice, a
    classification), ``t0_s`` moves on by the lag instead of the Diagram catching up in a
    burst (which would send the robot the commands of the lag at once: a trajectory
    compressed into a jump); the robot holds its last goal meanwhile, as it would for a
    planner that thinks. ``held_back_s`` sums those lags."""

    t0_s: float
    max_lag_s: float = 0.1
    held_back_s: float = 0.0
    hold_backs: int = 0

    def target(self, ros_now_s: float, t: float, station) -> float:
        """The Diagram time to advance to at robot time ``ros_now_s`` (Diagram at ``t``)."""
        behind = ros_now_s - self.t0_s - t
        if behind > self.max_lag_s:
            self.t0_s += behind
            self.held_back_s += behind
            self.hold_backs += 1
            station.set_time_origin(self.t0_s)
        return ros_now_s - self.t0_s


def _advance(simulator, systems, clock, pacing: Pacing,
             max_episode_s: float) -> str:
    """Advances the Diagram with the robot's clock until the planner is done (""), or a
    fault (its text)."""
    context = simulator.get_mutable_context()
    planner = systems.planner
    pctx = planner.GetMyContextFromRoot(context)
    next_check = [0.0]

    def monitor(root):
        if root.get_time() < next_check[0]:
            return EventStatus.DidNothing()
        next_check[0] = root.get_time() + 0.5 * CHECK_PERIOD_S
        if planner.status(pctx).done or _fault_of(systems, root):
            return EventStatus.ReachedTermination(planner, "done or fault")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    try:
        while True:
            fault = _fault_of(systems, context)
            if fault:
                return fault
            if planner.status(pctx).done:
                return ""
            if context.get_time() >= max_episode_s:
                return (f"the episode took longer than max_episode_s = {max_episode_s} s "
                        "of robot time")
            now = min(pacing.target(clock.now(), context.get_time(), systems.station),
                      max_episode_s)
            if now > context.get_time():
                simulator.AdvanceTo(now)
            else:
                time.sleep(IDLE_SLEEP_S)
    finally:
        simulator.clear_monitor()


def run_on_robot(scenario, *, seed: int, classify, protocol=None,
                 write_report=None, name: str = "", log=sys.stderr, robot_wait_s=30.0,
                 clock_stall_s=5.0, max_episode_s=3600.0, lcm=None, clock=None) -> RobotRun:
    """Clears the pile in front of the robot that ``scenario.station`` (a RosStationConfig or
    an LcmStationConfig) reaches, with ``classify`` (as ``run_episode``'s). ``lcm``: the
    DrakeLcm of an LCM station (default: one made from its ``lcm_url``; for ``memq://``, the
    robot's own). ``clock``: the robot's clock instead of the station's (``robot_link``).
    ``write_report(run)`` is called with the report in every case (done, fault, interrupt,
    an error after the Diagram is built) before the station is closed. A SIGINT/SIGTERM
    (``interrupts.Interrupted``) propagates after that. See the module docstring."""
    from kiip_drake.interrupts import Interrupted
    from kiip_drake.pile.config import PileConfig
    from kiip_drake.station.lcm import LcmStationConfig

    wall0 = time.perf_counter()
    pile = scenario.pile or PileConfig()
    pile.validate()
    protocol = protocol or scenario.protocol
    systems = build_task_diagram(scenario=scenario, pile=pile, seed=seed, protocol=protocol,
                                 classify=classify, log=log, lcm=lcm)
    station = systems.station
    backend = "lcm" if isinstance(station.config, LcmStationConfig) else "ros"
    simulator = Simulator(systems.diagram)
    context = simulator.get_mutable_context()
    fault, stopped, held, t_run, pacing = "", "", [], 0.0, None
    try:
        clock, wait = robot_link(station, clock_stall_s, clock)
        try:
            clock.wait_until_running(robot_wait_s)
            q, odometry = wait(robot_wait_s)
            pacing = Pacing(clock.now())
            station.set_time_origin(pacing.t0_s)
            _start(simulator, systems, q, odometry, log)
            fault = _advance(simulator, systems, clock, pacing, max_episode_s)
        except RobotFault as e:
            fault = f"runner: {e}"
        stopped = "fault" if fault else "done"
    except Interrupted as e:
        stopped = str(e)
        raise
    except Exception as e:
        stopped = f"error: {type(e).__name__}: {e}"
        raise
    finally:
        t_run = context.get_time()
        if stopped != "done":
            try:
                held = station.safe_stop(context)
            except Exception as e:  # noqa: BLE001 -- the report must still be written
                stopped += f"; the safe stop failed ({type(e).__name__}: {e})"
        if fault and log is not None:
            print(f"FAULT: {fault}", file=log, flush=True)
        if stopped != "done" and log is not None:
            print(f"safe stop ({stopped}): held {', '.join(held) or 'nothing'} where last "
                  "measured; the grasp is left as it is", file=log, flush=True)
        run = _robot_run(systems, context, name=name, seed=seed, wall0=wall0, t_run=t_run,
                         fault=fault, stopped=stopped, held=held, backend=backend)
        if pacing is not None:
            run.result.profile.update({"runner.held_back_s": pacing.held_back_s,
                                       "runner.hold_backs": float(pacing.hold_backs)})
        try:
            if write_report is not None:
                write_report(run)
        finally:
            station.close()
    return run


def _start(simulator, systems, q, odometry, log) -> None:
    """Holds the robot where it was measured and starts the planner from there."""
    planner = systems.planner
    context = simulator.get_mutable_context()
    pctx = planner.GetMyMutableContextFromRoot(context)
    base = np.asarray(odometry[:3], float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(base))):
        raise RobotFault(f"the first joint state {q} or odometry {base} is not finite")
    planner.set_hold(pctx, q, base_pose=base)
    simulator.Initialize()
    planner.begin(pctx, base_pose=base)
    if log is not None:
        print(f"robot at base ({base[0]:.3f}, {base[1]:.3f}, {math.degrees(base[2]):.1f} deg),"
              f" joints {np.round(q, 3).tolist()}: starting", file=log, flush=True)
