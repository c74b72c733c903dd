"""Classifier: runs a torch module on the KIIP occupancy grid."""

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class Classifier(LeafSystem):
    """Labels the occupancy grid with a torch module.

    .. pydrake_system::

        name: Classifier
        input_ports:
        - occupancy
        output_ports:
        - label
        - probabilities

    ``module`` maps a float32 tensor (batch, 1, n, n, n) of occupancy in {0, 1} to logits
    (batch, K); ``class_names`` names the K classes. ``probabilities`` is the softmax of the
    logits and ``label`` the name of the largest. The module is put in eval mode and run without
    gradients on the CPU. An occupancy of the wrong shape raises ValueError naming it; an
    all-empty grid gives the label "" (nothing to classify) and uniform probabilities.
    """

    def __init__(self, module: torch.nn.Module, class_names, *, grid_size=30):
        super().__init__()
        self._module = module.eval()
        self._names = [str(n) for n in class_names]
        if len(self._names) < 1:
            raise ValueError("class_names is empty")
        self._n = int(grid_size)
        self.occupancy_input = self.DeclareAbstractInputPort(
            "occupancy", AbstractValue.Make(np.zeros((self._n,) * 3, np.uint8)))
        self.label_output = self.DeclareAbstractOutputPort(
            "label", lambda: AbstractValue.Make(""),
            lambda c, o: o.set_value(self._classify(c)[0]))
        self.probabilities_output = self.DeclareVectorOutputPort(
            "probabilities", len(self._names),
            lambda c, o: o.SetFromVector(self._classify(c)[1]))

    @property
    def class_names(self) -> list[str]:
        return list(self._names)

    def predict(self, occupancy: np.ndarray) -> tuple[str, np.ndarray]:
        """(label, probabilities) for one occupancy grid."""
        occ = np.asarray(occupancy)
        if occ.shape != (self._n,) * 3:
            raise ValueError(f"occupancy has shape {occ.shape}, expected {(self._n,) * 3}")
        k = len(self._names)
        if not occ.any():
            return "", np.full(k, 1.0 / k)
        x = torch.from_numpy((occ > 0).astype(np.float32))[None, None]
        with torch.no_grad():
            logits = self._module(x)
        if tuple(logits.shape) != (1, k):
            raise ValueError(f"the classifier module returned logits of shape "
                             f"{tuple(logits.shape)}, expected (1, {k}) for {k} class names")
        p = torch.softmax(logits[0].double(), dim=0).numpy()
        return self._names[int(np.argmax(p))], p

    def _classify(self, context):
        return self.predict(self.occupancy_input.Eval(context))
