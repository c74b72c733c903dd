"""Stopping a scan early: how many of its views does the pile's classifier need?

    python -m benchmarks.scan_views [--scenario scenarios/lego_clutter.yaml] [--per-object 6]
                                    [--seed 500] [--model CKPT] [--out FILE]
    python -m benchmarks.scan_views --reports RUN.json[.gz] ... [--out FILE]

The scan is about half of the robot's time per object in the pile (18.7 s of ~70 s), and issue
14 asks whether the robot could stop once the classifier is sure. This scans the scenario's
objects in kinematic fidelity with the pile's top-down grasps (``--per-object`` grasps each,
grasp and noise seeds from ``--seed``, not the training's) under the scenario's protocol (the
pile's crop), keeps the grid after each view (``scan.run_scan``'s ``on_view``), and gives the
grid of the first k views, k = 1 .. all, to ``kiip demo``'s classifier (the pile benchmark's:
``learning.pile_learning.learn`` on scenarios/lego_learn.yaml and the shipped bank of pile
scans; or ``--model``, a checkpoint of the pile's crop). It prints

1. against k: the share of scans labelled right (not unknown), and the mean confidence;
2. stop rules "stop at the first k >= k_min whose answer has confidence >= c": their share
   right and mean number of views, beside the full scan's, and the robot time they would save
   at the pile's 18.7 s per 20-pose scan.

These are in-hand scans of the kinematic station, not the pile's own (a pile scan's grasp comes
from the planner, in contact physics): they rank stop rules, and a rule's effect on the pile is
``benchmarks.pile``'s to show. Progress goes to stderr.

With ``--reports`` it reads the pile's own scans instead: ``benchmarks.pile --json`` reports
keep the classifier's answer after each view of each scan (``Attempt.scan_view_answers``), and
the truth names what the attempt held. Only scans that integrated every view count (a scan cut
short by a fall, or stopped early, has no full answer to compare with).

The stop rules are the robot's (``task.decisions.scan_can_stop``, PileConfig
.stop_scan_min_views and .stop_scan_confidence): the first k >= k_min whose answer is sure
(confidence >= c, not unknown) and names the same class as the answer after k - 1 views.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks._report import write_report
from kiip_drake.task.decisions import scan_can_stop

ROOT = Path(__file__).resolve().parent.parent
PILE = ROOT / "scenarios" / "lego_clutter.yaml"
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
PILE_SCAN_S = 18.7          # a 20-pose scan in the pile (benchmarks/results/pile.txt)
RULES = [(k_min, c) for k_min in (4, 8, 10, 13, 16) for c in (0.9, 0.95, 0.99)]


def right(answer, truth: str) -> bool:
    label, unknown = answer[0], answer[2]
    return label == truth and not unknown


def stop_rule(answers, k_min: int, min_confidence: float) -> int:
    """Index (0-based) of the view after which a scan with per-view ``answers`` ((label,
    confidence, unknown[, occupied voxels]) after 1, 2, ... views) stops by the robot's rule
    (``decisions.scan_can_stop``, every label having a bin); the last view when it does not."""
    labelled = [(k + 1, *a) for k, a in enumerate(answers)]
    labels = {a[0] for a in answers if a[0]}
    for k in range(1, len(answers)):
        if scan_can_stop(labelled[:k + 1], min_views=k_min, min_confidence=min_confidence,
                         bin_labels=labels):
            return k
    return len(answers) - 1


def report_answers(docs, num_poses: int) -> tuple[list, list]:
    """(per scan, the answers after each view; the true labels) of the pile reports' scans
    that integrated all ``num_poses`` views and whose attempt held one object by the truth."""
    per_scan, truths = [], []
    for d in docs:
        for a in d["attempts"]:
            if a.get("held_truth", -1) < 0:
                continue
            truth = d["objects"][a["held_truth"]]["true_label"]
            for scan in a.get("scan_view_answers") or []:
                if [v for v, *_ in scan] == list(range(1, num_poses + 1)):
                    # (label, confidence, unknown[, occupied voxels]: reports since the
                    # early stop count the voxels)
                    per_scan.append([tuple(answer[1:]) for answer in scan])
                    truths.append(truth)
    return per_scan, truths


def views_table(per_scan, truths) -> list[str]:
    """The report's lines for ``per_scan`` (per scan, the answers after each view) and the
    true labels ``truths``."""
    n = min(len(a) for a in per_scan)
    lines = ["views  labelled right  mean confidence"]
    for k in range(n):
        ok = np.mean([right(a[k], t) for a, t in zip(per_scan, truths)])
        conf = np.mean([a[k][1] for a in per_scan])
        lines.append(f"{k + 1:>5}  {ok:>14.0%}  {conf:>15.2f}")
    full = [right(a[-1], t) for a, t in zip(per_scan, truths)]
    lines += ["", f"stop rule (k >= k_min, confidence >= c,   right   mean views   robot s "
              f"saved per scan   lost   gained", f"{'same label at k - 1)':<44}"
              f"{'':>27}(at {PILE_SCAN_S} s per {n} views)",
              f"{'the full scan':<44} {np.mean(full):>5.0%}   {n:>10.1f}   {0.0:>8.1f}"]
    for k_min, c in RULES:
        stops = [stop_rule(a, k_min, c) for a in per_scan]
        ok = [right(a[s], t) for a, s, t in zip(per_scan, stops, truths)]
        views = np.mean(stops) + 1
        lost = sum(f and not o for f, o in zip(full, ok))
        gained = sum(o and not f for f, o in zip(full, ok))
        lines.append(f"{f'k_min {k_min}, c {c:.2f}':<44} {np.mean(ok):>5.0%}   {views:>10.1f}   "
                     f"{PILE_SCAN_S * (n - views) / n:>8.1f}{'':>18}{lost:>4}   {gained:>6}")
    return lines


def _classifier(model_path: Path | None, protocol):
    from kiip_drake.learning.checkpoint import load_checkpoint
    from kiip_drake.pile.classify import from_trained_model
    if model_path is not None:
        model = load_checkpoint(model_path)
        return from_trained_model(model), f"{model_path}"
    from kiip_drake.learning.pile_bank import PILE_SCANS
    from kiip_drake.learning.pile_learning import learn
    with tempfile.TemporaryDirectory(prefix="kiip_scan_views_") as tmp:
        clf, info = learn(LEARN, Path(tmp), log=None, protocol=protocol, pile_scans=PILE_SCANS)
    return clf, (f"kiip demo's learn(): {info['scans']} kinematic scans + {info['pile_scans']} "
                 "pile scans of the shipped bank")


def scan_answers(scenario, classify, log) -> tuple[list, list]:
    """(per scan, the classifier's answers after each view; the true labels), for every
    planned item of ``scenario``, run here one after another."""
    from kiip_drake.dataset import item_scan, plan
    from kiip_drake.scan import run_scan

    per_scan, truths = [], []
    items = plan(scenario)
    for i, item in enumerate(items):
        grids = []
        result = run_scan(item_scan(item, scenario), on_view=lambda k, g: grids.append(g))
        if not result.complete:
            log(f"[scan_views] {item.relpath}: incomplete ({'; '.join(result.faults)}), "
                "left out")
            continue
        per_scan.append([classify(g) for g in grids])
        truths.append(item.label)
        log(f"[scan_views] {i + 1}/{len(items)} {item.label}: after all views "
            f"{per_scan[-1][-1][0]} {per_scan[-1][-1][1]:.2f}")
    return per_scan, truths


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", type=Path, default=PILE,
                   help="objects and protocol (default: the pile's)")
    p.add_argument("--per-object", type=int, default=6, help="scans per object")
    p.add_argument("--seed", type=int, default=500, help="grasp and noise seeds start here")
    p.add_argument("--model", type=Path, default=None,
                   help="a classifier checkpoint (default: train kiip demo's, ~2 min)")
    p.add_argument("--out", type=Path, default=None, help="also write the report here")
    p.add_argument("--reports", type=Path, nargs="+", default=None,
                   help="read the pile's own scans from these benchmarks.pile --json reports "
                        "instead of scanning")
    args = p.parse_args(argv)
    if args.reports:
        return _from_reports(args)
    if args.per_object < 1:
        p.error(f"--per-object {args.per_object}: expected an integer >= 1")
    from kiip_drake.learning.pile_learning import PILE_GRASPS, learning_scenario
    t0 = time.perf_counter()
    scenario = learning_scenario(args.scenario, args.per_object, PILE_GRASPS, args.seed)
    log("[scan_views] the classifier" + ("" if args.model else ": training kiip demo's"))
    classify, desc = _classifier(args.model, scenario.protocol)
    per_scan, truths = scan_answers(scenario, classify, log)
    if not per_scan:
        p.error("no complete scan")
    lines = [f"scan views benchmark ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}): "
             f"{len(per_scan)} kinematic scans of {args.scenario.name}'s objects, top-down "
             f"grasps, seeds from {args.seed}; {scenario.protocol.num_poses}-pose protocol",
             f"classifier: {desc}", ""] + views_table(per_scan, truths)
    lines.append(f"\nbenchmark wall time {time.perf_counter() - t0:.0f} s")
    write_report("\n".join(lines) + "\n", args.out or "-")
    return 0


def _from_reports(args) -> int:
    from benchmarks.evidence import load_reports
    from kiip_drake.scenario import load_scenario
    n = load_scenario(args.scenario).protocol.num_poses
    docs = load_reports(args.reports)
    per_scan, truths = report_answers(docs, n)
    if not per_scan:
        raise SystemExit(f"no scan of {n} views with per-view answers in {args.reports} "
                         "(reports before session 18 have none)")
    seeds = sorted({d["seed"] for d in docs})
    now = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    lines = [f"scan views of the pile's own scans ({now}): {len(per_scan)} complete {n}-view "
             "scans of objects the truth names, "
             f"{len(docs)} episodes (seeds {', '.join(map(str, seeds))})",
             f"reports: {', '.join(p.name for p in args.reports)}", ""]
    lines += views_table(per_scan, truths)
    write_report("\n".join(lines) + "\n", args.out or "-")
    return 0


if __name__ == "__main__":
    sys.exit(main())
