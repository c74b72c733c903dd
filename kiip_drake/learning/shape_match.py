"""Open-set rejection by shape matching, for models in the canonical frame.

When the objects fit the crop (``frames.choose_frame`` -> canonical), a canonical grid is the
object's own shape in its principal-axes frame, so "is this one of the known objects?" can be
asked of the geometry directly: the distance of a scan to the nearest training scan is the
symmetric Chamfer distance between their occupied voxel centres (voxel units), minimised over
the four sign flips of the principal axes (the frame's ambiguity). A scan is *unknown* when
that distance exceeds its nearest training scan's class threshold: ``margin`` times the
``quantile`` of the class's leave-one-out nearest-neighbour distances.

Why not the network's features (``openset.OpenSetDetector``)? A network trained to tell K
classes apart maps a new object onto one of them; on the LEGO structures with one held out,
the feature + shape-descriptor distance separated new from known scans with an AUROC of about
0.85, the Chamfer distance in the canonical frame with 0.985 (measured on kiip reproduce's
LEGO scans, each structure held out in turn).

Each training scan's distance field (distance from every voxel to its nearest occupied voxel;
one ``torch.cdist``) is computed once when the detector is built, so a scan against 80
training scans is a few array lookups per sign flip. The flips map the voxel lattice onto
itself (i -> n - 1 - i), so everything stays in integer voxel indices.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import torch

from kiip_drake.learning.frames import SIGN_FLIPS
from kiip_drake.learning.openset import class_thresholds

DEFAULT_QUANTILE = 0.95
DEFAULT_MARGIN = 1.3


def voxel_indices(grid) -> np.ndarray:
    """Occupied voxel indices (M, 3) int64."""
    return np.argwhere(np.asarray(grid) > 0).astype(np.int64)


def distance_field(indices: np.ndarray, n: int) -> np.ndarray:
    """(n, n, n) float32: the distance (voxels) from every voxel centre to the nearest of
    ``indices``; infinite everywhere for no indices. The exact Euclidean distance transform
    as three 1-D lower envelopes of parabolas (squared distance is separable by axis), each a
    broadcast minimum over n x n^3 values -- numpy has no EDT and scipy is not a dependency."""
    f = np.full((n, n, n), np.inf)
    if len(indices) == 0:
        return f.astype(np.float32)
    f[tuple(np.asarray(indices).T)] = 0.0
    sq = (np.arange(n)[:, None] - np.arange(n)[None, :]) ** 2.0      # (j, i)
    for axis in range(3):
        g = np.moveaxis(f, axis, -1)                                  # (..., j)
        g = np.min(g[..., :, None] + sq, axis=-2)                     # (..., i)
        f = np.moveaxis(g, -1, axis)
    return np.sqrt(f).astype(np.float32)


# The sign flips of the principal axes as per-axis signs (4, 3): axis a is reversed
# (i -> n - 1 - i) where the sign is -1, which maps the voxel lattice onto itself exactly.
FLIP_SIGNS = np.array([np.diag(f) for f in SIGN_FLIPS]).astype(np.int64)


def _flip(indices: np.ndarray, signs: np.ndarray, n: int) -> np.ndarray:
    return np.where(signs < 0, n - 1 - indices, indices)


def chamfer_to_fields(indices: np.ndarray, fields: np.ndarray, set_indices: np.ndarray,
                      offsets: np.ndarray) -> np.ndarray:
    """Symmetric Chamfer distance (the mean nearest-voxel distance both ways, averaged) from
    the voxels ``indices`` (M, 3) to each training set i -- given as its distance field
    ``fields[i]`` and its voxels ``set_indices[offsets[i]:offsets[i+1]]`` -- minimised over
    the sign flips of ``indices``. Infinite when either side is empty."""
    sizes = np.diff(offsets)
    best = np.full(len(fields), np.inf)
    if len(indices) == 0 or len(fields) == 0 or len(set_indices) == 0:
        return best
    n = fields.shape[1]
    own = distance_field(indices, n)
    for signs in FLIP_SIGNS:
        f = _flip(indices, signs, n)
        there = fields[:, f[:, 0], f[:, 1], f[:, 2]].mean(axis=1)
        # The flipped scan's field at the training voxels = its own field at them flipped.
        g = _flip(set_indices, signs, n)
        back = np.add.reduceat(own[g[:, 0], g[:, 1], g[:, 2]], offsets[:-1]) / np.maximum(
            sizes, 1)
        best = np.minimum(best, 0.5 * (there + back))
    return np.where(sizes > 0, best, np.inf)


@dc.dataclass
class ShapeMatchDetector:
    """Training voxels (``indices`` (P, 3) concatenated, ``offsets`` (N + 1,)), their
    ``labels`` (N,), per-class ``thresholds`` (K,) in voxels and the ``grid_size``."""

    indices: np.ndarray
    offsets: np.ndarray
    labels: np.ndarray
    thresholds: np.ndarray
    grid_size: int = 30

    def __post_init__(self):
        self.indices = np.asarray(self.indices, np.int64).reshape(-1, 3)
        self.offsets = np.asarray(self.offsets, np.int64).reshape(-1)
        self.labels = np.asarray(self.labels, np.int64).reshape(-1)
        self.thresholds = np.asarray(self.thresholds, np.float64).reshape(-1)
        self.grid_size = int(self.grid_size)
        n = len(self.labels)
        if (n == 0 or self.offsets.shape != (n + 1,) or self.offsets[0] != 0
                or self.offsets[-1] != len(self.indices) or np.any(np.diff(self.offsets) < 0)
                or self.labels.min() < 0 or self.labels.max() >= len(self.thresholds)
                or (len(self.indices) and (self.indices.min() < 0
                                           or self.indices.max() >= self.grid_size))):
            raise ValueError(f"shape-match detector: indices {self.indices.shape}, offsets "
                             f"{self.offsets.shape}, labels {self.labels.shape} and thresholds "
                             f"{self.thresholds.shape} do not agree (grid {self.grid_size})")
        if not (np.all(np.isfinite(self.thresholds)) and np.all(self.thresholds > 0)):
            raise ValueError("shape-match detector: thresholds must be finite and > 0")
        self._fields = np.stack([distance_field(self.indices[a:b], self.grid_size)
                                 for a, b in zip(self.offsets[:-1], self.offsets[1:])])

    def distances(self, canonical_grid) -> np.ndarray:
        """Chamfer distance (voxels) of one canonical grid to every training scan."""
        return chamfer_to_fields(voxel_indices(canonical_grid), self._fields, self.indices,
                                 self.offsets)

    @classmethod
    def fit(cls, canonical_grids, labels, num_classes: int, *,
            quantile: float = DEFAULT_QUANTILE, margin: float = DEFAULT_MARGIN):
        """Calibrates on the training scans' canonical grids (N, n, n, n) and ``labels``."""
        g = np.asarray(canonical_grids)
        y = np.asarray(labels, np.int64)
        if not 0.0 < quantile <= 1.0 or margin <= 0.0:
            raise ValueError(f"quantile {quantile} must be in (0, 1] and margin {margin} > 0")
        if len(g) != len(y) or g.ndim != 4:
            raise ValueError(f"grids {g.shape} for {len(y)} labels")
        idx = [voxel_indices(x) for x in g]
        offsets = np.concatenate([[0], np.cumsum([len(i) for i in idx])])
        placeholder = np.ones(num_classes)
        det = cls(np.concatenate(idx), offsets, y, placeholder, g.shape[1])
        # Leave-one-out nearest neighbour within the class.
        nn = np.full(len(y), np.inf)
        for i in range(len(y)):
            d = det.distances(g[i])
            d[i] = np.inf
            d[y != y[i]] = np.inf
            nn[i] = d.min()
        th, ok = class_thresholds(nn, y, num_classes, quantile=quantile, margin=margin)
        # A class with a single scan borrows the median of the others (or 1.5 voxels).
        det.thresholds = np.where(ok, th, float(np.median(th[ok])) if ok.any() else 1.5 * margin)
        return det

    def assess(self, canonical_grids):
        """(unknown (N,) bool, class of the nearest training scan (N,), distance / threshold
        (N,)); an empty grid is unknown."""
        g = np.asarray(canonical_grids)
        g = g[None] if g.ndim == 3 else g
        d = np.stack([self.distances(x) for x in g])
        j = np.argmin(d, axis=1)
        nearest = self.labels[j]
        ratio = d[np.arange(len(g)), j] / self.thresholds[nearest]
        return ~(ratio <= 1.0), nearest, ratio

    def to_payload(self) -> dict:
        """Tensors only: safe to store in a weights-only checkpoint."""
        return {"indices": torch.from_numpy(self.indices.astype(np.int16)),
                "offsets": torch.from_numpy(self.offsets.copy()),
                "labels": torch.from_numpy(self.labels.copy()),
                "thresholds": torch.from_numpy(self.thresholds.copy()),
                "grid_size": torch.tensor(self.grid_size)}

    @classmethod
    def from_payload(cls, payload: dict) -> "ShapeMatchDetector":
        return cls(*(payload[k].numpy() for k in ("indices", "offsets", "labels",
                                                  "thresholds")),
                   int(payload["grid_size"]))
