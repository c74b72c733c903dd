"""One station factory for the pick-observe-classify task, chosen by the scenario's
``station:`` (``!Sim {fidelity: ...}``, ``!Ros``, ``!Lcm``): every station it returns exports
``station.TASK_PORTS``; a simulated one also the ground truth (``station.SIM_ONLY_PORTS``)."""

from __future__ import annotations

import dataclasses as dc

from kiip_drake import station as ports
from kiip_drake.station.dynamic import DynamicStationConfig, MakeDynamicStation
from kiip_drake.station.lcm import LcmStationConfig
from kiip_drake.station.ros import RosStationConfig
from kiip_drake.station.sim import SimStationConfig


def check_task_station(config) -> None:
    """Raises ValueError naming the scenario's station when it cannot serve the task (checked
    before any work)."""
    if isinstance(config, (RosStationConfig, LcmStationConfig)):
        kind = "!Ros" if isinstance(config, RosStationConfig) else "!Lcm"
        raise ValueError(f"station {kind}: the robot's {kind[1:].upper()} station exports the "
                         f"scan's ports {list(ports.STATION_PORTS)} but not yet the task's base "
                         "and gripper ports (base.pose_commanded, base.odometry, "
                         "hand.effort_commanded, hand.state_measured); a pile episode runs on "
                         "!Sim {fidelity: dynamic}")
    if not isinstance(config, SimStationConfig):
        raise ValueError(f"station {config!r}: expected !Sim, !Ros or !Lcm")
    if config.fidelity != "dynamic":
        raise ValueError(f"station fidelity {config.fidelity!r} cannot clear a pile (a held "
                         "object only); use `station: !Sim {fidelity: dynamic}`")


def make_task_station(config, *, scene, time_step_s: float, noise_seed: int, initial_q):
    """The station of a pile episode for the scenario's station ``config``: the dynamic
    simulation (``!Sim {fidelity: dynamic}``) of the HSR, the table, bins and ``scene``'s
    objects, with the depth noise seeded by ``noise_seed``. Raises ValueError naming the
    station when it cannot serve the task."""
    check_task_station(config)
    cfg = DynamicStationConfig(time_step_s=time_step_s, camera=config.camera,
                               noise=dc.replace(config.noise, seed=noise_seed))
    return MakeDynamicStation(scene=scene, config=cfg, initial_q=initial_q)
