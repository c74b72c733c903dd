"""Pick, observe, classify: clearing a cluttered pile in simulation (the paper's Section 4.2).

The robot looks at the pile, segments the topmost object, grasps it (by contact and
friction, in the dynamic station), lifts it, scans it with the KIIP systems (``AddKiipSystems``
on a second, identical dynamic station: the plant state is handed over and back), classifies
the scan, drops the object into the bin of its class (or the discard bin), and repeats until
nothing is left on the table.

Failures are detected from the robot's own signals and handled:
  * missed grasp: after closing (and again after lifting) the measured hand_motor angle is
    below the angle of a fraction of the expected width: the fingers closed on nothing. The
    next candidate is tried; after ``max_attempts_per_object`` failures at one place the robot
    gives up on that object (its region is then ignored).
  * dropped during the scan: the fingers closed on nothing by the end of the scan (hand angle
    below the miss threshold). The object is reported dropped and the robot looks again (it is
    picked again from the table if it landed within reach). A scan that came out incomplete
    with the object still in hand (views hidden behind the fingers) is repeated up to
    ``max_rescans`` times.
  * knocked off the table: a new object-sized cluster appears on the floor around the table
    (the head camera sees the floor there). It is reported and left (no floor picking).
  * failed placement: after every drop the head camera looks at the bins (from the home pile
    view) and compares what it sees in each with what it saw before the pick (5 mm voxels):
    the object must show up as new voxels in the bin it was dropped over. If it shows up in
    another bin that one is reported; if in none, the placement is reported failed
    ("misplaced"), the floor is checked, and an object that bounced onto the table is picked
    again like any other.

  * something else carried along: after every placement the pile seen from home is compared
    with the look before the pick (``perception.vanished_objects``): an object-sized part of
    it gone, beyond the picked segment, and seen nowhere else on the table, came up with the
    pick; it is reported ``carried`` into the bin the held object was seen to land in.

Reach: the arm reaches from the home base pose (the base at the world origin) only objects near
the wrist's plane (y_B = 0.078 m, tilted grasps within about +-0.1 m of it) and up to about
0.5 m in front. When the topmost object has no reachable grasp from home, the omni base drives
(``PileWorld.move_base``; odometry is the commanded base pose) sideways, or round the table to
another side (``pile.reach``: the side needing the shortest reach that the IK confirms), until
the wrist plane is over it; the robot looks again, picks that object (the cluster near it), and
drives back home with it before the scan; scans and placements are always made from home.

Ground truth (which object was where) comes from the simulator and is recorded next to what
the robot believed, for the report and the tests; the robot's decisions never read it.
"""

from __future__ import annotations

import dataclasses as dc
import math
import sys
import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus

from kiip_drake import station as ports
from kiip_drake.motion import (HAND, HEAD_PAN, HEAD_TILT, HsrIk, MotionError,
                               TrajectoryCommandSource, joint_path)
from kiip_drake.objects.grasp import max_grasp_width_m
from kiip_drake.pile import scene as pscene
from kiip_drake.pile.classify import UNKNOWN
from kiip_drake.pile.config import DISCARD, PileConfig
from kiip_drake.pile import reach
from kiip_drake.pile.grasp import GraspConfig, expected_approach, grasp_candidates
from kiip_drake.pile.perception import (DepthToWorldCloud, PerceptionConfig, bin_voxels,
                                        camera_pose_W, median_depth, new_voxels, perceive,
                                        topmost_segment, vanished_objects)
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import HsrKinematics
from kiip_drake.scan import AddKiipSystems, SimScan, collect_result
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.station.depth_noise import DepthNoiseConfig
from kiip_drake.station.dynamic import DynamicStationConfig, MakeDynamicStation
from kiip_drake.systems.joint_state import split_state

# The robot's pose for looking at the pile: arm up and to the right, out of the camera's view.
PERCEIVE_ARM = [0.0, 0.0, -1.57, -1.57, 0.0]
OPEN_HAND_RAD = 1.0
SPEED_FRACTION = 0.8
# Sideways base moves (to reach objects the arm cannot from the home pose): peak speed, m/s
# (the HSR's odometry limit is 0.2 m/s), and the furthest the base goes from home, m.
BASE_SPEED_M_S = 0.15
BASE_YAW_SPEED_RAD_S = 0.5
MAX_BASE_SHIFT_M = 0.3
# ... and it moves only when the wrist plane would move by more than this, m.
MIN_BASE_SHIFT_M = 0.04
# During a scan, objects this far from the gripper (origin to origin) are parked (see
# PileWorld._park_others), m: the held object and anything that came up with it stay.
PARK_CLEARANCE_M = 0.15
# A drop is seen to land in a bin when the bin shows at least this many new 5 mm voxels.
MIN_NEW_BIN_VOXELS = 6


@dc.dataclass
class FaultInjection:
    """Forced failures, for tests and demonstrations: ``miss_attempts`` (1-based indices of
    grasp attempts whose fingers close before reaching the object), ``drop_scans`` ({scan
    index (1-based): view after which the object slips out: the hand lets go for 0.3 s and
    closes again}), ``knock_off`` ({attempt index: object index moved onto the floor beside
    the table just before that attempt's look}), ``carry_along`` (attempt indices: when that
    attempt's object is let go over its bin, another object still on the table falls into
    the same bin, as if it had come up wedged against it), ``move_to`` ({attempt index:
    (object index, (x, y)): the object is put on the table top there, as if it had been
    pushed there, just before that attempt's look})."""

    miss_attempts: tuple = ()
    drop_scans: dict = dc.field(default_factory=dict)
    knock_off: dict = dc.field(default_factory=dict)
    carry_along: tuple = ()
    move_to: dict = dc.field(default_factory=dict)


@dc.dataclass
class Attempt:
    index: int
    target_truth: int          # object the grasp was aimed at (ground truth), -1 if none
    held_truth: int            # object in the hand after the lift (ground truth), -1 if none
    success: bool              # the robot believes it holds an object after lifting
    reason: str
    grasp: str
    hand_after_close_rad: float
    hand_after_lift_rad: float


@dc.dataclass
class ObjectRecord:
    index: int
    name: str
    true_label: str
    predicted: str = ""
    confidence: float = float("nan")
    unknown: bool = False
    attempts: int = 0
    scans: int = 0
    scan_sim_s: float = 0.0
    scan_wall_s: float = 0.0
    bin: str = ""
    # placed | unscanned | carried (all three: seen in ``bin``; carried: it left the pile
    # with another object's pick, unscanned) | misplaced (dropped over a bin but not seen in
    # one) | knocked_off | given_up | dropped | left
    outcome: str = "left"
    final_location: str = ""   # ground truth at the end: bin:<label> | table | floor | hand
    final_xyz_m: list = dc.field(default_factory=list)   # ground truth: its origin in W at the end


