"""Shipped scenarios (smoke tests), a malformed scenario, and ``kiip collect``: deterministic
across backends and worker counts, resumable after a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kiip_drake.config import ConfigError
from kiip_drake.dataset import collect, load_dataset, plan, scan_item
from kiip_drake.scanfile import load_scan
from kiip_drake.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted((ROOT / "scenarios").glob("*.yaml"))
TINY = """
description: tiny
seed: 3
grasps_per_object: 2
objects:
  - name: lego/tower
  - name: box:0.04,0.03,0.05
    grasps: 3
protocol: {roll_count: 3, pitch_poses_deg: [[0, 40]]}
"""


def test_the_three_required_scenarios_ship():
    names = {p.name for p in SHIPPED}
    assert {"household_learn.yaml", "lego_learn.yaml", "lego_clutter.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_scenario_smoke(path, tmp_path):
    """Loads, validates, plans, and runs the scenario's first scan for real."""
    scenario = load_scenario(path)
    items = plan(scenario)
    assert len(items) == sum(scenario.grasps_of(e) for e in scenario.objects)
    assert len({it.relpath for it in items}) == len(items)
    rel = scan_item(items[0], _yaml(scenario), str(tmp_path))
    d = load_scan(tmp_path / rel)
    assert d["label"] == items[0].label
    assert d["occupancy"].sum() > 50
    # A top-down grasp holds a small structure at the fingertips, where it hides behind them
    # in more views than the protocol's max_empty_views: such a scan is marked incomplete and
    # still learned from (pile_learning.usable_training_scans, as kiip demo does).
    from kiip_drake.learning.pile_learning import usable_training_scans
    assert d["complete"] or (scenario.grasp_selection == "top-down"
                             and usable_training_scans([d]))


def _yaml(scenario):
    from pydrake.common.yaml import yaml_dump_typed
    return yaml_dump_typed(scenario)


def test_malformed_scenario_names_the_bad_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("objects:\n  - name: lego/tower\n    grasp: 3\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*'objects'.*\['grasp'\] were unknown"):
        load_scenario(bad)
    bad.write_text("objects:\n  - name: lego/tower\nprotocol: {frames_per_pose: 0}\n")
    with pytest.raises(ConfigError, match="frames_per_pose"):
        load_scenario(bad)


