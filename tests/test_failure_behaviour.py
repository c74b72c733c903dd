"""Bad input, one table per command: each case must stop with a non-zero exit code and a
message that names the bad value, before any work, and leave the files on disk unchanged. Then
scenarios checked before work, and SIGINT / SIGTERM as a clean stop (README "Failure
behaviour")."""

import hashlib
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from kiip_drake.cli import main
from kiip_drake.config import ConfigError
from kiip_drake.interrupts import Interrupted, interrupts_as_exceptions, temporary_directory
from kiip_drake.scanfile import save_scan
from kiip_drake.scenario import load_scenario


def _scan(path, *, occupied=True, complete=True, label="cube"):
    occ = np.zeros((30,) * 3, np.uint8)
    if occupied:
        occ[10:20, 10:20, 10:20] = 1
    r = types.SimpleNamespace(
        occupancy=occ, counts=occ.astype(np.int32) * 5, voxel_size_m=0.1 / 30,
        grid_origin_G=np.array([-0.05, -0.05, 0.0]), X_GO=None, object="box:0.03,0.03,0.03",
        label=label, wrist_poses=np.zeros((20 if complete else 3, 2)),
        stamps=np.arange(20.0 if complete else 3.0), complete=complete,
        faults=[] if complete else ["scan stopped after 3 of 20 views"], protocol_digest="t")
    return save_scan(path, r)


@pytest.fixture
def ws(tmp_path, monkeypatch):
    """A working folder with the things the tables refer to; the current directory."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("KIIP_LIBRARY", str(tmp_path / "default_library.sqlite"))
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile.npz").write_bytes(b"precious bytes")
    _scan(tmp_path / "good.npz")
    _scan(tmp_path / "good2.npz", label="ball")
    _scan(tmp_path / "empty.npz", occupied=False)
    _scan(tmp_path / "cut.npz", complete=False)
    db = sqlite3.connect(tmp_path / "foreign.sqlite")
    db.execute("CREATE TABLE invoices (amount REAL)")
    db.commit()
    db.close()
    (tmp_path / "scenario.yaml").write_text("objects:\n  - name: box:0.04,0.03,0.05\n")
    (tmp_path / "lcm.yaml").write_text("objects:\n  - name: box:0.04,0.03,0.05\n"
                                       "station: !Lcm {}\n")
    (tmp_path / "negseed.yaml").write_text("seed: -3\nobjects:\n  - name: box:0.04,0.03,0.05\n")
    (tmp_path / "noobj.yaml").write_text("objects:\n  - name: teapot/blue\n")
    (tmp_path / "empty.yaml").write_text("# nothing yet\n")
    (tmp_path / "huge.yaml").write_text("grasps_per_object: 1000000000\n"
                                        "objects:\n  - name: box:0.04,0.03,0.05\n")
    (tmp_path / "hugeobj.yaml").write_text("objects:\n  - name: box:0.04,0.03,0.05\n"
                                           "    grasps: 20000\n")
    (tmp_path / "clash.yaml").write_text("objects:\n  - name: box:0.04,0.03,0.05\n"
                                         "    label: a b\n  - name: box:0.04,0.03,0.05\n"
                                         "    label: a_b\n")
    # A dataset folder collected from another scenario (seed 7, a sphere).
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "manifest.json").write_text(
        '{"seed": 0, "protocol_digest": "x", "scans": [{"file": "s/s__g000.npz", '
        '"object": "sphere:0.03", "label": "sphere"}]}')
    (tmp_path / "seed7.yaml").write_text("seed: 7\nobjects:\n  - name: box:0.04,0.03,0.05\n")
    return tmp_path


def tree(root: Path) -> dict:
    """Every file's bytes and every folder's modification time (a file created and removed
    again, such as a write check, changes its folder's)."""
    out = {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest()
                                      if p.is_file() else p.stat().st_mtime_ns)
           for p in sorted(root.rglob("*"))}
    out["."] = root.stat().st_mtime_ns
    return out


def run_cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:       # argparse: bad arguments
        code = e.code
    return code, capsys.readouterr().err


def check_table(ws, capsys, argv, fragment):
    before = tree(ws)
    code, err = run_cli(argv, capsys)
    assert code not in (0, None), (argv, err)
    assert fragment in err, f"{argv}: {fragment!r} not in {err!r}"
    assert "Traceback" not in err
    assert tree(ws) == before, f"{argv} changed the files on disk"


