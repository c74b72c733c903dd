"""One KIIP scan: the station and the perception systems in one Diagram, run to completion.

The Diagram (see docs/DESIGN.md):

    WristSequencer --> station arm.position_commanded
    station head.depth_image_32f --> DepthMedianFilter (roi from CropWindow)
        --> DepthWindowToPointCloud (the window only) --> GripperFrameCropper --> VoxelAccumulator
        --> Classifier (optional)
"""

import dataclasses as dc
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from kiip_drake import station as ports
from kiip_drake.objects.grasp import Grasp, sample_grasp
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import BODY_JOINTS, HsrKinematics
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.station.sim import MakeSimStation, SimStationConfig
from kiip_drake.station.stamp_matching import STATION_FAULT, STATION_STATS
from kiip_drake.systems.crop_window import CropWindow
from kiip_drake.systems.depth_median_filter import DepthMedianFilter
from kiip_drake.systems.depth_window_to_cloud import DepthWindowToPointCloud
from kiip_drake.systems.gripper_frame_cropper import GripperFrameCropper
from kiip_drake.systems.joint_state import WRIST_FLEX, WRIST_ROLL
from kiip_drake.systems.voxel_accumulator import VoxelAccumulator
from kiip_drake.systems.wrist_sequencer import WristSequencer


@dc.dataclass
class KiipSystems:
    """Handles of the systems of a KIIP Diagram."""

    diagram: object
    station: object
    sequencer: WristSequencer
    crop_window: CropWindow
    median_filter: DepthMedianFilter
    to_cloud: DepthWindowToPointCloud
    cropper: GripperFrameCropper
    accumulator: VoxelAccumulator
    classifier: object = None


def AddKiipSystems(*, builder, station, camera_info, protocol: KiipProtocol, body_targets,
                   hand_command_rad=None, kinematics_factory=HsrKinematics, classifier=None,
                   triggered: bool = False):
    """Adds the KIIP perception and sequencing systems to ``builder`` and wires them to
    ``station`` (any backend exporting ``station.STATION_PORTS``). Returns their handles (the
    ``diagram`` field is filled in by the caller after Build).

    With ``triggered`` (the task Diagram) the WristSequencer waits for its ``scan_command``
    input and its arm and head commands are left unconnected: the task planner routes them to
    the station through its port switches and holds the hand itself (``hand_command_rad`` is
    then unused); each new scan id also restarts the VoxelAccumulator's grid."""
    p = protocol
    period = 1.0 / 30.0
    sequencer = builder.AddNamedSystem("wrist_sequencer", WristSequencer(
        body_targets, settle_position_tol_rad=p.settle_position_tol_rad,
        settle_velocity_tol_rad_s=p.settle_velocity_tol_rad_s, settle_time_s=p.settle_time_s,
        pose_timeout_s=p.pose_timeout_s, joint_names=list(BODY_JOINTS), triggered=triggered))
    crop_window = builder.AddNamedSystem("crop_window", CropWindow(
        kinematics_factory(), camera_info, crop_min_G=p.crop_min_G, crop_max_G=p.crop_max_G))
    median = builder.AddNamedSystem("depth_median_filter", DepthMedianFilter(
        camera_info, frames_per_pose=p.frames_per_pose, min_valid_samples=p.min_valid_samples,
        max_capture_speed_rad_s=p.max_capture_speed_rad_s, max_stamp_skew_s=p.max_stamp_skew_s,
        period_s=period))
    to_cloud = builder.AddNamedSystem("depth_to_cloud", DepthWindowToPointCloud(camera_info))
    cropper = builder.AddNamedSystem("gripper_frame_cropper", GripperFrameCropper(
        kinematics_factory(), crop_min_G=p.crop_min_G, crop_max_G=p.crop_max_G,
        gripper_margin_m=p.gripper_margin_m))
    accumulator = builder.AddNamedSystem("voxel_accumulator", VoxelAccumulator(
        grid_origin_G=p.grid_origin_G, voxel_size_m=p.voxel_size_m, grid_size=p.grid_size,
        min_points=p.occupancy_min_points, period_s=period, min_view_points=p.min_view_points))

    state = station.GetOutputPort(ports.ARM_STATE_MEASURED)
    if triggered:
        builder.Connect(sequencer.scan_id_output, accumulator.scan_id_input)
    else:
        hand = builder.AddNamedSystem("hand_command", ConstantVectorSource([hand_command_rad]))
        ports.connect_body_command(builder, sequencer.command_output, station)
        builder.Connect(hand.get_output_port(),
                        station.GetInputPort(ports.HAND_POSITION_COMMANDED))
    builder.Connect(state, sequencer.state_input)
    builder.Connect(median.views_completed_output, sequencer.views_input)
    builder.Connect(state, crop_window.state_input)
    builder.Connect(station.GetOutputPort(ports.DEPTH_IMAGE), median.depth_input)
    builder.Connect(station.GetOutputPort(ports.DEPTH_STAMP), median.stamp_input)
    builder.Connect(state, median.state_input)
    builder.Connect(sequencer.capture_output, median.capture_input)
    builder.Connect(crop_window.roi_output, median.roi_input)
    builder.Connect(median.depth_window_output, to_cloud.depth_input)
    builder.Connect(median.view_roi_output, to_cloud.roi_input)
    builder.Connect(to_cloud.point_cloud_output_port(), cropper.cloud_input)
    builder.Connect(median.joint_positions_output, cropper.joint_positions_input)
    builder.Connect(cropper.cloud_output, accumulator.cloud_input)
    builder.Connect(median.views_completed_output, accumulator.views_input)
    builder.Connect(median.joint_positions_output, accumulator.joint_positions_input)
    builder.Connect(median.view_stamp_output, accumulator.view_stamp_input)
    if classifier is not None:
        builder.AddNamedSystem("classifier", classifier)
        builder.Connect(accumulator.occupancy_output, classifier.occupancy_input)
    return KiipSystems(None, station, sequencer, crop_window, median, to_cloud, cropper,
                       accumulator, classifier)


