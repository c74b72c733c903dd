"""GripperFrameCropper: camera-frame cloud -> gripper-frame cloud of the held object only."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

from kiip_drake.robot import CAMERA_FRAME, GRIPPER_FRAME
from kiip_drake.systems.joint_state import HAND, NUM_MEASURED


class GripperFrameCropper(LeafSystem):
    """Moves each point of ``point_cloud_C`` into the gripper frame G by forward kinematics at
    the measured ``joint_positions``, keeps the points inside the crop box, and removes the
    points that lie on the gripper itself.

    .. pydrake_system::

        name: GripperFrameCropper
        input_ports:
        - point_cloud_C
        - joint_positions
        output_ports:
        - point_cloud_G

    ``kinematics`` is a ``robot.HsrKinematics`` (its own MultibodyPlant from models/hsr.urdf,
    never the simulation's plant), so the same code runs on the simulated and the real robot.
    The crop is the axis-aligned box [crop_min_G, crop_max_G] (m, in G; the paper's 10 cm cube
    extending from the palm). A point is on the gripper when it lies inside one of the gripper's
    collision boxes (palm and fingers, posed at the measured hand_motor_joint angle) grown by
    ``gripper_margin_m``. Non-finite input points (pixels without depth) are ignored. An empty
    result is a valid output (an empty PointCloud); the accumulator reports it.
    """

    def __init__(self, kinematics, *, crop_min_G, crop_max_G, gripper_margin_m=0.004):
        super().__init__()
        self._kin = kinematics
        self._lo = np.asarray(crop_min_G, float)
        self._hi = np.asarray(crop_max_G, float)
        if self._lo.shape != (3,) or self._hi.shape != (3,) or np.any(self._hi <= self._lo):
            raise ValueError(f"crop box [{self._lo}, {self._hi}] must be two 3-vectors with "
                             "min < max")
        self._margin = float(gripper_margin_m)
        self._boxes = None          # (hand angle, _box_test()) of the last hand angle
        self.cloud_input = self.DeclareAbstractInputPort(
            "point_cloud_C", AbstractValue.Make(PointCloud()))
        self.joint_positions_input = self.DeclareVectorInputPort("joint_positions", NUM_MEASURED)
        self.cloud_output = self.DeclareAbstractOutputPort(
            "point_cloud_G", lambda: AbstractValue.Make(PointCloud()), self._calc_cloud)

    def crop_points(self, xyz_C: np.ndarray, q_measured: np.ndarray) -> np.ndarray:
        """(3, N) camera-frame points -> (M, 3) gripper-frame points in the crop, off the
        gripper. Public so that benchmarks and tools can run the same maths outside a Diagram.

        The points stay (3, N), one row per coordinate, throughout: numpy's loops over a
        length-3 last axis (an (N, 3) layout) cost several times the arithmetic itself."""
        xyz_C = np.asarray(xyz_C)
        finite = np.isfinite(xyz_C[2])
        p_C = (xyz_C if finite.all() else xyz_C[:, finite]).astype(np.float64)
        self._kin.set_measured(q_measured)
        X_GC = self._kin.X_AB(GRIPPER_FRAME, CAMERA_FRAME)
        p_G = X_GC.rotation().matrix() @ p_C + X_GC.translation()[:, None]
        keep = (p_G[0] >= self._lo[0]) & (p_G[0] < self._hi[0])
        for i in (1, 2):
            keep &= (p_G[i] >= self._lo[i]) & (p_G[i] < self._hi[i])
        # np.compress, not p_G[:, keep]: numpy's boolean indexing of a 2-D array is ~4x slower.
        p_G = np.compress(keep, p_G, axis=1)
        if p_G.shape[1]:
            p_G = np.compress(~self._on_gripper(p_G), p_G, axis=1)
        return p_G.T

    def _box_test(self):
        """The gripper boxes' test at the last ``set_measured``: (axes (3B, 3): each box's axes
        r_a as rows, centres (3B,): r_a . t, half (3B,): half extents grown by the margin).
        In G the boxes move with the hand joint only, so this is computed once per hand angle
        (a scan holds one): the FK and the box matrices cost ~0.1 ms a pose, a third of the
        whole gripper test."""
        hand = float(self._kin.q_measured[HAND])
        if self._boxes is not None and self._boxes[0] == hand:
            return self._boxes[1]
        boxes = self._kin.gripper_boxes_G()
        X_GB = np.array([X.GetAsMatrix4() for X, _ in boxes])
        R_BG = X_GB[:, :3, :3].transpose(0, 2, 1)
        axes = R_BG.reshape(-1, 3)                                   # (3 boxes, 3): r_a rows
        centres = np.matmul(R_BG, X_GB[:, :3, 3:]).reshape(-1)       # r_a . t
        half = np.concatenate([h + self._margin for _, h in boxes])
        self._boxes = (hand, (axes, centres, half))
        return self._boxes[1]

    def _on_gripper(self, p_G: np.ndarray) -> np.ndarray:
        """Mask of the points (3, N) in G inside a gripper box grown by the margin (closed).

        Point p is in box B (axes r_a, the columns of R_GB; centre t; half extents h) when
        |r_a . p - r_a . t| <= h_a on its three axes. All boxes' axes are projected in one
        matrix product, (3 boxes, 3) @ (3, N): transforming the points box by box makes large
        temporaries per box, whose allocation costs more than the arithmetic. (The same test as
        |R_GB^T (p - t)| <= h up to rounding, i.e. for points within ~1e-16 m of a box face.)
        No bounding-box prefilter: 89% of a held object's cropped points lie inside the boxes'
        common bounding box (between the fingers), and the prefilter cost more than it saved."""
        axes, centres, half = self._box_test()
        excess = axes @ p_G
        excess -= centres[:, None]
        np.abs(excess, out=excess)
        excess -= half[:, None]
        excess = excess.reshape(len(half) // 3, 3, -1)
        worst = np.maximum(np.maximum(excess[:, 0], excess[:, 1]), excess[:, 2])
        return np.any(worst <= 0.0, axis=0)

    def _calc_cloud(self, context, output):
        cloud_C = self.cloud_input.Eval(context)
        q = self.joint_positions_input.Eval(context)
        p_G = self.crop_points(cloud_C.xyzs(), q)
        cloud = PointCloud(len(p_G), Fields(BaseField.kXYZs))
        if len(p_G):
            cloud.mutable_xyzs()[:] = p_G.T
        output.set_value(cloud)

