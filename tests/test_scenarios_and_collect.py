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
    assert d["complete"] and d["label"] == items[0].label
    assert d["occupancy"].sum() > 50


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
