"""TruthObserver: the simulator's ground truth recorded beside the robot's actions, for the
episode report and the tests (simulation only; it reads the station's ``truth.*`` ports and
the planner's status, and feeds nothing back).

It records, from the planner's ``status``: the object each grasp attempt was aimed at (the
true object origin nearest the grasp's pad centre when the attempt starts), the object in the
hand when the attempt's outcome is known (the one squeezed by both fingers) and as the fingers
open over a bin, the object positions and orientations at every look from home (to name what
the robot saw vanish), the object held in each scan, the object each push moved and where it
went; and, every period, physics checks: no object under the floor or sunk into the table top
(tunnelling), no wild speeds.
"""

from __future__ import annotations

import copy
import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from kiip_drake.task.report import nearest_truth


@dc.dataclass
class TruthRecords:
    attempt_target: dict = dc.field(default_factory=dict)
    attempt_held: dict = dc.field(default_factory=dict)
    look_positions: dict = dc.field(default_factory=dict)
    scan_held: dict = dc.field(default_factory=dict)
    # Per push: the object nearest the pushed object's x, y as it starts, and every object's
    # position as it starts and once the fingers are lifted away.
    push_target: dict = dc.field(default_factory=dict)
    push_before: dict = dc.field(default_factory=dict)
    push_after: dict = dc.field(default_factory=dict)
    stability: dict = dc.field(default_factory=lambda: dict(
        min_bottom_above_floor_m=np.inf, min_bottom_above_table_m=np.inf,
        max_object_speed_m_s=0.0))
    # The objects' orientations (N, 3, 3) at every look from home, beside look_positions.
    look_rotations: dict = dc.field(default_factory=dict)
    # Per attempt: the object in the hand as the fingers open over a bin (-1: none squeezed).
    release_held: dict = dc.field(default_factory=dict)
    # Per scan (its index, as scan_held): the attempt it scanned for.
    scan_attempt: dict = dc.field(default_factory=dict)

    def __deepcopy__(self, memo):
        # Every field is a dict whose values are replaced, never changed in place: a copy of
        # each dict is enough (and a new field is copied without being listed here).
        return TruthRecords(**{f.name: dict(getattr(self, f.name)) for f in dc.fields(self)})

    def placed_object(self, attempt: int) -> int:
        """The object an attempt's item is joined to: the one in the hand when it opened over
        a bin, else the one held when the attempt's outcome was known. Two objects lifted
        together, the squeezed one slipping out on the way to the scan and the other held on
        (pile seed 1 at ad61ff6: an ell lifted with a bridge, the bridge scanned and binned as
        a bridge), are joined to what was binned, not to what was first held."""
        i = self.release_held.get(attempt, -1)
        return i if i >= 0 else self.attempt_held.get(attempt, -1)

    def scanned_object(self, attempt: int) -> int:
        """The object in the hand as the attempt's last scan began (-1: none squeezed, or no
        scan): what its grid shows, for the grid's true label."""
        scans = [k for k, a in self.scan_attempt.items() if a == attempt]
        return self.scan_held.get(max(scans), -1) if scans else -1


class TruthObserver(LeafSystem):
    """See the module docstring.

    .. pydrake_system::

        name: TruthObserver
        input_ports:
        - task_status
        - held_object
        - body_poses
        - body_spatial_velocities
    """

    def __init__(self, *, status_model, body_poses_model, body_velocities_model,
                 object_body_indices, lowest_z_of, pile, period_s: float = 1.0 / 30.0):
        """``lowest_z_of(i, R_WO)``: the height of object i's lowest point below its origin
        (pile.scene.lowest_z_O of its model)."""
        super().__init__()
        self._bodies = [int(b) for b in object_body_indices]
        self._lowest = lowest_z_of
        self._pile = pile
        # Objects the simulation has taken out of play for a while (task.episode.PileParking):
        # their physics is not checked meanwhile.
        self.parked: set = set()
        self.status_input = self.DeclareAbstractInputPort("task_status",
                                                          AbstractValue.Make(status_model))
        self.held_input = self.DeclareVectorInputPort("held_object", 1)
        self.poses_input = self.DeclareAbstractInputPort("body_poses", body_poses_model)
        self.velocities_input = self.DeclareAbstractInputPort("body_spatial_velocities",
                                                              body_velocities_model)
        self._s = self.DeclareAbstractState(AbstractValue.Make(TruthRecords()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.5 * period_s, self._update)

    def records(self, context) -> TruthRecords:
        return context.get_abstract_state(self._s).get_value()

    def positions(self, context) -> np.ndarray:
        poses = self.poses_input.Eval(context)
        return np.array([poses[b].translation() for b in self._bodies]).reshape(-1, 3)

    def rotations(self, context) -> np.ndarray:
        poses = self.poses_input.Eval(context)
        return np.array([poses[b].rotation().matrix() for b in self._bodies]).reshape(-1, 3, 3)

    def _update(self, context, state):
        r = copy.deepcopy(self.records(context))
        status = self.status_input.Eval(context)
        held = int(round(self.held_input.Eval(context)[0]))
        p = self.positions(context)
        for k, p_grasp in status.attempts:
            if k not in r.attempt_target:
                r.attempt_target[k] = nearest_truth(p, p_grasp)
        for k, _ in status.attempts[:status.attempts_checked]:
            if k not in r.attempt_held:
                r.attempt_held[k] = held
        if status.released and status.released[0] not in r.release_held:
            r.release_held[status.released[0]] = held
        if status.home_looks and status.home_looks not in r.look_positions:
            r.look_positions[status.home_looks] = p
            r.look_rotations[status.home_looks] = self.rotations(context)
        for k, xy in status.pushes:
            if k not in r.push_target:
                r.push_target[k] = nearest_truth(p[:, :2], xy)
                r.push_before[k] = p
        for k, _ in status.pushes[:status.pushes_done]:
            if k not in r.push_after:
                r.push_after[k] = p
        if status.scanning and status.scan_index not in r.scan_held:
            r.scan_held[status.scan_index] = held
            r.scan_attempt[status.scan_index] = status.attempts[-1][0] if status.attempts else -1
        self._check_physics(context, r.stability)
        state.get_mutable_abstract_state(self._s).set_value(r)

    def _check_physics(self, context, st):
        poses = self.poses_input.Eval(context)
        vels = self.velocities_input.Eval(context)
        c, s = np.asarray(self._pile.table_center_m), np.asarray(self._pile.table_size_m)
        top = self._pile.table_height_m
        for i, b in enumerate(self._bodies):
            if i in self.parked:
                continue
            X = poses[b]
            speed = float(np.linalg.norm(vels[b].translational()))
            st["max_object_speed_m_s"] = max(st["max_object_speed_m_s"], speed)
            bottom = X.translation()[2] + self._lowest(i, X.rotation())
            st["min_bottom_above_floor_m"] = min(st["min_bottom_above_floor_m"], bottom)
            xy = X.translation()[:2]
            # Sinking into the table is checked at rest (not in the instant of an impact).
            if (speed < 0.05 and np.all(np.abs(xy - c) < s / 2 - 0.03)
                    and bottom > top - 0.05):
                st["min_bottom_above_table_m"] = min(st["min_bottom_above_table_m"],
                                                     bottom - top)
