"""Classifiers judged offline on the robot's own pile scans (issue 16's "calibrate on the pile").

    python -m benchmarks.pile --seeds 0 1 2 3 4 --save-scans /tmp/bank   # the bank: minutes each
    python -m benchmarks.pile_scans /tmp/bank                            # seconds per variant
    python -m benchmarks.pile_scans /tmp/bank --scans-per-object 8 16 --train-seeds 0 1
    python -m benchmarks.pile_scans /tmp/bank --figure f.png --before /tmp/old_bank
    python -m benchmarks.pile_scans /tmp/bank --train-seeds 0 1 --add-pile-scans
    python -m benchmarks.pile_scans /tmp/bank --steps 200 1600 --train-bank data/pile_scans/lego_clutter
    python -m benchmarks.pile_scans data/pile_scans/lego_clutter_200_209 --add-pile-scans \
        --train-bank data/pile_scans/lego_clutter      # + a row on both banks

A bank is the grids a pile episode's robot classified, each with the true label of what it held
(``benchmarks.pile --save-scans``: ``seed<S>_attempt<A>.npz``). For each variant (the number of
training scans per structure and the learning scenario's seed) this trains ``kiip demo``'s
classifier (``learning.pile_learning.learn``: kinematic scans from top-down grasps, OL-E2E) and
reports on the bank: the top label right, flagged unknown, and in its own bin (right, not
unknown and at least ``min_confidence``) for several ``min_confidence`` values, next to what the
episodes' own classifier did. The bank's episodes were driven by their own classifier, so a
variant is judged on the grids that one's grasps produced: a ranking of classifiers, not a pile
outcome (``benchmarks.pile`` is that). The classifiers learn with the bank's pile scenario's
protocol (``--scenario``: its crop; a bank records the crop of its grids). ``--figure`` draws
one scan per label beside the same object's scan in another bank (``--before``).
``--add-pile-scans`` asks whether the robot's own pile scans would teach the classifier what
its kinematic scans do not: each variant is also trained on its kinematic scans plus the bank's
scans of half the pile seeds, and judged on the other half (and the other way round).
``--train-bank`` does the same with another bank (of other pile seeds); with both, a variant is
also trained on the other bank plus the judged bank's other half (does a larger bank help?).
``--steps`` varies the training length. Not a test: a table on stdout (and ``--out``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks._report import write_report

ROOT = Path(__file__).resolve().parent.parent
LEARN = ROOT / "scenarios" / "lego_learn.yaml"
PILE = ROOT / "scenarios" / "lego_clutter.yaml"
RESULTS = ROOT / "benchmarks" / "results" / "pile_scans.txt"
MIN_CONFIDENCES = (0.0, 0.3, 0.5, 0.7)


def load_bank(folder: Path) -> list[dict]:
    """The bank's labelled scans, sorted by name (SystemExit naming a bad file)."""
    from kiip_drake.learning.pile_bank import PileBankError, load_pile_scans

    try:
        return load_pile_scans(folder, require_crop=False)
    except PileBankError as e:
        raise SystemExit(str(e)) from None


def rates(answers, truths, min_confidence: float) -> dict:
    """{right, unknown, own_bin} fractions of (label, confidence, unknown) answers."""
    n = len(truths)
    right = sum(a[0] == t for a, t in zip(answers, truths))
    unknown = sum(bool(a[2]) for a in answers)
    own = sum(a[0] == t and not a[2] and a[1] >= min_confidence
              for a, t in zip(answers, truths))
    return dict(right=right / n, unknown=unknown / n, own_bin=own / n)


def records_crop(bank: list[dict]) -> bool:
    """Whether every scan of the bank records its crop (banks made before they did do not)."""
    return all("grid_origin_G" in d for d in bank)


def check_bank_crop(bank: list[dict], protocol, scenario) -> None:
    """SystemExit when the bank's grids (their recorded crop; older banks have none) are not
    the crop of ``protocol``: a classifier trained on that protocol cannot judge them."""
    from kiip_drake.learning.crop import check_crop, crop_of_scans

    if records_crop(bank):
        try:
            check_crop(crop_of_scans(bank), protocol, "the bank")
        except ValueError as e:
            raise SystemExit(f"{e} (the scenario {scenario}; --scenario: the pile scenario "
                             "the bank was made with)") from None


