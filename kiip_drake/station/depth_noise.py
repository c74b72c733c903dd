"""Depth-image noise model for the simulated HSR head camera (ASUS Xtion PRO LIVE).

The Xtion is a structured-light (Kinect-v1-like) sensor. Drake's RgbdSensor
renders an ideal depth image; :class:`DepthNoise` turns it into something that
looks like what the real sensor delivers, so the perception pipeline (median of
10 frames, back-projection, 3.33 mm voxelization) is exercised against realistic
data:

* axial noise with sigma_z(z) = a + b (z - z0)^2 (Nguyen, Izadi, Lovell 2012,
  "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking"),
* lateral noise (Nguyen's lateral sigma, in pixels), applied as re-sampling of a
  neighbouring pixel's depth,
* disparity quantization (d = fx b / z rounded to a fraction of a pixel),
* dropouts next to depth discontinuities and on surfaces seen at grazing angles,
* sparse speckles (random pixels replaced by 0 or by a random in-range depth).

Everything is float32 and vectorised over the finite pixels only (neighbour
look-ups go through a NaN-padded copy of the image), with the temporaries kept
in a reusable workspace: a 640x480 frame with 30 % finite pixels costs ~4 ms.
"""

# No `from __future__ import annotations`: Drake's yaml_load_typed needs real field types.

import dataclasses
import math
import numbers
import statistics
import threading
from dataclasses import dataclass, fields

import numpy as np

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

__all__ = ["DepthNoiseConfig", "DepthNoise", "AddDepthNoise"]


@dataclass
class DepthNoiseConfig:
    """Parameters of :class:`DepthNoise`. Units are carried in field names.

    Defaults model an ASUS Xtion PRO LIVE (fx = 554.4 px, 7.5 cm baseline,
    30 Hz, 0.5..9.2 m). ``min_depth_m``/``max_depth_m`` must match the
    DepthRange of the RgbdSensor that feeds the system (CameraInfo carries no
    depth range, so it lives here).
    """

    enabled: bool = True
    seed: int = 0
    # Axial noise sigma_z(z) = axial_a_m + axial_b_per_m * (z - axial_z0_m)^2.
    axial_a_m: float = 0.0012
    axial_b_per_m: float = 0.0019
    axial_z0_m: float = 0.4
    # Lateral noise: each pixel takes the depth of the pixel at a Gaussian
    # offset (sigma in px, per axis, rounded to integers).
    lateral_sigma_px: float = 0.8
    # Disparity quantization: d = fx * baseline_m / z rounded to this step.
    disparity_quantization_px: float = 0.125
    baseline_m: float = 0.075
    # Pixels next to a depth jump larger than edge_jump_m drop out (become 0)
    # with probability edge_dropout_prob.
    edge_jump_m: float = 0.02
    edge_dropout_prob: float = 0.5
    # Pixels whose surface normal is more than this far from the viewing ray
    # drop out.
    grazing_angle_deg: float = 75.0
    # Probability that a valid pixel is replaced by 0 or by a uniformly random
    # depth in [min_depth_m, max_depth_m] (50/50).
    speckle_prob: float = 0.0005
    # The noise is re-drawn once per frame: frame index k = round(t / period).
    frame_period_s: float = 1.0 / 30.0
    # Depth range of the sensor (Drake DepthRange); values outside it are
    # reported like Drake does: < min -> 0, > max -> +inf.
    min_depth_m: float = 0.5
    max_depth_m: float = 9.2

    def axial_sigma_m(self, z_m):
        """sigma_z(z) in metres for depth(s) z_m in metres."""
        return self.axial_a_m + self.axial_b_per_m * (z_m - self.axial_z0_m) ** 2

    def validate(self) -> None:
        """Raises ValueError naming the first offending field and its value."""

        def bad(name: str, why: str) -> ValueError:
            return ValueError(
                f"DepthNoiseConfig.{name} {why} (got {getattr(self, name)!r})"
            )

        if not isinstance(self.enabled, (bool, np.bool_)):
            raise bad("enabled", "must be a bool")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral):
            raise bad("seed", "must be an int")
        if self.seed < 0:
            raise bad("seed", "must be >= 0")
        for f in fields(self):
            if f.name in ("enabled", "seed"):
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise bad(f.name, "must be a real number")
            if not math.isfinite(value):
                raise bad(f.name, "must be finite")
        for name in (
            "axial_a_m",
            "axial_b_per_m",
            "axial_z0_m",
            "lateral_sigma_px",
            "disparity_quantization_px",
        ):
            if getattr(self, name) < 0:
                raise bad(name, "must be >= 0")
        for name in ("baseline_m", "edge_jump_m", "frame_period_s"):
            if getattr(self, name) <= 0:
                raise bad(name, "must be > 0")
        for name in ("edge_dropout_prob", "speckle_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be a probability in [0, 1]")
        if not 0.0 < self.grazing_angle_deg <= 90.0:
            raise bad("grazing_angle_deg", "must be in (0, 90]")
        if self.min_depth_m < 0:
            raise bad("min_depth_m", "must be >= 0")
        if self.max_depth_m <= self.min_depth_m:
            raise bad(
                "max_depth_m", f"must be > min_depth_m = {self.min_depth_m!r}"
            )