BOX = ["--object", "box:0.05,0.03,0.07"]
SCAN = [
    (["--out", "adir"], "'adir' is an existing folder"),
    (["--out", ""], "path '': expected a file name"),
    (["--out", "afile.npz/x.npz"], "'afile.npz' is not a folder"),
    (["--out", "/proc/kiip/x.npz"], "cannot write in '/proc'"),
    (["--out", "scan.txt"], "'scan.txt': expected a file name ending in .npz"),
    (["--out", "s.npz", "--grasp-seed", "-1"], "'-1'"),
    (["--out", "s.npz", "--noise-seed", "lots"], "'lots'"),
    (["--out", "s.npz", "--html", "adir"], "'adir' is an existing folder"),
    (["--out", "s.npz", "--realtime-rate", "nan"], "'nan': expected a finite number"),
    (["--out", "s.npz", "--meshcat-port", "70000"], "'70000'"),
    (["--out", "s.npz", "--protocol", "missing.yaml"], "missing.yaml"),
    (["--out", "s.npz", "--backend", "lcm", "--gripper-rad", "nan"], "'nan'"),
    (["--out", "s.npz", "--backend", "lcm", "--replay", "nolog.lcm"], "nolog.lcm"),
]


@pytest.mark.parametrize("args, fragment", SCAN, ids=[" ".join(a) for a, _ in SCAN])
def test_scan_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["scan", *BOX, *args], fragment)


COLLECT = [
    (["scenario.yaml", "--out", "d", "--workers", "0"], "'0': expected an integer >= 1"),
    (["scenario.yaml", "--out", "d", "--workers", "-2"], "'-2': expected an integer >= 1"),
    (["scenario.yaml", "--out", "afile.npz"], "'afile.npz' is an existing file"),
    (["scenario.yaml", "--out", "afile.npz/d"], "'afile.npz' is not a folder"),
    (["scenario.yaml", "--out", ""], "path '': expected a folder path"),
    (["lcm.yaml", "--out", "d"], "must be !Sim, not !Lcm"),
    (["negseed.yaml", "--out", "d"], "scenario field 'seed' = -3"),
    (["noobj.yaml", "--out", "d"], "teapot/blue"),
    (["nowhere.yaml", "--out", "d"], "nowhere.yaml"),
    (["empty.yaml", "--out", "d"], "empty.yaml: scenario field 'objects' is empty"),
    (["huge.yaml", "--out", "d"], "'grasps_per_object' = 1000000000: expected an integer in"),
    (["hugeobj.yaml", "--out", "d"], "grasps = 20000, expected an integer in [0, 10000]"),
    (["clash.yaml", "--out", "d"], "would both write 'a_b/box_0.04_0.03_0.05__g000.npz'"),
    (["seed7.yaml", "--out", "data"], "'data' holds another scenario's dataset (1 scans in its "
                                      "manifest.json: seed 0, not 7)"),
    (["scenario.yaml", "--out", "data"], "another protocol"),
    (["scenario.yaml", "--out", "d", "--ray-address", "127.0.0.1:6379"],
     "--ray-address '127.0.0.1:6379': needs --backend ray"),
    (["scenario.yaml", "--out", "d", "--backend", "ray", "--ray-address", "head-node"],
     "--ray-address 'head-node': expected HOST:PORT"),
    (["scenario.yaml", "--out", "d", "--backend", "ray", "--ray-address", "127.0.0.1:1"],
     "--ray-address '127.0.0.1:1': no Ray cluster answers there"),
]


@pytest.mark.parametrize("args, fragment", COLLECT, ids=[" ".join(a) for a, _ in COLLECT])
def test_collect_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["collect", *args], fragment)
    assert not (ws / "d").exists()          # no empty dataset folder


