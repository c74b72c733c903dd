"""The LCM station's task ports (kiip_drake.station.lcm_task): the codecs, and the station in one
Diagram with a small robot on the same memq:// DrakeLcm (the simulated robot's transport,
LcmTaskRobotTransport, driven by a kinematic base and hand), meeting only on the channels.
Diagram time is the robot's clock here, so every timeout is exact and the values are
hand-computable."""

import math

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake import lcmt_robot_plan, lcmt_robot_state

from kiip_drake import station as ports
from kiip_drake.robot import MEASURED_JOINTS
from kiip_drake.station.lcm import (LcmRobotTransport, LcmStationConfig, MakeLcmStation,
                                    encode_robot_state)
from kiip_drake.station.lcm_task import (
    LcmTaskRobotTransport, MakeLcmTaskStation, decode_base_goal, decode_grasp_status,
    decode_hand_state, decode_odometry, encode_base_goal, encode_grasp_status,
    encode_hand_state, encode_odometry)
from kiip_drake.station.stamp_matching import (STATION_FAULT, STATION_STATS,
                                               StampMatchingConfig, StationInputError)
from kiip_drake.station.task_receiver import ACTIVE, PREEMPTED, REJECTED, SUCCEEDED

ODOM = np.array([1.0, -0.5, math.pi / 2, 0.0, 0.1, 0.2])
BASE = ["odom_x", "odom_y", "odom_t"]


# --- codecs -----------------------------------------------------------------------------------

def test_messages_encode_and_decode_back_by_name():
    msg = lcmt_robot_state.decode(encode_odometry(7.0, BASE, *ODOM).encode())
    assert list(msg.joint_name) == BASE + ["odom_x.velocity", "odom_y.velocity",
                                           "odom_t.velocity"]
    # lcmt_robot_state's values are 32-bit floats: 1e-7 relative.
    np.testing.assert_allclose(decode_odometry(msg, BASE, "odom"), np.r_[ODOM, 7.0], rtol=1e-7)
    hand = encode_hand_state(3.0, "hand_motor_joint", 0.6, -0.05, 0.3)
    np.testing.assert_allclose(decode_hand_state(hand, "hand_motor_joint", "hand"),
                               [0.6, -0.05, 0.3, 3.0], rtol=1e-7)
    plan = lcmt_robot_plan.decode(encode_base_goal(5, BASE, [1.3, -0.1, 2.0], 1.5).encode())
    assert plan.utime == 5 and plan.plan[0].utime == 1_500_000
    positions, duration = decode_base_goal(plan, BASE, "goal")
    assert positions == pytest.approx([1.3, -0.1, 2.0], rel=1e-7) and duration == 1.5
    ids = {42: "kiip_grasp_1_0.100"}.get
    done = encode_grasp_status(42, "hand_motor_joint", SUCCEEDED, -0.4, True)
    assert decode_grasp_status(done, "hand_motor_joint", "s", ids) == (
        "result", "kiip_grasp_1_0.100", SUCCEEDED, -0.4, True)
    active = encode_grasp_status(42, "hand_motor_joint", ACTIVE)
    assert list(active.joint_name) == ["status"]
    assert decode_grasp_status(active, "hand_motor_joint", "s", ids) == (
        "status", [("kiip_grasp_1_0.100", ACTIVE)])
    assert decode_grasp_status(encode_grasp_status(0, "hand_motor_joint", 0),
                               "hand_motor_joint", "s", ids) == ("status", [])


def test_the_robots_joint_states_with_efforts_carry_the_hand_state_too():
    lcm, config = DrakeLcm("memq://"), LcmStationConfig(lcm_url="memq://")
    got = {}
    for channel in (config.joint_state_channel, config.hand_state_channel):
        lcm.Subscribe(channel, lambda data, c=channel: got.setdefault(c, []).append(
            lcmt_robot_state.decode(data)))
    robot = LcmRobotTransport(lcm, config)
    q, v = [0.1] * 7 + [0.6], [0.0] * 7 + [-0.05]
    robot.publish_joint_state(2.0, MEASURED_JOINTS, q, None)          # the scan's robot
    robot.publish_joint_state(3.0, MEASURED_JOINTS, q, v, effort=[math.nan] * 7 + [-0.3])
    lcm.HandleSubscriptions(0)
    assert [m.utime for m in got[config.joint_state_channel]] == [2_000_000, 3_000_000]
    (hand,) = got[config.hand_state_channel]
    np.testing.assert_allclose(decode_hand_state(hand, "hand_motor_joint", "hand"),
                               [0.6, -0.05, -0.3, 3.0], rtol=1e-7)


