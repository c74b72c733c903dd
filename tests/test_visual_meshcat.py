"""The Meshcat view of a scan (kiip_drake.viz.scan_meshcat): geometry helpers, what a scan puts
in the scene, that watching changes nothing, the HTML replay and the CLI options."""

import numpy as np
import pytest
import torch
from pydrake.geometry import MeshcatVisualizer
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from kiip_drake.cli import main
from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import GRIPPER_FRAME
from kiip_drake.scan import build_sim_scan, run_scan
from kiip_drake.station.sim import camera_info_of, head_camera_config
from kiip_drake.systems.classifier import Classifier
from kiip_drake.systems.joint_state import make_state
from kiip_drake.viz.scan_meshcat import (AddRobotFromMeasuredState, KiipMeshcat, ROOT,
                                         box_edges, frustum_edges, start_meshcat,
                                         voxel_centres, voxel_mesh)

QUICK = dict(roll_count=3, pitch_poses_deg=[[0.0, 40.0]])    # 4 poses, ~8 s of robot time
SPEC = "box:0.05,0.03,0.07"


@pytest.fixture(scope="module")
def meshcat():
    return start_meshcat()      # its server thread stops when the object goes


# --- geometry helpers ---

def test_voxel_mesh_keeps_only_exposed_faces():
    counts = np.zeros((4, 4, 4), np.int32)
    counts[1, 1, 1] = 9
    v, f, c = voxel_mesh(counts, [0, 0, 0], 0.5, min_points=4)
    assert v.shape == (3, 24) and f.shape == (3, 12) and c.shape == (3, 24)
    np.testing.assert_allclose(v.min(axis=1), [0.5, 0.5, 0.5])
    np.testing.assert_allclose(v.max(axis=1), [1.0, 1.0, 1.0])
    counts[2, 1, 1] = 9           # a neighbour along x hides one face of each
    _, f, _ = voxel_mesh(counts, [0, 0, 0], 0.5, min_points=4)
    assert f.shape == (3, 20)
    counts[3, 3, 3] = 3           # below the threshold: not drawn
    assert voxel_mesh(counts, [0, 0, 0], 0.5, min_points=4)[1].shape == (3, 20)
    assert voxel_mesh(np.zeros((3, 3, 3)), [0, 0, 0], 1.0)[1].shape == (3, 0)


def test_voxel_centres_follow_the_design_indexing():
    counts = np.zeros((30, 30, 30), np.int32)
    counts[0, 2, 29] = 5
    centres, c = voxel_centres(counts, [-0.05, -0.05, 0.0], 0.1 / 30, min_points=4)
    np.testing.assert_allclose(centres, [[-0.05 + 0.5 / 300, -0.05 + 2.5 / 300, 29.5 / 300]])
    np.testing.assert_array_equal(c, [5])


def test_frustum_and_box_edges():
    info = camera_info_of(head_camera_config())
    start, end = frustum_edges(info, [0.5, 1.0])
    assert start.shape == end.shape == (3, 12)
    far = end[:, :4]
    # The corner rays reach the image corners at 1 m: x = (u - cx) / fx.
    np.testing.assert_allclose(np.sort(np.unique(np.round(far[0], 6))),
                               np.round([-info.center_x() / info.focal_x(),
                                         (640 - info.center_x()) / info.focal_x()], 6))
    np.testing.assert_allclose(far[2], 1.0)
    s, e = box_edges([0, 0, 0], [1, 2, 3])
    assert s.shape == (3, 12)
    np.testing.assert_allclose(np.sort(np.linalg.norm(e - s, axis=0)), [1] * 4 + [2] * 4 + [3] * 4)


# --- a scan with the visualizer ---

@pytest.fixture(scope="module")
def watched_scan(meshcat):
    viz = KiipMeshcat(meshcat)
    scan = build_sim_scan(object_model=parse_object_spec(SPEC), grasp_seed=3,
                          protocol=KiipProtocol(**QUICK), add_systems=viz.add_to_builder)
    viz.start_recording()
    result = run_scan(scan)
    viz.stop_recording()
    return viz, scan, result


def test_every_view_is_drawn_and_the_scene_has_its_parts(watched_scan, meshcat):
    viz, scan, result = watched_scan
    n = scan.protocol.num_poses
    assert result.complete, result.faults
    assert viz.visualizer.views_drawn == n
    # The last view is drawn at (or before) the time the scan stopped.
    assert viz.visualizer.view_times[-1] <= result.sim_time_s + 1e-9
    assert np.all(np.diff(viz.visualizer.view_times) > 0)
    for path in ("camera/frustum", "camera/live_depth", "gripper/triad", "gripper/crop_box",
                 "inspect/grid/box", "inspect/clouds/box"):
        assert meshcat.HasPath(f"{ROOT}/{path}"), path
    for k in range(n):
        for path in (f"camera/views/{k:02d}", f"gripper/grid/{k:02d}",
                     f"inspect/grid/voxels/{k:02d}", f"inspect/clouds/views/{k:02d}"):
            assert meshcat.HasPath(f"{ROOT}/{path}"), path
    assert meshcat.HasPath("/drake/robot")    # the robot, from MeshcatVisualizer
    assert isinstance(viz.robot_visualizer, MeshcatVisualizer)


