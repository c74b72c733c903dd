import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import ImageDepth32F

import itertools

from kiip_drake.systems.depth_median_filter import (DepthMedianFilter, median_of_valid,
                                                    sorting_network)
from tests.helpers import SMALL_CAMERA, Clock, TimedState, depth_image, simulate

PERIOD = 0.1
NAN, INF = np.nan, np.inf


def test_median_of_valid_hand_computed():
    # One pixel per column; samples down axis 0.
    frames = np.array([
        [1.0, 1.0, INF, 0.0, 2.0],
        [2.0, NAN, 5.0, 0.0, 2.0],
        [3.0, 3.0, 1.0, NAN, 4.0],
        [NAN, 4.0, 2.0, INF, 1.0],
    ], np.float32).reshape(4, 1, 5)
    med = median_of_valid(frames, min_valid=2)[0]
    # col0: {1,2,3} -> 2; col1: {1,3,4} -> 3; col2: {5,1,2} -> 2; col3: none -> NaN;
    # col4: {2,2,4,1} -> (2+2)/2 = 2.
    np.testing.assert_array_equal(med[[0, 1, 2, 4]], [2.0, 3.0, 2.0, 2.0])
    assert np.isnan(med[3])
    # min_valid=4 leaves only the column with four valid samples.
    med4 = median_of_valid(frames, min_valid=4)[0]
    assert np.isnan(med4[:4]).all() and med4[4] == 2.0


def test_median_of_valid_counts_only_positive_finite_samples():
    # -0.0, negatives, -inf and NaN are invalid like 0 and +inf; a denormal is a (tiny) depth.
    tiny = np.float32(1e-40)
    frames = np.array([[-0.0, -1.0, -INF, tiny, 3.0],
                       [-0.0, 2.0, 2.0, tiny, NAN],
                       [1.0, -2.0, 4.0, 1.0, INF]], np.float32).reshape(3, 1, 5)
    med = median_of_valid(frames, min_valid=1)[0]
    # col0: {1} -> 1; col1: {2} -> 2; col2: {2, 4} -> 3; col3: {tiny, tiny, 1} -> tiny;
    # col4: {3} -> 3.
    np.testing.assert_array_equal(med, np.array([1.0, 2.0, 3.0, tiny, 3.0], np.float32))
    assert med.dtype == np.float32 and med.shape == (5,)


def sort_median_reference(frames, min_valid):
    """The straightforward median of valid samples (np.sort along the frame axis)."""
    frames = np.asarray(frames, np.float32)
    valid = np.isfinite(frames) & (frames > 0)
    s = np.sort(np.where(valid, frames, np.float32(np.nan)), axis=0)
    k = valid.sum(axis=0)
    lo = np.clip((k - 1) // 2, 0, None)[None]
    hi = np.clip(k // 2, 0, None)[None]
    med = 0.5 * (np.take_along_axis(s, lo, 0)[0] + np.take_along_axis(s, hi, 0)[0])
    med[k < min_valid] = np.nan
    return med.astype(np.float32)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 10, 13])
def test_median_of_valid_is_bit_identical_to_a_sort(n):
    rng = np.random.default_rng(n)
    frames = rng.uniform(0.5, 0.7, (n, 17, 11)).astype(np.float32)
    frames[:, 0, 0] = 0.6                      # ties
    kind = rng.integers(0, 8, frames.shape)
    for code, value in enumerate([0.0, INF, NAN, -1.0, -0.0, -INF], start=1):
        frames[kind == code] = value
    for min_valid in range(1, n + 1):
        med = median_of_valid(frames, min_valid)
        ref = sort_median_reference(frames, min_valid)
        np.testing.assert_array_equal(med.view(np.uint32), ref.view(np.uint32))


def test_median_of_valid_takes_a_list_of_frames_and_any_min_valid():
    frames = [np.array([[1.0, 2.0]], np.float32), np.array([[3.0, NAN]], np.float32),
              np.array([[2.0, 4.0]], np.float32)]
    np.testing.assert_array_equal(median_of_valid(frames, 1), [[2.0, 3.0]])
    np.testing.assert_array_equal(median_of_valid(frames, 3), [[2.0, NAN]])
    assert np.isnan(median_of_valid(frames, 4)).all()      # more than there are frames
    np.testing.assert_array_equal(median_of_valid(frames, 0), [[2.0, 3.0]])
    with pytest.raises(ValueError, match=r"\(1, 2\), \(2, 2\)"):
        median_of_valid([np.zeros((1, 2)), np.zeros((2, 2))], 1)