@dc.dataclass
class EpisodeResult:
    scenario: str
    seed: int
    objects: list
    attempts: list
    events: list
    pile_settled: bool
    pile_sim_s: float
    sim_time_s: float
    wall_time_s: float
    stability: dict

    def totals(self) -> dict:
        n_att = len(self.attempts)
        ok = sum(a.success for a in self.attempts)
        placed = [o for o in self.objects if o.outcome == "placed"]
        correct = sum(o.predicted == o.true_label for o in placed)
        return dict(objects=len(self.objects), cleared=sum(o.final_location.startswith("bin:")
                                                           for o in self.objects),
                    placed=len(placed), correct=correct, attempts=n_att,
                    successful_attempts=ok,
                    grasp_success_rate=(ok / n_att) if n_att else float("nan"),
                    accuracy=(correct / len(placed)) if placed else float("nan"),
                    sim_time_s=self.sim_time_s, wall_time_s=self.wall_time_s)

    def to_json(self) -> dict:
        return dict(scenario=self.scenario, seed=self.seed,
                    objects=[dc.asdict(o) for o in self.objects],
                    attempts=[dc.asdict(a) for a in self.attempts], events=self.events,
                    pile=dict(settled=self.pile_settled, sim_s=self.pile_sim_s),
                    stability=self.stability, totals=self.totals())


# Outcomes that put the object in the bin the report names.
IN_BIN_OUTCOMES = ("placed", "unscanned", "carried")


def truth_disagreements(doc: dict) -> list[str]:
    """Where an episode report (``EpisodeResult.to_json()``, or its JSON read back) disagrees
    with the simulator's ground truth: an object reported in a bin that is elsewhere, one
    reported knocked off that is not on the floor, one in a bin the report does not know of,
    one still in the hand, an attempt reported lifted that held nothing (or the reverse)."""
    bad = []
    for o in doc["objects"]:
        loc, out = o["final_location"], o["outcome"]
        if out in IN_BIN_OUTCOMES and loc != f"bin:{o['bin']}":
            bad.append(f"{o['name']}: reported {out} in bin {o['bin']!r}, truth {loc}")
        if out == "knocked_off" and loc != "floor":
            bad.append(f"{o['name']}: reported knocked off, truth {loc}")
        if out not in IN_BIN_OUTCOMES and loc.startswith("bin:"):
            bad.append(f"{o['name']}: reported {out}, truth {loc}")
        if loc == "hand":
            bad.append(f"{o['name']}: still in the hand at the end")
    for a in doc["attempts"]:
        if a["success"] != (a["held_truth"] >= 0):
            bad.append(f"attempt {a['index']}: reported success={a['success']}, truth "
                       f"held {a['held_truth']}")
    return bad


def _log(msg, stream):
    if stream is not None:
        print(msg, file=stream, flush=True)