def test_malformed_messages_are_errors_naming_the_bad_value():
    swapped = encode_robot_state(1, ["x", "odom_y", "odom_t"] + [j + ".velocity" for j in BASE],
                                 ODOM)
    with pytest.raises(StationInputError, match=r"on C lacks joints \['odom_x'\]"):
        decode_odometry(swapped, BASE, "odometry on C")
    nan = encode_odometry(1.0, BASE, *np.r_[ODOM[:4], np.nan, ODOM[5]])
    with pytest.raises(StationInputError, match=r"has non-finite values \{'odom_y.velocity': "
                                                r"nan\}"):
        decode_odometry(nan, BASE, "odometry on C")
    short = encode_robot_state(1, ["hand_motor_joint"], [0.5])
    with pytest.raises(StationInputError, match=r"lacks joints \['hand_motor_joint.velocity', "
                                                r"'hand_motor_joint.effort'\]"):
        decode_hand_state(short, "hand_motor_joint", "hand")
    odd = encode_robot_state(42, ["status"], [2.5])
    with pytest.raises(StationInputError, match="has status 2.5; expected an actionlib"):
        decode_grasp_status(odd, "hand_motor_joint", "s", str)
    with pytest.raises(StationInputError, match="a base goal needs at least one state, got "
                                                "num_states 0 and 0 states"):
        decode_base_goal(lcmt_robot_plan(), BASE, "goal")


def test_config_errors_name_the_bad_value():
    import dataclasses as dc

    for change, text in ((dict(odometry_timeout_s=0.0), r"odometry_timeout_s=0.0 must be"),
                         (dict(base_joints=["odom_x"]), r"base_joints=\['odom_x'\]"),
                         (dict(grasp_effort_sign=2.0), "grasp_effort_sign=2.0"),
                         (dict(odometry_channel="HSR_JOINT_STATE"),
                          "odometry_channel='HSR_JOINT_STATE' is also its joint_state_channel"),
                         (dict(grasp_status_channel=""), "grasp_status_channel must not be"),
                         (dict(task_poll_period_s=0.05), r"task_poll_period_s=0.05 must be in")):
        with pytest.raises(ValueError, match=text):
            dc.replace(LcmStationConfig(), **change).validate()


# --- the station and a robot on one memq:// bus -----------------------------------------------

class KinematicRobot(LeafSystem):
    """The robot's side, every 20 ms of Diagram time (its clock): publishes joint states and,
    while ``odometry_on``, the odometry of ``pose`` (moving to the newest base goal at the
    speed its duration implies when ``drive``), and the hand state; while the grasp effort is
    positive the hand closes at 1 rad/s until it meets an object at 0.2 rad and, with
    ``answer``, then ends the goal as stalled; otherwise it follows the gripper's position
    command. A grasp-status heartbeat every 0.2 s."""

    def __init__(self, lcm, config, *, drive=True, answer=True, serve_grasp=True,
                 odometry_on=True):
        super().__init__()
        self.task = LcmTaskRobotTransport(lcm, config, serve_grasp=serve_grasp)
        self.body = LcmRobotTransport(lcm, config)
        self.drive, self.answer, self.odometry_on = drive, answer, odometry_on
        self.pose, self.q_hand, self.stalls, self.q_arm = ODOM[:3].copy(), 1.0, 0, 0.1
        self._goal, self._goal_t, self._t = None, 0.0, None
        self.DeclarePeriodicPublishEvent(0.02, 0.0, self._tick)

    def _tick(self, context):
        now = context.get_time()
        dt = 0.0 if self._t is None else now - self._t
        self._t = now
        velocity = np.zeros(3) if self.drive else ODOM[3:6]
        goal = self.task.latest_base_goal()
        if self.drive and goal is not None:
            if goal is not self._goal:
                self._goal, self._goal_t = goal, now
            left = max(goal[1] - (now - self._goal_t), dt, 1e-9)
            velocity = (np.asarray(goal[0]) - self.pose) / left
            self.pose = self.pose + velocity * min(dt, left)
        effort = self.task.grasp_command()
        if effort > 0:
            self.q_hand = max(0.2, self.q_hand - dt)
            if self.q_hand == 0.2 and self.answer and self.task.grasp_goal_held():
                self.task.finish_grasp(effort, stalled=True)
                self.stalls += 1
        else:
            self.q_hand = self.body.latest_command().get("hand_motor_joint", self.q_hand)
        if self.odometry_on:
            self.task.publish_odometry(now, *self.pose, *velocity)
        self.task.publish_hand_state(now, self.q_hand, 0.0, -effort)
        self.body.publish_joint_state(now, MEASURED_JOINTS, [self.q_arm] * 7 + [self.q_hand],
                                      None)
        if round(now / 0.02) % 10 == 0:
            self.task.publish_status()


