"""Classifier: runs a torch module on the KIIP occupancy grid, with open-set rejection."""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class Classifier(LeafSystem):
    """Labels the occupancy grid with a torch module, and says when the object is unknown.

    .. pydrake_system::

        name: Classifier
        input_ports:
        - occupancy
        output_ports:
        - label
        - probabilities
        - unknown

    ``module`` maps a float32 tensor (batch, 1, n, n, n) of occupancy in {0, 1} to logits
    (batch, K); ``class_names`` names the K classes. ``probabilities`` is the softmax of the
    logits and ``label`` the name of the largest (the best *known* class, also when the object
    is unknown). ``unknown`` is [1.0] when ``openset`` (a
    ``kiip_drake.learning.openset.OpenSetDetector``, which needs ``module.features``) rejects
    the grid as none of the known categories, else [0.0]; without a detector it is always
    [0.0]. The module is put in eval mode and run without gradients on the CPU. An occupancy of
    the wrong shape raises ValueError naming it; an all-empty grid gives the label "" (nothing
    to classify), uniform probabilities and unknown [0.0].

    ``Classifier.FromModel(model)`` / ``FromCheckpoint(path)`` build one from a trained kiip
    model (a checkpoint is loaded with ``torch.load(weights_only=True)``: no stored code runs;
    see learning/checkpoint.py); the answers are then ``TrainedModel.predict``'s: the grid in
    the model's input frame, the softmax averaged over its test-time views, and its open-set
    detector (features or shape matching).
    """

    def __init__(self, module: torch.nn.Module, class_names, *, grid_size=30, openset=None,
                 model=None):
        super().__init__()
        self._model = model
        self._module = module.eval()
        self._names = [str(n) for n in class_names]
        if len(self._names) < 1:
            raise ValueError("class_names is empty")
        if openset is not None and not hasattr(module, "features"):
            raise ValueError("an open-set detector needs a module with features(x) (the "
                             f"penultimate layer); {type(module).__name__} has none")
        self._openset = openset
        self._n = int(grid_size)
        self._memo = (None, None)  # (digest of the last grid, its answer): outputs are pure
        self.occupancy_input = self.DeclareAbstractInputPort(
            "occupancy", AbstractValue.Make(np.zeros((self._n,) * 3, np.uint8)))
        self.label_output = self.DeclareAbstractOutputPort(
            "label", lambda: AbstractValue.Make(""),
            lambda c, o: o.set_value(self._classify(c)[0]))
        self.probabilities_output = self.DeclareVectorOutputPort(
            "probabilities", len(self._names),
            lambda c, o: o.SetFromVector(self._classify(c)[1]))
        self.unknown_output = self.DeclareVectorOutputPort(
            "unknown", 1, lambda c, o: o.SetAtIndex(0, float(self._classify(c)[2])))

    @classmethod
    def FromModel(cls, model) -> "Classifier":
        """From a ``kiip_drake.learning.model.TrainedModel``."""
        return cls(model.module, model.class_names, grid_size=model.grid_size,
                   openset=model.openset, model=model)

    @classmethod
    def FromCheckpoint(cls, path) -> "Classifier":
        """From a checkpoint file; raises CheckpointError (a ValueError) naming a missing,
        corrupt, truncated or pickle-carrying file."""
        from kiip_drake.learning.checkpoint import load_checkpoint

        return cls.FromModel(load_checkpoint(path))

    @property
    def class_names(self) -> list[str]:
        return list(self._names)

    def predict(self, occupancy: np.ndarray) -> tuple[str, np.ndarray]:
        """(label, probabilities) for one occupancy grid."""
        label, p, _ = self.assess(occupancy)
        return label, p

    def assess(self, occupancy: np.ndarray) -> tuple[str, np.ndarray, bool]:
        """(label, probabilities, unknown) for one occupancy grid."""
        occ = np.asarray(occupancy)
        if occ.shape != (self._n,) * 3:
            raise ValueError(f"occupancy has shape {occ.shape}, expected {(self._n,) * 3}")
        k = len(self._names)
        if not occ.any():
            return "", np.full(k, 1.0 / k), False
        if self._model is not None:
            pred = self._model.predict(occ[None])
            return pred.labels[0], pred.probabilities[0], bool(pred.unknown[0])
        x = torch.from_numpy((occ > 0).astype(np.float32))[None, None]
        with torch.no_grad():
            if self._openset is not None:
                features = self._module.features(x)
                logits = self._module.head(features) if hasattr(self._module, "head") \
                    else self._module(x)
            else:
                logits = self._module(x)
        if tuple(logits.shape) != (1, k):
            raise ValueError(f"the classifier module returned logits of shape "
                             f"{tuple(logits.shape)}, expected (1, {k}) for {k} class names")
        p = torch.softmax(logits[0].double(), dim=0).numpy()
        unknown = False
        if self._openset is not None:
            unknown = bool(self._openset.assess(occ[None], features.numpy())[0][0])
        return self._names[int(np.argmax(p))], p, unknown

    def _classify(self, context):
        occ = np.ascontiguousarray(self.occupancy_input.Eval(context))
        digest = hashlib.blake2b(occ.tobytes(), digest_size=16).digest() + bytes(
            str(occ.shape), "ascii")
        if self._memo[0] != digest:
            self._memo = (digest, self.assess(occ))
        return self._memo[1]
