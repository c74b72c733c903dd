"""The benchmark commands (``python -m benchmarks.X``) import and parse their options: they are
run by hand, not by the tests, so a broken import or option would otherwise go unnoticed until
someone needs the numbers."""

import importlib
import json
from pathlib import Path

import pytest

MODULES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "benchmarks")
                 .glob("*.py") if not p.stem.startswith("_"))


def test_every_benchmark_is_listed():
    assert {"pile", "demo", "pipeline"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_benchmark_imports_and_shows_its_help(name, capsys):
    mod = importlib.import_module(f"benchmarks.{name}")
    with pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_the_pile_scan_bank_round_trips_and_its_rates_count_by_hand(tmp_path, capsys):
    import numpy as np

    from benchmarks.pile import save_scans
    from benchmarks.pile_scans import load_bank, main, rates

    g = np.zeros((4, 4, 4), np.uint8)
    g[0, 1, 2] = 1
    scans = [dict(attempt=1, true_label="a", predicted="a", confidence=0.9, unknown=False,
                  occupancy=g),
             dict(attempt=2, true_label="b", predicted="a", confidence=0.6, unknown=False,
                  occupancy=g),
             dict(attempt=3, true_label="", predicted="c", confidence=0.2, unknown=True,
                  occupancy=g)]                 # the truth does not know: not in the bank
    from kiip_drake.protocol import KiipProtocol
    from kiip_drake.scenario import load_scenario

    pile = load_scenario("scenarios/lego_clutter.yaml").protocol
    assert save_scans([dict(seed=7, scans=scans)], tmp_path / "bank", pile) == 3
    bank = load_bank(tmp_path / "bank")
    np.testing.assert_allclose(bank[0]["grid_origin_G"], pile.grid_origin_G)
    assert bank[0]["voxel_size"] == pile.voxel_size_m
    assert [(d["name"], d["true_label"], d["seed"]) for d in bank] == [
        ("seed7_attempt1", "a", 7), ("seed7_attempt2", "b", 7)]
    assert (bank[0]["occupancy"] == g).all()
    answers = [("a", 0.9, False), ("b", 0.4, False), ("b", 0.8, True)]
    assert rates(answers, ["a", "b", "b"], 0.5) == dict(right=1.0, unknown=1 / 3,
                                                         own_bin=1 / 3)
    assert rates(answers, ["a", "b", "b"], 0.0)["own_bin"] == 2 / 3
    # No classifier variant: the table of the episodes' own answers (1 of 2 right).
    assert main([str(tmp_path / "bank"), "--scans-per-object", "--out", "-"]) == 0
    out = capsys.readouterr().out
    assert "2 grids the robot classified in pile episodes of seeds [7]" in out
    assert "the episodes' own" in out and "50%" in out
    with pytest.raises(SystemExit, match="no pile scan with a label"):
        load_bank(tmp_path)
    # A bank of another crop (the paper's cube) is refused: a classifier trained on the
    # scenario's protocol cannot judge its grids.
    save_scans([dict(seed=7, scans=scans[:1])], tmp_path / "paper", KiipProtocol())
    with pytest.raises(SystemExit, match=r"the bank: grids of a crop from "
                       r"\(-5\.0, -5\.0, 0\.0\) cm.*\(-5\.0, -5\.0, 3\.0\) cm"):
        main([str(tmp_path / "paper"), "--scans-per-object", "--out", "-"])
    # The figure: the object of label "a" (seed 7) as both banks have it.
    assert main([str(tmp_path / "bank"), "--scans-per-object", "--out", "-", "--figure",
                 str(tmp_path / "f.png"), "--before", str(tmp_path / "paper")]) == 0
    assert (tmp_path / "f.png").stat().st_size > 5000


def test_the_pile_benchmark_keeps_each_seed_as_it_finishes(tmp_path, monkeypatch, capsys):
    # A run cut short keeps the seeds done: the JSON and the scans are written per seed.
    import json

    import numpy as np

    import benchmarks.pile as bench

    done = []
    totals = dict(attempts=1, successful_attempts=1, correct=1, placed=1, cleared=1, objects=1,
                  own_bin=1, grasp_success_rate=1.0, sim_time_s=10.0)

    def fake_seed(seed, spec, data_dir, verbose, scenario):
        if seed == 9:
            assert [d["seed"] for d in json.loads((tmp_path / "r.json").read_text())] == done
            assert sorted(p.name for p in (tmp_path / "bank").iterdir()) == [
                f"seed{s}_attempt1.npz" for s in sorted(done)]
            raise KeyboardInterrupt       # the run is cut short here
        done.append(seed)
        scan = dict(attempt=1, true_label="a", predicted="a", confidence=1.0, unknown=False,
                    occupancy=np.ones((2, 2, 2), np.uint8))
        return dict(seed=seed, doc=dict(seed=seed, totals=totals, profile={}), bad=[],
                    wall_s=1.0, cpu_s=1.0, table=f"seed {seed}: table\n", classifier="c",
                    scans=[scan])

    monkeypatch.setattr(bench, "run_seed", fake_seed)
    with pytest.raises(KeyboardInterrupt):
        bench.main(["--seeds", "4", "2", "9", "--classifier", "unknown", "--out", "-",
                    "--json", str(tmp_path / "r.json"), "--save-scans", str(tmp_path / "bank")])
    assert done == [4, 2]
    assert "seed 4: table" in capsys.readouterr().err


def test_the_pile_benchmarks_speed_line_counts_by_hand():
    from benchmarks.pile import speed_line

    def row(objects, robot_s, wall_s):
        return dict(doc=dict(totals=dict(objects=objects, sim_time_s=robot_s)), wall_s=wall_s)

    rows = [row(5, 200.0, 40.0), row(5, 150.0, 60.0)]           # 350 s robot, 100 s wall
    line = speed_line(rows, 1)
    assert "350 s for 10 objects = 35.0 s per object" in line and "35 s: MET" in line
    assert "0.29x" in line and "one core: NOT MET" in line
    assert "--jobs 2 shares the cores, not judged" in speed_line(rows, 2)
    assert "36.0 s per object" in speed_line([row(1, 36.0, 9.0)], 1)
    assert "0.25x (target <= 0.25x on one core: MET" in speed_line([row(1, 36.0, 9.0)], 1)
    assert speed_line([], 1) == "robot time: no objects"


def test_the_pile_benchmarks_phase_line_sums_robot_time_per_object_by_hand():
    from benchmarks.pile import phase_line

    def row(objects, **robot_s):
        prof = {f"phase.{k}.robot_s": v for k, v in robot_s.items()}
        prof.update({f"phase.{k}.wall_s": 99.0 for k in robot_s})     # wall time not summed
        prof["planner.look_s"] = 5.0                                  # nor other entries
        return dict(doc=dict(totals=dict(objects=objects), profile=prof))

    rows = [row(5, scan=100.0, approach=30.0, look=0.2), row(5, scan=80.0, approach=10.0)]
    # 10 objects: scan 180 / 10 = 18.0, approach 40 / 10 = 4.0; look 0.02 s is left out.
    assert phase_line(rows) == "robot time per object by phase (s): scan 18.0, approach 4.0"
    assert phase_line([]) == "robot time per object by phase: no phases"
    assert phase_line([dict(doc=dict(totals=dict(objects=2)))]) == (
        "robot time per object by phase: no phases")


def test_pile_scans_folds_split_the_banks_seeds_in_two_and_refuse_one_seed(tmp_path, capsys):
    """--add-pile-scans judges each scan by a classifier trained without its pile seed: the
    folds are the sorted seeds' two halves; a bank of one seed is refused, naming it."""
    import numpy as np
    import pytest

    from benchmarks.pile import save_scans
    from benchmarks.pile_scans import load_bank, main, seed_folds
    from kiip_drake.learning.pile_bank import as_training_scan

    bank = [dict(seed=s) for s in (9, 3, 3, 5, 12)]
    assert seed_folds(bank) == [{3, 5}, {9, 12}]
    assert seed_folds([dict(seed=1), dict(seed=2), dict(seed=4)]) == [{1}, {2, 4}]
    with pytest.raises(ValueError, match=r"at least 2 pile seeds, not \[3\]"):
        seed_folds([dict(seed=3), dict(seed=3)])
    g = np.zeros((4, 4, 4), np.uint8)
    g[1, 1, 1] = 1
    from kiip_drake.scenario import load_scenario

    pile = load_scenario("scenarios/lego_clutter.yaml").protocol
    scans = [dict(attempt=1, true_label="lego/ell", predicted="lego/ell", confidence=0.9,
                  unknown=False, occupancy=g)]
    save_scans([dict(seed=4, scans=scans)], tmp_path / "bank", pile)
    d = as_training_scan(load_bank(tmp_path / "bank")[0])
    assert d["label"] == "lego/ell" and (d["occupancy"] == g).all()
    np.testing.assert_allclose(d["grid_origin_G"], pile.grid_origin_G)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "bank"), "--add-pile-scans", "--out", "-"])
    assert "at least 2 pile seeds, not [4]" in capsys.readouterr().err


