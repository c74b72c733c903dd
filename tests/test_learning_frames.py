"""Input frames (learning/frames.py): resampling, the principal-axes frame, the automatic
choice, and that a canonical-frame model recognizes an object held in a new way."""

import numpy as np
import pytest

from kiip_drake.learning import frames
from kiip_drake.learning.checkpoint import CheckpointError, checkpoint_bytes, load_checkpoint
from kiip_drake.learning.train import TrainConfig, train_classifier


def block(lo, hi, n=30):
    g = np.zeros((n, n, n), np.uint8)
    g[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = 1
    return g


def ell(n=30):
    """An L of two bars in the i-k plane: 14 x 4 x 4 voxels and 4 x 4 x 8 on its end."""
    g = block((8, 13, 8), (22, 17, 12), n)
    g[8:12, 13:17, 12:20] = 1
    return g


def tee(n=30):
    g = block((8, 13, 8), (22, 17, 12), n)
    g[13:17, 13:17, 12:20] = 1
    return g


def rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_warp_identity_and_quarter_turn_are_exact():
    g = block((3, 5, 7), (9, 20, 12))
    assert np.array_equal(frames.warp(g, np.eye(3))[0], g)
    # out(p) = in(R (p - c) + c) with R taking i -> j: the quarter turn of np.rot90 in (i, j).
    r = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    assert np.array_equal(frames.warp(g, r)[0], np.rot90(g, 1, axes=(0, 1)))
    # The source point that lands on the centre: a pure shift by 2 voxels along k.
    shifted = frames.warp(g, np.eye(3), [[15.0, 15.0, 17.0]])[0]
    assert np.array_equal(shifted[:, :, :-2], g[:, :, 2:])


def test_principal_frame_orders_axes_and_is_right_handed():
    g = block((5, 12, 10), (25, 18, 20))          # 20 x 6 x 10 voxels
    c, v = frames.principal_frame(g)
    np.testing.assert_allclose(c, [15, 15, 15])
    np.testing.assert_allclose(np.abs(v[:, 0]), [1, 0, 0], atol=1e-9)   # longest: i
    np.testing.assert_allclose(np.abs(v[:, 1]), [0, 0, 1], atol=1e-9)   # then k
    assert np.linalg.det(v) == pytest.approx(1.0)
    assert frames.principal_frame(np.zeros((30, 30, 30))) is None


def test_canonical_grid_does_not_depend_on_how_the_object_is_held():
    rng = np.random.default_rng(0)
    ref = frames.canonical_grids(ell())
    for _ in range(5):
        held = frames.warp(ell(), rotation(rng), [[15.0 + rng.integers(-3, 4), 15.0,
                                                   15.0 + rng.integers(-3, 4)]])[0]
        assert iou(frames.canonical_grids(held).astype(bool), ref.astype(bool)) > 0.6


def test_auto_frame_follows_whether_objects_fit_the_crop():
    small = [block((10, 10, 10), (20, 20, 20))] * 3
    cut = [block((0, 10, 10), (30, 20, 20))] * 3     # spans x_G: cut by the crop's sides
    assert frames.choose_frame(small) == "canonical"
    assert frames.choose_frame(cut) == "gripper"
    assert frames.choose_frame(small + cut + cut[:1]) == "gripper"
    # A stray voxel on a side, or a flat object held at the fingertips reaching the far end
    # with a sliver, is not cut by the crop; a large cut face on the far end is.
    stray = block((10, 10, 10), (20, 20, 20))
    stray[0, 0, 0] = stray[29, 5, 3] = 1
    tip = block((10, 10, 25), (20, 20, 30))
    tip[:, 12:, 29] = 0                          # 10 x 2 voxels on the far end
    deep = block((8, 8, 20), (22, 22, 30))      # 14 x 14 on the far end
    assert not frames.touches_crop_border(stray) and not frames.touches_crop_border(tip)
    assert frames.touches_crop_border(deep) and frames.touches_crop_border(cut[0])
    assert frames.choose_frame([stray, tip, stray]) == "canonical"
    with pytest.raises(ValueError, match="'sideways'"):
        frames.InputFrame("sideways")
    with pytest.raises(ValueError, match="'sideways'"):
        TrainConfig(input_frame="sideways").resolved("ol-e2e")


def _held(shape, n, rng):
    return [frames.warp(shape, rotation(rng))[0] for _ in range(n)]


def test_canonical_model_recognizes_new_grasps_from_one_example():
    """One scan per class in training; tests held at random orientations. The gripper frame
    cannot know what an L looks like turned over; the canonical frame removes the turn."""
    rng = np.random.default_rng(1)
    train = np.stack([ell(), tee()])
    test = np.stack(_held(ell(), 8, rng) + _held(tee(), 8, rng))
    truth = ["ell"] * 8 + ["tee"] * 8
    accs = {}
    for frame in ("canonical", "gripper"):
        model = train_classifier("ol-e2e", train, [0, 1], ["ell", "tee"],
                                 config=TrainConfig(seed=0, min_steps=120, threads=1,
                                                    input_frame=frame))
        assert model.input_frame == frame and model.metrics["input_frame"] == frame
        accs[frame] = np.mean(np.array(model.predict(test).labels) == truth)
    assert accs["canonical"] >= 0.85, accs
    assert accs["canonical"] > accs["gripper"], accs


def test_checkpoint_keeps_the_input_frame_and_refuses_a_bad_one():
    model = train_classifier("ol-e2e", np.stack([ell(), tee()]), [0, 1], ["ell", "tee"],
                             config=TrainConfig(seed=0, min_steps=10, epochs=1, threads=1))
    assert model.input_frame == "canonical"                     # auto: both fit the crop
    back = load_checkpoint(checkpoint_bytes(model))
    assert back.input_frame == "canonical"
    np.testing.assert_allclose(back.predict(ell()).probabilities,
                               model.predict(ell()).probabilities, atol=1e-6)
    import io

    import torch

    payload = torch.load(io.BytesIO(checkpoint_bytes(model)), weights_only=True)
    payload["input_frame"] = "upside-down"
    buf = io.BytesIO()
    torch.save(payload, buf)
    with pytest.raises(CheckpointError, match="input_frame 'upside-down'"):
        load_checkpoint(buf.getvalue())


def voxels(*cells, n=30):
    g = np.zeros((n, n, n), np.uint8)
    for c in cells:
        g[tuple(c)] = 1
    return g


def test_chamfer_distance_is_hand_computable():
    from kiip_drake.learning.shape_match import ShapeMatchDetector

    train = np.stack([voxels((13, 14, 10)), voxels((10, 10, 10), (10, 10, 12))])
    det = ShapeMatchDetector.fit(train, [0, 1], 2)
    # {(10,10,10)} -> {(13,14,10)}: 5 both ways (a flip only moves it further: to (19,19,10)
    # or (10,19,19) ...); -> {(10,10,10), (10,10,12)}: 0 one way, (0 + 2) / 2 the other.
    np.testing.assert_allclose(det.distances(voxels((10, 10, 10))), [5.0, 0.5])
    # The sign flips: (1, 2, 3) matches (28, 27, 3) (i and j reversed) exactly.
    flip = ShapeMatchDetector.fit(np.stack([voxels((28, 27, 3))] * 2), [0, 1], 2)
    np.testing.assert_allclose(flip.distances(voxels((1, 2, 3))), [0.0, 0.0])
    assert np.isinf(det.distances(np.zeros((30, 30, 30)))).all()
    assert det.assess(np.zeros((30, 30, 30)))[0].tolist() == [True]


def test_canonical_model_answers_unknown_by_shape():
    """Known: an L and a T (several held poses each); a flat plate and a long rod are new,
    the L held in a new way is not."""
    rng = np.random.default_rng(3)
    train = np.stack(_held(ell(), 4, rng) + _held(tee(), 4, rng))
    model = train_classifier("ol-e2e", train, [0] * 4 + [1] * 4, ["ell", "tee"],
                             config=TrainConfig(seed=0, min_steps=60, threads=1))
    from kiip_drake.learning.shape_match import ShapeMatchDetector
    assert isinstance(model.openset, ShapeMatchDetector)
    plate, rod = block((5, 5, 14), (25, 25, 16)), block((14, 14, 3), (16, 16, 27))
    pred = model.predict(np.stack(_held(ell(), 3, rng) + [plate, rod]))
    assert pred.unknown.tolist() == [False, False, False, True, True], pred.openset_ratio
    back = load_checkpoint(checkpoint_bytes(model))
    assert isinstance(back.openset, ShapeMatchDetector)
    np.testing.assert_array_equal(back.predict(plate).unknown, [True])


def test_distance_field_is_the_exact_euclidean_distance():
    from kiip_drake.learning.shape_match import distance_field

    rng = np.random.default_rng(0)
    pts = rng.integers(0, 12, (7, 3))
    field = distance_field(pts, 12)
    cells = np.indices((12, 12, 12)).reshape(3, -1).T
    brute = np.linalg.norm(cells[:, None] - pts[None], axis=2).min(axis=1).reshape(12, 12, 12)
    np.testing.assert_allclose(field, brute, rtol=1e-6)
    assert np.isinf(distance_field(np.zeros((0, 3), int), 5)).all()


def test_classifier_system_answers_as_the_model_does():
    """The Drake Classifier built from a canonical-frame model gives model.predict's answer
    (input frame, test-time views, shape-match open set), not the raw network's."""
    from pydrake.common.value import AbstractValue

    from kiip_drake.systems.classifier import Classifier

    rng = np.random.default_rng(4)
    model = train_classifier("ol-e2e", np.stack(_held(ell(), 3, rng) + _held(tee(), 3, rng)),
                             [0] * 3 + [1] * 3, ["ell", "tee"],
                             config=TrainConfig(seed=0, min_steps=60, threads=1))
    clf = Classifier.FromModel(model)
    ctx = clf.CreateDefaultContext()
    for grid in _held(tee(), 2, rng) + [block((5, 5, 14), (25, 25, 16))]:
        clf.occupancy_input.FixValue(ctx, AbstractValue.Make(grid))
        pred = model.predict(grid)
        assert clf.label_output.Eval(ctx) == pred.labels[0]
        np.testing.assert_allclose(clf.probabilities_output.Eval(ctx), pred.probabilities[0])
        assert clf.unknown_output.Eval(ctx)[0] == float(pred.unknown[0])


def test_canonical_variation_exchanges_only_nearly_equal_axes():
    var = frames.CanonicalVariation(max_tilt_rad=0.0, max_shift_voxels=0)
    rng = np.random.default_rng(0)
    square = block((10, 10, 14), (20, 19, 16))      # 10 x 9 x 2: axes 0 and 1 nearly equal
    bar = block((5, 13, 14), (25, 17, 16))          # 20 x 4 x 2
    longest = lambda g: int(np.argmax(np.ptp(np.argwhere(g), axis=0)))  # noqa: E731
    seen_square = {longest(var(square[None], rng)[0]) for _ in range(20)}
    seen_bar = {longest(var(bar[None], rng)[0]) for _ in range(20)}
    assert seen_square == {0, 1} and seen_bar == {0}
    for _ in range(5):                              # flips and swaps keep the voxel count
        assert var(square[None], rng)[0].sum() == square.sum()