LEARN = [
    (["--label", "box", "empty.npz"], "empty.npz: the scan has no occupied voxel"),
    (["--label", "box", "cut.npz"], "cut.npz: the scan is incomplete (3 views; scan stopped"),
    (["--label", "box", "--allow-incomplete", "cut.npz"], "3 views, fewer than the 10"),
    (["--label", "box", "good.npz", "--library", "adir"], "'adir' is an existing folder"),
    (["--label", "box", "good.npz", "--library", "foreign.sqlite"],
     "foreign.sqlite: not a kiip object library"),
    (["--label", "box", "good.npz", "--library", "afile.npz"],
     "afile.npz: not a kiip object library"),
    (["--label", "", "good.npz"], "bad category name ''"),
    (["--label", "unknown", "good.npz"], "bad category name 'unknown'"),
    (["--label", " box", "good.npz"], "bad category name ' box'"),
    (["--label", "box", "good.npz", "--threads", "0"], "'0'"),
    (["--label", "box", "missing.npz"], "missing.npz: no such scan file"),
    (["--label", "box", "afile.npz"], "afile.npz: not a readable scan file"),
]


@pytest.mark.parametrize("args, fragment", LEARN, ids=[" ".join(a) for a, _ in LEARN])
def test_learn_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["learn", *args], fragment)


TRAIN = [
    (["good.npz", "good2.npz", "empty.npz"], "empty.npz: the scan has no occupied voxel"),
    (["good.npz", "good2.npz", "cut.npz"], "cut.npz: the scan is incomplete"),
    (["good.npz", "good2.npz", "--out", "adir"], "'adir' is an existing folder"),
    (["good.npz", "good2.npz", "--out", "model.txt"], "ending in .pt"),
    (["good.npz", "good2.npz", "--epochs", "0"], "'0'"),
    (["good.npz", "good2.npz", "--seed", "-5"], "'-5'"),
    (["good.npz", "good2.npz", "--network", "fg", "--fg", "nofg.pt"], "'nofg.pt': no such file"),
]


@pytest.mark.parametrize("args, fragment", TRAIN, ids=[" ".join(a) for a, _ in TRAIN])
def test_train_bad_input(ws, capsys, args, fragment):
    out = [] if "--out" in args else ["--out", "m.pt"]
    check_table(ws, capsys, ["train", *args, *out], fragment)


LIBRARY = [
    (["classify", "good.npz", "--library", "foreign.sqlite"], "not a kiip object library"),
    (["classify", "good.npz", "--library", "new.sqlite"], "no object library here yet"),
    (["classify", "good.npz", "--model", "absent.pt"], "absent.pt: no such checkpoint file"),
    (["classify", "good.npz"], "default_library.sqlite: no object library here yet"),
    (["library", "--library", "foreign.sqlite"], "not a kiip object library"),
    (["library", "--library", "afile.npz/lib.sqlite"], "'afile.npz' is not a folder"),
    (["forget", "--label", "box", "--library", "foreign.sqlite"], "not a kiip object library"),
    (["forget", "--label", "box", "--library", "new.sqlite"], "no object library here yet"),
    (["forget", "--scan-id", "0", "--library", "new.sqlite"], "'0'"),
]


@pytest.mark.parametrize("argv, fragment", LIBRARY, ids=[" ".join(a) for a, _ in LIBRARY])
def test_library_commands_bad_input(ws, capsys, argv, fragment):
    check_table(ws, capsys, argv, fragment)


SIM_ROBOT = [
    (["--fault", "depth-drop:1.5"], "'depth-drop:1.5': value '1.5': expected a number <= 1.0"),
    (["--fault", "depth-drop:-0.1"], "'depth-drop:-0.1'"),
    (["--fault", "depth-stop:nan"], "'depth-stop:nan': value 'nan': expected a finite number"),
    (["--fault", "depth-stop:-1"], "'depth-stop:-1'"),
    (["--fault", "depth-size:0x0"], "'depth-size:0x0': value '0': expected an integer >= 1"),
    (["--fault", "depth-size:640"], "'depth-size:640': expected depth-size:WxH"),
    (["--fault", "joint-stale:inf"], "'joint-stale:inf'"),
    (["--fault", "arm-jitter:0"], "'arm-jitter:0'"),
    (["--fault", "depth-blur:3"], "'depth-blur:3': unknown fault"),
    (["--fault", "arm-stuck:yes"], "'arm-stuck:yes': unknown fault"),
    (["--duration-s", "0"], "'0'"),
    (["--grasp-seed", "-1"], "'-1'"),
]


