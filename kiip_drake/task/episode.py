"""Runs a pile episode: builds the task Diagram (``task.diagram``), drops the pile, starts the
planner and advances the one Simulator until the planner is done; then joins what the robot
did with the ground truth into the report (``task.report``).

Fault injection (tests, demonstrations) acts on the simulated world from outside the robot,
as a disturbance would: the Simulator's monitor stops the run when the planner's status
reaches the moment, the world is changed (an object pushed, knocked off, slipping from the
hand), and the same Simulator goes on. ``miss_attempts`` is the one robot-side fault (the
planner closes the hand too early).
"""

from __future__ import annotations

import dataclasses as dc
import sys
import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from kiip_drake import station as ports
from kiip_drake.pile import scene as pscene
from kiip_drake.pile.perception import camera_pose_W, median_depth
from kiip_drake.pile.config import PileConfig
from kiip_drake.protocol import KiipProtocol
from kiip_drake.station.sleep import ObjectSleep
from kiip_drake.systems.joint_state import split_state
from kiip_drake.task.diagram import build_task_diagram
from kiip_drake.task.motion_plan import floor_views
from kiip_drake.task.report import EpisodeResult, join_report, push_reports, scan_grids

# Objects whose origin is this close to the gripper's stay in the simulation during a scan
# (PileParking): the held object and anything that came up with it, m.
PARK_CLEARANCE_M = 0.15
# An object left in the contact simulation during a scan that is this much further from the
# gripper than at the scan's start has left the hand (PileParking), m: a held object moves
# with the gripper, and one falling from it has gone this far in about 0.08 s.
LEFT_HAND_M = 0.03
# How often the episode's monitor looks at the planner's status (its update period), s.
STATUS_PERIOD_S = 1.0 / 30.0
# The longest an episode may take, s of robot time.
MAX_EPISODE_S = 3600.0
_ZERO_V = SpatialVelocity(np.zeros(3), np.zeros(3))


@dc.dataclass
class FaultInjection:
    """Forced failures, for tests and demonstrations: ``miss_attempts`` (1-based indices of
    grasp attempts whose fingers close before reaching the object), ``drop_scans`` ({scan
    index (1-based): view after which the object slips out: it is moved 7 cm down, out of the
    fingers}), ``knock_off`` ({attempt index: object index moved onto the floor beside the
    table just before that attempt's look}), ``carry_along`` (attempt indices: when that
    attempt's object is let go over its bin, another object still on the table falls into
    the same bin, as if it had come up wedged against it), ``move_to`` ({attempt index:
    (object index, (x, y)): the object is put on the table top there, as if it had been
    pushed there, just before that attempt's look}), ``no_grasp_looks`` (home look indices,
    1-based, at which the grasp planner finds every candidate in collision, as in a nest: the
    robot's fall-back, a push, is then what it does)."""

    miss_attempts: tuple = ()
    drop_scans: dict = dc.field(default_factory=dict)
    knock_off: dict = dc.field(default_factory=dict)
    carry_along: tuple = ()
    move_to: dict = dc.field(default_factory=dict)
    no_grasp_looks: tuple = ()


def park_objects(station, root_context, q_home, objects) -> None:
    """Initialises a pile station's context: the robot at ``q_home``, the objects parked
    beside the table (``pile.scene.park_pose``) until ``drop_pile`` drops them."""
    station.initialize(root_context, q_measured=q_home, object_poses=[
        pscene.park_pose(o.model, i) for i, o in enumerate(objects)])


def drop_pile(simulator, station, pile: PileConfig, seed: int):
    """Drops the pile of pile seed ``seed`` (``pile.scene.build_pile``; the same pile for a
    seed in ``run_episode`` and in ``kiip sim-robot --scenario``)."""
    return pscene.build_pile(simulator, station, pile, np.random.default_rng([seed, 11]))


