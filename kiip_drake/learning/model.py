"""A trained classifier: network, class names, open-set detector and metrics in one object."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import torch

from kiip_drake.learning.frames import InputFrame
from kiip_drake.learning.networks import grids_to_tensor
from kiip_drake.learning.openset import OpenSetDetector
from kiip_drake.learning.shape_match import ShapeMatchDetector

UNKNOWN = "unknown"


@dc.dataclass
class Prediction:
    """Per-scan results of ``TrainedModel.predict``: ``labels`` (N,) str (the best known class;
    see ``unknown``), ``probabilities`` (N, K), ``unknown`` (N,) bool and ``openset_ratio``
    (N,) distance / threshold (NaN without a detector)."""

    labels: list
    probabilities: np.ndarray
    unknown: np.ndarray
    openset_ratio: np.ndarray

    def answers(self) -> list[str]:
        """The label, or "unknown" where the open-set test rejects the scan."""
        return [UNKNOWN if u else lab for lab, u in zip(self.labels, self.unknown)]


@dc.dataclass
class TrainedModel:
    """``kind``: "fg", "fg-ol", "ol-e2e" (or "fg-base" for a pretrained FG); ``module`` maps
    (B, 1, n, n, n) occupancy to logits (B, K) and has ``features``; ``metrics``: plain
    numbers and strings (train_seconds, train_accuracy, ...). ``input_frame``: "gripper" or
    "canonical" (learning/frames.py): scanned grids are mapped into it before the network, and
    a prediction averages the softmax over the frame's test-time views (the rolls of the
    gripper frame only for OL-E2E, which trained on endlessly varied grids)."""

    kind: str
    module: torch.nn.Module
    class_names: list
    openset: OpenSetDetector | ShapeMatchDetector | None = None
    metrics: dict = dc.field(default_factory=dict)
    input_frame: str = "gripper"
    # The crop of the training grids (learning/crop.py), None when not known.
    crop: dict | None = None

    def __post_init__(self):
        self._frame = InputFrame(self.input_frame)
        self.class_names = [str(n) for n in self.class_names]
        if UNKNOWN in self.class_names:
            raise ValueError(f"'{UNKNOWN}' is reserved for the open-set answer; rename that "
                             "category")

    @property
    def grid_size(self) -> int:
        return int(self.module.arch.get("grid_size", self.module.arch.get("fg", {})
                                        .get("grid_size", 30)))

    def features(self, grids, batch_size: int = 64) -> np.ndarray:
        """Penultimate features (N, D) of ``grids`` (N, n, n, n), in the input frame."""
        return self._run(self._frame.prepare(grids), batch_size)[1]

    def predict(self, grids, batch_size: int = 64) -> Prediction:
        """Labels, probabilities and open-set flags for ``grids`` (N, n, n, n) or one grid."""
        grids = np.asarray(grids)
        if grids.ndim == 3:
            grids = grids[None]
        x = self._frame.prepare(grids)
        logits, feats = self._run(x, batch_size)
        views = [torch.softmax(torch.from_numpy(self._run(v, batch_size)[0]), dim=1).numpy()
                 for v in self._frame.views(x, rolls=self.kind == "ol-e2e")]
        p = np.mean(views, axis=0) if views else torch.softmax(
            torch.from_numpy(logits), dim=1).numpy()
        labels = [self.class_names[i] for i in np.argmax(p, axis=1)]
        if self.openset is None:
            unknown, ratio = np.zeros(len(p), bool), np.full(len(p), np.nan)
        elif isinstance(self.openset, ShapeMatchDetector):
            unknown, _, ratio = self.openset.assess(x)        # the canonical grids
        else:
            unknown, _, ratio = self.openset.assess(grids, feats)
        return Prediction(labels, p, unknown, ratio)

    def _run(self, grids, batch_size):
        x = grids_to_tensor(grids)
        if tuple(x.shape[2:]) != (self.grid_size,) * 3:
            raise ValueError(f"occupancy grids are {tuple(x.shape[2:])}, the model expects "
                             f"{(self.grid_size,) * 3}")
        self.module.eval()
        logits, feats = [], []
        with torch.no_grad():
            for i in range(0, len(x), batch_size):
                xb = x[i:i + batch_size]
                f = self.module.features(xb)
                feats.append(f.numpy())
                logits.append(self.module.head(f).numpy())
        return np.concatenate(logits).astype(np.float64), np.concatenate(feats)
