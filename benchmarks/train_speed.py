"""Benchmark of learning from KIIP scans: OL-E2E training time on 80 scans, the accuracy table
on primitive scans, and the open-set rates.

    python -m benchmarks.train_speed [--scans DIR] [--repeats R] [--cache DIR] [--fg PATH]

Without --scans it makes (and caches, default ~/.kiip/cache/primitives) real simulated scans of
the five primitives of ``kiip_drake.learning.datasets.PRIMITIVE_CLASSES``: grasp seeds 0..15
for training (80 scans) and 100..105 for testing (~2 s per scan, 2 processes; a scan that
faults is left out). With --scans, a folder of labelled scan files whose first 16 grasps per
label (by file-name order) train and the rest test.

1. Training seconds of OL-E2E on 80 scans (the command's metric: the training loop, without
   loading), ``--repeats`` times on 2 threads and on 1 thread, with the load average (the
   machine is shared: other work on the second core slows 2 torch threads badly).
2. ``reproduce`` on the scans: OL-E2E (plus FG and FG-OL with --fg) at 1, 2, 4, 8, 16 grips.
3. Open set: each category held out of training in turn (16 grips of the others): the share of
   its scans answered "unknown", and the share of the known test scans answered "unknown".
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def log(msg):
    print(f"[train_speed] {msg}", file=sys.stderr, flush=True)


def load_or_make(args):
    from kiip_drake.learning.datasets import load_scans, make_scans, primitive_jobs

    if args.scans:
        scans = load_scans([args.scans])
        return ([d for d in scans if d["grasp_index"] < 16],
                [d for d in scans if d["grasp_index"] >= 16])
    cache = Path(args.cache)
    log(f"scans of the primitives (cached in {cache}) ...")
    train = make_scans(primitive_jobs(grasp_seeds=range(16)), out_dir=cache, skip_faulted=True)
    test = make_scans(primitive_jobs(grasp_seeds=range(100, 106)), out_dir=cache,
                      skip_faulted=True)
    for d in test:
        d["grasp_index"] += 100
    return train, test


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=Path)
    ap.add_argument("--cache", default=str(Path.home() / ".kiip" / "cache" / "primitives"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fg", type=Path, help="pretrained FG checkpoint: adds FG and FG-OL")
    args = ap.parse_args(argv)

    from kiip_drake.learning.checkpoint import load_checkpoint
    from kiip_drake.learning.datasets import grids_and_labels
    from kiip_drake.learning.reproduce import reproduce
    from kiip_drake.learning.train import TrainConfig, train_classifier

    train, test = load_or_make(args)
    x, y, names = grids_and_labels(train)
    print(f"# Learning benchmark: {len(train)} training scans, {len(test)} test scans, "
          f"classes {names}; {os.cpu_count()} CPUs")
    print("\n## 1. OL-E2E training time on", len(x), "scans (s)")
    for threads in (2, 1):
        times, loads = [], []
        for r in range(args.repeats):
            loads.append(os.getloadavg()[0])
            m = train_classifier("ol-e2e", x, y, names, config=TrainConfig(seed=r,
                                                                          threads=threads))
            times.append(m.metrics["train_seconds"])
        print(f"threads {threads}: median {statistics.median(times):.2f}, min {min(times):.2f}, "
              f"max {max(times):.2f} ({m.metrics['epochs']} epochs; 1-min load average "
              f"{min(loads):.1f}..{max(loads):.1f}) -- each: "
              + ", ".join(f"{t:.2f}" for t in times))

    nets = ["ol-e2e"]
    fg = None
    if args.fg:
        fg = load_checkpoint(args.fg).module
        nets = ["fg", "fg-ol", "ol-e2e"]
    print("\n## 2. Accuracy on the test scans vs grips per object in training\n")
    result = reproduce(train, test, [1, 2, 4, 8, 16], networks=nets, fg=fg, log=log,
                       title="primitives (simulated KIIP scans)")
    print(result.table())

    print("\n## 3. Open set: one category held out of training (16 grips of the others)\n")
    print("| held out | its scans answered unknown | known test scans answered unknown | "
          "known test accuracy |\n|---|---|---|---|")
    new_rates, known_rates = [], []
    for held in names:
        tr = [d for d in train if d["label"] != held]
        kn = [d for d in test if d["label"] != held]
        nw = [d for d in train + test if d["label"] == held]
        gx, gy, gnames = grids_and_labels(tr)
        m = train_classifier("ol-e2e", gx, gy, gnames, config=TrainConfig(seed=0))
        pk = m.predict(np.stack([d["occupancy"] for d in kn]))
        pn = m.predict(np.stack([d["occupancy"] for d in nw]))
        acc = np.mean(np.array(pk.labels) == np.array([d["label"] for d in kn]))
        new_rates.append(pn.unknown.mean())
        known_rates.append(pk.unknown.mean())
        print(f"| {held} | {pn.unknown.mean():.0%} ({len(nw)}) | {pk.unknown.mean():.0%} "
              f"({len(kn)}) | {acc:.0%} |")
    print(f"| **mean** | **{np.mean(new_rates):.0%}** | **{np.mean(known_rates):.0%}** | |")
    return 0


if __name__ == "__main__":
    t0 = time.time()
    rc = main()
    log(f"done in {time.time() - t0:.0f} s")
    sys.exit(rc)