@pytest.mark.parametrize("args, fragment", SIM_ROBOT, ids=[" ".join(a) for a, _ in SIM_ROBOT])
def test_sim_robot_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["sim-robot", "--lcm", *BOX, *args], fragment)


OTHERS = [
    (["plot", "good.npz", "--out", "adir"], "'adir' is an existing folder"),
    (["plot", "good.npz", "--out", "g.jpg"], "ending in .png"),
    (["plot", "absent.npz", "--out", "g.png"], "'absent.npz': no such file"),
    (["plot", "good.npz", "--out", "g.png", "--wait-ms", "-5"], "'-5'"),
    (["plot", "good.npz", "--out", "g.png", "--size", "0x0"], "'0x0': size '0'"),
    (["plot", "good.npz", "--out", "g.png", "--size", "big"], "'big': expected WxH"),
    (["pretrain", "--per-class", "0"], "'0'"),
    (["pretrain", "--out", "adir"], "'adir' is an existing folder"),
    (["evaluate", "--model", "absent.pt", "good.npz"], "'absent.pt': no such file"),
    (["evaluate", "--train", "good.npz", "--test", "good.npz", "--grips", "1,0"],
     "--grips '1,0': entry '0': expected an integer >= 1"),
    (["evaluate", "--train", "good.npz", "--test", "good.npz", "--out", "afile.npz"],
     "'afile.npz' is an existing file"),
    (["reproduce", "lego", "--workers", "0"], "'0'"),
    (["reproduce", "lego", "--json", "adir"], "'adir' is an existing folder"),
    (["reproduce", "lego", "--data", "afile.npz"], "'afile.npz' is an existing file"),
    (["reproduce", "lego", "--seed", "-1"], "'-1'"),
]


@pytest.mark.parametrize("argv, fragment", OTHERS, ids=[" ".join(a) for a, _ in OTHERS])
def test_other_commands_bad_input(ws, capsys, argv, fragment):
    check_table(ws, capsys, argv, fragment)


PILE_SCENARIO = str(Path(__file__).resolve().parent.parent / "scenarios" / "lego_clutter.yaml")
RUN = [
    (["missing.yaml"], "'missing.yaml': no such file"),
    (["scenario.yaml"], "has no 'pile:' section"),
    ([PILE_SCENARIO, "--json", "adir"], "'adir' is an existing folder"),
    ([PILE_SCENARIO, "--json", "report.txt"], "ending in .json"),
    ([PILE_SCENARIO, "--seed", "-1"], "'-1'"),
    ([PILE_SCENARIO, "--scans-per-object", "0"], "'0'"),
    ([PILE_SCENARIO, "--model", "afile.npz"], "afile.npz"),
    ([PILE_SCENARIO, "--model", "absent.pt"], "'absent.pt': no such file"),
    ([PILE_SCENARIO, "--html", "afile.npz/x.html"], "'afile.npz' is not a folder"),
]
DEMO = [
    (["--data", "afile.npz"], "'afile.npz' is an existing file"),
    (["--workers", "0"], "'0'"),
    (["--seed", "x"], "'x'"),
    (["--json", "adir"], "'adir' is an existing folder"),
    (["--realtime-rate", "inf"], "'inf': expected a finite number"),
    (["--scans-per-object", "100000"], "'100000': expected an integer <= 10000"),
    (["--data", "data"], "'data' holds another scenario's dataset"),
]


@pytest.mark.parametrize("args, fragment", RUN, ids=[" ".join(a)[-40:] for a, _ in RUN])
def test_run_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["run", *args], fragment)


def test_run_refuses_a_model_of_another_crop_before_the_robot_moves(ws, capsys):
    # A network trained on the paper's crop (its checkpoint records it) cannot judge the
    # pile's grids (scenarios/lego_clutter.yaml moves the crop 3 cm out).
    from kiip_drake.learning.checkpoint import save_checkpoint
    from kiip_drake.learning.model import TrainedModel
    from kiip_drake.learning.networks import OLE2E

    model = TrainedModel("ol-e2e", OLE2E(2), ["lego/tower", "lego/ell"],
                         crop={"grid_origin_G_m": [-0.05, -0.05, 0.0], "voxel_size_m": 0.1 / 30})
    save_checkpoint(ws / "paper_crop.pt", model)
    check_table(ws, capsys, ["run", PILE_SCENARIO, "--model", "paper_crop.pt"],
                "the model's training scans: grids of a crop from (-5.0, -5.0, 0.0) cm")


