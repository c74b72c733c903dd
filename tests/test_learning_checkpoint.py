"""Checkpoints load without running code; bad ones are refused naming the file; the Classifier
system loads one and reports unknown objects."""

import os
import pickle
import zipfile

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue

from kiip_drake.learning.checkpoint import (CheckpointError, checkpoint_bytes, load_checkpoint,
                                            save_checkpoint)
from kiip_drake.learning.train import TrainConfig, train_classifier
from kiip_drake.systems.classifier import Classifier
from tests.test_learning_networks import KINDS, separable, shell

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def model():
    x, y = separable(6, 0)
    return train_classifier("ol-e2e", x, y, list(KINDS),
                            config=TrainConfig(epochs=10, min_steps=150, seed=0,
                                               input_frame="gripper"))


def test_round_trip_keeps_weights_classes_and_detector(model, tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", model)
    back = load_checkpoint(path)
    assert back.kind == "ol-e2e" and back.class_names == list(KINDS)
    x, _ = separable(2, 5)
    a, b = model.predict(x), back.predict(x)
    np.testing.assert_allclose(a.probabilities, b.probabilities)
    np.testing.assert_array_equal(a.unknown, b.unknown)
    assert back.metrics["num_scans"] == 18


class Evil:
    def __reduce__(self):
        return (os.system, ("touch EVIL_RAN",))


def test_a_checkpoint_carrying_pickled_objects_is_refused_and_not_run(model, tmp_path,
                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    whole = tmp_path / "whole_module.pt"
    torch.save(model.module, whole)              # a pickled nn.Module: code on load
    evil = tmp_path / "evil.pt"
    torch.save({"format": "kiip-model", "payload": Evil()}, evil)
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(Evil()))        # not even a torch zip
    for f in (whole, evil, raw):
        with pytest.raises(CheckpointError, match=f"{f.name}.*(pickled Python objects|corrupt)"):
            load_checkpoint(f)
    assert not (tmp_path / "EVIL_RAN").exists()
    with pytest.raises(CheckpointError, match="evil.pt: refused: the checkpoint carries pickled"):
        load_checkpoint(evil)


def test_truncated_corrupt_and_foreign_checkpoints_are_refused_naming_the_file(model,
                                                                              tmp_path):
    data = checkpoint_bytes(model)
    cases = {"truncated.pt": data[: len(data) // 2], "empty.pt": b"",
             "noise.pt": np.random.default_rng(0).bytes(5000)}
    flipped = bytearray(data)
    with zipfile.ZipFile(__import__("io").BytesIO(data)) as z:
        info = max(z.infolist(), key=lambda i: i.file_size)
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 100
    flipped[start:start + 64] = bytes(64)
    cases["flipped.pt"] = bytes(flipped)
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(CheckpointError, match=name):
            load_checkpoint(tmp_path / name)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt: not a kiip model checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(CheckpointError, match="missing.pt: no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


def test_a_checkpoint_whose_weights_do_not_fit_is_refused(model, tmp_path):
    from kiip_drake.learning.checkpoint import to_payload

    p = to_payload(model)
    p["arch"] = {**p["arch"], "hidden": 64}
    torch.save(p, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="mismatch.pt.*do not fit"):
        load_checkpoint(tmp_path / "mismatch.pt")


def test_classifier_system_from_checkpoint_flags_unknown_objects(model, tmp_path):
    clf = Classifier.FromCheckpoint(save_checkpoint(tmp_path / "m.pt", model))
    ctx = clf.CreateDefaultContext()
    for kind in KINDS:
        clf.occupancy_input.FixValue(ctx, AbstractValue.Make(shell(kind, [1, 0, 1], 7)))
        assert clf.label_output.Eval(ctx) == kind
        assert clf.unknown_output.Eval(ctx)[0] == 0.0
    # Something unlike every known shape: a flat plate and a thin rod.
    plate = np.zeros((30, 30, 30), np.uint8)
    plate[2:28, 2:28, 14] = 1
    clf.occupancy_input.FixValue(ctx, AbstractValue.Make(plate))
    assert clf.unknown_output.Eval(ctx)[0] == 1.0
    assert clf.probabilities_output.Eval(ctx).sum() == pytest.approx(1.0)
    clf.occupancy_input.FixValue(ctx, AbstractValue.Make(np.zeros((30, 30, 30), np.uint8)))
    assert clf.label_output.Eval(ctx) == "" and clf.unknown_output.Eval(ctx)[0] == 0.0
    with pytest.raises(CheckpointError, match="nope.pt"):
        Classifier.FromCheckpoint(tmp_path / "nope.pt")


def test_classifier_without_a_detector_never_says_unknown():
    module = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(27000, 2))
    clf = Classifier(module, ["a", "b"])
    ctx = clf.CreateDefaultContext()
    clf.occupancy_input.FixValue(ctx, AbstractValue.Make(shell("cube", [0, 0, 0])))
    assert clf.unknown_output.Eval(ctx)[0] == 0.0
    with pytest.raises(ValueError, match="features"):
        Classifier(module, ["a", "b"], openset=object())


def test_the_checkpoint_keeps_the_crop_of_its_training_grids_and_refuses_a_malformed_one(
        model, tmp_path):
    import dataclasses as dc

    from kiip_drake.learning.checkpoint import to_payload

    assert load_checkpoint(save_checkpoint(tmp_path / "none.pt", model)).crop is None
    crop = {"grid_origin_G_m": [-0.05, -0.05, 0.03], "voxel_size_m": 0.1 / 30}
    back = load_checkpoint(save_checkpoint(tmp_path / "c.pt", dc.replace(model, crop=crop)))
    assert back.crop == crop
    for bad in ({"grid_origin_G_m": [0.0, 0.0], "voxel_size_m": 0.003},
                {"grid_origin_G_m": [0.0, 0.0, float("nan")], "voxel_size_m": 0.003},
                {"grid_origin_G_m": [0.0, 0.0, 0.0], "voxel_size_m": -1.0},
                {"voxel_size_m": 0.003}):
        p = to_payload(model)
        p["crop"] = bad
        torch.save(p, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match=r"bad.pt.*crop"):
            load_checkpoint(tmp_path / "bad.pt")


def test_crops_of_protocols_and_scans_and_the_check_between_them():
    from kiip_drake.learning.crop import check_crop, crop_of_protocol, crop_of_scans
    from kiip_drake.protocol import KiipProtocol

    paper = KiipProtocol()
    pile = KiipProtocol(crop_center_G_m=[0.0, 0.0, 0.08])
    assert crop_of_protocol(paper) == {"grid_origin_G_m": [-0.05, -0.05, 0.0],
                                       "voxel_size_m": pytest.approx(0.1 / 30)}
    np.testing.assert_allclose(crop_of_protocol(pile)["grid_origin_G_m"], [-0.05, -0.05, 0.03])
    scans = [dict(grid_origin_G=np.array([-0.05, -0.05, 0.03]), voxel_size=0.1 / 30,
                  path=f"s{i}.npz") for i in range(2)]
    assert crop_of_scans(scans)["grid_origin_G_m"] == [-0.05, -0.05, 0.03]
    check_crop(crop_of_scans(scans), pile, "x")
    check_crop(None, pile, "x")                     # a model that does not know: as is
    with pytest.raises(ValueError, match=r"the model: grids of a crop from \(-5\.0, -5\.0, "
                       r"3\.0\) cm .*3\.33 mm voxels, but .* \(-5\.0, -5\.0, 0\.0\) cm"):
        check_crop(crop_of_scans(scans), paper, "the model")
    scans[1]["voxel_size"] = 0.004
    with pytest.raises(ValueError, match=r"scans of different crops: s0.npz .* s1.npz .*4\.00"):
        crop_of_scans(scans)
