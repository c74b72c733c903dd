"""The hardware runner's and the simulated pile robot's small parts on hand-made inputs
(task.hardware, task.sim_robot): the robot-side report, the Diagram's clock on ROS time, the
stalled-clock fault, the grasp action's end, the base's set-point and the fault options.
The whole loop over a real roscore is tests/test_hardware_task_ros.py."""

import math

import numpy as np
import pytest

from kiip_drake.station.ros import ReceiptQueue, release_until
from kiip_drake.task.hardware import Pacing, RobotFault, RobotRun, RosClock, robot_records
from kiip_drake.task.memory import (AttemptRecord, CarriedReport, FloorSighting, GiveUp, Item,
                                    TaskMemory)
from kiip_drake.task.report import EpisodeResult
from kiip_drake.task.sim_robot import (GRASP_MIN_S, GRASP_STILL_S, BaseTrack, GraspWatch,
                                       PileFaults, grasp_outcome, parse_pile_fault)
from kiip_drake.validate import InputError


def memory():
    m = TaskMemory()
    m.attempts = [AttemptRecord(1, (0.4, 0.0, 0.42), "g1", success=True, checked=True,
                                hand_after_close_rad=0.22, hand_after_lift_rad=0.21),
                  AttemptRecord(2, (0.41, 0.05, 0.42), "g2", success=False, reason="missed"),
                  AttemptRecord(3, (0.42, 0.05, 0.42), "g3", success=True)]
    m.items = [Item(1, scans=1, scan_sim_s=9.4, predicted="lego/tower", confidence=0.8,
                    bin="lego/tower", outcome="placed"),
               Item(3, scans=1, scan_sim_s=9.5, predicted="lego/ell", confidence=0.1,
                    unknown=True, bin="discard", outcome="dropped", why="unknown: unlike")]
    m.given_up = [GiveUp(np.array([0.5, 0.1, 0.43]), 2, -1, "no grasp")]
    m.carried = [CarriedReport(np.zeros(3), 40, 1, 1, "lego/tower"),
                 CarriedReport(np.ones(3), 12, 3, 2, "")]
    m.floor_sightings = [FloorSighting(np.array([0.3, 0.4, 0.01]), "look at the floor")]
    return m


def test_the_robot_report_has_only_what_the_robot_knows():
    records, attempts = robot_records(memory())
    assert [(r.name, r.bin, r.outcome, r.true_label, r.final_location) for r in records] == [
        ("item1", "lego/tower", "placed", "", ""), ("item2", "discard", "dropped", "", ""),
        ("carried1", "lego/tower", "carried", "", ""), ("carried2", "", "misplaced", "", "")]
    assert records[0].predicted == "lego/tower" and records[1].unknown
    assert (records[0].why, records[1].why) == ("", "unknown: unlike")   # why it was discarded
    assert [(a.index, a.success, a.target_truth, a.held_truth) for a in attempts] == [
        (1, True, -1, -1), (2, False, -1, -1), (3, True, -1, -1)]
    run = RobotRun(EpisodeResult("s", 0, records, attempts, ["e"], None, 0.0, 50.0, 80.0, {}),
                   fault="station (ros): x", stopped="fault", held=["arm", "head", "base"])
    t = run.totals()
    # The dropped item and the carried part with no bin are not in a bin.
    assert t["in_bins"] == {"lego/tower": 2} and t["placed"] == 2
    assert (t["attempts"], t["successful_attempts"]) == (3, 2)
    doc = run.to_json()
    assert doc["ground_truth"] is False and doc["fault"] == "station (ros): x"
    assert doc["safe_stop_held"] == ["arm", "head", "base"] and doc["totals"] == t
    assert doc["objects"][1]["why"] == "unknown: unlike"
    import io
    table = io.StringIO()
    run.print_table(table)
    assert "discard / dropped: unknown: unlike" in table.getvalue()