class PileWorld:
    """The simulated world of an episode: the pick Diagram (dynamic station + trajectory
    source) and the scan Diagram (an identical dynamic station + the KIIP systems), with the
    robot-side helpers (perception, IK) and ground-truth accessors."""

    def __init__(self, scenario, pile: PileConfig, *, seed: int, protocol: KiipProtocol,
                 noise: DepthNoiseConfig | None = None, log=sys.stderr, viz=None):
        self.pile, self.protocol, self.log = pile, protocol, log
        # Optional view of the episode (kiip_drake.viz.episode_meshcat.EpisodeMeshcat): told
        # when each Diagram is built and when a scan starts, finishes and is classified.
        self.viz = viz
        self.objects = pscene.choose_objects(scenario, pile, seed)
        scene = pscene.make_scene(pile, self.objects)
        noise = noise if noise is not None else dc.replace(scenario.station.noise, seed=seed)
        cfg = DynamicStationConfig(time_step_s=pile.time_step_s, noise=noise)
        self.kin = HsrKinematics()
        self.ik = HsrIk(HsrKinematics())
        q = np.r_[PERCEIVE_ARM, 0.0, 0.0, 0.0]
        self.q_perceive = self.ik.aim_head_at(
            q, [*pile.drop_center_m, pile.table_height_m + 0.02])
        self.q_perceive_home = self.q_perceive     # the look at the pile from the home base
        # Pick diagram.
        self.station = MakeDynamicStation(scene=scene, config=cfg, initial_q=self.q_perceive)
        b = DiagramBuilder()
        b.AddSystem(self.station.diagram)
        self.source = b.AddNamedSystem("trajectory_source",
                                       TrajectoryCommandSource(self.q_perceive))
        b.Connect(self.source.body_output,
                  self.station.diagram.GetInputPort(ports.ARM_POSITION_COMMANDED))
        b.Connect(self.source.hand_output,
                  self.station.diagram.GetInputPort(ports.HAND_POSITION_COMMANDED))
        if viz is not None:
            viz.add_pick_systems(b, self)
        self.diagram = b.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.station.initialize(self.context, q_measured=self.q_perceive, object_poses=[
            pscene.park_pose(o.model, i) for i, o in enumerate(self.objects)])
        self.simulator.Initialize()
        self._station_ctx = self.station.diagram.GetMyContextFromRoot(self.context)
        # Scan diagram: the KIIP systems on an identical dynamic station.
        self.scan_q0, targets = scan_start_q(protocol, self.kin, 0.5)
        self.scan_station = MakeDynamicStation(scene=scene, config=cfg,
                                               initial_q=self.scan_q0, name="scan_station")
        sb = DiagramBuilder()
        sb.AddSystem(self.scan_station.diagram)
        self.kiip = AddKiipSystems(builder=sb, station=self.scan_station.diagram,
                                   camera_info=self.scan_station.camera_info, protocol=protocol,
                                   body_targets=targets, hand_command_rad=0.5)
        if viz is not None:
            viz.add_scan_systems(sb, self)
        self.scan_diagram = sb.Build()
        self.kiip.diagram = self.scan_diagram
        self.scan_targets = targets
        self._hand_source = self.scan_diagram.GetSubsystemByName("hand_command")
        self.to_cloud = DepthToWorldCloud(self.station.camera_info)
        self.scan_sim_total_s = 0.0
        self.base_travel_m = 0.0
        self.max_w = max_grasp_width_m(self.kin)

    # --- time and state -----------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.context.get_time() + self.scan_sim_total_s

    def q_measured(self) -> np.ndarray:
        q, _, _ = split_state(self.station.diagram.GetOutputPort(
            ports.ARM_STATE_MEASURED).Eval(self._station_ctx))
        return q

    def advance(self, dt_s: float):
        self.simulator.AdvanceTo(self.context.get_time() + dt_s)

    def play(self, waypoints, *, dwell_s=None, settle_s=0.15):
        """Plays a rest-to-rest joint path from the current command through ``waypoints``."""
        cmd = self.source.q(self.source.GetMyContextFromRoot(self.context))
        traj = joint_path([cmd] + list(waypoints), self.ik.v_upper,
                          speed_fraction=SPEED_FRACTION, dwell_s=[0.0] + list(dwell_s or [0.0] * len(waypoints)),
                          lower=self.ik.q_lower, upper=self.ik.q_upper)
        t0 = self.context.get_time()
        self.source.play(self.source.GetMyMutableContextFromRoot(self.context), traj, t0)
        self.simulator.AdvanceTo(t0 + traj.end_time() + settle_s)

    @property
    def base_home(self) -> bool:
        return bool(np.allclose(self.ik.base_pose, 0.0, atol=1e-6))

    def move_base(self, goal, *, look_at=None, holding: bool = False,
                  speed_m_s: float = BASE_SPEED_M_S):
        """Drives the omni base to ``goal`` ((x, y, yaw) in W) along ``reach.base_path``
        (round the table, never closer to it than at the standoff): the base holder's
        reference follows a smooth rest-to-rest profile on each straight or turning leg,
        within the base's speed limits, then the base settles. The robot's odometry
        (``ik.base_pose``) becomes the commanded pose. With ``look_at`` (a world point) the
        robot takes the look pose for it there (``look_pose``); at home, the pile view. The arm
        holds its command while driving, and afterwards too when ``holding`` (only the head
        turns)."""
        start = np.array(self.ik.base_pose, float)
        goal = np.asarray(goal, float)
        path = reach.base_path(start, goal, self.pile)
        for a, b in zip(path[:-1], path[1:]):
            T = max(0.5, 1.5 * np.linalg.norm(b[:2] - a[:2]) / speed_m_s,
                    1.5 * abs(b[2] - a[2]) / BASE_YAW_SPEED_RAD_S)
            t0 = self.context.get_time()
            for t in np.arange(0.02, T + 1e-9, 0.02):
                u = t / T
                self.station.base_holder.set_reference(self.context,
                                                       a + (b - a) * (3 * u * u - 2 * u ** 3))
                self.simulator.AdvanceTo(t0 + t)
            self.station.base_holder.set_reference(self.context, b)
            self.advance(0.2)
        self.advance(0.1)
        self.ik.base_pose = goal
        self.base_travel_m += reach.path_length(path)
        if self.base_home:
            q = self.q_perceive_home
        else:
            q = self.look_pose(look_at if look_at is not None
                               else [*self.pile.drop_center_m, self.pile.table_height_m])
        self.q_perceive = q
        cmd = self.source.q(self.source.GetMyContextFromRoot(self.context))
        if holding:
            # Only the head turns: the arm holds the object where it is.
            head = cmd.copy()
            head[HEAD_PAN], head[HEAD_TILT] = q[HEAD_PAN], q[HEAD_TILT]
            self.play([head], settle_s=0.1)
        else:
            # The look pose (away from home with the torso up to keep the camera's range).
            self.play([_with_hand(q, cmd[HAND])], settle_s=0.1)

    def look_pose(self, p_W, *, min_range_m: float = 0.65) -> np.ndarray:
        """The perceive pose (arm up, out of view) with the head aimed at ``p_W``, the torso
        raised (arm lift in 0.1 m steps) until the camera is at least ``min_range_m`` from the
        point: the depth camera sees nothing nearer than 0.5 m, and from a side of the table
        the base stands close to what it looks at."""
        q = np.array(self.q_perceive_home, float)
        for lift in np.arange(0.0, self.ik.q_upper[0] + 1e-9, 0.1):
            q[0] = lift
            q = self.ik.aim_head_at(q, p_W)
            if np.linalg.norm(self.ik.X_WC(q).translation() - np.asarray(p_W)) >= min_range_m:
                break
        return q

    def base_goal_for(self, seg, tried) -> tuple | None:
        """Where to drive the base to pick ``seg`` from when nothing reaches it from home:
        the first of ``reach.reach_poses`` not yet tried for this place (``tried``: (xy,
        side) pairs; at most two per place) from which the IK reaches its top. Returns
        (side, pose) or None."""
        top = seg.p_W[np.argmax(seg.p_W[:, 2])]
        done = [side for xy, side in tried if np.linalg.norm(xy - top[:2]) < 0.03]
        if len(done) >= 2:
            return None
        for side, pose in reach.reach_poses(top[:2], self.pile, max_shift_m=MAX_BASE_SHIFT_M):
            if side in done or (side == "near" and abs(pose[1]) <= MIN_BASE_SHIFT_M):
                continue
            if self.can_reach_from(pose, top - [0.0, 0.0, 0.01]):
                return side, pose
        return None

    def can_reach_from(self, base_pose, p_W) -> bool:
        """Whether the arm, with the base at ``base_pose``, reaches a top-down grasp at the
        world point ``p_W`` and a pre-grasp 8 cm over it (IK only, before driving there)."""
        saved = np.array(self.ik.base_pose, float)
        self.ik.base_pose = np.asarray(base_pose, float)
        try:
            seed = _with_hand(self.q_perceive_home, OPEN_HAND_RAD)
            a = expected_approach(p_W, self.ik.X_WB())
            c = self.ik.X_WB().rotation().multiply([1.0, 0.0, 0.0])
            for dz in (0.0, 0.08):
                r = self.ik.solve_grasp(np.asarray(p_W) + [0, 0, dz], a, c, q_seed=seed,
                                        angle_tol_rad=0.35, closing_tol_rad=1.6)
                if r is None:
                    return False
                seed = r.q
            return True
        finally:
            self.ik.base_pose = saved

    def ground_truth_held(self) -> int:
        i, _, _ = self.station.truth.held(self.station.truth.GetMyContextFromRoot(self.context))
        return i

    def nearest_object(self, p_W) -> int:
        poses = self.station.object_poses(self.context)
        d = [np.linalg.norm(X.translation() - p_W) for X in poses]
        return int(np.argmin(d)) if d and min(d) < 0.06 else -1

    def scan_raised_q(self, raise_m: float = 0.3) -> np.ndarray:
        """The scan's first pose with the arm lifted by ``raise_m``: the way in and out of the
        scan, clear of the table and the pile."""
        q = np.array(self.scan_q0, float)
        q[0] = min(q[0] + raise_m, self.ik.q_upper[0])
        return q

    # --- perception ---------------------------------------------------------------------
    def look(self, frames: int = 5):
        """Head-camera frames at rest -> median depth -> world cloud (FK at measured joints)."""
        imgs = []
        port = self.station.diagram.GetOutputPort(ports.DEPTH_IMAGE)
        for _ in range(frames):
            self.advance(1.0 / 30.0)
            imgs.append(np.array(port.Eval(self._station_ctx).data[:, :, 0]))
        X_WC = camera_pose_W(self.kin, self.q_measured(), self.ik.X_WB())
        self.last_depth = median_depth(imgs)
        return self.to_cloud(self.last_depth, X_WC), X_WC

    def floor_views(self) -> list[np.ndarray]:
        """Points on the floor the head looks at to find objects that left the table: beside
        the table on the robot's right and left, and beyond its far edge."""
        c, s = np.asarray(self.pile.table_center_m), np.asarray(self.pile.table_size_m)
        return [np.array([c[0], c[1] - s[1] / 2 - 0.25, 0.0]),
                np.array([c[0], c[1] + s[1] / 2 + 0.25, 0.0]),
                np.array([c[0] + s[0] / 2 + 0.3, c[1], 0.0])]

    def look_at_floor(self) -> list[np.ndarray]:
        """Turns the head to each floor view and returns the object-sized clusters found on
        the floor (centroids, W, merged across views within 3 cm); the head is then turned
        back to the pile."""
        found = []
        q = self.q_measured()
        for target in self.floor_views():
            try:
                q_look = self.ik.aim_head_at(q, target)
            except MotionError:
                continue
            self.play([_with_hand(q_look, self.source.q(
                self.source.GetMyContextFromRoot(self.context))[HAND])], settle_s=0.1)
            cloud, _ = self.look(frames=3)
            for p in self.floor_clusters(cloud):
                if all(np.linalg.norm(p - f) > 0.03 for f in found):
                    found.append(p)
        self.play([_with_hand(q, self.source.q(self.source.GetMyContextFromRoot(
            self.context))[HAND])], settle_s=0.1)
        return found

    def floor_clusters(self, p_W) -> list[np.ndarray]:
        """Object-sized clusters on the floor around the table (centroids, W)."""
        pile = self.pile
        c, s = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)
        off_table = np.any(np.abs(p_W[:, :2] - c) > s / 2 + 0.02, axis=1)
        near = np.linalg.norm(p_W[:, :2] - c, axis=1) < np.linalg.norm(s) / 2 + 0.4
        robot = np.linalg.norm(p_W[:, :2] - self.ik.base_pose[:2], axis=1) < 0.32
        pts = p_W[off_table & near & ~robot & (p_W[:, 2] > 0.008) & (p_W[:, 2] < 0.2)]
        if len(pts) < 20:
            return []
        import open3d as o3d
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        labels = np.asarray(pcd.cluster_dbscan(0.006, 10))
        return [pts[labels == k].mean(axis=0) for k in range(labels.max() + 1)
                if np.sum(labels == k) >= 30]

    # --- scan ---------------------------------------------------------------------------
    def scan(self, hand_close_rad: float, *, drop_after_view: int | None = None):
        """Runs the KIIP scan on the scan station from the current plant state and hands the
        state back. Returns (ScanResult, measured hand angle at the end)."""
        ctx = self.scan_diagram.CreateDefaultContext()
        ctx.SetTime(0.0)
        state = self.station.plant.GetPositionsAndVelocities(
            self.station.plant.GetMyContextFromRoot(self.context))
        q = self.q_measured()
        setpoint = q.copy()
        setpoint[HAND] = hand_close_rad
        self.scan_station.initialize(ctx, plant_state=state, setpoint_q=setpoint)
        parked = self._park_others(ctx) if self.pile.park_pile_during_scan else {}
        hand_ctx = self._hand_source.GetMyMutableContextFromRoot(ctx)
        self._hand_source.get_mutable_source_value(hand_ctx).SetFromVector([hand_close_rad])
        sim = Simulator(self.scan_diagram, ctx)
        s = self.kiip
        acc_ctx = s.accumulator.GetMyContextFromRoot(ctx)
        seq_ctx = s.sequencer.GetMyContextFromRoot(ctx)
        n = self.protocol.num_poses
        dropped = [False]

        def monitor(root):
            views = int(s.accumulator.views_integrated_output.Eval(acc_ctx)[0])
            if drop_after_view is not None and views >= drop_after_view and not dropped[0]:
                return EventStatus.ReachedTermination(s.accumulator, "injected slip")
            if views >= n or s.sequencer.phase_name(seq_ctx) == "fault":
                return EventStatus.ReachedTermination(s.accumulator, "scan finished")
            return EventStatus.DidNothing()

        sim.set_monitor(monitor)
        if self.viz is not None:
            self.viz.scan_starting(self, sim)
        wall0 = time.perf_counter()
        t_end = (n + 1) * self.protocol.pose_timeout_s
        try:
            sim.AdvanceTo(t_end)
            if drop_after_view is not None and ctx.get_time() < t_end - 1e-9 \
                    and self.protocol.num_poses > int(
                        s.accumulator.views_integrated_output.Eval(acc_ctx)[0]):
                # Injected slip: the held object is moved 7 cm down, out of the fingers, and
                # falls; the fingers close on nothing.
                dropped[0] = True
                self._slip(ctx)
                sim.AdvanceTo(t_end)
        except RuntimeError as e:
            # The pick diagram's state is untouched: the robot still holds the object at the
            # scan's first pose.
            self.scan_sim_total_s += ctx.get_time()
            if self.viz is not None:
                self.viz.scan_finished(self, None)
            raise ScanSimulationError(f"the contact solver failed during the scan at "
                                      f"t={ctx.get_time():.3f} s: {str(e).splitlines()[0]}")
        wall = time.perf_counter() - wall0
        scan = SimScan(s, self.scan_station.diagram, None, _Unknown(), self.protocol,
                       self.scan_q0, self.scan_targets, [])
        result = collect_result(scan, ctx, wall)
        self.scan_sim_total_s += ctx.get_time()
        if self.viz is not None:
            self.viz.scan_finished(self, result)
        # Hand the state back to the pick diagram; the hand keeps its command.
        back = self.scan_station.plant.GetPositionsAndVelocities(
            self.scan_station.plant.GetMyContextFromRoot(ctx))
        sx = self.scan_station.diagram.GetOutputPort(ports.ARM_STATE_MEASURED).Eval(
            self.scan_station.diagram.GetMyContextFromRoot(ctx))
        q_end, _, _ = split_state(sx)
        hand_cmd = hand_close_rad
        setpoint = q_end.copy()
        setpoint[HAND] = hand_cmd
        self.station.initialize(self.context, plant_state=back, setpoint_q=setpoint)
        plant = self.station.plant
        pctx = plant.GetMyMutableContextFromRoot(self.context)
        for i, X in parked.items():
            body = self.station.object_bodies[i]
            plant.SetFreeBodyPose(pctx, body, X)
            plant.SetFreeBodySpatialVelocity(pctx, body, _ZERO_V)
        hold = q_end.copy()
        hold[HAND] = hand_cmd
        self.source.hold(self.source.GetMyMutableContextFromRoot(self.context), hold)
        self.advance(0.05)
        return result, float(q_end[HAND])


    def _slip(self, scan_ctx):
        plant = self.scan_station.plant
        pctx = plant.GetMyMutableContextFromRoot(scan_ctx)
        i, _, _ = self.scan_station.truth.held(
            self.scan_station.truth.GetMyContextFromRoot(scan_ctx))
        if i < 0:
            return
        body = self.scan_station.object_bodies[i]
        X = plant.EvalBodyPoseInWorld(pctx, body)
        plant.SetFreeBodyPose(pctx, body, RigidTransform(
            X.rotation(), X.translation() + [0.0, 0.0, -0.07]))
        plant.SetFreeBodySpatialVelocity(pctx, body, _ZERO_V)

    def _park_others(self, scan_ctx) -> dict:
        """Simulation shortcut (PileConfig.park_pile_during_scan): every object away from
        the hand (ground truth: its origin more than PARK_CLEARANCE_M from the gripper's, so
        not the held one nor one that came up with it) leaves the scan's simulation, in free
        fall far away; returns {index: pose} to put them back exactly after the scan."""
        held = self.ground_truth_held()
        plant = self.scan_station.plant
        pctx = plant.GetMyMutableContextFromRoot(scan_ctx)
        p_WG = self.ik.X_WG(self.q_measured()).translation()
        saved = {}
        for i, (body, X) in enumerate(zip(self.scan_station.object_bodies,
                                          self.station.object_poses(self.context))):
            if i == held or np.linalg.norm(X.translation() - p_WG) < PARK_CLEARANCE_M:
                continue
            saved[i] = X
            plant.SetFreeBodyPose(pctx, body, RigidTransform([50.0 + 2.0 * i, 50.0, 500.0]))
            plant.SetFreeBodySpatialVelocity(pctx, body, _ZERO_V)
        return saved


