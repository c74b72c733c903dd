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

The episode runs two Diagrams (``episode.PileWorld``): the *pick* Diagram (a dynamic station
and the trajectory source) and the *scan* Diagram (an identical dynamic station with the KIIP
systems), whose simulations take turns; the scan's clock starts at 0 each time. The episode's
clock (``PileWorld.time_s``) is their sum, and the recording follows it: before each part runs,
the recording's start time is moved so that the part's own times land at episode time.

Meshcat scene paths:

* ``/drake/pile``: Drake's MeshcatVisualizer of the pick Diagram's SceneGraph (the robot
  ``/drake/pile/hsrb``, the objects ``/drake/pile/objN``, the table and bins);
* ``/drake/scan``: the same of the scan Diagram, shown only while a scan runs (the pick
  Diagram's robot and held object are hidden meanwhile; the scan station's other objects are
  out of the simulation during the scan, far away, and hidden);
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
SCAN_PREFIX = "scan"       # /drake/scan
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
    held_truth: int = -1         # ground truth: the object in the hand (only to hide it)
    views: int = 0
    view_times_s: list = dc.field(default_factory=list)   # episode time of each view, s
    label: str = ""
    confidence: float = math.nan
    unknown: bool = False
    bin: str = ""


class EpisodeMeshcat:
    """The Meshcat view of a pile episode: the hooks ``PileWorld`` calls (``add_pick_systems``,
    ``add_scan_systems``, ``scan_starting``, ``scan_finished``, ``classified``), and an optional
    HTML recording (``start_recording``, ``stop_recording``, ``save_html``). See the module
    docstring. ``realtime_rate`` paces both simulations (0: as fast as possible)."""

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
        self._object_names: list[str] = []
        self._keyed: set[str] = set()       # paths whose visibility the recording animates
        self._tmp = tempfile.TemporaryDirectory(prefix="kiip_episode_meshcat_")

    @property
    def url(self) -> str:
        return self.meshcat.web_url()

    # --- the hooks PileWorld calls ----------------------------------------------------------
    def add_pick_systems(self, builder, world):
        """Before the pick Diagram is built: Drake's MeshcatVisualizer of its station."""
        self._object_names = [o.name for o in world.objects]
        c = self.config.scan
        MeshcatVisualizer.AddToBuilder(
            builder, world.station.diagram.GetOutputPort("query_object"), self.meshcat,
            MeshcatVisualizerParams(publish_period=c.publish_period_s, prefix=PICK_PREFIX))
        if c.hide_grid_and_axes:
            self.meshcat.SetProperty("/Grid", "visible", False)
            self.meshcat.SetProperty("/Axes", "visible", False)
        self.meshcat.SetCameraPose(c.viewer_position_W, c.viewer_target_W)

    def add_scan_systems(self, builder, world):
        """Before the scan Diagram is built (``world.kiip`` holds its KIIP systems): the KIIP
        view and a MeshcatVisualizer of the scan station. The pick simulator exists by now; it
        is paced at ``realtime_rate``."""
        self.kiip = KiipMeshcat(self.meshcat, self.config.scan, show_robot=False)
        self.kiip.add_to_builder(builder, world.kiip, protocol=world.protocol,
                                 camera_info=world.scan_station.camera_info)
        MeshcatVisualizer.AddToBuilder(
            builder, world.scan_station.diagram.GetOutputPort("query_object"), self.meshcat,
            MeshcatVisualizerParams(publish_period=self.config.scan.publish_period_s,
                                    prefix=SCAN_PREFIX))
        world.simulator.set_target_realtime_rate(self.realtime_rate)

    def scan_starting(self, world, simulator):
        """Before a scan's simulation runs (its clock at 0): the scan's own Meshcat path, the
        recording's clock moved to the episode's, the pick Diagram's robot and held object
        hidden, the scan Diagram's shown."""
        t0 = world.time_s
        k = len(self.scans) + 1
        root = f"{SCANS_ROOT}/{k:02d}"
        held = world.ground_truth_held()
        if self.scans:
            self._visible(self.scans[-1].root, False, t0)
        self.scans.append(ScanRecord(k, root, t0, held_truth=held))
        self.kiip.visualizer.root = root
        self._visible(root, True, t0, before=False)
        self._visible(f"{root}/camera/live_depth", False, 0.0, live=False)   # live page only
        for sub in ("camera", "gripper"):
            self._visible(f"{root}/{sub}", True, t0)
        self._visible(f"/drake/{SCAN_PREFIX}", True, t0, before=False)
        for i, name in enumerate(self._object_names):
            self._visible(f"/drake/{SCAN_PREFIX}/{name}", i == held, t0)
        self._visible(f"/drake/{PICK_PREFIX}/{ROBOT_INSTANCE}", False, t0, before=True)
        if held >= 0:
            self._visible(f"/drake/{PICK_PREFIX}/{self._object_names[held]}", False, t0,
                          before=True)
        self._set_clock_offset(t0)
        simulator.set_target_realtime_rate(self.realtime_rate)

    def scan_finished(self, world, result):
        """After a scan (``result`` None when its simulation failed): the pick Diagram's robot
        and object shown again, the recording's clock moved back to the pick Diagram's."""
        t1 = world.time_s
        s = self.scans[-1]
        s.end_s = t1
        s.views = self.kiip.visualizer.views_drawn
        s.view_times_s = [s.start_s + t for t in self.kiip.visualizer.view_times]
        self._visible(f"/drake/{SCAN_PREFIX}", False, t1)
        # The camera and hand content goes with the scan; the grid and answer stay until the
        # next scan.
        self._visible(f"{s.root}/camera", False, t1)
        self._visible(f"{s.root}/gripper", False, t1)
        self._visible(f"/drake/{PICK_PREFIX}/{ROBOT_INSTANCE}", True, t1)
        if s.held_truth >= 0:
            self._visible(f"/drake/{PICK_PREFIX}/{self._object_names[s.held_truth]}", True, t1)
        self._set_clock_offset(world.scan_sim_total_s)

    def classified(self, world, label: str, confidence: float, unknown: bool, bin_label: str):
        """The classifier's answer for the last scan, as a billboard over its grid."""
        if not self.scans:
            return
        t = world.time_s
        s = self.scans[-1]
        s.label, s.confidence, s.unknown, s.bin = label, float(confidence), bool(unknown), \
            bin_label
        answer = ("unknown" + (f" (nearest: {label})" if label and label != "unknown" else "")
                  if unknown else f"{label}  {100 * confidence:.0f}%")
        scale = self.config.scan.inspect_scale
        obj = write_label_mesh(f"scan {s.index}: {answer}\n-> bin {bin_label}",
                               Path(self._tmp.name), f"answer_{s.index:02d}",
                               height_m=self.config.label_height_m * scale)
        path = f"{s.root}/inspect/label/answer"
        self.meshcat.SetObject(path, Mesh(str(obj)), Rgba(1, 1, 1, 1))
        crop_top_m = float(world.protocol.crop_max_G[2])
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
    def _set_clock_offset(self, offset_s: float):
        """From now on, time t of the running Diagram is episode time ``offset_s + t`` in the
        recording."""
        if self._recording:
            self.meshcat.get_mutable_recording().set_start_time(-float(offset_s))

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
