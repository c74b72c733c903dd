"""Shared test helpers: tiny source systems and a way to step a system's periodic events."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from kiip_drake.systems.joint_state import STATE_SIZE, make_state

SMALL_CAMERA = CameraInfo(8, 6, 10.0, 10.0, 3.5, 2.5)


def depth_image(array) -> ImageDepth32F:
    array = np.asarray(array, np.float32)
    image = ImageDepth32F(array.shape[1], array.shape[0])
    image.mutable_data[:, :, 0] = array
    return image


class TimedState(LeafSystem):
    """arm.state_measured with fixed q, v and stamp = t + stamp_offset_s (settable)."""

    def __init__(self, q, v, stamp_offset_s=0.0):
        super().__init__()
        self.q, self.v, self.offset = np.asarray(q, float), np.asarray(v, float), stamp_offset_s
        self.DeclareVectorOutputPort("state", STATE_SIZE, self._calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        output.SetFromVector(make_state(self.q, self.v, context.get_time() + self.offset))


class Clock(LeafSystem):
    def __init__(self, offset_s=0.0):
        super().__init__()
        self.DeclareVectorOutputPort(
            "t", 1, lambda c, o: o.SetAtIndex(0, c.get_time() + offset_s),
            prerequisites_of_calc={self.time_ticket()})


def simulate(builder: DiagramBuilder, until_s: float, fix=None):
    """Builds, fixes exported inputs {name: value}, advances to ``until_s``; returns
    (diagram, simulator)."""
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    for name, value in (fix or {}).items():
        diagram.GetInputPort(name).FixValue(ctx, value)
    sim.AdvanceTo(until_s)
    return diagram, sim


def tiny_pile_model(directory) -> str:
    """A tiny OL-E2E checkpoint (``kiip train``'s format) over the test piles' labels, fitted
    in seconds on synthetic shells, for tests about where objects end up, not accuracy."""
    import torch

    from kiip_drake.learning.checkpoint import save_checkpoint
    from kiip_drake.learning.train import TrainConfig, train_classifier
    from tests.test_learning_networks import separable

    torch.set_num_threads(1)
    x, y = separable(4, 0)
    trained = train_classifier("ol-e2e", x, y, ["lego/tower", "lego/pyramid", "lego/ell"],
                               config=TrainConfig(epochs=5, min_steps=60, seed=0,
                                                  input_frame="gripper"))
    return str(save_checkpoint(directory / "m.pt", trained))


class PerScan:
    """A test classifier whose answer may depend on which scan a grid belongs to:
    ``answer(scan_index, occupancy) -> (label, confidence, unknown)``. The pile planner
    classifies the grid after each view, and within a scan the occupied voxels only grow (the
    counts only add up); a grid missing a voxel of the one before starts the next scan. (Every
    scan counts, a dropped or rescanned one too, not only those whose answer was used.)"""

    def __init__(self, answer):
        self.answer, self.scans, self._last = answer, 0, None

    def __call__(self, occupancy):
        occ = np.asarray(occupancy) > 0
        if self._last is not None and np.any(self._last & ~occ):
            self.scans += 1
        self._last = occ
        return self.answer(self.scans, occupancy)
