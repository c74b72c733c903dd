"""Open-set rejection: is a scan of one of the known categories, or of something new?

A network trained to tell K classes apart maps a new object close to one of them (its
penultimate features collapse onto the known classes), so distances in that space alone reject
few new objects. The test therefore works in a joint space:

* the network's penultimate features (``module.features``: OL-E2E's 32-d hidden layer, FG's
  128-d feature), and
* a shape descriptor that no training can collapse (``shape_descriptor``): the D2 shape
  distribution (histogram of distances between occupied voxels, Osada et al. 2002), the
  histogram of distances to the centroid, the sorted principal extents and the extent along
  the closing axis y_G -- all invariant to the grasp's roll and insertion.

Each dimension is divided by its standard deviation over the training scans. A scan is
*unknown* when its distance to the nearest training scan exceeds that scan's class threshold:
``margin`` times the ``quantile`` of the class's leave-one-out nearest-neighbour distances
(the spread of a class's own scans; a class with a single scan borrows the median of the other
classes' thresholds). Nearest neighbours rather than class means: a class is several clusters
(one per antipodal axis it was grasped by), and its mean lies between them.

Defaults (95th percentile, x1.2) were chosen on real simulated scans of five similar-sized
primitives, one held out at a time (benchmarks/train_speed.py prints the rates).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import torch

DEFAULT_QUANTILE = 0.95
DEFAULT_MARGIN = 1.2
_D2_BINS, _D2_MAX, _RADIAL_BINS, _RADIAL_MAX = 24, 36.0, 12, 18.0
_D2_POINTS = 600


def shape_descriptor(grid) -> np.ndarray:
    """A (41,) descriptor of one occupancy grid, in voxel units: D2 histogram (24 bins over
    0..36 voxels), centroid-distance histogram (12 bins over 0..18), sqrt of the principal
    second moments / 10 (3), and the extent along j (y_G) / 30 (1). Deterministic: the D2
    sample of at most 600 voxels uses a fixed seed. An empty grid gives zeros."""
    p = np.argwhere(np.asarray(grid) > 0) + 0.5
    out = np.zeros(_D2_BINS + _RADIAL_BINS + 4)
    if len(p) < 2:
        return out
    sample = p
    if len(p) > _D2_POINTS:
        sample = p[np.random.default_rng(0).choice(len(p), _D2_POINTS, replace=False)]
    d = np.linalg.norm(sample[:, None] - sample[None], axis=2)[np.triu_indices(len(sample), 1)]
    h = np.histogram(d, bins=_D2_BINS, range=(0, _D2_MAX))[0].astype(float)
    c = p - p.mean(0)
    hr = np.histogram(np.linalg.norm(c, axis=1), bins=_RADIAL_BINS,
                      range=(0, _RADIAL_MAX))[0].astype(float)
    ev = np.sqrt(np.maximum(np.sort(np.linalg.eigvalsh(c.T @ c / len(c))), 0.0))
    out[:_D2_BINS] = h / max(h.sum(), 1.0)
    out[_D2_BINS:_D2_BINS + _RADIAL_BINS] = hr / max(hr.sum(), 1.0)
    out[-4:-1] = ev / 10.0
    out[-1] = np.ptp(p[:, 1]) / 30.0
    return out


def joint_vectors(grids, features) -> np.ndarray:
    """[shape_descriptor(grid), features] per scan: (N, 41 + D)."""
    g = np.asarray(grids)
    if g.ndim == 3:
        g = g[None]
    f = np.asarray(features, np.float64).reshape(len(g), -1)
    return np.concatenate([np.stack([shape_descriptor(x) for x in g]), f], axis=1)


def class_thresholds(nn, labels, num_classes: int, *, quantile: float, margin: float):
    """Per-class thresholds (K,): ``margin`` times the ``quantile`` of the class's finite
    leave-one-out nearest-neighbour distances ``nn`` (N,), NaN for a class without any; and
    the mask (K,) of the classes that got a positive threshold."""
    y = np.asarray(labels)
    th = np.full(num_classes, np.nan)
    for k in range(num_classes):
        own = nn[(y == k) & np.isfinite(nn)]
        if len(own):
            th[k] = margin * np.quantile(own, quantile)
    return th, np.isfinite(th) & (th > 0)


@dc.dataclass
class OpenSetDetector:
    """Training vectors (N, D) (already scaled), their labels (N,), the per-dimension scale
    (D,) and per-class thresholds (K,) in scaled units."""

    vectors: np.ndarray
    labels: np.ndarray
    scale: np.ndarray
    thresholds: np.ndarray

    def __post_init__(self):
        self.vectors = np.asarray(self.vectors, np.float64)
        self.labels = np.asarray(self.labels, np.int64)
        self.scale = np.asarray(self.scale, np.float64)
        self.thresholds = np.asarray(self.thresholds, np.float64)
        n, d = self.vectors.shape
        if (self.labels.shape != (n,) or self.scale.shape != (d,) or n == 0
                or self.labels.min() < 0 or self.labels.max() >= len(self.thresholds)):
            raise ValueError(f"open-set detector: vectors {self.vectors.shape}, labels "
                             f"{self.labels.shape}, scale {self.scale.shape} and thresholds "
                             f"{self.thresholds.shape} do not agree")
        if not (np.all(np.isfinite(self.thresholds)) and np.all(self.thresholds > 0)
                and np.all(self.scale > 0)):
            raise ValueError("open-set detector: thresholds and scale must be finite and > 0")

    @classmethod
    def fit(cls, grids, features, labels, num_classes: int, *,
            quantile: float = DEFAULT_QUANTILE, margin: float = DEFAULT_MARGIN):
        """Calibrates on the training ``grids`` (N, n, n, n), their network ``features``
        (N, D) and ``labels`` (N,) in [0, K)."""
        y = np.asarray(labels, np.int64)
        v = joint_vectors(grids, features)
        if len(v) != len(y):
            raise ValueError(f"{len(v)} grids for {len(y)} labels")
        missing = sorted(set(range(num_classes)) - set(y.tolist()))
        if missing:
            raise ValueError(f"classes {missing} have no training scans")
        if not 0.0 < quantile <= 1.0 or margin <= 0.0:
            raise ValueError(f"quantile {quantile} must be in (0, 1] and margin {margin} > 0")
        sd = v.std(axis=0)
        scale = np.where(sd > 1e-9, sd, 1.0)
        z = v / scale
        dist = np.linalg.norm(z[:, None] - z[None], axis=2)
        np.fill_diagonal(dist, np.inf)
        nn = np.where(y[:, None] == y[None], dist, np.inf).min(axis=1)
        th, ok = class_thresholds(nn, y, num_classes, quantile=quantile, margin=margin)
        fallback = float(np.median(th[ok])) if ok.any() else float(np.median(
            dist[np.isfinite(dist)])) if np.isfinite(dist).any() else 1.0
        return cls(z, y, scale, np.where(ok, th, fallback))

    def assess(self, grids, features):
        """(unknown (N,) bool, class of the nearest training scan (N,), distance / threshold
        (N,)) for ``grids`` and their network ``features``; a ratio above 1 is unknown."""
        z = joint_vectors(grids, features) / self.scale
        if z.shape[1] != self.vectors.shape[1]:
            raise ValueError(f"{z.shape[1]}-d vectors for a detector of "
                             f"{self.vectors.shape[1]}")
        d = np.linalg.norm(z[:, None] - self.vectors[None], axis=2)
        j = np.argmin(d, axis=1)
        nearest = self.labels[j]
        ratio = d[np.arange(len(z)), j] / self.thresholds[nearest]
        return ratio > 1.0, nearest, ratio

    def to_payload(self) -> dict:
        """Tensors only: safe to store in a weights-only checkpoint."""
        return {"vectors": torch.from_numpy(self.vectors.copy()),
                "labels": torch.from_numpy(self.labels.copy()),
                "scale": torch.from_numpy(self.scale.copy()),
                "thresholds": torch.from_numpy(self.thresholds.copy())}

    @classmethod
    def from_payload(cls, payload: dict) -> "OpenSetDetector":
        return cls(*(payload[k].numpy() for k in ("vectors", "labels", "scale", "thresholds")))
