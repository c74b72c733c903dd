"""End-to-end: simulated HSR scans of held objects give grids that match the objects."""

import numpy as np
import pytest

from kiip_drake.cli import main
from kiip_drake.metrics import precision_recall, truth_surface_voxels
from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.robot import HsrKinematics
from kiip_drake.scan import build_sim_scan, run_scan, score_scan
from kiip_drake.scanfile import load_scan

# The acceptance figures: >= 90% of occupied voxels within one voxel of the true
# surface; >= 60% of the true surface voxels found (we hold the strict form: occupied itself).
MIN_PRECISION, MIN_RECALL = 0.90, 0.60


def scan_and_score(spec, grasp_seed, **kwargs):
    scan = build_sim_scan(object_model=parse_object_spec(spec), grasp_seed=grasp_seed, **kwargs)
    result = run_scan(scan)
    return scan, result, score_scan(scan, result)


@pytest.mark.parametrize("spec, seed", [
    ("box:0.05,0.03,0.07", 0),     # grasped across its 7 cm length
    ("box:0.04,0.04,0.04", 1),
    ("box:0.06,0.02,0.08", 2),
    ("cylinder:0.03,0.08", 0),
    ("cylinder:0.02,0.1", 2),
])
def test_scan_matches_the_object_with_noise(spec, seed):
    scan, r, (precision, _, strict_recall) = scan_and_score(spec, seed)
    assert r.complete, r.faults
    assert precision >= MIN_PRECISION and strict_recall >= MIN_RECALL, (precision, strict_recall)
    n = scan.protocol.num_poses
    assert r.wrist_poses.shape == (n, 2) and r.stamps.shape == (n,)
    # The measured wrist poses are the protocol's (the arm settles within 5 mrad).
    np.testing.assert_allclose(r.wrist_poses, scan.protocol.wrist_poses(), atol=0.005)
    assert np.all(np.diff(r.stamps) > 0)
    np.testing.assert_array_equal(r.frames_rejected, [0, 0, 0])
    # The whole scan is a real-time-like sequence: 20 poses take > 10 s of robot time.
    assert r.sim_time_s > 10.0


def test_misregistered_kinematics_is_caught_by_the_measure():
    """Negative control: the same scan with perception kinematics whose wrist_roll encoder reads
    5% short (up to 0.18 rad at the ends of the sweep). The views no longer line up, and the
    measure must say so."""

    class Miscalibrated(HsrKinematics):
        def set_measured(self, q_measured):
            q = np.array(q_measured, float)
            q[4] *= 0.95
            super().set_measured(q)

    _, r, (precision, _, strict_recall) = scan_and_score("box:0.05,0.03,0.07", 1,
                                                         kinematics_factory=Miscalibrated)
    assert precision < MIN_PRECISION or strict_recall < MIN_RECALL


def test_same_seeds_give_the_same_grid():
    quick = KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]])
    grids = [scan_and_score("cylinder:0.03,0.08", 4, protocol=quick)[1].counts for _ in range(2)]
    np.testing.assert_array_equal(grids[0], grids[1])


def test_on_view_gets_the_grid_of_the_views_so_far():
    quick = KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]])
    scan = build_sim_scan(object_model=parse_object_spec("cylinder:0.03,0.08"), grasp_seed=4,
                          protocol=quick)
    seen = []
    result = run_scan(scan, on_view=lambda views, grid: seen.append((views, grid)))
    assert [v for v, _ in seen] == [1, 2, 3, 4]
    grids = [g for _, g in seen]
    # Each view adds to the grid (occupancy is counts >= 4, and counts only grow); the last
    # one is the scan's.
    for before, after in zip(grids, grids[1:]):
        assert np.all(after >= before) and after.sum() > before.sum()
    np.testing.assert_array_equal(grids[-1], result.occupancy)


def test_kiip_scan_command_writes_a_self_contained_scan_file(tmp_path, capsys):
    out = tmp_path / "scan.npz"
    assert main(["scan", "--object", "box:0.05,0.03,0.07", "--grasp-seed", "3",
                 "--out", str(out)]) == 0
    assert "precision" in capsys.readouterr().out
    d = load_scan(out)
    assert d["occupancy"].shape == (30, 30, 30) and d["occupancy"].dtype == np.uint8
    assert d["counts"].dtype == np.int32 and d["complete"]
    assert d["voxel_size"] == pytest.approx(0.1 / 30)
    np.testing.assert_allclose(d["grid_origin_G"], [-0.05, -0.05, 0.0])
    assert d["object"] == "box:0.05,0.03,0.07" and d["label"] == "box:0.05,0.03,0.07"
    assert d["wrist_poses"].shape == (20, 2) and d["stamps"].shape == (20,)
    np.testing.assert_array_equal(d["occupancy"], (d["counts"] >= 4).astype(np.uint8))
    # Score from the file alone: X_GO and the grid geometry are all in it.
    truth = truth_surface_voxels(parse_object_spec(d["object"]), d["X_GO"],
                                 grid_origin_G=d["grid_origin_G"], voxel_size_m=d["voxel_size"],
                                 grid_size=30)
    precision, _, strict = precision_recall(d["occupancy"], truth)
    assert precision >= MIN_PRECISION and strict >= MIN_RECALL


@pytest.mark.parametrize("views", [4, 2])  # more than max_empty_views=2; all (only 2) views
def test_object_missing_from_the_gripper_is_a_fault_and_not_complete(tmp_path, views):
    """An 'object' held 30 cm beyond the fingertips is outside the crop in every view: the scan
    must end incomplete with a fault, and its file must say so."""
    from pydrake.math import RigidTransform

    from kiip_drake.objects.grasp import Grasp
    from kiip_drake.scanfile import save_scan

    quick = KiipProtocol(roll_count=views, pitch_poses_deg=[])
    scan = build_sim_scan(object_model=parse_object_spec("box:0.04,0.04,0.04"), protocol=quick,
                          grasp=Grasp(RigidTransform([0, 0, 0.3]), 0.04, 0.3))
    r = run_scan(scan)
    assert not r.complete and r.empty_views == views, r.faults
    assert any("points in the crop" in f for f in r.faults), r.faults
    d = load_scan(save_scan(tmp_path / "missing.npz", r))
    assert not d["complete"] and "points in the crop" in d["faults"][0]
