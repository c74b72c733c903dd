"""The whole pile task over ROS through a real roscore on 127.0.0.1, on simulation time
(/use_sim_time): `kiip sim-robot --ros --scenario` runs the dynamic pile behind the HSR's
topics and actions and publishes /clock; `kiip run --backend ros` runs the task Diagram on the
ROS task station against it (task.hardware). The robot's report knows objects only as what it
picked; the bins it reports are checked against the simulated robot's truth file.

Faults (each from the simulated robot's side, or the master killed): a named fault in the
report and on stderr, a safe stop (arm, head and base held where last measured), the report
written with what was done so far, exit code 1.

Every process (roscore, sim-robot, run) is started by these tests in its own process group and
ended by them, also on failure (tests.test_hardware_ros.Ros).
"""

import collections
import json
import re
import shutil
import signal
import subprocess
import time
import xmlrpc.client

import pytest

from kiip_drake.task.report import IN_BIN_OUTCOMES
from tests.helpers import tiny_pile_model
from tests.test_hardware_ros import Ros

pytestmark = pytest.mark.skipif(shutil.which("roscore") is None,
                                reason="ROS 1 is not installed (apt-get install ros-core "
                                       "python3-rospy python3-genpy)")

# Small: 4 wrist poses per scan, no depth noise (the simulated robot renders every frame it
# publishes; the noise model would double its cost), no re-grasps (the tests' classifiers are
# unsure of most scans; the re-grasp over the robot's ports is tested over LCM,
# tests/test_hardware_task_lcm.py, and in tests/test_pile_episode.py).
PILE = """\
description: {n} rebuilt LEGO structures (tests/test_hardware_task_ros.py)
seed: 3
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
protocol: {{roll_count: 3, pitch_poses_deg: [[0.0, 40.0]]}}
station:
  fidelity: dynamic
  noise: {{enabled: false}}
pile:
  num_objects: {n}
  max_regrasps_per_object: 0
"""
SEED = "3"


def scenario(tmp_path, n) -> str:
    path = tmp_path / f"pile{n}.yaml"
    path.write_text(PILE.format(n=n))
    return str(path)