class TaskWorld:
    """A built task Diagram with its Simulator (and the ground-truth accessors of its
    simulated station, for the report and the tests)."""

    def __init__(self, scenario, pile: PileConfig, *, seed: int, protocol: KiipProtocol,
                 classify, perception=None, grasp_config=None, faults=None, log=None,
                 viz=None):
        self.pile, self.protocol, self.seed = pile, protocol, seed
        faults = faults or FaultInjection()
        self.systems = build_task_diagram(
            scenario=scenario, pile=pile, seed=seed, protocol=protocol, classify=classify,
            perception=perception, grasp_config=grasp_config,
            forced_miss_attempts=faults.miss_attempts,
            forced_no_grasp_looks=faults.no_grasp_looks, log=log, viz=viz)
        s = self.systems
        self.station, self.planner, self.objects = s.station, s.planner, s.objects
        if not hasattr(self.station, "initialize"):
            raise ValueError("TaskWorld runs simulated stations (a pile is dropped and the "
                             "ground truth observed); on the robot's ports the task Diagram "
                             "runs with task.hardware.run_on_robot (kiip run --backend ros)")
        self.diagram = s.diagram
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        park_objects(self.station, self.context, s.q_home, self.objects)
        self.planner.set_hold(self.planner.GetMyMutableContextFromRoot(self.context), s.q_home)
        self.simulator.Initialize()
        # Sleeping objects (station.sleep), driven by run_episode's monitor; None: off.
        self.sleep = (ObjectSleep(self.station.plant, self.station.scene_graph,
                                  self.station.object_bodies, self.station.sleep_forces)
                      if pile.sleep_resting_objects else None)

    @property
    def time_s(self) -> float:
        return self.context.get_time()

    def status(self):
        return self.planner.status(self.planner.GetMyContextFromRoot(self.context))

    def memory(self):
        return self.planner.memory(self.planner.GetMyContextFromRoot(self.context))

    def truth(self):
        obs = self.systems.observer
        return obs.records(obs.GetMyContextFromRoot(self.context))

    def held_truth(self) -> int:
        i, _, _ = self.station.truth.held(self.station.truth.GetMyContextFromRoot(self.context))
        return i

    # --- for tests and tools: the simulation driven by hand --------------------------------
    @property
    def ik(self):
        return self.planner.ik

    def advance(self, dt_s: float) -> None:
        self.simulator.AdvanceTo(self.time_s + dt_s)

    def q_measured(self) -> np.ndarray:
        sd = self.station.diagram
        q, _, _ = split_state(sd.GetOutputPort(ports.ARM_STATE_MEASURED).Eval(
            sd.GetMyContextFromRoot(self.context)))
        return q

    def look(self, frames: int = 5):
        """Head-camera frames at rest, their median, and the world cloud from the measured
        joints (as the planner's look makes it): (cloud (N, 3), X_WC); ``last_depth`` keeps
        the median image."""
        sd = self.station.diagram
        port = sd.GetOutputPort(ports.DEPTH_IMAGE)
        imgs = []
        for _ in range(frames):
            self.advance(1.0 / 30.0)
            imgs.append(np.array(port.Eval(sd.GetMyContextFromRoot(self.context)).data[:, :, 0]))
        X_WC = camera_pose_W(self.planner.kin, self.q_measured(), self.ik.X_WB())
        self.last_depth = median_depth(imgs)
        return self.planner.to_cloud(self.last_depth, X_WC), X_WC

    def put_object(self, i: int, X_WO: RigidTransform) -> None:
        """Simulation side: sets object i at X_WO, at rest (awake)."""
        if self.sleep is not None:
            self.sleep.wake(self.context, i)
        plant = self.station.plant
        ctx = plant.GetMyMutableContextFromRoot(self.context)
        plant.SetFreeBodyPose(ctx, self.station.object_bodies[i], X_WO)
        plant.SetFreeBodySpatialVelocity(ctx, self.station.object_bodies[i], _ZERO_V)