@pytest.mark.parametrize("args, fragment", DEMO, ids=[" ".join(a) for a, _ in DEMO])
def test_demo_bad_input(ws, capsys, args, fragment):
    check_table(ws, capsys, ["demo", *args], fragment)


def test_dataset_and_scenario_arguments_are_checked_while_parsing(ws):
    """The validators behind --train-data and --learn style options, and load_dataset's
    errors on a folder that is not a dataset."""
    import argparse

    from kiip_drake.dataset import load_dataset
    from kiip_drake.scanfile import ScanFileError
    from kiip_drake.scenario import scenario_arg
    from kiip_drake.validate import dataset_dir_arg

    p = argparse.ArgumentParser(exit_on_error=False)
    p.add_argument("--data", type=dataset_dir_arg)
    p.add_argument("--learn", type=scenario_arg)
    for argv, fragment in ((["--data", "nothere"], "'nothere': no such dataset folder"),
                           (["--data", "adir"], "'adir': no manifest.json in it"),
                           (["--data", "afile.npz"], "'afile.npz' is a file"),
                           (["--learn", "negseed.yaml"], "scenario field 'seed' = -3"),
                           (["--learn", "nothere.yaml"], "nothere.yaml: cannot read")):
        with pytest.raises(argparse.ArgumentError, match=re.escape(fragment)):
            p.parse_args(argv)
    assert p.parse_args(["--learn", "scenario.yaml"]).learn == Path("scenario.yaml")
    with pytest.raises(ScanFileError, match="nothere: no such dataset folder"):
        load_dataset(ws / "nothere")
    with pytest.raises(ScanFileError, match="adir: not a kiip dataset folder"):
        load_dataset(ws / "adir")
    (ws / "adir" / "manifest.json").write_text("{\"scans\": [{}]}")
    with pytest.raises(ScanFileError, match="not a readable dataset manifest"):
        load_dataset(ws / "adir")


def test_kiip_without_arguments_prints_help_and_does_not_start_the_demo(capsys, monkeypatch):
    import kiip_drake.commands.demo as demo
    monkeypatch.setattr(demo, "run", lambda args: pytest.fail("kiip started the demo"))
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: kiip") and "demo" in out and "scan" in out


# --- scenarios are complete and checked before any work ------------------------------------

def test_a_relative_yaml_object_path_is_resolved_against_the_scenario(tmp_path, monkeypatch):
    folder = tmp_path / "experiment"
    (folder / "objects").mkdir(parents=True)
    (folder / "objects" / "peg.yaml").write_text(
        "name: peg\nparts:\n  - box: [0.04, 0.02, 0.03]\n")
    (folder / "s.yaml").write_text("objects:\n  - name: objects/peg.yaml\n")
    monkeypatch.chdir(tmp_path)          # not the scenario's folder
    scenario = load_scenario(folder / "s.yaml")
    assert Path(scenario.objects[0].name) == folder / "objects" / "peg.yaml"
    (folder / "bad.yaml").write_text("objects:\n  - name: objects/nothere.yaml\n")
    with pytest.raises(ConfigError, match="nothere.yaml"):
        load_scenario(folder / "bad.yaml")


def test_a_negative_seed_names_the_field(tmp_path):
    (tmp_path / "s.yaml").write_text("seed: -3\nobjects:\n  - name: lego/tower\n")
    with pytest.raises(ConfigError, match=r"s.yaml: scenario field 'seed' = -3: expected an "
                                          r"integer in \[0, "):
        load_scenario(tmp_path / "s.yaml")