def test_the_diagram_clock_follows_ros_time_and_is_held_back_instead_of_bursting():
    class Station:
        origins = []

        def set_time_origin(self, t0):
            self.origins.append(t0)

    st, p = Station(), Pacing(1000.0, max_lag_s=0.1)
    assert p.target(1000.5, 0.45, st) == pytest.approx(0.5) and st.origins == []
    # The Diagram is at 0.5 s while ROS time is 1003.0: 2.5 s behind. The origin moves on,
    # the Diagram goes on from where it is.
    assert p.target(1003.0, 0.5, st) == pytest.approx(0.5)
    assert st.origins == [pytest.approx(1002.5)] and p.held_back_s == pytest.approx(2.5)
    assert p.target(1003.05, 0.5, st) == pytest.approx(0.55) and p.hold_backs == 1


def test_messages_are_released_by_their_ros_receive_time():
    now = [10.0]
    q = ReceiptQueue(lambda: now[0])
    for t, item in ((10.0, "a"), (10.2, "b"), (10.5, "c")):
        now[0] = t
        q.put(item)
    assert q.take(release_until(10.0, 0.1)) == ["a"]
    assert q.take(release_until(10.0, 0.2)) == ["b"]
    assert q.take(release_until(None, 0.0)) == ["c"] and q.take(None) == []


class _Rospy:
    t = 5.0

    def get_time(self):
        return self.t


def _watched_clock(monkeypatch):
    """A RosClock (stall_s 2) on a fake rospy and a fake wall clock: (rospy, wall, clock)."""
    wall = [0.0]
    monkeypatch.setattr("kiip_drake.task.hardware.time.monotonic", lambda: wall[0])
    rospy = _Rospy()
    return rospy, wall, RosClock(rospy, stall_s=2.0)


def test_ros_time_that_stops_is_a_named_fault(monkeypatch):
    rospy, wall, clock = _watched_clock(monkeypatch)

    def poll_until(w, step=0.1):      # the runner waiting: a call every 0.1 s
        while wall[0] < w - 1e-9:
            wall[0] = min(w, wall[0] + step)
            t = clock.now()
        return t

    assert clock.now() == 5.0
    assert poll_until(1.9) == 5.0
    rospy.t = 5.5                     # it moved: the watch starts again
    assert poll_until(3.0) == 5.5
    with pytest.raises(RobotFault, match=r"ROS time stopped at 5.500 s: it has not moved for "
                                         r"2\.[01] s of wall time \(clock_stall_s = 2.0\)"):
        poll_until(5.2)
    rospy.t = 0.0
    with pytest.raises(RobotFault, match="ROS time is still 0 after 0.0 s: /use_sim_time"):
        RosClock(rospy, 2.0).wait_until_running(0.0)


def test_a_long_step_of_the_runner_is_not_a_stopped_clock(monkeypatch):
    # The runner was busy for 6 s (one long AdvanceTo); rospy's /clock thread has not caught
    # up at the first call after it. Not a fault; a stall counted from there still is.
    rospy, wall, clock = _watched_clock(monkeypatch)
    assert clock.now() == 5.0
    wall[0] = 6.0
    assert clock.now() == 5.0
    wall[0] = 6.1
    rospy.t = 11.0                    # the backlog arrives
    assert clock.now() == 11.0
    for k in range(1, 30):            # then it really stops
        wall[0] = 6.1 + 0.1 * k
        if wall[0] - 6.1 > 2.0 + 1e-9:
            with pytest.raises(RobotFault, match="ROS time stopped at 11.000 s"):
                clock.now()
            break
        assert clock.now() == 11.0


def test_a_grasp_goal_ends_when_the_hand_has_stopped_stalled_or_closed():
    closed = -0.798
    w, r = grasp_outcome(GraspWatch(), 1.0, [0.8, -1.0, 0.5, 1.0], closed)   # closing
    assert r is None and w == GraspWatch(1.0, None)
    w, r = grasp_outcome(w, 1.1, [0.25, 0.0, 1.1, 1.1], closed)            # still
    assert r is None and w == GraspWatch(1.0, 1.1)
    t_end = 1.0 + max(GRASP_MIN_S, 0.1 + GRASP_STILL_S) + 0.01
    w, r = grasp_outcome(w, t_end, [0.25, 0.01, 1.1, t_end], closed)
    assert r == (1.1, True) and w == GraspWatch()                          # on an object
    w, _ = grasp_outcome(GraspWatch(), 0.0, [closed, 0.0, 0.3, 0.0], closed)
    _, r = grasp_outcome(w, 1.0, [closed, 0.0, 0.3, 1.0], closed)
    assert r == (0.3, False)                                               # on nothing