def test_pile_scans_refuses_a_training_bank_of_the_judged_seeds(tmp_path, capsys):
    import numpy as np

    from benchmarks.pile import save_scans
    from benchmarks.pile_scans import main
    from kiip_drake.scenario import load_scenario

    pile = load_scenario("scenarios/lego_clutter.yaml").protocol
    g = np.zeros((4, 4, 4), np.uint8)
    scans = [dict(attempt=1, true_label="lego/ell", predicted="lego/ell", confidence=0.9,
                  unknown=False, occupancy=g)]
    save_scans([dict(seed=4, scans=scans), dict(seed=6, scans=scans)], tmp_path / "a", pile)
    save_scans([dict(seed=6, scans=scans)], tmp_path / "b", pile)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "a"), "--train-bank", str(tmp_path / "b"), "--out", "-"])
    assert "holds scans of pile seeds [6], which the judged bank holds too" in \
        capsys.readouterr().err


def test_pile_scans_draws_each_regrasps_two_scans(tmp_path):
    """--regrasp-figure: the re-grasps named by the episodes' attempts ("re-grasp of attempt
    K") whose two scans are in the bank, drawn side by side."""
    import json

    import numpy as np

    from benchmarks.pile import save_scans
    from benchmarks.pile_scans import load_bank, main, regrasp_pairs
    from kiip_drake.scenario import load_scenario

    pile = load_scenario("scenarios/lego_clutter.yaml").protocol
    g = np.zeros((30, 30, 30), np.uint8)
    g[10:14, 12:16, 12:20] = 1
    scans = [dict(attempt=a, true_label="lego/ell", predicted=p, confidence=c, unknown=False,
                  occupancy=g) for a, p, c in ((2, "lego/tower", 0.6), (3, "lego/ell", 0.9))]
    save_scans([dict(seed=5, scans=scans)], tmp_path / "bank", pile)
    episodes = [dict(seed=5, attempts=[dict(index=2, purpose=""),
                                       dict(index=3, purpose="re-grasp of attempt 2 (unsure)"),
                                       dict(index=4, purpose="re-grasp of attempt 9 (x)")])]
    pairs = regrasp_pairs(load_bank(tmp_path / "bank"), episodes)
    assert [(s, a["attempt"], b["attempt"]) for s, a, b in pairs] == [(5, 2, 3)]
    (tmp_path / "e.json").write_text(json.dumps(episodes))
    png = tmp_path / "regrasp.png"
    assert main([str(tmp_path / "bank"), "--regrasp-figure", str(png), "--episodes",
                 str(tmp_path / "e.json"), "--scans-per-object", "--out", "-"]) == 0
    assert png.stat().st_size > 10_000


