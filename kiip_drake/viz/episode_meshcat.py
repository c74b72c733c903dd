"""Meshcat views of a pile episode (``kiip run``, ``kiip demo``): the robot, the table, the
bins and the pile as the robot clears it, and during each in-hand scan the KIIP content (the
camera's frustum, the gripper frame and crop box, every view's gripper-frame cloud and the grid
as it grows; ``scan_meshcat``) and, after it, the predicted label and confidence. One Meshcat
serves the whole episode; an HTML recording of the episode replays without a server.

``EpisodeMeshcat`` is the hook object of ``run_episode(viz=...)`` / ``PileWorld(viz=...)``::

    from kiip_drake.viz.episode_meshcat import EpisodeMeshcat
    viz = EpisodeMeshcat()                       # Meshcat on 127.0.0.1; viz.url is its page
    viz.start_recording()                        # optional: for save_html
    result = run_episode(scenario, classify=..., viz=viz)
    viz.stop_recording()
    viz.save_html("episode.html")

The episode is one Diagram on one clock (``task.diagram``): Drake's MeshcatVisualizer draws
its station, and the KIIP view (``scan_meshcat.KiipScanVisualizer``) its scans; ``on_step``
(called by the episode's Simulator monitor) follows the planner's status to put each scan
under a path of its own and to show the classifier's answer.

Meshcat scene paths:

* ``/drake/pile``: Drake's MeshcatVisualizer of the task Diagram's SceneGraph (the robot
  ``/drake/pile/hsrb``, the objects ``/drake/pile/objN``, the table and bins);
* ``/kiip/scans/NN``: scan NN's KIIP content (``KiipScanVisualizer``'s paths), shown from the
  start of scan NN to the start of the next (``camera`` and ``gripper`` only while it runs),
  and ``/kiip/scans/NN/inspect/label/answer``: the classifier's answer, from the moment it is
  given.
"""

from __future__ import annotations

import dataclasses as dc
import math
import tempfile
from pathlib import Path

from pydrake.geometry import Mesh, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba
from pydrake.math import RigidTransform

from kiip_drake.viz.scan_meshcat import (KiipMeshcat, MeshcatScanConfig, MeshcatSession,
                                         meshcat_from_args,
                                         start_meshcat, write_label_mesh)

PICK_PREFIX = "pile"       # /drake/pile
SCANS_ROOT = "/kiip/scans"
ROBOT_INSTANCE = "hsrb"    # the HSR's model instance in the dynamic station


def _episode_scan_config() -> MeshcatScanConfig:
    """The scan view's settings for the pile world: 10 frames per second (an episode's replay
    is minutes long), the inspection frame beyond the table's far end, the viewer in front of
    the robot on its right, looking at the table. The views' camera-frame clouds are not drawn
    (they hold the table and the floor), nor the live depth cloud (``episode_session_from_args``
    turns it on for a live page: it is not part of a replay and costs a cloud message every
    0.25 s)."""
    return MeshcatScanConfig(publish_period_s=0.1, inspect_origin_W=[0.75, 0.3, 0.64],
                             inspect_scale=3.5, view_clouds_at_camera=False,
                             live_depth_period_s=0.0,
                             viewer_position_W=[1.25, -0.4, 1.1],
                             viewer_target_W=[0.5, 0.2, 0.62])


@dc.dataclass
class EpisodeMeshcatConfig:
    """What ``EpisodeMeshcat`` draws. ``scan``: the KIIP view of each scan (its
    ``publish_period_s`` is also the recording's frame period)."""

    scan: MeshcatScanConfig = dc.field(default_factory=_episode_scan_config)
    # Height of the answer's billboard (before the inspection frame's magnification), m.
    label_height_m: float = 0.03


@dc.dataclass
class ScanRecord:
    """What the view knows about one scan of the episode (for reports and tests)."""

    index: int                   # 1-based
    root: str                    # its Meshcat path
    start_s: float               # episode time, s
    end_s: float = math.nan
    views: int = 0
    view_times_s: list = dc.field(default_factory=list)   # episode time of each view, s
    label: str = ""
    confidence: float = math.nan
    unknown: bool = False
    bin: str = ""