class Disturbances:
    """Applies a FaultInjection's world changes when the planner's status reaches them (see
    the module docstring). ``due(world)`` is cheap (the Simulator's monitor calls it after
    every step); ``apply(world, event)`` changes the world."""

    def __init__(self, faults: FaultInjection, world: TaskWorld):
        self.knock_off = dict(faults.knock_off)
        self.move_to = dict(faults.move_to)
        self.carry_along = set(faults.carry_along)
        self.drop_scans = dict(faults.drop_scans)
        self._acc = world.systems.kiip.accumulator
        self._looks_seen = 0

    def due(self, world: TaskWorld) -> bool:
        st = world.status()
        k_next = len(st.attempts) + 1
        if st.mode == "look" and st.looks > self._looks_seen and (
                k_next in self.knock_off or k_next in self.move_to):
            return True
        if st.released and st.released[0] in self.carry_along:
            return True
        if st.scanning and st.scan_index in self.drop_scans:
            views = self._acc.views_integrated_output.Eval(
                self._acc.GetMyContextFromRoot(world.context))[0]
            return views >= self.drop_scans[st.scan_index]
        return False

    def apply(self, world: TaskWorld, event) -> None:
        st = world.status()
        k_next = len(st.attempts) + 1
        self._looks_seen = st.looks
        if k_next in self.knock_off:
            i = self.knock_off.pop(k_next)
            m = world.objects[i].model
            p = floor_views(world.pile)[0] + [0.03, 0.02, 0.0]
            world.put_object(i, RigidTransform([p[0], p[1], 0.001 - pscene.lowest_z_O(
                m, RigidTransform().rotation())]))
            event(f"(injected) {world.objects[i].name} pushed off the table")
        if k_next in self.move_to and st.mode == "look":
            i, xy = self.move_to.pop(k_next)
            m = world.objects[i].model
            z = world.pile.table_height_m + 0.002 - pscene.lowest_z_O(
                m, RigidTransform().rotation())
            world.put_object(i, RigidTransform([float(xy[0]), float(xy[1]), z]))
            event(f"(injected) {world.objects[i].name} pushed to {list(xy)} on the table")
        if st.released and st.released[0] in self.carry_along:
            self.carry_along.discard(st.released[0])
            self._carry_along(world, world.pile.bin_for(st.released[1]), event)
        if st.scanning and st.scan_index in self.drop_scans:
            view = self.drop_scans.pop(st.scan_index)
            i = world.held_truth()
            if i >= 0:
                X = world.station.object_poses(world.context)[i]
                world.put_object(i, RigidTransform(X.rotation(),
                                                   X.translation() + [0.0, 0.0, -0.07]))
            event(f"(injected drop after view {view})")

    @staticmethod
    def _carry_along(world: TaskWorld, b, event):
        held = world.held_truth()
        for i in range(len(world.objects)):
            if i != held and pscene.where_is(world.pile, world.station, world.context,
                                             i) == "table":
                break
        else:
            return
        m = world.objects[i].model
        z = world.pile.table_height_m + b.wall_height_m + 0.02 - pscene.lowest_z_O(
            m, RigidTransform().rotation())
        world.put_object(i, RigidTransform([b.center_m[0] + 0.01, b.center_m[1], z]))
        event(f"(injected) {world.objects[i].name} came along and falls into bin {b.label!r}")