def test_the_open_set_studys_best_threshold_counts_by_hand():
    import numpy as np

    from benchmarks.open_set import best_under

    new = [0.5, 2.0, 3.0, 4.0]
    known = [0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9, 1.0, 2.5]     # 10 known scans
    # At most 1 of 10 known flagged: a threshold in [1.0, 2.5) flags 2.5 (10%) and 2, 3, 4.
    assert best_under(new, known) == (0.75, 0.1)
    # None flagged: above 2.5 only 3 and 4.
    assert best_under(new, known, max_false=0.0) == (0.5, 0.0)
    # inf is the highest score, NaN flags nothing.
    assert best_under([np.inf, np.nan], [0.0], max_false=0.0) == (0.5, 0.0)


def test_the_scan_views_stop_rules_count_by_hand():
    from benchmarks.scan_views import stop_rule, views_table

    r = [("y", 0.5, False), ("y", 0.96, False), ("x", 0.97, True), ("x", 0.99, False),
         ("x", 0.99, False), ("x", 0.99, False)]
    assert stop_rule(r, 1, 0.95) == 1             # view 2: sure (of the wrong label), twice
    assert stop_rule(r, 3, 0.95) == 4             # view 3 is unknown, so is view 4's before
    assert stop_rule(r, 1, 0.999) == 5            # never that sure: the whole scan
    a = [("x", 0.5, False), ("y", 0.96, False), ("x", 0.97, True), ("x", 0.99, False)]
    b = [("x", 0.9, False)] * 4
    lines = views_table([a, b], ["x", "x"])
    assert lines[1].split() == ["1", "100%", "0.70"]      # both "x" after one view
    assert lines[2].split() == ["2", "50%", "0.93"]
    assert lines[3].split() == ["3", "50%", "0.94"]       # an unknown answer is not right
    full = next(ln for ln in lines if ln.startswith("the full scan"))
    assert full.split()[3:] == ["100%", "4.0", "0.0"]
    rule = next(ln for ln in lines if ln.startswith("k_min 4, c 0.90"))
    assert rule.split()[4:] == ["100%", "4.0", "0.0", "0", "0"]


