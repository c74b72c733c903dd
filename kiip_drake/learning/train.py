"""Training the three classifiers on KIIP scans (and the FG on its pretraining corpus).

``train_classifier(kind, grids, labels, class_names, fg=...)`` returns a TrainedModel with an
open-set detector calibrated on the training scans and ``metrics``: ``train_seconds`` (wall
time of the training proper, s), ``train_accuracy``, ``epochs``, ``num_scans``, ``seed``.

Grids are first mapped into the model's input frame (``TrainConfig.input_frame``; "auto"
chooses per training set, see learning/frames.py), and augmentation is that frame's.

* "ol-e2e": Adam on the cross entropy, mini-batches, every batch varied by the frame's
  variation when ``augment`` (gripper frame: a random roll about the closing axis and an
  insertion shift; canonical frame: a sign flip of the principal axes and a small tilt).
* "fg-ol": the frozen FG's features of the training scans (and of ``augment_copies`` varied
  copies) are computed once; the softmax layer is then trained full-batch on them.
* "fg": no training: the frozen FG's features of the training scans are the nearest-neighbour
  memory; ``train_seconds`` is the time to compute them (the paper's "NA").

Training is deterministic for a given seed and thread count on the CPU: the weights are
initialised from ``torch.manual_seed(seed)``, batches and augmentation come from a
``numpy.random.default_rng(seed)``, and torch runs with ``use_deterministic_algorithms``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses as dc
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

from kiip_drake.learning.frames import CHOICES as FRAME_CHOICES
from kiip_drake.learning.frames import InputFrame, choose_frame
from kiip_drake.learning.model import TrainedModel
from kiip_drake.learning.networks import FG, FGNearest, FGOL, NETWORK_KINDS, OLE2E, grids_to_tensor
from kiip_drake.learning.openset import OpenSetDetector
from kiip_drake.learning.shape_match import ShapeMatchDetector

# Per-kind defaults: epochs, learning rate.
_DEFAULTS = {"ol-e2e": (40, 2e-3), "fg-ol": (300, 1e-2), "fg-base": (20, 1e-3)}


@dc.dataclass
class TrainConfig:
    """Training settings. ``epochs`` and ``learning_rate`` default per network kind
    (ol-e2e 40 epochs at 2e-3; fg-ol 300 full-batch epochs at 1e-2; fg-base 20 at 1e-3).
    ``threads``: torch CPU threads while training; None picks ``auto_threads()``. ``min_steps``: a
    small training set gets more epochs so that it still sees this many optimizer steps (each on
    freshly varied grids) -- 5 scans at batch 16 would otherwise get one step per epoch."""

    epochs: int | None = None
    learning_rate: float | None = None
    batch_size: int = 16
    weight_decay: float = 1e-4
    seed: int = 0
    augment: bool = True
    augment_copies: int = 4
    min_steps: int = 200
    threads: int | None = None
    # Open-set calibration (None: the detector's default: openset.py for the gripper frame,
    # shape_match.py for the canonical frame).
    openset_quantile: float | None = None
    openset_margin: float | None = None
    # The frame the network sees grids in (learning/frames.py): gripper, canonical or auto.
    input_frame: str = "auto"

    def resolved(self, kind: str) -> "TrainConfig":
        epochs, lr = _DEFAULTS.get(kind, (0, 0.0))
        c = dc.replace(self, epochs=self.epochs if self.epochs is not None else epochs,
                       learning_rate=self.learning_rate or lr,
                       threads=self.threads if self.threads is not None else auto_threads())
        if c.input_frame not in FRAME_CHOICES:
            raise ValueError(f"input frame {c.input_frame!r}; expected one of {FRAME_CHOICES}")
        if c.epochs < 0 or c.batch_size < 1 or c.threads < 1 or (kind != "fg" and
                                                                   c.learning_rate <= 0):
            raise ValueError(f"bad training settings for {kind}: epochs {c.epochs}, batch size "
                             f"{c.batch_size}, threads {c.threads}, "
                             f"learning rate {c.learning_rate}")
        return c


def auto_threads(max_threads: int = 2) -> int:
    """Up to ``max_threads`` (the machine's 2 cores) when the other cores are idle (1-minute
    load average below cores - 1), else 1. Measured on the 2-core machine: OL-E2E on 80 scans
    takes ~1.7 s on 2 idle cores and ~2.3 s on 1; but with the second core busy, 2 torch threads
    wait on each other (OpenMP barriers) and the same training took 30 s, 1 thread 5 s."""
    cores = os.cpu_count() or 1
    want = max(1, min(max_threads, cores))
    try:
        busy = os.getloadavg()[0] > cores - 1
    except OSError:
        busy = False
    return 1 if busy else want


@contextlib.contextmanager
def torch_settings(threads: int):
    """Deterministic algorithms and ``threads`` CPU threads inside; previous settings after."""
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def _check(grids, labels, class_names):
    grids = np.asarray(grids)
    labels = np.asarray(labels, np.int64)
    if grids.ndim != 4 or len(grids) != len(labels) or len(grids) == 0:
        raise ValueError(f"grids {grids.shape} and labels {labels.shape} must be (N, n, n, n) "
                         "and (N,) with N > 0")
    k = len(class_names)
    if k < 2:
        raise ValueError(f"a classifier needs at least 2 classes, got {list(class_names)}")
    if labels.min() < 0 or labels.max() >= k:
        raise ValueError(f"labels must be in [0, {k}), got {labels.min()}..{labels.max()}")
    missing = sorted(set(range(k)) - set(labels.tolist()))
    if missing:
        raise ValueError(f"classes {[class_names[i] for i in missing]} have no training scans")
    empty = np.flatnonzero(~(grids > 0).reshape(len(grids), -1).any(axis=1))
    if len(empty):
        raise ValueError(f"training grids {empty.tolist()} (of {len(grids)}) have no occupied "
                         "voxel: an empty scan cannot be learned")
    return (grids > 0).astype(np.uint8), labels


def fit_module(module, grids, labels, config: TrainConfig, *, variation=None) -> float:
    """Mini-batch Adam on the cross entropy of ``module`` over ``grids`` (N, n, n, n) uint8;
    returns the final epoch's mean loss. Uses ``config``'s seed for batch order and
    ``variation`` (a GraspVariation, or None) for augmentation."""
    rng = np.random.default_rng(config.seed)
    params = [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=config.learning_rate, weight_decay=config.weight_decay)
    y_all = torch.from_numpy(labels)
    x_plain = grids_to_tensor(grids) if variation is None else None
    module.train()
    loss_sum = 0.0
    steps_per_epoch = -(-len(grids) // config.batch_size)
    epochs = max(config.epochs, -(-config.min_steps // steps_per_epoch))
    for _ in range(epochs):
        order = rng.permutation(len(grids))
        loss_sum = 0.0
        for start in range(0, len(order), config.batch_size):
            idx = order[start:start + config.batch_size]
            xb = (x_plain[idx] if variation is None
                  else grids_to_tensor(variation(grids[idx], rng)))
            opt.zero_grad(set_to_none=True)
            loss = F.cross_entropy(module(xb), y_all[idx])
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(idx)
    module.eval()
    return loss_sum / len(grids)


def _features(fg, grids, batch=64):
    with torch.no_grad():
        x = grids_to_tensor(grids)
        return torch.cat([fg.features(x[i:i + batch]) for i in range(0, len(x), batch)])


def train_classifier(kind: str, grids, labels, class_names, *, fg: FG | None = None,
                     config: TrainConfig | None = None) -> TrainedModel:
    """Trains network ``kind`` ("fg", "fg-ol", "ol-e2e") on ``grids`` (N, n, n, n) occupancy
    with ``labels`` (N,) indices into ``class_names``. "fg" and "fg-ol" need the pretrained
    ``fg`` (it is copied and frozen, never changed)."""
    if kind not in NETWORK_KINDS:
        raise ValueError(f"unknown network {kind!r}; expected one of {NETWORK_KINDS}")
    if kind != "ol-e2e" and fg is None:
        raise ValueError(f"network {kind!r} needs a pretrained FG (see `kiip pretrain`)")
    config = (config or TrainConfig()).resolved(kind)
    grids, labels = _check(grids, labels, class_names)
    k = len(class_names)
    n = grids.shape[1]
    frame_name = choose_frame(grids) if config.input_frame == "auto" else config.input_frame
    frame = InputFrame(frame_name)
    prepared = frame.prepare(grids)
    variation = frame.variation(n, wide_shifts=kind == "ol-e2e") if config.augment else None
    with torch_settings(config.threads):
        torch.manual_seed(config.seed)
        t0 = time.perf_counter()
        if kind == "ol-e2e":
            module = OLE2E(k, grid_size=n)
            loss = fit_module(module, prepared, labels, config, variation=variation)
        elif kind == "fg-ol":
            module = FGOL(copy.deepcopy(fg), k)
            loss = _fit_head(module, prepared, labels, config, variation)
        else:
            fg_copy = copy.deepcopy(fg)
            module = FGNearest(fg_copy, k, _features(fg_copy.eval(), prepared),
                               torch.from_numpy(labels))
            loss = float("nan")
        seconds = time.perf_counter() - t0
        model = TrainedModel(kind, module.eval(), list(class_names), input_frame=frame_name)
        feats = model.features(grids)
        calib = {key: v for key, v in (("quantile", config.openset_quantile),
                                       ("margin", config.openset_margin)) if v is not None}
        if frame_name == "canonical":
            model.openset = ShapeMatchDetector.fit(prepared, labels, k, **calib)
        else:
            model.openset = OpenSetDetector.fit(grids, feats, labels, k, **calib)
        pred = model.predict(grids)
    train_acc = float(np.mean(np.array(pred.labels) == np.array(class_names)[labels]))
    model.metrics = dict(train_seconds=round(seconds, 4), train_accuracy=train_acc,
                         final_loss=loss, epochs=int(config.epochs if kind != "fg" else 0),
                         num_scans=int(len(grids)), seed=int(config.seed),
                         augment=bool(config.augment), threads=int(config.threads),
                         input_frame=frame_name)
    return model


def _fit_head(module: FGOL, grids, labels, config: TrainConfig, variation) -> float:
    """Trains FG-OL's softmax layer full-batch on precomputed frozen features."""
    rng = np.random.default_rng(config.seed)
    sets = [grids] + ([variation(grids, rng) for _ in range(config.augment_copies)]
                      if variation is not None else [])
    feats = torch.cat([_features(module.fg, g) for g in sets])
    y = torch.from_numpy(np.tile(labels, len(sets)))
    opt = torch.optim.Adam(module.head.parameters(), lr=config.learning_rate,
                           weight_decay=config.weight_decay)
    loss = torch.tensor(float("nan"))
    for _ in range(config.epochs):
        opt.zero_grad(set_to_none=True)
        loss = F.cross_entropy(module.head(feats), y)
        loss.backward()
        opt.step()
    return float(loss.detach())
