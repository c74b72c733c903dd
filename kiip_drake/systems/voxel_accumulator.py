"""VoxelAccumulator: sums the gripper-frame views into the KIIP count grid."""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud
from pydrake.systems.framework import LeafSystem

from kiip_drake.systems.joint_state import NUM_MEASURED


def voxel_counts(p_G: np.ndarray, grid_origin_G, voxel_size_m: float, grid_size: int):
    """Counts of points (N, 3) per voxel of a grid_size^3 grid whose voxel (0, 0, 0) has its
    corner at ``grid_origin_G``; points outside the grid are dropped. Returns int32 (n, n, n),
    indexed [i, j, k] along x, y, z. Works one coordinate at a time (a column of the (N, 3)
    points; contiguous when they are the transpose of a (3, N) array, as the cropper returns)."""
    n = grid_size
    p = np.asarray(p_G, float).reshape(-1, 3)
    origin = np.asarray(grid_origin_G, float)
    idx = [np.floor((p[:, axis] - origin[axis]) / voxel_size_m) for axis in range(3)]
    inside = (idx[0] >= 0) & (idx[0] < n)
    for x in idx[1:]:
        inside &= (x >= 0) & (x < n)
    i, j, k = (x[inside].astype(np.int64) for x in idx)
    flat = (i * n + j) * n + k
    return np.bincount(flat, minlength=n ** 3).astype(np.int32).reshape(n, n, n)


@dc.dataclass
class ViewRecord:
    stamp_s: float
    q: np.ndarray
    num_points: int


@dc.dataclass
class _GridState:
    counts: np.ndarray
    last_trigger: int = 0
    views: list = dc.field(default_factory=list)
    scan_id: int = 0

    def __deepcopy__(self, memo):
        # ``counts`` is never modified in place (updates add into a copy), so Drake's copy of
        # the state on every event need not copy it.
        return _GridState(self.counts, self.last_trigger, list(self.views), self.scan_id)


class VoxelAccumulator(LeafSystem):
    """Adds each completed view's gripper-frame points to a count grid; ``occupancy`` is 1 where
    a voxel holds at least ``min_points`` points (the paper's threshold of 4).

    .. pydrake_system::

        name: VoxelAccumulator
        input_ports:
        - point_cloud_G
        - views_completed
        - joint_positions
        - view_stamp
        - scan_id (optional)
        output_ports:
        - counts
        - occupancy
        - views_integrated
        - empty_views
        - view_log

    Every ``period_s`` the accumulator compares ``views_completed`` (from DepthMedianFilter)
    with the last value it saw: when it has grown, the current ``point_cloud_G`` is added and a
    ViewRecord (stamp, joint positions, point count) is appended to ``view_log``; when it has
    gone down (a new scan started) the grid is reset first; so it is when ``scan_id`` (optional:
    the WristSequencer's) changes, the next view then starting the new scan's grid. A view with fewer than
    ``min_view_points`` points is still integrated and counted in ``empty_views`` (the object
    is missing from the crop: dropped, never grasped, or out of sight). ``counts`` is int32 and ``occupancy`` uint8, both
    (grid_size,)*3 indexed [i, j, k] along x_G, y_G, z_G with voxel (0, 0, 0) at
    ``grid_origin_G``.
    """

    def __init__(self, *, grid_origin_G, voxel_size_m, grid_size=30, min_points=4,
                 period_s=1.0 / 30.0, min_view_points=1):
        super().__init__()
        self._min_view_points = int(min_view_points)
        self._origin = np.asarray(grid_origin_G, float)
        self._voxel = float(voxel_size_m)
        self._n = int(grid_size)
        self._min_points = int(min_points)
        self.cloud_input = self.DeclareAbstractInputPort(
            "point_cloud_G", AbstractValue.Make(PointCloud()))
        self.views_input = self.DeclareVectorInputPort("views_completed", 1)
        self.joint_positions_input = self.DeclareVectorInputPort("joint_positions", NUM_MEASURED)
        self.view_stamp_input = self.DeclareVectorInputPort("view_stamp", 1)
        self.scan_id_input = self.DeclareVectorInputPort("scan_id", 1)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(self._empty()))
        ticket = {self.abstract_state_ticket(self._state_index)}
        zeros = np.zeros((self._n,) * 3)
        self.counts_output = self.DeclareAbstractOutputPort(
            "counts", lambda: AbstractValue.Make(zeros.astype(np.int32)),
            lambda c, o: o.set_value(self._get(c).counts.copy()), prerequisites_of_calc=ticket)
        self.occupancy_output = self.DeclareAbstractOutputPort(
            "occupancy", lambda: AbstractValue.Make(zeros.astype(np.uint8)),
            lambda c, o: o.set_value(self.occupancy(self._get(c).counts)),
            prerequisites_of_calc=ticket)
        self.views_integrated_output = self.DeclareVectorOutputPort(
            "views_integrated", 1, lambda c, o: o.SetAtIndex(0, len(self._get(c).views)),
            prerequisites_of_calc=ticket)
        self.empty_views_output = self.DeclareVectorOutputPort(
            "empty_views", 1,
            lambda c, o: o.SetAtIndex(0, sum(v.num_points < self._min_view_points
                                             for v in self._get(c).views)),
            prerequisites_of_calc=ticket)
        self.view_log_output = self.DeclareAbstractOutputPort(
            "view_log", lambda: AbstractValue.Make([]),
            lambda c, o: o.set_value(list(self._get(c).views)), prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def _empty(self) -> _GridState:
        return _GridState(np.zeros((self._n,) * 3, np.int32))

    def _get(self, context) -> _GridState:
        return context.get_abstract_state(self._state_index).get_value()

    def occupancy(self, counts: np.ndarray) -> np.ndarray:
        return (counts >= self._min_points).astype(np.uint8)

    def ResetGrid(self, context):
        """Clears the grid and the view log in ``context`` (between scans)."""
        context.get_mutable_abstract_state(self._state_index).set_value(self._empty())

    def _update(self, context, state):
        old = self._get(context)
        trigger = int(self.views_input.Eval(context)[0])
        if self.scan_id_input.HasValue(context):
            scan_id = int(round(self.scan_id_input.Eval(context)[0]))
            if scan_id != old.scan_id:
                fresh = self._empty()
                fresh.last_trigger, fresh.scan_id = trigger, scan_id
                state.get_mutable_abstract_state(self._state_index).set_value(fresh)
                return
        if trigger == old.last_trigger:
            return
        s = self._empty() if trigger < old.last_trigger else _GridState(
            old.counts.copy(), old.last_trigger, list(old.views), old.scan_id)
        s.scan_id = old.scan_id
        if trigger > s.last_trigger:
            p_G = self.cloud_input.Eval(context).xyzs().T
            s.counts += voxel_counts(p_G, self._origin, self._voxel, self._n)
            s.views.append(ViewRecord(float(self.view_stamp_input.Eval(context)[0]),
                                      np.array(self.joint_positions_input.Eval(context)),
                                      int(len(p_G))))
        s.last_trigger = trigger
        state.get_mutable_abstract_state(self._state_index).set_value(s)
