"""Learning new categories as they are met: add labelled scans to the object library and
retrain the classifier on everything in it (OL-E2E by default: seconds on 2 CPU cores)."""

from __future__ import annotations

import dataclasses as dc

from kiip_drake.learning.datasets import grids_and_labels
from kiip_drake.learning.library import ObjectLibrary
from kiip_drake.learning.model import TrainedModel
from kiip_drake.learning.train import TrainConfig, train_classifier


@dc.dataclass
class LearnResult:
    added: int                     # new scans stored
    model: TrainedModel | None     # None while the library has fewer than 2 categories
    model_id: int | None
    categories: list               # [(name, scans)]


def retrain(library: ObjectLibrary, *, kind: str = "ol-e2e", fg=None,
            config: TrainConfig | None = None) -> tuple[TrainedModel, int] | None:
    """Trains ``kind`` on every scan in ``library`` and stores the model; None if the library
    has fewer than 2 categories."""
    scans = library.scans()
    if len({d["label"] for d in scans}) < 2:
        return None
    grids, labels, names = grids_and_labels(scans)
    model = train_classifier(kind, grids, labels, names, fg=fg, config=config)
    return model, library.save_model(model)


def learn(library: ObjectLibrary, label: str, scans: list[dict], *, kind: str = "ol-e2e",
          fg=None, config: TrainConfig | None = None) -> LearnResult:
    """Adds ``scans`` under ``label`` (a new category or more instances of a known one), then
    retrains. The scans are committed before training starts, so a failed training loses no
    data."""
    added = library.add_scans(label, scans)
    out = retrain(library, kind=kind, fg=fg, config=config)
    model, model_id = out if out is not None else (None, None)
    return LearnResult(added, model, model_id, library.categories())
