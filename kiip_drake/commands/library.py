"""``kiip library``: what the object library holds; ``kiip forget``: remove a category or scans
from it (then retrain, as ``kiip learn`` does)."""

import sys
from pathlib import Path

from kiip_drake.commands.learn import add_library_option
from kiip_drake.validate import positive_int_arg, seed_arg


def register(subparsers):
    p = subparsers.add_parser("library", help="list the object library's categories, scans "
                              "and models")
    add_library_option(p)
    p.add_argument("--scans", action="store_true", help="list every scan (id, object, source)")
    p.set_defaults(func=run_list)

    f = subparsers.add_parser("forget", help="remove a category or scans from the object "
                              "library, then retrain")
    what = f.add_mutually_exclusive_group(required=True)
    what.add_argument("--label", help="remove this category and all its scans")
    what.add_argument("--scan", nargs="+", type=Path, metavar="FILE",
                      help="remove the stored copies of these scan files")
    what.add_argument("--scan-id", nargs="+", type=positive_int_arg, metavar="ID",
                      help="remove scans by id (see `kiip library --scans`)")
    add_library_option(f)
    f.add_argument("--seed", type=seed_arg, default=0, help="training seed of the retraining")
    f.set_defaults(func=run_forget)


def run_list(args) -> int:
    from kiip_drake.learning.library import LibraryError, ObjectLibrary

    try:
        with ObjectLibrary(args.library, readonly=True) as lib:
            version, scans = lib.snapshot()
            cats, models = lib.categories(), lib.models()
            path = lib.path
    except LibraryError as e:
        print(f"kiip library: error: {e}", file=sys.stderr)
        return 2
    print(f"{path}: version {version}, {len(cats)} categories, {len(scans)} scans, "
          f"{len(models)} models")
    for name, n in cats:
        print(f"  {name}: {n} scans")
        if args.scans:
            for d in (d for d in scans if d["label"] == name):
                print(f"    #{d['id']} {d['object'] or '-'} ({d['path'] or 'no source'}, "
                      f"{int(d['occupancy'].sum())} voxels)")
    if models:
        m = models[-1]
        state = ("current" if m["library_version"] == version else
                 f"STALE: trained on version {m['library_version']}")
        print(f"active model #{m['id']}: {m['kind']} on {m['num_scans']} scans, classes "
              f"{', '.join(m['class_names'])} ({state})")
    else:
        print("no model yet (`kiip learn` trains one once there are 2 categories)")
    return 0


def _scan_ids(lib, args) -> list[int]:
    """The ids of the scans that ``--scan`` / ``--scan-id`` name; LibraryError if one is not
    in the library."""
    from kiip_drake.learning.datasets import load_scans
    from kiip_drake.learning.library import LibraryError

    if args.scan_id:
        known = {d["id"] for d in lib.scans()}
        missing = sorted(set(args.scan_id) - known)
        if missing:
            raise LibraryError(f"{lib.path}: no scan with id {missing} (see `kiip library "
                               "--scans`)")
        return list(args.scan_id)
    ids = []
    for d in load_scans(args.scan, require_label=False):
        found = lib.find_scans(lib.scan_digest(d))
        if not found:
            raise LibraryError(f"{d['path']}: this scan is not in {lib.path}")
        ids.extend(i for i, _ in found)
    return ids


def run_forget(args) -> int:
    from kiip_drake.learning.learn import retrain
    from kiip_drake.learning.library import LibraryError, ObjectLibrary
    from kiip_drake.learning.train import TrainConfig
    from kiip_drake.scanfile import ScanFileError

    try:
        if args.label is not None:
            ObjectLibrary.check_label(args.label)
        with ObjectLibrary(args.library, readonly=True):
            pass   # refuses a missing or foreign file before opening it for writing
        with ObjectLibrary(args.library) as lib:
            if args.label is not None:
                if not lib.remove_category(args.label):
                    raise LibraryError(f"{lib.path}: no category {args.label!r} (categories: "
                                       f"{[n for n, _ in lib.categories()]})")
                print(f"{lib.path}: removed category '{args.label}' and its scans")
            else:
                n = lib.remove_scans(_scan_ids(lib, args))
                print(f"{lib.path}: removed {n} scan(s)")
            out = retrain(lib, config=TrainConfig(seed=args.seed))
            if out is None:
                gone = lib.remove_models()
                print(f"fewer than 2 categories left: no classifier ({gone} old model(s) "
                      "removed: they knew the removed category)")
            else:
                model, model_id, _ = out
                print(f"retrained {model.kind} on {model.metrics['num_scans']} scans (model "
                      f"#{model_id}): {', '.join(model.class_names)}")
    except (LibraryError, ScanFileError, ValueError) as e:
        print(f"kiip forget: error: {e}", file=sys.stderr)
        return 2
    return 0
