"""``kiip label-scans BANK LABELS.yaml``: tell the robot what each of its pile scans held.

On the robot nothing knows the true label of a scan, so ``kiip run --save-scans BANK`` saves the
grids it classified unlabelled. A person who saw the run (or looks in the bins) writes what each
attempt held into a YAML file and this command writes those labels into the bank; ``kiip run
--learn L --pile-scans BANK`` then learns from them (learning/pile_bank.py)::

    # labels.yaml: file stem (seed<S>_attempt<A>) -> the class of what that attempt held
    labels:
      seed3_attempt1: lego/ell
      seed3_attempt2: lego/tower
"""

import dataclasses as dc
import sys

from kiip_drake.validate import input_dir_arg, input_file_arg


@dc.dataclass
class ScanLabels:
    """The ``labels:`` mapping of a labels file (file stem -> class label)."""

    labels: dict[str, str] = dc.field(default_factory=dict)

    def validate(self):
        if not self.labels:
            raise ValueError("labels: empty; expected seed<S>_attempt<A>: <class label> lines")


def register(subparsers):
    p = subparsers.add_parser("label-scans", help="label the pile scans kiip run "
                              "--save-scans saved on the robot (what each attempt held)")
    p.add_argument("bank", type=input_dir_arg, help="the --save-scans folder")
    p.add_argument("labels", type=input_file_arg,
                   help="YAML: 'labels:' mapping seed<S>_attempt<A> to the class held")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.config import ConfigError, load_typed
    from kiip_drake.learning.pile_bank import PileBankError, label_pile_scans, load_pile_scans

    try:
        labels = load_typed(ScanLabels, path=args.labels)
        n = label_pile_scans(args.bank, labels.labels)
        bank = load_pile_scans(args.bank)
    except (ConfigError, PileBankError) as e:
        print(f"kiip label-scans: error: {e}", file=sys.stderr)
        return 2
    per = {}
    for d in bank:
        per[d["true_label"]] = per.get(d["true_label"], 0) + 1
    print(f"labelled {n} scan(s) in {args.bank}; the bank now has {len(bank)} labelled: "
          + ", ".join(f"{k} {v}" for k, v in sorted(per.items())))
    return 0