def test_median_of_valid_of_an_empty_window():
    assert median_of_valid(np.zeros((10, 0, 7), np.float32), 5).shape == (0, 7)


@pytest.mark.parametrize("n", range(1, 11))
def test_sorting_network_sorts_every_0_1_input(n):
    # The 0-1 principle: a comparator network that sorts every 0/1 input sorts everything.
    rows = [np.array(bits) for bits in zip(*itertools.product([0, 1], repeat=n))]
    for i, j in sorting_network(n):
        assert 0 <= i < j < n
        rows[i], rows[j] = np.minimum(rows[i], rows[j]), np.maximum(rows[i], rows[j])
    assert np.all(np.diff(np.array(rows), axis=0) >= 0)


def test_sorting_network_names_a_bad_size():
    with pytest.raises(ValueError, match="got 0"):
        sorting_network(0)


class ImageSequence(LeafSystem):
    """Outputs images[k] for k = round(t / PERIOD), clamped to the last one."""

    def __init__(self, images):
        super().__init__()
        self.images = [depth_image(a) for a in images]
        self.DeclareAbstractOutputPort(
            "depth", lambda: AbstractValue.Make(ImageDepth32F()), self._calc,
            prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        k = min(int(round(context.get_time() / PERIOD)), len(self.images) - 1)
        output.set_value(self.images[k])


def run_filter(images, *, until_s, v=0.0, stamp_offset_s=0.0, capture=1.0, roi=None, n=3,
               min_valid=2):
    b = DiagramBuilder()
    f = b.AddSystem(DepthMedianFilter(SMALL_CAMERA, frames_per_pose=n,
                                      min_valid_samples=min_valid, period_s=PERIOD))
    seq = b.AddSystem(ImageSequence(images))
    state = b.AddSystem(TimedState(np.zeros(8), np.full(8, v), stamp_offset_s))
    clock = b.AddSystem(Clock())
    b.Connect(seq.get_output_port(), f.depth_input)
    b.Connect(state.get_output_port(), f.state_input)
    b.Connect(clock.get_output_port(), f.stamp_input)
    b.ExportInput(f.capture_input, "capture")
    fix = {"capture": [capture]}
    if roi is not None:
        b.ExportInput(f.roi_input, "roi")
        fix["roi"] = roi
    diagram, sim = simulate(b, until_s, fix)
    ctx = f.GetMyContextFromRoot(sim.get_context())
    return f, ctx


def frames_with(values):
    """Frames of 6x8 pixels, all NaN except pixel (2, 3) = values[k]."""
    out = []
    for val in values:
        a = np.full((6, 8), np.nan, np.float32)
        a[2, 3] = val
        a[0, 0] = 1.5  # a constant valid pixel
        out.append(a)
    return out


def test_view_is_median_of_frames_with_joint_positions():
    f, ctx = run_filter(frames_with([0.7, 0.9, 0.8]), until_s=2 * PERIOD + 1e-9)
    assert f.views_completed_output.Eval(ctx)[0] == 1
    med = np.asarray(f.depth_output.Eval(ctx).data)[:, :, 0]
    assert med[2, 3] == pytest.approx(0.8)
    assert med[0, 0] == pytest.approx(1.5)
    assert np.isnan(med[1, 1])
    assert f.view_stamp_output.Eval(ctx)[0] == pytest.approx(PERIOD)  # mean of 0, .1, .2
    np.testing.assert_array_equal(f.joint_positions_output.Eval(ctx), np.zeros(8))
    # Only one view per capture window, however long it stays open.
    f2, ctx2 = run_filter(frames_with([0.7, 0.9, 0.8]), until_s=20 * PERIOD)
    assert f2.views_completed_output.Eval(ctx2)[0] == 1


def test_invalid_samples_do_not_count():
    f, ctx = run_filter(frames_with([0.7, 0.0, INF]), until_s=2 * PERIOD + 1e-9)
    assert f.views_completed_output.Eval(ctx)[0] == 1
    med = np.asarray(f.depth_output.Eval(ctx).data)[:, :, 0]
    assert np.isnan(med[2, 3])  # 1 valid sample < min_valid = 2


def test_frames_during_motion_are_rejected():
    f, ctx = run_filter(frames_with([0.7] * 3), until_s=4.5 * PERIOD, v=0.1)
    assert f.views_completed_output.Eval(ctx)[0] == 0
    np.testing.assert_array_equal(f.frames_rejected_output.Eval(ctx), [5, 0, 0])


def test_frames_without_a_matching_joint_state_are_rejected():
    f, ctx = run_filter(frames_with([0.7] * 3), until_s=4.5 * PERIOD, stamp_offset_s=-0.5)
    assert f.views_completed_output.Eval(ctx)[0] == 0
    np.testing.assert_array_equal(f.frames_rejected_output.Eval(ctx), [0, 5, 0])


def test_no_capture_no_view():
    f, ctx = run_filter(frames_with([0.7] * 3), until_s=5 * PERIOD, capture=0.0)
    assert f.views_completed_output.Eval(ctx)[0] == 0


def test_roi_limits_the_median_to_the_window():
    # roi [u0, v0, u1, v1) = [3, 2, 4, 3) keeps pixel (row 2, col 3) only.
    f, ctx = run_filter(frames_with([0.7, 0.9, 0.8]), until_s=2 * PERIOD + 1e-9,
                        roi=[3, 2, 4, 3])
    med = np.asarray(f.depth_output.Eval(ctx).data)[:, :, 0]
    assert med[2, 3] == pytest.approx(0.8)
    assert np.isnan(med[0, 0])
    assert np.isfinite(med).sum() == 1
    # The window alone, and where it lies.
    window = f.depth_window_output.Eval(ctx)
    assert (window.width(), window.height()) == (1, 1)
    assert window.data[0, 0, 0] == pytest.approx(0.8)
    np.testing.assert_array_equal(f.view_roi_output.Eval(ctx), [3, 2, 4, 3])


def test_window_at_the_image_edge_is_clipped():
    # [6, 4, 9, 7) reaches past the 8x6 image: clipped to [6, 4, 8, 6), a 2x2 window.
    frames = [np.arange(48, dtype=np.float32).reshape(6, 8) + 1.0 + k for k in range(3)]
    f, ctx = run_filter(frames, until_s=2 * PERIOD + 1e-9, roi=[6, 4, 9, 7])
    np.testing.assert_array_equal(f.view_roi_output.Eval(ctx), [6, 4, 8, 6])
    window = np.asarray(f.depth_window_output.Eval(ctx).data)[:, :, 0]
    # Median of (x + 1, x + 2, x + 3) is x + 2 for the pixels 38, 39, 46, 47.
    np.testing.assert_array_equal(window, [[40.0, 41.0], [48.0, 49.0]])
    full = np.asarray(f.depth_output.Eval(ctx).data)[:, :, 0]
    np.testing.assert_array_equal(full[4:, 6:], window)
    assert np.isnan(full[:4]).all() and np.isnan(full[:, :6]).all()


def test_empty_window_gives_an_empty_view():
    f, ctx = run_filter(frames_with([0.7, 0.9, 0.8]), until_s=2 * PERIOD + 1e-9,
                        roi=[5, 2, 5, 4])
    assert f.views_completed_output.Eval(ctx)[0] == 1
    assert f.depth_window_output.Eval(ctx).size() == 0
    np.testing.assert_array_equal(f.view_roi_output.Eval(ctx), [5, 2, 5, 2])
    assert np.isnan(np.asarray(f.depth_output.Eval(ctx).data)).all()


def test_before_the_first_view_the_window_is_empty():
    f, ctx = run_filter(frames_with([0.7] * 3), until_s=PERIOD, capture=0.0)
    assert f.depth_window_output.Eval(ctx).size() == 0
    np.testing.assert_array_equal(f.view_roi_output.Eval(ctx), [0, 0, 0, 0])
    assert np.isnan(np.asarray(f.depth_output.Eval(ctx).data)).all()


def test_wrong_image_size_is_named():
    with pytest.raises(Exception, match=r"4x5.*expected 8x6"):
        run_filter([np.ones((5, 4))], until_s=PERIOD)


def test_bad_min_valid_is_named():
    with pytest.raises(ValueError, match="min_valid_samples=11"):
        DepthMedianFilter(SMALL_CAMERA, frames_per_pose=10, min_valid_samples=11)