def bank_crop(d: dict) -> tuple:
    """(grid_origin_G, voxel_size) of a bank scan; a bank from before they were recorded was
    made with the paper's crop (the only one then)."""
    from kiip_drake.protocol import KiipProtocol

    if "grid_origin_G" in d:
        return np.asarray(d["grid_origin_G"], float), float(d["voxel_size"])
    paper = KiipProtocol()
    return paper.grid_origin_G, paper.voxel_size_m


def figure(bank: list[dict], before: list[dict], path: Path, max_rows: int = 5) -> Path:
    """Side views of one scan per true label beside the same object's scan (same seed, same
    true label) in the ``before`` bank: the object as the robot saw it in both."""
    from kiip_drake.plots import plot_grid_projections

    rows, labels = [], set()
    for d in bank:
        old = [b for b in before if b["seed"] == d["seed"] and b["true_label"] == d["true_label"]]
        if d["true_label"] in labels or not old:
            continue
        labels.add(d["true_label"])
        panels = []
        for tag, x in (("before", old[0]), ("after", d)):
            answer = x["predicted"] + ("?" if x["unknown"] else "")
            panels.append((f"{tag}: {answer} {float(x['confidence']):.2f}", x["occupancy"],
                           *bank_crop(x)))
        rows.append((f"seed {d['seed']} {d['true_label']}", panels))
        if len(rows) == max_rows:
            break
    if not rows:
        raise SystemExit("no object of the bank is in the --before bank (same seed and true "
                         "label)")
    return plot_grid_projections(rows, path, title="the robot's pile scans, before and after "
                                 "(side views in the gripper frame; dashed: the crop)")


def regrasp_pairs(bank: list[dict], episodes: list[dict]) -> list[tuple]:
    """(seed, first scan, re-grasp's scan) of every re-grasp in ``episodes`` (benchmarks.pile
    --json: an attempt whose purpose is "re-grasp of attempt K") whose two scans are in the
    bank (the same seed's files of attempts K and the re-grasp's)."""
    by = {(int(d["seed"]), int(d["attempt"])): d for d in bank}
    pairs = []
    for ep in episodes:
        for a in ep["attempts"]:
            purpose = a.get("purpose", "")
            if not purpose.startswith("re-grasp of attempt "):
                continue
            first = int(purpose.split()[3])
            key1, key2 = (int(ep["seed"]), first), (int(ep["seed"]), int(a["index"]))
            if key1 in by and key2 in by:
                pairs.append((int(ep["seed"]), by[key1], by[key2]))
    return pairs


def regrasp_figure(pairs, path: Path, max_rows: int = 5) -> Path:
    """Side views of the first scan and the re-grasp's scan of re-grasped objects."""
    from kiip_drake.plots import plot_grid_projections

    if not pairs:
        raise SystemExit("no re-grasp of the episodes has both its scans in the bank")
    rows = []
    for seed, a, b in pairs[:max_rows]:
        panels = [(f"{tag} (attempt {x['attempt']}): {x['predicted']}"
                   f"{'?' if x['unknown'] else ''} {float(x['confidence']):.2f}",
                   x["occupancy"], *bank_crop(x)) for tag, x in (("first", a), ("re-grasp", b))]
        rows.append((f"seed {seed} {a['true_label']}", panels))
    return plot_grid_projections(rows, path, title="re-grasps: the object as the robot saw it "
                                 "in the first grasp and after setting it down and picking it "
                                 "up again (side views in the gripper frame)")


def seed_folds(bank: list[dict]) -> list[set]:
    """The bank's pile seeds in two halves (sorted; the first half the smaller): the folds of
    ``--add-pile-scans``. ValueError for a bank of one seed."""
    seeds = sorted({int(d["seed"]) for d in bank})
    if len(seeds) < 2:
        raise ValueError(f"--add-pile-scans needs a bank of at least 2 pile seeds, not {seeds}")
    half = len(seeds) // 2
    return [set(seeds[:half]), set(seeds[half:])]