class Spy:
    """Every message on the named channels, decoded: channel -> [(Diagram time, message)]."""

    def __init__(self, lcm, channels, clock):
        self.got = {c: [] for c in channels}
        for channel, kind in channels.items():
            lcm.Subscribe(channel, lambda data, c=channel, k=kind:
                          self.got[c].append((clock(), k.decode(data))))


class Rig:
    """MakeLcmTaskStation and a KinematicRobot in one Diagram on one memq:// DrakeLcm."""

    def __init__(self, *, robot=True, **kw):
        self.lcm = DrakeLcm("memq://")
        robot_kw = {k: kw.pop(k) for k in ("drive", "answer", "serve_grasp", "odometry_on")
                    if k in kw}
        # No depth here: the stamp matcher's start-up fault must not come first.
        self.config = LcmStationConfig(lcm_url="memq://", **kw,
                                       matching=StampMatchingConfig(startup_timeout_s=60.0))
        builder = DiagramBuilder()
        self.station = MakeLcmTaskStation(self.config, lcm=self.lcm)
        builder.AddSystem(self.station.diagram)
        self.robot = builder.AddSystem(KinematicRobot(self.lcm, self.config, **robot_kw)) \
            if robot else None
        self.diagram = builder.Build()
        self.sim = Simulator(self.diagram)
        self.ctx = self.sim.get_mutable_context()
        self.sctx = self.station.diagram.GetMyContextFromRoot(self.ctx)
        c = self.config
        self.spy = Spy(self.lcm, {c.base_command_channel: lcmt_robot_plan,
                                  c.grasp_command_channel: lcmt_robot_state,
                                  c.gripper_command_channel: lcmt_robot_state,
                                  c.arm_command_channel: lcmt_robot_state},
                       self.ctx.get_time)
        for name, value in ((ports.ARM_POSITION_COMMANDED, [0.0] * 5),
                            (ports.HEAD_POSITION_COMMANDED, [0.0, 0.0]),
                            (ports.HAND_POSITION_COMMANDED, [1.0]),
                            (ports.HAND_EFFORT_COMMANDED, [0.0])):
            self.set(name, value)
        self.sim.Initialize()

    def set(self, name, value):
        self.station.diagram.GetInputPort(name).FixValue(self.sctx, value)

    def out(self, name):
        return self.station.diagram.GetOutputPort(name).Eval(self.sctx)

    def run_to(self, t):
        self.sim.AdvanceTo(t)
        return self

    def run_until_fault(self, limit_s, step_s=0.01):
        while not self.out(STATION_FAULT):
            assert self.ctx.get_time() < limit_s, f"no fault by {limit_s} s"
            self.sim.AdvanceTo(self.ctx.get_time() + step_s)
        return self.ctx.get_time()

    def bridge_state(self):
        return self.station.bridge._get(self.station.bridge.GetMyContextFromRoot(self.ctx))

    def sent(self, channel):
        return [m for _, m in self.spy.got[channel]]


