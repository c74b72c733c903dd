"""DepthWindowToPointCloud: the camera-frame points of an image window's depth pixels."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F


class DepthWindowToPointCloud(LeafSystem):
    """Deprojects the depth pixels of an image window into camera-frame points.

    .. pydrake_system::

        name: DepthWindowToPointCloud
        input_ports:
        - depth_window_32f
        - roi_px
        output_ports:
        - point_cloud

    ``depth_window_32f`` is the part [u0, u1) x [v0, v1) of a ``camera_info``-sized depth image
    (metres; DepthMedianFilter's ``depth_window_32f``) and ``roi_px`` = [u0, v0, u1, v1) says
    where it lies in the full image. ``point_cloud`` (XYZs, in the camera's optical frame C) has
    one point per pixel with a depth, in row-major order; pixels without one (NaN, 0 = too close,
    +inf = too far) give none, so the cloud holds only finite points. A window whose size differs
    from its ``roi_px`` raises ValueError naming both, as does a window outside the image.

    Why not Drake's DepthImageToPointCloud: it takes its CameraInfo once, at construction, and
    converts the whole 640x480 frame (~2 ms per view, most of it on pixels that cannot reach the
    crop), while the window moves and changes size with every wrist pose, so shifting the
    intrinsics to the window would mean a new Drake system per view. A vectorised deprojection of
    the window is two multiplies per coordinate with the per-column (u - cx) and per-row (v - cy)
    tables computed once here. It does Drake's arithmetic in Drake's order (z (u - cx) / fx in
    double, rounded to float), so the points are bit-identical to Drake's at the same pixels
    (tests/test_systems.py checks it), and so are the grids built from them.
    """

    def __init__(self, camera_info):
        super().__init__()
        self._w, self._h = camera_info.width(), camera_info.height()
        self._u_minus_cx = np.arange(self._w, dtype=np.float64) - camera_info.center_x()
        self._v_minus_cy = np.arange(self._h, dtype=np.float64) - camera_info.center_y()
        self._fx_inv = 1.0 / camera_info.focal_x()
        self._fy_inv = 1.0 / camera_info.focal_y()
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_window_32f", AbstractValue.Make(ImageDepth32F()))
        self.roi_input = self.DeclareVectorInputPort("roi_px", 4)
        self.cloud_output = self.DeclareAbstractOutputPort(
            "point_cloud", lambda: AbstractValue.Make(PointCloud(0, Fields(BaseField.kXYZs))),
            self._calc_cloud)

    def point_cloud_output_port(self):
        """The ``point_cloud`` output (named as Drake's DepthImageToPointCloud's accessor)."""
        return self.cloud_output

    def deproject(self, depth_window: np.ndarray, roi_px) -> np.ndarray:
        """(3, N) float32 camera-frame points of the pixels of ``depth_window`` (v1 - v0,
        u1 - u0) that have a depth, for its place ``roi_px`` = (u0, v0, u1, v1) in the image.
        Public so that benchmarks and tools can run it outside a Diagram."""
        depth = np.asarray(depth_window, np.float32)
        u0, v0, u1, v1 = (int(x) for x in roi_px)
        if not (0 <= u0 <= u1 <= self._w and 0 <= v0 <= v1 <= self._h):
            raise ValueError(f"roi_px {list(roi_px)} is not a window [u0, v0, u1, v1) of the "
                             f"{self._w}x{self._h} image")
        if depth.shape != (v1 - v0, u1 - u0):
            raise ValueError(f"depth_window_32f is {depth.shape[1]}x{depth.shape[0]}, but "
                             f"roi_px {list(roi_px)} is {u1 - u0}x{v1 - v0}")
        # As Drake: 0 (too close) and +inf (too far) are no return, NaN is no depth.
        has_depth = np.isfinite(depth)
        has_depth &= depth != 0
        z = depth[has_depth]
        xyz = np.empty((3, len(z)), np.float32)
        # The whole window, then its pixels with depth: cheaper than gathering per pixel.
        z64 = depth.astype(np.float64)
        xyz[0] = (z64 * self._u_minus_cx[u0:u1])[has_depth] * self._fx_inv
        xyz[1] = (z64 * self._v_minus_cy[v0:v1, None])[has_depth] * self._fy_inv
        xyz[2] = z
        return xyz

    def _calc_cloud(self, context, output):
        image = self.depth_input.Eval(context)
        xyz = self.deproject(image.data[:, :, 0], self.roi_input.Eval(context))
        cloud = PointCloud(xyz.shape[1], Fields(BaseField.kXYZs))
        if xyz.shape[1]:
            cloud.mutable_xyzs()[:] = xyz
        output.set_value(cloud)
