"""DepthMedianFilter: one clean depth image per wrist pose from the median of N frames."""

import dataclasses as dc
import functools

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake.systems.joint_state import NUM_MEASURED, STATE_SIZE, split_state


@functools.lru_cache(maxsize=None)
def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """Comparators (i, j), i < j, of Batcher's odd-even merge sort for ``n`` inputs: applying
    (x[i], x[j]) <- (min, max) in this order sorts any ``n`` values (for n = 10: 32 comparators,
    the optimum being 29). Built for the next power of two; comparators that touch an index >= n
    are dropped, which is exact when the missing inputs are thought of as +inf."""
    if n < 1:
        raise ValueError(f"sorting_network needs n >= 1 inputs, got {n}")
    size = 1 << (n - 1).bit_length()
    out = []
    p = 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    a, b = i + j, i + j + k
                    if a // (2 * p) == b // (2 * p) and b < n:
                        out.append((a, b))
            k //= 2
        p *= 2
    return tuple(out)


# Bit patterns of float32, as uint32, minus one: the positive finite floats (the valid depths)
# map below _NO_DEPTH_KEY in the same order; +inf, NaN, -0, negatives, and 0 (which wraps to
# 2^32 - 1) map at or above it.
_NO_DEPTH_KEY = np.uint32(0x7F7FFFFF)


@functools.lru_cache(maxsize=None)
def median_network(n: int, min_valid: int) -> tuple[tuple[tuple[int, int], ...], int, int]:
    """(comparators, r0, r1): the comparators of ``sorting_network(n)`` that the sorted ranks
    r0..r1 depend on, where r0..r1 are the ranks a median of k valid samples reads
    ((k - 1) // 2 and k // 2, for every k from ``min_valid`` to n). Walking the network
    backwards from those ranks, a comparator is kept when one of its wires is still needed;
    the ranks come out as after the full sort."""
    if not 1 <= min_valid <= n:
        raise ValueError(f"min_valid={min_valid} must be in [1, n={n}]")
    r0, r1 = (min_valid - 1) // 2, n // 2
    live, kept = set(range(r0, r1 + 1)), []
    for i, j in reversed(sorting_network(n)):
        if i in live or j in live:
            kept.append((i, j))
            live |= {i, j}
    return tuple(reversed(kept)), r0, r1