def variant(scans_per_object: int, seed: int, bank: list[dict], protocol, *,
            steps: int, add_pile_scans: bool = False,
            train_bank: list[dict] | None = None) -> list[tuple[str, list[tuple]]]:
    """The answers on the bank of ``kiip demo``'s classifier trained with these settings
    (``learning.pile_learning``: kinematic scans with ``protocol``, the bank's pile
    scenario's, from top-down grasps; OL-E2E for at least ``steps`` optimizer steps), as
    [(row name, answers)]. With ``add_pile_scans`` also those of the same classifier trained
    on its kinematic scans plus the bank's scans of the other half of the pile seeds
    (``seed_folds``): each scan is answered by a classifier that never saw its pile episode.
    With ``train_bank`` (training scan dicts of other pile seeds) also those of the classifier
    trained on the kinematic scans plus these, and with both, those of classifiers trained on
    the kinematic scans, ``train_bank`` and the other half's scans (is a larger bank better?)."""
    from kiip_drake.learning.pile_bank import as_training_scan
    from kiip_drake.learning.pile_learning import (collect_training_scans, fit_classifier,
                                                   learning_scenario)

    scenario = learning_scenario(LEARN, scans_per_object, seed=seed, protocol=protocol)
    with tempfile.TemporaryDirectory(prefix="kiip_pile_scans_") as tmp:
        kinematic, _ = collect_training_scans(scenario, Path(tmp), workers=1, log=None)
    name = f"learn(): {scans_per_object}/object, seed {seed}, {steps} steps"
    clf, _ = fit_classifier(kinematic, steps=steps)
    rows = [(name, [clf(d["occupancy"]) for d in bank])]

    def crossed(base):
        """The answers of classifiers trained on ``base`` plus the bank's scans of the other
        fold's pile seeds (each scan judged by one that never saw its episode)."""
        out = [None] * len(bank)
        for fold in seed_folds(bank):
            extra = [as_training_scan(d) for d in bank if int(d["seed"]) not in fold]
            clf, _ = fit_classifier(base + extra, steps=steps)
            for i, d in enumerate(bank):
                if int(d["seed"]) in fold:
                    out[i] = clf(d["occupancy"])
        return out

    if add_pile_scans:
        rows.append(("  + the other seeds' pile scans", crossed(kinematic)))
    if train_bank:
        clf, _ = fit_classifier(kinematic + train_bank, steps=steps)
        rows.append((f"  + {len(train_bank)} pile scans of --train-bank",
                     [clf(d["occupancy"]) for d in bank]))
    if train_bank and add_pile_scans:
        # A bank grown by the judged bank's other half: does a larger bank help?
        rows.append(("  + --train-bank + the other seeds' scans",
                     crossed(kinematic + train_bank)))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bank", type=Path, help="a folder of benchmarks.pile --save-scans")
    p.add_argument("--scans-per-object", type=int, nargs="*", default=[8],
                   help="training scans per structure, one variant each (none: only the "
                   "episodes' own answers)")
    p.add_argument("--train-seeds", type=int, nargs="+", default=[0])
    p.add_argument("--scenario", type=Path, default=PILE,
                   help="the pile scenario the bank was made with: its protocol (the crop) is "
                   "the training scans' (default: scenarios/lego_clutter.yaml)")
    p.add_argument("--out", type=Path, default=RESULTS, help="report file ('-': none)")
    p.add_argument("--figure", type=Path, help="a PNG of one scan per label beside the same "
                   "object's scan in the --before bank")
    p.add_argument("--before", type=Path, help="another bank (e.g. made before a change)")
    p.add_argument("--add-pile-scans", action="store_true",
                   help="also train each variant on its kinematic scans plus the bank's own "
                   "pile scans, 2-fold by pile seed (a scan is judged by a classifier that did "
                   "not see its episode); with --train-bank also on both banks that way")
    p.add_argument("--steps", type=int, nargs="+", default=None,
                   help="OL-E2E's optimizer steps, one variant each (default: the pile's, "
                   "learning/pile_learning.py PILE_TRAINING_STEPS)")
    p.add_argument("--train-bank", type=Path, default=None,
                   help="also train each variant on its kinematic scans plus this bank's pile "
                   "scans (e.g. data/pile_scans/lego_clutter); it must share no pile seed "
                   "with the judged bank")
    p.add_argument("--regrasp-figure", type=Path, default=None,
                   help="a PNG of the first and the second scan of re-grasped objects (needs "
                   "--episodes)")
    p.add_argument("--episodes", type=Path, default=None,
                   help="the benchmarks.pile --json report of the episodes that made the bank")
    args = p.parse_args(argv)
    if (args.figure is None) != (args.before is None):
        p.error("--figure and --before go together")
    if (args.regrasp_figure is None) != (args.episodes is None):
        p.error("--regrasp-figure and --episodes go together")
    bank = load_bank(args.bank)
    if args.regrasp_figure is not None:
        import json
        pairs = regrasp_pairs(bank, json.loads(args.episodes.read_text()))
        print(f"wrote {regrasp_figure(pairs, args.regrasp_figure)} ({len(pairs)} re-grasps "
              "in the bank)")
    if args.add_pile_scans:
        try:
            seed_folds(bank)
        except ValueError as e:
            p.error(str(e))
        if not records_crop(bank):
            p.error(f"--add-pile-scans: the bank {args.bank} does not record its crop (made "
                    "before banks did): its scans cannot be training scans")
    if args.figure is not None:
        print(f"wrote {figure(bank, load_bank(args.before), args.figure)}")
    from kiip_drake.learning.pile_learning import PILE_TRAINING_STEPS
    from kiip_drake.scenario import load_scenario
    protocol = load_scenario(args.scenario).protocol
    check_bank_crop(bank, protocol, args.scenario)
    train_bank = None
    if args.train_bank is not None:
        from kiip_drake.learning.pile_bank import as_training_scan
        other = load_bank(args.train_bank)
        check_bank_crop(other, protocol, args.scenario)
        shared = sorted({int(d["seed"]) for d in other} & {int(d["seed"]) for d in bank})
        if shared:
            p.error(f"--train-bank {args.train_bank} holds scans of pile seeds {shared}, which "
                    "the judged bank holds too")
        train_bank = [as_training_scan(d) for d in other]
    truths = [d["true_label"] for d in bank]
    seeds = sorted({int(d["seed"]) for d in bank})
    lines = [f"pile scans: {len(bank)} grids the robot classified in pile episodes of seeds "
             f"{seeds} ({args.bank})", "",
             f"{'classifier':<44}{'right':>7}{'unknown':>9}  own bin at min_confidence "
             + "  ".join(f"{c:g}" for c in MIN_CONFIDENCES)]

    def row(name, answers):
        r0 = rates(answers, truths, 0.0)
        own = "  ".join(f"{rates(answers, truths, c)['own_bin']:.0%}" for c in MIN_CONFIDENCES)
        lines.append(f"{name:<44}{r0['right']:>7.0%}{r0['unknown']:>9.0%}  {own}")

    row("the episodes' own", [(d["predicted"], float(d["confidence"]), bool(d["unknown"]))
                              for d in bank])
    for n in args.scans_per_object:
        for seed in args.train_seeds:
            for steps in args.steps or [PILE_TRAINING_STEPS]:
                w = time.perf_counter()
                for name, answers in variant(n, seed, bank, protocol, steps=steps,
                                             add_pile_scans=args.add_pile_scans,
                                             train_bank=train_bank):
                    row(name, answers)
                print(f"[pile_scans] {n} scans per object, learn seed {seed}, {steps} steps: "
                      f"{time.perf_counter() - w:.0f} s", file=sys.stderr, flush=True)
    per = {}
    for d in bank:
        per.setdefault(d["true_label"], []).append(d)
    lines += ["", "the episodes' own answers per true label (right / flagged unknown / n):"]
    for label, ds in sorted(per.items()):
        right = sum(d["predicted"] == label for d in ds)
        unk = sum(bool(d["unknown"]) for d in ds)
        lines.append(f"  {label:<16}{right:>3} / {unk:>3} / {len(ds):>3}")
    write_report("\n".join(lines) + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
