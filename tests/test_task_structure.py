"""The task Diagram's structure: one Diagram with the station, the KIIP systems and the
planner; no sim-only port (ground truth) reaches the robot's side; and the check does catch a
sim-only signal wired into a robot-side system (a Diagram that must fail it)."""

import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import PassThrough

from kiip_drake import station as ports
from kiip_drake.pile.classify import all_unknown
from kiip_drake.task.diagram import ROBOT_SIDE_SYSTEMS, build_task_diagram
from kiip_drake.task.structure import robot_side_violations, sim_only_reach
from tests.test_pile_physics import SHORT, lego_scenario


@pytest.fixture(scope="module")
def task():
    sc = lego_scenario(2)
    return build_task_diagram(scenario=sc, pile=sc.pile, seed=0, protocol=SHORT,
                              classify=all_unknown)


def test_the_task_is_one_diagram_with_station_kiip_systems_and_planner(task):
    d = task.diagram
    for name in ROBOT_SIDE_SYSTEMS + ("dynamic_station", "truth_observer"):
        assert d.HasSubsystemNamed(name), name
    sd = task.station.diagram
    for name in ports.TASK_PORTS:
        assert (sd.HasInputPort(name) or sd.HasOutputPort(name)), name


def test_no_sim_only_port_reaches_the_robot_side(task):
    assert robot_side_violations(task.diagram, task.station.diagram, ROBOT_SIDE_SYSTEMS) == []
    # Ground truth does reach the observer (the report), and only sim-side systems.
    reach = sim_only_reach(task.diagram, task.station.diagram)
    assert "truth_observer" in reach
    assert set(reach) <= {"truth_observer", "meshcat_visualizer"} | {
        n for n in reach if n.startswith("meshcat")}, reach


def test_the_check_catches_ground_truth_wired_into_the_robot_side(task):
    """A Diagram that must fail: the station's truth.held_object through a pass-through into
    a system named like the planner."""
    b = DiagramBuilder()
    from kiip_drake.pile import scene as pscene
    from kiip_drake.station.dynamic import MakeDynamicStation

    station = MakeDynamicStation(scene=pscene.make_scene(lego_scenario(1).pile, []))
    b.AddSystem(station.diagram)
    relay = b.AddNamedSystem("relay", PassThrough(1))
    planner = b.AddNamedSystem("task_planner", PassThrough(1))
    b.Connect(station.diagram.GetOutputPort(ports.TRUTH_HELD_OBJECT), relay.get_input_port())
    b.Connect(relay.get_output_port(), planner.get_input_port())
    for name in (ports.ARM_POSITION_COMMANDED, ports.HEAD_POSITION_COMMANDED,
                 ports.HAND_POSITION_COMMANDED, ports.HAND_EFFORT_COMMANDED,
                 ports.BASE_POSE_COMMANDED):
        b.ExportInput(station.diagram.GetInputPort(name), name)
    d = b.Build()
    (msg,) = robot_side_violations(d, station.diagram, ["task_planner"])
    assert "task_planner" in msg and ports.TRUTH_HELD_OBJECT in msg
