"""Pretraining the FG (the VoxNet-like feature generator) on ModelNet10 or the procedural corpus.

``pretrain_fg(modelnet=None)`` trains an FG with a 10-way head on the voxelized ModelNet10
training split when ``modelnet`` names its folder (``meshes.read_modelnet``), otherwise on
``corpus.make_corpus``. The result is a TrainedModel of kind "fg-base"; its checkpoint is what
``kiip train --network fg|fg-ol --fg PATH`` uses. ``default_fg_path()`` is where ``kiip
pretrain`` writes it unless told otherwise (``~/.kiip/fg.pt``, or $KIIP_FG).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from kiip_drake.learning import corpus, meshes
from kiip_drake.learning.model import TrainedModel
from kiip_drake.learning.networks import FG
from kiip_drake.learning.train import TrainConfig, fit_module, torch_settings


def default_fg_path() -> Path:
    return Path(os.environ.get("KIIP_FG") or Path.home() / ".kiip" / "fg.pt")


def pretraining_data(modelnet=None, *, per_class: int = 60, seed: int = 0,
                     max_per_class: int | None = None):
    """(grids, labels, class names, source description)."""
    if modelnet is not None:
        g, y, names = meshes.read_modelnet(modelnet, split="train", max_per_class=max_per_class)
        return g, y, names, f"ModelNet OFF meshes from {modelnet} ({len(g)} training meshes)"
    g, y, names = corpus.make_corpus(per_class, seed=seed)
    return g, y, names, f"procedural corpus ({per_class} per class, seed {seed})"


def pretrain_fg(grids, labels, class_names, *, config: TrainConfig | None = None,
                source: str = "") -> TrainedModel:
    """Trains an FG (K = len(class_names) outputs) on ``grids`` (N, 30, 30, 30)."""
    config = (config or TrainConfig()).resolved("fg-base")
    grids = (np.asarray(grids) > 0).astype(np.uint8)
    labels = np.asarray(labels, np.int64)
    with torch_settings(config.threads):
        torch.manual_seed(config.seed)
        fg = FG(len(class_names), grid_size=grids.shape[1])
        t0 = time.perf_counter()
        loss = fit_module(fg, grids, labels, config)
        seconds = time.perf_counter() - t0
        model = TrainedModel("fg-base", fg.eval(), list(class_names))
        acc = float(np.mean(np.argmax(model.predict(grids).probabilities, 1) == labels))
    model.metrics = dict(train_seconds=round(seconds, 3), train_accuracy=acc, final_loss=loss,
                         epochs=int(config.epochs), num_scans=int(len(grids)),
                         seed=int(config.seed), source=source)
    return model