def test_watching_changes_nothing_in_the_scan(watched_scan):
    _, _, watched = watched_scan
    plain = run_scan(build_sim_scan(object_model=parse_object_spec(SPEC), grasp_seed=3,
                                    protocol=KiipProtocol(**QUICK)))
    np.testing.assert_array_equal(plain.counts, watched.counts)
    np.testing.assert_array_equal(plain.stamps, watched.stamps)


def test_the_gripper_frame_drawn_is_where_the_station_puts_the_hand(watched_scan):
    """The visualizer poses G from the perception kinematics at the measured joints; the robot
    picture comes from the station's SceneGraph. They must agree."""
    viz, scan, _ = watched_scan
    diagram = scan.systems.diagram
    context = diagram.CreateDefaultContext()
    station = scan.station
    st_ctx = scan.systems.station.GetMyContextFromRoot(context)
    query = scan.systems.station.GetOutputPort("query_object").Eval(st_ctx)
    plant = station.plant
    frame_id = plant.GetBodyFrameIdOrThrow(
        plant.GetBodyByName(GRIPPER_FRAME, station.hsr_instance).index())
    X_WG_station = query.GetPoseInWorld(frame_id)
    kin = viz.visualizer._kin
    kin.set_measured(scan.q0)
    X_WG_viz = kin.X_AB("world", GRIPPER_FRAME)
    np.testing.assert_allclose(X_WG_viz.GetAsMatrix4(), X_WG_station.GetAsMatrix4(), atol=1e-9)


def test_the_html_replay_is_self_contained(watched_scan, tmp_path):
    viz, _, _ = watched_scan
    out = viz.save_html(tmp_path / "sub" / "scan.html")
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and len(text) > 3_000_000
    # No network resources: the page loads nothing from a server.
    assert "ws://" not in text.split("<script", 1)[0]
    assert "http://localhost" not in text


def test_classifier_label_and_sliders(meshcat):
    torch.manual_seed(0)
    module = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(27000, 3))
    classifier = Classifier(module, ["mug", "can", "box"])
    viz = KiipMeshcat(meshcat)
    scan = build_sim_scan(object_model=parse_object_spec(SPEC), grasp_seed=3,
                          protocol=KiipProtocol(roll_count=2, pitch_poses_deg=[]),
                          classifier=classifier, add_systems=viz.add_to_builder)
    assert run_scan(scan).complete
    for k in range(2):
        assert meshcat.HasPath(f"{ROOT}/inspect/label/{k:02d}")
    assert {"P(mug)", "P(can)", "P(box)"} <= set(meshcat.GetSliderNames())
    total = sum(meshcat.GetSliderValue(f"P({c})") for c in ("mug", "can", "box"))
    assert total == pytest.approx(1.0, abs=0.02)
    meshcat.DeleteAddedControls()


def test_robot_from_measured_state_for_stations_without_a_scene_graph(meshcat):
    """Hardware backends have no query_object: the robot is drawn from arm.state_measured."""
    builder = DiagramBuilder()
    q = np.array([0.2, -1.57, -1.57, -1.57, 0.5, -0.27, -0.95, 0.3])
    state = builder.AddSystem(ConstantVectorSource(make_state(q, np.zeros(8), 0.0)))
    query = AddRobotFromMeasuredState(builder, state.get_output_port())
    from pydrake.geometry import MeshcatVisualizerParams
    MeshcatVisualizer.AddToBuilder(builder, query, meshcat,
                                   MeshcatVisualizerParams(prefix="hw_robot"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.1)
    # Relative visualizer prefixes live under /drake.
    assert meshcat.HasPath("/drake/hw_robot")
    meshcat.Delete("/drake/hw_robot")


def test_kiip_scan_html_option(tmp_path, capsys):
    protocol = tmp_path / "quick.yaml"
    protocol.write_text("roll_count: 2\npitch_poses_deg: []\n")
    html = tmp_path / "replay.html"
    assert main(["scan", "--object", SPEC, "--grasp-seed", "3", "--protocol", str(protocol),
                 "--out", str(tmp_path / "s.npz"), "--html", str(html)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {html}" in out and "Meshcat:" not in out     # no live page asked for
    assert html.stat().st_size > 2_000_000


def test_kiip_scan_meshcat_option_prints_the_localhost_url(tmp_path, capsys):
    protocol = tmp_path / "quick.yaml"
    protocol.write_text("roll_count: 2\npitch_poses_deg: []\n")
    assert main(["scan", "--object", SPEC, "--protocol", str(protocol), "--out",
                 str(tmp_path / "s.npz"), "--meshcat", "--realtime-rate", "0",
                 "--keep-open", "0"]) == 0
    out = capsys.readouterr().out
    assert "Meshcat: http://localhost:" in out
    assert main(["scan", "--object", SPEC, "--out", str(tmp_path / "t.npz"),
                 "--realtime-rate", "-1"]) == 2