def test_the_base_set_point_goes_linearly_to_the_goal_by_its_duration():
    track = BaseTrack((0.0, 0.0, 0.0), (0.2, -0.1, 0.4), 10.0, 2.0, ((0.2, -0.1, 0.4), 2.0))
    np.testing.assert_allclose(track.value(9.0), [0, 0, 0])
    np.testing.assert_allclose(track.value(11.0), [0.1, -0.05, 0.2])
    np.testing.assert_allclose(track.value(20.0), [0.2, -0.1, 0.4])
    np.testing.assert_allclose(BaseTrack(goal=(1.0, 2.0, 3.0)).value(0.0), [1, 2, 3])


def test_pile_robot_faults_parse_and_bad_ones_are_named():
    f = PileFaults()
    for text in ("odometry-stop:2", "joint-stop:0.5", "grasp-silent", "base-offset:0.1"):
        f = parse_pile_fault(text, f)
    assert f == PileFaults(2.0, 0.5, True, 0.1)
    for text, fragment in (("base-offset:2", "base-offset:2"), ("odometry-stop:nan", "nan"),
                           ("grasp-silent:1", "not a fault of the pile robot"),
                           ("depth-stop:1", "not a fault of the pile robot")):
        with pytest.raises(InputError, match=fragment):
            parse_pile_fault(text, PileFaults())
    assert math.isinf(PileFaults().odometry_stop_after_s)


# --- the commands refuse what they cannot do, naming it, before any work ------------------------

PILE_YAML = ("objects:\n  - name: lego/tower@rebuilt\nstation:\n  fidelity: dynamic\n"
             "pile:\n  num_objects: 1\n")


@pytest.mark.parametrize("argv, fragment", [
    (["sim-robot", "--lcm", "--lcm-url", "memq://", "--scenario", "{pile}"],
     "LCM URL 'memq://': memq:// reaches only this process, so no kiip run could talk to "
     "this robot"),
    (["sim-robot", "--ros", "--lcm-url", "udpm://239.255.76.67:7667", "--scenario", "{pile}"],
     "--lcm-url is for --lcm"),
    (["sim-robot", "--lcm", "--scenario", "{pile}", "--station-config", "{tmp}/none.yaml"],
     "none.yaml"),
    (["sim-robot", "--ros", "--object", "box:0.05,0.03,0.07", "--truth-json", "{tmp}/t.json"],
     "--truth-json needs --scenario"),
    (["sim-robot", "--ros", "--object", "box:0.05,0.03,0.07", "--depth-rate-hz", "10"],
     "--depth-rate-hz needs --scenario"),
    (["sim-robot", "--ros", "--scenario", "{pile}", "--fault", "base-offset:5"],
     "'base-offset:5': value '5': expected a number <= 1.0"),
    (["sim-robot", "--ros", "--scenario", "{pile}", "--fault", "arm-stuck:yes"],
     "'arm-stuck:yes': unknown fault"),
    (["sim-robot", "--ros", "--scenario", "{pile}", "--depth-rate-hz", "0"], "'0'"),
    (["sim-robot", "--ros", "--scenario", "{nopile}"], "has no 'pile:' section"),
    (["run", "{pile}", "--backend", "ros", "--meshcat"],
     "--meshcat / --html show the simulation's ground truth"),
    (["run", "{lcmpile}", "--backend", "lcm"], "station !Lcm: lcm_url 'memq://' reaches only "
     "this process, where no robot runs"),
    (["run", "{pile}", "--backend", "lcm", "--meshcat"], "--meshcat / --html show the "
     "simulation's ground truth; on the robot (--backend ros / lcm) there is none"),
    (["run", "{pile}", "--backend", "usb"], "invalid choice: 'usb'"),
])
def test_pile_robot_and_runner_bad_input_is_named(tmp_path, capsys, argv, fragment):
    from kiip_drake.cli import main

    (tmp_path / "pile.yaml").write_text(PILE_YAML)
    (tmp_path / "nopile.yaml").write_text("objects:\n  - name: lego/tower@rebuilt\n")
    (tmp_path / "lcmpile.yaml").write_text(PILE_YAML.replace(
        "station:\n  fidelity: dynamic\n", "station: !Lcm\n  lcm_url: memq://\n"))
    argv = [a.format(pile=tmp_path / "pile.yaml", nopile=tmp_path / "nopile.yaml",
                     lcmpile=tmp_path / "lcmpile.yaml", tmp=tmp_path) for a in argv]
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert fragment in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lcmpile.yaml", "nopile.yaml",
                                                           "pile.yaml"]


