"""``kiip classify``: the object library's classifier (or a checkpoint's) on scan files: a
category name, or "unknown" for a scan that fits none of them."""

import sys
from pathlib import Path

from kiip_drake.commands.learn import add_library_option


def register(subparsers):
    p = subparsers.add_parser("classify", help="classify scans with the library's model: a "
                              "label or 'unknown'")
    p.add_argument("scans", nargs="+", type=Path, help="scan files (.npz) or folders")
    add_library_option(p)
    p.add_argument("--model", type=Path, help="use this checkpoint instead of the library's")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from kiip_drake.learning.checkpoint import CheckpointError, load_checkpoint
    from kiip_drake.learning.datasets import load_scans
    from kiip_drake.learning.library import LibraryError, ObjectLibrary
    from kiip_drake.learning.model import UNKNOWN
    from kiip_drake.scanfile import ScanFileError

    try:
        scans = load_scans(args.scans, require_label=False)
        if args.model is not None:
            model = load_checkpoint(args.model)
        else:
            with ObjectLibrary(args.library, readonly=True) as lib:
                model = lib.latest_model()
                if model is None:
                    raise LibraryError(f"{lib.path}: no trained model yet (use `kiip learn "
                                       "--label NAME SCAN...` with 2 or more categories)")
                info, version = lib.latest_model_info(), lib.version()
                if info["library_version"] != version:
                    print(f"kiip classify: warning: model #{info['id']} was trained on library "
                          f"version {info['library_version']}, the library is at version "
                          f"{version} (changed since; `kiip learn` retrains)", file=sys.stderr)
        pred = model.predict(np.stack([d["occupancy"] for d in scans]))
    except (ScanFileError, CheckpointError, LibraryError, ValueError) as e:
        print(f"kiip classify: error: {e}", file=sys.stderr)
        return 2
    for d, label, p, unk, ratio in zip(scans, pred.labels, pred.probabilities, pred.unknown,
                                       pred.openset_ratio):
        answer = UNKNOWN if unk else label
        detail = (f"nearest known: {label}, " if unk else "") + \
            f"p={p.max():.2f}, novelty {ratio:.2f} (> 1 is unknown)"
        print(f"{d['path']}: {answer}  ({detail})")
    return 0
