"""The ROS station's task ports (kiip_drake.station.ros_task): the receiver's step driven by hand,
and the live station through a real roscore on 127.0.0.1 against a small fake HSR in this
process's rospy node (it publishes /hsrb/odom and /hsrb/joint_states, serves the grasp action
/hsrb/gripper_controller/grasp and records what the station sends), with hand-computable values.

rospy allows one node per process, bound to one master: this file's live tests share one
roscore (module fixture) and are skipped when this process's node belongs to another master.
"""

import math
import os
import shutil
import threading
import time

import numpy as np
import pytest

from kiip_drake import station as ports
from kiip_drake.station.ros import RosStationConfig
from kiip_drake.station.ros_task import (
    ACTIVE, PREEMPTED, REJECTED, SUCCEEDED, GraspGoal, TaskState, base_goal, decode_hand,
    decode_odometry, step)
from kiip_drake.station.stamp_matching import STATION_FAULT, StampMatchingConfig

pytestmark = pytest.mark.skipif(shutil.which("roscore") is None,
                                reason="ROS 1 is not installed (apt-get install ros-core "
                                       "python3-rospy python3-sensor-msgs python3-genpy)")

CFG = RosStationConfig()
ODOM = np.array([1.0, -0.5, math.pi / 2, 0.0, 0.1, 0.2, 7.0])


# --- the pure step ----------------------------------------------------------------------------

def test_odometry_and_hand_come_from_the_newest_message_and_go_stale_by_name():
    s, acts = step(TaskState(), 10.0, [ODOM - 1, ODOM], [np.array([0.6, -0.05, 0.3, 7.0])],
                   [], [], 0.0, CFG)
    assert acts == [] and s.fault == "" and s.last_odometry_s == 10.0
    np.testing.assert_array_equal(s.odometry, ODOM)
    np.testing.assert_array_equal(s.hand, [0.6, -0.05, 0.3, 7.0])
    s, _ = step(s, 10.5, [], [], [], [], 0.0, CFG)      # 0.5 s: at the timeout, still fine
    assert s.fault == ""
    s, _ = step(s, 10.51, [], [], [], [], 0.0, CFG)
    assert s.fault == ("station (ros): odometry on /hsrb/odom stale: none for 0.51 s "
                       "(odometry_timeout_s = 0.5)")
    s2, _ = step(s, 11.0, [ODOM], [], [], [], 0.0, CFG)   # faults are sticky
    assert s2.fault == s.fault and s2.last_odometry_s == 10.0
    s, _ = step(TaskState(), 0.0, [], [], [], [], 0.0, CFG)
    s, _ = step(s, 5.01, [], [], [], [], 0.0, CFG)
    assert s.fault == "station (ros): no odometry on /hsrb/odom within 5.0 s of start"


def _with_odometry(t=0.0):
    return step(TaskState(), t, [ODOM], [], [], [], 0.0, CFG)[0]


def test_a_grasp_goal_is_sent_once_per_effort_and_cancelled_at_zero():
    s = _with_odometry()
    s, acts = step(s, 0.1, [ODOM], [], [], [], 0.4, CFG)
    assert acts == [("send", "kiip_grasp_1_0.100", 0.4)]
    assert s.goal == GraspGoal("kiip_grasp_1_0.100", 0.4, 0.1)
    s, acts = step(s, 0.2, [ODOM], [], [("status", [("other", ACTIVE),
                                                    ("kiip_grasp_1_0.100", ACTIVE)])], [],
                   0.4, CFG)
    assert acts == [] and s.goal.status == ACTIVE and s.server_seen
    s, acts = step(s, 0.3, [ODOM], [], [("result", "kiip_grasp_1_0.100", SUCCEEDED, -0.4,
                                         True)], [], 0.4, CFG)
    assert acts == [] and s.goal.result == (-0.4, True) and s.fault == ""
    s, acts = step(s, 0.4, [ODOM], [], [], [], 0.6, CFG)            # a new effort: a new goal
    assert acts == [("send", "kiip_grasp_2_0.400", 0.6)]
    s, acts = step(s, 0.5, [ODOM], [], [], [], 0.0, CFG)            # open: cancel, no goal
    assert acts == [("cancel", "kiip_grasp_2_0.400")] and s.goal is None
    s, acts = step(s, 0.6, [ODOM], [], [], [], 0.0, CFG)
    assert acts == [] and s.fault == ""


