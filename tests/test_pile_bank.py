"""The bank of labelled pile scans (learning/pile_bank.py) and learning from it
(learning/pile_learning.py pile_training_scans): hand-made grids, every bad file named."""

import numpy as np
import pytest

from kiip_drake.learning.pile_bank import (PILE_SCANS, PileBankError, as_training_scan,
                                           load_pile_scans, save_pile_scans)
from kiip_drake.learning.pile_learning import PILE, pile_training_scans
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scenario import load_scenario

LABELS = {"lego/bridge", "lego/cross", "lego/ell", "lego/pyramid", "lego/tower"}


def _grid(i):
    g = np.zeros((4, 4, 4), np.uint8)
    g[i % 4, 1, 2] = 1
    return g


def _scans(labels):
    return [dict(attempt=a, true_label=lab, predicted="lego/ell", confidence=0.5,
                 unknown=False, occupancy=_grid(a)) for a, lab in enumerate(labels, 1)]


@pytest.fixture
def pile_protocol():
    return load_scenario(PILE).protocol


def test_a_bank_round_trips_without_its_unlabelled_scans(tmp_path, pile_protocol):
    assert save_pile_scans(3, _scans(["lego/ell", "", "lego/tower"]), tmp_path,
                           pile_protocol) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "seed3_attempt1.npz", "seed3_attempt2.npz", "seed3_attempt3.npz"]   # no temporaries
    bank = load_pile_scans(tmp_path)
    assert [(d["name"], d["true_label"], d["seed"], d["attempt"]) for d in bank] == [
        ("seed3_attempt1", "lego/ell", 3, 1), ("seed3_attempt3", "lego/tower", 3, 3)]
    assert (bank[1]["occupancy"] == _grid(3)).all() and bank[1]["occupancy"].dtype == np.uint8
    d = as_training_scan(bank[0])
    assert d["label"] == "lego/ell" and d["voxel_size"] == pile_protocol.voxel_size_m
    np.testing.assert_allclose(d["grid_origin_G"], pile_protocol.grid_origin_G)


def test_bad_bank_files_are_named(tmp_path, pile_protocol):
    with pytest.raises(PileBankError, match="no such folder"):
        load_pile_scans(tmp_path / "nowhere")
    with pytest.raises(PileBankError, match="no pile scan with a label"):
        load_pile_scans(tmp_path)
    save_pile_scans(1, _scans(["lego/ell"]), tmp_path, pile_protocol)
    bad = tmp_path / "seed1_attempt2.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PileBankError, match=r"seed1_attempt2.npz: not a readable pile scan"):
        load_pile_scans(tmp_path)
    np.savez(bad, occupancy=_grid(0), true_label="lego/ell")
    with pytest.raises(PileBankError, match=r"seed1_attempt2.npz: missing \['predicted'"):
        load_pile_scans(tmp_path)
    fields = dict(true_label="lego/ell", predicted="x", confidence=1.0, unknown=False,
                  seed=1, attempt=2, grid_origin_G=np.zeros(3), voxel_size=0.01)
    np.savez(bad, occupancy=np.zeros((4, 4, 5), np.uint8), **fields)
    with pytest.raises(PileBankError, match=r"occupancy of shape \(4, 4, 5\)"):
        load_pile_scans(tmp_path)
    np.savez(bad, occupancy=_grid(0), **{**fields, "grid_origin_G": [0.0, np.nan, 0.0]})
    with pytest.raises(PileBankError, match="seed1_attempt2.npz: crop"):
        load_pile_scans(tmp_path)
    # A bank made before the crop was recorded is read only when asked (to be judged).
    np.savez(bad, occupancy=_grid(0), **{k: v for k, v in fields.items()
                                          if k not in ("grid_origin_G", "voxel_size")})
    with pytest.raises(PileBankError, match=r"missing \['grid_origin_G', 'voxel_size'\]"):
        load_pile_scans(tmp_path)
    assert len(load_pile_scans(tmp_path, require_crop=False)) == 2


def test_pile_training_scans_check_the_crop_and_the_labels(tmp_path, pile_protocol):
    save_pile_scans(2, _scans(["lego/ell", "lego/bridge"]), tmp_path / "pile", pile_protocol)
    scans = pile_training_scans(tmp_path / "pile", pile_protocol, LABELS)
    assert [d["label"] for d in scans] == ["lego/ell", "lego/bridge"]
    with pytest.raises(ValueError, match=r"the pile scans of .*pile: grids of a crop from "
                       r"\(-5\.0, -5\.0, 3\.0\) cm.*\(-5\.0, -5\.0, 0\.0\) cm"):
        pile_training_scans(tmp_path / "pile", KiipProtocol(), LABELS)
    save_pile_scans(2, _scans(["lego/ell", "duck"]), tmp_path / "duck", pile_protocol)
    with pytest.raises(ValueError, match=r"labelled \['duck'\], which the learning scenario "
                       "does not teach"):
        pile_training_scans(tmp_path / "duck", pile_protocol, LABELS)


def test_the_shipped_bank_is_the_piles_crop_and_classes(pile_protocol):
    """The bank kiip demo learns from: made with lego_clutter.yaml's crop, of its five
    structures, from pile seeds that are not the benchmark's 0-9."""
    scans = pile_training_scans(PILE_SCANS, pile_protocol, LABELS)
    bank = load_pile_scans(PILE_SCANS)
    assert len(scans) >= 30 and {d["label"] for d in scans} == LABELS
    assert not {int(d["seed"]) for d in bank} & set(range(10))
    assert all(d["occupancy"].shape == (30, 30, 30) and d["occupancy"].any() for d in bank)


