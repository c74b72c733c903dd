"""The paper's experimental protocol (Section 5, Tables 1-2) on lists of scan dicts.

``reproduce(train_scans, test_scans, grips_list)`` trains every network on the first g grasps
of each training object for each g in ``grips_list`` (by ``grasp_index``), evaluates it on all
test scans, and returns the rows of the paper's tables: network, # grips, learning time (s),
per-object prediction (the most common prediction for that object's test scans, as the class
number 1..K of the paper's tables, with the share correct), overall accuracy. With ``out_dir``
it writes ``table.md``, ``results.json`` and ``accuracy_vs_grips.png`` (if matplotlib is
installed). ``kiip reproduce household|lego`` (the lead's catalogue) calls this with its scans.
"""

from __future__ import annotations

import collections
import dataclasses as dc
import json
import sys
from pathlib import Path

from kiip_drake.learning.datasets import grids_and_labels
from kiip_drake.learning.evaluate import evaluate
from kiip_drake.learning.networks import NETWORK_KINDS
from kiip_drake.learning.train import TrainConfig, train_classifier

_NAMES = {"fg": "FG", "fg-ol": "FG-OL", "ol-e2e": "OL-E2E"}


@dc.dataclass
class ReproduceRow:
    network: str
    grips: int
    train_seconds: float | None      # None for FG (no learning: the paper's "NA")
    feature_seconds: float | None    # FG only: time to compute the training features, s
    per_object: dict                 # class -> (most common prediction, share correct)
    accuracy: float
    unknown_rate: float
    num_train: int
    num_test: int
    # confusion[t][p]: test scans of class t predicted as class p (closed set, class order).
    confusion: list = dc.field(default_factory=list)


@dc.dataclass
class ReproduceResult:
    class_names: list
    rows: list
    title: str = ""

    def table(self) -> str:
        """The paper-style table in Markdown (class numbers as in the paper: 1..K)."""
        k = len(self.class_names)
        head = ["Network", "# Grips", "Time (s)"] + [str(i + 1) for i in range(k)] + [
            "Overall Accuracy"]
        lines = [f"### {self.title}" if self.title else "",
                 "Classes: " + ", ".join(f"{i + 1} = {n}" for i, n in enumerate(self.class_names)),
                 "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        number = {n: str(i + 1) for i, n in enumerate(self.class_names)}
        for r in self.rows:
            t = "NA" if r.train_seconds is None else f"{r.train_seconds:.2f}"
            cells = []
            for n in self.class_names:
                pred, share = r.per_object.get(n, ("-", 0.0))
                cells.append(f"{number.get(pred, pred)} ({share:.0%})")
            lines.append("| " + " | ".join([_NAMES[r.network], str(r.grips), t] + cells
                                           + [f"{r.accuracy:.1%}"]) + " |")
        fg_secs = [f"{r.feature_seconds:.2f}" for r in self.rows if r.feature_seconds is not None]
        lines += ["", "Each object column: the most common predicted class over that object's test "
                  "scans (share of them correct)."
                  + (f" FG has no learning step (NA); computing its training features took "
                     f"{', '.join(fg_secs)} s." if fg_secs else "")]
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"title": self.title, "class_names": self.class_names,
                "rows": [dc.asdict(r) for r in self.rows]}


def complete_scans(folder) -> list[dict]:
    """The complete scans of a ``kiip collect`` folder as load_dataset dicts, each with its
    ``grasp_index`` (from the manifest, for ``first_grips``)."""
    from kiip_drake.dataset import load_dataset
    scans = load_dataset(folder)
    for d in scans:
        d["grasp_index"] = d["manifest"]["grasp_index"]
    return [d for d in scans if d["complete"]]


def first_grips(scans: list[dict], g: int) -> list[dict]:
    """The scans of each label with ``grasp_index`` < g."""
    return [d for d in scans if int(d["grasp_index"]) < g]