@dc.dataclass
class ScanResult:
    """A finished (or faulted) scan. ``complete`` is True only when every pose gave a view."""

    occupancy: np.ndarray
    counts: np.ndarray
    voxel_size_m: float
    grid_origin_G: np.ndarray
    X_GO: np.ndarray | None
    object: str
    label: str
    wrist_poses: np.ndarray       # (P, 2) measured [wrist_roll, wrist_flex - scan wrist_flex]
    stamps: np.ndarray            # (P,) mean stamp of each view's frames, s
    complete: bool
    faults: list
    sim_time_s: float
    wall_time_s: float
    frames_rejected: np.ndarray   # [motion, stale, duplicate]
    empty_views: int
    protocol_digest: str
    # A hardware station's receiver counters (stamp_matching.MatchingStats); None in simulation.
    station_stats: dict | None = None


@dc.dataclass
class SimScan:
    """A built simulated scan, ready to run (see ``build_sim_scan``)."""

    systems: KiipSystems
    station: object
    grasp: Grasp
    object_model: object
    protocol: KiipProtocol
    q0: np.ndarray
    body_targets: np.ndarray
    # The gripper's collision boxes in G at the grasp's finger angle [(X_GB, half_extents)].
    gripper_boxes_G: list


def build_sim_scan(*, object_model, grasp_seed=0, protocol=None, station_config=None,
                   grasp=None, classifier=None, kinematics_factory=HsrKinematics,
                   add_systems=None, grasp_axis_family=None) -> SimScan:
    """Builds the simulated station holding ``object_model`` at a grasp sampled with
    ``grasp_seed`` (or the given ``grasp``; ``grasp_axis_family``: see
    ``objects.grasp.sample_grasp``) and the KIIP systems in one Diagram.
    ``kinematics_factory`` makes the perception systems' kinematics (tests swap in a
    miscalibrated one to show that misregistration is caught). ``add_systems``, when given, is
    called as ``add_systems(builder, systems, protocol=, camera_info=)`` before Build to add
    more systems (e.g. ``visualization.KiipMeshcat.add_to_builder``)."""
    protocol = protocol or KiipProtocol()
    protocol.validate()
    station_config = station_config or SimStationConfig()
    kin = HsrKinematics()
    if grasp is None:
        grasp = sample_grasp(object_model, kin, np.random.default_rng(grasp_seed),
                             axis_family=grasp_axis_family)
    q0, targets = scan_start_q(protocol, kin, grasp.hand_motor_rad)
    kin.set_measured(q0)
    gripper_boxes = kin.gripper_boxes_G()
    station = MakeSimStation(object_model=object_model, grasp=grasp, config=station_config,
                             initial_q=q0)
    builder = DiagramBuilder()
    builder.AddSystem(station.diagram)
    systems = AddKiipSystems(builder=builder, station=station.diagram,
                             camera_info=station.camera_info, protocol=protocol,
                             body_targets=targets, hand_command_rad=grasp.hand_motor_rad,
                             classifier=classifier, kinematics_factory=kinematics_factory)
    if add_systems is not None:
        add_systems(builder, systems, protocol=protocol, camera_info=station.camera_info)
    systems.diagram = builder.Build()
    systems.diagram.set_name("kiip_scan")
    return SimScan(systems, station, grasp, object_model, protocol, q0, targets, gripper_boxes)