def test_the_task_station_exports_the_lcm_stations_ports_and_the_task_ports():
    def names(d):
        return ({d.get_input_port(i).get_name() for i in range(d.num_input_ports())},
                {d.get_output_port(i).get_name() for i in range(d.num_output_ports())})

    scan_in, scan_out = names(MakeLcmStation(LcmStationConfig(lcm_url="memq://")).diagram)
    task = MakeLcmTaskStation(LcmStationConfig(lcm_url="memq://"))
    task_in, task_out = names(task.diagram)
    assert task_in == scan_in | {ports.BASE_POSE_COMMANDED, ports.HAND_EFFORT_COMMANDED}
    assert task_out == scan_out | {ports.BASE_ODOMETRY, ports.HAND_STATE_MEASURED}
    assert task_in | task_out == set(ports.TASK_PORTS) | {STATION_FAULT, STATION_STATS}
    d = task.diagram
    assert [d.GetInputPort(ports.BASE_POSE_COMMANDED).size(),
            d.GetInputPort(ports.HAND_EFFORT_COMMANDED).size(),
            d.GetOutputPort(ports.BASE_ODOMETRY).size(),
            d.GetOutputPort(ports.HAND_STATE_MEASURED).size()] == [3, 1, 7, 4]


def test_odometry_and_hand_state_arrive_decoded_and_the_base_goal_leaves_as_a_plan():
    rig = Rig(drive=False)
    assert np.all(np.isnan(rig.out(ports.BASE_ODOMETRY)))        # nothing received yet
    rig.set(ports.BASE_POSE_COMMANDED, [1.3, -0.1, -3 * math.pi / 4])
    rig.run_to(0.5)
    odom = rig.out(ports.BASE_ODOMETRY)
    np.testing.assert_allclose(odom[:6], ODOM, rtol=1e-7)
    assert 0.45 <= odom[6] <= 0.5                                 # the robot's stamp
    hand = rig.out(ports.HAND_STATE_MEASURED)
    np.testing.assert_allclose(hand[:3], [1.0, 0.0, 0.0])
    # From (1, -0.5, pi/2) to (1.3, -0.1, -3pi/4): 0.5 m at 0.5 * 0.2 m/s = 5 s; the yaw goes
    # +3pi/4 (not -5pi/4) to 5pi/4, at 0.5 * 0.5 rad/s = 3pi s.
    goals = rig.sent(rig.config.base_command_channel)
    assert goals and goals[-1].num_states == 1
    point = goals[-1].plan[0]
    assert list(point.joint_name) == BASE and point.utime == round(3 * math.pi * 1e6)
    np.testing.assert_allclose(point.joint_position, [1.3, -0.1, 5 * math.pi / 4], rtol=1e-7)
    # One goal per command period (20 ms) from the first odometry on.
    assert 20 <= len(goals) <= 26
    assert rig.robot.task.latest_base_goal()[1] == pytest.approx(3 * math.pi)
    assert rig.out(STATION_FAULT) == ""


