"""The three networks, their training, FG pretraining and the OFF reader/voxelizer, on small
synthetic problems."""

import numpy as np
import pytest
import torch

from kiip_drake.learning import corpus, meshes
from kiip_drake.learning.augment import GraspVariation
from kiip_drake.learning.networks import FG, OLE2E, build_network
from kiip_drake.learning.pretrain import pretrain_fg
from kiip_drake.learning.train import TrainConfig, train_classifier

torch.set_num_threads(2)
# The gripper frame: these synthetic shapes are centred in G already (the canonical frame has
# its own tests in test_learning_frames.py).
FAST = TrainConfig(epochs=10, min_steps=80, seed=0, input_frame="gripper")


def shell(kind, offset, size=7):
    """A 30^3 surface grid: a cube (half edge ``size``), a sphere (radius ``size`` + 1) or a
    z-axis cylinder (radius ``size``, half height ``size`` + 3)."""
    i, j, k = np.indices((30, 30, 30)) - (15 + np.asarray(offset))[:, None, None, None]
    if kind == "cube":
        return (np.maximum(np.maximum(abs(i), abs(j)), abs(k)) == size).astype(np.uint8)
    if kind == "sphere":
        return (abs(np.sqrt(i * i + j * j + k * k) - size - 1) < 0.7).astype(np.uint8)
    r = np.sqrt(i * i + j * j)
    side = (abs(r - size) < 0.7) & (abs(k) <= size + 3)
    caps = (r <= size) & (abs(abs(k) - size - 3) < 0.5)
    return (side | caps).astype(np.uint8)


KINDS = ("cube", "sphere", "cylinder")


def separable(n_per_class, seed):
    """Cube, sphere and cylinder surfaces of size 7 or 8, placed 0 or 1 voxel off centre, with
    10 % of their voxels missing."""
    rng = np.random.default_rng(seed)
    grids, labels = [], []
    for _ in range(n_per_class):
        for c, kind in enumerate(KINDS):
            g = shell(kind, rng.integers(0, 2, 3), size=int(rng.integers(7, 9)))
            grids.append(g * (rng.uniform(size=g.shape) > 0.1))  # 10 % of the surface missing
            labels.append(c)
    return np.stack(grids), np.array(labels)


@pytest.fixture(scope="module")
def data():
    return separable(6, 0), separable(3, 1)


@pytest.fixture(scope="module")
def fg():
    g, y, names = corpus.make_corpus(3, seed=0)
    return pretrain_fg(g, y, names, config=TrainConfig(epochs=3, min_steps=0)).module


def test_shapes_of_the_paper_architectures():
    x = torch.zeros(2, 1, 30, 30, 30)
    fg = FG(10)
    assert fg.features(x).shape == (2, 128) and fg(x).shape == (2, 10)
    assert [type(m).__name__ for m in fg.children()][:3] == ["Conv3d", "Conv3d", "MaxPool3d"]
    assert fg.conv1.kernel_size == (5, 5, 5) and fg.conv1.stride == (2, 2, 2)
    assert fg.conv1.out_channels == fg.conv2.out_channels == 32
    ol = OLE2E(5)
    assert ol.features(x).shape == (2, 32) and ol(x).shape == (2, 5)
    assert ol.conv.out_channels == 32 and ol.fc2.out_features == 5
    assert isinstance(build_network("ol-e2e", ol.arch), OLE2E)
    with pytest.raises(ValueError, match="'resnet'"):
        build_network("resnet", {})


@pytest.mark.parametrize("kind", ["ol-e2e", "fg-ol", "fg"])
def test_each_network_learns_a_separable_problem(kind, data, fg):
    (x, y), (xt, yt) = data
    model = train_classifier(kind, x, y, list(KINDS), fg=fg,
                             config=FAST if kind == "ol-e2e" else TrainConfig(
                                     seed=0, input_frame="gripper"))
    pred = model.predict(xt)
    acc = np.mean(np.array(pred.labels) == np.array(KINDS)[yt])
    assert acc >= 8 / 9, (kind, pred.labels)
    assert model.metrics["train_seconds"] < 10 and model.metrics["num_scans"] == len(x)
    assert pred.probabilities.shape == (len(xt), 3)


def test_training_is_deterministic_for_a_seed(data, fg):
    (x, y), (xt, _) = data
    for kind in ("ol-e2e", "fg-ol"):
        one = TrainConfig(epochs=10, min_steps=40, seed=0, threads=1)
        a, b = (train_classifier(kind, x, y, list(KINDS), fg=fg, config=one)
                for _ in range(2))
        for (ka, va), (_, vb) in zip(a.module.state_dict().items(),
                                     b.module.state_dict().items()):
            assert torch.equal(va, vb), (kind, ka)
        c = train_classifier(kind, x, y, list(KINDS), fg=fg,
                             config=TrainConfig(epochs=10, min_steps=40, threads=1, seed=1))
        assert not torch.equal(a.module.state_dict()["head.weight" if kind == "fg-ol"
                                                     else "fc2.weight"],
                               c.module.state_dict()["head.weight" if kind == "fg-ol"
                                                     else "fc2.weight"])