def test_a_grasp_without_an_action_server_is_a_named_fault_after_the_answer_timeout():
    s, _ = step(_with_odometry(), 0.1, [ODOM], [], [], [], 0.4, CFG)
    s, _ = step(s, 1.1, [ODOM], [], [], [], 0.4, CFG)    # 1.0 s: at the timeout
    assert s.fault == ""
    s, _ = step(s, 1.11, [ODOM], [], [], [], 0.4, CFG)
    assert s.fault == ("station (ros): grasp action /hsrb/gripper_controller/grasp: goal "
                       "kiip_grasp_1_0.100 (effort 0.4 N*m) not answered within 1.0 s "
                       "(grasp_answer_timeout_s): no action server (no status ever published "
                       "on /hsrb/gripper_controller/grasp/status)")


def test_a_grasp_cancelled_before_any_answer_still_needs_one():
    # The planner gives up on a grasp within 0.3 s (the fingers did not move): the goal is
    # cancelled, but a server that never listed it is still a dead server.
    s, _ = step(_with_odometry(), 0.1, [ODOM], [], [], [], 0.4, CFG)
    s, acts = step(s, 0.4, [ODOM], [], [], [], 0.0, CFG)
    assert acts == [("cancel", "kiip_grasp_1_0.100")] and s.goal is None
    assert s.unanswered.goal_id == "kiip_grasp_1_0.100"
    s2, _ = step(s, 1.1, [ODOM], [], [], [], 0.0, CFG)
    assert s2.fault == ""
    s2, _ = step(s2, 1.11, [ODOM], [], [], [], 0.0, CFG)
    assert s2.fault == ("station (ros): grasp action /hsrb/gripper_controller/grasp: goal "
                        "kiip_grasp_1_0.100 (effort 0.4 N*m) not answered within 1.0 s "
                        "(grasp_answer_timeout_s): no action server (no status ever published "
                        "on /hsrb/gripper_controller/grasp/status)")
    # A server that lists it (preempted by the cancel) has answered.
    s3, _ = step(s, 0.5, [ODOM], [], [("status", [("kiip_grasp_1_0.100", PREEMPTED)])], [],
                 0.0, CFG)
    assert s3.unanswered is None
    s3, _ = step(s3, 5.0, [ODOM], [], [], [], 0.0, CFG)
    assert s3.fault == ""


def test_a_grasp_with_no_result_or_rejected_is_a_named_fault():
    s, _ = step(_with_odometry(), 0.1, [ODOM], [], [], [], 0.4, CFG)
    active = [("status", [("kiip_grasp_1_0.100", ACTIVE)])]
    for t in np.arange(0.2, 5.1, 0.1):   # the odometry keeps coming; the result does not
        s, _ = step(s, t, [ODOM], [], active, [], 0.4, CFG)
    assert s.fault == ""
    s, _ = step(s, 5.2, [ODOM], [], active, [], 0.4, CFG)
    assert s.fault.endswith("(effort 0.4 N*m) has no result within 5.0 s "
                            "(grasp_result_timeout_s; last status ACTIVE)")
    s, _ = step(_with_odometry(), 0.1, [ODOM], [], [], [], 0.4, CFG)
    s, _ = step(s, 0.2, [ODOM], [], [("result", "kiip_grasp_1_0.100", REJECTED, 0.0, False)],
                [], 0.4, CFG)
    assert s.fault.endswith("goal kiip_grasp_1_0.100 (effort 0.4 N*m) was rejected by the "
                            "action server")


def test_a_negative_effort_is_a_fault_naming_it():
    s, acts = step(_with_odometry(), 0.1, [ODOM], [], [], [], -0.2, CFG)
    assert acts == [] and s.fault == ("station (ros): hand.effort_commanded is -0.2, expected "
                                      "a closing effort >= 0 N*m (0 = position control)")