def test_the_robot_drives_to_the_base_goal_and_a_grasp_round_trip_answers_stalled():
    rig = Rig()
    rig.set(ports.BASE_POSE_COMMANDED, [1.2, -0.5, math.pi / 2])   # 0.2 m: 2 s at 0.1 m/s
    rig.run_to(3.0)
    np.testing.assert_allclose(rig.out(ports.BASE_ODOMETRY)[:3], [1.2, -0.5, math.pi / 2],
                               atol=1e-3)
    assert rig.bridge_state().base_deadline_s is None                # reached
    n_gripper = len(rig.sent(rig.config.gripper_command_channel))
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])    # closes 0.8 rad at 1 rad/s, then stalls
    rig.run_to(3.5)
    grasps = rig.sent(rig.config.grasp_command_channel)
    assert len(grasps) == 1 and list(grasps[0].joint_name) == ["hand_motor_joint.effort"]
    # (lcmt_robot_state's values are 32-bit floats.)
    assert list(grasps[0].joint_position) == [pytest.approx(-0.4)]   # the HSR closes on < 0
    assert rig.robot.task.grasp_goal_held()
    assert rig.robot.task.grasp_command() == pytest.approx(0.4)
    assert rig.bridge_state().goal.status == ACTIVE
    # While the grasp holds the hand, no position command (one may leave in the 10 ms poll
    # before the effort is seen).
    n_engaged = len(rig.sent(rig.config.gripper_command_channel))
    assert n_gripper <= n_engaged <= n_gripper + 1
    rig.run_to(4.2)
    assert len(rig.sent(rig.config.gripper_command_channel)) == n_engaged
    assert rig.robot.stalls == 1
    np.testing.assert_allclose(rig.out(ports.HAND_STATE_MEASURED)[[0, 2]], [0.2, -0.4],
                               rtol=1e-7)
    assert rig.bridge_state().goal.result == (pytest.approx(-0.4), True)
    assert rig.robot.task.statuses == {grasps[0].utime: SUCCEEDED}
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.0])    # the goal has ended: opened, no cancel
    rig.run_to(4.7)
    assert len(rig.sent(rig.config.gripper_command_channel)) >= n_engaged + 20   # every 20 ms
    assert rig.out(ports.HAND_STATE_MEASURED)[0] == pytest.approx(1.0)
    assert rig.robot.task.cancels_received == 0 and rig.robot.task.grasp_command() == 0.0
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.3])    # opened before it stalls: cancelled
    rig.run_to(5.0)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.0])
    rig.run_to(5.5)
    grasps = rig.sent(rig.config.grasp_command_channel)
    np.testing.assert_allclose([g.joint_position for g in grasps], [[-0.4], [-0.3], [0.0]],
                               rtol=1e-7)
    assert grasps[2].utime == grasps[1].utime > grasps[0].utime     # the cancel names it
    assert rig.robot.task.cancels_received == 1 and rig.robot.stalls == 1
    assert list(rig.robot.task.statuses.values()) == [SUCCEEDED, PREEMPTED]
    assert rig.out(ports.HAND_STATE_MEASURED)[0] == pytest.approx(1.0)
    assert rig.out(STATION_FAULT) == ""


def test_stale_odometry_is_a_named_fault_and_the_base_and_arm_hold():
    rig = Rig(drive=False)
    rig.set(ports.BASE_POSE_COMMANDED, [1.3, -0.1, math.pi / 2])
    rig.run_to(1.0)
    rig.robot.odometry_on = False          # the last odometry is the one published at 1.0 s
    t = rig.run_until_fault(3.0)
    fault = rig.out(STATION_FAULT)
    assert fault.startswith("station (lcm): odometry on HSR_BASE_ODOMETRY stale: none for 0.5")
    assert fault.endswith(" s (odometry_timeout_s = 0.5)")
    assert 1.5 < t <= 1.53, t
    rig.run_to(t + 0.1)                     # the base is held where the odometry put it
    np.testing.assert_allclose(rig.sent(rig.config.base_command_channel)[-1].plan[0]
                               .joint_position, ODOM[:3], rtol=1e-7)
    n_arm = len(rig.sent(rig.config.arm_command_channel))
    assert rig.station.safe_stop(rig.ctx) == ["arm", "head", "base"]
    rig.lcm.HandleSubscriptions(0)
    arm = rig.sent(rig.config.arm_command_channel)
    assert len(arm) == n_arm + 1 and list(arm[-1].joint_name) == list(MEASURED_JOINTS[:7])
    np.testing.assert_allclose(arm[-1].joint_position, [0.1] * 7, rtol=1e-7)


def test_no_odometry_at_all_is_a_named_fault_after_the_startup_timeout():
    rig = Rig(odometry_startup_timeout_s=1.0, odometry_on=False)
    t = rig.run_until_fault(2.0)
    assert rig.out(STATION_FAULT) == ("station (lcm): no odometry on HSR_BASE_ODOMETRY within "
                                      "1.0 s of start")
    assert 1.0 < t <= 1.02, t
    assert rig.sent(rig.config.base_command_channel) == []        # no goal without odometry