def build_station_scan(*, station, protocol=None, hand_motor_rad=0.0, object_model=None,
                       grasp=None, classifier=None, kinematics_factory=HsrKinematics,
                       builder=None, add_systems=None) -> SimScan:
    """The KIIP systems wired to a hardware ``station`` (an LCM or ROS HardwareStation, whose
    ``diagram`` exports ``station.STATION_PORTS``) in one Diagram. ``hand_motor_rad`` is the
    hand command (published only when the station's config says command_gripper) and sizes the
    gripper boxes; ``object_model`` (optional) names what is held; ``builder`` may already hold
    other systems (e.g. an in-process simulated robot); ``add_systems`` as in
    ``build_sim_scan``."""
    protocol = protocol or KiipProtocol()
    protocol.validate()
    kin = HsrKinematics()
    q0, targets = scan_start_q(protocol, kin, hand_motor_rad)
    kin.set_measured(q0)
    builder = builder or DiagramBuilder()
    builder.AddSystem(station.diagram)
    systems = AddKiipSystems(builder=builder, station=station.diagram,
                             camera_info=station.camera_info, protocol=protocol,
                             body_targets=targets, hand_command_rad=hand_motor_rad,
                             classifier=classifier, kinematics_factory=kinematics_factory)
    if add_systems is not None:
        add_systems(builder, systems, protocol=protocol, camera_info=station.camera_info)
    systems.diagram = builder.Build()
    systems.diagram.set_name("kiip_scan")
    return SimScan(systems, station, grasp, object_model, protocol, q0, targets,
                   kin.gripper_boxes_G())


def _station_fault(station, root_context) -> str:
    """A hardware station's ``station.fault`` ("" for the simulated station, which has none)."""
    if not station.HasOutputPort(STATION_FAULT):
        return ""
    return station.GetOutputPort(STATION_FAULT).Eval(station.GetMyContextFromRoot(root_context))


def run_scan(scan: SimScan, *, max_sim_time_s: float | None = None, progress=None,
             realtime_rate: float = 0.0, on_view=None) -> ScanResult:
    """Simulates ``scan`` until every pose's view is in the grid or a fault is reported.

    ``max_sim_time_s`` defaults to (poses + 1) * pose_timeout_s. ``progress(views, poses)`` is
    called as views complete, and ``on_view(views, occupancy)`` with the grid of the views so
    far (a copy; benchmarks.scan_views). ``realtime_rate`` > 0 paces the simulation (1.0 = robot time,
    for watching it in Meshcat); 0 runs as fast as possible. Never raises for a faulted scan: the result says
    ``complete=False`` and lists the faults.
    """
    s = scan.systems
    protocol = scan.protocol
    n = protocol.num_poses
    diagram = s.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    acc_ctx = s.accumulator.GetMyContextFromRoot(context)
    seq_ctx = s.sequencer.GetMyContextFromRoot(context)
    seen = [0]

    def monitor(root_context):
        views = int(s.accumulator.views_integrated_output.Eval(acc_ctx)[0])
        if views != seen[0] and (progress is not None or on_view is not None):
            seen[0] = views
            if progress is not None:
                progress(views, n)
            if on_view is not None:
                on_view(views, np.array(s.accumulator.occupancy_output.Eval(acc_ctx)))
        if (views >= n or s.sequencer.phase_name(seq_ctx) == "fault"
                or _station_fault(s.station, root_context)):
            return EventStatus.ReachedTermination(s.accumulator, "scan finished")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(realtime_rate)
    limit = max_sim_time_s if max_sim_time_s is not None else (n + 1) * protocol.pose_timeout_s
    wall0 = time.perf_counter()
    simulator.AdvanceTo(limit)
    wall = time.perf_counter() - wall0
    return collect_result(scan, context, wall)