def test_the_scan_views_read_the_pile_reports_full_scans_with_their_truth():
    from benchmarks.scan_views import report_answers

    full = [[v, "lego/ell", 0.9, False] for v in (1, 2, 3)]
    doc = dict(objects=[dict(true_label="lego/tower")], attempts=[
        dict(held_truth=0, scan_view_answers=[full, full[:2]]),    # a full scan, a cut one
        dict(held_truth=-1, scan_view_answers=[full])])            # the truth held nothing
    per_scan, truths = report_answers([doc], 3)
    assert per_scan == [[("lego/ell", 0.9, False)] * 3] and truths == ["lego/tower"]
    # Reports from before session 18 have no per-view answers.
    assert report_answers([dict(doc, attempts=[dict(held_truth=0)])], 3) == ([], [])


def _episode(seed, confidence, voxels, close_lift, dropped, scan_hand=(), views=0):
    """One hand-made episode report: one object (a tower), one lift, one placement check;
    ``dropped``: it fell out during the scan after ``views`` views first."""
    events = [f"[t=   1.00 s] attempt 1: grasp pad centre [0.4, 0.1, 0.4] m",
              f"[t=   2.00 s] attempt 1: lifted; hand {close_lift[0]} rad after closing"]
    if dropped:
        events.append(f"[t=   3.00 s] object dropped during the scan (hand at 0.002 rad, "
                      f"{views} views)")
    events.append(f"[t=   4.00 s] placement checked: {voxels} new voxels seen in bin "
                  "'lego/tower'")
    where = "bin:lego/tower" if voxels >= 30 else "floor"
    return dict(seed=seed, events=events,
                objects=[dict(name="obj0", true_label="lego/tower", predicted="lego/tower"
                              if confidence > 0.9 else "lego/ell", confidence=confidence,
                              final_location=where)],
                attempts=[dict(index=1, held_truth=0, success=True, grasp=f"g{seed}",
                               hand_after_close_rad=close_lift[0],
                               hand_after_lift_rad=close_lift[1], regrip="",
                               scan_hand_rad=[scan_hand] if scan_hand else [])])