def test_the_base_goal_unwraps_the_yaw_and_times_the_slowest_axis():
    # From (1, -0.5, pi/2) to (1.3, -0.1, -3pi/4): 0.5 m at 0.5 * 0.2 m/s = 5 s; the yaw goes
    # +3pi/4 (not -5pi/4) to 5pi/4, at 0.5 * 0.5 rad/s = 3pi s.
    positions, duration = base_goal([1.3, -0.1, -3 * math.pi / 4], ODOM, CFG)
    np.testing.assert_allclose(positions, [1.3, -0.1, 5 * math.pi / 4])
    assert duration == pytest.approx(3 * math.pi)
    assert base_goal(ODOM[:3], ODOM, CFG)[1] == CFG.min_trajectory_duration_s


def test_a_base_goal_not_reached_by_its_deadline_is_a_named_fault():
    # From ODOM (1, -0.5, pi/2) to (1.3, -0.1, pi/2): 0.5 m at 0.1 m/s = 5 s, deadline
    # 1.5 x 5 + 3 = 10.5 s after it was first commanded (at t = 1).
    target = [1.3, -0.1, math.pi / 2]
    s = _with_odometry()
    for t in (1.0, 6.0, 11.5):
        s, _ = step(s, t, [ODOM], [], [], [], 0.0, CFG, base_target=target)
        assert s.fault == "" and s.base_deadline_s == pytest.approx(11.5)
    s, _ = step(s, 11.51, [ODOM], [], [], [], 0.0, CFG, base_target=target)
    assert s.fault == ("station (ros): base goal (1.300, -0.100, 1.571) not reached by its "
                       "deadline (1.5 x its duration + 3.0 s): the odometry on /hsrb/odom is at "
                       "(1.000, -0.500, 1.571), 0.500 m and 0.000 rad away "
                       "(base_goal_tolerance_m = 0.05, base_goal_tolerance_rad = 0.05)")
    # Reached within the tolerances (4 cm, 0.04 rad; the yaw across the +-pi seam): no
    # deadline any more; a new target gets a new one.
    there = np.r_[1.3, -0.14, -math.pi + 0.02, ODOM[3:]]
    s = step(TaskState(), 0.0, [there], [], [], [], 0.0, CFG)[0]
    s, _ = step(s, 1.0, [there], [], [], [], 0.0, CFG, base_target=[1.3, -0.1, math.pi - 0.02])
    assert s.base_deadline_s is None
    s, _ = step(s, 30.0, [there], [], [], [], 0.0, CFG, base_target=[1.3, -0.1, math.pi - 0.02])
    assert s.fault == ""
    s, _ = step(s, 31.0, [there], [], [], [], 0.0, CFG, base_target=[1.3, -0.5, math.pi - 0.02])
    assert s.base_deadline_s == pytest.approx(31.0 + 1.5 * 3.6 + 3.0)


def test_a_base_pushed_off_a_pose_it_had_reached_must_get_back_or_fault():
    # At (1, -0.5, pi/2) and holding it; then the odometry is 0.2 m off in x: back within
    # 1.5 x (0.2 m / 0.1 m/s = 2 s) + 3 s = 6 s of when it left, or a fault.
    held = list(ODOM[:3])
    s = _with_odometry()
    s, _ = step(s, 1.0, [ODOM], [], [], [], 0.0, CFG, base_target=held)
    assert s.base_deadline_s is None and s.fault == ""
    pushed = np.r_[ODOM[0] + 0.2, ODOM[1:]]
    s, _ = step(s, 2.0, [pushed], [], [], [], 0.0, CFG, base_target=held)
    assert s.base_deadline_s == pytest.approx(8.0) and s.fault == ""
    back, _ = step(s, 7.0, [ODOM], [], [], [], 0.0, CFG, base_target=held)
    assert back.base_deadline_s is None and back.fault == ""
    s, _ = step(s, 7.99, [pushed], [], [], [], 0.0, CFG, base_target=held)
    assert s.fault == ""
    s, _ = step(s, 8.01, [pushed], [], [], [], 0.0, CFG, base_target=held)
    assert s.fault.startswith("station (ros): base goal (1.000, -0.500, 1.571) not reached by "
                              "its deadline") and "0.200 m and 0.000 rad away" in s.fault


