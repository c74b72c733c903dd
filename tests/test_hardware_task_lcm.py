"""The whole pile task over LCM, in one process on ``memq://``: the simulated robot of
``kiip sim-robot --lcm --scenario`` (``task.sim_robot.PileServer`` on ``lcm_robot_link``)
behind the LCM task station's channels, and ``kiip run --backend lcm``'s runner
(``task.hardware.run_on_robot``) on the LCM task station. They share only the DrakeLcm (memq
reaches nothing else) and take turns on the robot's clock (``LockstepClock``). The robot's
report knows objects only as what it picked; the bins it reports are checked against the
simulated robot's ground truth."""

import collections
import dataclasses as dc

import pytest
from pydrake.lcm import DrakeLcm

from kiip_drake.learning.checkpoint import load_checkpoint
from kiip_drake.pile.classify import all_unknown, from_trained_model
from kiip_drake.scenario import load_scenario
from kiip_drake.station.lcm import LcmStationConfig
from kiip_drake.task.hardware import RobotFault, run_on_robot
from kiip_drake.task.report import IN_BIN_OUTCOMES
from kiip_drake.task.sim_robot import LockstepClock, PileServer, lcm_robot_link
from tests.helpers import PerScan, tiny_pile_model
from tests.test_hardware_task_ros import PILE

SEED = 3


def pile(tmp_path, n, *, max_regrasps=0):
    path = tmp_path / f"pile{n}.yaml"
    path.write_text(PILE.format(n=n).replace("max_regrasps_per_object: 0",
                                             f"max_regrasps_per_object: {max_regrasps}"))
    return load_scenario(path)


def in_bins(objects, key):
    return collections.Counter(key(o) for o in objects if key(o))


def test_the_robot_clears_a_pile_over_lcm_with_a_regrasp_and_reports_the_bins_the_truth_has(
        tmp_path):
    # With re-grasps (PILE has none): the re-grasp over the robot's ports is tested here. One
    # object (two until session 28, for the test phase's time): its re-grasp already takes the
    # loop round twice over the ports (look, grasp, lift, scan; set down, look again, grasp,
    # scan, place), and notebook 03 clears two objects.
    scenario = pile(tmp_path, 1, max_regrasps=1)
    lcm = DrakeLcm("memq://")
    config = LcmStationConfig(lcm_url="memq://", use_sim_clock=True)
    server = PileServer(scenario, seed=SEED, link=lcm_robot_link(config, lcm=lcm),
                        depth_period_s=1.0 / 15.0, sleeping=True)
    assert server.start().settled
    model = from_trained_model(load_checkpoint(tiny_pile_model(tmp_path)))

    def answer(scan, occupancy):
        # The tiny model's labels, unsure of the first scan only (one re-grasp, not one per
        # object: each costs a set-down, a pick and a scan). Per scan, not per call: the
        # planner classifies the grid after each view.
        label, conf, unknown = model(occupancy)
        return label, 0.55 if scan == 0 else max(conf, 0.95), False

    classify = PerScan(answer)

    written = []
    run = run_on_robot(dc.replace(scenario, station=config), seed=SEED, classify=classify,
                       lcm=lcm, clock=LockstepClock(server), write_report=written.append,
                       log=None, max_episode_s=600.0)
    doc = run.to_json()
    assert written == [run]
    assert doc["backend"] == "lcm" and doc["ground_truth"] is False
    assert doc["fault"] == "" and doc["stopped"] == "done", doc["events"][-5:]
    # The robot knows objects only as what it picked: no names, labels or final locations
    # of the simulation's.
    assert doc["objects"] and all(o["name"].startswith(("item", "carried"))
                                  and o["true_label"] == "" and o["final_location"] == ""
                                  for o in doc["objects"]), doc["objects"]
    truth = server.final_locations()
    assert {o["name"] for o in truth} == {"obj0"}
    actual = in_bins(truth, lambda o: o["final_location"].removeprefix("bin:")
                     if o["final_location"].startswith("bin:") else "")
    reported = in_bins(doc["objects"], lambda o: o["bin"] if o["outcome"] in IN_BIN_OUTCOMES
                       else "")
    assert reported == actual, (reported, truth, doc["events"])
    assert sum(actual.values()) == 1, truth           # the pile is cleared
    assert server.robot.bridge.grasps_finished >= 2   # by the grasp goals on the channels
    assert doc["totals"]["placed"] == 1
    # The grids it classified, kept unlabelled for a person to label (kiip run --save-scans).
    # (The first scan is unsure: the robot re-grasps that object, over LCM too, and the report
    # keeps one line per object.)
    assert len(run.result.scans) == 2                # the first pick and the re-grasp
    assert len({sc["attempt"] for sc in run.result.scans}) == len(run.result.scans)
    assert all(sc["true_label"] == "" and sc["occupancy"].any() for sc in run.result.scans)
    regrasps = sum(a.purpose.startswith("re-grasp") for a in run.result.attempts)
    assert regrasps == 1, doc["events"]
    assert sum(o.regrasps for o in run.result.objects) == regrasps


def test_no_robot_on_the_lcm_url_is_a_named_fault_and_a_written_report(tmp_path):
    # Nobody publishes on this memq bus: the runner waits robot_wait_s for the first joint
    # state and odometry, then stops with a fault naming both channels, and writes its report.
    config = LcmStationConfig(lcm_url="memq://")
    written = []
    run = run_on_robot(dc.replace(pile(tmp_path, 1), station=config), seed=SEED,
                       classify=all_unknown, lcm=DrakeLcm("memq://"),
                       write_report=written.append, log=None, robot_wait_s=0.3)
    assert written == [run] and run.stopped == "fault"
    assert run.fault.startswith("runner: no message on HSR_JOINT_STATE, HSR_BASE_ODOMETRY "
                                "within 0.3 s (robot_wait_s) on memq://"), run.fault
    assert run.to_json()["backend"] == "lcm" and run.result.objects == []


def test_the_robots_lcm_clock_that_stops_is_a_named_fault(monkeypatch):
    from drake import lcmt_header

    from kiip_drake.task.hardware import LcmClock

    wall = [0.0]
    monkeypatch.setattr("kiip_drake.task.hardware.time.monotonic", lambda: wall[0])
    lcm = DrakeLcm("memq://")
    clock = LcmClock(lcm, "HSR_CLOCK", stall_s=2.0)
    with pytest.raises(RobotFault, match="the robot's clock on HSR_CLOCK is still 0 after "
                                         "0.0 s: use_sim_clock is set but nothing publishes "
                                         "HSR_CLOCK"):
        clock.wait_until_running(0.0)

    def tick(utime):
        msg = lcmt_header()
        msg.utime = utime
        lcm.Publish("HSR_CLOCK", msg.encode())

    tick(5_000_000)
    assert clock.wait_until_running(1.0) == 5.0
    for k in range(1, 20):            # polled every 0.1 s of wall time, moving
        wall[0] = 0.1 * k
        tick(5_000_000 + 100_000 * k)
        assert clock.now() == pytest.approx(5.0 + 0.1 * k)
    tick(4_000_000)                   # an older message does not move it back
    assert clock.now() == pytest.approx(6.9)
    with pytest.raises(RobotFault, match=r"the robot's clock on HSR_CLOCK stopped at 6.900 s: "
                                         r"it has not moved for 2\.[01] s of wall time "
                                         r"\(clock_stall_s = 2.0\); with use_sim_clock, no "
                                         r"clock message is coming"):
        while True:                   # then nothing more comes
            wall[0] += 0.1
            clock.now()
