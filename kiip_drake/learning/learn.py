"""Learning new categories as they are met: add labelled scans to the object library and
retrain the classifier on everything in it (OL-E2E by default: seconds on 2 CPU cores).

Several learners may share one library. Each trains on a snapshot of the library (its scans
and version); a model whose snapshot is no longer the library's current version is not saved
(``StaleModelError``) and the learner trains again on the new snapshot, so the model that ends
up active always knows every category in the library.
"""

from __future__ import annotations

import dataclasses as dc

from kiip_drake.learning.datasets import check_scans_for_learning, grids_and_labels
from kiip_drake.learning.library import LibraryError, ObjectLibrary, StaleModelError
from kiip_drake.learning.model import TrainedModel
from kiip_drake.learning.train import TrainConfig, train_classifier

# Attempts at training on a current snapshot before a learn gives up (each lost attempt means
# another learner changed the library during training).
MAX_TRAINING_ATTEMPTS = 4


@dc.dataclass
class LearnResult:
    added: int                     # new scans stored
    model: TrainedModel | None     # None while the library has fewer than 2 categories
    model_id: int | None
    categories: list               # [(name, scans)]
    attempts: int = 0              # trainings run (more than 1: the library changed meanwhile)


def retrain(library: ObjectLibrary, *, kind: str = "ol-e2e", fg=None,
            config: TrainConfig | None = None, max_attempts: int = MAX_TRAINING_ATTEMPTS,
            _before_save=None) -> tuple[TrainedModel, int, int] | None:
    """Trains ``kind`` on every scan in ``library`` and stores the model; returns (model, id,
    attempts), or None if the library has fewer than 2 categories. If another learner changes
    the library during training, trains again on the new contents (up to ``max_attempts``
    times, then LibraryError). (``_before_save(attempt)`` is a test hook.)"""
    for attempt in range(1, max_attempts + 1):
        version, scans = library.snapshot()
        if len({d["label"] for d in scans}) < 2:
            return None
        grids, labels, names = grids_and_labels(scans)
        model = train_classifier(kind, grids, labels, names, fg=fg, config=config)
        if _before_save is not None:
            _before_save(attempt)
        try:
            return model, library.save_model(model, library_version=version), attempt
        except StaleModelError:
            continue
    raise LibraryError(f"{library.path}: the library changed during each of {max_attempts} "
                       "trainings (other learners are busy with it); no model saved. The "
                       "scans are stored: run `kiip learn` again when they are done")


def learn(library: ObjectLibrary, label: str, scans: list[dict], *, kind: str = "ol-e2e",
          fg=None, config: TrainConfig | None = None, allow_incomplete: bool = False,
          _before_save=None) -> LearnResult:
    """Adds ``scans`` under ``label`` (a new category or more instances of a known one), then
    retrains. Empty scans, and incomplete ones unless ``allow_incomplete`` (then they need
    enough views), are refused with ValueError before anything is stored. The scans are
    committed before training starts, so a failed training loses no data."""
    check_scans_for_learning(scans, allow_incomplete=allow_incomplete)
    added = library.add_scans(label, scans)
    out = retrain(library, kind=kind, fg=fg, config=config, _before_save=_before_save)
    model, model_id, attempts = out if out is not None else (None, None, 0)
    return LearnResult(added, model, model_id, library.categories(), attempts)
