"""``kiip pretrain``: pretrain the FG feature generator (ModelNet10 if given, else the
procedural 10-class corpus) and write its checkpoint."""

import sys
from pathlib import Path

from kiip_drake.validate import output_file_arg, positive_int_arg, seed_arg


def register(subparsers):
    p = subparsers.add_parser("pretrain", help="pretrain the FG network (ModelNet10 folder or "
                              "the procedural furniture corpus)")
    p.add_argument("--modelnet", type=Path, help="ModelNet10 folder (<class>/train/*.off); "
                   "default: the procedural corpus")
    p.add_argument("--per-class", type=positive_int_arg, default=60,
                   help="procedural corpus instances per class (default 60)")
    p.add_argument("--max-per-class", type=positive_int_arg, help="ModelNet meshes per class (default all)")
    p.add_argument("--epochs", type=positive_int_arg, default=None, help="default 20")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--out", type=output_file_arg(".pt"), help="checkpoint to write (default $KIIP_FG or "
                   "~/.kiip/fg.pt)")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from kiip_drake.learning.checkpoint import save_checkpoint
    from kiip_drake.learning.meshes import MeshError, read_modelnet
    from kiip_drake.learning.pretrain import default_fg_path, pretrain_fg, pretraining_data
    from kiip_drake.learning.corpus import make_corpus
    from kiip_drake.learning.train import TrainConfig

    try:
        grids, labels, names, source = pretraining_data(
            args.modelnet, per_class=args.per_class, seed=args.seed,
            max_per_class=args.max_per_class)
        print(f"pretraining FG on {source}: {len(grids)} grids, {len(names)} classes",
              file=sys.stderr)
        model = pretrain_fg(grids, labels, names, source=source,
                            config=TrainConfig(epochs=args.epochs, seed=args.seed,
                                               augment=False, min_steps=0))
        if args.modelnet is not None:
            try:
                tg, ty, tnames = read_modelnet(args.modelnet, split="test",
                                               max_per_class=args.max_per_class)
                ty = np.array([names.index(tnames[i]) if tnames[i] in names else -1
                               for i in ty])
            except MeshError:
                tg = None
        else:
            tg, ty, _ = make_corpus(max(2, args.per_class // 4), seed=args.seed + 1000)
    except (MeshError, ValueError) as e:
        print(f"kiip pretrain: error: {e}", file=sys.stderr)
        return 2
    if tg is not None:
        acc = float(np.mean(np.argmax(model.predict(tg).probabilities, 1) == ty))
        model.metrics["test_accuracy"] = acc
    out = save_checkpoint(args.out or default_fg_path(), model)
    m = model.metrics
    print(f"trained FG in {m['train_seconds']:.1f} s: training accuracy "
          f"{m['train_accuracy']:.1%}" + (f", held-out accuracy {m['test_accuracy']:.1%}"
                                          if "test_accuracy" in m else ""))
    print(f"wrote {out}")
    return 0