class PileParking:
    """A simulation shortcut, invisible to the robot (PileConfig.park_pile_during_scan): while
    the planner scans an object (the arm is up at the scan pose, away from the table), the
    objects resting away from the hand -- origin more than PARK_CLEARANCE_M from the
    gripper's, and not the one squeezed between the fingers -- are taken out of the contact
    simulation (put in free fall far away) and put back exactly where they rested, at rest,
    when the scan ends, or as soon as an object left in the simulation moves LEFT_HAND_M
    further from the gripper than it was when the scan began (it is falling out of the hand):
    a dropped object falls onto the pile as it is, not onto a bare table with the pile put
    back into it afterwards. A 19 s scan is ~10^4 steps, and the pile's resting contacts are
    most of a step's cost. Nothing on the robot's side reads it (the camera's crop during a
    scan holds only the hand and what it holds); the ground-truth observer skips the parked
    objects' physics checks meanwhile."""

    def __init__(self, world: TaskWorld, enabled: bool):
        self.enabled = enabled
        self.active = False
        self.saved: dict = {}
        self.kept: dict = {}         # object index -> its distance from the gripper at parking
        self._fell = False           # put back during this scan: it stays so until its end
        self._gripper = world.station.plant.GetBodyByName("hand_palm_link")

    def due(self, world: TaskWorld) -> bool:
        if not self.enabled:
            return False
        scanning = world.status().scanning
        if self.active:
            return not scanning or self._left_hand(world)
        self._fell = self._fell and scanning
        return scanning and not self._fell

    def _p_WG(self, world):
        plant = world.station.plant
        return plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(world.context),
                                         self._gripper).translation()

    def _left_hand(self, world) -> bool:
        # (Positions, not the truth's held object: a grip the contact results do not show as
        # squeezed, by one finger and the palm, is often the one that lets go.)
        p_WG = self._p_WG(world)
        poses = world.station.object_poses(world.context)
        return any(np.linalg.norm(poses[i].translation() - p_WG) > d + LEFT_HAND_M
                   for i, d in self.kept.items())

    def apply(self, world: TaskWorld, event) -> None:
        observer = world.systems.observer
        if self.active:
            for i, X in self.saved.items():
                world.put_object(i, X)
            self._fell = world.status().scanning
            if self.saved:
                event(f"(simulation) {len(self.saved)} objects back in the contact "
                      "simulation where they rested"
                      + (" (an object left the hand)" if self._fell else ""))
            self.saved, self.kept, self.active = {}, {}, False
            observer.parked = set()
            return
        p_WG = self._p_WG(world)
        held = world.held_truth()
        for i, X in enumerate(world.station.object_poses(world.context)):
            d = float(np.linalg.norm(X.translation() - p_WG))
            if i == held or d < PARK_CLEARANCE_M:
                self.kept[i] = d
                continue
            self.saved[i] = X
            world.put_object(i, RigidTransform([50.0 + 2.0 * i, 50.0, 500.0]))
        self.active = True
        observer.parked = set(self.saved)
        if self.saved:
            event(f"(simulation) {len(self.saved)} objects resting away from the hand taken "
                  "out of the contact simulation during the scan")


class PhaseClock:
    """Where an episode's wall time goes, by what the robot is doing: the planner's mode (a
    scan is ``scan``), wall and robot seconds each, from the monitor's ticks (each interval is
    charged to the phase at its start). ``profile()``: {"phase.<mode>.wall_s": ...,
    "phase.<mode>.robot_s": ...}."""

    def __init__(self):
        self.wall: dict = {}
        self.robot: dict = {}
        self._last = None

    def tick(self, status, t_s: float) -> None:
        now = time.perf_counter()
        if self._last is not None:
            phase, w, t = self._last
            self.wall[phase] = self.wall.get(phase, 0.0) + now - w
            self.robot[phase] = self.robot.get(phase, 0.0) + t_s - t
        self._last = ("scan" if status.scanning else status.mode, now, t_s)

    def profile(self) -> dict:
        out = {}
        for phase in sorted(self.wall):
            out[f"phase.{phase}.wall_s"] = float(self.wall[phase])
            out[f"phase.{phase}.robot_s"] = float(self.robot[phase])
        return out


