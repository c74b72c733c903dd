"""Meshcat views of a KIIP scan: the robot, the head camera's frustum and depth, every view's
cloud, the voxel grid as it grows, the gripper frame and the classifier's label.

Reusable by every command that runs a KIIP Diagram (``kiip scan``; ``kiip run`` and
``kiip demo`` use it for each scan of an episode through ``viz.episode_meshcat``)::

    from kiip_drake.viz.scan_meshcat import KiipMeshcat, start_meshcat
    meshcat = start_meshcat()                      # binds 127.0.0.1 only; prints nothing
    viz = KiipMeshcat(meshcat)
    scan = build_sim_scan(..., add_systems=viz.add_to_builder)
    viz.start_recording()                          # optional: for an HTML replay
    result = run_scan(scan)
    viz.stop_recording()
    viz.save_html("scan.html")                     # self-contained; replays without a server

For a Diagram built without ``build_sim_scan`` (``kiip run``, the hardware backends), call
``viz.add_to_builder(builder, systems, protocol=protocol, camera_info=camera_info)`` after
``scan.AddKiipSystems`` and before ``builder.Build()``; the command-line options are
``kiip_drake.viz.add_meshcat_arguments`` + ``session_from_args`` (see ``kiip_drake.viz``).

``add_to_builder`` takes the handles that ``scan.AddKiipSystems`` returned and adds

* a Drake ``MeshcatVisualizer`` of the robot and the held object: on the station's exported
  ``query_object`` port when it has one (the simulated station), otherwise on a SceneGraph of
  the HSR model posed from ``arm.state_measured`` (``AddRobotFromMeasuredState``: any backend);
* a ``KiipScanVisualizer`` (a LeafSystem whose only events are publish events) for the KIIP
  content.

Meshcat scene paths (all under ``/kiip``; the robot is under ``/drake/robot``):

* ``/kiip/camera`` at X_WC: ``frustum`` (lines to 0.5 m, the sensor's minimum range, and to
  ``frustum_depth_m``), ``live_depth`` (the raw depth frame, every ``live_depth_stride`` pixels,
  coloured by depth; live page only), ``views/NN`` (each view's median-depth cloud, cloud_C).
* ``/kiip/gripper`` at X_WG (from the perception kinematics at the measured joints): ``triad``,
  ``crop_box`` and ``grid/NN`` (the grid after view NN at its place on the hand).
* ``/kiip/inspect``: a fixed frame beside the robot, turned to the viewer, showing G-frame
  content magnified ``inspect_scale`` times: ``clouds/views/NN`` (each pose's gripper-frame
  cloud, one colour per pose; left), ``grid/voxels/NN`` (the grid after view NN as cubes
  coloured by point count; right), each with the crop ``box`` and a ``triad`` of G, and
  ``label/NN`` (the classifier's label and confidence as a billboard; on the live page also
  one slider per class showing its probability).

Objects that belong to one view are separate paths whose ``visible`` property is recorded at
the view's time (Meshcat animations can switch visibility but cannot replace objects), so the
HTML replay shows the grid growing view by view.
"""

from __future__ import annotations

import dataclasses as dc
import math
import tempfile
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (Cylinder, Mesh, Meshcat, MeshcatParams, MeshcatVisualizer,
                              MeshcatVisualizerParams, Rgba, SceneGraph)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake import station as ports
from kiip_drake.robot import (CAMERA_FRAME, GRIPPER_FRAME, HsrCoupling, HsrKinematics,
                              add_hsr)
from kiip_drake.systems.joint_state import NUM_MEASURED, STATE_SIZE, split_state