def median_of_valid(frames, min_valid: int) -> np.ndarray:
    """Per-pixel median over axis 0 of the valid samples of ``frames``: an (n, h, w) array, or
    a sequence of n (h, w) arrays.

    Valid means finite and > 0 (Drake reports too-close as 0 and no return as +inf). Pixels with
    fewer than ``min_valid`` valid samples are NaN. With an even count k of valid samples the
    median is the mean of the two middle ones (float32).

    How: each sample becomes an integer sort key (its float32 bits minus one, so that every
    invalid sample sorts after every valid one with no masking pass), the n keys of all pixels
    are ordered at once by a sorting network (``median_network``: the part of
    ``sorting_network`` that the middle ranks depend on, a fixed sequence of whole-window
    np.minimum / np.maximum), and the middle one(s) of the k valid keys are read back as floats.
    np.sort along the short frame axis sorts each pixel's 10 samples separately and costs ~7x
    more on a crop window (4 ms against 0.6 ms for 140x150 px); the result is bit-identical.
    """
    planes = [np.ascontiguousarray(f, np.float32) for f in frames]
    n = len(planes)
    if n == 0:
        raise ValueError("median_of_valid needs at least one frame, got 0")
    shape = planes[0].shape
    if any(p.shape != shape for p in planes):
        raise ValueError(f"median_of_valid: frames of shapes {sorted({p.shape for p in planes})}"
                         "; expected one shape")
    if min_valid > n:                  # no pixel can have enough valid samples
        return np.full(shape, np.nan, np.float32)
    comparators, r0, r1 = median_network(n, max(int(min_valid), 1))
    size = planes[0].size
    rows = [p.reshape(size).view(np.uint32) - np.uint32(1) for p in planes]
    k = np.zeros(size, np.min_scalar_type(n))
    for row in rows:
        k += row < _NO_DEPTH_KEY
    spare = np.empty(size, np.uint32)
    for i, j in comparators:
        np.minimum(rows[i], rows[j], out=spare)
        np.maximum(rows[i], rows[j], out=rows[j])
        rows[i], spare = spare, rows[i]
    middle = np.stack(rows[r0 : r1 + 1]).reshape(-1)
    middle += np.uint32(1)
    middle = middle.view(np.float32)
    pixel = np.arange(size)
    # Ranks below min_valid's are clipped into range; those pixels become NaN below.
    lo = np.maximum((k.astype(np.intp) - 1) // 2 - r0, 0) * size + pixel
    hi = np.maximum((k // 2).astype(np.intp) - r0, 0) * size + pixel
    med = middle[lo]
    med += middle[hi]
    med *= np.float32(0.5)
    med[k < min_valid] = np.nan
    return med.reshape(shape)


@dc.dataclass
class _FilterState:
    frames: list = dc.field(default_factory=list)   # ROI crops of accepted frames
    qs: list = dc.field(default_factory=list)
    stamps: list = dc.field(default_factory=list)
    roi: tuple | None = None                        # (u0, v0, u1, v1) of the current buffer
    last_stamp_s: float = -np.inf
    awaiting_release: bool = False                  # one view per capture window
    views_completed: int = 0
    median: np.ndarray | None = None                # (v1 - v0, u1 - u0) float32 of view_roi
    view_roi: tuple = (0, 0, 0, 0)                  # (u0, v0, u1, v1) of the published view
    view_q: np.ndarray = dc.field(default_factory=lambda: np.zeros(NUM_MEASURED))
    view_stamp_s: float = 0.0
    rejected_motion: int = 0
    rejected_stale: int = 0
    rejected_duplicate: int = 0

    def __deepcopy__(self, memo):
        # Drake copies abstract state on every event. The arrays here are never modified in
        # place (updates build new lists and arrays), so copying the containers is enough and
        # saves copying the median image ~1000 times a scan.
        return dc.replace(self, frames=list(self.frames), qs=list(self.qs),
                          stamps=list(self.stamps))


class DepthMedianFilter(LeafSystem):
    """Collects ``frames_per_pose`` depth frames while ``capture_enabled`` is 1 and publishes
    their per-pixel median of valid samples as one view, with the joint positions it was seen at.

    .. pydrake_system::

        name: DepthMedianFilter
        input_ports:
        - depth_image_32f
        - depth_stamp
        - state_measured
        - capture_enabled
        - roi_px (optional)
        output_ports:
        - depth_image_32f
        - depth_window_32f
        - view_roi_px
        - joint_positions
        - view_stamp
        - views_completed
        - frames_rejected

    Every ``period_s`` (the camera period) while capture is enabled, one frame is considered:
    it is rejected — and counted in ``frames_rejected`` = [motion, stale, duplicate] — when any
    measured joint moves faster than ``max_capture_speed_rad_s`` (taken during motion), when
    its stamp differs from the joint state's stamp by more than ``max_stamp_skew_s`` (no joint
    state for it), or when its stamp equals the previous frame's (the camera sent nothing new).
    Accepted frames are reduced to the ``roi_px`` window [u0, v0, u1, v1) (pixels outside it
    cannot reach the crop; see CropWindow) — the whole image when the port is unconnected.

    When the N-th frame is accepted the view is published: ``depth_window_32f`` is the median
    over the window alone (NaN where a pixel had fewer than ``min_valid_samples`` valid samples)
    and ``view_roi_px`` = [u0, v0, u1, v1) where that window lies in the image (what
    DepthWindowToPointCloud deprojects); ``depth_image_32f`` is the same median as a full-size
    image, NaN outside the window (for viewers; nothing in the scan pipeline evaluates it, so it
    costs nothing unless asked for); ``joint_positions`` the mean measured q over the frames,
    ``view_stamp`` their mean stamp, and ``views_completed`` grows by one. Before the first view
    the window is empty (0x0 at [0, 0, 0, 0]) and the full image all NaN; an empty window is
    0x0 at its corner. A new view starts only after the capture window has closed and reopened.
    Frames of the wrong size raise ValueError naming both sizes.
    """

    def __init__(self, camera_info, *, frames_per_pose=10, min_valid_samples=5,
                 max_capture_speed_rad_s=0.02, max_stamp_skew_s=0.02, period_s=1.0 / 30.0):
        super().__init__()
        if not 1 <= min_valid_samples <= frames_per_pose:
            raise ValueError(f"min_valid_samples={min_valid_samples} must be in "
                             f"[1, frames_per_pose={frames_per_pose}]")
        self._w, self._h = camera_info.width(), camera_info.height()
        self._n = frames_per_pose
        self._min_valid = min_valid_samples
        self._max_speed = max_capture_speed_rad_s
        self._max_skew = max_stamp_skew_s

        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F()))
        self.stamp_input = self.DeclareVectorInputPort("depth_stamp", 1)
        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.capture_input = self.DeclareVectorInputPort("capture_enabled", 1)
        self.roi_input = self.DeclareVectorInputPort("roi_px", 4)
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_FilterState()))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.depth_output = self.DeclareAbstractOutputPort(
            "depth_image_32f", lambda: AbstractValue.Make(ImageDepth32F()),
            self._calc_depth, prerequisites_of_calc=ticket)
        self.depth_window_output = self.DeclareAbstractOutputPort(
            "depth_window_32f", lambda: AbstractValue.Make(ImageDepth32F()),
            self._calc_depth_window, prerequisites_of_calc=ticket)
        self.view_roi_output = self.DeclareVectorOutputPort(
            "view_roi_px", 4, lambda c, o: o.SetFromVector(self._get(c).view_roi),
            prerequisites_of_calc=ticket)
        self.joint_positions_output = self.DeclareVectorOutputPort(
            "joint_positions", NUM_MEASURED,
            lambda c, o: o.SetFromVector(self._get(c).view_q), prerequisites_of_calc=ticket)
        self.view_stamp_output = self.DeclareVectorOutputPort(
            "view_stamp", 1, lambda c, o: o.SetAtIndex(0, self._get(c).view_stamp_s),
            prerequisites_of_calc=ticket)
        self.views_completed_output = self.DeclareVectorOutputPort(
            "views_completed", 1, lambda c, o: o.SetAtIndex(0, self._get(c).views_completed),
            prerequisites_of_calc=ticket)
        self.frames_rejected_output = self.DeclareVectorOutputPort(
            "frames_rejected", 3, self._calc_rejected, prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def _get(self, context) -> _FilterState:
        return context.get_abstract_state(self._state_index).get_value()

    def _roi(self, context) -> tuple[int, int, int, int]:
        if not self.roi_input.HasValue(context):
            return (0, 0, self._w, self._h)
        u0, v0, u1, v1 = self.roi_input.Eval(context)
        u0, u1 = (int(np.clip(x, 0, self._w)) for x in (np.floor(u0), np.ceil(u1)))
        v0, v1 = (int(np.clip(x, 0, self._h)) for x in (np.floor(v0), np.ceil(v1)))
        if u1 <= u0 or v1 <= v0:
            return (u0, v0, u0, v0)   # empty: 0x0 (a Drake image is 0 wide iff 0 high)
        return (u0, v0, u1, v1)

    def _update(self, context, state):
        old = self._get(context)
        capture = self.capture_input.Eval(context)[0] > 0.5
        if not capture:
            if old.frames or old.awaiting_release:
                s = dc.replace(old, frames=[], qs=[], stamps=[], roi=None,
                               awaiting_release=False)
                state.get_mutable_abstract_state(self._state_index).set_value(s)
            return
        if old.awaiting_release:
            return
        s = dc.replace(old, frames=list(old.frames), qs=list(old.qs), stamps=list(old.stamps))
        q, v, joint_stamp = split_state(self.state_input.Eval(context))
        stamp = float(self.stamp_input.Eval(context)[0])
        if np.max(np.abs(v)) > self._max_speed:
            s.rejected_motion += 1
        elif not abs(stamp - joint_stamp) <= self._max_skew:
            s.rejected_stale += 1
        elif stamp <= s.last_stamp_s:
            s.rejected_duplicate += 1
        else:
            image = self.depth_input.Eval(context)
            if (image.width(), image.height()) != (self._w, self._h):
                raise ValueError(f"depth_image_32f is {image.width()}x{image.height()}, "
                                 f"expected {self._w}x{self._h} (the camera's CameraInfo)")
            if s.roi is None:
                s.roi = self._roi(context)
            u0, v0, u1, v1 = s.roi
            s.frames.append(np.array(image.data[v0:v1, u0:u1, 0], np.float32))
            s.qs.append(q.copy())
            s.stamps.append(stamp)
            s.last_stamp_s = stamp
            if len(s.frames) == self._n:
                s.median = median_of_valid(s.frames, self._min_valid)
                s.view_roi = s.roi
                s.view_q = np.mean(s.qs, axis=0)
                s.view_stamp_s = float(np.mean(s.stamps))
                s.views_completed += 1
                s.frames, s.qs, s.stamps, s.roi = [], [], [], None
                s.awaiting_release = True
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    def _calc_depth(self, context, output):
        s = self._get(context)
        image = ImageDepth32F(self._w, self._h)
        image.mutable_data[:, :, 0] = np.nan
        if s.median is not None:
            u0, v0, u1, v1 = s.view_roi
            image.mutable_data[v0:v1, u0:u1, 0] = s.median
        output.set_value(image)

    def _calc_depth_window(self, context, output):
        s = self._get(context)
        u0, v0, u1, v1 = s.view_roi
        image = ImageDepth32F(u1 - u0, v1 - v0)
        if s.median is not None:
            image.mutable_data[:, :, 0] = s.median
        output.set_value(image)

    def _calc_rejected(self, context, output):
        s = self._get(context)
        output.SetFromVector([s.rejected_motion, s.rejected_stale, s.rejected_duplicate])
