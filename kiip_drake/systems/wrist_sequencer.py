"""WristSequencer: steps the arm through the KIIP wrist poses and opens a capture window at each."""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from kiip_drake.systems.joint_state import NUM_BODY, STATE_SIZE, split_state

MOVING, CAPTURING, DONE, FAULT, IDLE = range(5)
_PHASE_NAMES = {MOVING: "moving", CAPTURING: "capturing", DONE: "done", FAULT: "fault",
                IDLE: "idle"}


@dc.dataclass(frozen=True)
class _SequencerState:
    pose_index: int = 0
    phase: int = MOVING
    phase_start_s: float = 0.0
    settled_since_s: float | None = None
    views_at_capture_start: int = 0
    fault: str = ""
    scan_id: int = 0

    def __deepcopy__(self, memo):
        # Frozen, and every field is immutable: the object is its own deep copy. (Drake copies
        # abstract state around every update event, ~3700 times a scan; the generic deepcopy
        # of a dataclass took 0.1 s of a 1.8 s scan.)
        return self


class WristSequencer(LeafSystem):
    """Commands each wrist pose in turn, waits until the arm has settled there, opens a capture
    window until the depth filter reports a completed view, and then moves on.

    .. pydrake_system::

        name: WristSequencer
        input_ports:
        - state_measured
        - views_completed
        - scan_command (triggered only)
        output_ports:
        - body_position_commanded
        - capture_enabled
        - pose_index
        - done
        - fault
        - scan_id

    ``body_targets`` is a (num_poses, 7) array of BODY_JOINTS positions (m / rad), one row per
    pose (see ``KiipProtocol.body_targets``). The arm counts as settled once every body joint is
    within ``settle_position_tol_rad`` of its target and slower than
    ``settle_velocity_tol_rad_s``, continuously for ``settle_time_s``. ``capture_enabled`` (0/1)
    is 1 from then until ``views_completed`` (from DepthMedianFilter) has grown by one.

    A pose that is not settled, or whose view is not completed, within ``pose_timeout_s`` ends
    the sequence in the fault phase: ``fault`` then names the pose, the joint with the largest
    error and that error, and ``done`` stays 0. ``done`` is 1 once every pose has its view.
    All state lives in one abstract state updated by a periodic unrestricted update every
    ``update_period_s``; the outputs depend on state only (no direct feedthrough).

    With ``triggered=True`` (the task Diagram, where the planner hands the arm over for each
    scan) the sequencer starts idle and runs one scan each time ``scan_command`` takes a new
    positive value (the scan's id): it restarts at pose 0 and ``scan_id`` reports the id; a
    ``scan_command`` of 0 stops it (idle: no capture windows). Without it, the one scan runs
    from t = 0 and ``scan_id`` is 1.
    """

    def __init__(self, body_targets, *, settle_position_tol_rad=0.005,
                 settle_velocity_tol_rad_s=0.01, settle_time_s=0.1, pose_timeout_s=10.0,
                 update_period_s=0.01, joint_names=None, triggered=False):
        super().__init__()
        self._triggered = bool(triggered)
        targets = np.asarray(body_targets, float)
        if targets.ndim != 2 or targets.shape[1] != NUM_BODY or len(targets) == 0:
            raise ValueError(f"body_targets has shape {targets.shape}, expected "
                             f"(num_poses >= 1, {NUM_BODY})")
        if not np.all(np.isfinite(targets)):
            raise ValueError("body_targets contains non-finite values")
        self._targets = targets
        self._pos_tol = settle_position_tol_rad
        self._vel_tol = settle_velocity_tol_rad_s
        self._settle_time = settle_time_s
        self._timeout = pose_timeout_s
        self._joint_names = joint_names or [f"joint {i}" for i in range(NUM_BODY)]

        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.views_input = self.DeclareVectorInputPort("views_completed", 1)
        if self._triggered:
            self.scan_command_input = self.DeclareVectorInputPort("scan_command", 1)
        initial = _SequencerState(phase=IDLE) if self._triggered else _SequencerState(scan_id=1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.command_output = self.DeclareVectorOutputPort(
            "body_position_commanded", NUM_BODY, self._calc_command, prerequisites_of_calc=ticket)
        self.capture_output = self.DeclareVectorOutputPort(
            "capture_enabled", 1, self._calc_capture, prerequisites_of_calc=ticket)
        self.pose_index_output = self.DeclareVectorOutputPort(
            "pose_index", 1, self._calc_pose_index, prerequisites_of_calc=ticket)
        self.done_output = self.DeclareVectorOutputPort(
            "done", 1, self._calc_done, prerequisites_of_calc=ticket)
        self.fault_output = self.DeclareAbstractOutputPort(
            "fault", lambda: AbstractValue.Make(""), self._calc_fault,
            prerequisites_of_calc=ticket)
        self.scan_id_output = self.DeclareVectorOutputPort(
            "scan_id", 1, lambda c, o: o.SetAtIndex(0, self._get(c).scan_id),
            prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period_s, 0.0, self._update)

    @property
    def num_poses(self) -> int:
        return len(self._targets)

    def _get(self, context) -> _SequencerState:
        return context.get_abstract_state(self._state_index).get_value()

    def phase_name(self, context) -> str:
        return _PHASE_NAMES[self._get(context).phase]

    def _update(self, context, state):
        s = self._get(context)
        t = context.get_time()
        if self._triggered:
            command = int(round(self.scan_command_input.Eval(context)[0]))
            if command <= 0 and s.phase != IDLE:
                new = dc.replace(s, phase=IDLE, phase_start_s=t)
                state.get_mutable_abstract_state(self._state_index).set_value(new)
                return
            if command > 0 and command != s.scan_id:
                state.get_mutable_abstract_state(self._state_index).set_value(
                    _SequencerState(phase=MOVING, phase_start_s=t, scan_id=command))
                return
        if s.phase in (DONE, FAULT, IDLE):
            return
        views = int(self.views_input.Eval(context)[0])
        q, v, _ = split_state(self.state_input.Eval(context))
        target = self._targets[s.pose_index]
        new = s
        if s.phase == MOVING:
            err = np.abs(q[:NUM_BODY] - target)
            settled = bool(np.all(err < self._pos_tol)
                           and np.all(np.abs(v[:NUM_BODY]) < self._vel_tol))
            if not settled:
                new = dc.replace(s, settled_since_s=None)
                if t - s.phase_start_s > self._timeout:
                    j = int(np.argmax(err))
                    new = dc.replace(s, phase=FAULT, fault=(
                        f"arm did not settle at wrist pose {s.pose_index} within "
                        f"{self._timeout} s: {self._joint_names[j]} is {err[j]:.4f} from its "
                        f"target {target[j]:.4f} (tolerance {self._pos_tol}), speed "
                        f"{np.max(np.abs(v[:NUM_BODY])):.4f}"))
            elif s.settled_since_s is None:
                new = dc.replace(s, settled_since_s=t)
            elif t - s.settled_since_s >= self._settle_time - 1e-9:
                new = dc.replace(s, phase=CAPTURING, phase_start_s=t,
                                 views_at_capture_start=views)
        elif s.phase == CAPTURING:
            if views > s.views_at_capture_start:
                nxt = s.pose_index + 1
                if nxt == self.num_poses:
                    new = dc.replace(s, phase=DONE, phase_start_s=t)
                else:
                    new = _SequencerState(pose_index=nxt, phase=MOVING, phase_start_s=t,
                                          scan_id=s.scan_id)
            elif t - s.phase_start_s > self._timeout:
                new = dc.replace(s, phase=FAULT, fault=(
                    f"no depth view was completed at wrist pose {s.pose_index} within "
                    f"{self._timeout} s of opening the capture window (dropped or "
                    f"rejected frames?)"))
        if new is not s:
            state.get_mutable_abstract_state(self._state_index).set_value(new)

    def _calc_command(self, context, output):
        output.SetFromVector(self._targets[self._get(context).pose_index])

    def _calc_capture(self, context, output):
        output.SetAtIndex(0, 1.0 if self._get(context).phase == CAPTURING else 0.0)

    def _calc_pose_index(self, context, output):
        output.SetAtIndex(0, self._get(context).pose_index)

    def _calc_done(self, context, output):
        output.SetAtIndex(0, 1.0 if self._get(context).phase == DONE else 0.0)

    def _calc_fault(self, context, output):
        output.set_value(self._get(context).fault)
