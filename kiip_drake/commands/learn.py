"""``kiip learn``: add labelled scans to the object library (a new category or more instances
of a known one) and retrain the classifier on the whole library."""

import argparse
import sys
from pathlib import Path

from kiip_drake.validate import InputError, check_output_file, positive_int_arg, seed_arg


def library_path_arg(text) -> Path:
    """``type=`` for --library: a file path (a folder, or a path under a file, is refused)."""
    try:
        return check_output_file(text, what="library", probe_write=False)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_library_option(p):
    p.add_argument("--library", type=library_path_arg,
                   help="object library file (default $KIIP_LIBRARY or ~/.kiip/library.sqlite)")


def add_incomplete_option(p):
    from kiip_drake.learning.datasets import MIN_VIEWS_INCOMPLETE
    p.add_argument("--allow-incomplete", action="store_true",
                   help="learn scans that ended in a fault if they have at least "
                   f"{MIN_VIEWS_INCOMPLETE} views (default: refuse them)")


def register(subparsers):
    p = subparsers.add_parser("learn", help="add scans of a category to the object library "
                              "and retrain")
    p.add_argument("--label", required=True, help="category name")
    p.add_argument("scans", nargs="+", type=Path, help="scan files (.npz) or folders")
    add_library_option(p)
    add_incomplete_option(p)
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--threads", type=positive_int_arg, default=None,
                   help="torch CPU threads (default: 2 on an idle 2-core machine, else 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.learning.datasets import check_scans_for_learning, load_scans
    from kiip_drake.learning.learn import learn
    from kiip_drake.learning.library import LibraryError, ObjectLibrary
    from kiip_drake.learning.train import TrainConfig
    from kiip_drake.scanfile import ScanFileError

    try:
        ObjectLibrary.check_label(args.label)
        scans = load_scans(args.scans, require_label=False)
        check_scans_for_learning(scans, allow_incomplete=args.allow_incomplete)
        with ObjectLibrary(args.library) as lib:
            r = learn(lib, args.label, scans, allow_incomplete=args.allow_incomplete,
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
        again = (f"; trained {r.attempts} times: the library changed while training"
                 if r.attempts > 1 else "")
        print(f"retrained {r.model.kind} on {m['num_scans']} scans in {m['train_seconds']:.2f} s"
              f" (model #{r.model_id}){again}; training accuracy {m['train_accuracy']:.1%}")
    return 0