class DepthNoise(LeafSystem):
    """Adds structured-light (Kinect / Xtion) noise to a Drake depth image.

    .. pydrake_system::

        name: DepthNoise
        input_ports:
        - depth_image_32f
        - scene_positions (optional)
        output_ports:
        - depth_image_32f

    Both image ports carry ``ImageDepth32F`` (metres) of the size given by the
    CameraInfo passed to the constructor.

    Render once per pose: with ``scene_positions_size`` given, the system has a
    ``scene_positions`` input (the plant positions that pose every rendered
    geometry). While it is connected and its value is bit-for-bit the one of
    the last render, the depth input is not evaluated again (no new render)
    and the frame's independent noise is drawn from the last clean render and
    the geometry the model took from it (valid pixels, edge and grazing
    masks). That is exact, not an approximation: the render is a function of
    those positions, so the output is the same as with a fresh render. In a
    scan the arm stands still while a pose's 10 frames are taken, so the
    scene is rendered once per pose instead of once per frame. Unconnected
    (or without the port) every frame is rendered; a scene that moves during
    capture is rendered again at each new position either way.

    ``scene_tolerance`` > 0 (the dynamic station) relaxes "bit-for-bit" to
    "every position within ``scene_tolerance`` of the last render's" (metres
    or radians, or quaternion components). In a contact simulation nothing
    is ever exactly still: the arm at rest at a scan pose moves by 5-30 um
    between frames as its PD controllers and the grip settle. Below 1e-4 m
    the difference is far under the depth noise (axial sigma 1-3 mm) and the
    disparity quantization; it is an approximation only in that sense.

    Behaviour, per valid (finite, > 0) input pixel p with clean depth z(p):

    1. Dropout masks are computed from the *clean* input geometry:

       * edge: p has a 4-neighbour whose depth differs by more than
         ``edge_jump_m``, or a 4-neighbour that is invalid (0 / NaN / inf,
         i.e. silhouettes against the background count; the image border does
         not). Such pixels become 0 with probability ``edge_dropout_prob``.
       * grazing: the surface normal, from the back-projected depth gradient
         (per axis the one-sided difference of smaller magnitude, so a pixel
         next to a step sees its own surface), makes an angle larger than
         ``grazing_angle_deg`` with the viewing ray. Such pixels become 0.

    2. Lateral noise: p takes the clean depth of pixel p + (dv, du), with
       du, dv ~ round(N(0, lateral_sigma_px^2)) independently (clipped to
       +-ceil(3 sigma)). If that pixel is invalid or outside the image, p
       keeps its own depth (lateral noise never creates or removes returns).
    3. Axial noise: z += sigma_z(z) * N(0, 1) with
       sigma_z(z) = axial_a_m + axial_b_per_m * (z - axial_z0_m)^2.
    4. Disparity quantization: d = fx * baseline_m / z is rounded to a multiple
       of ``disparity_quantization_px`` and z = fx * baseline_m / d (0 disables;
       d rounding to 0 gives +inf).
    5. Speckle: independently with probability ``speckle_prob`` a pixel is
       replaced by 0 or
       (50/50) by a uniform random depth in [min_depth_m, max_depth_m].
    6. Range: results below ``min_depth_m`` become 0 and above ``max_depth_m``
       become +inf, as Drake's RgbdSensor reports too-close / too-far pixels.
       Dropouts (step 1) are applied last.

    Special values: invalid input pixels stay invalid: +inf stays +inf, and
    0, NaN, negative values and -inf become 0. Output pixels are therefore
    always finite in range, 0, or +inf (never NaN).

    Determinism: the system has no state. The output is a pure function of the
    input image, the config and the frame index k = round(t / frame_period_s)
    of the context time t; all randomness is drawn from
    ``np.random.default_rng([seed, k])`` in a fixed order (per valid pixel,
    in row-major order, four 16-bit uniforms from its bit generator: lateral
    dv, lateral du, axial, edge dropout; then the speckle draws). Gaussian
    samples are taken by inverse CDF from a 65536-entry table of normal
    quantiles (|x| <= 4.32 sigma). The same (seed, k, image) always gives the
    same output; different k (or seeds) give independent noise. The internal
    scratch buffers carry no information from one call to the next, except
    the last clean render described above (the port's output does not depend
    on it beyond what the inputs already determine).

    With ``enabled=False`` the output is an exact copy of the input.

    An input image whose size differs from the CameraInfo's width x height
    raises ValueError.
    """

    def __init__(self, config: DepthNoiseConfig, camera_info: CameraInfo, *,
                 scene_positions_size: int | None = None, scene_tolerance: float = 0.0):
        super().__init__()
        config.validate()
        if not (math.isfinite(scene_tolerance) and 0.0 <= scene_tolerance <= 1e-3):
            raise ValueError(f"DepthNoise: scene_tolerance = {scene_tolerance!r} must be in "
                             "[0, 1e-3] (m or rad)")
        self._scene_tolerance = float(scene_tolerance)
        self._config = dataclasses.replace(config)  # private copy
        self._camera_info = camera_info
        self._width = int(camera_info.width())
        self._height = int(camera_info.height())
        self._fx = float(camera_info.focal_x())
        self._fy = float(camera_info.focal_y())
        self._cx = float(camera_info.center_x())
        self._cy = float(camera_info.center_y())
        # Padding of the internal buffers: lateral offsets are clipped to
        # +-ceil(3 sigma) px, and the edge test needs one pixel.
        self._lateral_radius_px = int(math.ceil(3.0 * config.lateral_sigma_px))
        self._pad = max(1, self._lateral_radius_px)
        P, Wp = self._pad, self._width + 2 * self._pad
        # Normalised image coordinates x = (u - cx) / fx, y = (v - cy) / fy,
        # indexed by padded column / row.
        self._x_p = ((np.arange(Wp) - P - self._cx) / self._fx).astype(np.float32)
        self._y_p = (
            (np.arange(self._height + 2 * P) - P - self._cy) / self._fy
        ).astype(np.float32)
        self._cos2_max = np.float32(math.cos(math.radians(config.grazing_angle_deg)) ** 2)
        self._fx_b = np.float32(self._fx * config.baseline_m)
        # uint16 u -> dropout iff u < threshold, i.e. with probability p.
        self._edge_threshold = np.uint32(round(config.edge_dropout_prob * 65536))
        # uint16 u -> lateral offset round(sigma * N(0, 1)), clipped to the
        # radius; the row LUT is pre-multiplied by the padded row stride.
        offsets = np.clip(
            np.rint(config.lateral_sigma_px * _normal_lut().astype(np.float64)),
            -self._lateral_radius_px,
            self._lateral_radius_px,
        ).astype(np.int32)
        self._lateral_col_lut = offsets.astype(np.intp)
        self._lateral_row_lut = offsets.astype(np.intp) * Wp
        # Scratch buffer for the clean depth (NaN = invalid) with a NaN frame
        # of P pixels; its interior is rewritten on every call.
        Hp = self._height + 2 * P
        self._z_p = np.full((Hp, Wp), np.nan, dtype=np.float32)
        self._rows_p = np.arange(Hp)
        self._row_starts = np.arange(Hp + 1) * Wp
        self._lock = threading.Lock()
        # Workspace for the per-valid-pixel temporaries; grown on demand to
        # the largest number of valid pixels seen (see _workspace()).
        self._valid_p = np.empty(Hp * Wp, dtype=bool)
        self._ws_f = self._ws_i = self._ws_b = None
        self._ws_capacity = 0
        # The last clean render and what the noise takes from it (see _calc_depth_image).
        self._last_render = None

        model = AbstractValue.Make(ImageDepth32F(self._width, self._height))
        self.depth_image_input = self.DeclareAbstractInputPort("depth_image_32f", model)
        self.scene_positions_input = None
        if scene_positions_size:
            self.scene_positions_input = self.DeclareVectorInputPort(
                "scene_positions", int(scene_positions_size))
        self.depth_image_output = self.DeclareAbstractOutputPort(
            "depth_image_32f",
            lambda: AbstractValue.Make(ImageDepth32F(self._width, self._height)),
            self._calc_depth_image,
            prerequisites_of_calc={
                self.time_ticket(),
                self.depth_image_input.ticket(),
            } | ({self.scene_positions_input.ticket()} if scene_positions_size else set()),
        )

    @property
    def config(self) -> DepthNoiseConfig:
        return self._config

    def get_depth_image_input_port(self):
        return self.depth_image_input

    def get_depth_image_output_port(self):
        return self.depth_image_output

    def frame_index(self, time_s: float) -> int:
        """k = round(t / frame_period_s): the index keying the random stream."""
        return int(round(float(time_s) / self._config.frame_period_s))

    def _scene_key(self, context: Context):
        """The last render's positions are kept as bytes (exact match) or, with a
        scene_tolerance, as an array."""
        port = self.scene_positions_input
        if port is None or not port.HasValue(context):
            return None
        q = port.Eval(context)
        return np.array(q, float) if self._scene_tolerance > 0 else q.tobytes()

    def _same_scene(self, rendered, key) -> bool:
        if key is None or rendered is None:
            return False
        if self._scene_tolerance > 0:
            return bool(np.max(np.abs(rendered - key), initial=0.0) <= self._scene_tolerance)
        return rendered == key

    def _calc_depth_image(self, context: Context, output: AbstractValue) -> None:
        key = self._scene_key(context)
        out_image = output.get_mutable_value()
        if out_image.width() != self._width or out_image.height() != self._height:
            out_image.resize(self._width, self._height)
        out = out_image.mutable_data[:, :, 0]
        with self._lock:
            render = self._last_render
            if render is None or not self._same_scene(render.key, key):
                image = self.depth_image_input.Eval(context)   # renders (RgbdSensor + VTK)
                if image.width() != self._width or image.height() != self._height:
                    raise ValueError(
                        f"DepthNoise: input depth image is {image.width()}x{image.height()}"
                        f" (width x height) but camera_info is {self._width}x{self._height}"
                    )
                depth = image.data[:, :, 0]
                if self._config.enabled:
                    render = self._clean_render(depth)
                else:
                    render = _CleanRender(base=np.array(depth, np.float32), n=0, idx=None)
                render.key = key
                self._last_render = render
            if not self._config.enabled:
                out[...] = render.base
            elif out.flags.c_contiguous:
                self._noisy_into(render, self.frame_index(context.get_time()), out)
            else:
                tmp = np.empty(out.shape, dtype=np.float32)
                self._noisy_into(render, self.frame_index(context.get_time()), tmp)
                out[...] = tmp

    def apply(self, depth: np.ndarray, frame_index: int) -> np.ndarray:
        """The noise model on a (height, width) depth array (metres).

        Returns a new float32 array; ``depth`` is not modified. Applies the
        model even when ``config.enabled`` is False (the port does not).
        """
        depth = np.asarray(depth)
        if depth.shape != (self._height, self._width):
            raise ValueError(
                f"DepthNoise: depth array has shape {depth.shape} but camera_info"
                f" is {self._width}x{self._height}"
                f" (expected shape {(self._height, self._width)})"
            )
        out = np.empty((self._height, self._width), dtype=np.float32)
        self._apply_into(depth, int(frame_index), out)
        return out

    def _apply_into(self, depth: np.ndarray, frame_index: int, out: np.ndarray) -> None:
        """Writes the noisy version of ``depth`` (H, W) into ``out`` (H, W).

        ``out`` must not alias ``depth``. Uses a preallocated scratch buffer
        (fully rewritten on every call, so no information carries over between
        calls); the lock only makes concurrent calls safe.
        """
        if not out.flags.c_contiguous:
            tmp = np.empty(out.shape, dtype=np.float32)
            self._apply_into(depth, frame_index, tmp)
            out[...] = tmp
            return
        with self._lock:
            self._apply_into_locked(depth, frame_index, out)

    def _workspace(self, n: int):
        """Views of length n into the (grown if needed) workspace arrays."""
        if n > self._ws_capacity:
            capacity = min(self._width * self._height, max(n + n // 4, 4096))
            # Kept across calls: fresh large temporaries cost page faults.
            self._ws_f = np.zeros((16, capacity), dtype=np.float32)
            self._ws_i = np.zeros((3, capacity), dtype=np.intp)
            self._ws_b = np.zeros((3, capacity), dtype=bool)
            self._ws_capacity = capacity
        return self._ws_f[:, :n], self._ws_i[:, :n], self._ws_b[:, :n]

    def _apply_into_locked(self, depth, frame_index: int, out: np.ndarray) -> None:
        self._last_render = self._clean_render(depth)
        self._noisy_into(self._last_render, frame_index, out)

    def _clean_render(self, depth) -> "_CleanRender":
        """Everything the noise model takes from a clean ``depth`` (H, W) image alone: the
        valid pixels, their depths and the dropout masks of their geometry. Computed once per
        render; every frame drawn from the render reuses it (``_noisy_into``). Leaves the
        render's padded clean depth in ``self._z_p``, which the lateral noise reads."""
        # Implementation note: nearly every temporary lives in a preallocated
        # workspace (``out=`` everywhere). Allocating fresh ~0.4 MB arrays for
        # each step costs more in page faults than the arithmetic itself.
        H, W, P = self._height, self._width, self._pad
        Wp = W + 2 * P
        f32 = np.float32
        # Base image, as Drake reports invalid pixels: +inf stays +inf; NaN,
        # 0, negatives and -inf become 0. Valid pixels are overwritten by the
        # noisy depths.
        base = np.fmax(depth, f32(0.0)).astype(f32, copy=False)
        # Clean depth with NaN for invalid pixels, in a buffer padded by P
        # NaN pixels so neighbour look-ups need no bounds checks:
        # z * (z / z) keeps finite z > 0 and maps 0 and +inf to NaN.
        z_p = self._z_p
        z_in = z_p[P : P + H, P : P + W]
        with np.errstate(invalid="ignore", divide="ignore"):
            np.divide(base, base, out=z_in)
            np.multiply(z_in, base, out=z_in)
        zf = z_p.ravel()
        valid_p = np.equal(zf, zf, out=self._valid_p)
        idx = np.flatnonzero(valid_p)  # valid pixels, row-major (padded)
        n = idx.size
        render = _CleanRender(base=base, n=n, idx=idx)
        if n == 0:
            return render
        # Padded row / column of every valid pixel.
        counts = np.diff(np.searchsorted(idx, self._row_starts))
        render.row_p = np.repeat(self._rows_p, counts)
        render.col_p = idx - render.row_p * Wp
        # Padded flat index -> flat index in out.
        render.out_idx = idx - render.row_p * (2 * P) - P * (W + 1)
        wf, wi, wb = self._workspace(n)
        i0 = np.subtract(idx, Wp + 1, out=wi[1])  # view[i0] = zf[idx + offset]
        render.z = np.take(zf[Wp + 1 :], i0, mode="clip")
        # One-sided differences to the 4-neighbours (NaN if the neighbour is
        # invalid or outside the image).
        z = render.z
        d_l, d_r, d_u, d_d = wf[1], wf[2], wf[3], wf[4]
        np.take(zf[Wp:], i0, out=d_l, mode="clip")
        np.subtract(z, d_l, out=d_l)
        np.take(zf[Wp + 2 :], i0, out=d_r, mode="clip")
        d_r -= z
        np.take(zf[1:], i0, out=d_u, mode="clip")
        np.subtract(z, d_u, out=d_u)
        np.take(zf[2 * Wp + 1 :], i0, out=d_d, mode="clip")
        d_d -= z
        a_l = np.abs(d_l, out=wf[5])
        a_r = np.abs(d_r, out=wf[6])
        a_u = np.abs(d_u, out=wf[7])
        a_d = np.abs(d_d, out=wf[8])
        render.edge = self._edge_mask(render, counts, (a_l, a_r, a_u, a_d), wb)
        if self._config.grazing_angle_deg < 90.0:
            render.grazing = self._grazing_mask(render, (d_l, d_r, d_u, d_d),
                                                (a_l, a_r, a_u, a_d), wf, wb)
        return render

    def _edge_mask(self, render, counts, abs_diffs, wb) -> np.ndarray:
        """Valid pixels with a 4-neighbour more than ``edge_jump_m`` away in depth, or
        invalid (NaN); the image border does not count."""
        H, W, P = self._height, self._width, self._pad
        n = render.n
        a_l, a_r, a_u, a_d = abs_diffs
        jump = np.float32(self._config.edge_jump_m)
        edge = np.empty(n, dtype=bool)
        tmp_b, tmp_b2 = wb[1], wb[2]
        with np.errstate(invalid="ignore"):
            np.less_equal(a_l, jump, out=edge)
            np.invert(edge, out=edge)
            np.not_equal(render.col_p, P, out=tmp_b)
            edge &= tmp_b
            np.less_equal(a_r, jump, out=tmp_b)
            np.invert(tmp_b, out=tmp_b)
            np.not_equal(render.col_p, P + W - 1, out=tmp_b2)
            tmp_b &= tmp_b2
            edge |= tmp_b
            # idx is sorted, so the first and the last image row are a prefix
            # and a suffix of it.
            np.less_equal(a_u, jump, out=tmp_b)
            np.invert(tmp_b, out=tmp_b)
            tmp_b[: int(counts[P])] = False
            edge |= tmp_b
            np.less_equal(a_d, jump, out=tmp_b)
            np.invert(tmp_b, out=tmp_b)
            tmp_b[n - int(counts[P + H - 1]) :] = False
            edge |= tmp_b
        return edge

    def _grazing_mask(self, render, diffs, abs_diffs, wf, wb) -> np.ndarray:
        """Valid pixels whose surface normal is more than ``grazing_angle_deg`` from the
        viewing ray."""
        f32 = np.float32
        d_l, d_r, d_u, d_d = diffs
        a_l, a_r, a_u, a_d = abs_diffs
        tmp_b, tmp_b2 = wb[1], wb[2]
        z = render.z
        # Per axis, the one-sided difference of smaller magnitude (so a
        # pixel next to a step sees its own surface); 0 if neither exists.
        gx, gy, xs, ys, nz, t = wf[9], wf[10], wf[11], wf[12], wf[13], wf[14]
        for g, d_a, d_b, a_a, a_b in ((gx, d_l, d_r, a_l, a_r), (gy, d_u, d_d, a_u, a_d)):
            with np.errstate(invalid="ignore"):
                np.less(a_b, a_a, out=tmp_b)
            tmp_b |= np.isnan(a_a, out=tmp_b2)
            np.copyto(g, d_a)
            np.copyto(g, d_b, where=tmp_b)
            np.copyto(g, f32(0.0), where=np.isnan(g, out=tmp_b2))
        # With gx = fx dz/du, gy = fy dz/dv, the (scaled) normal of the
        # back-projected surface is n = (-gx, -gy, gx x + gy y + z) and
        # n . ray = z, so cos(angle) = z / (|n| |ray|): drop where
        # z^2 < cos^2(max angle) |n|^2 |ray|^2.
        gx *= f32(self._fx)
        gy *= f32(self._fy)
        np.take(self._x_p, render.col_p, out=xs, mode="clip")
        np.take(self._y_p, render.row_p, out=ys, mode="clip")
        np.multiply(gx, xs, out=nz)
        nz += np.multiply(gy, ys, out=t)
        nz += z
        n2 = np.multiply(nz, nz, out=nz)
        n2 += np.multiply(gx, gx, out=t)
        n2 += np.multiply(gy, gy, out=t)
        xs *= xs
        ys *= ys
        xs += ys
        xs += f32(1.0)
        n2 *= xs
        n2 *= self._cos2_max
        return np.less(np.multiply(z, z, out=t), n2)

    def _noisy_into(self, render: "_CleanRender", frame_index: int, out: np.ndarray) -> None:
        """Writes frame ``frame_index``'s noisy version of the clean render into ``out``
        (H, W): the random steps of the model (lateral, axial, quantization, speckle, edge
        dropout) on top of ``render``'s geometry."""
        cfg = self._config
        f32 = np.float32
        np.copyto(out, render.base)
        n = render.n
        if n == 0:
            return
        idx, z = render.idx, render.z
        zf = self._z_p.ravel()
        wf, wi, wb = self._workspace(n)
        tmp_b = wb[1]

        # All randomness: one generator keyed by (seed, frame index); first
        # four uint16 streams (lateral dv, lateral du, axial normal, edge
        # dropout) over the valid pixels, then the speckle draws.
        rng = np.random.default_rng([int(cfg.seed), int(frame_index)])
        u16 = rng.bit_generator.random_raw(n).view(np.uint16)
        u_dv, u_du, u_ax, u_edge = (u16[i * n : (i + 1) * n] for i in range(4))

        # --- Dropouts: edges with probability edge_dropout_prob, grazing always.
        drop = np.logical_and(render.edge, np.less(u_edge, self._edge_threshold, out=tmp_b),
                              out=wb[0])
        if render.grazing is not None:
            drop |= render.grazing

        # --- Lateral noise: re-sample a neighbour's clean depth ------------
        zn = wf[15]
        if self._lateral_radius_px > 0:
            src = np.take(self._lateral_row_lut, u_dv, out=wi[1], mode="clip")
            src += np.take(self._lateral_col_lut, u_du, out=wi[2], mode="clip")
            src += idx
            np.take(zf, src, out=zn, mode="clip")
            np.copyto(zn, z, where=np.isnan(zn, out=tmp_b))
        else:
            np.copyto(zn, z)

        # --- Axial noise ----------------------------------------------------
        if cfg.axial_a_m > 0.0 or cfg.axial_b_per_m > 0.0:
            sigma = np.subtract(zn, f32(cfg.axial_z0_m), out=wf[1])
            sigma *= sigma
            sigma *= f32(cfg.axial_b_per_m)
            sigma += f32(cfg.axial_a_m)
            sigma *= np.take(_normal_lut(), u_ax, out=wf[2], mode="clip")
            zn += sigma

        # --- Disparity quantization ----------------------------------------
        if cfg.disparity_quantization_px > 0.0:
            q = f32(cfg.disparity_quantization_px)
            with np.errstate(divide="ignore", invalid="ignore"):
                # z <= 0 (huge negative noise) gives d <= 0 and ends up 0 (too
                # close) below; d rounding to 0 gives +inf (too far).
                disp = np.divide(self._fx_b / q, zn, out=wf[1])
                np.rint(disp, out=disp)
                disp *= q
                np.divide(self._fx_b, disp, out=zn)

        # --- Speckle --------------------------------------------------------
        if cfg.speckle_prob > 0.0:
            pick = _bernoulli_positions(rng, n, cfg.speckle_prob)
            m = pick.size
            if m:
                values = rng.uniform(cfg.min_depth_m, cfg.max_depth_m, size=m)
                values[rng.random(m) < 0.5] = 0.0
                zn[pick] = values.astype(np.float32)

        # --- Range, as Drake reports it, then dropouts -----------------------
        with np.errstate(invalid="ignore"):
            np.copyto(zn, f32(np.inf), where=np.greater(zn, f32(cfg.max_depth_m), out=tmp_b))
            np.greater_equal(zn, f32(cfg.min_depth_m), out=tmp_b)
            np.copyto(zn, f32(0.0), where=np.invert(tmp_b, out=tmp_b))  # and NaN
        np.copyto(zn, f32(0.0), where=drop)
        out.ravel()[render.out_idx] = zn


@dataclass
class _CleanRender:
    """What the noise model takes from one clean depth image (``DepthNoise._clean_render``),
    shared by every frame drawn from it. ``key`` is the scene_positions it was rendered at
    (None: not reusable)."""

    base: np.ndarray                     # (H, W) float32: invalid pixels as Drake reports them
    n: int                               # number of valid pixels
    idx: np.ndarray                      # their flat indices in the padded buffer, row-major
    row_p: np.ndarray | None = None      # their padded rows and columns
    col_p: np.ndarray | None = None
    out_idx: np.ndarray | None = None    # their flat indices in the (H, W) image
    z: np.ndarray | None = None          # their clean depths, float32
    edge: np.ndarray | None = None       # next to a depth jump (drop with edge_dropout_prob)
    grazing: np.ndarray | None = None    # seen at a grazing angle (always drop); None: off
    key: bytes | None = None


def _bernoulli_positions(rng: np.random.Generator, n: int, p: float) -> np.ndarray:
    """Sorted indices in [0, n) each selected independently with probability p.

    Geometric skipping: costs O(n p) draws instead of n uniforms.
    """
    expected = n * p
    chunk = int(expected + 5.0 * math.sqrt(expected) + 16)
    pieces = []
    last = -1
    while last < n - 1:
        positions = np.cumsum(rng.geometric(p, size=chunk)) + last
        pieces.append(positions)
        last = int(positions[-1])
        chunk = max(16, chunk // 4)
    positions = np.concatenate(pieces) if len(pieces) > 1 else pieces[0]
    return positions[: int(np.searchsorted(positions, n))]


_NORMAL_LUT: np.ndarray | None = None


def _normal_lut() -> np.ndarray:
    """Standard-normal quantiles at the 65536 mid-points (i + 0.5) / 65536.

    Indexing it with uniform uint16 draws samples N(0, 1) by inverse CDF
    (65536 equiprobable levels, |x| <= 4.32; std 0.99999). This is ~8x
    faster than Generator.standard_normal.
    """
    global _NORMAL_LUT
    if _NORMAL_LUT is None:
        inv_cdf = statistics.NormalDist().inv_cdf
        _NORMAL_LUT = np.array(
            [inv_cdf((i + 0.5) / 65536.0) for i in range(65536)], dtype=np.float32
        )
        _NORMAL_LUT.setflags(write=False)
    return _NORMAL_LUT


def AddDepthNoise(
    *,
    builder: DiagramBuilder,
    config: DepthNoiseConfig,
    camera_info: CameraInfo,
    name: str = "depth_noise",
    scene_positions_size: int | None = None,
) -> DepthNoise:
    """Adds a :class:`DepthNoise` named ``name`` to ``builder`` (not connected)."""
    system = builder.AddSystem(
        DepthNoise(config, camera_info, scene_positions_size=scene_positions_size))
    system.set_name(name)
    return system