class _Msg:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def test_odometry_twist_is_rotated_into_the_odometry_frame():
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    msg = _Msg(header=_Msg(stamp=_Msg(to_sec=lambda: 7.0)),
               pose=_Msg(pose=_Msg(position=_Msg(x=1.0, y=-0.5, z=0.0),
                                   orientation=_Msg(x=0.0, y=0.0, z=s, w=c))),
               twist=_Msg(twist=_Msg(linear=_Msg(x=0.1, y=0.0, z=0.0),
                                     angular=_Msg(x=0.0, y=0.0, z=0.2))))
    np.testing.assert_allclose(decode_odometry(msg), ODOM, atol=1e-12)
    js = _Msg(header=_Msg(stamp=_Msg(to_sec=lambda: 3.0)), name=["arm_lift_joint",
              "hand_motor_joint"], position=[0.1, 0.6], velocity=[0.0, -0.05], effort=[])
    np.testing.assert_array_equal(decode_hand(js, "hand_motor_joint"), [0.6, -0.05, np.nan, 3.0])
    assert decode_hand(js, "wrist_roll_joint") is None


def test_odometry_encodes_and_decodes_back():
    from kiip_drake.station._rospy_path import import_ros
    from kiip_drake.station.ros_task import encode_odometry

    rospy, nav = import_ros("rospy", "nav_msgs.msg")
    msg = encode_odometry(nav.Odometry, rospy, 7.0, 1.0, -0.5, math.pi / 2, 0.0, 0.1, 0.2)
    # Facing +y, moving along +y: forward in the base frame.
    assert (msg.twist.twist.linear.x, msg.twist.twist.linear.y) == pytest.approx((0.1, 0.0))
    np.testing.assert_allclose(decode_odometry(msg), ODOM, atol=1e-12)


def test_config_errors_name_the_bad_value():
    import dataclasses as dc

    for change, text in ((dict(base_joints=["odom_x", "odom_y"]), "base_joints=['odom_x', "
                          "'odom_y']"), (dict(odometry_timeout_s=0.0), "odometry_timeout_s=0.0"),
                         (dict(grasp_effort_sign=2.0), "grasp_effort_sign=2.0"),
                         (dict(grasp_action=""), "grasp_action must not be empty")):
        with pytest.raises(ValueError, match=text.replace("[", r"\[").replace("]", r"\]")):
            dc.replace(RosStationConfig(), **change).validate()


# --- through a real roscore -------------------------------------------------------------------