def test_the_evidence_tables_count_by_hand_and_count_a_repeated_episode_once(tmp_path, capsys):
    import gzip
    import json

    from benchmarks import evidence

    a = _episode(1, 0.97, 80, (0.20, 0.185), False)
    # Unsure and wrong, slipped at the lift and during the scan (hand samples every 0.25 s:
    # closed 0.003 rad by 1 s before its last held sample, 0.03 in all), fell, bounced out.
    b = _episode(2, 0.85, 6, (0.30, 0.20), True,
                 [0.2, 0.199, 0.198, 0.197, 0.196, 0.19, 0.18, 0.17, -0.8, -0.8])
    # Falls at the last roll pose (12 views: ended on the floor) and at the first pitch pose
    # (13 views), picked again from the table into its bin.
    c = _episode(3, 0.99, 80, (0.2, 0.2), True, views=12)
    c["objects"][0]["final_location"] = "floor"
    d = _episode(4, 0.99, 80, (0.2, 0.2), True, views=13)
    # Re-gripped after a slip: closed 0.035 rad further after the re-grip too, fell at the
    # first pose; and a re-grip that slipped again and was set down (a failed attempt).
    e = _episode(5, 0.99, 80, (0.13, 0.095), True)
    e["attempts"][0]["regrip"] = "the fingers closed 0.060 rad further while lifting"
    f = _episode(6, 0.99, 80, (0.2, 0.2), False)
    f["attempts"].insert(0, dict(f["attempts"][0], index=0, success=False, grasp="g6a",
                                 regrip="x", reason="slipped after the re-grip too: y"))
    (tmp_path / "one.json").write_text(json.dumps([a, b, c, d, e, f]))
    (tmp_path / "two.json.gz").write_bytes(gzip.compress(json.dumps([a, b]).encode()))  # again
    out = tmp_path / "evidence.txt"
    assert evidence.main([str(tmp_path / "one.json"), str(tmp_path / "two.json.gz"),
                          "--out", str(out)]) == 0
    text = out.read_text()
    assert "over 8 episode reports" in text

    def table(title):
        (block,) = [b for b in text.split("\n\n") if b.startswith(title)]
        return {line[:20].strip(): line[20:].split() for line in block.splitlines()
                if line.startswith("  ")}

    rows = {}
    for title in ("answers", "placement", "first lifts", "scans with", "falls during"):
        rows.update(table(title))
    assert rows["[0.80, 0.90)"] == ["1", "0"] and rows["[0.95, 0.99)"] == ["1", "1"]
    assert rows["6-19"] == ["1", "0"] and rows[">= 60"] == ["5", "4"]   # c: on the floor
    assert rows["< 0.01 rad"] == ["3", "2"] and rows["0.01-0.02 rad"] == ["1", "0"]
    assert rows[">= 0.08 rad"] == ["1", "1"]
    assert rows[">= 0.020 rad"] == ["1", "1"] and rows["< 0.002 rad"] == ["0", "0"]
    assert "scans with hand samples: 1" in text
    assert "falls: closed by [0.003] rad 1 s before falling" in text
    # The falls, each counted once: before the first view (on the floor), at the last roll
    # pose (on the floor) and at the first pitch pose (in its bin in the end).
    assert "falls during the scan: 4," in text
    assert rows["0 (first pose)"] == ["2", "1", "0", "1"]
    after = table("lifts after a re-grip")
    assert "on to the scan: 1 (and 1 that slipped again" in text
    assert after["0.03-0.04 rad"] == ["1", "1"] and after["< 0.01 rad"] == ["0", "0"]
    assert rows["1-12 (roll)"] == ["1", "1", "0", "0"]
    assert rows[">= 13 (pitch)"] == ["1", "0", "0", "1"]
    (tmp_path / "bad.json").write_text('{"seed": 1}')
    with pytest.raises(SystemExit):
        evidence.main([str(tmp_path / "bad.json"), "--out", "-"])
    assert "expected a list of episode reports" in capsys.readouterr().err


