"""CropWindow: the image window in which the gripper's crop box can appear."""

import itertools

import numpy as np
from pydrake.systems.framework import LeafSystem

from kiip_drake.robot import CAMERA_FRAME, GRIPPER_FRAME
from kiip_drake.systems.joint_state import STATE_SIZE, split_state


class CropWindow(LeafSystem):
    """Projects the eight corners of the crop box (in G) into the head camera at the measured
    joint state and outputs their bounding window ``roi_px`` = [u0, v0, u1, v1) in pixels,
    grown by ``margin_px`` and clipped to the image.

    .. pydrake_system::

        name: CropWindow
        input_ports:
        - state_measured
        output_ports:
        - roi_px

    Only pixels inside this window can produce points inside the crop, so DepthMedianFilter
    takes the median there alone: for the 10 cm cube at ~0.6 m that is 5-7% of a 640x480
    frame, which is what makes a pose's processing fit in a few milliseconds (a full-frame
    median of 10 frames costs ~33 ms in numpy; see benchmarks/results/pipeline.txt). If any corner is behind the camera (or closer than 1 cm),
    the whole image is returned. The margin absorbs the joint motion allowed during capture.
    """

    def __init__(self, kinematics, camera_info, *, crop_min_G, crop_max_G, margin_px=6):
        super().__init__()
        self._kin = kinematics
        self._info = camera_info
        lo, hi = np.asarray(crop_min_G, float), np.asarray(crop_max_G, float)
        self._corners_G = np.array(list(itertools.product(*zip(lo, hi))))
        self._margin = float(margin_px)
        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.roi_output = self.DeclareVectorOutputPort("roi_px", 4, self._calc_roi)

    def window(self, q_measured) -> np.ndarray:
        """[u0, v0, u1, v1] for measured joint positions ``q_measured`` (8,)."""
        w, h = self._info.width(), self._info.height()
        self._kin.set_measured(q_measured)
        X_CG = self._kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME)
        p_C = self._corners_G @ X_CG.rotation().matrix().T + X_CG.translation()
        if np.any(p_C[:, 2] < 0.01):
            return np.array([0.0, 0.0, w, h])
        u = self._info.focal_x() * p_C[:, 0] / p_C[:, 2] + self._info.center_x()
        v = self._info.focal_y() * p_C[:, 1] / p_C[:, 2] + self._info.center_y()
        roi = np.array([np.floor(u.min() - self._margin), np.floor(v.min() - self._margin),
                        np.ceil(u.max() + self._margin) + 1, np.ceil(v.max() + self._margin) + 1])
        return np.clip(roi, 0, [w, h, w, h])

    def _calc_roi(self, context, output):
        q, _, _ = split_state(self.state_input.Eval(context))
        output.SetFromVector(self.window(q))
