"""``kiip train``: train FG (nearest neighbour), FG-OL or OL-E2E on labelled scan files."""

import sys
from pathlib import Path

from kiip_drake.commands.learn import add_incomplete_option
from kiip_drake.validate import input_file_arg, output_file_arg, positive_int_arg, seed_arg

NETWORK_CHOICES = ("ol-e2e", "fg-ol", "fg")


def register(subparsers):
    p = subparsers.add_parser("train", help="train a classifier on labelled scan files/folders")
    p.add_argument("scans", nargs="+", type=Path, help="scan files (.npz) or folders of them")
    p.add_argument("--network", choices=NETWORK_CHOICES, default="ol-e2e")
    p.add_argument("--out", type=output_file_arg(".pt"), required=True,
                   help="checkpoint to write (.pt)")
    p.add_argument("--fg", type=input_file_arg, help="pretrained FG checkpoint for fg / fg-ol "
                   "(default $KIIP_FG or ~/.kiip/fg.pt; see `kiip pretrain`)")
    add_training_options(p)
    add_incomplete_option(p)
    p.set_defaults(func=run)


def add_training_options(p):
    p.add_argument("--epochs", type=positive_int_arg, help="default per network (ol-e2e 40)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--threads", type=positive_int_arg, default=None,
                   help="torch CPU threads (default: 2 on an idle 2-core machine, else 1)")
    p.add_argument("--no-augment", action="store_true",
                   help="no grasp-variation augmentation (roll about y_G, insertion shift)")


def training_config(args):
    from kiip_drake.learning.train import TrainConfig

    return TrainConfig(epochs=args.epochs, seed=args.seed, threads=args.threads,
                       augment=not args.no_augment)


def load_fg(path, needed: bool):
    """The pretrained FG module from ``path`` (or the default), or None if not ``needed``."""
    if not needed:
        return None
    from kiip_drake.learning.checkpoint import CheckpointError, load_checkpoint
    from kiip_drake.learning.pretrain import default_fg_path

    path = path or default_fg_path()
    if not Path(path).exists():
        raise CheckpointError(f"{path}: no pretrained FG checkpoint (run `kiip pretrain` or "
                              "pass --fg PATH)")
    model = load_checkpoint(path)
    if model.kind != "fg-base":
        raise CheckpointError(f"{path}: is a {model.kind!r} model, expected a pretrained FG "
                              "(kind 'fg-base')")
    return model.module


def run(args) -> int:
    from kiip_drake.learning.checkpoint import CheckpointError, save_checkpoint
    from kiip_drake.learning.crop import crop_of_scans
    from kiip_drake.learning.datasets import (check_scans_for_learning, grids_and_labels,
                                              load_scans)
    from kiip_drake.learning.train import train_classifier
    from kiip_drake.scanfile import ScanFileError

    try:
        scans = load_scans(args.scans)
        check_scans_for_learning(scans, allow_incomplete=args.allow_incomplete)
        grids, labels, names = grids_and_labels(scans)
        fg = load_fg(args.fg, args.network != "ol-e2e")
        print(f"training {args.network} on {len(scans)} scans of {len(names)} classes: "
              + ", ".join(f"{n} ({int((labels == i).sum())})" for i, n in enumerate(names)),
              file=sys.stderr)
        model = train_classifier(args.network, grids, labels, names, fg=fg,
                                 config=training_config(args))
        model.crop = crop_of_scans(scans)      # kiip run --model checks it
    except (ScanFileError, CheckpointError, ValueError) as e:
        print(f"kiip train: error: {e}", file=sys.stderr)
        return 2
    m = model.metrics
    what = "computed FG features (no training)" if args.network == "fg" else "trained"
    print(f"{what} in {m['train_seconds']:.2f} s on {m['threads']} threads "
          f"({m['epochs']} epochs); training accuracy {m['train_accuracy']:.1%}")
    print(f"wrote {save_checkpoint(args.out, model)}")
    return 0
