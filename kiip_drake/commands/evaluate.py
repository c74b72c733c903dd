"""``kiip evaluate``: accuracy and per-class predictions of a trained model on labelled scans,
or (with --train/--test) the paper's protocol: train each network on the first g grips of each
object for each g and tabulate test accuracy and learning time."""

import sys
from pathlib import Path

from kiip_drake.commands.train import NETWORK_CHOICES, add_training_options, load_fg, \
    training_config
from kiip_drake.validate import input_file_arg, output_dir_arg


def register(subparsers):
    p = subparsers.add_parser("evaluate", help="evaluate a model on labelled scans, or train "
                              "and evaluate the networks (--train/--test)")
    p.add_argument("scans", nargs="*", type=Path, help="test scan files/folders (with --model)")
    p.add_argument("--model", type=input_file_arg, help="checkpoint from `kiip train`")
    p.add_argument("--train", nargs="+", type=Path, help="training scan files/folders")
    p.add_argument("--test", nargs="+", type=Path, help="test scan files/folders")
    p.add_argument("--network", nargs="+", choices=NETWORK_CHOICES + ("all",),
                   default=["ol-e2e"], help="networks to train with --train (default ol-e2e)")
    p.add_argument("--grips", default=None,
                   help="comma-separated grips per object, e.g. 1,2,4,8,16 (default: all)")
    p.add_argument("--fg", type=input_file_arg, help="pretrained FG checkpoint for fg / fg-ol")
    p.add_argument("--out", type=output_dir_arg(), help="folder for table.md, results.json and the plot")
    p.add_argument("--title", default="")
    add_training_options(p)
    p.set_defaults(func=run)


def _parse_grips(text: str) -> list[int]:
    from kiip_drake.validate import parse_int
    return [parse_int(g, what=f"--grips {text!r}: entry", minimum=1) for g in text.split(",")]


def run(args) -> int:
    from kiip_drake.learning.checkpoint import CheckpointError, load_checkpoint
    from kiip_drake.learning.datasets import load_scans
    from kiip_drake.learning.evaluate import evaluate
    from kiip_drake.learning.reproduce import reproduce
    from kiip_drake.scanfile import ScanFileError

    try:
        if args.model is not None:
            if args.train or not (args.scans or args.test):
                raise ValueError("give --model with test scans (and no --train)")
            model = load_checkpoint(args.model)
            ev = evaluate(model, load_scans(list(args.scans) + list(args.test or [])))
            print(f"{args.model}: {model.kind} network, classes {model.class_names}, trained "
                  f"in {model.metrics.get('train_seconds', float('nan')):.2f} s")
            print(ev.format())
            return 0
        if not (args.train and args.test) or args.scans:
            raise ValueError("give either --model PATH SCAN... or --train SCAN... --test "
                             "SCAN...")
        nets = list(NETWORK_CHOICES[::-1]) if "all" in args.network else args.network
        train, test = load_scans(args.train), load_scans(args.test)
        grips = (_parse_grips(args.grips) if args.grips
                 else [max(d["grasp_index"] for d in train) + 1])
        fg = load_fg(args.fg, any(n != "ol-e2e" for n in nets))
        result = reproduce(train, test, grips, networks=nets, fg=fg,
                           config=training_config(args), out_dir=args.out, title=args.title)
    except (ScanFileError, CheckpointError, ValueError) as e:
        print(f"kiip evaluate: error: {e}", file=sys.stderr)
        return 2
    print(result.table())
    if args.out:
        print(f"wrote {args.out}/table.md, results.json, accuracy_vs_grips.png")
    return 0