def test_a_grasp_the_robot_never_answers_is_a_named_fault():
    rig = Rig(serve_grasp=False).run_to(0.3)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    t = rig.run_until_fault(2.0)
    assert rig.out(STATION_FAULT) == (
        "station (lcm): grasp command on HSR_GRIPPER_EFFORT: goal kiip_grasp_1_0.300 (effort "
        "0.4 N*m) not answered within 1.0 s (grasp_answer_timeout_s): no grasp status ever "
        "received on HSR_GRIPPER_GRASP_STATUS")
    assert 1.3 < t <= 1.32 and rig.robot.task.goals_received == 1, t


def test_a_grasp_cancelled_before_the_robot_answered_still_needs_its_answer():
    # A planner that gives up on a grasp quickly must not hide a silent gripper driver.
    rig = Rig(serve_grasp=False).run_to(0.3)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    rig.run_to(0.5)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.0])
    t = rig.run_until_fault(2.0)
    assert rig.out(STATION_FAULT).startswith(
        "station (lcm): grasp command on HSR_GRIPPER_EFFORT: goal kiip_grasp_1_0.300 (effort "
        "0.4 N*m) not answered within 1.0 s")
    assert 1.3 < t <= 1.32, t
    assert [list(g.joint_position) for g in rig.sent(rig.config.grasp_command_channel)][1] == [
        0.0]                                                          # the cancel went out
    rig = Rig().run_to(0.3)                  # a robot that answers: its PREEMPTED clears it
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    rig.run_to(0.301)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.0])
    rig.run_to(2.0)
    assert rig.out(STATION_FAULT) == "" and rig.bridge_state().unanswered is None
    assert list(rig.robot.task.statuses.values()) == [PREEMPTED]


def test_a_grasp_taken_but_never_finished_or_rejected_is_a_named_fault():
    rig = Rig(answer=False, grasp_result_timeout_s=1.5).run_to(0.3)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    t = rig.run_until_fault(3.0)
    assert rig.out(STATION_FAULT).endswith(
        "goal kiip_grasp_1_0.300 (effort 0.4 N*m) has no result within 1.5 s "
        "(grasp_result_timeout_s; last status ACTIVE)")
    assert 1.8 < t <= 1.82, t
    rig = Rig(answer=False).run_to(0.3)
    rig.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    rig.run_to(0.4)
    goal = rig.sent(rig.config.grasp_command_channel)[0]
    rig.lcm.Publish(rig.config.grasp_status_channel, encode_grasp_status(
        goal.utime, "hand_motor_joint", REJECTED, 0.0, False).encode())
    rig.run_to(0.45)
    assert rig.out(STATION_FAULT) == ("station (lcm): grasp command on HSR_GRIPPER_EFFORT: goal "
                                      "kiip_grasp_1_0.300 (effort 0.4 N*m) was rejected by the "
                                      "robot")


def test_a_base_goal_not_reached_is_a_named_fault_and_the_base_holds():
    rig = Rig(drive=False, base_goal_slack_s=0.2)
    rig.set(ports.BASE_POSE_COMMANDED, [1.0, -0.4, math.pi / 2])   # 0.1 m: 1 s -> 1.7 s
    t = rig.run_until_fault(3.0)
    assert rig.out(STATION_FAULT) == (
        "station (lcm): base goal (1.000, -0.400, 1.571) not reached by its deadline (1.5 x its "
        "duration + 0.2 s): the odometry on HSR_BASE_ODOMETRY is at (1.000, -0.500, 1.571), "
        "0.100 m and 0.000 rad away (base_goal_tolerance_m = 0.05, base_goal_tolerance_rad = "
        "0.05)")
    assert 1.7 < t <= 1.74, t
    rig.run_to(t + 0.05)
    np.testing.assert_allclose(rig.sent(rig.config.base_command_channel)[-1].plan[0]
                               .joint_position, ODOM[:3], rtol=1e-7)


@pytest.mark.parametrize("effort", [-0.2, math.nan])
def test_a_bad_effort_is_a_named_fault(effort):
    rig = Rig().run_to(0.2)
    rig.set(ports.HAND_EFFORT_COMMANDED, [effort])
    rig.run_to(0.25)
    assert rig.out(STATION_FAULT) == (f"station (lcm): hand.effort_commanded is {effort}, "
                                      "expected a closing effort >= 0 N*m (0 = position control)")
    assert rig.sent(rig.config.grasp_command_channel) == []


