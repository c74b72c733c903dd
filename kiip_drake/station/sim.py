"""The simulated HSR station (kinematic fidelity): the robot's kinematics and geometry, a held
object, and the head depth camera, behind the same ports as the hardware backends.

Built as in Drake's hardware_sim example, as a flat sequence of steps: plant + models, weld the
held object at its grasp, finalize, renderer, arm driver, camera, depth noise, exports.

In kinematic fidelity the MultibodyPlant is not simulated: the arm follows its commands within
the joint velocity limits (KinematicJointDriver), the object is rigidly held at the sampled grasp
(a weld), and MultibodyPositionToGeometryPose poses the geometry for rendering. This is what
makes thousands of scans cheap.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import CameraConfig, CameraInfo, RgbdSensor
from pydrake.common.schema import Transform

from kiip_drake import station as ports
from kiip_drake.robot import (CAMERA_FRAME, GRIPPER_FRAME, MEASURED_JOINTS, HsrCoupling,
                              add_hsr, measured_joint_limits)
from kiip_drake.station.depth_noise import DepthNoise, DepthNoiseConfig
from kiip_drake.station.kinematic_driver import KinematicJointDriver


def head_camera_config() -> CameraConfig:
    """The HSR head Xtion as simulated by Toyota's description: 640x480, fx = fy = 554.4 px
    (60 deg horizontal FOV), 30 Hz, depth 0.5..9.2 m, on head_rgbd_sensor_link (already an
    optical frame, so X_PB is the identity)."""
    return CameraConfig(
        name="head_rgbd", width=640, height=480,
        focal=CameraConfig.FocalLength(x=554.4, y=554.4),
        clipping_near=0.1, clipping_far=20.0, z_near=0.5, z_far=9.2, fps=30.0,
        X_PB=Transform(base_frame=CAMERA_FRAME), renderer_name="kiip_vtk",
        renderer_class="RenderEngineVtk", rgb=False, depth=True)


@dc.dataclass
class SimStationConfig:
    """The ``!Sim`` station backend."""

    fidelity: str = "kinematic"
    camera: CameraConfig = dc.field(default_factory=head_camera_config)
    noise: DepthNoiseConfig = dc.field(default_factory=DepthNoiseConfig)
    # Update period of the simulated joint controllers and of arm.state_measured, s.
    driver_period_s: float = 0.01
    # False: the head camera renders only when the scene has moved since its last render (once
    # per wrist pose in a scan), and each frame's noise is drawn from that render (exact: see
    # DepthNoise). True: every frame is rendered, as before; the same images, ~10x the cost.
    render_every_frame: bool = False

    def validate(self):
        if self.fidelity not in ("kinematic", "dynamic"):
            raise ValueError(f"station fidelity {self.fidelity!r}: expected 'kinematic' (a held "
                             "object, for scans) or 'dynamic' (contact physics, for piles)")
        if not 1e-4 <= self.driver_period_s <= 0.1:
            raise ValueError(f"driver_period_s={self.driver_period_s} must be in [1e-4, 0.1] s")
        self.noise.validate()


def camera_info_of(config: CameraConfig) -> CameraInfo:
    _, depth = config.MakeCameras()
    return depth.core().intrinsics()


class ClockStamp(LeafSystem):
    """Outputs the context time: the stamp of the image the continuous RgbdSensor renders."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("stamp", 1, lambda c, o: o.SetAtIndex(0, c.get_time()),
                                     prerequisites_of_calc={self.time_ticket()})


@dc.dataclass
class SimStation:
    """The built station Diagram and the handles tests and tools need. ``plant`` is the
    simulation's plant: perception must never read it (use the cheat ports for truth)."""

    diagram: object
    plant: MultibodyPlant
    scene_graph: SceneGraph
    driver: KinematicJointDriver
    sensor: RgbdSensor
    noise: DepthNoise
    camera_info: CameraInfo
    hsr_instance: object