# --- the simulated pile robot's Diagram, on fake transports (no ROS) --------------------------

class FakeScan:
    """RosRobotTransport's interface: records what is published, serves set commands."""

    def __init__(self):
        self.command, self.joints, self.depths = {}, [], []
        self.commands_received = 0

    def latest_command(self):
        return dict(self.command)

    def publish_joint_state(self, stamp_s, names, q, v, effort=None):
        self.joints.append((stamp_s, list(names), np.array(q), np.array(effort)))

    def publish_depth(self, stamp_s, seq, depth_m, encoding=None):
        self.depths.append((stamp_s, depth_m.shape))


class FakeTask:
    """RosTaskRobotTransport's interface: a base goal, a held grasp goal it lets finish."""

    def __init__(self):
        self.base, self.effort, self.held, self.finished, self.odometry = None, 0.0, False, [], []

    def latest_base_goal(self):
        return self.base

    def grasp_goal_held(self):
        return self.held

    def grasp_command(self):
        return self.effort

    def finish_grasp(self, effort, stalled):
        self.finished.append((effort, stalled))
        self.held = False
        return True

    def publish_odometry(self, stamp_s, *values):
        self.odometry.append((stamp_s, values))


def test_the_simulated_pile_robot_publishes_measurements_only_and_follows_commands(tmp_path):
    from pydrake.systems.analysis import Simulator

    from kiip_drake import station as ports
    from kiip_drake.scenario import load_scenario
    from kiip_drake.task.episode import park_objects
    from kiip_drake.task.sim_robot import build_pile_robot

    (tmp_path / "pile.yaml").write_text(PILE_YAML)
    scan, task, clock = FakeScan(), FakeTask(), []
    robot = build_pile_robot(load_scenario(tmp_path / "pile.yaml"), seed=0, scan=scan,
                             task=task, clock=clock.append, depth_period_s=0.1)
    # The bridge reads the station's measured ports only, never its ground truth.
    sd = robot.station.diagram
    feeding = [out for (system, _), out in robot.diagram.connection_map().items()
               if system.get_name() == robot.bridge.get_name()]
    assert len(feeding) == robot.bridge.num_input_ports()
    names = {s.get_output_port(int(k)).get_name() for s, k in feeding
             if s.get_name() == sd.get_name()}
    assert names == {ports.ARM_STATE_MEASURED, ports.DEPTH_IMAGE, ports.DEPTH_STAMP,
                     ports.BASE_ODOMETRY, ports.HAND_STATE_MEASURED}
    assert not names & set(ports.SIM_ONLY_PORTS)

    simulator = Simulator(robot.diagram)
    context = simulator.get_mutable_context()
    park_objects(robot.station, context, robot.q_home, robot.objects)
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    assert not (scan.joints or scan.depths or task.odometry or clock)   # not up yet
    robot.bridge.go_live(1000.0)
    task.base = ([0.05, 0.0, 0.0], 0.5)
    task.effort, task.held = 0.5, True                                  # a grasp goal
    simulator.AdvanceTo(1.2)
    stamp, joint_names, q, effort = scan.joints[-1]
    assert joint_names[-1] == "hand_motor_joint" and np.isnan(effort[:-1]).all()
    assert math.isfinite(effort[-1])
    assert 1001.1 < stamp <= 1001.2 and 1001.1 < clock[-1] <= 1001.2
    assert len(scan.depths) >= 9 and scan.depths[-1][1] == (480, 640)
    # The base went to the goal along its set-point; the hand closed on nothing and stopped:
    # the grasp goal ended, not stalled (fully closed).
    assert task.odometry[-1][1][0] == pytest.approx(0.05, abs=0.01)
    assert task.finished and task.finished[0][1] is False, task.finished
    assert q[-1] < robot.q_home[-1]
    assert {o["name"]: o["final_location"] for o in robot.final_locations(context)} == {
        "obj0": "floor"}   # parked beside the table: never dropped in this test