class EpisodeMeshcat:
    """The Meshcat view of a pile episode: the hooks ``task.episode.run_episode`` calls
    (``add_systems`` before the Diagram is built, ``episode_starting``, ``on_step`` after every
    simulator step, ``episode_finished``), and an optional HTML recording
    (``start_recording``, ``stop_recording``, ``save_html``). See the module docstring.
    ``realtime_rate`` paces the simulation (0: as fast as possible)."""

    def __init__(self, meshcat: Meshcat | None = None,
                 config: EpisodeMeshcatConfig | None = None, *, realtime_rate: float = 0.0):
        self.meshcat = meshcat or start_meshcat()
        self.config = config or EpisodeMeshcatConfig()
        self.config.scan.validate()
        if realtime_rate < 0:
            raise ValueError(f"realtime_rate {realtime_rate} must be >= 0")
        self.realtime_rate = float(realtime_rate)
        self.kiip: KiipMeshcat | None = None
        self.scans: list[ScanRecord] = []
        self._recording = False
        self._fps = 1.0 / self.config.scan.publish_period_s
        self._keyed: set[str] = set()       # paths whose visibility the recording animates
        self._protocol = None
        self._tmp = tempfile.TemporaryDirectory(prefix="kiip_episode_meshcat_")

    @property
    def url(self) -> str:
        return self.meshcat.web_url()

    # --- the hooks run_episode calls -------------------------------------------------------
    def add_systems(self, builder, *, station, kiip, planner, protocol, objects):
        """Before the task Diagram is built: Drake's MeshcatVisualizer of its station and the
        KIIP view of its scans."""
        c = self.config.scan
        self._protocol = protocol
        MeshcatVisualizer.AddToBuilder(
            builder, station.diagram.GetOutputPort("query_object"), self.meshcat,
            MeshcatVisualizerParams(publish_period=c.publish_period_s, prefix=PICK_PREFIX))
        if c.hide_grid_and_axes:
            self.meshcat.SetProperty("/Grid", "visible", False)
            self.meshcat.SetProperty("/Axes", "visible", False)
        self.meshcat.SetCameraPose(c.viewer_position_W, c.viewer_target_W)
        self.kiip = KiipMeshcat(self.meshcat, c, show_robot=False)
        self.kiip.visualizer = None
        self.kiip.add_to_builder(builder, kiip, protocol=protocol,
                                 camera_info=station.camera_info)
        self.kiip.visualizer.root = f"{SCANS_ROOT}/00"

    def episode_starting(self, world):
        world.simulator.set_target_realtime_rate(self.realtime_rate)
        # The KIIP view draws its static content where it starts (before any scan): hidden.
        self._visible(f"{SCANS_ROOT}/00", False, 0.0, before=False)

    def on_step(self, world):
        """After a simulator step: a new scan gets its own path; a finished one hides its
        camera and hand content; the classifier's answer is shown."""
        st = world.status()
        t = world.time_s
        if st.scanning and st.scan_index > len(self.scans):
            self._scan_starting(world, st.scan_index, t)
        elif self.scans and not st.scanning and math.isnan(self.scans[-1].end_s):
            self._scan_finished(t)
        if st.classified and self.scans and st.classified[0] == self.scans[-1].index \
                and not self.scans[-1].label:
            self._classified(t, *st.classified[1:])

    def episode_finished(self, world):
        if self.scans and math.isnan(self.scans[-1].end_s):
            self._scan_finished(world.time_s)

    def _scan_starting(self, world, k, t0):
        root = f"{SCANS_ROOT}/{k:02d}"
        if self.scans:
            self._visible(self.scans[-1].root, False, t0)
        self.scans.append(ScanRecord(k, root, t0))
        v = self.kiip.visualizer
        v.root = root
        v._initialize(v.GetMyContextFromRoot(world.context))   # its static content there
        self._visible(root, True, t0, before=False)
        self._visible(f"{root}/camera/live_depth", False, 0.0, live=False)   # live page only
        for sub in ("camera", "gripper"):
            self._visible(f"{root}/{sub}", True, t0)

    def _scan_finished(self, t1):
        s = self.scans[-1]
        s.end_s = t1
        s.views = self.kiip.visualizer.views_drawn
        s.view_times_s = list(self.kiip.visualizer.view_times)
        # The camera and hand content goes with the scan; the grid and answer stay until the
        # next scan.
        self._visible(f"{s.root}/camera", False, t1)
        self._visible(f"{s.root}/gripper", False, t1)

    def _classified(self, t, label: str, confidence: float, unknown: bool, bin_label: str):
        """The classifier's answer for the last scan, as a billboard over its grid."""
        s = self.scans[-1]
        s.label, s.confidence, s.unknown, s.bin = label or "-", float(confidence), \
            bool(unknown), bin_label
        answer = ("unknown" + (f" (nearest: {label})" if label and label != "unknown" else "")
                  if unknown else f"{label}  {100 * confidence:.0f}%")
        scale = self.config.scan.inspect_scale
        obj = write_label_mesh(f"scan {s.index}: {answer}\n-> bin {bin_label}",
                               Path(self._tmp.name), f"answer_{s.index:02d}",
                               height_m=self.config.label_height_m * scale)
        path = f"{s.root}/inspect/label/answer"
        self.meshcat.SetObject(path, Mesh(str(obj)), Rgba(1, 1, 1, 1))
        crop_top_m = float(self._protocol.crop_max_G[2])
        self.meshcat.SetTransform(path, RigidTransform([0.0, 0.0, (crop_top_m + 0.02) * scale]))
        self._visible(path, True, t, before=False)

    # --- recording --------------------------------------------------------------------------
    def start_recording(self):
        """Records the episode from now on for ``save_html``. Call before the episode."""
        self.meshcat.DeleteRecording()
        self.meshcat.StartRecording(self._fps, True)
        self._recording = True
        self._keyed.clear()

    def stop_recording(self):
        """Stops recording and sends the recording to the browsers (plays once, stays at the
        end)."""
        if not self._recording:
            return
        self.meshcat.StopRecording()
        self._recording = False
        anim = self.meshcat.get_mutable_recording()
        anim.set_start_time(0.0)
        anim.set_loop_mode(anim.LoopMode.kLoopOnce)
        anim.set_clamp_when_finished(True)
        anim.set_autoplay(True)
        self.meshcat.PublishRecording()

    def static_html(self) -> str:
        return self.meshcat.StaticHtml()

    def save_html(self, path) -> Path:
        """Writes the scene and its recording as one self-contained HTML page."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.static_html(), encoding="utf-8")
        return path

    # --- helpers ------------------------------------------------------------------------------
    def _visible(self, path: str, visible: bool, episode_time_s: float, *, live: bool = True,
                 before: bool | None = None):
        """Sets ``path``'s visibility now (``live``) and, when recording, from episode time
        ``episode_time_s`` on in the recording. A replay holds a path's first keyframe from
        the start, so the first time a path is keyed ``before`` (when given) is keyed at time
        0: its visibility until then."""
        if live:
            self.meshcat.SetProperty(path, "visible", bool(visible))
        if not self._recording:
            return
        anim = self.meshcat.get_mutable_recording()
        if before is not None and path not in self._keyed:
            anim.SetProperty(0, path, "visible", bool(before))
        self._keyed.add(path)
        frame = int(math.floor(max(0.0, episode_time_s) * self._fps))
        anim.SetProperty(frame, path, "visible", bool(visible))


def episode_session_from_args(args, out=None) -> MeshcatSession:
    """The MeshcatSession (``scan_meshcat``) of ``add_meshcat_arguments``' options for a pile
    episode: its ``viz`` is an ``EpisodeMeshcat`` (the ``run_episode(viz=...)`` hook) or None
    when neither ``--meshcat`` nor ``--html`` was given. Prints the URL when live. Raises
    ValueError for a bad rate or a port that cannot be bound."""
    meshcat, live, html, rate, out = meshcat_from_args(args, out)
    if meshcat is None:
        return MeshcatSession(realtime_rate=rate, out=out)
    config = EpisodeMeshcatConfig()
    if live:
        config.scan.live_depth_period_s = MeshcatScanConfig.live_depth_period_s
    viz = EpisodeMeshcat(meshcat, config, realtime_rate=rate)
    return MeshcatSession(viz, html=html, realtime_rate=rate,
                          keep_open_s=getattr(args, "keep_open", None), live=live, out=out)
