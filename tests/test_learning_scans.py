"""Learning from real simulated scans of three primitives (cube, can, ball; ~2 s per scan, 12
scans made once per module in 2 processes): OL-E2E and the `kiip train` / `kiip evaluate`
commands."""

import numpy as np
import pytest
import torch

from kiip_drake.cli import main
from kiip_drake.learning.datasets import PRIMITIVE_CLASSES, grids_and_labels, make_scans, \
    primitive_jobs
from kiip_drake.learning.train import TrainConfig, train_classifier

torch.set_num_threads(2)
CLASSES = {k: PRIMITIVE_CLASSES[k] for k in ("cube", "can", "ball")}


@pytest.fixture(scope="module")
def scan_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("scans")
    make_scans(primitive_jobs(CLASSES, grasp_seeds=[0, 1, 2]), out_dir=root / "train")
    make_scans(primitive_jobs(CLASSES, grasp_seeds=[100]), out_dir=root / "test")
    return root / "train", root / "test"


def test_ol_e2e_learns_the_primitives_from_three_grasps_each(scan_dirs):
    from kiip_drake.learning.datasets import load_scans

    train, test = (load_scans([d]) for d in scan_dirs)
    x, y, names = grids_and_labels(train)
    model = train_classifier("ol-e2e", x, y, names, config=TrainConfig(seed=0))
    assert model.metrics["train_accuracy"] == 1.0 and model.metrics["train_seconds"] < 30
    pred = model.predict(np.stack([d["occupancy"] for d in test]))
    right = sum(p == d["label"] for p, d in zip(pred.labels, test))
    assert right >= 2, (pred.labels, [d["label"] for d in test])


def test_kiip_train_and_evaluate_commands_on_scan_folders(scan_dirs, tmp_path, capsys):
    train, test = scan_dirs
    ckpt = tmp_path / "ol.pt"
    assert main(["train", str(train), "--out", str(ckpt), "--seed", "0"]) == 0
    out = capsys.readouterr().out
    assert "trained in" in out and "training accuracy 100.0%" in out and ckpt.exists()
    assert main(["evaluate", "--model", str(ckpt), str(test)]) == 0
    out = capsys.readouterr().out
    assert "accuracy" in out and "per-class predictions" in out and "ball" in out
    assert main(["evaluate", "--train", str(train), "--test", str(test), "--grips", "1,3",
                 "--out", str(tmp_path / "table")]) == 0
    table = (tmp_path / "table" / "table.md").read_text()
    assert table.count("| OL-E2E |") == 2 and "1 = ball" in table
    assert main(["train", str(tmp_path / "nowhere"), "--out", str(ckpt)]) == 2
    assert "nowhere: no such scan file or folder" in capsys.readouterr().err