def test_scan_grids_join_the_robots_classified_grids_with_what_each_attempt_held():
    import types

    from kiip_drake.task.memory import Item
    from kiip_drake.task.observer import TruthRecords
    from kiip_drake.task.report import scan_grids

    g = np.zeros((3, 3, 3), np.uint8)
    g[1, 1, 1] = 1
    memory = types.SimpleNamespace(items=[
        Item(attempt=1, predicted="a", confidence=0.75, unknown=False, grid=g),
        Item(attempt=2),                                     # dropped before classifying
        Item(attempt=4, predicted="b", confidence=0.25, unknown=True, grid=2 * g)])
    truth = TruthRecords(attempt_held={1: 1, 2: 0})    # attempt 4: not known
    objects = [types.SimpleNamespace(label="lego/tower"), types.SimpleNamespace(label="lego/ell")]
    out = scan_grids(memory, truth, objects)
    assert [(s["attempt"], s["object"], s["true_label"], s["predicted"], s["confidence"],
             s["unknown"]) for s in out] == [(1, 1, "lego/ell", "a", 0.75, False),
                                             (4, -1, "", "b", 0.25, True)]
    assert out[0]["occupancy"].dtype == np.uint8 and int(out[1]["occupancy"].sum()) == 2


def test_the_simulation_report_gives_the_reason_of_each_discard_and_give_up():
    """join_report: a discarded item keeps the planner's reason, an object given up on
    the give-up's reason; the table prints them after the outcome."""
    import io
    from types import SimpleNamespace

    from kiip_drake.task.observer import TruthRecords
    from kiip_drake.task.report import join_report, print_table

    import dataclasses as dc

    m = memory()
    m.items[1] = dc.replace(m.items[1], outcome="placed")       # into the discard bin
    truth = TruthRecords(attempt_target={1: 0, 2: 1, 3: 1}, attempt_held={1: 0, 3: 1},
                         look_positions={2: np.array([[0.4, 0.0, 0.42], [0.41, 0.05, 0.42],
                                                      [0.5, 0.1, 0.43]])})
    objects = [SimpleNamespace(name=f"obj{i}", label=lab)
               for i, lab in enumerate(("lego/tower", "lego/ell", "lego/cross"))]
    records, _ = join_report(m, truth, objects, final_locations=["bin:lego/tower",
                                                                 "bin:discard", "table"],
                             final_xyz=np.zeros((3, 3)))
    assert [(r.outcome, r.why) for r in records] == [
        ("placed", ""), ("placed", "unknown: unlike"), ("given_up", "no grasp")]
    table = io.StringIO()
    print_table(EpisodeResult("s", 0, records, [], [], True, 0.0, 1.0, 1.0, {}), table)
    assert "given_up (table): no grasp" in table.getvalue()
    # An item the robot saw land on the floor (misplaced, then a floor sighting) stays
    # knocked off even when a carried report points at where it lay in the pile.
    m.items[1] = dc.replace(m.items[1], outcome="misplaced")
    m.carried = [CarriedReport(np.array([0.41, 0.05, 0.42]), 30, 1, 2, "lego/cross")]
    m.floor_sightings = [FloorSighting(np.array([0.5, -0.34, 0.01]), "after")]
    xyz = np.zeros((3, 3))
    xyz[1] = [0.5, -0.345, 0.008]
    records, _ = join_report(m, truth, objects, final_locations=["bin:lego/tower", "floor",
                                                                 "table"], final_xyz=xyz)
    assert records[1].outcome == "knocked_off"


