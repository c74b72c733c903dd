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
    # Read-only commands leave nothing beside the library (no -wal / -shm files).
    assert main(["library", "--library", lib]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.sqlite", "test", "train"]
    capsys.readouterr()
    assert main(["classify", "--library", str(tmp_path / "absent.sqlite"), str(tests[0])]) == 2
    assert "no object library here yet" in capsys.readouterr().err
    assert not (tmp_path / "absent.sqlite").exists()   # classify never creates a library
    with ObjectLibrary(tmp_path / "one.sqlite") as one:
        one.add_scans("cube", scans_of(0, 2, 0))
    assert main(["classify", "--library", str(tmp_path / "one.sqlite"), str(tests[0])]) == 2
    assert "no trained model yet" in capsys.readouterr().err


# --- issue 15: the library keeps its promises -------------------------------------------------

def file_bytes(path):
    return {p.name: p.read_bytes() for p in sorted(path.parent.iterdir()) if p.is_file()}


def test_a_sqlite_file_that_is_not_a_kiip_library_is_refused_untouched(tmp_path, capsys):
    import sqlite3
    foreign = tmp_path / "addresses.sqlite"
    db = sqlite3.connect(foreign)
    db.execute("CREATE TABLE people (name TEXT)")
    db.execute("INSERT INTO people VALUES ('ada')")
    db.commit()
    db.close()
    (tmp_path / "notes.sqlite").write_text("not a database at all\n")
    before = file_bytes(foreign)
    for path in (foreign, tmp_path / "notes.sqlite"):
        for readonly in (False, True):
            with pytest.raises(LibraryError, match="not a kiip object library"):
                ObjectLibrary(path, readonly=readonly)
    scan = write_scan_files(tmp_path / "scans", 0, 1, 0)[0]
    for argv in (["classify", str(scan)], ["learn", "--label", "cube", str(scan)],
                 ["library"], ["forget", "--label", "cube"]):
        assert main([*argv, "--library", str(foreign)]) == 2
        assert "not a kiip object library" in capsys.readouterr().err
        os.environ["KIIP_LIBRARY"] = str(foreign)    # the same through the environment
        try:
            assert main(argv) == 2
        finally:
            del os.environ["KIIP_LIBRARY"]
        assert f"{foreign}: not a kiip object library" in capsys.readouterr().err
    (tmp_path / "scans" / scan.name).unlink()
    (tmp_path / "scans").rmdir()
    assert file_bytes(foreign) == before       # nothing added: no kiip tables, no WAL files


def test_a_schema_1_library_is_upgraded_in_place(tmp_path):
    import sqlite3
    path = tmp_path / "old.sqlite"
    with ObjectLibrary(path) as lib:
        lib.add_scans("cube", scans_of(0, 2, 0))
    db = sqlite3.connect(path)   # back to what the previous kiip wrote
    db.executescript("PRAGMA application_id = 0; ALTER TABLE models DROP COLUMN "
                     "library_version; UPDATE meta SET value='1' WHERE key='schema'; "
                     "DELETE FROM meta WHERE key='version';")
    db.close()
    with ObjectLibrary(path, readonly=True) as lib:
        assert lib.categories() == [("cube", 2)] and lib.version() == 0


def test_a_model_trained_on_an_older_version_is_not_saved(tmp_path):
    from kiip_drake.learning.datasets import grids_and_labels
    from kiip_drake.learning.library import StaleModelError
    from kiip_drake.learning.train import train_classifier
    with ObjectLibrary(tmp_path / "lib.sqlite") as lib:
        lib.add_scans("cube", scans_of(0, 4, 0))
        lib.add_scans("sphere", scans_of(1, 4, 0))
        version, scans = lib.snapshot()
        assert version == 2
        model = train_classifier("ol-e2e", *grids_and_labels(scans),
                                 config=dc_replace(FAST, epochs=1, min_steps=1))
        lib.add_scans("cylinder", scans_of(2, 4, 0))   # another learner, meanwhile
        with pytest.raises(StaleModelError, match="trained on library version 2, but the "
                                                  "library is now at version 3"):
            lib.save_model(model, library_version=version)
        assert lib.models() == []
        assert lib.add_scans("cylinder", scans_of(2, 4, 0)) == 0 and lib.version() == 3


def dc_replace(config, **kw):
    import dataclasses
    return dataclasses.replace(config, **kw)


def test_a_scan_held_under_another_label_is_refused(tmp_path):
    with ObjectLibrary(tmp_path / "lib.sqlite") as lib:
        s = scans_of(0, 3, 0)
        lib.add_scans("cube", s)
        with pytest.raises(LibraryError, match=r"already holds this scan under 'cube' \(scan "
                                               r"#2\), not 'box'"):
            lib.add_scans("box", [scans_of(1, 1, 5)[0], s[1]])
        assert lib.categories() == [("cube", 3)] and lib.version() == 1


def test_learn_refuses_empty_and_incomplete_scans_and_stores_nothing(tmp_path, capsys):
    path = tmp_path / "lib.sqlite"
    with ObjectLibrary(path) as lib:
        lib.add_scans("cube", scans_of(0, 6, 0))
    before = snapshot(path)
    good = scans_of(1, 6, 0)
    empty = dict(good[0], occupancy=np.zeros_like(good[0]["occupancy"]), path="e.npz")
    cut = dict(good[1], complete=False, faults=["scan stopped after 4 of 20 views"],
               stamps=np.arange(4.0), path="cut.npz")
    with ObjectLibrary(path) as lib:
        with pytest.raises(ValueError, match="e.npz: the scan has no occupied voxel"):
            learn(lib, "sphere", good[2:] + [empty], config=FAST)
        with pytest.raises(ValueError, match=r"cut.npz: the scan is incomplete \(4 views; scan "
                                             r"stopped after 4 of 20 views\)"):
            learn(lib, "sphere", good[2:] + [cut], config=FAST)
        with pytest.raises(ValueError, match="4 views, fewer than the 10"):
            learn(lib, "sphere", [cut], config=FAST, allow_incomplete=True)
        with pytest.raises(LibraryError, match="no occupied voxel"):
            lib.add_scans("sphere", [empty])       # the library itself refuses them too
    assert snapshot(path) == before
    enough = dict(cut, stamps=np.arange(12.0))
    with ObjectLibrary(path) as lib:
        r = learn(lib, "sphere", good[2:] + [enough], config=FAST, allow_incomplete=True)
        assert r.added == 5 and r.model.class_names == ["cube", "sphere"]


def test_kiip_train_on_an_empty_scan_is_an_error_not_an_index_error(tmp_path, capsys):
    files = write_scan_files(tmp_path / "d", 0, 3, 0) + write_scan_files(tmp_path / "d", 1, 3, 0)
    d = dict(np.load(files[0]))
    d["occupancy"][:] = 0
    np.savez(files[0], **d)
    for argv in (["train", str(tmp_path / "d"), "--out", str(tmp_path / "m.pt")],
                 ["learn", "--label", "x", str(files[0]), "--library", str(tmp_path / "l.db")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert f"{files[0]}: the scan has no occupied voxel" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_kiip_library_and_forget(tmp_path, capsys, monkeypatch):
    import kiip_drake.learning.train as train_module
    monkeypatch.setattr(train_module, "TrainConfig", lambda **kw: dc_replace(FAST, **kw))
    lib = str(tmp_path / "lib.sqlite")
    files = {}
    for k, name in enumerate(NAMES):
        files[name] = write_scan_files(tmp_path / name, k, 5, 0)
        assert main(["learn", "--label", name, "--library", lib,
                     *map(str, files[name])]) == 0
    capsys.readouterr()
    assert main(["library", "--library", lib, "--scans"]) == 0
    out = capsys.readouterr().out
    assert "version 3, 3 categories, 15 scans, 2 models" in out
    assert "active model #2: ol-e2e on 15 scans, classes cube, cylinder, sphere (current)" in out
    assert main(["forget", "--scan", str(files["cube"][0]), "--library", lib]) == 0
    assert "removed 1 scan(s)" in capsys.readouterr().out
    assert main(["forget", "--label", "sphere", "--library", lib]) == 0
    out = capsys.readouterr().out
    assert "removed category 'sphere'" in out and "cube, cylinder" in out
    with ObjectLibrary(lib, readonly=True) as db:
        assert db.categories() == [("cube", 4), ("cylinder", 5)]
        assert db.latest_model().class_names == ["cube", "cylinder"]
        assert db.latest_model_info()["library_version"] == db.version() == 5
    for argv, fragment in ((["forget", "--label", "sphere"], "no category 'sphere'"),
                           (["forget", "--scan-id", "999"], "no scan with id [999]"),
                           (["forget", "--scan", str(files["cube"][0])], "is not in")):
        assert main([*argv, "--library", lib]) == 2
        assert fragment in capsys.readouterr().err
    with ObjectLibrary(lib) as db:                # scans added without retraining
        db.add_scans("cube", scans_of(0, 2, 9))
    assert main(["library", "--library", lib]) == 0
    assert "(STALE: trained on version 5)" in capsys.readouterr().out
    assert main(["classify", "--library", lib, str(files["cube"][1])]) == 0
    assert "warning: model #4 was trained on library version 5, the library is at version 6" \
        in capsys.readouterr().err
    assert main(["forget", "--label", "cylinder", "--library", lib]) == 0
    assert "no classifier (4 old model(s) removed" in capsys.readouterr().out


def test_two_learners_on_one_library_lose_no_category(tmp_path):
    """Learner A adds 'sphere' and trains; it is stopped (SIGSTOP) between training and saving,
    the window in which the old code lost an update. Learner B adds 'cylinder' and saves a
    model of all three categories. A resumes (SIGCONT): its model, trained on the older
    version, is refused, A retrains, and the final model knows every category."""
    path = tmp_path / "lib.sqlite"
    with ObjectLibrary(path) as lib:
        learn(lib, "cube", scans_of(0, 12, 0), config=FAST)
    child = textwrap.dedent(f"""
        import dataclasses, os, signal, sys
        sys.path.insert(0, {os.getcwd()!r})
        from kiip_drake.learning.learn import learn
        from kiip_drake.learning.library import ObjectLibrary
        from tests.test_learning_library import FAST, scans_of
        def pause(attempt):
            if attempt == 1:
                print("trained", flush=True)
                os.kill(os.getpid(), signal.SIGSTOP)
        with ObjectLibrary({str(path)!r}) as lib:
            r = learn(lib, "sphere", scans_of(1, 12, 0),
                      config=dataclasses.replace(FAST, threads=1), _before_save=pause)
        print("attempts", r.attempts, r.model.class_names, flush=True)
    """)
    a = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    try:
        assert a.stdout.readline().strip() == "trained"
        with ObjectLibrary(path) as lib:
            r = learn(lib, "cylinder", scans_of(2, 12, 0), config=FAST)
            assert r.model.class_names == ["cube", "cylinder", "sphere"]
        os.kill(a.pid, signal.SIGCONT)
        out, _ = a.communicate(timeout=300)
    finally:
        a.kill()
    assert a.returncode == 0
    assert "attempts 2 ['cube', 'cylinder', 'sphere']" in out, out
    with ObjectLibrary(path, readonly=True) as lib:
        latest = lib.latest_model_info()
        assert latest["class_names"] == ["cube", "cylinder", "sphere"]
        assert latest["library_version"] == lib.version()
        assert [m["class_names"] for m in lib.models()] == [["cube", "cylinder", "sphere"]] * 2
        cylinder = np.stack([d["occupancy"] for d in scans_of(2, 4, 99)])
        assert lib.latest_model().predict(cylinder).answers().count("cylinder") >= 3


def test_a_scan_of_another_grid_size_is_refused(tmp_path):
    with ObjectLibrary(tmp_path / "lib.sqlite") as lib:
        lib.add_scans("cube", scans_of(0, 2, 0))
        small = {"occupancy": np.ones((20,) * 3, np.uint8), "path": "small.npz"}
        with pytest.raises(LibraryError, match=r"small.npz: a 20\^3 grid, but the library "
                                               r"holds 30\^3 grids"):
            lib.add_scans("ball", [small])
        assert lib.categories() == [("cube", 2)]