def MakeSimStation(*, object_model, grasp, config: SimStationConfig, initial_q,
                   name="station") -> SimStation:
    """Builds the simulated station holding ``object_model`` at ``grasp`` with the arm starting
    at ``initial_q`` (8 MEASURED_JOINTS positions). Exports the ports of ``station.STATION_PORTS``
    plus the cheat ports ``X_GO`` and ``object_label``."""
    config.validate()
    if config.fidelity != "kinematic":
        raise ValueError(f"a scan of a held object needs station fidelity 'kinematic', not "
                         f"{config.fidelity!r} (the dynamic station serves pile episodes)")
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = MultibodyPlant(time_step=0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    hsr = add_hsr(plant)
    body = object_model.add_to_plant(plant, "held_object")
    plant.WeldFrames(plant.GetFrameByName(GRIPPER_FRAME, hsr), body.body_frame(), grasp.X_GO)
    plant.Finalize()

    cam = config.camera
    scene_graph.AddRenderer(cam.renderer_name, MakeRenderEngineVtk(RenderEngineVtkParams()))

    lower, upper, vmax = measured_joint_limits(plant, hsr)
    driver = builder.AddSystem(KinematicJointDriver(
        HsrCoupling(plant, hsr), lower=lower, upper=upper, velocity_limits=vmax,
        initial_q=initial_q, period_s=config.driver_period_s, joint_names=list(MEASURED_JOINTS)))
    driver.set_name("kinematic_driver")
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    builder.Connect(driver.plant_positions_output, to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(plant.get_source_id()))

    # The continuous RgbdSensor renders only when its output is evaluated, i.e. only for the
    # frames the depth filter takes during capture windows. Drake's ApplyCameraConfig would
    # add RgbdSensorDiscrete, whose zero-order hold renders every frame of the whole episode.
    color_camera, depth_camera = cam.MakeCameras()
    camera_body = plant.GetBodyByName(CAMERA_FRAME, hsr)
    sensor = builder.AddSystem(RgbdSensor(
        parent_id=plant.GetBodyFrameIdOrThrow(camera_body.index()),
        X_PB=RigidTransform(), color_camera=color_camera, depth_camera=depth_camera))
    sensor.set_name("head_rgbd")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    info = depth_camera.core().intrinsics()
    # The noise model re-applies the sensor's range limits after perturbing depths.
    noise_config = dc.replace(config.noise, min_depth_m=cam.z_near, max_depth_m=cam.z_far)
    noise = builder.AddSystem(DepthNoise(noise_config, info,
                                         scene_positions_size=plant.num_positions()))
    noise.set_name("depth_noise")
    builder.Connect(sensor.depth_image_32F_output_port(), noise.depth_image_input)
    if not config.render_every_frame:
        # The plant positions pose every geometry the camera sees (the held object is welded
        # to the hand), so an unchanged position vector means an unchanged render.
        builder.Connect(driver.plant_positions_output, noise.scene_positions_input)
    clock = builder.AddSystem(ClockStamp())

    ports.export_body_command_inputs(builder, driver.body_command_input)
    builder.ExportInput(driver.hand_command_input, ports.HAND_POSITION_COMMANDED)
    builder.ExportOutput(driver.state_output, ports.ARM_STATE_MEASURED)
    builder.ExportOutput(noise.get_output_port(0), ports.DEPTH_IMAGE)
    builder.ExportOutput(clock.get_output_port(0), ports.DEPTH_STAMP)
    x_go = builder.AddSystem(ConstantValueSource(AbstractValue.Make(grasp.X_GO)))
    builder.ExportOutput(x_go.get_output_port(0), ports.CHEAT_X_GO)
    label = builder.AddSystem(ConstantValueSource(AbstractValue.Make(object_model.spec)))
    builder.ExportOutput(label.get_output_port(0), ports.CHEAT_LABEL)
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name(name)
    return SimStation(diagram, plant, scene_graph, driver, sensor, noise, info, hsr)