def test_fg_is_not_changed_by_training_on_top_of_it(data, fg):
    (x, y), _ = data
    before = {k: v.clone() for k, v in fg.state_dict().items()}
    train_classifier("fg-ol", x, y, list(KINDS), fg=fg, config=FAST)
    assert all(torch.equal(before[k], v) for k, v in fg.state_dict().items())


def test_training_names_bad_inputs(data):
    (x, y), _ = data
    with pytest.raises(ValueError, match="pretrained FG"):
        train_classifier("fg-ol", x, y, list(KINDS))
    with pytest.raises(ValueError, match="'cylinder'"):
        train_classifier("ol-e2e", x[y < 2], y[y < 2], list(KINDS))
    with pytest.raises(ValueError, match="at least 2 classes"):
        train_classifier("ol-e2e", x[y == 0], y[y == 0], ["cube"])


def test_grasp_variation_rolls_about_the_closing_axis():
    g = shell("cylinder", [0, 0, 0], 5)
    var = GraspVariation()
    quarter = var.one(g, np.pi / 2, 0, 0)
    # A z-axis cylinder rolled 90 deg about y lies along x: its extent swaps x <-> z.
    ext = lambda a: np.ptp(np.argwhere(a), axis=0)
    assert ext(g)[2] > ext(g)[0] and ext(quarter)[0] > ext(quarter)[2]
    assert abs(int(quarter.sum()) - int(g.sum())) < 0.15 * g.sum()
    np.testing.assert_array_equal(var.one(g, 0.0, 2, 0)[:, :, 2:], g[:, :, :-2])


# --- OFF meshes, the voxelizer and pretraining ---

def test_off_reader_handles_modelnet_quirks(tmp_path):
    f = tmp_path / "quad.off"
    f.write_text("OFF4 1 0\n# a comment\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n")
    v, t = meshes.read_off(f)
    assert v.shape == (4, 3) and t.tolist() == [[0, 1, 2], [0, 2, 3]]
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(meshes.MeshError, match=r"bad.off:6"):
        meshes.read_off(bad)
    (tmp_path / "ply.off").write_text("ply\n")
    with pytest.raises(meshes.MeshError, match="not an OFF file"):
        meshes.read_off(tmp_path / "ply.off")


def test_voxelizer_follows_3d_shapenets_24_plus_padding():
    v, t = meshes.box_mesh([0, 0, 0], [2.0, 1.0, 1.0])
    g = meshes.voxelize_surface(v, t)
    idx = np.argwhere(g)
    assert idx[:, 0].min() == 3 and idx[:, 0].max() == 26   # 24 voxels along the long side
    assert np.ptp(idx[:, 1]) in (11, 12)                      # half as wide
    assert g[15, 15, 15] == 0                                 # a surface, not a solid


def test_modelnet_reader_and_pretraining_on_written_off_files(tmp_path):
    shapes = {"box": lambda s: meshes.box_mesh([0, 0, 0], [1, 1 + s, 2]),
              "pole": lambda s: meshes.cylinder_mesh([0, 0, 0], 0.2 + 0.05 * s, 3)}
    for name, make in shapes.items():
        for split, n in (("train", 4), ("test", 2)):
            for i in range(n):
                meshes.write_off(tmp_path / name / split / f"{name}_{i:04d}.off",
                                 *make(0.1 * i + (split == "test") * 0.05))
    grids, labels, names = meshes.read_modelnet(tmp_path, split="train")
    assert names == ["box", "pole"] and grids.shape == (8, 30, 30, 30)
    model = pretrain_fg(grids, labels, names, config=TrainConfig(epochs=25, min_steps=0))
    tg, ty, _ = meshes.read_modelnet(tmp_path, split="test")
    assert np.all(np.argmax(model.predict(tg).probabilities, 1) == ty)
    with pytest.raises(meshes.MeshError, match="no <class>/train"):
        meshes.read_modelnet(tmp_path / "box" / "train")


def test_procedural_corpus_is_deterministic_and_has_ten_classes():
    a, ya, names = corpus.make_corpus(2, seed=3)
    b, _, _ = corpus.make_corpus(2, seed=3)
    assert len(names) == 10 and a.shape == (20, 30, 30, 30) and np.array_equal(a, b)
    assert all(50 < g.sum() < 5000 for g in a)
