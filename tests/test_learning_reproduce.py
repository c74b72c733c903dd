"""The paper's protocol on small synthetic scan sets: the table, its outputs, and the open-set
run (each category held out in turn)."""

import json
import re

import numpy as np
import pytest

from kiip_drake.learning.reproduce import open_set, open_set_table, reproduce
from kiip_drake.learning.train import TrainConfig
from tests.test_learning_frames import _held, block, ell, tee


def bar():
    return block((5, 13, 13), (25, 17, 17))


def scans(n_per_class, seed):
    rng = np.random.default_rng(seed)
    out = []
    for label, shape in (("ell", ell()), ("tee", tee()), ("bar", bar())):
        for i, g in enumerate(_held(shape, n_per_class, rng)):
            out.append(dict(occupancy=g, label=label, grasp_index=i, object=label))
    return out


FAST = TrainConfig(seed=0, min_steps=100, threads=1)


def test_reproduce_table_and_outputs(tmp_path):
    train, test = scans(2, 0), scans(4, 1)
    result = reproduce(train, test, [1, 2], networks=["ol-e2e"], config=FAST,
                       out_dir=tmp_path, title="shapes", log=lambda m: None)
    assert [(r.network, r.grips, r.num_train, r.num_test) for r in result.rows] == [
        ("ol-e2e", 1, 3, 12), ("ol-e2e", 2, 6, 12)]
    assert result.rows[-1].accuracy >= 0.9          # canonical frame: any held pose
    for r in result.rows:
        assert sum(map(sum, r.confusion)) == 12
    table = result.table()
    assert "| OL-E2E | 2 |" in table and "Classes: 1 = bar, 2 = ell, 3 = tee" in table
    assert json.loads((tmp_path / "results.json").read_text())["class_names"] == [
        "bar", "ell", "tee"]
    assert (tmp_path / "accuracy_vs_grips.png").read_bytes()[:4] == b"\x89PNG"


def test_open_set_holds_each_category_out():
    rows = open_set(scans(3, 0), scans(3, 1), grips=3, config=FAST, log=lambda m: None)
    assert [r.held_out for r in rows] == ["bar", "ell", "tee"]
    assert all(r.num_new == 3 and r.num_known == 6 for r in rows)
    assert all(r.input_frame == "canonical" and r.detector == "ShapeMatchDetector"
               for r in rows)
    # A bar is nothing like an L or a T; the L and the T differ in where the stem is.
    bar_row = rows[0]
    assert bar_row.new_unknown == 1.0 and bar_row.known_unknown <= 1 / 6
    text = open_set_table(rows)
    assert "| bar | 100% (3) |" in text and "**mean**" in text


def test_reproduce_takes_scenario_files_of_ones_own_and_names_a_bad_one(tmp_path, capsys):
    """`--train-scenario` / `--test-scenario` replace the experiment's files; a missing,
    malformed or pile file, or test labels the training lacks, stop the command (exit 2)
    with the file named, before anything is collected."""
    from pathlib import Path

    from kiip_drake.cli import main
    from kiip_drake.commands.reproduce import scenario_files
    root = Path(__file__).resolve().parent.parent
    assert scenario_files("lego") == {"train": root / "scenarios/lego_learn.yaml",
                                      "test": root / "scenarios/lego_test.yaml"}
    new = root / "benchmarks/lego_new"
    files = scenario_files("lego", new / "learn.yaml", new / "test.yaml")
    assert files == {"train": new / "learn.yaml", "test": new / "test.yaml"}
    (tmp_path / "broken.yaml").write_text("objects: [name: lego/tower\n")
    (tmp_path / "few.yaml").write_text("seed: 0\ngrasps_per_object: 4\nobjects: "
                                       "[{name: lego/tower}]\n")
    (tmp_path / "two.yaml").write_text("seed: 0\ngrasps_per_object: 16\nobjects: "
                                       "[{name: lego/tower}, {name: lego/ell}]\n")
    cases = {(new / "learn.yaml", tmp_path / "nothere.yaml"): "nothere.yaml: no such file",
             (tmp_path / "broken.yaml", None): "--train-scenario " + str(tmp_path),
             (None, root / "scenarios/lego_clutter.yaml"): "(no 'pile:' section)",
             (tmp_path / "two.yaml", None): "does not: ['lego/bridge', 'lego/cross', "
                                            "'lego/pyramid']",
             (tmp_path / "few.yaml", None): "trains on up to 16 grasps per object; "
                                            "['lego/tower'] have fewer"}
    for (train, test), message in cases.items():
        with pytest.raises(ValueError, match=re.escape(message)):
            scenario_files("lego", train, test)
        args = ["reproduce", "lego", "--data", str(tmp_path / "data")]
        args += ["--train-scenario", str(train)] if train else []
        args += ["--test-scenario", str(test)] if test else []
        assert main(args) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "data").exists()          # nothing was collected


def test_the_new_lego_structures_are_rebuilt_to_the_same_shape():
    """benchmarks/lego_new: each structure and its rebuilt version (other bricks) fill the
    same space (Jaccard of 50000 random points' insideness >= 0.98; studs and the assembly
    play differ), and differ from each other."""
    from pathlib import Path

    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.scenario import load_scenario
    new = Path(__file__).resolve().parent.parent / "benchmarks/lego_new"
    learn, test = load_scenario(new / "learn.yaml"), load_scenario(new / "test.yaml")
    pairs = {learn.label_of(o): [get_object(o.name)] for o in learn.objects}
    for o in test.objects:
        pairs[test.label_of(o)].append(get_object(o.name))
    assert len(pairs) == 5 and all(len(v) == 2 for v in pairs.values())
    p = np.random.default_rng(0).uniform(-0.06, 0.06, (50_000, 3))
    inside = {}
    for label, (original, rebuilt) in pairs.items():
        a, b = original.contains_O(p), rebuilt.contains_O(p)
        assert (a & b).sum() / (a | b).sum() >= 0.98, label
        inside[label] = a
    labels = sorted(inside)
    for i, x in enumerate(labels):
        for y in labels[i + 1:]:
            assert (inside[x] & inside[y]).sum() / (inside[x] | inside[y]).sum() < 0.8, (x, y)