def test_two_objects_picked_together_into_discard_are_both_joined_to_the_truth():
    """join_report for the discard of two objects still together after their re-grasp
    (handlers._h_classify): the carried report is at the picked segment's centre, here 1 cm
    from the held object and 2.6 cm from the other; the held one is excluded, so the other is
    the one carried, and a third object 11 cm away stays on the table."""
    from types import SimpleNamespace

    from kiip_drake.task.observer import TruthRecords
    from kiip_drake.task.report import join_report

    m = TaskMemory()
    m.attempts = [AttemptRecord(1, (0.40, 0.0, 0.42), "g1", success=True, checked=True)]
    m.items = [Item(1, scans=2, scan_sim_s=18.7, predicted="lego/ell", confidence=0.9,
                    bin="discard", outcome="placed", why="two objects, after 1 re-grasp(s)")]
    look = np.array([[0.40, 0.0, 0.42], [0.43, 0.02, 0.42], [0.50, 0.07, 0.43]])
    m.carried = [CarriedReport(np.array([0.41, 0.0, 0.42]), 0, 1, 5, "discard")]
    truth = TruthRecords(attempt_target={1: 0}, attempt_held={1: 0}, look_positions={5: look})
    objects = [SimpleNamespace(name=f"obj{i}", label=lab)
               for i, lab in enumerate(("lego/cross", "lego/bridge", "lego/tower"))]
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:discard", "bin:discard", "table"], final_xyz=np.zeros((3, 3)))
    assert [(r.outcome, r.bin) for r in records] == [
        ("placed", "discard"), ("carried", "discard"), ("left", "")]
    assert records[0].why == "two objects, after 1 re-grasp(s)"
    # Without the look before the pick, nothing is joined: the other object stays "left".
    truth = TruthRecords(attempt_target={1: 0}, attempt_held={1: 0})
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:discard", "bin:discard", "table"], final_xyz=np.zeros((3, 3)))
    assert records[1].outcome == "left"
    # The bridge lifted from the table by a later attempt (and dropped during its scan, on
    # the floor) was not carried along with pick 1: the claim is not joined to it.
    m.attempts.append(AttemptRecord(2, (0.43, 0.02, 0.42), "g2", success=True, checked=True))
    m.items.append(Item(2, scans=1, scan_sim_s=9.0, outcome="dropped"))
    truth = TruthRecords(attempt_target={1: 0, 2: 1}, attempt_held={1: 0, 2: 1},
                         look_positions={5: look})
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:discard", "floor", "table"], final_xyz=np.zeros((3, 3)))
    assert [r.outcome for r in records] == ["placed", "knocked_off", "left"]


