"""station.render_scene: the camera's own SceneGraph renders what the plant's SceneGraph would,
pixel for pixel (depth and labels), for anchored and moving geometry, and refuses a plant with
nothing to render."""

import numpy as np
import pytest
from pydrake.geometry import (Box, ClippingRange, ColorRenderCamera, Cylinder, DepthRange,
                              DepthRenderCamera, MakeRenderEngineVtk, RenderCameraCore,
                              RenderEngineVtkParams, Sphere)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo

from kiip_drake.station.render_scene import add_render_scene


def _camera():
    core = RenderCameraCore("vtk", CameraInfo(160, 120, np.pi / 3), ClippingRange(0.05, 5.0),
                            RigidTransform())
    return DepthRenderCamera(core, DepthRange(0.1, 4.0))


def _scene():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.001), builder)
    inertia = SpatialInertia(0.1, np.zeros(3), UnitInertia.SolidSphere(0.05))
    box = plant.AddRigidBody("box", inertia)
    cam = plant.AddRigidBody("camera", inertia)
    plant.RegisterVisualGeometry(box, RigidTransform([0.0, 0.02, 0.0]), Box(0.1, 0.2, 0.05),
                                 "box_visual", np.array([1.0, 0.0, 0.0, 1.0]))
    plant.RegisterVisualGeometry(box, RigidTransform([0.05, 0.0, 0.04]),
                                 Cylinder(0.01, 0.02), "stud", np.array([0.0, 1.0, 0.0, 1.0]))
    plant.RegisterVisualGeometry(plant.world_body(), RigidTransform([0.3, 0.1, 0.0]),
                                 Sphere(0.08), "anchored", np.array([0.0, 0.0, 1.0, 1.0]))
    plant.WeldFrames(plant.world_frame(), cam.body_frame(),
                     RigidTransform(RollPitchYaw(np.pi, 0.0, 0.0), [0.1, 0.0, 1.0]))
    plant.Finalize()
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    render, frames = add_render_scene(
        builder, plant, scene_graph, renderer_name="vtk",
        render_engine=MakeRenderEngineVtk(RenderEngineVtkParams()), extra_bodies=[cam])
    diagram = builder.Build()
    return diagram, plant, scene_graph, render, frames, box, cam


def _render(graph, context, frame_id):
    camera = _camera()
    q = graph.get_query_output_port().Eval(graph.GetMyContextFromRoot(context))
    depth = q.RenderDepthImage(camera, frame_id, RigidTransform())
    labels = q.RenderLabelImage(ColorRenderCamera(camera.core()), frame_id, RigidTransform())
    return np.array(depth.data, copy=True), np.array(labels.data, copy=True)


def test_the_render_copy_gives_the_plant_scene_graphs_pictures_as_bodies_move():
    diagram, plant, scene_graph, render, frames, box, cam = _scene()
    assert sorted(frames) == sorted([int(box.index()), int(cam.index())])
    context = diagram.CreateDefaultContext()
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    pictures = []
    for X in (RigidTransform([0.0, 0.0, 0.2]),
              RigidTransform(RollPitchYaw(0.3, -0.2, 1.0), [0.15, -0.1, 0.35])):
        plant.SetFreeBodyPose(plant_ctx, box, X)
        ref = _render(scene_graph, context, plant.GetBodyFrameIdOrThrow(cam.index()))
        got = _render(render, context, frames[int(cam.index())])
        for a, b in zip(ref, got):
            np.testing.assert_array_equal(a, b)
        pictures.append(got[0])
        finite = np.isfinite(got[0]) & (got[0] > 0) & (got[0] < 4.0)
        assert finite.sum() > 500                    # the box, the stud and the sphere
    assert not np.array_equal(pictures[0], pictures[1])   # the box moved in the picture


def test_a_plant_without_perception_geometry_is_refused():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.001), builder)
    plant.Finalize()
    with pytest.raises(ValueError, match="no perception geometry to render"):
        add_render_scene(builder, plant, scene_graph, renderer_name="vtk",
                         render_engine=MakeRenderEngineVtk(RenderEngineVtkParams()))
