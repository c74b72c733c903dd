"""Structural checks of a built task Diagram: which systems the station's sim-only ports reach
(``station.SIM_ONLY_PORTS``), so that a test can show that none of them is on the robot's side
(the planner, the perception and KIIP systems, the switches)."""

from __future__ import annotations

from kiip_drake import station as ports


def sim_only_reach(diagram, station) -> dict:
    """{system name: [sim-only port names it depends on]} for every system of ``diagram``
    (top level) fed, directly or through other systems, by one of ``station``'s
    SIM_ONLY_PORTS. Conservative: a system fed by a sim-only signal taints all its outputs."""
    edges = {}                              # (src system, out index) -> [dst system]
    for (dst, _), (src, out) in diagram.connection_map().items():
        edges.setdefault((src, int(out)), []).append(dst)
    reach: dict = {}
    frontier = []
    for name in ports.SIM_ONLY_PORTS:
        if station.HasOutputPort(name):
            idx = int(station.GetOutputPort(name).get_index())
            for dst in edges.get((station, idx), []):
                frontier.append((dst, name))
    while frontier:
        system, source = frontier.pop()
        seen = reach.setdefault(system.get_name(), [])
        if source in seen:
            continue
        seen.append(source)
        for k in range(system.num_output_ports()):
            for dst in edges.get((system, k), []):
                frontier.append((dst, source))
    return reach


def robot_side_violations(diagram, station, robot_side_names) -> list[str]:
    """Messages for each robot-side system (by name) that a sim-only port reaches."""
    reach = sim_only_reach(diagram, station)
    return [f"{name} depends on sim-only {sorted(reach[name])}" for name in robot_side_names
            if name in reach]