@pytest.mark.parametrize("channel, message, expected", [
    ("odometry_channel", encode_robot_state(1, ["x", "y", "t"], [0.0] * 3),
     "station (lcm): lcmt_robot_state on HSR_BASE_ODOMETRY lacks joints ['odom_x', 'odom_y', "
     "'odom_t', 'odom_x.velocity', 'odom_y.velocity', 'odom_t.velocity']"),
    ("odometry_channel", encode_odometry(1.0, BASE, math.nan, *ODOM[1:]),
     "station (lcm): lcmt_robot_state on HSR_BASE_ODOMETRY has non-finite values "
     "{'odom_x': nan}"),
    ("hand_state_channel", encode_hand_state(1.0, "hand_motor_joint", 0.5, math.inf, 0.0),
     "station (lcm): lcmt_robot_state on HSR_GRIPPER_STATE has non-finite values "
     "{'hand_motor_joint.velocity': inf}"),
    ("grasp_status_channel", encode_robot_state(7, ["stalled"], [1.0]),
     "station (lcm): lcmt_robot_state on HSR_GRIPPER_GRASP_STATUS lacks joints ['status']"),
    ("odometry_channel", b"not an lcm message",
     "station (lcm): undecodable message on HSR_BASE_ODOMETRY (expected lcmt_robot_state): "),
], ids=["wrong-names", "nan-odometry", "inf-hand", "status-without-status", "garbage"])
def test_a_malformed_message_is_a_named_fault_not_a_crash(channel, message, expected):
    rig = Rig().run_to(0.2)
    data = message if isinstance(message, bytes) else message.encode()
    rig.lcm.Publish(getattr(rig.config, channel), data)
    rig.run_to(0.25)
    assert rig.out(STATION_FAULT).startswith(expected), rig.out(STATION_FAULT)
    odom = rig.out(ports.BASE_ODOMETRY)
    rig.run_to(0.5)                          # sticky: the station stops taking odometry
    np.testing.assert_array_equal(rig.out(ports.BASE_ODOMETRY), odom)


def test_joint_states_stopping_is_the_stamp_matchers_fault_on_station_fault():
    rig = Rig()
    rig.run_to(0.3)
    rig.robot.body.publish_joint_state = lambda *a: None
    t = rig.run_until_fault(2.0)
    assert rig.out(STATION_FAULT).startswith("station (lcm): no joint state on "
                                             "HSR_JOINT_STATE for 1.0")
    assert 1.28 < t < 1.4, t


# --- the task station factory -----------------------------------------------------------------

def test_an_lcm_scenario_serves_the_task_through_the_factory(tmp_path):
    from kiip_drake.config import ConfigError
    from kiip_drake.scenario import load_scenario
    from kiip_drake.station.factory import check_task_station, make_task_station

    objects = "objects:\n  - name: box:0.04,0.03,0.05\n"
    good = tmp_path / "lcm.yaml"
    good.write_text(objects + "station: !Lcm {lcm_url: 'memq://', odometry_timeout_s: 0.7, "
                              "odometry_channel: MY_ODOM}\n")
    config = load_scenario(good).station
    check_task_station(config)
    bad = tmp_path / "bad.yaml"
    bad.write_text(objects + "station: !Lcm {grasp_answer_timeout_s: -1}\n")
    with pytest.raises((ConfigError, ValueError), match=r"LcmStationConfig.grasp_answer_timeout_s=-1.0 must "
                                                                 "be a positive number"):
        check_task_station(load_scenario(bad).station)
    lcm = DrakeLcm("memq://")
    station = make_task_station(config, scene=None, time_step_s=0.002, noise_seed=0,
                                initial_q=None, lcm=lcm)
    assert station.lcm is lcm and station.config.odometry_timeout_s == 0.7
    assert station.realtime_rate == 1.0
    d = station.diagram
    ctx = d.CreateDefaultContext()
    for name, value in ((ports.ARM_POSITION_COMMANDED, [0.0] * 5),
                        (ports.HEAD_POSITION_COMMANDED, [0.0, 0.0]),
                        (ports.HAND_POSITION_COMMANDED, [1.0]),
                        (ports.HAND_EFFORT_COMMANDED, [0.0])):
        d.GetInputPort(name).FixValue(ctx, value)
    lcm.Publish("MY_ODOM", encode_odometry(2.0, BASE, *ODOM).encode())
    sim = Simulator(d, ctx)
    sim.AdvanceTo(0.05)
    np.testing.assert_allclose(d.GetOutputPort(ports.BASE_ODOMETRY).Eval(ctx), np.r_[ODOM, 2.0],
                               rtol=1e-7)
    station.close()


