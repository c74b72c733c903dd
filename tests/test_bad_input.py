"""Bad input gets a clear error that names the value and what was expected."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from kiip_drake.cli import main
from kiip_drake.config import ConfigError
from kiip_drake.objects import ObjectSpecError, parse_object_spec
from kiip_drake.objects.grasp import GraspError, sample_grasp
from kiip_drake.protocol import KiipProtocol, load_protocol
from kiip_drake.robot import HsrKinematics, add_hsr
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.scanfile import ScanFileError, load_scan, save_scan


@pytest.fixture(scope="module")
def kin():
    return HsrKinematics()


@pytest.mark.parametrize("spec, fragment", [
    ("box0.05", "not of the form"),
    ("cube:0.05", "unknown shape 'cube'"),
    ("box:0.05,0.03", "box takes 3 dimension"),
    ("box:a,b,c", "not a comma-separated list of numbers"),
    ("box:5,3,7", "dimension 5.0 is outside"),          # centimetres given as metres
    ("sphere:nan", "dimension nan is outside"),
    ("cylinder:0.03,-0.08", "dimension -0.08 is outside"),
])
def test_malformed_object_spec_is_named(spec, fragment):
    with pytest.raises(ObjectSpecError) as e:
        parse_object_spec(spec)
    assert fragment in str(e.value) and repr(spec) in str(e.value)
    assert "box:a,b,c | cylinder:r,h | sphere:r" in str(e.value) or "outside" in fragment


@pytest.mark.parametrize("spec", ["box:0.2,0.15,0.3", "sphere:0.08", "cylinder:0.09,0.2"])
def test_object_too_wide_for_the_gripper(kin, spec):
    with pytest.raises(GraspError, match=r"does not fit the HSR gripper.*widths are .* m, the "
                                         r"fingers hold widths in \[0.006, 0.13"):
        sample_grasp(parse_object_spec(spec), kin, np.random.default_rng(0))


def test_cli_reports_bad_spec_and_too_wide_object(tmp_path, capsys):
    assert main(["scan", "--object", "pyramid:1", "--out", str(tmp_path / "a.npz")]) == 2
    assert "unknown shape 'pyramid'" in capsys.readouterr().err
    assert main(["scan", "--object", "sphere:0.1", "--out", str(tmp_path / "b.npz")]) == 2
    assert "does not fit the HSR gripper" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written


def test_unreadable_urdf_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no_such.urdf"):
        add_hsr(MultibodyPlant(0.0), tmp_path / "no_such.urdf")
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot><link")
    with pytest.raises(RuntimeError, match="broken.urdf"):
        HsrKinematics(urdf=bad)


@pytest.mark.parametrize("yaml_text, fragment", [
    ("frames_per_pose: 10\nframes_per_posе: 3\n", "unknown key(s) ['frames_per_posе']"),
    ("crop_edge: 0.1\n", "unknown key(s) ['crop_edge']"),
    ("crop_edge_m: 10\n", "'crop_edge_m' = 10.0: expected an edge length in metres"),
    ("crop_edge_m: 10 cm\n", "key 'crop_edge_m' has value '10 cm', expected float"),
    ("roll_range_rad: [-110, 210]\n", "'roll_range_rad' = [-110.0, 210.0]"),
    ("frames_per_pose: ten\n", "key 'frames_per_pose' has value 'ten', expected int"),
    ("min_valid_samples: 12\n", "'min_valid_samples' = 12"),
    ("pitch_poses_deg: [[0, 20, 3]]\n", "pitch_poses_deg"),
    ("[1, 2]\n", "expected a mapping"),
    ("crop_edge_m: [0.1\n", "malformed YAML"),
])
def test_bad_protocol_yaml_is_named(tmp_path, yaml_text, fragment):
    path = tmp_path / "protocol.yaml"
    path.write_text(yaml_text)
    with pytest.raises(ConfigError) as e:
        load_protocol(path)
    assert fragment in str(e.value) and str(path) in str(e.value)


def test_cli_reports_bad_protocol(tmp_path, capsys):
    path = tmp_path / "p.yaml"
    path.write_text("crop_edge_m: 10 cm\n")
    assert main(["scan", "--object", "box:0.05,0.03,0.07", "--protocol", str(path),
                 "--out", str(tmp_path / "s.npz")]) == 2
    assert "crop_edge_m" in capsys.readouterr().err


def test_protocol_yaml_merges_into_defaults(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("frames_per_pose: 6\nmin_valid_samples: 3\n")
    p = load_protocol(path)
    assert p.frames_per_pose == 6 and p.roll_count == 13 and p.num_poses == 20


def test_pose_outside_joint_limits_is_named(kin):
    p = KiipProtocol(pitch_poses_deg=[[0.0, -30.0]])  # wrist_flex -1.57 - 0.52 < -1.92
    with pytest.raises(ValueError, match=r"wrist pose 13 .*wrist_flex_joint"):
        scan_start_q(p, kin, 0.3)


def _result(**kw):
    from kiip_drake.scan import ScanResult
    base = dict(occupancy=np.zeros((30,) * 3, np.uint8), counts=np.zeros((30,) * 3, np.int32),
                voxel_size_m=0.1 / 30, grid_origin_G=np.array([-0.05, -0.05, 0.0]),
                X_GO=np.eye(4), object="sphere:0.03", label="sphere:0.03",
                wrist_poses=np.zeros((20, 2)), stamps=np.arange(20.0), complete=True,
                faults=[], sim_time_s=1.0, wall_time_s=1.0, frames_rejected=np.zeros(3),
                empty_views=0, protocol_digest="abc")
    base.update(kw)
    return ScanResult(**base)


def test_scan_file_round_trip_and_faulted_scans_say_so(tmp_path):
    counts = np.zeros((30,) * 3, np.int32)
    counts[3, 4, 5] = 7
    save_scan(tmp_path / "ok.npz", _result(counts=counts, occupancy=(counts >= 4).astype(np.uint8)))
    d = load_scan(tmp_path / "ok.npz")
    assert d["counts"][3, 4, 5] == 7 and d["occupancy"][3, 4, 5] == 1 and d["complete"]
    save_scan(tmp_path / "bad.npz", _result(complete=False, faults=["view 3 empty"]))
    d = load_scan(tmp_path / "bad.npz")
    assert not d["complete"] and d["faults"] == ["view 3 empty"]


def test_corrupt_or_truncated_scan_file_is_refused(tmp_path):
    path = save_scan(tmp_path / "s.npz", _result())
    data = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ScanFileError, match="trunc.npz"):
        load_scan(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ScanFileError, match="junk.npz"):
        load_scan(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", occupancy=np.zeros((30,) * 3, np.uint8))
    with pytest.raises(ScanFileError, match="missing arrays"):
        load_scan(tmp_path / "partial.npz")
    with pytest.raises(ScanFileError, match="no such scan file"):
        load_scan(tmp_path / "absent.npz")


def test_a_crash_while_writing_keeps_the_old_scan(tmp_path, monkeypatch):
    path = save_scan(tmp_path / "s.npz", _result(label="old"))

    def boom(*args, **kwargs):
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr("kiip_drake.scanfile.write_npz", boom)
    with pytest.raises(KeyboardInterrupt):
        save_scan(path, _result(label="new"))
    monkeypatch.undo()
    assert load_scan(path)["label"] == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]  # no temporary left behind
