"""The task Diagram: a station, the KIIP systems, the classifier and the TaskPlanner, with the
planner's port switches, in one Diagram run by one Simulator (docs/DESIGN.md, the task
Diagram):

    station (TASK_PORTS) --> TaskPlanner (measured signals only) --> PortSwitch --> station
                      \\--> KIIP systems (WristSequencer ... VoxelAccumulator) --> GridClassifier
                                  WristSequencer --------------------------^ (scans)
    sim only: TruthObserver <-- station truth.* ports, planner status (the report)
"""

from __future__ import annotations

import dataclasses as dc

from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, PortSwitch

from kiip_drake import station as ports
from kiip_drake.motion import HsrIk
from kiip_drake.pile import scene as pscene
from kiip_drake.robot import HsrKinematics
from kiip_drake.scan import AddKiipSystems
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.station.factory import make_task_station
from kiip_drake.task.classifier import GridClassifier
from kiip_drake.task.motion_plan import perceive_pose
from kiip_drake.task.observer import TruthObserver
from kiip_drake.task.planner import PLANNER, SEQUENCER, TaskPlanner, TaskStatus

# Systems on the robot's side: nothing sim-only may feed them (tests/test_task_structure.py).
ROBOT_SIDE_SYSTEMS = ("task_planner", "arm_switch", "head_switch", "sequencer_split",
                      "wrist_sequencer", "crop_window", "depth_median_filter", "depth_to_cloud",
                      "gripper_frame_cropper", "voxel_accumulator", "classifier")


@dc.dataclass
class TaskSystems:
    diagram: object
    station: object
    planner: TaskPlanner
    kiip: object
    classifier: GridClassifier
    observer: TruthObserver | None
    objects: list
    scan_q0: object
    q_home: object


def build_task_diagram(*, scenario, pile, seed: int, protocol, classify, perception=None,
                       grasp_config=None, forced_miss_attempts=(), forced_no_grasp_looks=(),
                       log=None, viz=None, lcm=None) -> TaskSystems:
    """Builds the task Diagram for ``scenario``'s pile (``pile``) with pile seed ``seed``.
    ``viz`` (optional, ``viz.episode_meshcat.EpisodeMeshcat``) adds its systems before
    Build. ``lcm``: the DrakeLcm of an ``!Lcm`` station (``make_task_station``)."""
    kin = HsrKinematics()
    scan_q0, targets = scan_start_q(protocol, kin, 0.5)
    builder = DiagramBuilder()
    objects, station, q_home = make_pile_station(scenario.station, scenario=scenario,
                                                 pile=pile, seed=seed, kin=kin, lcm=lcm)
    builder.AddSystem(station.diagram)
    sd = station.diagram
    kiip = AddKiipSystems(builder=builder, station=sd, camera_info=station.camera_info,
                          protocol=protocol, body_targets=targets, triggered=True)
    classifier = builder.AddNamedSystem("classifier", GridClassifier(
        classify, grid_size=protocol.grid_size))
    builder.Connect(kiip.accumulator.occupancy_output, classifier.occupancy_input)
    planner = builder.AddNamedSystem("task_planner", TaskPlanner(
        pile=pile, protocol=protocol, camera_info=station.camera_info, scan_q0=scan_q0,
        perception=perception, grasp_config=grasp_config,
        forced_miss_attempts=forced_miss_attempts,
        forced_no_grasp_looks=forced_no_grasp_looks, initial_q=q_home, log=log))
    _wire_commands(builder, planner, kiip, sd)
    _wire_measurements(builder, planner, kiip, classifier, sd)
    observer = None
    if sd.HasOutputPort(ports.TRUTH_HELD_OBJECT):
        observer = _add_observer(builder, station, planner, pile, objects)
    if viz is not None:
        viz.add_systems(builder, station=station, kiip=kiip, planner=planner,
                        protocol=protocol, objects=objects)
    diagram = builder.Build()
    diagram.set_name("kiip_task")
    return TaskSystems(diagram, station, planner, kiip, classifier, observer, objects, scan_q0,
                       q_home)