def test_collect_removes_the_folder_it_created_when_it_fails_before_any_scan(tmp_path,
                                                                            monkeypatch):
    import kiip_drake.dataset as dataset
    scenario = load_scenario(_write(tmp_path / "s.yaml", "objects:\n  - name: lego/tower\n"))

    def boom(*args):
        raise RuntimeError("the simulator broke")
    monkeypatch.setattr(dataset, "scan_item", boom)
    with pytest.raises(RuntimeError, match="the simulator broke"):
        dataset.collect(scenario, tmp_path / "new" / "data", progress=False)
    assert not (tmp_path / "new" / "data").exists()
    with pytest.raises(ValueError, match="workers = 0"):
        dataset.collect(scenario, tmp_path / "data", workers=0, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new", "s.yaml"]


def test_a_dataset_folder_is_resumed_only_by_the_scenario_that_made_it(tmp_path):
    """Another object list would drop the old scans from the manifest; the same objects with
    fewer grasps keep every file (and a later run with more grasps resumes them)."""
    import json

    from kiip_drake.dataset import check_collectable
    box = load_scenario(_write(tmp_path / "box.yaml", "objects:\n  - name: box:0.04,0.03,0.05\n"))
    (tmp_path / "data").mkdir()
    rows = [{"file": f"box/box__g{k:03d}.npz", "object": "box:0.04,0.03,0.05",
             "label": "box:0.04,0.03,0.05"} for k in range(12)]
    manifest = {"seed": 0, "protocol_digest": box.protocol.digest(), "scans": rows}
    (tmp_path / "data" / "manifest.json").write_text(json.dumps(manifest))
    check_collectable(box, tmp_path / "data")              # 8 of its 12 grasps: resumable
    sphere = load_scenario(_write(tmp_path / "sphere.yaml", "objects:\n  - name: sphere:0.03\n"))
    with pytest.raises(ValueError, match=r"'.*data' holds another scenario's dataset \(12 "
                       r"scans .*: 1 object\(s\) that this scenario does not list, e.g. "
                       r"'box:0.04,0.03,0.05'"):
        check_collectable(sphere, tmp_path / "data")
    (tmp_path / "data" / "manifest.json").write_text("{\"scans\": 3}")
    with pytest.raises(ValueError, match="manifest.json is not a readable dataset manifest"):
        check_collectable(box, tmp_path / "data")


def test_collect_removes_its_own_temporaries_and_nothing_else(tmp_path):
    from kiip_drake.dataset import _remove_own_temporaries, plan
    scenario = load_scenario(_write(tmp_path / "s.yaml", "grasps_per_object: 2\n"
                                    "objects:\n  - name: box:0.04,0.03,0.05\n"))
    out = tmp_path / "home"
    items = plan(scenario)
    ours = [out / ".manifest.abc.tmp",
            (out / items[1].relpath).with_name(f".{Path(items[1].relpath).name}.x1.tmp")]
    theirs = [out / ".editor.swp.tmp", out / "notes" / ".draft.tmp",
              (out / items[0].relpath).with_name(".someone-else.tmp")]
    for f in ours + theirs:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("x")
    _remove_own_temporaries(out, items)
    assert [f.exists() for f in ours] == [False, False]
    assert all(f.exists() for f in theirs)


def test_collect_starts_no_more_worker_processes_than_scans(monkeypatch):
    import multiprocessing

    import kiip_drake.dataset as dataset
    started = []

    class FakePool:
        def __init__(self, n, **kw):
            started.append(n)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def imap_unordered(self, f, args):
            return [a[0] for a in args]

    monkeypatch.setattr(multiprocessing, "get_context",
                        lambda kind: types.SimpleNamespace(Pool=FakePool))
    done = []
    dataset._run_local(["a", "b", "c"], "", "out", 100000, done.append)
    assert started == [3] and done == ["a", "b", "c"]


def _write(path, text):
    path.write_text(text)
    return path


# --- interrupts ------------------------------------------------------------------------------

def test_a_signal_becomes_an_exception_and_temporary_folders_are_removed():
    with pytest.raises(Interrupted) as e, interrupts_as_exceptions():
        with temporary_directory(prefix="kiip-test-") as folder:
            (folder / "partial.bin").write_bytes(b"x")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
            pytest.fail("no Interrupted")
    assert e.value.exit_code == 143 and str(e.value) == "interrupted by SIGTERM"
    assert not folder.exists()
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL   # the old handler is back


def _kiip(args, cwd, **kw):
    return subprocess.Popen([sys.executable, "-m", "kiip_drake.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_scan_stops_cleanly_on_sigint_and_sigterm(tmp_path, sig):
    work = tmp_path / "work"
    work.mkdir()
    log = tmp_path / "stderr.txt"
    with open(log, "w") as err_file:
        proc = subprocess.Popen([sys.executable, "-m", "kiip_drake.cli", "scan", *BOX,
                                 "--out", "s.npz"], cwd=work, stdout=subprocess.DEVNULL,
                                stderr=err_file)
        try:
            deadline = time.time() + 120   # until the robot is moving: the first view is in
            while time.time() < deadline and "views [#" not in log.read_text() and \
                    proc.poll() is None:
                time.sleep(0.05)
            assert proc.poll() is None, log.read_text()
            proc.send_signal(sig)
            proc.wait(timeout=120)
        finally:
            proc.kill()
    err = log.read_text()
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines()[-1] == f"kiip scan: interrupted by {name}; stopped"
    assert "Traceback" not in err
    assert list(work.iterdir()) == []                  # no scan, no temporary file


def test_collect_with_workers_stops_cleanly_on_sigint(tmp_path):
    (tmp_path / "s.yaml").write_text(
        "grasps_per_object: 4\nobjects:\n  - name: box:0.04,0.03,0.05\n"
        "protocol: {roll_count: 2, pitch_poses_deg: []}\n")
    proc = _kiip(["collect", "s.yaml", "--out", "data", "--workers", "2"], tmp_path,
                 start_new_session=True)
    try:
        # Ctrl-C reaches the whole process group: the parent and its two workers.
        deadline = time.time() + 120
        while time.time() < deadline and not (tmp_path / "data").exists():
            time.sleep(0.05)
        time.sleep(0.5)                      # the workers are starting up
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "kiip collect: interrupted by SIGINT; stopped"
    assert "Traceback" not in err, err
    data = tmp_path / "data"
    assert not list(data.rglob("*.tmp")) if data.exists() else True
    assert not (data / "manifest.json").exists()


def test_kiip_demo_stopped_part_way_leaves_no_temporary_folder(tmp_path):
    """kiip demo collects its training scans into a temporary folder; SIGTERM while it
    collects must remove it (and whatever else the run put in $TMPDIR)."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "kiip_drake.cli", "demo", "--workers", "1"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, TMPDIR=str(tmpdir)))
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list(tmpdir.glob("kiip_demo_*/**/*.npz")) \
                and proc.poll() is None:
            time.sleep(0.1)
        assert proc.poll() is None and list(tmpdir.glob("kiip_demo_*")), proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "kiip demo: interrupted by SIGTERM; stopped"
    assert list(tmpdir.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]


@pytest.mark.parametrize("yaml_text, fragment", [
    ("objects:\n  - name: lego/tower\n    label: unknown\n", "label = 'unknown'"),
    ("objects:\n  - name: lego/tower\n    grasps: -1\n", "grasps = -1"),
    ("grasps_per_object: 0\nobjects:\n  - name: lego/tower\n", "'grasps_per_object' = 0"),
    ("seed: 1.5\nobjects:\n  - name: lego/tower\n", "'seed' has value 1.5"),
    ("objects: []\n", "'objects' is empty"),
    ("grasp_selection: sideways\nobjects:\n  - name: lego/tower\n", "'sideways'"),
])
def test_bad_scenario_fields_are_named(tmp_path, yaml_text, fragment):
    (tmp_path / "s.yaml").write_text(yaml_text)
    with pytest.raises(ConfigError) as e:
        load_scenario(tmp_path / "s.yaml")
    assert fragment in str(e.value) and "s.yaml" in str(e.value)


def test_an_atomic_write_interrupted_keeps_the_old_file(tmp_path, monkeypatch):
    from kiip_drake.atomic import write_text_atomic
    path = write_text_atomic(tmp_path / "report.json", "old")

    def killed(fd):
        raise Interrupted(signal.SIGTERM)
    monkeypatch.setattr(os, "fsync", killed)
    with pytest.raises(Interrupted):
        write_text_atomic(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_kiip_reproduce_stops_cleanly_on_sigterm_while_collecting(tmp_path):
    proc = _kiip(["reproduce", "lego", "--data", "data", "--workers", "1", "--networks",
                  "ol-e2e", "--no-open-set"], tmp_path)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list((tmp_path / "data").glob("*/*/*.npz")) \
                and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "kiip reproduce: interrupted by SIGTERM; stopped"
    assert "Traceback" not in err
    assert not list(tmp_path.rglob("*.tmp"))       # complete scans only: a re-run resumes
    assert not list(tmp_path.rglob("manifest.json"))