def test_an_object_set_down_and_picked_again_is_one_line_of_the_robot_report():
    m = TaskMemory()
    m.attempts = [AttemptRecord(1, (0.4, 0.0, 0.42), "g1", success=True, checked=True),
                  AttemptRecord(2, (0.5, 0.08, 0.42), "g2", success=True, checked=True,
                                purpose="re-grasp of attempt 1 (unsure: x)")]
    m.items = [Item(1, scans=1, scan_sim_s=9.0, predicted="lego/ell", confidence=0.6,
                    outcome="set_down", why="re-grasp: unsure: x"),
               Item(2, scans=1, scan_sim_s=9.5, predicted="lego/ell", confidence=0.9,
                    bin="lego/ell", outcome="placed", regrasp_of=1)]
    records, attempts = robot_records(m)
    assert len(records) == 1
    r = records[0]
    assert (r.name, r.attempts, r.regrasps, r.scans, r.bin, r.outcome, r.confidence) == (
        "item1", 2, 1, 2, "lego/ell", "placed", 0.9)
    assert r.scan_sim_s == 18.5
    assert attempts[1].purpose == "re-grasp of attempt 1 (unsure: x)"
    # The second pick lost at its scan and then seen in the discard bin (fell_into_bin): in
    # that bin, with the first scan's answer (the lost scan was never classified).
    from kiip_drake.task.report import FELL_INTO_BIN, IN_BIN_OUTCOMES
    lost = TaskMemory(attempts=m.attempts, items=[
        m.items[0], Item(2, scans=0, bin="discard", outcome=FELL_INTO_BIN, regrasp_of=1)])
    (r,), _ = robot_records(lost)
    assert (r.bin, r.outcome, r.predicted, r.confidence) == ("discard", FELL_INTO_BIN,
                                                              "lego/ell", 0.6)
    assert r.outcome in IN_BIN_OUTCOMES
    # The simulation's report joins both to the one object the truth says both attempts held;
    # set down and never picked again, it is left on the table.
    from types import SimpleNamespace

    from kiip_drake.task.observer import TruthRecords
    from kiip_drake.task.report import join_report

    truth = TruthRecords(attempt_target={1: 0, 2: 0}, attempt_held={1: 0, 2: 0})
    objects = [SimpleNamespace(name="obj0", label="lego/ell")]
    records, _ = join_report(m, truth, objects, final_locations=["bin:lego/ell"],
                             final_xyz=np.zeros((1, 3)))
    r = records[0]
    assert (r.attempts, r.regrasps, r.scans, r.outcome, r.bin, r.confidence) == (
        2, 1, 2, "placed", "lego/ell", 0.9)
    m.items = m.items[:1]
    records, _ = join_report(m, TruthRecords(attempt_target={1: 0}, attempt_held={1: 0}),
                             objects, final_locations=["table"], final_xyz=np.zeros((1, 3)))
    assert (records[0].outcome, records[0].regrasps, records[0].why) == (
        "left", 1, "re-grasp: unsure: x")