def run_episode(scenario, *, seed: int = 0, classify, protocol: KiipProtocol | None = None,
                faults: FaultInjection | None = None, log=sys.stderr, perception=None,
                grasp_config=None, name: str = "", viz=None) -> EpisodeResult:
    """Clears the scenario's pile (``scenario.pile``, a PileConfig) with ``classify``
    (occupancy (30,30,30) uint8 -> (label, confidence, unknown)) on the station the scenario
    names, in one Simulator. Returns the per-object records, the attempts and the events;
    ``log`` (a stream, or None) gets a line per event. ``viz`` (optional,
    ``viz.episode_meshcat.EpisodeMeshcat``) shows the episode."""
    wall0 = time.perf_counter()
    pile = scenario.pile or PileConfig()
    pile.validate()
    protocol = protocol or scenario.protocol
    faults = faults or FaultInjection()
    world = TaskWorld(scenario, pile, seed=seed, protocol=protocol, classify=classify,
                      perception=perception, grasp_config=grasp_config, faults=faults,
                      log=log, viz=viz)
    sim_events = []

    def event(msg):
        line = f"[t={world.time_s:7.2f} s] {msg}"
        sim_events.append(line)
        if log is not None:
            print(line, file=log, flush=True)

    w_pile = time.perf_counter()
    report = drop_pile(world.simulator, world.station, pile, seed)
    event(f"pile of {len(world.objects)} built in {report.sim_time_s:.2f} s "
          f"({'settled' if report.settled else 'NOT fully settled'}): "
          + ", ".join(f"{o.name}={o.label}" for o in world.objects))
    w_pile = time.perf_counter() - w_pile
    if viz is not None:
        viz.episode_starting(world)
    world.planner.begin(world.planner.GetMyMutableContextFromRoot(world.context))
    disturb = Disturbances(faults, world)
    parking = PileParking(world, pile.park_pile_during_scan)

    next_check = [0.0]
    phases = PhaseClock()
    sleep = world.sleep

    def monitor(root):
        # The planner's status changes only in its updates (30 Hz): look at most that often.
        if root.get_time() < next_check[0]:
            return EventStatus.DidNothing()
        next_check[0] = root.get_time() + 0.5 * STATUS_PERIOD_S
        if viz is not None:
            viz.on_step(world)
        phases.tick(world.status(), root.get_time())
        if world.status().done:
            return EventStatus.ReachedTermination(world.planner, "task done")
        if disturb.due(world) or parking.due(world):
            return EventStatus.ReachedTermination(world.planner, "disturbance")
        if sleep is not None and sleep.due(root):
            return EventStatus.ReachedTermination(world.planner, "sleep or wake")
        return EventStatus.DidNothing()

    world.simulator.set_monitor(monitor)
    t_end = world.time_s + MAX_EPISODE_S
    w_task = time.perf_counter()
    while world.time_s < t_end - 1e-9 and not world.status().done:
        world.simulator.AdvanceTo(t_end)
        if disturb.due(world):
            disturb.apply(world, event)
        if parking.due(world):
            parking.apply(world, event)
        if sleep is not None:
            sleep.apply(world.context)
    if parking.active:
        parking.apply(world, event)
    world.simulator.clear_monitor()
    if sleep is not None:
        sleep.wake_all(world.context)      # the last 0.3 s and the final poses: all physics
    world.simulator.AdvanceTo(world.time_s + 0.3)
    w_task = time.perf_counter() - w_task
    if viz is not None:
        viz.episode_finished(world)
    slept = {} if sleep is None else sleep.profile(world.time_s)
    return _result(world, name, seed, report, sim_events, wall0,
                   dict(pile_build_s=w_pile, task_s=w_task, **phases.profile(), **slept))


def _result(world: TaskWorld, name, seed, report, sim_events, wall0, profile) -> EpisodeResult:
    mem, truth = world.memory(), world.truth()
    final = world.station.object_poses(world.context)
    locations = [pscene.where_is(world.pile, world.station, world.context, i)
                 for i in range(len(world.objects))]
    records, attempts = join_report(mem, truth, world.objects, final_locations=locations,
                                    final_xyz=np.array([X.translation() for X in final]))
    pushes = push_reports(mem, truth, records)
    events = sorted(sim_events + list(mem.events), key=_event_time)
    planner_wall = world.planner.wall_times()
    profile = dict(profile, planner_handlers_s=float(sum(planner_wall.values())),
                   **{f"planner.{k}_s": float(v) for k, v in sorted(planner_wall.items())})
    return EpisodeResult(name, seed, records, attempts, events, report.settled,
                         report.sim_time_s, world.time_s,
                         time.perf_counter() - wall0,
                         {k: float(v) for k, v in truth.stability.items()}, profile,
                         scan_grids(mem, truth, world.objects), pushes)


def _event_time(line: str) -> float:
    try:
        return float(line.split("t=", 1)[1].split("s]", 1)[0])
    except (IndexError, ValueError):
        return 0.0
