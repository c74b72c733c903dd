"""Open-set study: how well can each score tell a held-out category from the known ones?

    python -m benchmarks.open_set TRAIN_DIR TEST_DIR [--grips 8] [--out FILE]

TRAIN_DIR and TEST_DIR are ``kiip collect`` folders (e.g. the ones ``kiip reproduce household
--data DIR`` writes: DIR/household_learn_seed0 and DIR/household_test_seed0). As in
``kiip reproduce``'s open-set test, each category is held out of OL-E2E's training in turn (the
others at their first ``--grips`` grasps); every test scan then gets an "unknown" score from
each detector below, higher meaning more likely new:

* ``joint``: the shipped detector of the gripper frame (learning/openset.py: nearest training
  scan in [shape descriptor, network features], over its class threshold);
* ``shape``: the same nearest-neighbour test on the shape descriptor alone;
* ``match``: the canonical frame's voxel matching (learning/shape_match.py), on a network
  trained in the canonical frame;
* ``softmax``: 1 - the highest class probability (the classic baseline).

For each detector the table gives the held-out scans answered unknown and the known scans
answered unknown at the detector's own threshold (ratio 1; softmax: 0.5), and the best any
single threshold could do: the most held-out scans flagged with at most 10% of the known ones
flagged. That threshold is chosen on the test scans themselves, so it is an upper bound for
the score (an oracle), not a calibration a robot could make; if even it stays under the 80%
target, no threshold on that score reaches it.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
from pathlib import Path

import numpy as np

from benchmarks._report import write_report

DETECTORS = ("joint", "shape", "match", "softmax")
MAX_FALSE = 0.10          # the ceiling on known scans answered unknown


def best_under(new_scores, known_scores, max_false: float = MAX_FALSE) -> tuple[float, float]:
    """(share of ``new_scores`` flagged, share of ``known_scores`` flagged) at the threshold
    that flags the most new scans while flagging at most ``max_false`` of the known ones (a
    score above the threshold is flagged). Scores may hold inf; NaN counts as not flagged."""
    new = np.nan_to_num(np.asarray(new_scores, float), nan=-np.inf)
    known = np.nan_to_num(np.asarray(known_scores, float), nan=-np.inf)
    best = (0.0, 0.0)
    for th in np.unique(np.concatenate([new, known, [np.inf]])):
        fk = float(np.mean(known > th)) if len(known) else 0.0
        if fk <= max_false + 1e-12:
            fn = float(np.mean(new > th)) if len(new) else 0.0
            if fn > best[0] or (fn == best[0] and fk < best[1]):
                best = (fn, fk)
    return best


@dc.dataclass
class Scores:
    """One held-out category: per detector, the scores of its test scans and of the known
    test scans, and the threshold the detector itself uses."""

    held_out: str
    new: dict
    known: dict
    own_threshold: dict


def _shape_only(train_grids, train_labels, k, grids):
    from kiip_drake.learning.openset import OpenSetDetector
    empty = np.zeros((len(train_grids), 0))
    det = OpenSetDetector.fit(train_grids, empty, train_labels, k)
    return det.assess(grids, np.zeros((len(grids), 0)))[2]


def held_out_scores(train_scans, test_scans, held: str, grips: int) -> Scores:
    """Trains OL-E2E without ``held`` (gripper frame, and again in the canonical frame) and
    scores every test scan with each detector."""
    from kiip_drake.learning.datasets import grids_and_labels
    from kiip_drake.learning.reproduce import first_grips
    from kiip_drake.learning.train import TrainConfig, train_classifier

    train = first_grips([d for d in train_scans if d["label"] != held], grips)
    grids, labels, names = grids_and_labels(train)
    test = np.stack([np.asarray(d["occupancy"]) for d in test_scans])
    is_new = np.array([d["label"] == held for d in test_scans])
    scores = {}
    gripper = train_classifier("ol-e2e", grids, labels, names,
                               config=TrainConfig(input_frame="gripper"))
    pred = gripper.predict(test)
    scores["joint"] = pred.openset_ratio
    scores["softmax"] = 1.0 - pred.probabilities.max(axis=1)
    scores["shape"] = _shape_only(grids, labels, len(names), test)
    canonical = train_classifier("ol-e2e", grids, labels, names,
                                 config=TrainConfig(input_frame="canonical"))
    scores["match"] = canonical.predict(test).openset_ratio
    own = dict(joint=1.0, shape=1.0, match=1.0, softmax=0.5)
    return Scores(held, {d: s[is_new] for d, s in scores.items()},
                  {d: s[~is_new] for d, s in scores.items()}, own)


def table(rows: list[Scores]) -> list[str]:
    lines = [f"{'held out':<24} {'detector':<8} {'own threshold: new / known':>27} "
             f"{'best with <= 10% known: new / known':>36}"]
    for r in rows:
        for d in DETECTORS:
            new, known = r.new[d], r.known[d]
            th = r.own_threshold[d]
            bn, bk = best_under(new, known)
            lines.append(f"{r.held_out:<24} {d:<8} {np.mean(new > th):>18.0%} / "
                         f"{np.mean(known > th):>4.0%}   {bn:>27.0%} / {bk:>4.0%}")
    lines.append("")
    lines.append(f"{'mean over held-out categories':<33} {'own threshold':>19} "
                 f"{'best with <= 10% known':>36}")
    for d in DETECTORS:
        own = [(np.mean(r.new[d] > r.own_threshold[d]), np.mean(r.known[d] > r.own_threshold[d]))
               for r in rows]
        best = [best_under(r.new[d], r.known[d]) for r in rows]
        lines.append(f"  {d:<31} {np.mean([a for a, _ in own]):>12.0%} / "
                     f"{np.mean([b for _, b in own]):>4.0%}   "
                     f"{np.mean([a for a, _ in best]):>27.0%} / {np.mean([b for _, b in best]):>4.0%}")
    pooled = {d: best_under(np.concatenate([r.new[d] for r in rows]),
                            np.concatenate([r.known[d] for r in rows])) for d in DETECTORS}
    lines.append("one threshold for every held-out category (pooled scores; target 80% / <= 10%):")
    for d in DETECTORS:
        fn, fk = pooled[d]
        lines.append(f"  {d:<31} {fn:>12.0%} / {fk:>4.0%}"
                     f"   ({'reaches' if fn >= 0.8 else 'does not reach'} the target)")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("train", type=Path, help="a kiip collect folder of training scans")
    p.add_argument("test", type=Path, help="a kiip collect folder of test scans")
    p.add_argument("--grips", type=int, default=8, help="training grasps per known object")
    p.add_argument("--out", type=Path, default=None, help="also write the report here")
    args = p.parse_args(argv)
    if args.grips < 1:
        p.error(f"--grips {args.grips}: expected an integer >= 1")
    from kiip_drake.learning.reproduce import complete_scans
    train, test = complete_scans(args.train), complete_scans(args.test)
    names = sorted({d["label"] for d in train})
    if len(names) < 3:
        p.error(f"{args.train}: {len(names)} categories; the study needs at least 3")
    rows = []
    for held in names:
        print(f"[open_set] {held} held out", file=sys.stderr, flush=True)
        rows.append(held_out_scores(train, test, held, args.grips))
    lines = [f"open-set study: {args.train} ({len(train)} scans) / {args.test} ({len(test)} "
             f"scans), OL-E2E on {args.grips} grips of the known objects", ""] + table(rows)
    write_report("\n".join(lines) + "\n", args.out or "-")
    return 0


if __name__ == "__main__":
    sys.exit(main())
