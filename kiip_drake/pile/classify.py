"""The classifier interface of the pile episode, and a fallback classifier.

The episode only needs a callable ``classify(occupancy (30, 30, 30) uint8) -> (label: str,
confidence: float, unknown: bool)``. ``from_trained_model`` adapts a
``kiip_drake.learning.model.TrainedModel`` (the learning package's FG / FG-OL / OL-E2E) to it;
``PoseNormalizedNearestMean`` is a small real classifier that needs nothing but a few labelled
scans, so that ``kiip demo`` runs end to end on its own.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

UNKNOWN = "unknown"


def _moments_frame(pts):
    c = pts.mean(axis=0)
    d = pts - c
    w, v = np.linalg.eigh(d.T @ d / len(d))
    order = np.argsort(w)[::-1]
    w, v = w[order], v[:, order]
    proj = d @ v
    # Sign of each axis from the third moment (skew), so the frame is pose-independent.
    skew = np.mean(proj ** 3, axis=0)
    proj *= np.where(skew < 0, -1.0, 1.0)
    return proj, np.sqrt(np.maximum(w, 0))


def pose_normalized_features(occupancy, *, bins: int = 12, half_range_vox: float = 15.0):
    """A descriptor of an occupancy grid that does not depend on how the object was held:
    occupied voxels in their principal-axes frame (centred, axes ordered by spread, signs set
    by the third moment), described by the three spreads, the occupied count, the profile
    along each principal axis and the 2-D occupancy of the three principal planes."""
    idx = np.argwhere(np.asarray(occupancy) > 0).astype(float)
    n_feat = 4 + 3 * bins + 3 * (bins // 2) ** 2
    if len(idx) < 5:
        return np.zeros(n_feat)
    proj, spread = _moments_frame(idx)
    edges = np.linspace(-half_range_vox, half_range_vox, bins + 1)
    prof = [np.histogram(proj[:, k], edges)[0] / len(idx) for k in range(3)]
    e2 = np.linspace(-half_range_vox, half_range_vox, bins // 2 + 1)
    planes = []
    for a, b in ((0, 1), (0, 2), (1, 2)):
        h, _, _ = np.histogram2d(proj[:, a], proj[:, b], [e2, e2])
        planes.append((h > 0).astype(float).ravel())
    return np.concatenate([spread / 5.0, [np.sqrt(len(idx)) / 20.0], *prof, *planes])


@dc.dataclass
class PoseNormalizedNearestMean:
    """Nearest class mean over ``pose_normalized_features`` (standardised per feature).

    ``fit(grids, labels)`` learns the class means; ``__call__(occupancy)`` returns
    (label, confidence, unknown): confidence is the softmax of -d^2 / (2 tau^2) over the class
    distances (tau: ``temperature`` times the median training distance to the own class
    mean), and a scan is unknown
    when its nearest distance exceeds ``unknown_factor`` times the 95th percentile of the
    training distances (or when the grid is empty)."""

    unknown_factor: float = 2.5
    # Softmax scale as a fraction of the median training distance to the own class mean.
    temperature: float = 0.35
    class_names: list = dc.field(default_factory=list)
    _mu: np.ndarray | None = None
    _sd: np.ndarray | None = None
    _means: np.ndarray | None = None
    _tau: float = 1.0
    _limit: float = np.inf

    def fit(self, grids, labels) -> "PoseNormalizedNearestMean":
        X = np.array([pose_normalized_features(g) for g in grids])
        y = np.asarray(labels)
        self.class_names = sorted(set(y.tolist()))
        self._mu = X.mean(axis=0)
        self._sd = X.std(axis=0) + 0.05
        Z = (X - self._mu) / self._sd
        self._means = np.array([Z[y == k].mean(axis=0) for k in self.class_names])
        d_own = np.array([np.linalg.norm(z - self._means[self.class_names.index(k)])
                          for z, k in zip(Z, y)])
        # With one scan per class the own distances are 0: fall back to half the smallest
        # distance between class means for the scale.
        between = [np.linalg.norm(a - b) for i, a in enumerate(self._means)
                   for b in self._means[i + 1:]]
        floor = 0.5 * min(between) if between else 1.0
        self._tau = self.temperature * max(float(np.median(d_own)), floor, 1e-6)
        self._limit = self.unknown_factor * max(float(np.percentile(d_own, 95)), floor)
        return self

    def distances(self, occupancy) -> np.ndarray:
        z = (pose_normalized_features(occupancy) - self._mu) / self._sd
        return np.linalg.norm(self._means - z, axis=1)

    def __call__(self, occupancy):
        if self._means is None:
            raise RuntimeError("PoseNormalizedNearestMean is not fitted")
        occ = np.asarray(occupancy)
        if not occ.any():
            return UNKNOWN, 0.0, True
        d = self.distances(occ)
        logits = -d ** 2 / (2 * self._tau ** 2)
        p = np.exp(logits - logits.max())
        p /= p.sum()
        k = int(np.argmin(d))
        return self.class_names[k], float(p[k]), bool(d[k] > self._limit)


def from_trained_model(model):
    """``classify`` from a learning.model.TrainedModel: its best label, that label's
    probability, and its open-set flag."""
    def classify(occupancy):
        pred = model.predict(np.asarray(occupancy)[None])
        p = pred.probabilities[0]
        return pred.labels[0], float(np.max(p)), bool(pred.unknown[0])
    return classify


def all_unknown(occupancy):
    """The classifier of a robot that knows no class yet: everything is unknown (to the
    discard bin)."""
    return UNKNOWN, 0.0, True