def score_scan(scan: SimScan, result: ScanResult) -> tuple[float, float, float]:
    """(precision, recall, strict_recall) of a simulated scan against its true object surface
    (``metrics.precision_recall``), leaving out the surface under the gripper, which the
    cropper removes by design."""
    from kiip_drake.metrics import precision_recall, truth_surface_voxels
    truth = truth_surface_voxels(
        scan.object_model, result.X_GO, grid_origin_G=result.grid_origin_G,
        voxel_size_m=result.voxel_size_m, grid_size=scan.protocol.grid_size,
        exclude_boxes_G=scan.gripper_boxes_G, exclude_margin_m=scan.protocol.gripper_margin_m)
    return precision_recall(result.occupancy, truth)


def collect_result(scan: SimScan, context, wall_time_s: float) -> ScanResult:
    s = scan.systems
    protocol = scan.protocol
    acc_ctx = s.accumulator.GetMyContextFromRoot(context)
    seq_ctx = s.sequencer.GetMyContextFromRoot(context)
    med_ctx = s.median_filter.GetMyContextFromRoot(context)
    log = s.accumulator.view_log_output.Eval(acc_ctx)
    faults = []
    fault = _station_fault(s.station, context) or s.sequencer.fault_output.Eval(seq_ctx)
    if fault:
        faults.append(fault)
    n = protocol.num_poses
    if len(log) < n and not fault:
        faults.append(f"scan stopped after {len(log)} of {n} views at t={context.get_time():.2f}"
                      " s (simulation time limit)")
    empty = [i for i, v in enumerate(log) if v.num_points < protocol.min_view_points]
    if len(empty) > protocol.max_empty_views or (log and len(empty) == len(log)):
        faults.append(f"views {empty} had (almost) no points in the crop (fewer than "
                      f"min_view_points={protocol.min_view_points}; more than max_empty_views="
                      f"{protocol.max_empty_views}: the object is missing from the gripper, or "
                      "out of the camera's view)")
    q = np.array([v.q for v in log]).reshape(-1, 8)
    wrist = np.stack([q[:, WRIST_ROLL], q[:, WRIST_FLEX] - protocol.scan_wrist_flex_rad], 1)
    station_ctx = s.station.GetMyContextFromRoot(context)
    spec = scan.object_model.spec if scan.object_model is not None else ""
    X_GO, label = None, spec   # hardware stations have no cheat ports: the truth is unknown
    if s.station.HasOutputPort(ports.CHEAT_X_GO):
        X_GO = s.station.GetOutputPort(ports.CHEAT_X_GO).Eval(station_ctx).GetAsMatrix4()
        label = s.station.GetOutputPort(ports.CHEAT_LABEL).Eval(station_ctx)
    counts = s.accumulator.counts_output.Eval(acc_ctx)
    return ScanResult(
        occupancy=s.accumulator.occupancy(counts), counts=counts,
        voxel_size_m=protocol.voxel_size_m, grid_origin_G=protocol.grid_origin_G, X_GO=X_GO,
        object=spec, label=label, wrist_poses=wrist,
        stamps=np.array([v.stamp_s for v in log]), complete=len(log) == n and not faults,
        faults=faults, sim_time_s=context.get_time(), wall_time_s=wall_time_s,
        frames_rejected=np.array(s.median_filter.frames_rejected_output.Eval(med_ctx)),
        empty_views=len(empty), protocol_digest=protocol.digest(),
        station_stats=(s.station.GetOutputPort(STATION_STATS).Eval(station_ctx).as_dict()
                       if s.station.HasOutputPort(STATION_STATS) else None))