_ZERO_V = SpatialVelocity(np.zeros(3), np.zeros(3))


class ScanSimulationError(RuntimeError):
    """The scan's simulation failed (e.g. SAP did not converge); nothing was handed back."""


class _Unknown:
    spec = "unknown (picked from the pile)"


# The fingers are commanded past closed (GraspCandidate.hand_close_rad); with nothing between
# them they reach the command, with anything between them they stop at least this short of it.
MISS_MARGIN_RAD = 0.04
# ... and pads closer than this hold nothing (nothing in the catalogue is this thin).
MIN_HELD_WIDTH_M = 0.005
# Fingers that stay wider than the object plus this after closing were blocked (they came
# down on something).
BLOCKED_MARGIN_M = 0.012


def _hand_threshold(kin, g) -> float:
    """Below this measured hand angle the fingers hold nothing."""
    return max(g.hand_close_rad + MISS_MARGIN_RAD, kin.hand_motor_for_width(MIN_HELD_WIDTH_M))


def run_episode(scenario, *, seed: int = 0, classify, protocol: KiipProtocol | None = None,
                faults: FaultInjection | None = None, log=sys.stderr,
                perception: PerceptionConfig | None = None,
                grasp_config: GraspConfig | None = None, name: str = "",
                viz=None) -> EpisodeResult:
    """Clears the scenario's pile (``scenario.pile``, a PileConfig) with ``classify``
    (occupancy (30,30,30) uint8 -> (label, confidence, unknown)). Returns the per-object
    records, the attempts and the events; ``log`` (a stream, or None) gets a line per event.
    ``viz`` (optional, e.g. ``viz.episode_meshcat.EpisodeMeshcat``) is shown the episode (see
    ``PileWorld``)."""
    wall0 = time.perf_counter()
    pile = scenario.pile or PileConfig()
    pile.validate()
    protocol = protocol or scenario.protocol
    faults = dc.replace(faults or FaultInjection())
    faults.knock_off = dict(faults.knock_off)
    faults.move_to = dict(faults.move_to)
    perception = perception or PerceptionConfig()
    grasp_config = grasp_config or GraspConfig()
    world = PileWorld(scenario, pile, seed=seed, protocol=protocol, log=log, viz=viz)
    events = []

    def event(msg):
        line = f"[t={world.time_s:7.2f} s] {msg}"
        events.append(line)
        _log(line, log)

    rng = np.random.default_rng([seed, 11])
    report = pscene.build_pile(world.simulator, world.station, pile, rng)
    pile_sim_s = report.sim_time_s
    event(f"pile of {len(world.objects)} built in {report.sim_time_s:.2f} s "
          f"({'settled' if report.settled else 'NOT fully settled'}): "
          + ", ".join(f"{o.name}={o.label}" for o in world.objects))
    records = [ObjectRecord(i, o.name, o.label) for i, o in enumerate(world.objects)]
    attempts: list[Attempt] = []
    ignore_boxes = []
    regions = []      # [(xy, failures, tried pad centres)]
    # Ground-truth physics checks, sampled whenever the robot looks, lifts, scans or places:
    # no object under the floor or sunk into the table top (tunnelling), no wild speeds.
    stability = dict(min_bottom_above_floor_m=np.inf, min_bottom_above_table_m=np.inf,
                     max_object_speed_m_s=0.0)
    c_tab, s_tab = np.asarray(pile.table_center_m), np.asarray(pile.table_size_m)

    def check_stability():
        lin, _ = pscene.object_speeds(world.station, world.context)
        stability["max_object_speed_m_s"] = max(stability["max_object_speed_m_s"],
                                                float(lin.max()))
        poses = world.station.object_poses(world.context)
        for i in range(len(world.objects)):
            bottom = pscene.object_bottom_z(world.station, world.context, i)
            stability["min_bottom_above_floor_m"] = min(
                stability["min_bottom_above_floor_m"], bottom)
            xy = poses[i].translation()[:2]
            if (np.all(np.abs(xy - c_tab) < s_tab / 2 - 0.03)
                    and bottom > pile.table_height_m - 0.05):
                stability["min_bottom_above_table_m"] = min(
                    stability["min_bottom_above_table_m"], bottom - pile.table_height_m)

    def region_of(xy):
        for r in regions:
            if np.linalg.norm(r[0] - xy) < 0.025:
                return r
        r = [np.asarray(xy, float), 0, []]
        regions.append(r)
        return r

    floor_known = []

    def check_floor(why):
        found = world.look_at_floor()
        for p in found:
            if any(np.linalg.norm(p - f) < 0.03 for f in floor_known):
                continue
            floor_known.append(p)
            i = world.nearest_object(p)
            event(f"object knocked off the table (seen on the floor at "
                  f"{np.round(p, 3).tolist()} m, checked {why}); it is left there"
                  + (f" (truth: {_name(world, i)})" if i >= 0 else ""))
            if i >= 0 and records[i].outcome in ("left", "dropped", "given_up", "misplaced"):
                records[i].outcome = "knocked_off"

    # What the head camera last saw in each bin (voxel sets, from the home pose): a drop is
    # verified by looking for new voxels in the bin it was aimed at.
    bin_seen: dict = {}

    def see_bins(cloud) -> dict:
        """New voxels in each bin since the last home look; updates the memory."""
        new = {}
        for b in pile.bins:
            v = bin_voxels(cloud, pile, b.label)
            new[b.label] = new_voxels(bin_seen.get(b.label, set()), v)
            bin_seen[b.label] = v
        return new

    # The last look at the pile from home (objects' points) and, for the bookkeeping only,
    # the simulator's object positions at that moment; and what a pick took from it.
    home_look: dict = {}

    def remember_home_look(view):
        home_look.update(objects_W=view.objects_W, truth_xyz=np.array(
            [X.translation() for X in world.station.object_poses(world.context)]))

    def account_for_pile(before, target_W, cloud, X_WC, where, held_i, k_att):
        """After a placement: what else left the pile with attempt ``k_att`` (carried along
        with the held object). Each such object is taken to have landed where the held one
        did (``where``, the bin it was seen in), or, without a bin, is looked for on the
        floor."""
        if not before:
            return
        after = perceive(cloud, X_WC, pile, perception, ignore_boxes_W=ignore_boxes,
                         depth=world.last_depth, camera_info=world.station.camera_info)
        remember_home_look(after)
        for v in vanished_objects(before["objects_W"], after.objects_W, target_W):
            # Bookkeeping (ground truth): which object was there before the pick.
            d = np.linalg.norm(before["truth_xyz"] - v.centroid_W, axis=1)
            if held_i >= 0:
                d[held_i] = np.inf
            i = int(np.argmin(d)) if np.min(d) < 0.06 else -1
            event(f"{v.voxels} voxels of the pile around {np.round(v.centroid_W, 3).tolist()} "
                  f"left with attempt {k_att} and are seen nowhere on the table: another "
                  f"object was carried along" + (f", into bin {where!r}" if where else "")
                  + f" (truth: {_name(world, i)})")
            if i >= 0 and records[i].outcome in ("left", "dropped", "given_up", "misplaced"):
                records[i].outcome = "carried" if where else "misplaced"
                records[i].bin = where or ""

    def verify_place(label, held_i):
        """Looks at the bins after a drop (at the home pile view): returns the bin the object
        was seen to land in, or None (then it is looked for on the floor as well), and the
        look (cloud, X_WC)."""
        world.advance(0.4)
        cloud, X_WC = world.look()
        new = see_bins(cloud)
        hits = {k: n for k, n in new.items() if n >= MIN_NEW_BIN_VOXELS}
        where = label if label in hits else (max(hits, key=hits.get) if hits else None)
        if where == label:
            event(f"placement checked: {new[label]} new voxels seen in bin {label!r}")
        elif where is not None:
            event(f"placement: the object was aimed at bin {label!r} but is seen in bin "
                  f"{where!r} ({hits[where]} new voxels)")
        else:
            event(f"PLACEMENT FAILED: nothing new seen in bin {label!r} ({new[label]} new "
                  f"voxels; others: {hits or 'none'}); looking for it on the table and floor")
        return where, (cloud, X_WC)

    world.play([world.q_perceive])
    looks = 0
    target_from_home = np.zeros((0, 3))
    base_for_target, target_xy = False, None
    base_moves = []       # where the base went sideways for (top xy of the object)
    while len(attempts) < pile.max_total_attempts and looks < 4 * pile.max_total_attempts:
        looks += 1
        if not world.base_home and not base_for_target:
            world.move_base(np.zeros(3))
            event("base back at home")
        base_for_target = False
        k_next = len(attempts) + 1
        if k_next in faults.knock_off:
            i = faults.knock_off[k_next]
            _knock_off(world, i)
            event(f"(injected) {world.objects[i].name} pushed off the table")
            faults.knock_off = {k: v for k, v in faults.knock_off.items() if k != k_next}
        if k_next in faults.move_to:
            i, xy = faults.move_to.pop(k_next)
            _move_onto_table(world, i, xy)
            event(f"(injected) {world.objects[i].name} pushed to {list(xy)} on the table")
        cloud, X_WC = world.look()
        if world.base_home:
            see_bins(cloud)
        check_stability()
        view = perceive(cloud, X_WC, pile, perception, ignore_boxes_W=ignore_boxes,
                        depth=world.last_depth, camera_info=world.station.camera_info)
        if world.base_home:
            remember_home_look(view)
        seg = topmost_segment(view, perception, near_xy=target_xy if not world.base_home
                              else None)
        if seg is None and not world.base_home:
            continue        # look again from home
        if seg is None:
            event("nothing left on the table")
            check_floor("at the end")
            break
        top_xy = seg.p_W[np.argmax(seg.p_W[:, 2]), :2]
        region = region_of(top_xy)
        q_now = world.q_measured()
        rejected = []
        cands = grasp_candidates(seg, view, world.ik, q_now, config=grasp_config,
                                 skip=region[2], rejected=rejected)
        if not cands:
            goal = world.base_goal_for(seg, base_moves) if world.base_home else None
            if goal is not None:
                side, pose = goal
                base_moves.append((np.asarray(top_xy, float), side))
                event(f"no grasp on the topmost object at {np.round(top_xy, 3).tolist()} from "
                      f"here: driving the base to {np.round(pose, 2).tolist()} (the table's "
                      f"{side} side, wrist plane over it)")
                world.move_base(pose, look_at=[top_xy[0], top_xy[1], pile.table_height_m])
                base_for_target, target_xy = True, top_xy
                target_from_home = seg.p_W
                continue
            region[1] += 1
            why = "; ".join(sorted({r for _, r in rejected}))[:300] or "no candidate axis"
            event(f"no reachable collision-free grasp on the topmost object at "
                  f"{np.round(top_xy, 3).tolist()} ({len(seg.p_W)} points): {why}")
            if region[1] >= pile.max_attempts_per_object:
                _give_up(world, seg, ignore_boxes, records, event, "no grasp")
            continue
        g = cands[0]
        X_WG_grasp = world.ik.X_WG(g.q_grasp)
        target = world.nearest_object(g.p_W)
        att = Attempt(len(attempts) + 1, target, -1, False, "", g.describe(), 0.0, 0.0)
        attempts.append(att)
        if target >= 0:
            records[target].attempts += 1
        region[2].append((g.p_W, g.closing_W))
        forced = att.index in faults.miss_attempts
        event(f"attempt {att.index}: grasp {g.describe()}" + (" (forced miss)" if forced else ""))
        ok, reason = _pick(world, g, forced_miss=forced, att=att)
        att.held_truth = world.ground_truth_held()
        att.success, att.reason = ok, reason
        check_stability()
        event(f"attempt {att.index}: {reason}; hand {att.hand_after_close_rad:.3f} rad after "
              f"closing, {att.hand_after_lift_rad:.3f} after lifting (truth: aimed at "
              f"{_name(world, target)}, holding {_name(world, att.held_truth)})")
        if not ok:
            region[1] += 1
            event(f"attempt {att.index} failed: {reason}")
            world.play([_with_hand(world.q_perceive, OPEN_HAND_RAD)])
            base_for_target = not world.base_home     # retry from where the base is
            check_floor(f"after failed attempt {att.index}")
            if region[1] >= pile.max_attempts_per_object:
                _give_up(world, seg, ignore_boxes, records, event,
                         f"{region[1]} failed attempts", target)
            continue
        regions[:] = [r for r in regions if r is not region]
        held = att.held_truth
        # The pile as seen from home before this pick, to account for it after the placement.
        before_pick = dict(home_look)
        # What of it is the picked object: its segment (seen from home and, when the base
        # moved for it, from there), and after the scan the scanned object itself, put where
        # the gripper was at the grasp.
        picked_W = [seg.p_W] + ([target_from_home] if not world.base_home else [])
        # Scan (rescan if the scan came out incomplete but the object is still held).
        scans_here = 0
        result = None
        while True:
            scans_here += 1
            n_scan = sum(r.scans for r in records) + 1
            q_up = g.q_lift.copy()
            q_up[0] = min(q_up[0] + 0.12, world.ik.q_upper[0])   # straight up, then over
            raised = _with_hand(world.scan_raised_q(), g.hand_close_rad)
            first = _with_hand(world.scan_q0, g.hand_close_rad)
            if not world.base_home:
                # Up and in, clear of the table, then home with it.
                world.play([q_up, raised])
                world.move_base(np.zeros(3), holding=True)
                event("base back at home with the object")
                world.play([first])
            else:
                world.play(([q_up] if scans_here == 1 else []) + [raised, first])
            drop_view = faults.drop_scans.get(n_scan)
            try:
                result, hand_end = world.scan(g.hand_close_rad, drop_after_view=drop_view)
            except ScanSimulationError as e:
                event(f"scan {n_scan} failed: {e}; the object goes to the discard bin "
                      "unscanned")
                result = "failed"
                break
            if held >= 0:
                records[held].scans += 1
                records[held].scan_sim_s += result.sim_time_s
                records[held].scan_wall_s += result.wall_time_s
            event(f"scan {n_scan}: {'complete' if result.complete else 'INCOMPLETE'} in "
                  f"{result.sim_time_s:.1f} s robot time ({result.wall_time_s:.1f} s wall), "
                  f"{int(result.occupancy.sum())} voxels"
                  + (f" (injected drop after view {drop_view})" if drop_view else ""))
            still = hand_end >= _hand_threshold(world.kin, g)
            if result.complete and still:
                break
            if not still:
                # The fingers closed on nothing: the object slipped out.
                event(f"object dropped during the scan (hand at {hand_end:.3f} rad, "
                      f"{result.empty_views} empty views)")
                if held >= 0:
                    records[held].outcome = "dropped"
                result = None
                break
            # Still held but the scan is incomplete (views without points: the object hidden
            # behind the fingers at some poses, or a pose fault): scan again, then use the
            # last scan as it is.
            if scans_here > pile.max_rescans or result.empty_views <= protocol.num_poses // 2:
                event(f"using the scan with {result.empty_views} empty views")
                break
            event(f"rescanning ({'; '.join(result.faults)[:200]})")
        check_stability()
        if isinstance(result, str):
            _place(world, pile.bin_for(DISCARD), g)
            if att.index in faults.carry_along:
                _carry_along(world, pile.bin_for(DISCARD), event)
            world.play([_with_hand(world.q_perceive, OPEN_HAND_RAD)])
            where, look = verify_place(DISCARD, held)
            account_for_pile(before_pick, np.concatenate(picked_W), *look, where, held,
                             att.index)
            if held >= 0:
                records[held].bin = where or ""
                records[held].outcome = "unscanned" if where else "misplaced"
            if where is None:
                check_floor("after a failed placement")
            continue
        if result is None:
            world.play([_with_hand(world.q_perceive, OPEN_HAND_RAD)])
            world.advance(0.5)
            check_floor("after the drop")
            continue
        label, conf, unknown = classify(result.occupancy)
        picked_W.append(occupied_points_W(protocol, result.occupancy, X_WG_grasp))
        use = DISCARD if (unknown or conf < pile.min_confidence or label == UNKNOWN) else label
        if pile.bin_for(use).label != use:
            use = DISCARD
        event(f"classified as {label!r} (confidence {conf:.2f}{', unknown' if unknown else ''})"
              f" -> bin {use!r}")
        if viz is not None:
            viz.classified(world, label, conf, unknown, use)
        try:
            _place(world, pile.bin_for(use), g)
            placed = True
            if att.index in faults.carry_along:
                _carry_along(world, pile.bin_for(use), event)
        except MotionError as e:
            event(f"cannot place: {e}; letting go here")
            world.play([_with_hand(world.q_measured(), OPEN_HAND_RAD)], dwell_s=[0.5])
            placed = False
        world.play([_with_hand(world.q_perceive, OPEN_HAND_RAD)])
        where, look = verify_place(use, held) if placed else (None, None)
        if look is not None:
            account_for_pile(before_pick, np.concatenate(picked_W), *look, where, held,
                             att.index)
        if held >= 0:
            r = records[held]
            r.predicted, r.confidence, r.unknown, r.bin = label, conf, unknown, where or use
            r.outcome = "placed" if where else ("misplaced" if placed else "dropped")
        if where is None:
            check_floor("after a failed placement" if placed else "after letting go")
        check_stability()
    else:
        event(f"stopping after {len(attempts)} attempts and {looks} looks (limits)")
    world.advance(0.3)
    final_poses = world.station.object_poses(world.context)
    for r in records:
        r.final_location = pscene.where_is(pile, world.station, world.context, r.index)
        r.final_xyz_m = [float(v) for v in final_poses[r.index].translation()]
        if r.final_location == "floor" and r.outcome in ("left", "dropped", "misplaced"):
            r.outcome = "knocked_off"
    return EpisodeResult(name, seed, records, attempts, events, report.settled, pile_sim_s,
                         world.time_s, time.perf_counter() - wall0,
                         {k: float(v) for k, v in stability.items()})