@pytest.fixture
def ros(tmp_path):
    r = Ros(tmp_path)
    xmlrpc.client.ServerProxy(r.env["ROS_MASTER_URI"]).setParam("/kiip_test", "/use_sim_time",
                                                                True)
    try:
        yield r
    finally:
        r.stop_all()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A tiny checkpoint: the test is about where objects end up, not accuracy."""
    return tiny_pile_model(tmp_path_factory.mktemp("model"))


def start_robot(ros, scen, *faults, truth=None):
    args = ["sim-robot", "--ros", "--scenario", scen, "--seed", SEED, "--depth-rate-hz", "15"]
    for f in faults:
        args += ["--fault", f]
    if truth is not None:
        args += ["--truth-json", str(truth)]
    robot = ros.kiip(*args, name="sim-robot")
    robot.wait_for("is up", 180)
    return robot


def run_task(ros, scen, report, *extra):
    return ros.kiip("run", scen, "--seed", SEED, "--backend", "ros", "--json", str(report),
                    *extra, name="run")


def wait(proc, timeout_s):
    try:
        return proc.popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{proc.name} hung for {timeout_s} s:\n{proc.output()}") from None


def test_the_robot_clears_a_pile_and_reports_the_bins_the_truth_has(ros, tmp_path, model):
    # One object (two until session 29, for the test phase's time, issue 14): the sim-robot
    # runs the contact simulation of the whole pile at most at real time, so every object
    # costs its robot time (about 55 s) in wall time. The loop round twice over the robot's
    # ports is the LCM test's re-grasp (tests/test_hardware_task_lcm.py); notebook 03 clears
    # two objects.
    scen, truth, report = scenario(tmp_path, 1), tmp_path / "truth.json", tmp_path / "run.json"
    robot = start_robot(ros, scen, truth=truth)
    t0 = time.monotonic()
    run = run_task(ros, scen, report, "--model", model)
    rc = wait(run, 900)
    took = time.monotonic() - t0
    robot.stop(signal.SIGINT)          # the simulated robot writes its truth on the way out
    log = run.output()
    assert rc == 0, log
    doc, true = json.loads(report.read_text()), json.loads(truth.read_text())
    assert doc["backend"] == "ros" and doc["ground_truth"] is False and doc["fault"] == ""
    assert doc["stopped"] == "done", log
    # The robot's side knows objects only as what it picked: no names of the simulation's,
    # no true labels, no final locations.
    assert doc["objects"] and all(o["name"].startswith(("item", "carried"))
                                  and o["true_label"] == "" and o["final_location"] == ""
                                  for o in doc["objects"]), doc["objects"]
    reported = collections.Counter(o["bin"] for o in doc["objects"]
                                   if o["outcome"] in IN_BIN_OUTCOMES)
    actual = collections.Counter(o["final_location"].removeprefix("bin:")
                                 for o in true["objects"]
                                 if o["final_location"].startswith("bin:"))
    assert {o["name"] for o in true["objects"]} == {"obj0"}
    assert reported == actual, (reported, true, log)
    # The pile is cleared: the object is in a bin.
    assert sum(actual.values()) == 1, (true, log)
    print(f"\none-object pile over ROS: {doc['totals']['sim_time_s']:.1f} s robot time in "
          f"{took:.0f} s wall; bins {dict(actual)}")


def check_faulted(run, report, rc, fault_start: str, fragment: str):
    log = run.output()
    assert rc == 1, log
    doc = json.loads(report.read_text())
    assert doc["stopped"] == "fault" and doc["fault"].startswith(fault_start), (doc["fault"],
                                                                               log)
    assert fragment in doc["fault"], doc["fault"]
    assert f"FAULT: {doc['fault']}" in log, log
    assert doc["safe_stop_held"] == ["arm", "head", "base"], log
    assert "safe stop (fault): held arm, head, base where last measured" in log, log
    assert doc["ground_truth"] is False and doc["totals"]["sim_time_s"] > 0
    return doc


def test_a_silent_grasp_action_is_a_named_fault_with_a_safe_stop_and_a_report(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen, "grasp-silent")
    run = run_task(ros, scen, report)
    doc = check_faulted(run, report, wait(run, 600),
                        "station (ros): grasp action /hsrb/gripper_controller/grasp: goal",
                        "not answered within 1.0 s (grasp_answer_timeout_s): no action server "
                        "(no status ever published on /hsrb/gripper_controller/grasp/status)")
    # What was done so far: the attempt that closed the hand.
    assert len(doc["attempts"]) == 1 and any("attempt 1: grasp" in e for e in doc["events"])


def test_stale_odometry_is_a_named_fault_with_a_safe_stop_and_a_report(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen, "odometry-stop:2")
    run = run_task(ros, scen, report)
    check_faulted(run, report, wait(run, 600), "station (ros): odometry on /hsrb/odom stale: "
                  "none for", "(odometry_timeout_s = 0.5)")


def test_a_base_goal_not_reached_is_a_named_fault_with_a_safe_stop_and_a_report(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen, "base-offset:0.1")   # the base settles 10 cm behind every goal
    run = run_task(ros, scen, report)
    doc = check_faulted(run, report, wait(run, 600), "station (ros): base goal (",
                        "not reached by its deadline")
    assert re.search(r", 0\.(09\d|10\d) m and 0\.00\d rad away \(base_goal_tolerance_m = 0\.05",
                     doc["fault"]), doc["fault"]


def test_joint_states_stopping_is_a_named_fault_with_a_safe_stop_and_a_report(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen, "joint-stop:2")
    run = run_task(ros, scen, report)
    check_faulted(run, report, wait(run, 600), "station (ros): no joint state on "
                  "/hsrb/joint_states for", "(joint_state_timeout_s = 1.0)")


def test_the_ros_master_killed_mid_episode_is_a_named_fault_with_a_safe_stop_and_a_report(
        ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen)
    run = run_task(ros, scen, report)
    run.wait_for("starting", 180)
    time.sleep(2.0)
    ros.roscore.send(signal.SIGKILL, with_descendants=True)   # master and all
    killed = time.monotonic()
    rc = wait(run, 60)
    assert time.monotonic() - killed < 30, run.output()
    check_faulted(run, report, rc, "station (ros): the ROS master at", "roscore died?")


def test_the_simulated_robot_dying_stops_ros_time_which_is_a_named_fault(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    robot = start_robot(ros, scen)
    run = run_task(ros, scen, report)
    run.wait_for("starting", 180)
    time.sleep(2.0)
    robot.send(signal.SIGKILL)       # no more /clock: ROS time stands still
    rc = wait(run, 60)
    check_faulted(run, report, rc, "runner: ROS time stopped at",
                  "of wall time (clock_stall_s = 5.0); with /use_sim_time, no /clock is coming")


def test_sigint_stops_the_runner_safely_and_writes_the_report(ros, tmp_path):
    scen, report = scenario(tmp_path, 1), tmp_path / "run.json"
    start_robot(ros, scen)
    run = run_task(ros, scen, report)
    run.wait_for("starting", 180)
    time.sleep(2.0)
    run.send(signal.SIGINT)
    rc = wait(run, 60)
    log = run.output()
    assert rc == 130, log
    doc = json.loads(report.read_text())
    assert doc["stopped"] == "interrupted by SIGINT" and doc["fault"] == "", log
    assert doc["safe_stop_held"] == ["arm", "head", "base"], log
    assert "kiip run: interrupted by SIGINT" in log, log