def test_the_task_diagram_builds_on_the_lcm_station_with_nothing_sim_only():
    import dataclasses as dc

    from kiip_drake.pile.classify import all_unknown
    from kiip_drake.task.diagram import ROBOT_SIDE_SYSTEMS, build_task_diagram
    from kiip_drake.task.structure import robot_side_violations
    from tests.test_pile_physics import SHORT, lego_scenario

    sc = dc.replace(lego_scenario(2), station=LcmStationConfig(lcm_url="memq://"))
    task = build_task_diagram(scenario=sc, pile=sc.pile, seed=0, protocol=SHORT,
                              classify=all_unknown)
    try:
        d = task.diagram
        for name in ROBOT_SIDE_SYSTEMS + ("lcm_task_station",):
            assert d.HasSubsystemNamed(name), name
        assert task.observer is None and not d.HasSubsystemNamed("dynamic_station")
        assert robot_side_violations(d, task.station.diagram, ROBOT_SIDE_SYSTEMS) == []
        # Every station input is driven by the task (nothing left to fix by hand).
        sd = task.station.diagram
        driven = {int(i) for (system, i) in d.connection_map() if system is sd}
        assert driven == set(range(sd.num_input_ports())) and sd.num_input_ports() == 5
    finally:
        task.station.close()


def test_the_robot_transport_serves_grasp_goals_as_an_action_server_would():
    from kiip_drake.station.lcm_task import encode_grasp_command

    lcm, config = DrakeLcm("memq://"), LcmStationConfig(lcm_url="memq://")
    robot = LcmTaskRobotTransport(lcm, config)
    answers = []
    lcm.Subscribe(config.grasp_status_channel, lambda data: answers.append(
        decode_grasp_status(lcmt_robot_state.decode(data), "hand_motor_joint", "s", str)))

    def command(utime, effort):
        lcm.Publish(config.grasp_command_channel,
                    encode_grasp_command(utime, "hand_motor_joint", effort).encode())
        lcm.HandleSubscriptions(0)   # the robot's handler publishes its answer
        lcm.HandleSubscriptions(0)   # the answer arrives

    robot.publish_status()
    lcm.HandleSubscriptions(0)
    assert answers == [("status", [])]                              # a heartbeat, no goal yet
    command(11, -0.4)                                               # closing: taken
    command(11, -0.4)                                               # the same goal again
    assert robot.grasp_command() == pytest.approx(0.4) and robot.goals_received == 1
    command(12, -0.6)                                               # preempts the first
    assert answers[1:] == [("status", [("11", ACTIVE)]), ("result", "11", PREEMPTED, 0.0, False),
                           ("status", [("12", ACTIVE)])]
    assert robot.finish_grasp(0.5, stalled=True) and not robot.finish_grasp(0.5, True)
    assert robot.grasp_command() == pytest.approx(0.6)             # the grip outlives its goal
    command(12, 0.0)                                                # nothing held: no answer
    assert answers[-1] == ("result", "12", SUCCEEDED, -0.5, True)
    assert robot.grasp_command() == pytest.approx(0.6) and robot.cancels_received == 1
    lcm.Publish(config.gripper_command_channel,
                encode_robot_state(1, ["hand_motor_joint"], [1.0]).encode())
    lcm.HandleSubscriptions(0)
    assert robot.grasp_command() == 0.0                             # a position command took over
    command(13, 0.3)                                                # an opening effort
    assert answers[-1] == ("result", "13", REJECTED, -0.0, False) and robot.grasp_command() == 0
    robot.close()
    command(14, -0.4)
    assert robot.goals_received == 3                                # closed: no longer listening
