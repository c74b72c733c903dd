"""The paper's protocol on small synthetic scan sets: the table, its outputs, and the open-set
run (each category held out in turn)."""

import json

import numpy as np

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
