"""A second SceneGraph that holds only what the camera renders, posed from the plant's body
poses when -- and only when -- a camera renders.

Why: a SceneGraph updates the poses in *all* of its engines whenever any of its queries needs
fresh poses. The dynamic station's contact query runs at every plant step (2 ms), so with the
camera's VTK render engine in the plant's SceneGraph every step also moved every perception
actor in VTK: measured with ``perf`` on a resting robot (objects out of contact), 43% of the
time in ``Simulator.AdvanceTo`` went to ``GeometryState::FinalizePoseUpdate``, nearly all of it
in the render engine, against 1% for the proximity engine. The camera renders a few hundred
times per episode against ~10^5 steps. Drake 1.51 has no per-engine lazy pose update, so the
render engine lives here instead: a SceneGraph with copies of the plant SceneGraph's
perception geometries (same shapes, same poses in their bodies' frames, same perception
properties and render labels) on one frame per body, whose frame poses are the plant's body
poses, evaluated only when the RgbdSensor pulls its query object. A render is therefore the
same picture as one from the plant's SceneGraph (tests/test_render_scene.py compares them
pixel for pixel).
"""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.geometry import (FramePoseVector, GeometryFrame, GeometryInstance,
                              PerceptionProperties, SceneGraph)
from pydrake.systems.framework import LeafSystem


class BodyPosesToFramePoses(LeafSystem):
    """The render SceneGraph's frame poses from the plant's body poses.

    .. pydrake_system::

        name: BodyPosesToFramePoses
        input_ports:
        - body_poses
        output_ports:
        - frame_poses
    """

    def __init__(self, plant, frames: dict):
        """``frames``: {body index (int) of ``plant``: FrameId in the render SceneGraph}."""
        super().__init__()
        self._frames = sorted(frames.items())
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate())
        self.frame_poses_output = self.DeclareAbstractOutputPort(
            "frame_poses", lambda: AbstractValue.Make(FramePoseVector()), self._calc,
            prerequisites_of_calc={self.body_poses_input.ticket()})

    def _calc(self, context, output):
        poses = self.body_poses_input.Eval(context)
        out = output.get_mutable_value()
        out.clear()
        for body, frame in self._frames:
            out.set_value(frame, poses[body])


def add_render_scene(builder, plant, scene_graph, *, renderer_name: str, render_engine,
                     extra_bodies=(), name: str = "render_scene_graph"):
    """Adds to ``builder`` a SceneGraph holding copies of ``scene_graph``'s perception
    geometries (``plant``'s, finalized, registered on bodies or the world) and the render
    engine ``render_engine`` under ``renderer_name``, posed from ``plant``'s body poses.
    ``extra_bodies``: bodies that need a frame without perception geometry (a camera's parent
    body). Returns (render SceneGraph, {body index: FrameId}); connect an RgbdSensor to the
    render SceneGraph's query output and give it the camera body's FrameId as its parent."""
    render = builder.AddNamedSystem(name, SceneGraph())
    source = render.RegisterSource("plant_perception_copy")
    inspector = scene_graph.model_inspector()
    world_frame = inspector.world_frame_id()
    frames: dict = {}

    def frame_of(body) -> object:
        index = int(body.index())
        if index not in frames:
            frames[index] = render.RegisterFrame(
                source, GeometryFrame(f"{body.name()}@{int(body.model_instance())}"))
        return frames[index]

    for body in extra_bodies:
        frame_of(body)
    copied = 0
    for gid in inspector.GetAllGeometryIds():
        props = inspector.GetPerceptionProperties(gid)
        if props is None:
            continue
        instance = GeometryInstance(inspector.GetPoseInFrame(gid), inspector.GetShape(gid),
                                    inspector.GetName(gid))
        instance.set_perception_properties(PerceptionProperties(props))
        frame_id = inspector.GetFrameId(gid)
        if frame_id == world_frame:
            render.RegisterAnchoredGeometry(source, instance)
        else:
            render.RegisterGeometry(source, frame_of(plant.GetBodyFromFrameId(frame_id)),
                                    instance)
        copied += 1
    if copied == 0:
        raise ValueError("add_render_scene: the plant's SceneGraph has no perception "
                         "geometry to render")
    render.AddRenderer(renderer_name, render_engine)
    poses = builder.AddNamedSystem(f"{name}_poses", BodyPosesToFramePoses(plant, frames))
    builder.Connect(plant.get_body_poses_output_port(), poses.body_poses_input)
    builder.Connect(poses.frame_poses_output, render.get_source_pose_port(source))
    return render, frames