def test_a_carried_report_is_joined_to_the_object_whose_surface_it_lies_on_at_the_look():
    """join_report matches a carried report to the object whose surface, posed as at the look
    before the pick, is nearest the vanished voxels' centre: here the far end of an ell 11 cm
    long whose origin is at its other end, 10 cm away (seed 72 at 1408c5e: a 6 cm radius on
    the origin matched nothing and the ell, carried into its bin, was reported left). With the
    ell turned about z at the look, the same point is off it and nothing is joined, wherever
    the ell ended. A point inside an object is on it."""
    from types import SimpleNamespace

    from pydrake.math import RigidTransform, RotationMatrix

    from kiip_drake.objects.spec import ObjectModel, Part
    from kiip_drake.task.observer import TruthRecords
    from kiip_drake.task.report import join_report

    ell = ObjectModel("ell", [Part("box", (0.11, 0.03, 0.02), RigidTransform([0.055, 0, 0])),
                              Part("box", (0.03, 0.05, 0.02), RigidTransform([0.095, 0.04, 0]))])
    cube = ObjectModel("cube", [Part("box", (0.03, 0.03, 0.03))])
    objects = [SimpleNamespace(name="obj0", label="lego/tower", model=cube),
               SimpleNamespace(name="obj1", label="lego/ell", model=ell)]
    m = TaskMemory()
    m.attempts = [AttemptRecord(1, (0.40, 0.0, 0.42), "g1", success=True, checked=True)]
    m.items = [Item(1, scans=1, scan_sim_s=9.0, predicted="lego/tower", confidence=0.9,
                    bin="lego/tower", outcome="placed")]
    # The ell's origin at (0.30, 0.10); the vanished voxels' centre on top of its far end.
    look = np.array([[0.40, 0.0, 0.42], [0.30, 0.10, 0.41]])
    m.carried = [CarriedReport(np.array([0.39, 0.14, 0.42]), 26, 1, 3, "lego/ell")]
    kw = dict(final_locations=["bin:lego/tower", "bin:lego/ell"], final_xyz=np.zeros((2, 3)))
    flat = np.stack([np.eye(3)] * 2)
    truth = TruthRecords(attempt_target={1: 0}, attempt_held={1: 0}, look_positions={3: look},
                         look_rotations={3: flat})
    records, _ = join_report(m, truth, objects, **kw)
    assert [(r.outcome, r.bin) for r in records] == [("placed", "lego/tower"),
                                                     ("carried", "lego/ell")]
    # By its origin alone (no orientations recorded), 10 cm is too far: left.
    truth.look_rotations = {}
    records, _ = join_report(m, truth, objects, **kw)
    assert records[1].outcome == "left"
    # The ell turned 180 degrees about z at the look: its far end is at (0.21, 0.06) and its
    # nearest point 9.3 cm from the report's, which lies on nothing.
    # (The ell ending right at the report's point changes nothing: only the look counts.)
    turned = flat.copy()
    turned[1] = RotationMatrix.MakeZRotation(np.pi).matrix()
    truth.look_rotations = {3: turned}
    kw["final_xyz"] = np.array([[0.26, 0.245, 0.41], [0.39, 0.14, 0.42]])
    records, _ = join_report(m, truth, objects, **kw)
    assert records[1].outcome == "left"
    # A point inside an object is on it (distance 0), not 8 mm from its faces: here the
    # centre of a 16 mm cube, 8 mm from its faces and from the face of the cube touching it
    # (listed first), which is not taken instead.
    small = ObjectModel("c16", [Part("box", (0.016, 0.016, 0.016))])
    objects = [SimpleNamespace(name="obj0", label="lego/tower", model=cube),
               SimpleNamespace(name="obj1", label="lego/cross", model=small),
               SimpleNamespace(name="obj2", label="lego/tower", model=small)]
    look = np.array([[0.40, 0.0, 0.42], [0.30, 0.116, 0.41], [0.30, 0.10, 0.41]])
    m.carried = [CarriedReport(np.array([0.30, 0.10, 0.41]), 26, 1, 3, "lego/tower")]
    truth = TruthRecords(attempt_target={1: 0}, attempt_held={1: 0}, look_positions={3: look},
                         look_rotations={3: np.stack([np.eye(3)] * 3)})
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:lego/tower", "table", "bin:lego/tower"], final_xyz=np.zeros((3, 3)))
    assert [r.outcome for r in records] == ["placed", "left", "carried"]
    # The object the report's point lies in was picked and placed by the robot itself later
    # (an item of its own): the claim is of another object, the nearest one left within
    # 6 cm, here the cube touching it.
    m.attempts.append(AttemptRecord(2, (0.30, 0.10, 0.42), "g2", success=True, checked=True))
    m.items.append(Item(2, scans=1, scan_sim_s=9.0, predicted="lego/tower", confidence=0.9,
                        bin="lego/tower", outcome="placed"))
    truth.attempt_target[2] = truth.attempt_held[2] = 2
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:lego/tower", "bin:lego/tower", "bin:lego/tower"], final_xyz=np.zeros((3, 3)))
    assert [(r.outcome, r.bin) for r in records] == [
        ("placed", "lego/tower"), ("carried", "lego/tower"), ("placed", "lego/tower")]


def test_the_truth_check_takes_an_unconfirmed_placement_as_its_bin_or_the_floor():
    """truth_disagreements on hand-made reports: "unconfirmed" (let go over the bin, too little
    new seen there and nothing new on the floor) agrees with the bin it names and with the
    floor, not with the table or another bin; "placed" agrees with its bin only."""
    from kiip_drake.task.report import truth_disagreements

    def doc(outcome, loc):
        return dict(objects=[dict(name="obj0", outcome=outcome, bin="lego/ell",
                                  final_location=loc)], attempts=[])

    for loc in ("bin:lego/ell", "floor"):
        assert truth_disagreements(doc("unconfirmed", loc)) == [], loc
    assert truth_disagreements(doc("unconfirmed", "table")) == [
        "obj0: reported unconfirmed in bin 'lego/ell', truth table"]
    assert truth_disagreements(doc("unconfirmed", "bin:lego/tower")) == [
        "obj0: reported unconfirmed in bin 'lego/ell', truth bin:lego/tower",
        "obj0: reported unconfirmed, truth bin:lego/tower"]
    assert truth_disagreements(doc("placed", "bin:lego/ell")) == []
    assert truth_disagreements(doc("placed", "floor")) == [
        "obj0: reported placed in bin 'lego/ell', truth floor"]
