"""GridClassifier: the pile task's classifier as a system: any ``classify(occupancy) ->
(label, confidence, unknown)`` callable (a trained model's ``pile.classify.from_trained_model``,
the fallback ``PoseNormalizedNearestMean``, ...) on the VoxelAccumulator's grid."""

from __future__ import annotations

import hashlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class GridClassifier(LeafSystem):
    """.. pydrake_system::

        name: GridClassifier
        input_ports:
        - occupancy
        output_ports:
        - label
        - confidence
        - unknown

    Outputs are pure functions of the grid (the last answer is memoised by the grid's
    digest); an empty grid is ("", 0, unknown)."""

    def __init__(self, classify, *, grid_size: int = 30):
        super().__init__()
        self._classify = classify
        self._memo = (None, None)
        n = int(grid_size)
        self.occupancy_input = self.DeclareAbstractInputPort(
            "occupancy", AbstractValue.Make(np.zeros((n,) * 3, np.uint8)))
        self.label_output = self.DeclareAbstractOutputPort(
            "label", lambda: AbstractValue.Make(""), lambda c, o: o.set_value(self._answer(c)[0]))
        self.confidence_output = self.DeclareVectorOutputPort(
            "confidence", 1, lambda c, o: o.SetAtIndex(0, self._answer(c)[1]))
        self.unknown_output = self.DeclareVectorOutputPort(
            "unknown", 1, lambda c, o: o.SetAtIndex(0, float(self._answer(c)[2])))

    def _answer(self, context):
        occ = np.ascontiguousarray(self.occupancy_input.Eval(context))
        key = hashlib.blake2b(occ.tobytes(), digest_size=16).digest()
        if self._memo[0] != key:
            if not occ.any():
                answer = ("", 0.0, True)
            else:
                label, conf, unknown = self._classify(occ)
                answer = (str(label), float(conf), bool(unknown))
            self._memo = (key, answer)
        return self._memo[1]