def occupied_points_W(protocol: KiipProtocol, occupancy, X_WG: RigidTransform) -> np.ndarray:
    """The centres of a scan's occupied voxels (gripper frame G) put in W by X_WG."""
    idx = np.argwhere(np.asarray(occupancy) > 0)
    p_G = protocol.grid_origin_G + (idx + 0.5) * protocol.voxel_size_m
    return X_WG.multiply(p_G.T).T if len(p_G) else np.zeros((0, 3))


def _name(world, i):
    return "nothing" if i < 0 else f"{world.objects[i].name} ({world.objects[i].label})"


def _with_hand(q, hand):
    q = np.array(q, float)
    q[HAND] = hand
    return q


def _give_up(world, seg, ignore_boxes, records, event, why, target=-1):
    lo = seg.p_W.min(axis=0) - [0.03, 0.03, 0.01]
    hi = seg.p_W.max(axis=0) + [0.03, 0.03, 0.06]
    ignore_boxes.append((lo, hi))
    i = target if target >= 0 else world.nearest_object(seg.p_W.mean(axis=0))
    event(f"giving up on the object at {np.round(seg.p_W.mean(axis=0), 3).tolist()} ({why})")
    if i >= 0 and records[i].outcome == "left":
        records[i].outcome = "given_up"