def reproduce(train_scans: list[dict], test_scans: list[dict], grips_list, *,
              networks=NETWORK_KINDS, fg=None, config: TrainConfig | None = None,
              out_dir=None, title: str = "", log=None) -> ReproduceResult:
    """Runs the protocol (see the module docstring). ``fg``: the pretrained FG module (needed
    for "fg" and "fg-ol"). ``log(msg)`` receives progress lines (default: stderr)."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    networks = list(networks)
    bad = [n for n in networks if n not in NETWORK_KINDS]
    if bad:
        raise ValueError(f"unknown networks {bad}; expected some of {NETWORK_KINDS}")
    if fg is None and any(n != "ol-e2e" for n in networks):
        raise ValueError("FG and FG-OL need a pretrained FG (see `kiip pretrain`)")
    _, _, names = grids_and_labels(train_scans)
    rows = []
    for g in grips_list:
        subset = first_grips(train_scans, int(g))
        counts = collections.Counter(d["label"] for d in subset)
        if set(counts) != set(names):
            raise ValueError(f"with {g} grips, classes {sorted(set(names) - set(counts))} "
                             "have no training scans")
        grids, labels, _ = grids_and_labels(subset, names)
        for net in networks:
            model = train_classifier(net, grids, labels, names, fg=fg, config=config)
            ev = evaluate(model, test_scans)
            per_object = {}
            for truth, counter in ev.per_class().items():
                pred, _ = counter.most_common(1)[0]
                per_object[truth] = (pred, counter[truth] / sum(counter.values()))
            secs = float(model.metrics["train_seconds"])
            confusion = [[int(sum(1 for p, t in zip(ev.labels, ev.truths) if t == tn and p == pn))
                          for pn in names] for tn in names]
            rows.append(ReproduceRow(net, int(g), None if net == "fg" else secs,
                                     secs if net == "fg" else None, per_object, ev.accuracy,
                                     ev.unknown_rate, len(subset), len(test_scans), confusion))
            log(f"{_NAMES[net]:>6} {g:>2} grips: accuracy {ev.accuracy:.1%} "
                f"({len(subset)} training scans, {secs:.2f} s)")
    result = ReproduceResult(names, rows, title)
    if out_dir is not None:
        write_outputs(result, out_dir)
    return result


@dc.dataclass
class OpenSetRow:
    """One category held out of training: the share of its test scans answered "unknown"
    (``new_unknown``), the share of the known categories' test scans answered "unknown"
    (``known_unknown``), the closed-set accuracy on those, and the detector used."""

    held_out: str
    new_unknown: float
    known_unknown: float
    known_accuracy: float
    num_new: int
    num_known: int
    input_frame: str
    detector: str


def open_set(train_scans: list[dict], test_scans: list[dict], *, grips: int,
             network: str = "ol-e2e", fg=None, config: TrainConfig | None = None,
             log=None) -> list[OpenSetRow]:
    """Holds each category out of training in turn (the others at ``grips`` grasps each)
    and tests on every test scan: the paper's "unknown object" ability, measured."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    _, _, names = grids_and_labels(train_scans)
    rows = []
    for held in names:
        train = first_grips([d for d in train_scans if d["label"] != held], grips)
        known = [d for d in test_scans if d["label"] != held]
        new = [d for d in test_scans if d["label"] == held]
        if not new or not known:
            raise ValueError(f"open set: no test scans of {held!r} or of the other classes")
        grids, labels, kept = grids_and_labels(train)
        model = train_classifier(network, grids, labels, kept, fg=fg, config=config)
        ev_known, ev_new = evaluate(model, known), evaluate(model, new)
        detector = type(model.openset).__name__ if model.openset is not None else "none"
        rows.append(OpenSetRow(held, ev_new.unknown_rate, ev_known.unknown_rate,
                               ev_known.accuracy, len(new), len(known), model.input_frame,
                               detector))
        log(f"open set, {held} held out: {ev_new.unknown_rate:.0%} of its scans unknown, "
            f"{ev_known.unknown_rate:.0%} of the known ones")
    return rows


def open_set_table(rows: list[OpenSetRow]) -> str:
    lines = ["| held out | its test scans answered unknown | known test scans answered unknown "
             "| known accuracy |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.held_out} | {r.new_unknown:.0%} ({r.num_new}) | "
                     f"{r.known_unknown:.0%} ({r.num_known}) | {r.known_accuracy:.0%} |")
    if rows:
        lines.append(f"| **mean** | **{sum(r.new_unknown for r in rows) / len(rows):.0%}** | "
                     f"**{sum(r.known_unknown for r in rows) / len(rows):.0%}** | |")
        lines.append(f"\n(input frame {rows[0].input_frame}, detector {rows[0].detector})")
    return "\n".join(lines)


def write_outputs(result: ReproduceResult, out_dir) -> list[Path]:
    """table.md, results.json and (with matplotlib) accuracy_vs_grips.png in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "table.md", out / "results.json"]
    written[0].write_text(result.table() + "\n")
    written[1].write_text(json.dumps(result.to_json(), indent=1) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return written
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for net in dict.fromkeys(r.network for r in result.rows):
        rows = [r for r in result.rows if r.network == net]
        ax.plot([r.grips for r in rows], [100 * r.accuracy for r in rows], "o-",
                label=_NAMES[net])
    ax.set_xscale("log", base=2)
    ax.set_xlabel("# grips per object in training")
    ax.set_ylabel("test accuracy (%)")
    ax.set_ylim(0, 105)
    ax.set_title(result.title or "KIIP classification", fontsize=9)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "accuracy_vs_grips.png", dpi=120)
    plt.close(fig)
    written.append(out / "accuracy_vs_grips.png")
    return written