class FakeHsr:
    """The robot's side of the task topics, in this process's node: /hsrb/odom (ODOM's pose
    and twist, in the child frame) and /hsrb/joint_states at 50 Hz, and the grasp action server
    (``mode``: "answer": status ACTIVE, then SUCCEEDED with effort = the goal's and stalled
    after 0.2 s; "no_result": status ACTIVE only; "none": no server at all). Records the goals,
    cancels, base and gripper commands it receives."""

    def __init__(self, mode="answer"):
        from kiip_drake.robot import MEASURED_JOINTS
        from kiip_drake.station._rospy_path import import_ros

        (self.rospy, nav, sensor, traj, tmc, al) = import_ros(
            "rospy", "nav_msgs.msg", "sensor_msgs.msg", "trajectory_msgs.msg",
            "tmc_control_msgs.msg", "actionlib_msgs.msg")
        rospy, self._tmc, self._al = self.rospy, tmc, al
        self._nav, self._sensor, self._joints = nav, sensor, list(MEASURED_JOINTS)
        self.mode, self.publishing, self.joint_states = mode, True, True
        self.goals, self.cancels, self.base, self.gripper = [], [], [], []
        self._status = {}
        self._stop = threading.Event()
        self._pubs = [rospy.Publisher("/hsrb/odom", nav.Odometry, queue_size=50),
                      rospy.Publisher("/hsrb/joint_states", sensor.JointState, queue_size=50)]
        self._subs = [rospy.Subscriber("/hsrb/omni_base_controller/command",
                                       traj.JointTrajectory, self.base.append),
                      rospy.Subscriber("/hsrb/gripper_controller/command",
                                       traj.JointTrajectory, self.gripper.append)]
        if mode != "none":
            ns = "/hsrb/gripper_controller/grasp"
            self._status_pub = rospy.Publisher(f"{ns}/status", al.GoalStatusArray,
                                               queue_size=10)
            self._result_pub = rospy.Publisher(f"{ns}/result",
                                               tmc.GripperApplyEffortActionResult, queue_size=10)
            self._pubs += [self._status_pub, self._result_pub]
            self._subs += [rospy.Subscriber(f"{ns}/goal", tmc.GripperApplyEffortActionGoal,
                                            self._on_goal),
                           rospy.Subscriber(f"{ns}/cancel", al.GoalID, self.cancels.append)]
        self._threads = [threading.Thread(target=self._run, args=(p, f), daemon=True)
                         for p, f in ((0.02, self._publish_sensors),
                                      (0.2, self._publish_status))]
        for th in self._threads:
            th.start()

    def _run(self, period, fn):
        while not self._stop.wait(period):
            fn()

    def _publish_sensors(self):
        if not self.publishing:
            return
        now = self.rospy.Time.now()
        odom = self._nav.Odometry()
        odom.header.stamp, odom.child_frame_id = now, "base_footprint"
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        p.x, p.y = 1.0, -0.5
        q.z, q.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = 0.1, 0.2
        js = self._sensor.JointState()
        js.header.stamp, js.name = now, self._joints
        js.position = [0.0] * 7 + [0.6]
        js.velocity = [0.0] * 7 + [-0.05]
        js.effort = [0.0] * 7 + [0.3]
        self._pubs[0].publish(odom)
        if self.joint_states:
            self._pubs[1].publish(js)

    def _publish_status(self):
        if self.mode == "none":
            return
        msg = self._al.GoalStatusArray()
        for goal_id, status in list(self._status.items()):
            s = self._al.GoalStatus()
            s.goal_id.id, s.status = goal_id, status
            msg.status_list.append(s)
        self._status_pub.publish(msg)

    def _on_goal(self, msg):
        self.goals.append((msg.goal_id.id, msg.goal.effort))
        self._status[msg.goal_id.id] = ACTIVE
        self._publish_status()
        if self.mode == "answer":
            threading.Timer(0.2, self._answer, args=(msg,)).start()

    def _answer(self, goal):
        msg = self._tmc.GripperApplyEffortActionResult()
        msg.status.goal_id.id, msg.status.status = goal.goal_id.id, SUCCEEDED
        msg.result.effort, msg.result.stalled = goal.goal.effort, True
        self._status[goal.goal_id.id] = SUCCEEDED
        self._result_pub.publish(msg)

    def close(self):
        self._stop.set()
        for th in self._threads:
            th.join(2)
        for x in self._pubs + self._subs:
            x.unregister()


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    from tests.test_hardware_ros import Ros

    from kiip_drake.station.ros import ensure_node

    ros = Ros(tmp_path_factory.mktemp("roscore"))
    saved = {k: os.environ.get(k) for k in ros.env}
    os.environ.update({k: ros.env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME",
                                               "ROS_HOME", "ROS_LOG_DIR")})
    try:
        rospy = ensure_node("kiip_task_ports_test", 10.0)
        if rospy.get_master().target._ServerProxy__host != f"127.0.0.1:{ros.port}":
            pytest.skip("this process's rospy node belongs to another ROS master")
        yield ros
    finally:
        ros.stop_all()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _wait(cond, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


class Live:
    """A task station with fixed inputs, simulated in real time."""

    def __init__(self, config):
        from pydrake.systems.analysis import Simulator

        from kiip_drake.station.ros_task import MakeRosTaskStation

        self.station = MakeRosTaskStation(config)
        d = self.station.diagram
        self.sim = Simulator(d)
        self.sim.set_target_realtime_rate(1.0)
        self.ctx = self.sim.get_mutable_context()
        self.sctx = d.GetMyContextFromRoot(self.ctx)
        for name, value in ((ports.ARM_POSITION_COMMANDED, [0.0] * 5),
                            (ports.HEAD_POSITION_COMMANDED, [0.0, 0.0]),
                            (ports.HAND_POSITION_COMMANDED, [1.0]),
                            (ports.BASE_POSE_COMMANDED, [1.3, -0.1, -3 * math.pi / 4]),
                            (ports.HAND_EFFORT_COMMANDED, [0.0])):
            d.GetInputPort(name).FixValue(self.sctx, value)
        self.sim.Initialize()

    def bridge_context(self):
        return self.station.bridge.GetMyContextFromRoot(self.ctx)

    def set(self, name, value):
        self.station.diagram.GetInputPort(name).FixValue(self.sctx, value)

    def out(self, name):
        return self.station.diagram.GetOutputPort(name).Eval(self.sctx)

    def run(self, dt):
        self.sim.AdvanceTo(self.ctx.get_time() + dt)
        return self.ctx.get_time()

    def run_until_fault(self, limit_s):
        t0 = self.ctx.get_time()
        while not self.out(STATION_FAULT):
            assert self.ctx.get_time() - t0 < limit_s, f"no fault within {limit_s} s"
            self.run(0.05)
        return self.ctx.get_time() - t0


def _config(**kw):
    # No depth topic here: the stamp matcher's start-up fault must not come first.
    return RosStationConfig(matching=StampMatchingConfig(startup_timeout_s=60.0), **kw)


def _connected(task_iface, robot):
    _wait(lambda: all(p.get_num_connections() > 0 for p in robot._pubs)
          and task_iface._base_pub.get_num_connections() > 0, 10, "fake HSR not connected")


@pytest.fixture
def live(ros_env):
    made = []

    def make(mode="answer", **kw):
        robot = FakeHsr(mode)
        station = Live(_config(**kw))
        made.append((robot, station))
        _connected(station.station.bridge._source, robot)
        return robot, station

    yield make
    for robot, station in made:
        station.station.close()
        robot.close()


def test_live_odometry_hand_base_and_grasp_through_roscore(live):
    robot, st = live("answer")
    st.run(0.5)
    odom = st.out(ports.BASE_ODOMETRY)
    np.testing.assert_allclose(odom[:6], ODOM[:6], atol=1e-9)
    assert abs(odom[6] - time.time()) < 1.0          # the header stamp (wall clock here)
    hand = st.out(ports.HAND_STATE_MEASURED)
    np.testing.assert_allclose(hand[:3], [0.6, -0.05, 0.3])
    assert robot.base, "no base goal"
    goal = robot.base[-1]
    assert list(goal.joint_names) == ["odom_x", "odom_y", "odom_t"]
    np.testing.assert_allclose(goal.points[0].positions, [1.3, -0.1, 5 * math.pi / 4])
    assert goal.points[0].time_from_start.to_sec() == pytest.approx(3 * math.pi, abs=1e-6)
    assert robot.gripper and list(robot.gripper[-1].points[0].positions) == [1.0]

    st.set(ports.HAND_EFFORT_COMMANDED, [0.4])       # grasp: one goal, effort -0.4 (closing)
    st.run(0.6)
    assert [e for _, e in robot.goals] == [-0.4]
    n_gripper = len(robot.gripper)
    st.run(0.5)
    assert len(robot.gripper) == n_gripper            # the grasp controller has the hand
    assert st.out(STATION_FAULT) == ""

    st.set(ports.HAND_EFFORT_COMMANDED, [0.0])       # open: the result came, nothing to cancel
    st.run(0.5)
    assert robot.cancels == [] and len(robot.gripper) > n_gripper
    st.set(ports.HAND_EFFORT_COMMANDED, [0.3])
    st.run(0.05)
    st.set(ports.HAND_EFFORT_COMMANDED, [0.0])       # opened before the result: cancelled
    st.run(0.3)
    assert [e for _, e in robot.goals] == [-0.4, -0.3]
    assert [c.id for c in robot.cancels] == [robot.goals[-1][0]]
    assert st.out(STATION_FAULT) == ""


def test_live_grasp_without_action_server_is_a_named_fault(live):
    robot, st = live("none")
    st.run(0.3)
    st.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    took = st.run_until_fault(3.0)
    fault = st.out(STATION_FAULT)
    assert "grasp action /hsrb/gripper_controller/grasp: goal kiip_grasp_1_" in fault
    assert "not answered within 1.0 s (grasp_answer_timeout_s): no action server" in fault
    assert 1.0 <= took < 1.3, took


def test_live_grasp_without_result_is_a_named_fault(live):
    robot, st = live("no_result", grasp_result_timeout_s=1.5)
    st.run(0.3)
    st.set(ports.HAND_EFFORT_COMMANDED, [0.4])
    took = st.run_until_fault(3.0)
    assert st.out(STATION_FAULT).endswith("has no result within 1.5 s (grasp_result_timeout_s; "
                                          "last status ACTIVE)")
    assert 1.5 <= took < 1.8 and len(robot.goals) == 1, took


def test_live_stale_odometry_is_a_named_fault_and_the_base_holds(live):
    robot, st = live("answer")
    st.run(0.3)
    robot.publishing = False
    took = st.run_until_fault(2.0)
    assert st.out(STATION_FAULT).startswith("station (ros): odometry on /hsrb/odom stale: none "
                                            "for ")
    assert 0.5 <= took < 0.8, took
    n = len(robot.base)
    st.run(0.35)
    assert len(robot.base) > n
    np.testing.assert_allclose(robot.base[-1].points[0].positions, ODOM[:3], atol=1e-9)


# --- the task station factory -----------------------------------------------------------------

def test_a_ros_scenario_can_serve_the_task(tmp_path):
    from kiip_drake.config import ConfigError
    from kiip_drake.scenario import load_scenario
    from kiip_drake.station.factory import check_task_station

    good = tmp_path / "ros.yaml"
    objects = "objects:\n  - name: box:0.04,0.03,0.05\n"
    good.write_text(objects + "station: !Ros {odometry_timeout_s: 0.7}\n")
    scenario = load_scenario(good)
    assert scenario.station.odometry_timeout_s == 0.7
    check_task_station(scenario.station)
    bad = tmp_path / "bad.yaml"
    bad.write_text(objects + "station: !Ros {base_joints: [odom_x]}\n")
    with pytest.raises((ConfigError, ValueError), match=r"base_joints=\['odom_x'\]"):
        check_task_station(load_scenario(bad).station)


def test_the_factory_builds_the_ros_task_station_with_every_task_port(ros_env):
    from kiip_drake.station.factory import make_task_station

    station = make_task_station(_config(), scene=None, time_step_s=0.002, noise_seed=0,
                                initial_q=None)
    try:
        d = station.diagram
        inputs = {d.get_input_port(i).get_name() for i in range(d.num_input_ports())}
        outputs = {d.get_output_port(i).get_name() for i in range(d.num_output_ports())}
        assert inputs | outputs == set(ports.TASK_PORTS) | {STATION_FAULT, "station.stats"}
        assert not outputs & set(ports.SIM_ONLY_PORTS) and station.realtime_rate == 1.0
    finally:
        station.close()


def test_live_base_goal_not_reached_is_a_named_fault_and_the_base_holds(live):
    robot, st = live("answer", base_goal_slack_s=0.2)
    st.set(ports.BASE_POSE_COMMANDED, [1.0, -0.4, math.pi / 2])   # 0.1 m: 1 s -> 1.7 s
    took = st.run_until_fault(3.0)
    assert "base goal (1.000, -0.400, 1.571) not reached by its deadline" in \
        st.out(STATION_FAULT)
    assert 1.7 <= took < 2.0, took
    st.run(0.25)
    np.testing.assert_allclose(robot.base[-1].points[0].positions, ODOM[:3], atol=1e-9)


def test_live_joint_states_stopping_is_the_stamp_matchers_fault_on_station_fault(live):
    robot, st = live("answer")
    st.run(0.3)
    robot.joint_states = False
    took = st.run_until_fault(2.0)
    # The fault counts from the last joint state received (its age, 1.0x s, is in the
    # message), not from when the publisher stopped: under load the station's clock can run
    # ahead of rospy's delivery (on CI the last state before the stop had come 0.25 s
    # earlier, and the fault came 0.75 s after the stop).
    assert st.out(STATION_FAULT).startswith("station (ros): no joint state on "
                                            "/hsrb/joint_states for 1.0")
    assert took < 1.3, took


# --- the station against the simulated robot's transports -------------------------------------

class KinematicHsr:
    """A kinematic HSR behind RosTaskRobotTransport and RosRobotTransport at 50 Hz: the base
    moves to the newest goal at the speed its duration implies; while a grasp goal is held the
    hand closes at 1 rad/s until it meets an object at 0.2 rad (it then stalls: the goal
    succeeds with the goal's effort), otherwise it follows the gripper's position command."""

    def __init__(self, config):
        from kiip_drake.robot import MEASURED_JOINTS
        from kiip_drake.station.ros import RosRobotTransport
        from kiip_drake.station.ros_task import RosTaskRobotTransport

        self.task = RosTaskRobotTransport(config)
        self.body = RosRobotTransport(config)
        self.names = list(MEASURED_JOINTS)
        self.pose, self.q_hand, self.stalls = np.array([1.0, -0.5, math.pi / 2]), 1.0, 0
        self._goal, self._goal_t = None, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        t = time.monotonic()
        while not self._stop.wait(0.02):
            now = time.monotonic()
            self.step(now, now - t)
            t = now

    def step(self, now, dt):
        goal = self.task.latest_base_goal()
        velocity = np.zeros(3)
        if goal is not None:
            if goal is not self._goal:
                self._goal, self._goal_t = goal, now
            target, duration = np.asarray(goal[0]), goal[1]
            left = max(duration - (now - self._goal_t), dt)
            velocity = (target - self.pose) / left
            self.pose = self.pose + velocity * min(dt, left)
        effort = self.task.grasp_command()
        if effort > 0:
            self.q_hand = max(0.2, self.q_hand - dt)
            if self.q_hand == 0.2 and self.task.grasp_goal_held():
                self.task.finish_grasp(effort, stalled=True)
                self.stalls += 1
        else:
            self.q_hand = self.body.latest_command().get("hand_motor_joint", self.q_hand)
        stamp = self.task._rospy.Time.now().to_sec()
        self.task.publish_odometry(stamp, *self.pose, *velocity)
        motor = self.task._config.grasp_effort_sign * effort   # the HSR's sign: closing < 0
        self.body.publish_joint_state(stamp, self.names, [0.0] * 7 + [self.q_hand],
                                      [0.0] * 8, [0.0] * 7 + [motor])

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.task.close()
        self.body.close()


def test_the_station_against_the_simulated_robots_transports(ros_env):
    config = _config()
    robot = KinematicHsr(config)
    st = Live(config)
    try:
        _wait(lambda: robot.task._odom_pub.get_num_connections() > 0
              and robot.task._status_pub.get_num_connections() > 0
              and st.station.bridge._source._goal_pub.get_num_connections() > 0, 10,
              "not connected")
        st.set(ports.BASE_POSE_COMMANDED, [1.2, -0.5, math.pi / 2])   # 0.2 m: 2 s at 0.1 m/s
        st.run(3.0)
        np.testing.assert_allclose(st.out(ports.BASE_ODOMETRY)[:3], [1.2, -0.5, math.pi / 2],
                                   atol=0.01)
        st.set(ports.HAND_EFFORT_COMMANDED, [0.4])   # closes 0.8 rad at 1 rad/s, then stalls
        st.run(1.2)
        hand = st.out(ports.HAND_STATE_MEASURED)
        np.testing.assert_allclose(hand[[0, 2]], [0.2, -0.4])
        assert robot.stalls == 1 and robot.task.goals_received == 1
        assert st.station.bridge._get(st.bridge_context()).goal.result == (-0.4, True)
        st.set(ports.HAND_EFFORT_COMMANDED, [0.0])   # the goal has ended: opened, no cancel
        st.run(0.5)
        assert st.out(ports.HAND_STATE_MEASURED)[0] == pytest.approx(1.0)
        assert robot.task.cancels_received == 0 and st.out(STATION_FAULT) == ""
        st.set(ports.HAND_EFFORT_COMMANDED, [0.3])   # opened before it stalls: cancelled
        st.run(0.3)
        st.set(ports.HAND_EFFORT_COMMANDED, [0.0])
        st.run(0.5)
        assert robot.task.cancels_received == 1 and robot.stalls == 1
        assert list(robot.task._status.values()) == [SUCCEEDED, PREEMPTED]
        assert st.out(ports.HAND_STATE_MEASURED)[0] == pytest.approx(1.0)
        assert st.out(STATION_FAULT) == ""
    finally:
        st.station.close()
        robot.close()