def test_scenario_naming_an_unknown_object_fails(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("objects:\n  - name: household/teapot\n")
    with pytest.raises(ConfigError, match=r"objects\[0\]: unknown object 'household/teapot'"):
        load_scenario(bad)


def scans_of(manifest):
    return [{k: r[k] for k in ("file", "object", "label", "grasp_seed", "noise_seed",
                              "protocol_digest", "sha256")} for r in manifest["scans"]]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.yaml").write_text(TINY)
    scenario = load_scenario(d / "tiny.yaml")
    reference = collect(scenario, d / "reference", workers=1, progress=False)
    return d, scenario, reference


def test_collect_writes_scans_and_manifest(tiny):
    d, scenario, reference = tiny
    rows = reference["scans"]
    assert len(rows) == 5 and all(r["complete"] for r in rows)
    assert [r["label"] for r in rows] == ["lego/tower"] * 2 + ["box:0.04,0.03,0.05"] * 3
    assert len({r["grasp_seed"] for r in rows}) == 5
    scans = load_dataset(d / "reference")
    assert all(s["occupancy"].shape == (30, 30, 30) for s in scans)
    # Running again does nothing and changes nothing.
    again = collect(scenario, d / "reference", workers=1, progress=False)
    assert scans_of(again) == scans_of(reference)


def test_two_workers_give_the_same_dataset(tiny, tmp_path):
    _, scenario, reference = tiny
    assert scans_of(collect(scenario, tmp_path, workers=2, progress=False)) == \
        scans_of(reference)


def test_ray_backend_gives_the_same_manifest(tiny, tmp_path):
    _, scenario, reference = tiny
    got = collect(scenario, tmp_path, workers=2, backend="ray", progress=False)
    assert scans_of(got) == scans_of(reference)


def test_reproduce_on_ray_gives_the_results_of_a_local_run(tiny, tmp_path):
    """`kiip reproduce --backend ray`'s datasets (collected on a local Ray) are the local
    ones, scan for scan, and so are the trained network's results."""
    import numpy as np

    from kiip_drake.commands.reproduce import _dataset
    from kiip_drake.learning.reproduce import reproduce
    from kiip_drake.learning.train import TrainConfig

    d, _, _ = tiny
    quiet = lambda msg: None  # noqa: E731
    runs = {}
    for backend in ("local", "ray"):
        # Seed offset 2 (scenario seed 5; at seed 4 no random grasp of lego/tower fits). The
        # scans are also the test set: what is compared is the two runs, not the accuracy.
        scans = _dataset(d / "tiny.yaml", 2, tmp_path / backend, 2, quiet, backend=backend)
        result = reproduce(scans, scans, [2], networks=["ol-e2e"],
                           config=TrainConfig(seed=0, min_steps=50, threads=1), log=quiet)
        rows = [{k: v for k, v in row.items() if not k.endswith("_seconds")}   # wall times
                for row in result.to_json()["rows"]]
        runs[backend] = (scans, rows)
    (local_scans, local_result), (ray_scans, ray_result) = runs["local"], runs["ray"]
    assert len(local_scans) == 5 and local_result[0]["num_train"] == 4   # 2 grips each
    for a, b in zip(local_scans, ray_scans, strict=True):
        assert (a["label"], a["grasp_index"]) == (b["label"], b["grasp_index"])
        np.testing.assert_array_equal(a["occupancy"], b["occupancy"])
    assert ray_result == local_result


def test_killed_and_resumed_collect_equals_an_uninterrupted_one(tiny, tmp_path):
    d, scenario, reference = tiny
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "kiip_drake.cli", "collect", str(d / "tiny.yaml"),
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and len(list(out.rglob("*.npz"))) < 2:
            time.sleep(0.05)
        assert len(list(out.rglob("*.npz"))) >= 2, "collect made no progress"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not (out / "manifest.json").exists()
    written_before = len(list(out.rglob("*.npz")))
    assert written_before < 5, "the kill came too late to test resuming"
    # Resume: finishes the rest; no duplicates, no temporaries, same bytes as uninterrupted.
    got = collect(scenario, out, workers=1, progress=False)
    assert scans_of(got) == scans_of(reference)
    assert len(list(out.rglob("*.npz"))) == 5
    assert not list(out.rglob("*.tmp"))
    assert json.loads((out / "manifest.json").read_text())["scans"] == got["scans"]


def test_long_collect_replaces_its_worker_processes_without_stalling(tmp_path):
    """More scans than SCANS_PER_WORKER_PROCESS go through worker processes that are replaced
    (pydrake never frees a Diagram with Python systems); a replacement must not deadlock, so
    the run is a subprocess with a time limit."""
    from kiip_drake.dataset import SCANS_PER_WORKER_PROCESS
    n = SCANS_PER_WORKER_PROCESS + 2
    (tmp_path / "many.yaml").write_text(
        f"seed: 5\ngrasps_per_object: {n}\nobjects:\n  - name: box:0.04,0.03,0.05\n"
        "protocol: {roll_count: 2, pitch_poses_deg: []}\n")
    subprocess.run([sys.executable, "-m", "kiip_drake.cli", "collect",
                    str(tmp_path / "many.yaml"), "--out", str(tmp_path / "out")],
                   check=True, timeout=300, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert len(manifest["scans"]) == n and all(r["complete"] for r in manifest["scans"])


# --- top-down grasps (objects picked off a table, as the pile episode holds them) -----------

def test_resting_poses_of_a_box_and_a_flat_cross():
    import numpy as np

    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.objects.grasp import resting_poses
    from kiip_drake.objects.spec import parse_object_spec

    poses = resting_poses(parse_object_spec("box:0.05,0.03,0.07"))
    downs = np.array([d for d, _ in poses])
    weights = np.array([w for _, w in poses])
    assert len(poses) == 6 and np.isclose(weights.sum(), 1.0)
    # Six face normals; the broadest faces (5 x 7 cm, normal +-y) are the likeliest.
    assert np.allclose(np.sort(np.abs(downs).max(axis=1)), 1.0, atol=1e-6)
    assert np.allclose(np.abs(downs[:2]), [0, 1, 0], atol=1e-6)
    assert weights[0] > 2 * weights[2]
    # A LEGO cross (48 x 48 x 21 mm) lies flat, hardly ever on the tips of its arms.
    cross = resting_poses(get_object("lego/cross"))
    flat = sum(w for d, w in cross if abs(d[2]) > 0.99)
    assert flat > 0.9


def test_top_down_grasp_holds_a_resting_object_from_above_at_the_fingertips():
    import numpy as np

    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.objects.grasp import (TopDownSettings, fingertip_z_G, resting_poses,
                                          sample_top_down_grasp)
    from kiip_drake.robot import HsrKinematics

    kin = HsrKinematics()
    s = TopDownSettings.from_pile()
    for name in ("lego/cross", "lego/tower", "box:0.05,0.03,0.07"):
        obj = get_object(name)
        downs = [d for d, _ in resting_poses(obj)]
        P = obj.sample_surface_O(0.002)
        for seed in range(4):
            g = sample_top_down_grasp(obj, kin, np.random.default_rng(seed))
            X = g.X_GO.GetAsMatrix4()
            p_G = P @ X[:3, :3].T + X[:3, 3]
            # The object rests on one of its resting faces, approached from above (+z_G is
            # down, so the face's outward normal points along +z_G), tilted by <= max tilt.
            down_G = X[:3, :3] @ np.array(downs).T
            assert np.degrees(np.arccos(np.max(down_G[2]))) <= s.max_tilt_deg + 1.5
            # The fingertips stay above the table (its plane: the object's far side in G).
            table_z = p_G[:, 2].max()
            tip = fingertip_z_G(kin, g.hand_motor_rad)
            assert table_z - tip > s.tip_above_table_m - 0.006, (name, seed)
            # Nothing of the object is behind the palm, and the pads close on its width.
            assert p_G[:, 2].min() > 0.02
            slab = p_G[np.abs(p_G[:, 0]) <= s.slab_half_width_m, 1]
            assert abs(g.width_m - np.ptp(slab)) < 0.003, (name, seed)


def test_grasp_selection_modes_plan_their_own_files():
    import dataclasses as dc

    from kiip_drake.scenario import GRASP_SELECTIONS, grasp_kind

    assert grasp_kind("top-down", 3) == ("top-down", None)
    assert grasp_kind("random", 3) == ("random", None)
    assert grasp_kind("spread", 3) == ("spread", 3)
    scenario = load_scenario(ROOT / "scenarios" / "lego_learn.yaml")
    paths = {sel: [it.relpath for it in plan(dc.replace(scenario, grasp_selection=sel))]
             for sel in GRASP_SELECTIONS}
    flat = [p for v in paths.values() for p in v]
    assert len(set(flat)) == len(flat)       # no folder mixes up two selections
    assert paths["top-down"][0].endswith("__g000t.npz")


def test_top_down_scan_item_runs(tmp_path):
    """A top-down training scan, end to end (short protocol): the LEGO cross held at the
    fingertips sits at the crop's far end, as in the pile episode's scans."""
    import numpy as np

    (tmp_path / "td.yaml").write_text(
        "seed: 2\ngrasps_per_object: 1\ngrasp_selection: top-down\n"
        "objects:\n  - name: lego/cross\nprotocol: {roll_count: 4, pitch_poses_deg: []}\n")
    scenario = load_scenario(tmp_path / "td.yaml")
    item = plan(scenario)[0]
    d = load_scan(tmp_path / scan_item(item, _yaml(scenario), str(tmp_path)))
    occ = np.argwhere(d["occupancy"])
    assert len(occ) > 50
    assert np.median(occ[:, 2]) > 20      # k: the far third of the 30-voxel crop


def test_demo_learns_from_top_down_grasps_and_keeps_scans_hidden_behind_the_fingers(
        monkeypatch, tmp_path):
    """kiip demo trains on grasps like the pile's (top-down), and keeps a scan that a fault
    marked incomplete when it still holds an object (a small structure at the fingertips
    hides behind the fingers in some views; the pile episode classifies such scans)."""
    import numpy as np

    import kiip_drake.dataset as dataset
    from kiip_drake.learning import pile_learning as demo

    seen = {}

    def fake_collect(scenario, out_dir, **kw):
        seen["scenario"] = scenario

    def scan(complete, voxels):
        occ = np.zeros((30, 30, 30), np.uint8)
        occ.reshape(-1)[:voxels] = 1
        return dict(complete=complete, occupancy=occ, label="x")

    scans = [scan(True, 200), scan(False, 80), scan(False, 3)]
    monkeypatch.setattr(dataset, "collect", fake_collect)
    monkeypatch.setattr(dataset, "load_dataset", lambda path: scans)

    class Model:
        class_names, input_frame = ["x"], "canonical"
        metrics = dict(train_seconds=0.0, train_accuracy=1.0)

    def fake_fit(s, threads=None):
        seen.update(fit=s, threads=threads)
        return s, Model()

    monkeypatch.setattr(demo, "fit_classifier", fake_fit)
    monkeypatch.setattr(demo, "collect", fake_collect)
    monkeypatch.setattr(demo, "load_dataset", lambda path: scans)
    _, info = demo.learn(demo.LEARN, tmp_path, scans_per_object=3, log=None)
    assert seen["scenario"].grasp_selection == "top-down" == info["grasp_selection"]
    assert seen["scenario"].grasps_per_object == 3
    assert [int(d["occupancy"].sum()) for d in seen["fit"]] == [200, 80]
    assert seen["threads"] == 1                         # PILE_TRAINING_THREADS: as
    assert demo.PILE_TRAINING_THREADS == 1              # benchmarks/pile.py trains
    demo.learn(demo.LEARN, tmp_path, scans_per_object=3, log=None, threads=None)
    assert seen["threads"] is None                      # train.auto_threads
    _, info = demo.learn(demo.LEARN, tmp_path, log=None, grasp_selection=None)
    assert info["grasp_selection"] == "spread"          # the scenario's own
    assert seen["scenario"].protocol.crop_center_G_m == [0.0, 0.0, 0.05]   # lego_learn's own
    # With the pile's protocol the training scans are made with the pile's crop.
    from kiip_drake.scenario import load_scenario
    pile = load_scenario(demo.PILE).protocol
    demo.learn(demo.LEARN, tmp_path, log=None, protocol=pile)
    assert seen["scenario"].protocol == pile and pile.crop_center_G_m == [0.0, 0.0, 0.08]


def test_the_pile_training_scenario_scans_as_the_pile_does():
    # lego_learn_pile.yaml is what kiip demo collects (learn() on lego_learn.yaml with the
    # pile's protocol and top-down grasps): a checkpoint trained on it passes kiip run's crop
    # check on lego_clutter.yaml.
    from kiip_drake.learning.crop import check_crop, crop_of_protocol
    from kiip_drake.learning.pile_learning import learning_scenario

    root = Path(__file__).resolve().parent.parent / "scenarios"
    pile, train = (load_scenario(root / n) for n in ("lego_clutter.yaml", "lego_learn_pile.yaml"))
    demo = learning_scenario(root / "lego_learn.yaml", 8, protocol=pile.protocol)
    assert train.protocol == pile.protocol == demo.protocol
    assert train.grasp_selection == demo.grasp_selection == "top-down"
    assert [o.name for o in train.objects] == [o.name for o in demo.objects]
    check_crop(crop_of_protocol(train.protocol), pile.protocol, "lego_learn_pile")
