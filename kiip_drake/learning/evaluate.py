"""Evaluating a trained classifier on labelled scans: accuracy, per-class predictions and the
open-set answers."""

from __future__ import annotations

import collections
import dataclasses as dc

import numpy as np

from kiip_drake.learning.model import UNKNOWN, TrainedModel


@dc.dataclass
class Evaluation:
    """``truths``/``labels``: per scan, the true label and the network's best known class;
    ``unknown``: per scan, the open-set flag; ``accuracy``: closed-set (labels == truths);
    ``unknown_rate``: share of scans answered "unknown"."""

    class_names: list
    truths: list
    labels: list
    unknown: np.ndarray
    objects: list

    @property
    def accuracy(self) -> float:
        return float(np.mean(np.array(self.labels) == np.array(self.truths)))

    @property
    def unknown_rate(self) -> float:
        return float(np.mean(self.unknown)) if len(self.unknown) else 0.0

    def per_class(self) -> dict:
        """true label -> Counter of predicted labels (closed-set)."""
        out = collections.OrderedDict()
        for t in sorted(set(self.truths), key=self._order):
            out[t] = collections.Counter(p for p, tt in zip(self.labels, self.truths) if tt == t)
        return out

    def class_accuracy(self) -> dict:
        return {t: c[t] / sum(c.values()) for t, c in self.per_class().items()}

    def _order(self, name):
        return (self.class_names.index(name) if name in self.class_names else 1 << 30, name)

    def format(self) -> str:
        """A text report: accuracy, unknown rate and a confusion table (rows: true labels)."""
        cols = list(self.class_names)
        w = max([len(c) for c in cols + list(self.truths)] + [7])
        lines = [f"accuracy {self.accuracy:.1%} ({sum(np.array(self.labels) == np.array(self.truths))}"
                 f"/{len(self.truths)} scans); answered '{UNKNOWN}' {self.unknown_rate:.1%}",
                 "per-class predictions (rows: true label, columns: predicted):",
                 " " * (w + 2) + "".join(f"{c:>{w + 1}}" for c in cols) + f"{UNKNOWN:>{w + 1}}"]
        for t, counter in self.per_class().items():
            unk = int(sum(u for u, tt in zip(self.unknown, self.truths) if tt == t))
            lines.append(f"{t:<{w + 2}}" + "".join(f"{counter.get(c, 0):>{w + 1}}" for c in cols)
                         + f"{unk:>{w + 1}}")
        return "\n".join(lines)


def evaluate(model: TrainedModel, scans: list[dict]) -> Evaluation:
    """Runs ``model`` on the scan dicts ``scans`` (their ``label`` is the truth)."""
    if not scans:
        raise ValueError("no scans to evaluate")
    grids = np.stack([np.asarray(d["occupancy"]) for d in scans])
    pred = model.predict(grids)
    return Evaluation(list(model.class_names), [str(d["label"]) for d in scans], pred.labels,
                      pred.unknown, [str(d.get("object", "")) for d in scans])