def test_pile_scans_with_both_banks_trains_on_the_other_bank_and_the_other_half(monkeypatch):
    """--add-pile-scans with --train-bank: a further row whose classifiers learned from the
    kinematic scans, the whole --train-bank and the judged bank's other half of pile seeds,
    never from the judged scan's own seed (here a fake learner that says whether it saw the
    grid and how many scans it learned from)."""
    import numpy as np

    import kiip_drake.learning.pile_learning as pl
    from benchmarks.pile_scans import variant
    from kiip_drake.scenario import load_scenario

    def grid(k):
        g = np.zeros((4, 4, 4), np.uint8)
        g.flat[k] = 1
        return g

    def scan(seed, k):
        return dict(seed=seed, occupancy=grid(k), true_label="lego/ell", name=f"s{k}",
                    grid_origin_G=np.zeros(3), voxel_size=0.01)

    def fit(scans, steps):
        def clf(occ):
            seen = any(np.array_equal(occ, s["occupancy"]) for s in scans)
            return ("seen" if seen else "unseen", len(scans) / 100.0, False)
        return clf, None

    kinematic = [dict(occupancy=grid(50 + k), label="lego/ell") for k in range(2)]
    monkeypatch.setattr(pl, "collect_training_scans", lambda *a, **k: (kinematic, 0.0))
    monkeypatch.setattr(pl, "fit_classifier", fit)
    bank = [scan(1, 0), scan(1, 1), scan(2, 2)]
    train_bank = [dict(occupancy=grid(40 + k), label="lego/ell") for k in range(3)]
    rows = dict(variant(8, 0, bank, load_scenario("scenarios/lego_clutter.yaml").protocol,
                        steps=10, add_pile_scans=True, train_bank=train_bank))
    assert list(rows) == ["learn(): 8/object, seed 0, 10 steps", "  + the other seeds' pile scans",
                          "  + 3 pile scans of --train-bank",
                          "  + --train-bank + the other seeds' scans"]
    assert all(label == "unseen" for answers in rows.values() for label, _, _ in answers)
    # Seed 1's two scans are judged after learning seed 2's one, and seed 2's after seed 1's two.
    assert [c for _, c, _ in rows["  + the other seeds' pile scans"]] == [0.03, 0.03, 0.04]
    assert [c for _, c, _ in rows["  + 3 pile scans of --train-bank"]] == [0.05] * 3
    assert [c for _, c, _ in rows["  + --train-bank + the other seeds' scans"]] == \
        [0.06, 0.06, 0.07]


def test_the_scan_views_command_reads_reports_and_refuses_ones_without_answers(tmp_path):
    from benchmarks.scan_views import main

    n = 20                                            # the pile scenario's protocol
    scan = [[v, "lego/tower", 0.99 if v >= 9 else 0.6, False, 10 * v] for v in range(1, n + 1)]
    doc = dict(seed=5, events=[], objects=[dict(true_label="lego/tower")],
               attempts=[dict(index=1, held_truth=0, scan_view_answers=[scan])])
    path = tmp_path / "run.json"
    path.write_text(json.dumps([doc]))
    out = tmp_path / "views.txt"
    assert main(["--reports", str(path), "--out", str(out)]) == 0
    text = out.read_text()
    assert "1 complete 20-view scans" in text and "seeds 5" in text
    rule = next(ln for ln in text.splitlines() if ln.startswith("k_min 10, c 0.95"))
    assert rule.split()[4:7] == ["100%", "10.0", "9.3"]       # stops at view 10: 10 saved
    doc["attempts"][0].pop("scan_view_answers")
    path.write_text(json.dumps([doc]))
    with pytest.raises(SystemExit, match="no scan of 20 views"):
        main(["--reports", str(path)])


def test_the_placement_table_counts_a_grid_held_over_the_wall(tmp_path, capsys):
    """One shipped pile grid (an ell that the release without its grid held 10.7 mm beyond the
    bin's inner wall; tests/test_pile_bin_walls.py): the table's ell row counts it beyond the
    walls before, inside with the grid, turned."""
    import shutil

    from benchmarks.placement import main

    bank = tmp_path / "bank"
    bank.mkdir()
    root = Path(__file__).resolve().parent.parent
    shutil.copy(root / "data" / "pile_scans" / "lego_clutter" / "seed77_attempt5.npz", bank)
    assert main(["--banks", str(bank), "--out", "-"]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| lego/ell ")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].split("|")[1:-1]]
    assert cells[1:4] == ["1", "100%", "0%"] and cells[4].startswith("10.7 / 0.0"), cells
    assert cells[7] == "100%", cells                                   # turned
