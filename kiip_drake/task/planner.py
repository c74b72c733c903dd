"""TaskPlanner: the pick-observe-classify loop as a LeafSystem state machine inside the task
Diagram (one Simulator, one clock), in the way of the clutter-clearing Planner of Russ
Tedrake's *Robotic Manipulation*: the mode and the plan are abstract state changed only in the
planner's periodic unrestricted update; a ``control_mode`` output switches the arm and head
between the planner and the WristSequencer (PortSwitch) for each in-hand scan.

The loop (each step's decision is a function in ``task.decisions``):

  look at the pile (home) -> segment the topmost object -> choose a grasp (or drive the base
  to a side it can be reached from) -> approach -> close (the grasp action) -> lift ->
  scan (the KIIP systems) -> classify -> carry to its bin -> drop -> verify the placement by
  looking at the bins -> ... ; recover after a missed grasp, a drop, a failed placement
  (look at the floor), until the table is clear.

Inputs are measured signals only: the joint state and depth frames with their stamps, the
base odometry, the hand's state, and the KIIP systems' outputs (sequencer, accumulator,
classifier). Ground truth never reaches it (tests/test_task_structure.py checks the wiring).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import InputPortIndex, LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake.motion import HAND, HsrIk, MotionError, joint_path
from kiip_drake.objects.grasp import max_grasp_width_m
from kiip_drake.pile.config import DISCARD, PileConfig
from kiip_drake.pile.grasp import GraspConfig
from kiip_drake.pile.perception import (DepthToWorldCloud, PerceptionConfig, camera_pose_W,
                                        median_depth)
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import HsrKinematics
from kiip_drake.systems.joint_state import NUM_MEASURED, STATE_SIZE, split_state
from kiip_drake.task import decisions as dec
from kiip_drake.task.actions import (AwaitScan, CloseHand, Look, MoveBase, OpenHand, PlayArm,
                                     Then, Wait)
from kiip_drake.task.handlers import OPEN_HAND_RAD, LoopHandlers
from kiip_drake.task.memory import SCAN_HAND_SAMPLE_S, TaskMemory
from kiip_drake.task.motion_plan import (ArmMotion, BaseMotion, bins_view_pose, perceive_pose,
                                         with_hand)

# control_mode: which source drives the arm and head, as the index of the PortSwitch input
# (index 0 is the switch's selector; the planner's port is declared first, then the
# sequencer's: task.diagram).
PLANNER, SEQUENCER = 1, 2
SPEED_FRACTION = 0.8
# The robot is at rest for a look when every joint is slower than this, rad/s or m/s; a
# depth frame pairs with the joint state whose stamp is within this, s.
REST_SPEED = 0.02
MAX_STAMP_SKEW_S = 0.02
# No usable depth frame for this long during a look is a fault, s.
LOOK_TIMEOUT_S = 5.0


@dc.dataclass(frozen=True)
class TaskStatus:
    """What the planner is doing (its ``status`` output): for the report's observer, the
    visualisation and fault injection. Robot-side information only."""

    mode: str = "idle"
    looks: int = 0
    home_looks: int = 0
    attempts: tuple = ()           # (index, pad centre p_W) of every attempt started
    attempts_checked: int = 0
    pushes: tuple = ()             # (index, object x, y) of every push started
    pushes_done: int = 0
    scan_index: int = 0            # scans started
    scanning: bool = False
    classified: tuple = ()         # (scan index, label, confidence, unknown, bin) of the last
    released: tuple = ()           # (attempt index, bin label) of the last release
    done: bool = False
    fault: str = ""


@dc.dataclass
class PlannerState:
    mode: str = "idle"
    queue: tuple = ()
    motion: ArmMotion | None = None
    hold_q: np.ndarray = dc.field(default_factory=lambda: np.zeros(NUM_MEASURED))
    base_motion: BaseMotion | None = None
    base_hold: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))
    hand_effort_Nm: float = 0.0
    control: int = PLANNER
    scan_id: int = 0
    scan_command: int = 0
    base_pose: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))
    q_perceive: np.ndarray | None = None
    looks: int = 0
    home_looks: int = 0
    # The home look after which the whole table was last looked at from the bins view.
    table_check_look: int = -1
    base_for_target: bool = False
    target_xy: np.ndarray | None = None
    near_target: bool = False
    cur: dict = dc.field(default_factory=dict)     # the object being handled
    # A placement whose pile accounting waits for the next look at the pile from home.
    pending_account: dict = dc.field(default_factory=dict)
    last_look: dict = dc.field(default_factory=dict)
    status: TaskStatus = dc.field(default_factory=TaskStatus)
    mem: TaskMemory = dc.field(default_factory=TaskMemory)

    def __deepcopy__(self, memo):
        return dc.replace(self, cur=dict(self.cur), last_look=dict(self.last_look),
                          pending_account=dict(self.pending_account),
                          mem=copy.deepcopy(self.mem))


@dc.dataclass
class Measured:
    t: float
    q: np.ndarray
    v: np.ndarray
    stamp_s: float
    odometry: np.ndarray
    hand: np.ndarray


class TaskPlanner(LoopHandlers, LeafSystem):
    """Clears a pile: see the module docstring.

    .. pydrake_system::

        name: TaskPlanner
        input_ports:
        - arm_state_measured
        - depth_image_32f
        - depth_stamp
        - base_odometry
        - hand_state_measured
        - scan_done
        - scan_fault
        - scan_id
        - views_integrated
        - empty_views
        - occupancy
        - label
        - confidence
        - unknown
        output_ports:
        - arm_position_commanded
        - head_position_commanded
        - hand_position_commanded
        - hand_effort_commanded
        - base_pose_commanded
        - control_mode
        - scan_command
        - status

    Every ``period_s`` (the camera's period) the planner carries out the first step of its
    plan (``task.actions``); a ``Then`` step calls a handler (``_h_<name>``), which decides
    and puts the next steps in front of the plan. Commands are pure functions of the state and
    the time (trajectories in the state). ``begin(context)`` starts the task (the operator's
    go); before it the planner holds the robot where it is. ``memory(context)`` is what the
    robot remembers (``task.memory.TaskMemory``): attempts, lifted items, sightings, events.
    """

    def __init__(self, *, pile: PileConfig, protocol: KiipProtocol, camera_info,
                 scan_q0, perception: PerceptionConfig | None = None,
                 grasp_config: GraspConfig | None = None, initial_q=None,
                 forced_miss_attempts=(), forced_no_grasp_looks=(), period_s: float = 1.0 / 30.0, log=None):
        super().__init__()
        self.pile, self.protocol = pile, protocol
        self._class_bins = tuple(b.label for b in pile.bins if b.label != DISCARD)
        self.perception = perception or PerceptionConfig()
        self.grasp_config = grasp_config or GraspConfig()
        self.kin = HsrKinematics()
        self.ik = HsrIk(HsrKinematics())
        self.max_w = max_grasp_width_m(self.kin)
        self.scan_q0 = np.asarray(scan_q0, float)
        self.camera_info = camera_info
        self.to_cloud = DepthToWorldCloud(camera_info)
        self.forced_miss = set(forced_miss_attempts)
        # Test hook (FaultInjection.no_grasp_looks): at these home looks the grasp planner
        # finds every candidate in collision, as in a nest.
        self.forced_no_grasp = set(forced_no_grasp_looks)
        self.log = log
        self._wall = {}
        self._base_goal = np.zeros(3)
        self._q_memo = (None, None)
        self.q_perceive_home = perceive_pose(self.ik, pile)
        self.q_bins_view = bins_view_pose(self.ik, pile, camera_info) \
            if camera_info is not None else self.q_perceive_home
        q0 = self.q_perceive_home if initial_q is None else np.asarray(initial_q, float)
        self._declare_inputs()
        initial = PlannerState(hold_q=q0.copy(), q_perceive=self.q_perceive_home)
        self._s = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._declare_outputs()
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    # --- ports -------------------------------------------------------------------------
    def _declare_inputs(self):
        vec = self.DeclareVectorInputPort
        self.arm_state_input = vec("arm_state_measured", STATE_SIZE)
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F()))
        self.depth_stamp_input = vec("depth_stamp", 1)
        self.odometry_input = vec("base_odometry", 7)
        self.hand_state_input = vec("hand_state_measured", 4)
        self.scan_done_input = vec("scan_done", 1)
        self.scan_fault_input = self.DeclareAbstractInputPort("scan_fault",
                                                              AbstractValue.Make(""))
        self.scan_id_input = vec("scan_id", 1)
        self.views_input = vec("views_integrated", 1)
        self.empty_views_input = vec("empty_views", 1)
        n = self.protocol.grid_size
        self.occupancy_input = self.DeclareAbstractInputPort(
            "occupancy", AbstractValue.Make(np.zeros((n,) * 3, np.uint8)))
        self.label_input = self.DeclareAbstractInputPort("label", AbstractValue.Make(""))
        self.confidence_input = vec("confidence", 1)
        self.unknown_input = vec("unknown", 1)

    def _declare_outputs(self):
        ticket = {self.abstract_state_ticket(self._s), self.time_ticket()}
        out = self.DeclareVectorOutputPort
        self.arm_output = out("arm_position_commanded", 5,
                              lambda c, o: o.SetFromVector(self._q_cmd(c)[:5]),
                              prerequisites_of_calc=ticket)
        self.head_output = out("head_position_commanded", 2,
                               lambda c, o: o.SetFromVector(self._q_cmd(c)[5:7]),
                               prerequisites_of_calc=ticket)
        self.hand_output = out("hand_position_commanded", 1,
                               lambda c, o: o.SetFromVector(self._q_cmd(c)[7:]),
                               prerequisites_of_calc=ticket)
        state_only = {self.abstract_state_ticket(self._s)}
        self.effort_output = out("hand_effort_commanded", 1,
                                 lambda c, o: o.SetAtIndex(0, self._get(c).hand_effort_Nm),
                                 prerequisites_of_calc=state_only)
        self.base_output = out("base_pose_commanded", 3,
                               lambda c, o: o.SetFromVector(self._base_cmd(c)),
                               prerequisites_of_calc=ticket)
        self.control_mode_output = self.DeclareAbstractOutputPort(
            "control_mode", lambda: AbstractValue.Make(InputPortIndex(PLANNER)),
            lambda c, o: o.set_value(InputPortIndex(self._get(c).control)),
            prerequisites_of_calc=state_only)
        self.scan_command_output = out("scan_command", 1,
                                       lambda c, o: o.SetAtIndex(0, self._get(c).scan_command),
                                       prerequisites_of_calc=state_only)
        self.status_output = self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(TaskStatus()),
            lambda c, o: o.set_value(self._get(c).status), prerequisites_of_calc=state_only)

    def _get(self, context) -> PlannerState:
        return context.get_abstract_state(self._s).get_value()

    def _q_cmd(self, context) -> np.ndarray:
        # The arm, head and hand outputs share one trajectory evaluation per time.
        s, t = self._get(context), context.get_time()
        key = (t, id(s.motion), id(s.hold_q))
        if self._q_memo[0] != key:
            self._q_memo = (key, _command_q(s, t))
        return self._q_memo[1]

    def _base_cmd(self, context) -> np.ndarray:
        s = self._get(context)
        return s.base_hold if s.base_motion is None else s.base_motion.value(context.get_time())

    # --- public ------------------------------------------------------------------------
    def begin(self, context, *, base_pose=(0.0, 0.0, 0.0)) -> None:
        """Starts the task (before the simulation is advanced from here)."""
        s = copy.deepcopy(self._get(context))
        s.base_hold = np.asarray(base_pose, float)
        s.hold_q = _command_q(s, context.get_time())
        s.queue = (Then("start"),)
        context.get_mutable_abstract_state(self._s).set_value(s)

    def set_hold(self, context, q, base_pose=(0.0, 0.0, 0.0)) -> None:
        """Holds the robot at ``q`` (8,) and the base at ``base_pose`` (initialising a
        context)."""
        s = copy.deepcopy(self._get(context))
        s.hold_q, s.motion = np.asarray(q, float).copy(), None
        s.base_hold, s.base_pose = np.asarray(base_pose, float), np.asarray(base_pose, float)
        context.get_mutable_abstract_state(self._s).set_value(s)

    def memory(self, context) -> TaskMemory:
        return self._get(context).mem

    def status(self, context) -> TaskStatus:
        return self._get(context).status

    def wall_times(self) -> dict:
        """Wall time spent in the planner's heavy handlers (perception, grasp planning, IK),
        s, by handler."""
        return dict(self._wall)

    # --- the update --------------------------------------------------------------------
    def _measure(self, context) -> Measured:
        q, v, stamp = split_state(self.arm_state_input.Eval(context))
        return Measured(context.get_time(), q, v, stamp,
                        np.array(self.odometry_input.Eval(context)),
                        np.array(self.hand_state_input.Eval(context)))

    def _update(self, context, state):
        s = copy.deepcopy(self._get(context))
        if s.queue:
            m = self._measure(context)
            s.base_pose = m.odometry[:3].copy()
            self.ik.base_pose = s.base_pose
            self._base_goal = s.base_hold
            for _ in range(50):
                if not s.queue or not self._step(s, m, context):
                    break
            s.status = dc.replace(s.status, mode=s.mode, looks=s.looks,
                                  home_looks=s.home_looks, scan_index=s.scan_id,
                                  scanning=s.control == SEQUENCER,
                                  attempts=tuple((a.index, a.p_W) for a in s.mem.attempts),
                                  attempts_checked=sum(a.checked for a in s.mem.attempts),
                                  pushes=tuple((p.index, p.object_xy) for p in s.mem.pushes),
                                  pushes_done=sum(p.done for p in s.mem.pushes))
        state.get_mutable_abstract_state(self._s).set_value(s)

    def _step(self, s: PlannerState, m: Measured, context) -> bool:
        """Carries out the plan's first step; True when it is finished (go on with the next
        one in this event)."""
        a, rest = s.queue[0], s.queue[1:]
        if isinstance(a, Then):
            s.queue = rest
            self._ctx = context
            w0 = time.perf_counter()
            getattr(self, f"_h_{a.name}")(s, m, *a.args)
            self._wall[a.name] = self._wall.get(a.name, 0.0) + time.perf_counter() - w0
            return True
        try:
            done, a = self._progress(a, s, m, context)
        except MotionError as e:
            self._fault(s, m, f"motion: {e}")
            return False
        if s.status.done:            # a fault in the step
            return False
        s.queue = rest if done else (a,) + rest
        return done

    def _progress(self, a, s: PlannerState, m: Measured, context):
        t = m.t
        if isinstance(a, PlayArm):
            if a.end_s is None:
                q0 = _command_q(s, t)
                traj = joint_path([q0] + list(a.waypoints), self.ik.v_upper,
                                  speed_fraction=SPEED_FRACTION,
                                  dwell_s=[0.0] + list(a.dwell_s or [0.0] * len(a.waypoints)),
                                  lower=self.ik.q_lower, upper=self.ik.q_upper)
                s.motion = ArmMotion(traj, t)
                a = dc.replace(a, end_s=t + traj.end_time() + a.settle_s)
            return t >= a.end_s - 1e-9, a
        if isinstance(a, MoveBase):
            return self._progress_base(a, s, m)
        if isinstance(a, Look):
            return self._progress_look(a, s, m, context)
        if isinstance(a, Wait):
            if a.end_s is None:
                a = dc.replace(a, end_s=t + a.duration_s)
            return t >= a.end_s - 1e-9, a
        if isinstance(a, CloseHand):
            if a.start_s is None:
                s.hand_effort_Nm = a.effort_Nm
                a = dc.replace(a, start_s=t)
            dt = t - a.start_s
            return (dt >= a.min_s and abs(m.hand[1]) < a.stall_speed_rad_s) or dt >= a.max_s, a
        if isinstance(a, OpenHand):
            q = _command_q(s, t)
            q[HAND] = a.angle_rad
            s.hand_effort_Nm, s.motion, s.hold_q = 0.0, None, q
            return True, a
        if isinstance(a, AwaitScan):
            return self._progress_scan(a, s, m, context)
        raise TypeError(f"unknown plan step {a!r}")

    def _progress_base(self, a: MoveBase, s, m):
        t = m.t
        if a.end_s is None:
            motion = BaseMotion.through(a.path, t0=t)
            s.base_motion = motion
            a = dc.replace(a, end_s=motion.end_s)
        if t < a.end_s:
            return False, a
        goal = np.asarray(a.path[-1], float)
        if dec.base_arrived(m.odometry[:3], goal) and np.all(np.abs(m.odometry[3:6]) < 0.02):
            s.base_motion, s.base_hold = None, goal
            self._base_goal = goal
            return True, a
        if t > a.end_s + a.timeout_s:
            self._fault(s, m, f"base goal not reached: odometry at "
                        f"{np.round(m.odometry[:3], 3).tolist()}, goal "
                        f"{np.round(goal, 3).tolist()} ({a.timeout_s:.0f} s after the path's "
                        "end)")
        return False, a

    def _progress_look(self, a: Look, s, m, context):
        t = m.t
        if a.start_s is None:
            a = dc.replace(a, start_s=t)
        if t - a.start_s < a.delay_s:
            return False, a
        stamp = float(self.depth_stamp_input.Eval(context)[0])
        at_rest = np.max(np.abs(m.v)) < REST_SPEED
        if at_rest and stamp > a.last_stamp_s and abs(stamp - m.stamp_s) <= MAX_STAMP_SKEW_S:
            image = self.depth_input.Eval(context)
            a = dc.replace(a, depths=a.depths + (np.array(image.data[:, :, 0]),),
                           qs=a.qs + (m.q.copy(),), last_stamp_s=stamp)
        if len(a.depths) >= a.frames:
            depth = median_depth(list(a.depths))
            X_WB = self.ik.X_WB()
            X_WC = camera_pose_W(self.kin, np.mean(a.qs, axis=0), X_WB)
            s.last_look = dict(cloud=self.to_cloud(depth, X_WC), X_WC=X_WC, depth=depth,
                               purpose=a.purpose)
            return True, a
        if t - a.start_s > a.delay_s + LOOK_TIMEOUT_S:
            self._fault(s, m, f"no usable depth frame for {LOOK_TIMEOUT_S:.0f} s during a "
                        f"look ({a.purpose}): {len(a.depths)} of {a.frames} frames")
        return False, a

    def _progress_scan(self, a: AwaitScan, s, m, context):
        t = m.t
        if a.start_s is None:
            s.control, s.scan_command = SEQUENCER, a.scan_id
            a = dc.replace(a, start_s=t)
        c = s.cur
        held = dec.held_during_scan(m.hand[0], c["thresholds"])
        a = dc.replace(a, empty_since_s=None if held else (a.empty_since_s or t))
        if not a.hand_rad or t >= a.hand_due_s - 1e-9:
            due = (a.hand_due_s if a.hand_rad else t) + SCAN_HAND_SAMPLE_S
            a = dc.replace(a, hand_rad=a.hand_rad + (float(m.hand[0]),), hand_due_s=due)
        dropped = a.empty_since_s is not None and t - a.empty_since_s >= dec.DROP_CONFIRM_S
        mine = int(round(self.scan_id_input.Eval(context)[0])) == a.scan_id
        views = int(self.views_input.Eval(context)[0]) if mine else 0
        if mine:
            a = self._answer_per_view(a, views, context)
        fault = self.scan_fault_input.Eval(context) if mine else ""
        done = mine and self.scan_done_input.Eval(context)[0] > 0.5
        if done and not fault and views < self.protocol.num_poses:
            # The sequencer is done once the depth filter has completed the last view; the
            # accumulator integrates it at its next update (every pile scan before session 18
            # was classified without its last view). Wait for it, a little.
            a = dc.replace(a, done_s=t if a.done_s is None else a.done_s)
            done = t - a.done_s >= dec.LAST_VIEW_WAIT_S
        finished = done or bool(fault)
        # (Not while the hand reads empty: a drop is being confirmed.)
        stop = "" if (finished or a.empty_since_s is not None or not mine) else \
            dec.scan_can_stop(a.view_answers, min_views=self.pile.stop_scan_min_views,
                              min_confidence=self.pile.stop_scan_confidence,
                              bin_labels=self._class_bins)
        finished = finished or bool(stop)
        if not (dropped or finished or t - a.start_s > a.timeout_s):
            return False, a
        empty = int(self.empty_views_input.Eval(context)[0]) if mine else 0
        n = self.protocol.num_poses
        faults = [fault] if fault else []
        if not finished:
            faults.append(f"scan stopped after {views} of {n} views at t={t:.2f} s")
        if empty > self.protocol.max_empty_views or (views and empty == views):
            faults.append(f"{empty} views had (almost) no points in the crop")
        occ = np.array(self.occupancy_input.Eval(context)) if mine else None
        c["scan"] = dict(finished=finished, dropped=dropped, views=views, empty=empty,
                         complete=finished and (views == n or bool(stop)) and not faults,
                         stopped_early=stop, faults=faults,
                         held=held, sim_s=t - a.start_s, occupancy=occ, hand_rad=a.hand_rad,
                         view_answers=a.view_answers)
        q = m.q.copy()
        q[HAND] = _command_q(s, t)[HAND]
        s.control, s.scan_command, s.motion, s.hold_q = PLANNER, 0, None, q
        return True, a

    def _answer_per_view(self, a: AwaitScan, views: int, context) -> AwaitScan:
        """``a`` with the classifier's answer on the grid, and the grid's occupied voxels,
        appended for each new view (the classifier memoises its last grid, so the answer
        after the last view is the one the scan ends with). Only view 1 starts the list: for
        an update or two after the sequencer starts a scan, the accumulator still holds the
        last scan's grid (it starts the new one at its next update), and the count going down
        starts the list again. ``views``: the accumulator's views_integrated now."""
        last = a.view_answers[-1][0] if a.view_answers else 0
        if views < last:
            a, last = dc.replace(a, view_answers=()), 0
        if views <= last or (last == 0 and views != 1):
            return a
        voxels = int(np.count_nonzero(self.occupancy_input.Eval(context)))
        answer = (views, str(self.label_input.Eval(context)),
                  round(float(self.confidence_input.Eval(context)[0]), 4),
                  bool(self.unknown_input.Eval(context)[0] > 0.5), voxels)
        return dc.replace(a, view_answers=a.view_answers + (answer,))

    # --- helpers for the handlers ---------------------------------------------------------
    def _event(self, s, m, msg):
        line = f"[t={m.t:7.2f} s] {msg}"
        s.mem.events.append(line)
        if self.log is not None:
            print(line, file=self.log, flush=True)

    def _fault(self, s, m, msg):
        """A hardware-style fault: named, and a safe stop (the hand keeps its grip, the arm
        and base hold where they are, the plan is dropped)."""
        self._event(s, m, f"FAULT: {msg}; stopping")
        s.queue, s.base_motion, s.base_hold = (), None, np.array(m.odometry[:3], float)
        s.hold_q, s.motion = _command_q(s, m.t), None
        s.mode = "fault"
        s.status = dc.replace(s.status, done=True, fault=msg)

    def _push(self, s, *steps):
        s.queue = tuple(steps) + s.queue

    @property
    def base_home(self) -> bool:
        """Whether the base was last sent home (and arrived there: MoveBase checks the
        odometry); poses for IK and the camera use the measured odometry itself."""
        return bool(np.allclose(self._base_goal, 0.0, atol=1e-6))

    def _open_q(self, q):
        return with_hand(q, OPEN_HAND_RAD)

    def _classifier_answer(self):
        """(label, confidence, unknown) of the Classifier on the current grid."""
        c = self._ctx
        return (str(self.label_input.Eval(c)), float(self.confidence_input.Eval(c)[0]),
                bool(self.unknown_input.Eval(c)[0] > 0.5))



def _command_q(s: PlannerState, t: float) -> np.ndarray:
    return s.hold_q.copy() if s.motion is None else s.motion.value(t)
