"""``kiip learn``: add labelled scans to the object library (a new category or more instances
of a known one) and retrain the classifier on the whole library."""

import sys
from pathlib import Path


def add_library_option(p):
    p.add_argument("--library", type=Path, help="object library file (default $KIIP_LIBRARY "
                   "or ~/.kiip/library.sqlite)")


def register(subparsers):
    p = subparsers.add_parser("learn", help="add scans of a category to the object library "
                              "and retrain")
    p.add_argument("--label", required=True, help="category name")
    p.add_argument("scans", nargs="+", type=Path, help="scan files (.npz) or folders")
    add_library_option(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: 2 on an idle 2-core machine, else 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.learning.datasets import load_scans
    from kiip_drake.learning.learn import learn
    from kiip_drake.learning.library import LibraryError, ObjectLibrary
    from kiip_drake.learning.train import TrainConfig
    from kiip_drake.scanfile import ScanFileError

    try:
        scans = load_scans(args.scans, require_label=False)
        with ObjectLibrary(args.library) as lib:
            r = learn(lib, args.label, scans,
                      config=TrainConfig(seed=args.seed, threads=args.threads))
            path = lib.path
    except (ScanFileError, LibraryError, ValueError) as e:
        print(f"kiip learn: error: {e}", file=sys.stderr)
        return 2
    print(f"{path}: added {r.added} new scan(s) of '{args.label}' "
          f"({len(scans) - r.added} already there)")
    print("categories: " + ", ".join(f"{n} ({k})" for n, k in r.categories))
    if r.model is None:
        print("need scans of at least 2 categories to train a classifier")
    else:
        m = r.model.metrics
        print(f"retrained {r.model.kind} on {m['num_scans']} scans in {m['train_seconds']:.2f} s"
              f" (model #{r.model_id}); training accuracy {m['train_accuracy']:.1%}")
    return 0