def _pick(world: PileWorld, g, *, forced_miss: bool, att: Attempt) -> tuple[bool, str]:
    kin = world.kin
    above = _with_hand(g.q_lift, g.hand_open_rad)
    try:
        if forced_miss:
            # The fingers close at the pre-grasp, 8 cm above the object: on nothing.
            world.play([above, g.q_pregrasp, _with_hand(g.q_pregrasp, g.hand_close_rad)],
                       dwell_s=[0, 0, 0.3])
        else:
            world.play([above, g.q_pregrasp, g.q_grasp, _with_hand(g.q_grasp, g.hand_close_rad)],
                       dwell_s=[0, 0, 0, 0.3])
    except MotionError as e:
        return False, f"motion: {e}"
    thr = _hand_threshold(kin, g)
    att.hand_after_close_rad = h = float(world.q_measured()[HAND])
    blocked = kin.hand_motor_for_width(min(g.width_m + BLOCKED_MARGIN_M, world.max_w))
    if h > blocked:
        world.play([_with_hand(g.q_grasp, g.hand_open_rad),
                    _with_hand(g.q_lift, g.hand_open_rad)])
        return False, (f"blocked: the fingers stopped at {h:.3f} rad, wider than the "
                       f"{g.width_m * 1000:.0f} mm object ({blocked:.3f} rad): they came down "
                       "on something")
    if h < thr:
        return False, (f"missed: fingers closed to {h:.3f} rad, below {thr:.3f} rad (nothing "
                       f"between them; expected a {g.width_m * 1000:.0f} mm object)")
    world.play([g.q_lift])
    att.hand_after_lift_rad = h = float(world.q_measured()[HAND])
    if h < thr:
        return False, f"slipped out while lifting: fingers at {h:.3f} rad (< {thr:.3f})"
    return True, "lifted"