ROOT = "/kiip"
ROBOT_PREFIX = "robot"     # MeshcatVisualizer prefix: the robot is under /drake/robot


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server bound to the loopback interface only (``host="localhost"``). ``port``
    None lets Drake pick the first free port from 7000. ``meshcat.web_url()`` is its URL."""
    return Meshcat(MeshcatParams(host="localhost", port=port, show_stats_plot=False))


@dc.dataclass
class MeshcatScanConfig:
    """What ``KiipMeshcat`` draws and how often. Units are in the field names."""

    # Period of the moving content (robot, gripper and camera frames), s; also the recording's
    # frame period.
    publish_period_s: float = 1.0 / 20.0
    # Period of the live raw-depth cloud, s (0 disables it; each one renders a depth frame).
    live_depth_period_s: float = 0.25
    live_depth_stride: int = 4
    # Every this many points of each view's camera-frame cloud are drawn (HTML size).
    view_cloud_stride: int = 2
    # Draw each view's camera-frame cloud at the camera (``kiip run`` does not: its views hold
    # the table and the floor).
    view_clouds_at_camera: bool = True
    frustum_depth_m: float = 0.8
    # The inspection frame: its origin in W (it turns to face the viewer), and the
    # magnification of the G-frame content shown there (the views' clouds on its left, the
    # grid on its right).
    inspect_origin_W: list[float] = dc.field(default_factory=lambda: [0.4, 0.5, 0.78])
    inspect_scale: float = 3.5
    # Viewer camera (position and target in W) for the live page and the HTML.
    viewer_position_W: list[float] = dc.field(default_factory=lambda: [1.3, -0.3, 1.15])
    viewer_target_W: list[float] = dc.field(default_factory=lambda: [0.4, 0.2, 0.68])
    # Hide Meshcat's floor grid and axes (clearer pictures).
    hide_grid_and_axes: bool = True

    def validate(self):
        if not 1e-3 <= self.publish_period_s <= 1.0:
            raise ValueError(f"publish_period_s={self.publish_period_s} must be in [0.001, 1] s")
        if self.live_depth_period_s < 0:
            raise ValueError("live_depth_period_s must be >= 0 (0 disables the live cloud)")
        if self.live_depth_stride < 1 or self.view_cloud_stride < 1 or self.inspect_scale <= 0:
            raise ValueError("live_depth_stride and view_cloud_stride must be >= 1 and "
                             "inspect_scale > 0")


# ----------------------------------------------------------------------------- drawing helpers

def _colormap(name: str, values: np.ndarray) -> np.ndarray:
    """(N,) values in [0, 1] -> (3, N) RGB in [0, 1] with a matplotlib colormap."""
    from matplotlib import colormaps
    return np.asarray(colormaps[name](np.clip(values, 0.0, 1.0)))[:, :3].T


def count_colors(counts: np.ndarray, max_count: float | None = None) -> np.ndarray:
    """(3, N) viridis colours of voxel point counts, linear from 0 to ``max_count`` (default:
    the 95th percentile of ``counts``): dark blue = few points, yellow = many."""
    counts = np.asarray(counts, float)
    if max_count is None:
        max_count = float(np.percentile(counts, 95)) if counts.size else 1.0
    return _colormap("viridis", counts / max(float(max_count), 1.0))


def voxel_centres(counts: np.ndarray, grid_origin_G, voxel_size_m: float,
                  min_points: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Centres (M, 3) in G of the voxels holding >= ``min_points`` points, and their counts
    (M,), following docs/DESIGN.md's indexing (centre = origin + (ijk + 0.5) * voxel)."""
    counts = np.asarray(counts)
    ijk = np.argwhere(counts >= min_points)
    centres = np.asarray(grid_origin_G, float) + (ijk + 0.5) * float(voxel_size_m)
    return centres, counts[tuple(ijk.T)]


def make_cloud(p: np.ndarray, rgb: np.ndarray | None = None) -> PointCloud:
    """A PointCloud of points (N, 3), with colours (3, N) in [0, 1] when given."""
    p = np.asarray(p, float).reshape(-1, 3)
    fields = BaseField.kXYZs | BaseField.kRGBs if rgb is not None else BaseField.kXYZs
    cloud = PointCloud(len(p), Fields(fields))
    if len(p):
        cloud.mutable_xyzs()[:] = p.T
        if rgb is not None:
            cloud.mutable_rgbs()[:] = np.clip(np.asarray(rgb) * 255.0, 0, 255).astype(np.uint8)
    return cloud


def depth_to_points_C(depth: np.ndarray, camera_info, stride: int = 1) -> np.ndarray:
    """Points (N, 3) in the camera frame C of a depth image (h, w) in metres, every ``stride``
    pixels; pixels without depth (0, NaN, inf) are dropped."""
    d = np.asarray(depth, float)[::stride, ::stride]
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    ok = np.isfinite(d) & (d > 0)
    z = d[ok]
    x = (u[ok] - camera_info.center_x()) / camera_info.focal_x() * z
    y = (v[ok] - camera_info.center_y()) / camera_info.focal_y() * z
    return np.stack([x, y, z], 1)


def box_edges(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(3, 12) start and end points of the edges of the axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if bin(a ^ b).count("1") == 1]
    return corners[[a for a, _ in pairs]].T, corners[[b for _, b in pairs]].T


