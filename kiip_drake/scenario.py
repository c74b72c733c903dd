# No `from __future__ import annotations`: Drake's yaml_load_typed needs real types.
"""Typed scenario files: an experiment's objects, grasps, seeds, protocol and station.

```yaml
description: five LEGO structures, 16 grasps each
seed: 0                     # every grasp and noise seed derives from this
grasps_per_object: 16       # default for objects that do not say
grasp_selection: spread     # random (default) | spread: grasp k by the k-th grasp-axis family
                            # | top-down: picked from above off a table, as a pile pick
objects:
  - name: lego/tower        # catalogue name, primitive spec, or YAML object file
  - name: lego/ell
    grasps: 4
    label: ell              # default: the catalogue category (lego/ell@rebuilt -> lego/ell)
protocol: {frames_per_pose: 10}   # KiipProtocol fields; merge into the paper's defaults
station: !Sim               # the station backend: !Sim, !Lcm or !Ros
  fidelity: kinematic
  noise: {seed: 0}          # (the per-scan noise seed is derived, see scan_seeds)
```
"""

import argparse
import dataclasses as dc
import typing
import zlib
from pathlib import Path

import numpy as np

from kiip_drake.config import ConfigError, load_typed
from kiip_drake.objects.catalogue import category_of, get_object
from kiip_drake.objects.spec import ObjectSpecError
from kiip_drake.pile.config import PileConfig
from kiip_drake.protocol import KiipProtocol
from kiip_drake.station.lcm import LcmStationConfig
from kiip_drake.station.ros import RosStationConfig
from kiip_drake.station.sim import SimStationConfig
from kiip_drake.validate import InputError, check_seed


@dc.dataclass
class Sim(SimStationConfig):
    """``!Sim``: the simulated station (SimStationConfig)."""


@dc.dataclass
class Lcm(LcmStationConfig):
    """``!Lcm``: the robot over LCM (LcmStationConfig)."""


@dc.dataclass
class Ros(RosStationConfig):
    """``!Ros``: the robot over ROS 1 (RosStationConfig)."""


@dc.dataclass
class ScenarioObject:
    name: str = ""
    label: str = ""
    grasps: int = 0   # 0: the scenario's grasps_per_object


GRASP_SELECTIONS = ("random", "spread", "top-down")


def grasp_kind(selection: str, grasp_index: int) -> tuple[str, int | None]:
    """(kind, axis family or None) of grasp ``grasp_index`` under a scenario's
    ``grasp_selection``: "random" or "spread" (objects/grasp.py sample_grasp; spread grasp k
    uses axis family k) or "top-down" (objects/grasp.py sample_top_down_grasp: picked from
    above off a table, as the pile episode picks)."""
    if selection not in GRASP_SELECTIONS:
        raise ValueError(f"grasp selection {selection!r}: expected one of {GRASP_SELECTIONS}")
    return selection, (grasp_index if selection == "spread" else None)


# Scans of one object at most (a scan is ~20 s of robot time: 10000 are two days); a larger
# count is a typo, and planning it would fill the memory before the first scan.
MAX_GRASPS = 10000


@dc.dataclass
class Scenario:
    description: str = ""
    seed: int = 0
    grasps_per_object: int = 8
    # How an object's grasps are drawn: "random" (each grasp any antipodal pair: the test
    # condition, objects picked up where they lie), "spread" (grasp k uses the object's k-th
    # grasp-axis family, see objects/grasp.py sample_grasp: how a learner takes its few
    # training grasps), "top-down" (picked from above off a table in a resting pose, as the
    # pile episode picks: objects/grasp.py sample_top_down_grasp; kiip demo learns from these).
    grasp_selection: str = "random"
    objects: list[ScenarioObject] = dc.field(default_factory=list)
    protocol: KiipProtocol = dc.field(default_factory=KiipProtocol)
    # The station backend: !Sim (default), !Lcm or !Ros. Datasets (kiip collect) need !Sim.
    station: typing.Union[Sim, Lcm, Ros] = dc.field(default_factory=Sim)
    # A pile-clearing episode (kiip run): table, bins, drop region (kiip_drake/pile/config.py).
    pile: PileConfig | None = None

    def validate(self):
        try:
            check_seed(self.seed, what="scenario field 'seed'")
        except InputError as e:
            raise ValueError(str(e)) from None
        if not self.objects:
            raise ValueError("scenario field 'objects' is empty: list at least one object")
        if not 1 <= self.grasps_per_object <= MAX_GRASPS:
            raise ValueError(f"scenario field 'grasps_per_object' = {self.grasps_per_object}: "
                             f"expected an integer in [1, {MAX_GRASPS}]")
        if self.grasp_selection not in GRASP_SELECTIONS:
            raise ValueError(f"scenario field 'grasp_selection' = {self.grasp_selection!r}: "
                             f"expected one of {GRASP_SELECTIONS}")
        for i, entry in enumerate(self.objects):
            if not entry.name:
                raise ValueError(f"scenario objects[{i}] has no 'name'")
            if entry.label and (entry.label != entry.label.strip() or entry.label == "unknown"):
                raise ValueError(f"scenario objects[{i}] ({entry.name}): label = "
                                 f"{entry.label!r}, expected a category name without "
                                 "surrounding spaces, not 'unknown'")
            if not 0 <= entry.grasps <= MAX_GRASPS:
                raise ValueError(f"scenario objects[{i}] ({entry.name}): grasps = "
                                 f"{entry.grasps}, expected an integer in [0, {MAX_GRASPS}]")
            try:
                get_object(entry.name)
            except ObjectSpecError as e:
                raise ValueError(f"scenario objects[{i}]: {e}") from None
        self.protocol.validate()
        self.station.validate()
        if self.pile is not None:
            self.pile.validate()

    def label_of(self, entry: ScenarioObject) -> str:
        return entry.label or category_of(entry.name)

    def grasps_of(self, entry: ScenarioObject) -> int:
        return entry.grasps or self.grasps_per_object


def load_scenario(path) -> Scenario:
    """Loads and validates a scenario file; errors name the file and the bad key or value.
    Relative YAML object paths are resolved against the scenario's folder."""
    scenario = load_typed(Scenario, path=path, validate=False)   # validated once complete
    base = Path(path).parent
    for entry in scenario.objects:
        if entry.name.endswith((".yaml", ".yml")) and not Path(entry.name).is_absolute():
            entry.name = str(base / entry.name)
    try:
        scenario.validate()
    except ValueError as e:
        raise ConfigError(f"{path}: {e}") from None
    return scenario


def scenario_arg(text) -> Path:
    """argparse ``type=`` for a scenario file: it is loaded and validated while the arguments
    are parsed, so a bad scenario (one that a command would only load part-way through, e.g.
    ``kiip run --learn``) stops the command before any work. Returns the path."""
    try:
        load_scenario(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return Path(text)


def scan_seeds(scenario_seed: int, object_name: str, grasp_index: int) -> tuple[int, int]:
    """(grasp_seed, noise_seed) of one scan: a pure function of the scenario seed, the object
    and the grasp index, so any worker computes the same scan in any order."""
    key = [scenario_seed, zlib.crc32(object_name.encode()), grasp_index]
    grasp_seed, noise_seed = np.random.SeedSequence(key).generate_state(2)
    return int(grasp_seed), int(noise_seed)