def _place(world: PileWorld, b, g):
    """Carries the held object over bin ``b`` and lets go: back to the scan's first pose (the
    arm level, clear of the table), up to a carry pose 20 cm over the bin, down to the release
    pose just over the bin's walls, open, and back up."""
    pile = world.pile
    top = pile.table_height_m + b.wall_height_m
    side = 1.0 if b.center_m[1] >= 0.078 else -1.0    # lean the hand towards the bin
    a = np.array([0.0, 0.6 * side, -0.8])
    q_raised = _with_hand(world.scan_raised_q(), g.hand_close_rad)
    seed = _with_hand(np.r_[[0.45, -1.8, 0.0, -1.0, 0.0], world.scan_q0[5:7], 0.0],
                      g.hand_close_rad)
    poses = []
    for dz in (0.20, 0.025):
        p = np.array([b.center_m[0], b.center_m[1], top + dz])
        r = world.ik.solve_grasp(p, a, np.array([1.0, 0.0, 0.0]), q_seed=seed,
                                 point_G=g.point_G, angle_tol_rad=1.0, closing_tol_rad=1.6)
        if r is None:
            raise MotionError(f"bin {b.label!r} at {b.center_m} is out of reach "
                              f"({dz:.2f} m over its walls)")
        seed = _with_hand(r.q, g.hand_close_rad)
        poses.append(seed)
    carry, release = poses
    world.play([q_raised, carry, release, _with_hand(release, OPEN_HAND_RAD)],
               dwell_s=[0, 0, 0, 0.5])
    world.play([_with_hand(carry, OPEN_HAND_RAD)])


