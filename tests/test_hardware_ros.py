"""The ROS station through a real roscore on 127.0.0.1: `kiip sim-robot --ros` speaks the HSR's
topics, `kiip scan --backend ros` scans against it in real time; a rosbag of the run replays
through the Diagram; faults (and a roscore killed mid-scan) end the scan with a clear report in
bounded time, and never as a complete scan.

Every process (roscore, sim-robot, scan, rosbag record) is started by these tests in its own
process group and ended by them, also on failure.
"""

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kiip_drake.cli import main
from kiip_drake.metrics import precision_recall, truth_surface_voxels
from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scan import build_sim_scan, run_scan
from kiip_drake.scanfile import load_scan

pytestmark = pytest.mark.skipif(
    shutil.which("roscore") is None,
    reason="ROS 1 is not installed (apt-get install ros-core python3-rospy python3-sensor-msgs "
           "python3-trajectory-msgs python3-rosbag)")

SPEC, SEED = "box:0.05,0.03,0.07", 3
JOINTS = "/hsrb/joint_states"
DEPTH = "/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw"
SHORT_YAML = "roll_count: 3\npitch_poses_deg: []\n"


def descendants_of(pid: int) -> list[int]:
    """Pids of every descendant of ``pid`` (from /proc)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        found += kids
        frontier += kids
    return found


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"


def kill_pid(pid: int, sig) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process in its own process group, its output in files; ``stop()`` ends the
    whole group (SIGTERM / SIGINT, then SIGKILL) and waits."""

    def __init__(self, args, env, logdir: Path, name: str):
        self.name = name
        self.out_path, self.err_path = logdir / f"{name}.out", logdir / f"{name}.err"
        self._out, self._err = open(self.out_path, "w"), open(self.err_path, "w")
        self.popen = subprocess.Popen(args, env=env, stdout=self._out, stderr=self._err,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    def output(self) -> str:
        return self.out_path.read_text() + self.err_path.read_text()

    def wait_for(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output():
            if self.popen.poll() is not None:
                raise AssertionError(f"{self.name} exited ({self.popen.returncode}):\n"
                                     f"{self.output()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.name}: no {text!r} within {timeout_s} s:\n"
                                     f"{self.output()}")
            time.sleep(0.05)

    def descendants(self):
        return descendants_of(self.popen.pid)

    def send(self, sig, *, with_descendants=False):
        """Signals the process group, and with ``with_descendants`` every descendant too
        (roslaunch puts rosmaster and rosout in sessions of their own)."""
        others = self.descendants() if with_descendants else []
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass
        for child in others:
            kill_pid(child, sig)

    def stop(self, sig=signal.SIGTERM, grace_s=5.0):
        others = self.descendants()
        deadline = time.monotonic() + grace_s
        if self.popen.poll() is None:
            self.send(sig)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                pass
        # Give the descendants the rest of the grace too (rosbag record's writer closes the
        # bag after its wrapper has gone).
        while any(_state(c) not in ("Z", "X") for c in others) and time.monotonic() < deadline:
            time.sleep(0.05)
        self.send(signal.SIGKILL)   # whatever is left of the group
        for child in others:        # and of its descendants in other sessions
            kill_pid(child, signal.SIGKILL)
        self.popen.wait(5.0)
        deadline = time.monotonic() + 5.0
        while any(Path(f"/proc/{c}").exists() and "Z" not in _state(c) for c in others):
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        self._out.close()
        self._err.close()


def master_up(port) -> bool:
    from kiip_drake.station.ros import master_pid

    try:
        master_pid(f"http://127.0.0.1:{port}", timeout_s=0.5)
        return True
    except Exception:  # noqa: BLE001
        return False


class Ros:
    """A roscore on 127.0.0.1 and helpers that start the project's commands against it."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.port = free_port()
        self.env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{self.port}",
                        ROS_IP="127.0.0.1", ROS_HOSTNAME="127.0.0.1",
                        ROS_HOME=str(tmp / "ros_home"), ROS_LOG_DIR=str(tmp / "ros_log"),
                        PYTHONUNBUFFERED="1")
        self.procs = []
        self.roscore = self.start(["roscore", "-p", str(self.port)], "roscore")
        deadline = time.monotonic() + 30
        while not master_up(self.port):
            assert self.roscore.popen.poll() is None, self.roscore.output()
            assert time.monotonic() < deadline, "roscore did not come up:\n" + \
                self.roscore.output()
            time.sleep(0.1)

    def start(self, args, name) -> Proc:
        p = Proc(args, self.env, self.tmp, f"{name}-{len(self.procs)}")
        self.procs.append(p)
        return p

    def kiip(self, *args, name):
        return self.start([sys.executable, "-m", "kiip_drake.cli", *args], name)

    def sim_robot(self, *extra) -> Proc:
        p = self.kiip("sim-robot", "--ros", "--object", SPEC, "--grasp-seed", str(SEED),
                      *extra, name="sim-robot")
        p.wait_for("is up", 60)
        return p

    def scan(self, out, *extra, timeout_s) -> tuple[int, str, float]:
        t0 = time.monotonic()
        p = self.kiip("scan", "--backend", "ros", "--object", SPEC, "--out", str(out), *extra,
                      name="scan")
        try:
            rc = p.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"kiip scan hung for {timeout_s} s:\n{p.output()}") from None
        return rc, p.output(), time.monotonic() - t0

    def wait_for_subscriber(self, topic, node_prefix, timeout_s):
        import xmlrpc.client

        master = xmlrpc.client.ServerProxy(self.env["ROS_MASTER_URI"])
        deadline = time.monotonic() + timeout_s
        while True:
            _, _, (_, subscribers, _) = master.getSystemState("/kiip_test")
            nodes = dict((t, n) for t, n in subscribers).get(topic, [])
            if any(n.startswith(node_prefix) for n in nodes):
                return
            assert time.monotonic() < deadline, f"no {node_prefix}* subscribed to {topic}"
            time.sleep(0.1)

    def stop_all(self):
        for p in reversed(self.procs):
            p.stop(signal.SIGINT if p is self.roscore else signal.SIGTERM)
        self.procs.clear()


@pytest.fixture
def ros(tmp_path):
    r = Ros(tmp_path)
    try:
        yield r
    finally:
        r.stop_all()


def station_stats(log: str) -> dict:
    """The counters of the `station: name value, ...` line that `kiip scan` prints."""
    line = next(l for l in log.splitlines() if l.startswith("station: "))
    return {k: int(v) for k, v in (item.rsplit(" ", 1) for item in line[9:].split(", "))}


def truth_for(protocol, grasp, gripper_boxes):
    return truth_surface_voxels(parse_object_spec(SPEC), grasp.X_GO,
                                grid_origin_G=protocol.grid_origin_G,
                                voxel_size_m=protocol.voxel_size_m,
                                grid_size=protocol.grid_size, exclude_boxes_G=gripper_boxes,
                                exclude_margin_m=protocol.gripper_margin_m)


def test_ros_station_exports_the_simulated_stations_ports(tmp_path):
    """The ROS station built on a (tiny) bag has the simulated station's ports; the live one is
    built by the same function with another message source."""
    from kiip_drake.station._rospy_path import import_ros
    from kiip_drake.station.ros import MakeRosStation, encode_depth
    from tests.test_hardware_lcm import assert_same_ports_as_sim

    rospy, rosbag, sensor_msgs = import_ros("rospy", "rosbag", "sensor_msgs.msg")
    path = tmp_path / "tiny.bag"
    with rosbag.Bag(str(path), "w") as bag:
        js = sensor_msgs.JointState()
        js.header.stamp = rospy.Time.from_sec(1.0)
        bag.write(JOINTS, js, rospy.Time.from_sec(1.0))
        image = encode_depth(sensor_msgs.Image, rospy, np.zeros((480, 640), np.float32), 1.0)
        bag.write(DEPTH, image, rospy.Time.from_sec(1.01))
    station = MakeRosStation(bag_path=path)
    try:
        assert_same_ports_as_sim(station.diagram)
    finally:
        station.close()


def test_ros_scan_against_the_sim_robot_matches_the_direct_scan_and_replays_from_a_bag(
        ros, tmp_path, capsys):
    protocol = KiipProtocol()
    direct = build_sim_scan(object_model=parse_object_spec(SPEC), grasp_seed=SEED)
    d = run_scan(direct)
    truth = truth_for(protocol, direct.grasp, direct.gripper_boxes_G)
    p_direct = precision_recall(d.occupancy, truth)[:2]

    ros.sim_robot()
    bag = tmp_path / "scan.bag"
    recorder = ros.start(["rosbag", "record", "--lz4", "-O", str(bag), JOINTS, DEPTH],
                         "rosbag-record")
    ros.wait_for_subscriber(DEPTH, "/record", 20)
    out = tmp_path / "ros.npz"
    rc, log, elapsed = ros.scan(out, timeout_s=120)
    recorder.stop(signal.SIGINT, grace_s=10)
    assert rc == 0, log
    live = load_scan(out)
    assert live["complete"] and np.all(np.isnan(live["X_GO"]))
    stats = station_stats(log)
    # At most the first frames, if the depth subscription connected before the joint states'.
    assert stats["frames_unmatched"] <= 3 and stats["frames_bad"] == 0, stats
    assert stats["frames_lost"] == 0 and stats["joint_states_lost"] == 0, stats
    p_live = precision_recall(live["occupancy"], truth)[:2]
    np.testing.assert_allclose(live["wrist_poses"], protocol.wrist_poses(), atol=0.005)
    assert 15 < elapsed < 60     # real time: ~18 s of robot motion and capture

    # Replay the bag through the same Diagram (no roscore needed, as fast as it runs).
    replay_out = tmp_path / "replay.npz"
    assert main(["scan", "--backend", "ros", "--replay", str(bag), "--object", SPEC,
                 "--out", str(replay_out)]) == 0, capsys.readouterr()
    replay = load_scan(replay_out)
    assert replay["complete"]
    p_replay = precision_recall(replay["occupancy"], truth)[:2]
    with capsys.disabled():
        print(f"\nprecision/recall: direct sim {np.round(p_direct, 3)}, ROS live "
              f"{np.round(p_live, 3)} ({elapsed:.1f} s), bag replay {np.round(p_replay, 3)} "
              f"(bag {bag.stat().st_size / 1e6:.0f} MB)")
    np.testing.assert_allclose(p_live, p_direct, atol=0.05)
    np.testing.assert_allclose(p_replay, p_direct, atol=0.05)


@pytest.mark.parametrize("fault, expected", [
    ("depth-stop:3.5", f"no depth frame on {DEPTH} for 1.5"),
    ("joint-stale:0.5", f"had no joint state on {JOINTS} to interpolate at their stamps (joint "
                        "states stale"),
    ("joint-out-of-order", f"joint states on {JOINTS} arrived out of order"),
    ("arm-jitter:0.02", "arm did not settle at wrist pose 0 within 2.0 s"),
    ("depth-encoding:rgb8", "has encoding 'rgb8'; expected '16UC1' (millimetres) or '32FC1'"),
    ("depth-size:320x240", "is 320x240, expected 640x480"),
])
def test_ros_faults_end_the_scan_with_a_clear_report(ros, tmp_path, fault, expected):
    protocol = tmp_path / "short.yaml"
    # A short pose timeout only where it is the point (the arm's own fault).
    protocol.write_text(SHORT_YAML + ("pose_timeout_s: 2.0\n" if "arm" in fault else ""))
    ros.sim_robot("--fault", fault, "--protocol", str(protocol))
    out = tmp_path / "faulted.npz"
    rc, log, elapsed = ros.scan(out, "--protocol", str(protocol), timeout_s=40)
    assert rc == 1, log
    assert f"FAULT: station (ros): " in log or "FAULT: arm did not settle" in log, log
    assert expected in log, log
    assert elapsed < 15, (elapsed, log)
    d = load_scan(out)
    assert not d["complete"] and any(expected in f for f in d["faults"])


def test_roscore_killed_mid_scan_is_a_fault(ros, tmp_path):
    protocol = tmp_path / "longer.yaml"
    protocol.write_text("roll_count: 8\npitch_poses_deg: []\n")
    ros.sim_robot("--protocol", str(protocol), "--depth-encoding", "32FC1")   # metres
    out = tmp_path / "killed.npz"
    scan = ros.kiip("scan", "--backend", "ros", "--object", SPEC, "--out", str(out),
                    "--protocol", str(protocol), name="scan")
    try:
        scan.wait_for("1/8", 40)   # the first view is in the grid
        ros.roscore.send(signal.SIGKILL, with_descendants=True)   # master and all
        killed = time.monotonic()
        rc = scan.popen.wait(15)
        took = time.monotonic() - killed
    except subprocess.TimeoutExpired:
        raise AssertionError("kiip scan hung after roscore was killed:\n" + scan.output()) \
            from None
    log = scan.output()
    assert rc == 1, log
    assert "stopped answering" in log and "roscore died?" in log, log
    assert took < 5, took
    d = load_scan(out)
    assert not d["complete"] and len(d["wrist_poses"]) < 8


def test_no_ros_master_is_a_clear_error_within_the_configured_wait(tmp_path):
    port = free_port()   # nothing listens there
    config = tmp_path / "ros.yaml"
    config.write_text("master_wait_s: 1.0\n")
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp_path), ROS_LOG_DIR=str(tmp_path))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "kiip_drake.cli", "scan", "--backend", "ros",
                        "--object", SPEC, "--out", str(tmp_path / "x.npz"), "--station-config",
                        str(config)], env=env, capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr
    assert f"no ROS master at http://127.0.0.1:{port} within 1.0 s" in r.stderr
    assert time.monotonic() - t0 < 20 and not (tmp_path / "x.npz").exists()
