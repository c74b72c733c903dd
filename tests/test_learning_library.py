"""The SQLite object library: round trips, crash safety, learning a new category, and the
`kiip learn` / `kiip classify` commands."""

import os
import signal
import subprocess
import sys
import textwrap
import types

import numpy as np
import pytest
import torch

from kiip_drake.cli import main
from kiip_drake.learning.learn import learn
from kiip_drake.learning.library import LibraryError, ObjectLibrary
from kiip_drake.learning.train import TrainConfig
from kiip_drake.scanfile import save_scan
from tests.test_learning_networks import separable

torch.set_num_threads(2)
FAST = TrainConfig(epochs=10, min_steps=40, seed=0, input_frame="gripper")  # centred shapes
NAMES = ("cube", "sphere", "cylinder")


def scans_of(kind_index, n, seed):
    x, y = separable(n, seed)
    return [{"occupancy": g, "counts": g.astype(np.int32) * 5, "label": NAMES[kind_index],
             "object": f"synthetic {NAMES[kind_index]}"} for g in x[y == kind_index]]


def snapshot(path):
    with ObjectLibrary(path) as lib:
        assert lib.integrity_check() == "ok"
        return lib.categories(), [d["occupancy"].sum() for d in lib.scans()], len(lib.models())


def test_scans_round_trip_and_duplicates_are_skipped(tmp_path):
    with ObjectLibrary(tmp_path / "lib.sqlite") as lib:
        s = scans_of(0, 3, 0)
        assert lib.add_scans("cube", s) == 3 and lib.add_scans("cube", s) == 0
        back = lib.scans()
        assert [d["grasp_index"] for d in back] == [0, 1, 2]
        np.testing.assert_array_equal(back[1]["occupancy"], s[1]["occupancy"])
        np.testing.assert_array_equal(back[1]["counts"], s[1]["counts"])
        assert back[0]["counts"].dtype == np.int32 and lib.categories() == [("cube", 3)]
        with pytest.raises(LibraryError, match="'unknown'"):
            lib.add_scans("unknown", s)


def test_an_exception_inside_a_write_leaves_the_old_library(tmp_path):
    path = tmp_path / "lib.sqlite"
    with ObjectLibrary(path) as lib:
        lib.add_scans("cube", scans_of(0, 2, 0))
    before = snapshot(path)

    def boom(i):
        if i == 2:
            raise RuntimeError("power cut")
    with ObjectLibrary(path) as lib, pytest.raises(RuntimeError, match="power cut"):
        lib.add_scans("sphere", scans_of(1, 4, 1), _after_each=boom)
    assert snapshot(path) == before


def test_a_process_killed_mid_write_leaves_the_old_library_whole(tmp_path):
    path = tmp_path / "lib.sqlite"
    with ObjectLibrary(path) as lib:
        lib.add_scans("cube", scans_of(0, 2, 0))
    before = snapshot(path)
    # The child writes scans in one transaction and is SIGKILLed by itself after the third.
    child = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {os.getcwd()!r})
        from kiip_drake.learning.library import ObjectLibrary
        from tests.test_learning_library import scans_of
        lib = ObjectLibrary({str(path)!r})
        def die(i):
            if i == 3:
                os.kill(os.getpid(), signal.SIGKILL)
        lib.add_scans("sphere", scans_of(1, 6, 1), _after_each=die)
    """)
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr.decode()
    assert snapshot(path) == before


def test_a_process_killed_at_a_random_moment_leaves_whole_categories(tmp_path):
    path = tmp_path / "lib.sqlite"
    child = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.getcwd()!r})
        from kiip_drake.learning.library import ObjectLibrary
        from tests.test_learning_library import scans_of
        lib = ObjectLibrary({str(path)!r})
        s = scans_of(2, 5, 2)
        print("ready", flush=True)
        for i in range(100000):
            lib.add_scans(f"c{{i}}", s)
    """)
    p = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE)
    assert p.stdout.readline().strip() == b"ready"
    import time
    time.sleep(1.5)
    p.kill()
    p.wait()
    cats, _, _ = snapshot(path)
    assert len(cats) >= 1 and all(n == 5 for _, n in cats), cats


def test_a_new_category_is_recognized_after_retraining(tmp_path):
    with ObjectLibrary(tmp_path / "lib.sqlite") as lib:
        r = learn(lib, "cube", scans_of(0, 12, 0), config=FAST)
        assert r.model is None and r.added == 12
        r = learn(lib, "sphere", scans_of(1, 12, 0), config=FAST)
        assert r.model.class_names == ["cube", "sphere"]
        cylinder = np.stack([d["occupancy"] for d in scans_of(2, 4, 99)])  # new instances
        before = lib.latest_model().predict(cylinder)
        assert before.unknown.all()   # not a category yet: "unknown"
        r = learn(lib, "cylinder", scans_of(2, 12, 0), config=FAST)
        assert r.model.class_names == ["cube", "cylinder", "sphere"]
        after = lib.latest_model().predict(cylinder)
        assert after.answers().count("cylinder") >= 3, after.answers()
        assert [m["num_scans"] for m in lib.models()] == [24, 36]


def write_scan_files(folder, kind_index, n, seed):
    paths = []
    for i, d in enumerate(scans_of(kind_index, n, seed)):
        r = types.SimpleNamespace(
            occupancy=d["occupancy"], counts=d["counts"], voxel_size_m=0.1 / 30,
            grid_origin_G=np.array([-0.05, -0.05, 0.0]), X_GO=None, object=d["object"],
            label=d["label"], wrist_poses=np.zeros((20, 2)), stamps=np.arange(20.0),
            complete=True, faults=[], protocol_digest="test")
        paths.append(save_scan(folder / f"{d['label']}_{seed}_{i}.npz", r))
    return paths


def test_kiip_learn_and_classify_commands(tmp_path, capsys):
    lib = str(tmp_path / "lib.sqlite")
    for k, name in enumerate(NAMES[:2]):
        assert main(["learn", "--label", name, "--library", lib,
                     *map(str, write_scan_files(tmp_path / "train", k, 6, 0))]) == 0
    out = capsys.readouterr().out
    assert "categories: cube (6), sphere (6)" in out and "retrained ol-e2e on 12 scans" in out
    tests = write_scan_files(tmp_path / "test", 0, 2, 7) + write_scan_files(tmp_path / "test",
                                                                            2, 2, 7)
    os.environ["KIIP_LIBRARY"] = lib
    try:
        assert main(["classify", *map(str, tests)]) == 0
    finally:
        del os.environ["KIIP_LIBRARY"]
    lines = capsys.readouterr().out.strip().splitlines()
    answers = [ln.split(": ", 1)[1].split()[0] for ln in lines]
    assert answers == ["cube", "cube", "unknown", "unknown"], lines
    assert main(["classify", "--library", str(tmp_path / "absent.sqlite"), str(tests[0])]) == 2
    assert "no object library here yet" in capsys.readouterr().err
    assert not (tmp_path / "absent.sqlite").exists()   # classify never creates a library
    with ObjectLibrary(tmp_path / "one.sqlite") as one:
        one.add_scans("cube", scans_of(0, 2, 0))
    assert main(["classify", "--library", str(tmp_path / "one.sqlite"), str(tests[0])]) == 2
    assert "no trained model yet" in capsys.readouterr().err