def frustum_edges(camera_info, depths) -> tuple[np.ndarray, np.ndarray]:
    """(3, n) segments in C of the camera's view pyramid: rays from the optical centre to the
    image corners at the largest depth, and the image rectangle at each depth."""
    w, h = camera_info.width(), camera_info.height()
    fx, fy, cx, cy = (camera_info.focal_x(), camera_info.focal_y(), camera_info.center_x(),
                      camera_info.center_y())

    def corners(d):
        return np.array([[(u - cx) / fx * d, (v - cy) / fy * d, d]
                         for u, v in ((0, 0), (w, 0), (w, h), (0, h))])
    starts, ends = [], []
    far = corners(max(depths))
    for c in far:
        starts.append(np.zeros(3))
        ends.append(c)
    for d in depths:
        c = corners(d)
        for k in range(4):
            starts.append(c[k])
            ends.append(c[(k + 1) % 4])
    return np.array(starts).T, np.array(ends).T


def set_triad(meshcat: Meshcat, path: str, length: float = 0.05, radius: float = 0.002,
              opacity: float = 1.0):
    """A red-green-blue (x-y-z) frame triad at ``path`` (like Drake's AddMeshcatTriad)."""
    for axis, rgb, R in (("x", (1, 0, 0), RotationMatrix.MakeYRotation(math.pi / 2)),
                         ("y", (0, 1, 0), RotationMatrix.MakeXRotation(-math.pi / 2)),
                         ("z", (0, 0, 1), RotationMatrix())):
        meshcat.SetObject(f"{path}/{axis}", Cylinder(radius, length), Rgba(*rgb, opacity))
        meshcat.SetTransform(f"{path}/{axis}",
                             RigidTransform(R, R.col(2) * (length / 2.0)))