def make_pile_station(station_config, *, scenario, pile, seed: int, kin=None, lcm=None):
    """(objects, station, q_home) of a pile episode with pile seed ``seed``: the scenario's
    objects chosen for the pile (``pile.scene.choose_objects``), the station
    ``station_config`` names for them (``station.factory.make_task_station``; the simulated
    robot of ``kiip sim-robot --scenario`` builds the same one), and the perceive pose the
    robot starts at."""
    objects = pscene.choose_objects(scenario, pile, seed)
    q_home = perceive_pose(HsrIk(kin or HsrKinematics()), pile)
    station = make_task_station(station_config, scene=pscene.make_scene(pile, objects),
                                time_step_s=pile.time_step_s, noise_seed=seed,
                                initial_q=q_home, lcm=lcm)
    return objects, station, q_home


def _wire_commands(builder, planner, kiip, sd):
    """The planner's commands to the station; the arm and head through port switches that
    hand them to the WristSequencer during a scan."""
    split = builder.AddNamedSystem("sequencer_split", Demultiplexer([5, 2]))
    builder.Connect(kiip.sequencer.command_output, split.get_input_port(0))
    for name, size, own, seq, port in (
            ("arm_switch", 5, planner.arm_output, split.get_output_port(0),
             ports.ARM_POSITION_COMMANDED),
            ("head_switch", 2, planner.head_output, split.get_output_port(1),
             ports.HEAD_POSITION_COMMANDED)):
        switch = builder.AddNamedSystem(name, PortSwitch(size))
        mine, theirs = switch.DeclareInputPort("planner"), switch.DeclareInputPort("sequencer")
        assert (int(mine.get_index()), int(theirs.get_index())) == (PLANNER, SEQUENCER)
        builder.Connect(own, mine)
        builder.Connect(seq, theirs)
        builder.Connect(planner.control_mode_output, switch.get_port_selector_input_port())
        builder.Connect(switch.get_output_port(), sd.GetInputPort(port))
    builder.Connect(planner.hand_output, sd.GetInputPort(ports.HAND_POSITION_COMMANDED))
    builder.Connect(planner.effort_output, sd.GetInputPort(ports.HAND_EFFORT_COMMANDED))
    builder.Connect(planner.base_output, sd.GetInputPort(ports.BASE_POSE_COMMANDED))
    builder.Connect(planner.scan_command_output, kiip.sequencer.scan_command_input)


def _wire_measurements(builder, planner, kiip, classifier, sd):
    c = builder.Connect
    c(sd.GetOutputPort(ports.ARM_STATE_MEASURED), planner.arm_state_input)
    c(sd.GetOutputPort(ports.DEPTH_IMAGE), planner.depth_input)
    c(sd.GetOutputPort(ports.DEPTH_STAMP), planner.depth_stamp_input)
    c(sd.GetOutputPort(ports.BASE_ODOMETRY), planner.odometry_input)
    c(sd.GetOutputPort(ports.HAND_STATE_MEASURED), planner.hand_state_input)
    c(kiip.sequencer.done_output, planner.scan_done_input)
    c(kiip.sequencer.fault_output, planner.scan_fault_input)
    c(kiip.sequencer.scan_id_output, planner.scan_id_input)
    c(kiip.accumulator.views_integrated_output, planner.views_input)
    c(kiip.accumulator.empty_views_output, planner.empty_views_input)
    c(kiip.accumulator.occupancy_output, planner.occupancy_input)
    c(classifier.label_output, planner.label_input)
    c(classifier.confidence_output, planner.confidence_input)
    c(classifier.unknown_output, planner.unknown_input)


def _add_observer(builder, station, planner, pile, objects):
    sd = station.diagram
    models = [o.model for o in objects]
    observer = builder.AddNamedSystem("truth_observer", TruthObserver(
        status_model=TaskStatus(),
        body_poses_model=station.plant.get_body_poses_output_port().Allocate(),
        body_velocities_model=station.plant.get_body_spatial_velocities_output_port().Allocate(),
        object_body_indices=[b.index() for b in station.object_bodies],
        lowest_z_of=lambda i, R: pscene.lowest_z_O(models[i], R), pile=pile))
    builder.Connect(planner.status_output, observer.status_input)
    builder.Connect(sd.GetOutputPort(ports.TRUTH_HELD_OBJECT), observer.held_input)
    builder.Connect(sd.GetOutputPort(ports.TRUTH_BODY_POSES), observer.poses_input)
    builder.Connect(sd.GetOutputPort(ports.TRUTH_BODY_VELOCITIES), observer.velocities_input)
    return observer