def test_learn_adds_the_bank_and_refuses_a_bad_one_before_collecting(tmp_path, monkeypatch,
                                                                     pile_protocol):
    """kiip demo's learn(): the bank's scans are learned from beside the collected ones; a
    bank of another crop is refused before any scan is collected."""
    from kiip_drake.learning import pile_learning

    calls = []
    kinematic = [dict(complete=True, occupancy=_grid(1), label="lego/tower")]
    monkeypatch.setattr(pile_learning, "collect", lambda *a, **kw: calls.append("collect"))
    monkeypatch.setattr(pile_learning, "load_dataset", lambda path: kinematic)

    class Model:
        class_names, input_frame = ["lego/ell", "lego/tower"], "canonical"
        metrics = dict(train_seconds=0.0, train_accuracy=1.0)

    def fit(scans, threads=None):
        calls.append([s["label"] for s in scans])
        return "classify", Model()

    monkeypatch.setattr(pile_learning, "fit_classifier", fit)
    save_pile_scans(5, _scans(["lego/ell"]), tmp_path / "pile", pile_protocol)
    _, info = pile_learning.learn(pile_learning.LEARN, tmp_path / "data", log=None,
                                  protocol=pile_protocol, pile_scans=tmp_path / "pile")
    assert calls == ["collect", ["lego/tower", "lego/ell"]] and info["pile_scans"] == 1
    calls.clear()
    save_pile_scans(5, _scans(["lego/ell"]), tmp_path / "paper", KiipProtocol())
    with pytest.raises(ValueError, match="the pile scans of"):
        pile_learning.learn(pile_learning.LEARN, tmp_path / "data", log=None,
                            protocol=pile_protocol, pile_scans=tmp_path / "paper")
    assert calls == []


def test_kiip_run_checks_its_pile_scans_before_the_robot_moves(tmp_path, capsys, monkeypatch,
                                                               pile_protocol):
    """--pile-scans goes with --learn; a bank of another crop stops kiip run (exit 2, the
    bank named) before any training scan is collected or the episode starts."""
    from kiip_drake.cli import main
    from kiip_drake.learning import pile_learning

    monkeypatch.setattr(pile_learning, "collect",
                        lambda *a, **kw: pytest.fail("collected before the bank was checked"))
    assert main(["run", str(PILE), "--pile-scans", str(PILE_SCANS)]) == 2
    assert "--pile-scans goes with --learn" in capsys.readouterr().err
    save_pile_scans(5, _scans(["lego/ell"]), tmp_path / "paper", KiipProtocol())
    assert main(["run", str(PILE), "--learn", str(pile_learning.LEARN),
                 "--pile-scans", str(tmp_path / "paper")]) == 2
    err = capsys.readouterr().err
    assert f"kiip run: error: --pile-scans {tmp_path / 'paper'}: the pile scans of" in err
    assert "(-5.0, -5.0, 0.0) cm" in err


def test_scans_saved_unlabelled_are_labelled_all_or_nothing(tmp_path, pile_protocol):
    from kiip_drake.learning.pile_bank import label_pile_scans, scans_of_seed

    save_pile_scans(4, _scans(["", "", ""]), tmp_path, pile_protocol)     # as on the robot
    assert [p.name for p in scans_of_seed(tmp_path, 4)] == [
        "seed4_attempt1.npz", "seed4_attempt2.npz", "seed4_attempt3.npz"]
    assert scans_of_seed(tmp_path, 5) == [] and scans_of_seed(tmp_path / "none", 4) == []
    with pytest.raises(PileBankError, match="no pile scan with a label"):
        load_pile_scans(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(PileBankError, match="no scan 'seed4_attempt9'"):
        label_pile_scans(tmp_path, {"seed4_attempt1": "lego/ell", "seed4_attempt9": "lego/ell"})
    with pytest.raises(PileBankError, match="label ' lego/ell'"):
        label_pile_scans(tmp_path, {"seed4_attempt1": "lego/ell", "seed4_attempt2": " lego/ell"})
    with pytest.raises(PileBankError, match="label ''"):
        label_pile_scans(tmp_path, {"seed4_attempt1": ""})
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before   # nothing changed
    assert label_pile_scans(tmp_path, {"seed4_attempt1": "lego/ell",
                                       "seed4_attempt3": "lego/tower"}) == 2
    bank = load_pile_scans(tmp_path)
    assert [(d["name"], d["true_label"], d["predicted"], d["attempt"]) for d in bank] == [
        ("seed4_attempt1", "lego/ell", "lego/ell", 1),
        ("seed4_attempt3", "lego/tower", "lego/ell", 3)]
    assert (bank[1]["occupancy"] == _grid(3)).all()
    assert np.allclose(bank[0]["grid_origin_G"], pile_protocol.grid_origin_G)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)   # no temporaries


def test_kiip_label_scans_names_a_bad_labels_file(tmp_path, pile_protocol, capsys):
    from kiip_drake.cli import main

    bank = tmp_path / "bank"
    save_pile_scans(2, _scans(["", ""]), bank, pile_protocol)
    bad = tmp_path / "bad.yaml"
    bad.write_text("labels: [seed2_attempt1, lego/ell]\n")
    assert main(["label-scans", str(bank), str(bad)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
    bad.write_text("label:\n  seed2_attempt1: lego/ell\n")
    assert main(["label-scans", str(bank), str(bad)]) == 2
    assert "unknown key(s) ['label']" in capsys.readouterr().err
    good = tmp_path / "labels.yaml"
    good.write_text("labels:\n  seed2_attempt2: lego/cross\n")
    assert main(["label-scans", str(bank), str(good)]) == 0
    assert "labelled 1 scan(s)" in capsys.readouterr().out
    assert [d["true_label"] for d in load_pile_scans(bank)] == ["lego/cross"]