def write_label_mesh(text: str, directory: Path, stem: str, height_m: float = 0.05,
                     fg=(20, 20, 20), bg=(255, 255, 255, 235)) -> Path:
    """Writes ``stem``.obj/.mtl/.png: a quad of height ``height_m`` in the y-z plane facing +x
    (text reads left to right along +y, up is +z) textured with ``text``. Returns the .obj."""
    from matplotlib import font_manager
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 56)
    lines = text.split("\n")
    probe = ImageDraw.Draw(Image.new("RGBA", (8, 8)))
    widths = [probe.textbbox((0, 0), line, font=font)[2] for line in lines]
    w_px, h_px = max(widths) + 40, 70 * len(lines) + 30
    image = Image.new("RGBA", (w_px, h_px), bg)
    draw = ImageDraw.Draw(image)
    for k, line in enumerate(lines):
        draw.text((20, 15 + 70 * k), line, fill=fg, font=font)
    directory = Path(directory)
    image.save(directory / f"{stem}.png")
    half_w = 0.5 * height_m * w_px / h_px
    (directory / f"{stem}.mtl").write_text(
        f"newmtl label\nKa 1 1 1\nKd 1 1 1\nmap_Kd {stem}.png\n")
    obj = directory / f"{stem}.obj"
    obj.write_text(
        f"mtllib {stem}.mtl\n"
        f"v 0 {-half_w} 0\nv 0 {half_w} 0\nv 0 {half_w} {height_m}\nv 0 {-half_w} {height_m}\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 1 0 0\nusemtl label\n"
        "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    return obj


# ------------------------------------------------------------------------ robot from the state

class _MeasuredToPlantPositions(LeafSystem):
    """arm.state_measured (17) -> the full position vector of an HSR plant (couplings applied)."""

    def __init__(self, coupling: HsrCoupling):
        super().__init__()
        self._coupling = coupling
        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.DeclareVectorOutputPort("plant_positions", coupling.num_positions, self._calc)

    def _calc(self, context, output):
        q, _, _ = split_state(self.state_input.Eval(context))
        lo, hi = self._coupling.q_lower, self._coupling.q_upper
        output.SetFromVector(self._coupling.full_positions(np.clip(q, lo, hi)))


def AddRobotFromMeasuredState(builder, state_port):
    """Adds a SceneGraph holding the HSR model (models/hsr.urdf) posed at the measured joint
    positions of ``state_port`` (an ``arm.state_measured`` output) and returns its query_object
    output port: a robot picture for station backends that have no SceneGraph (hardware). The
    plant is used only for its geometry; it is not a system of the Diagram."""
    scene_graph = builder.AddNamedSystem("viz_scene_graph", SceneGraph())
    plant = MultibodyPlant(time_step=0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    hsr = add_hsr(plant)
    plant.Finalize()
    to_q = builder.AddNamedSystem("viz_measured_to_q",
                                  _MeasuredToPlantPositions(HsrCoupling(plant, hsr)))
    to_pose = builder.AddNamedSystem("viz_to_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(state_port, to_q.state_input)
    builder.Connect(to_q.get_output_port(), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(),
                    scene_graph.get_source_pose_port(plant.get_source_id()))
    return scene_graph.get_query_output_port()


# ------------------------------------------------------------------------ the KIIP visualizer

class KiipScanVisualizer(LeafSystem):
    """Draws a KIIP scan in Meshcat: the camera's frustum and depth, each view's cloud in the
    camera frame and in the gripper frame, the voxel grid after each view (voxel centres
    coloured by point count), the gripper frame, and the label with its confidence.

    .. pydrake_system::

        name: KiipScanVisualizer
        input_ports:
        - state_measured
        - depth_image_32f (optional)
        - view_cloud_C
        - view_cloud_G
        - view_joint_positions
        - counts
        - views_integrated
        - label (optional)
        - probabilities (optional)

    It has no outputs and no state; everything it does is in publish events:

    * initialization: deletes ``/kiip`` and draws the static content (frustum, crop boxes,
      triads, the viewer camera);
    * every ``publish_period_s``: sets X_WC and X_WG (from ``kinematics`` at the measured joint
      positions of ``state_measured``, as the perception systems compute them);
    * every ``live_depth_period_s`` (when > 0 and ``depth_image_32f`` is connected): the raw
      depth frame as a cloud in C;
    * every step: when ``views_integrated`` (VoxelAccumulator) has grown, draws the new view:
      ``view_cloud_C`` (DepthImageToPointCloud of the view's median image) at the camera,
      ``view_cloud_G`` (GripperFrameCropper) in the inspection frame, the grid of ``counts``,
      and, when connected, ``label`` and ``probabilities`` (Classifier). Each is recorded as
      visible from this view's time (and the grid, camera cloud and label hidden again at the
      next view). When it went down (a new scan in the same Diagram), the views are cleared.

    Like Drake's MeshcatVisualizer it remembers in Python (not in the Context) what it has sent
    to Meshcat, so one instance serves one simulation at a time. ``camera_info`` gives the
    frustum and live-cloud geometry; grid geometry comes from the protocol's values.
    """

    def __init__(self, meshcat: Meshcat, *, camera_info, grid_origin_G, voxel_size_m,
                 grid_size, min_points, crop_min_G, crop_max_G, class_names=None,
                 kinematics=None, config: MeshcatScanConfig | None = None):
        super().__init__()
        self._meshcat = meshcat
        self._config = config or MeshcatScanConfig()
        self._config.validate()
        self._info = camera_info
        self._origin = np.asarray(grid_origin_G, float)
        self._voxel = float(voxel_size_m)
        self._n = int(grid_size)
        self._min_points = int(min_points)
        self._crop = (np.asarray(crop_min_G, float), np.asarray(crop_max_G, float))
        self._class_names = list(class_names) if class_names is not None else None
        self._kin = kinematics or HsrKinematics()
        # The Meshcat path of everything drawn (ROOT); it may be changed between simulations
        # (``kiip run`` draws each scan of an episode under a path of its own).
        self.root = ROOT
        self._tmp = tempfile.TemporaryDirectory(prefix="kiip_meshcat_")

        self.state_input = self.DeclareVectorInputPort("state_measured", STATE_SIZE)
        self.depth_input = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(ImageDepth32F()))
        self.view_cloud_C_input = self.DeclareAbstractInputPort(
            "view_cloud_C", AbstractValue.Make(PointCloud()))
        self.view_cloud_G_input = self.DeclareAbstractInputPort(
            "view_cloud_G", AbstractValue.Make(PointCloud()))
        self.view_q_input = self.DeclareVectorInputPort("view_joint_positions", NUM_MEASURED)
        self.counts_input = self.DeclareAbstractInputPort(
            "counts", AbstractValue.Make(np.zeros((self._n,) * 3, np.int32)))
        self.views_input = self.DeclareVectorInputPort("views_integrated", 1)
        self.label_input = self.DeclareAbstractInputPort("label", AbstractValue.Make(""))
        k = len(self._class_names) if self._class_names else 1
        self.probabilities_input = self.DeclareVectorInputPort("probabilities", k)

        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(self._config.publish_period_s, 0.0, self._publish_frames)
        if self._config.live_depth_period_s > 0:
            self.DeclarePeriodicPublishEvent(self._config.live_depth_period_s, 0.0,
                                             self._publish_live_depth)
        self.DeclarePerStepPublishEvent(self._publish_views)
        # What has been sent to Meshcat (see the class docstring).
        self._drawn = 0
        self._view_times: list[float] = []
        self._last_time = 0.0

    # -- public read-only facts (tests, tools) --
    @property
    def views_drawn(self) -> int:
        return self._drawn

    @property
    def view_times(self) -> list[float]:
        return list(self._view_times)

    @property
    def last_time(self) -> float:
        return self._last_time

    def inspect_pose(self) -> RigidTransform:
        """X_W(inspect): the inspection frame, turned to face the viewer camera (yaw only)."""
        c = self._config
        d = np.asarray(c.viewer_position_W, float) - np.asarray(c.inspect_origin_W, float)
        # Rotate so that the frame's +x (the label's normal) points at the viewer.
        return RigidTransform(RollPitchYaw(0, 0, math.atan2(d[1], d[0])), c.inspect_origin_W)

    # -- events --
    def _initialize(self, context):
        m, c = self._meshcat, self._config
        m.Delete(self.root)
        self._drawn, self._view_times, self._last_time = 0, [], context.get_time()
        if c.hide_grid_and_axes:
            m.SetProperty("/Grid", "visible", False)
            m.SetProperty("/Axes", "visible", False)
        m.SetCameraPose(np.asarray(c.viewer_position_W, float),
                        np.asarray(c.viewer_target_W, float))
        start, end = frustum_edges(self._info, [0.5, c.frustum_depth_m])
        m.SetLineSegments(f"{self.root}/camera/frustum", start, end, 1.0, Rgba(0.2, 0.4, 0.9, 0.7))
        set_triad(m, f"{self.root}/camera/triad", 0.06, 0.002)
        set_triad(m, f"{self.root}/gripper/triad", 0.08, 0.0025)
        start, end = box_edges(*self._crop)
        m.SetLineSegments(f"{self.root}/gripper/crop_box", start, end, 1.5, Rgba(0.9, 0.5, 0.1, 1))
        s = c.inspect_scale
        gap = 0.07 * s
        m.SetTransform(f"{self.root}/inspect", self.inspect_pose())
        for sub, y in (("clouds", -gap), ("grid", gap)):
            m.SetTransform(f"{self.root}/inspect/{sub}", RigidTransform([0.0, y, 0.0]))
            m.SetLineSegments(f"{self.root}/inspect/{sub}/box", start * s, end * s, 1.5,
                              Rgba(0.3, 0.3, 0.3, 1))
            set_triad(m, f"{self.root}/inspect/{sub}/triad", 0.02 * s, 0.0008 * s)
        self._publish_frames(context)

    def _publish_frames(self, context):
        t = context.get_time()
        self._last_time = max(self._last_time, t)
        q, _, _ = split_state(self.state_input.Eval(context))
        self._kin.set_measured(np.clip(q, self._kin.coupling.q_lower, self._kin.coupling.q_upper))
        r = self.root
        self._meshcat.SetTransform(f"{r}/camera", self._kin.X_AB("world", CAMERA_FRAME), t)
        self._meshcat.SetTransform(f"{r}/gripper", self._kin.X_AB("world", GRIPPER_FRAME), t)

    def _publish_live_depth(self, context):
        if not self.depth_input.HasValue(context):
            return
        image = self.depth_input.Eval(context)
        if image.width() == 0:
            return
        p_C = depth_to_points_C(image.data[:, :, 0], self._info, self._config.live_depth_stride)
        z = p_C[:, 2]
        rgb = _colormap("turbo", (z - 0.5) / 1.0) if len(z) else None
        self._meshcat.SetObject(f"{self.root}/camera/live_depth", make_cloud(p_C, rgb), 0.003,
                                Rgba(0.2, 0.6, 1.0, 1))

    def _publish_views(self, context):
        views = int(self.views_input.Eval(context)[0])
        if views == self._drawn:
            return
        m = self._meshcat
        if views < self._drawn:            # a new scan in the same Diagram
            for sub in ("camera/views", "gripper/grid", "inspect/grid/voxels",
                        "inspect/clouds/views", "inspect/label"):
                m.Delete(f"{self.root}/{sub}")
            self._drawn, self._view_times = 0, []
            if views == 0:
                return
        t = context.get_time()
        self._last_time = max(self._last_time, t)
        k = views - 1
        name = f"{k:02d}"
        s = self._config.inspect_scale
        previous = f"{k - 1:02d}" if k > 0 and self._drawn == views - 1 else None

        def show(path):
            m.SetProperty(path, "visible", False, 0.0)
            m.SetProperty(path, "visible", True, t)

        # This view's median-depth cloud, at the camera.
        if self._config.view_clouds_at_camera:
            cloud_C = self.view_cloud_C_input.Eval(context)
            xyz = cloud_C.xyzs()
            p_C = xyz[:, np.isfinite(xyz[2])].T[::self._config.view_cloud_stride]
            m.SetObject(f"{self.root}/camera/views/{name}", make_cloud(p_C), 0.001,
                        Rgba(0.85, 0.1, 0.6, 1))
        # This view's gripper-frame cloud, magnified in the inspection frame.
        p_G = self.view_cloud_G_input.Eval(context).xyzs().T
        color = _colormap("tab20", np.array([(k % 20 + 0.5) / 20.0]))[:, 0]
        m.SetObject(f"{self.root}/inspect/clouds/views/{name}", make_cloud(p_G * s), 0.0025 * s,
                    Rgba(*color, 1))
        # The grid so far: voxel centres on the hand, voxel cubes in the inspection frame.
        counts = np.asarray(self.counts_input.Eval(context))
        centres, c = voxel_centres(counts, self._origin, self._voxel, self._min_points)
        rgb = count_colors(c) if len(c) else None
        m.SetObject(f"{self.root}/gripper/grid/{name}", make_cloud(centres, rgb), self._voxel,
                    Rgba(0.2, 0.2, 0.8, 1))
        vertices, faces, colours = voxel_mesh(counts, self._origin, self._voxel,
                                              self._min_points, s)
        m.Delete(f"{self.root}/inspect/grid/voxels/{name}")
        if faces.shape[1]:
            m.SetTriangleColorMesh(f"{self.root}/inspect/grid/voxels/{name}", vertices, faces,
                                   colours)
        paths = [f"{self.root}/{sub}/{name}" for sub in ("camera/views", "gripper/grid",
                                                         "inspect/grid/voxels",
                                                         "inspect/clouds/views")]
        # The classifier's answer.
        if self._class_names is not None and self.label_input.HasValue(context):
            label = self.label_input.Eval(context)
            p = np.asarray(self.probabilities_input.Eval(context))
            text = (f"{label}  {100 * p.max():.0f}%" if label else "(empty grid)")
            obj = write_label_mesh(f"{text}\nafter {views} view{'s' if views > 1 else ''}",
                                   Path(self._tmp.name),
                                   f"label_{name}", height_m=0.035 * s)
            m.SetObject(f"{self.root}/inspect/label/{name}", Mesh(str(obj)), Rgba(1, 1, 1, 1))
            m.SetTransform(f"{self.root}/inspect/label/{name}",
                           RigidTransform([0.0, 0.0, (self._crop[1][2] + 0.015) * s]))
            paths.append(f"{self.root}/inspect/label/{name}")
            for cls, value in zip(self._class_names, p):
                slider = f"P({cls})"
                if slider not in m.GetSliderNames():
                    m.AddSlider(slider, 0.0, 1.0, 0.01, float(value))
                m.SetSliderValue(slider, float(value))
        for path in paths:
            show(path)
        if previous is not None:
            for sub in ("camera/views", "gripper/grid", "inspect/grid/voxels",
                        "inspect/label"):
                if m.HasPath(f"{self.root}/{sub}/{previous}"):
                    m.SetProperty(f"{self.root}/{sub}/{previous}", "visible", False, t)
        self._drawn = views
        self._view_times.append(t)


# ------------------------------------------------------------------------ the reusable helper

class KiipMeshcat:
    """The Meshcat view of a KIIP Diagram: add it to a builder (``add_to_builder``), run, and
    optionally record the run for a self-contained HTML replay (``start_recording``,
    ``stop_recording``, ``save_html``). See the module docstring."""

    def __init__(self, meshcat: Meshcat | None = None, config: MeshcatScanConfig | None = None,
                 *, show_robot: bool = True):
        self.meshcat = meshcat or start_meshcat()
        self.config = config or MeshcatScanConfig()
        self.config.validate()
        self.show_robot = show_robot
        self.visualizer: KiipScanVisualizer | None = None
        self.robot_visualizer: MeshcatVisualizer | None = None
        self._recording = False

    @property
    def url(self) -> str:
        return self.meshcat.web_url()

    def add_to_builder(self, builder, systems, *, protocol, camera_info) -> KiipScanVisualizer:
        """Adds the visualizers to ``builder`` (before Build) for ``systems`` (the KiipSystems
        that ``scan.AddKiipSystems`` returned for ``protocol`` and the head camera's
        ``camera_info``). Its signature fits ``build_sim_scan(add_systems=...)``."""
        s = systems
        station = s.station
        c = self.config
        if self.show_robot:
            if station.HasOutputPort("query_object"):
                query = station.GetOutputPort("query_object")
            else:
                query = AddRobotFromMeasuredState(
                    builder, station.GetOutputPort(ports.ARM_STATE_MEASURED))
            self.robot_visualizer = MeshcatVisualizer.AddToBuilder(
                builder, query, self.meshcat,
                MeshcatVisualizerParams(publish_period=c.publish_period_s,
                                        prefix=ROBOT_PREFIX))
        classifier = s.classifier
        viz = KiipScanVisualizer(
            self.meshcat, camera_info=camera_info, grid_origin_G=protocol.grid_origin_G,
            voxel_size_m=protocol.voxel_size_m, grid_size=protocol.grid_size,
            min_points=protocol.occupancy_min_points, crop_min_G=protocol.crop_min_G,
            crop_max_G=protocol.crop_max_G,
            class_names=classifier.class_names if classifier is not None else None,
            config=c)
        builder.AddNamedSystem("kiip_meshcat", viz)
        builder.Connect(station.GetOutputPort(ports.ARM_STATE_MEASURED), viz.state_input)
        if c.live_depth_period_s > 0:
            builder.Connect(station.GetOutputPort(ports.DEPTH_IMAGE), viz.depth_input)
        builder.Connect(s.to_cloud.point_cloud_output_port(), viz.view_cloud_C_input)
        builder.Connect(s.cropper.cloud_output, viz.view_cloud_G_input)
        builder.Connect(s.median_filter.joint_positions_output, viz.view_q_input)
        builder.Connect(s.accumulator.counts_output, viz.counts_input)
        builder.Connect(s.accumulator.views_integrated_output, viz.views_input)
        if classifier is not None:
            builder.Connect(classifier.label_output, viz.label_input)
            builder.Connect(classifier.probabilities_output, viz.probabilities_input)
        self.visualizer = viz
        return viz

    def start_recording(self):
        """Records every transform and visibility change from now on (sim time) for
        ``save_html``. Call before the simulation starts."""
        self.meshcat.DeleteRecording()      # a fresh recording, not merged with an old one
        self.meshcat.StartRecording(1.0 / self.config.publish_period_s, True)
        self._recording = True

    def stop_recording(self):
        """Stops recording and sends the recording to the connected browsers as an animation
        that plays once and stays at its last frame."""
        if not self._recording:
            return
        self.meshcat.StopRecording()
        self._recording = False
        anim = self.meshcat.get_mutable_recording()
        anim.set_loop_mode(anim.LoopMode.kLoopOnce)
        anim.set_clamp_when_finished(True)
        anim.set_autoplay(True)
        # The live raw-depth cloud is not part of the replay (objects can't be animated).
        root = self.visualizer.root if self.visualizer is not None else ROOT
        live = f"{root}/camera/live_depth"
        if self.meshcat.HasPath(live):
            self.meshcat.SetProperty(live, "visible", False, 0.0)
        self.meshcat.PublishRecording()

    def static_html(self) -> str:
        """The scene (and the recording, when one was published) as one self-contained HTML
        page that needs no server (Meshcat.StaticHtml)."""
        return self.meshcat.StaticHtml()

    def save_html(self, path) -> Path:
        """Writes ``static_html()`` to ``path`` (directories created). Returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.static_html(), encoding="utf-8")
        return path



def voxel_mesh(counts: np.ndarray, grid_origin_G, voxel_size_m: float, min_points: int = 1,
               scale: float = 1.0, max_count: float | None = None):
    """A triangle mesh of the voxels holding >= ``min_points`` points: only faces between an
    occupied voxel and an empty one (or the grid's edge) are kept (``plots.voxel_quads``).
    Returns (vertices (3, N), faces (3, M) int32, colours (3, N)) in G (times ``scale``); each
    voxel is coloured by its count (``count_colors``) and each face shaded by its direction, so
    that the unlit mesh still reads as 3D."""
    from kiip_drake.plots import FACE_SHADE, voxel_quads
    counts = np.asarray(counts)
    occ = counts >= min_points
    if not occ.any():
        return np.zeros((3, 0)), np.zeros((3, 0), np.int32), np.zeros((3, 0))
    quads, ijk, direction = voxel_quads(occ)
    colour = count_colors(counts[tuple(ijk.T)], max_count) * FACE_SHADE[direction]
    p = (np.asarray(grid_origin_G, float) + quads.reshape(-1, 3) * voxel_size_m) * scale
    k = np.arange(len(quads))[:, None] * 4
    faces = np.concatenate([np.hstack([k, k + 1, k + 2]), np.hstack([k, k + 2, k + 3])])
    return p.T, faces.T.astype(np.int32), np.clip(np.repeat(colour, 4, axis=1), 0, 1)


# ------------------------------------------------------------------------ command-line session

class MeshcatSession:
    """What a command's ``--meshcat`` / ``--html`` options ask for (see
    ``kiip_drake.viz.add_meshcat_arguments``). ``add_systems`` is None and ``running()`` does
    nothing when neither was given, so callers need no branches."""

    def __init__(self, viz: KiipMeshcat | None = None, *, html: Path | None = None,
                 realtime_rate: float = 0.0, keep_open_s: float | None = 0.0,
                 live: bool = False, out=None):
        import sys
        self.viz = viz
        self.html = Path(html) if html else None
        self.realtime_rate = float(realtime_rate)
        self.keep_open_s = keep_open_s
        self.live = live
        self._out = out or sys.stdout

    @property
    def add_systems(self):
        return self.viz.add_to_builder if self.viz is not None else None

    def running(self):
        """A context manager around the simulation: records when ``--html`` was given, then
        writes the HTML."""
        import contextlib

        @contextlib.contextmanager
        def run():
            if self.viz is None:
                yield self
                return
            if self.html:
                self.viz.start_recording()
            try:
                yield self
            finally:
                if self.html:
                    self.viz.stop_recording()
                    out = self.viz.save_html(self.html)
                    print(f"wrote {out} (Meshcat replay; open it in a browser)", file=self._out)
        return run()

    def hold(self):
        """With ``--meshcat``: keeps the process (and so the page) up as ``--keep-open`` says;
        call it after the command has printed its results. Does nothing otherwise."""
        import sys
        import time
        if self.viz is None or not self.live:
            return
        wait = self.keep_open_s
        if wait is None:
            if not sys.stdin or not sys.stdin.isatty():
                return
            print(f"Meshcat is serving {self.viz.url}; press Enter to exit", file=self._out,
                  flush=True)
            try:
                sys.stdin.readline()
            except (KeyboardInterrupt, EOFError):
                pass
        elif wait > 0:
            print(f"Meshcat is serving {self.viz.url} for {wait:g} s", file=self._out,
                  flush=True)
            try:
                time.sleep(wait)
            except KeyboardInterrupt:
                pass


def meshcat_from_args(args, out=None):
    """(meshcat or None, live, html path or None, realtime rate, out stream) from
    ``add_meshcat_arguments``' options: Meshcat is started (and its URL printed when live) only
    for --meshcat or --html. Raises ValueError for a bad rate or a port that cannot be bound."""
    import sys
    out = out or sys.stdout
    live = bool(getattr(args, "meshcat", False))
    html = getattr(args, "html", None)
    rate = getattr(args, "realtime_rate", None)
    if rate is not None and rate < 0:
        raise ValueError(f"--realtime-rate {rate} must be >= 0")
    if not live and html is None:
        return None, False, None, rate or 0.0, out
    try:
        meshcat = start_meshcat(getattr(args, "meshcat_port", None))
    except RuntimeError as e:
        raise ValueError(f"cannot start Meshcat: {e}") from e
    if live:
        print(f"Meshcat: {meshcat.web_url()}", file=out, flush=True)
    if rate is None:
        rate = 1.0 if live else 0.0
    return meshcat, live, html, rate, out


def session_from_args(args, out=None) -> MeshcatSession:
    """The MeshcatSession of ``add_meshcat_arguments``' options; prints the URL when live.
    Raises ValueError for a bad rate or a port that cannot be bound."""
    meshcat, live, html, rate, out = meshcat_from_args(args, out)
    if meshcat is None:
        return MeshcatSession(realtime_rate=rate, out=out)
    return MeshcatSession(KiipMeshcat(meshcat), html=html, realtime_rate=rate,
                          keep_open_s=getattr(args, "keep_open", None), live=live, out=out)
