"""One station factory for the pick-observe-classify task, chosen by the scenario's
``station:`` (``!Sim {fidelity: dynamic}``, ``!Ros``, ``!Lcm``): every station it returns
exports ``station.TASK_PORTS``; a simulated one also the ground truth
(``station.SIM_ONLY_PORTS``), the robot's (``!Ros``: ``station.ros_task``; ``!Lcm``:
``station.lcm_task``) ``station.fault`` and ``station.stats`` instead, and has a ``close()``
to call when the episode ends."""

from __future__ import annotations

import dataclasses as dc

from kiip_drake.station.dynamic import DynamicStationConfig, MakeDynamicStation
from kiip_drake.station.lcm import LcmStationConfig
from kiip_drake.station.lcm_task import MakeLcmTaskStation
from kiip_drake.station.ros import RosStationConfig
from kiip_drake.station.ros_task import MakeRosTaskStation
from kiip_drake.station.sim import SimStationConfig


def check_task_station(config) -> None:
    """Raises ValueError naming the scenario's station when it cannot serve the task (checked
    before any work)."""
    if isinstance(config, (RosStationConfig, LcmStationConfig)):
        config.validate()   # ValueError naming the field
        return
    if not isinstance(config, SimStationConfig):
        raise ValueError(f"station {config!r}: expected !Sim, !Ros or !Lcm")
    if config.fidelity != "dynamic":
        raise ValueError(f"station fidelity {config.fidelity!r} cannot clear a pile (a held "
                         "object only); use `station: !Sim {fidelity: dynamic}`")


def make_task_station(config, *, scene, time_step_s: float, noise_seed: int, initial_q,
                      lcm=None):
    """The station of a pile episode for the scenario's station ``config``: the dynamic
    simulation (``!Sim {fidelity: dynamic}``) of the HSR, the table, bins and ``scene``'s
    objects, with the depth noise seeded by ``noise_seed``; or the robot over ROS (``!Ros``:
    ``station.ros_task.MakeRosTaskStation``, live, initialising this process's rospy node) or
    over LCM (``!Lcm``: ``station.lcm_task.MakeLcmTaskStation`` on ``lcm``, a DrakeLcm, or one
    made from the config's ``lcm_url``; pass the robot's own for ``memq://``, which reaches only
    its own DrakeLcm). ``scene``, ``time_step_s``, ``noise_seed`` and ``initial_q`` are the
    robot's own on the robot. Raises ValueError naming the station when it cannot serve the
    task."""
    check_task_station(config)
    if isinstance(config, RosStationConfig):
        return MakeRosTaskStation(config)
    if isinstance(config, LcmStationConfig):
        return MakeLcmTaskStation(config, lcm=lcm)
    cfg = DynamicStationConfig(time_step_s=time_step_s, camera=config.camera,
                               noise=dc.replace(config.noise, seed=noise_seed))
    return MakeDynamicStation(scene=scene, config=cfg, initial_q=initial_q)
