"""The paper's three classifiers as torch modules (Section 4).

Every network maps a float32 batch (B, 1, n, n, n) of occupancy in {0, 1} (n = 30: 3.33 mm
voxels of the 10 cm crop cube) to logits (B, K), and has ``features(x)`` -> (B, D), the
penultimate activations that the nearest-neighbour labels and the open-set test use.

* ``FG``: the VoxNet-like feature generator: conv3d 32@5 stride 2, conv3d 32@3, maxpool 2,
  FC 128, FC K (ReLU between). Pretrained on ModelNet10 or the procedural corpus; its 128-d
  ``features`` are the paper's feature vector.
* ``FGNearest``: the paper's "FG" classifier: a frozen FG's 128-d features with the label of the
  nearest (euclidean) training scan. Its logits are minus the distance to the nearest training
  scan of each class, so the arg-max is the nearest neighbour's label.
* ``FGOL``: a frozen FG and a K-way softmax layer on its 128-d feature, trained on KIIP scans.
* ``OLE2E``: one conv3d of 32 filters, FC 32, FC K, trained only on KIIP scans.

Each module's constructor arguments are plain ints, so a checkpoint can rebuild it from its
``arch`` dict without running stored code (see ``checkpoint.py``).
"""

from __future__ import annotations

import torch
from torch import nn

NETWORK_KINDS = ("fg", "fg-ol", "ol-e2e")


def _conv_out(n: int, kernel: int, stride: int) -> int:
    out = (n - kernel) // stride + 1
    if out < 1:
        raise ValueError(f"a grid of {n} voxels is smaller than the kernel of {kernel}")
    return out


class FG(nn.Module):
    """VoxNet-like feature generator; ``features`` is 128-d. ``num_classes``: the pretraining
    classes (10 for ModelNet10)."""

    feature_dim = 128

    def __init__(self, num_classes: int = 10, grid_size: int = 30, dropout_pct: int = 30):
        super().__init__()
        self.arch = dict(num_classes=int(num_classes), grid_size=int(grid_size),
                         dropout_pct=int(dropout_pct))
        n = _conv_out(grid_size, 5, 2)
        n = _conv_out(n, 3, 1) // 2
        self.conv1 = nn.Conv3d(1, 32, 5, stride=2)
        self.conv2 = nn.Conv3d(32, 32, 3)
        self.pool = nn.MaxPool3d(2)
        self.fc1 = nn.Linear(32 * n ** 3, self.feature_dim)
        self.drop = nn.Dropout(dropout_pct / 100.0)
        self.fc2 = nn.Linear(self.feature_dim, num_classes)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.conv1(x))
        x = self.pool(torch.relu(self.conv2(x)))
        return torch.relu(self.fc1(torch.flatten(x, 1)))

    def head(self, f: torch.Tensor) -> torch.Tensor:
        """Logits from ``features``."""
        return self.fc2(self.drop(f))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


def _frozen(fg: FG) -> FG:
    fg.eval()
    for p in fg.parameters():
        p.requires_grad_(False)
    return fg


class _FrozenFGMixin:
    """Keeps the FG in eval mode (no dropout, fixed weights) whatever mode the wrapper is in."""

    def train(self, mode: bool = True):
        super().train(mode)
        self.fg.eval()
        return self

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.fg.features(x)


class FGOL(_FrozenFGMixin, nn.Module):
    """A frozen FG plus a K-way softmax layer on its 128-d feature."""

    def __init__(self, fg: FG, num_classes: int):
        super().__init__()
        self.arch = dict(num_classes=int(num_classes), fg=dict(fg.arch))
        self.fg = _frozen(fg)
        self.head = nn.Linear(FG.feature_dim, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class FGNearest(_FrozenFGMixin, nn.Module):
    """A frozen FG whose logits are minus the euclidean distance (in the 128-d feature space)
    to the nearest training scan of each class. ``train_features`` (N, 128), ``train_labels``
    (N,) in [0, num_classes)."""

    def __init__(self, fg: FG, num_classes: int, train_features=None, train_labels=None):
        super().__init__()
        self.arch = dict(num_classes=int(num_classes), fg=dict(fg.arch))
        self.fg = _frozen(fg)
        self.num_classes = int(num_classes)
        f = torch.zeros(0, FG.feature_dim) if train_features is None else train_features
        y = torch.zeros(0, dtype=torch.int64) if train_labels is None else train_labels
        self.register_buffer("train_features", torch.as_tensor(f, dtype=torch.float32).clone())
        self.register_buffer("train_labels", torch.as_tensor(y, dtype=torch.int64).clone())

    def head(self, f: torch.Tensor) -> torch.Tensor:
        """Minus the distance from ``f`` (B, 128) to the nearest training scan of each class."""
        if len(self.train_labels) == 0:
            raise ValueError("FGNearest has no training scans to take labels from")
        d = torch.cdist(f, self.train_features)  # (B, N)
        out = torch.full((len(f), self.num_classes), -1e9, dtype=d.dtype)
        index = self.train_labels.expand(len(f), -1)
        return out.scatter_reduce(1, index, -d, reduce="amax", include_self=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class OLE2E(nn.Module):
    """The shallow end-to-end object-learning network: conv3d of 32 filters (``kernel`` voxels,
    ``stride``), FC ``hidden`` (32), FC K. ``features`` is the 32-d hidden layer.

    The default kernel 6 / stride 3 (9^3 outputs per filter on a 30^3 grid; 10 mm receptive
    field, 1 cm steps) is the choice that trains 80 scans in well under 5 s on 2 CPU cores (see
    benchmarks/train_speed.py)."""

    def __init__(self, num_classes: int, grid_size: int = 30, kernel: int = 6, stride: int = 3,
                 hidden: int = 32, filters: int = 32):
        super().__init__()
        self.arch = dict(num_classes=int(num_classes), grid_size=int(grid_size),
                         kernel=int(kernel), stride=int(stride), hidden=int(hidden),
                         filters=int(filters))
        n = _conv_out(grid_size, kernel, stride)
        self.conv = nn.Conv3d(1, filters, kernel, stride=stride)
        self.fc1 = nn.Linear(filters * n ** 3, hidden)
        self.fc2 = nn.Linear(hidden, num_classes)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.conv(x))
        return torch.relu(self.fc1(torch.flatten(x, 1)))

    def head(self, f: torch.Tensor) -> torch.Tensor:
        return self.fc2(f)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


def build_network(kind: str, arch: dict) -> nn.Module:
    """Rebuilds a network of ``kind`` ("fg-base" for a bare FG, or one of NETWORK_KINDS) from its
    ``arch`` dict (as in ``module.arch``), with fresh weights."""
    arch = dict(arch)
    if kind == "fg-base":
        return FG(**arch)
    if kind in ("fg", "fg-ol"):
        fg = FG(**arch.pop("fg"))
        return (FGNearest if kind == "fg" else FGOL)(fg, **arch)
    if kind == "ol-e2e":
        return OLE2E(**arch)
    raise ValueError(f"unknown network kind {kind!r}; expected one of "
                     f"{('fg-base',) + NETWORK_KINDS}")


def grids_to_tensor(grids) -> torch.Tensor:
    """(N, n, n, n) occupancy (any dtype; > 0 is occupied) -> float32 (N, 1, n, n, n)."""
    import numpy as np

    g = np.asarray(grids)
    if g.ndim == 3:
        g = g[None]
    if g.ndim != 4 or len(set(g.shape[1:])) != 1:
        raise ValueError(f"occupancy grids have shape {g.shape}, expected (N, n, n, n)")
    return torch.from_numpy((g > 0).astype(np.float32))[:, None]