def _carry_along(world: PileWorld, b, event):
    """Fault injection: the first object (ground truth) still on the table and not in the
    hand is dropped into bin ``b`` from just over its walls."""
    pile = world.pile
    held = world.ground_truth_held()
    for i in range(len(world.objects)):
        if i != held and pscene.where_is(pile, world.station, world.context, i) == "table":
            break
    else:
        return
    plant = world.station.plant
    ctx = plant.GetMyMutableContextFromRoot(world.context)
    m = world.objects[i].model
    z = pile.table_height_m + b.wall_height_m + 0.02 - pscene.lowest_z_O(
        m, RigidTransform().rotation())
    plant.SetFreeBodyPose(ctx, world.station.object_bodies[i],
                          RigidTransform([b.center_m[0] + 0.01, b.center_m[1], z]))
    plant.SetFreeBodySpatialVelocity(ctx, world.station.object_bodies[i], _ZERO_V)
    event(f"(injected) {world.objects[i].name} came along and falls into bin {b.label!r}")


def _move_onto_table(world: PileWorld, i: int, xy):
    """Fault injection: object i is set down on the table top at ``xy`` and left to settle."""
    plant = world.station.plant
    ctx = plant.GetMyMutableContextFromRoot(world.context)
    m = world.objects[i].model
    z = world.pile.table_height_m + 0.002 - pscene.lowest_z_O(m, RigidTransform().rotation())
    plant.SetFreeBodyPose(ctx, world.station.object_bodies[i],
                          RigidTransform([float(xy[0]), float(xy[1]), z]))
    plant.SetFreeBodySpatialVelocity(ctx, world.station.object_bodies[i], _ZERO_V)
    world.advance(0.5)


def _knock_off(world: PileWorld, i: int):
    """Fault injection: object i is moved onto the floor beside the table (as if knocked)."""
    pile = world.pile
    plant = world.station.plant
    ctx = plant.GetMyMutableContextFromRoot(world.context)
    m = world.objects[i].model
    p = world.floor_views()[0] + [0.03, 0.02, 0.0]
    X = RigidTransform([p[0], p[1], -pscene.lowest_z_O(m, RigidTransform().rotation())
                        + 0.001])
    plant.SetFreeBodyPose(ctx, world.station.object_bodies[i], X)
    world.advance(0.3)
