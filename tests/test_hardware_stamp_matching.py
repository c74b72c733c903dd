"""Stamp matching for the hardware stations, on hand-computed stamps; message codecs; configs."""

import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from kiip_drake.station.stamp_matching import (
    DepthFrame, JointSample, StampMatcher, StampMatchingConfig, StationInputError, match_stamp)
from kiip_drake.systems.depth_median_filter import DepthMedianFilter
from tests.helpers import SMALL_CAMERA, simulate

Q8 = np.ones(8)


def js(t, scale, v=None, seq=-1):
    return JointSample(t, scale * Q8, None if v is None else v * Q8, seq)


def test_match_interpolates_between_the_bracketing_joint_states():
    samples = [js(1.00, 0.0), js(1.01, 1.0), js(1.02, 3.0)]
    m = match_stamp(samples, 1.004, max_gap_s=0.05)
    assert m.status == "matched"
    np.testing.assert_allclose(m.q, 0.4 * Q8)           # 40% of the way from 0 to 1
    np.testing.assert_allclose(m.v, 100.0 * Q8)         # (1 - 0) / 0.01 s: no velocities sent
    m = match_stamp(samples, 1.0175, max_gap_s=0.05)
    np.testing.assert_allclose(m.q, 2.5 * Q8)           # 1 + 0.75 * (3 - 1)
    np.testing.assert_allclose(m.v, 200.0 * Q8)
    # A stamp equal to a joint state's stamp takes that state exactly.
    np.testing.assert_allclose(match_stamp(samples, 1.01, 0.05).q, Q8)


def test_match_interpolates_sent_velocities():
    samples = [js(2.0, 0.0, v=0.0), js(2.02, 1.0, v=2.0)]
    m = match_stamp(samples, 2.005, max_gap_s=0.05)
    np.testing.assert_allclose(m.q, 0.25 * Q8)
    np.testing.assert_allclose(m.v, 0.5 * Q8)           # 0.25 of the way from 0 to 2


def test_match_refuses_what_it_cannot_bracket():
    samples = [js(1.00, 0.0), js(1.01, 1.0), js(1.20, 2.0)]
    assert match_stamp(samples, 0.999, 0.05).status == "too_old"
    assert match_stamp(samples, 1.01 + 1e-9, 0.05).status == "gap"   # 0.19 s between states
    assert match_stamp(samples, 1.01 + 1e-9, 0.05).gap_s == pytest.approx(0.19)
    assert match_stamp(samples, 1.20, 0.05).status == "wait"         # needs a later state
    assert match_stamp(samples, 1.25, 0.05).status == "wait"
    assert match_stamp([], 1.0, 0.05).status == "wait"


class ScriptedMatcher(StampMatcher):
    """A StampMatcher whose messages come from a script {poll index: (joints, frames)}."""

    def __init__(self, script, config=None):
        super().__init__(SMALL_CAMERA, config or StampMatchingConfig(), joint_source="/joints",
                         depth_source="/depth", name="station (test)")
        self.script = script
        self.polls = 0

    def _receive(self, context, state):
        k = round(context.get_time() / self._config.poll_period_s)
        joints, frames = self.script.get(k, ([], []))
        return joints, frames, [], state.cursor


def frame(t, value=1.0, seq=-1):
    return DepthFrame(t, np.full((6, 8), value, np.float32), seq)


def test_step_matches_queues_and_releases_half_a_period_from_the_filter_ticks():
    m = ScriptedMatcher({})
    P = 1.0 / 30.0
    s0 = m.step(m._get(m.CreateDefaultContext()), 0.0, [js(0.000, 0.0), js(0.010, 1.0)],
                [frame(0.0025)], [], ())
    assert s0.stats.frames_matched == 1 and s0.current is None and len(s0.ready) == 1
    assert s0.next_release_s == pytest.approx(P / 2)
    s1 = m.step(s0, P / 2, [], [], [], ())
    assert s1.current.frame.stamp_s == 0.0025 and s1.seq == 1
    np.testing.assert_allclose(s1.current.q, 0.25 * Q8)
    assert s1.next_release_s == pytest.approx(1.5 * P)
    # Two frames matched in one poll leave one per release period, oldest first.
    s2 = m.step(s1, 0.02, [js(0.020, 2.0), js(0.030, 3.0)], [frame(0.0225), frame(0.015)],
                [], ())
    assert [p.frame.stamp_s for p in s2.ready] == [0.015, 0.0225]
    s3 = m.step(s2, 1.5 * P, [], [], [], ())
    assert s3.current.frame.stamp_s == 0.015 and len(s3.ready) == 1
    np.testing.assert_allclose(s3.current.q, 1.5 * Q8)


def test_unmatched_frames_are_dropped_counted_and_never_released():
    cfg = StampMatchingConfig(match_wait_s=0.1)
    m = ScriptedMatcher({}, cfg)
    s = m.step(m._get(m.CreateDefaultContext()), 0.0, [js(0.0, 0.0), js(0.01, 1.0)],
               [frame(0.5), frame(-0.2)], [], ())
    # -0.2 is before the buffer: dropped at once; 0.5 waits for a later joint state.
    assert s.stats.frames_unmatched == 1 and len(s.pending) == 1 and "older" in s.last_unmatched
    s = m.step(s, 0.05, [js(0.02, 2.0)], [], [], ())
    assert len(s.pending) == 1
    s = m.step(s, 0.11, [js(0.03, 3.0)], [], [], ())
    assert s.stats.frames_unmatched == 2 and not s.pending and s.current is None
    assert "no joint state later than its stamp" in s.last_unmatched
    assert s.fault == ""


def test_faults_name_the_stream_and_the_numbers():
    cfg = StampMatchingConfig(max_out_of_order_joint_states=2, joint_state_timeout_s=0.5,
                              depth_timeout_s=1.0, unmatched_timeout_s=1.0)
    m = ScriptedMatcher({}, cfg)
    s = m.step(m._get(m.CreateDefaultContext()), 0.0, [js(1.0, 0), js(0.9, 0), js(0.8, 0)],
               [frame(1.0)], [], ())
    assert s.fault == ""
    s = m.step(s, 0.01, [js(0.7, 0)], [], [], ())
    assert s.fault.startswith("station (test): 3 joint states on /joints arrived out of order")
    assert "stamp 0.700000 s arrived after 1.000000 s" in s.fault
    # A sticky fault: later polls change nothing.
    ctx = m.CreateDefaultContext()
    # No joint state for 0.5 s.
    s = m.step(m._get(ctx), 0.0, [js(0.0, 0), js(0.01, 0)], [frame(0.005)], [], ())
    s = m.step(s, 0.3, [], [frame(0.3)], [], ())
    assert s.fault == ""
    s = m.step(s, 0.51, [], [frame(0.5)], [], ())
    assert "no joint state on /joints for 0.51 s" in s.fault
    # No depth frame for 1 s.
    s = m.step(m._get(ctx), 0.0, [js(0.0, 0)], [frame(-1.0)], [], ())
    s = m.step(s, 1.01, [js(1.0, 0)], [], [], ())
    assert "no depth frame on /depth for 1.01 s" in s.fault
    # Joint states stale by 0.5 s: frames keep coming and none matches for 1 s.
    s = m._get(ctx)
    for k in range(40):
        t = 0.03 * k
        s = m.step(s, t, [js(t - 0.5, 0), js(t - 0.49, 0)], [frame(t)], [], ())
        if s.fault:
            break
    assert "had no joint state on /joints to interpolate" in s.fault
    assert "stale" in s.fault and 0.9 < t < 1.5
    # Start-up: nothing at all.
    s = m.step(m._get(ctx), 0.0, [], [], [], ())
    s = m.step(s, 5.01, [], [], [], ())
    assert "no joint state on /joints within 5.0 s of start" in s.fault
    # A fatal input error ends it at once; a source error too.
    s = m.step(m._get(ctx), 0.0, [], [StationInputError("depth image on /depth is 4x4")], [],
               ())
    assert s.fault == "station (test): depth image on /depth is 4x4"
    s = m.step(m._get(ctx), 0.0, [], [], ["the ROS master stopped answering"], ())
    assert "master" in s.fault


def test_sequence_gaps_count_lost_messages():
    m = ScriptedMatcher({})
    s = m.step(m._get(m.CreateDefaultContext()), 0.0, [js(0.0, 0, seq=5), js(0.01, 0, seq=8)],
               [frame(0.005, seq=10), frame(0.006, seq=11), frame(0.007, seq=15)], [], ())
    assert s.stats.joint_states_lost == 2 and s.stats.frames_lost == 3


def test_matched_frames_pass_the_depth_filter_and_unmatched_never_reach_it():
    """A Diagram: scripted messages -> StampMatcher -> DepthMedianFilter with capture on. Every
    released frame passes the filter's stamp-skew test (its state is at its stamp); the frames
    that could not be matched are not seen at all; before the first release the filter sees
    NaN stamps (stale)."""
    P = 1.0 / 120.0
    script = {}
    for k in range(60):                     # 0.5 s of joint states at 100 Hz, frames at 30 Hz
        t = k * P
        joints = [js(t - 0.004, 0.0)]
        frames = [frame(t - 0.02, 1.0 + k)] if k % 4 == 0 and k > 0 else []
        if k == 20:
            frames.append(frame(t - 3.0))   # far too old: unmatched
        script[k] = (joints, frames)
    b = DiagramBuilder()
    m = b.AddSystem(ScriptedMatcher(script))
    f = b.AddSystem(DepthMedianFilter(SMALL_CAMERA, frames_per_pose=10, min_valid_samples=1))
    capture = b.AddSystem(ConstantVectorSource([1.0]))
    b.Connect(m.depth_output, f.depth_input)
    b.Connect(m.stamp_output, f.stamp_input)
    b.Connect(m.state_output, f.state_input)
    b.Connect(capture.get_output_port(), f.capture_input)
    d, sim = simulate(b, 0.5)
    ctx = sim.get_context()
    stats = m.stats_output.Eval(m.GetMyContextFromRoot(ctx))
    rejected = f.frames_rejected_output.Eval(f.GetMyContextFromRoot(ctx))
    assert stats.frames_unmatched == 1 and stats.frames_matched == 14
    assert stats.frames_released >= 13 and stats.frames_skipped == 0
    motion, stale, duplicate = rejected
    assert motion == 0 and duplicate == 0
    assert stale == 2                       # its ticks at 0 and 1/30 s, before the first release
    assert f.views_completed_output.Eval(f.GetMyContextFromRoot(ctx))[0] == 1
    median = f.depth_output.Eval(f.GetMyContextFromRoot(ctx)).data[:, :, 0]
    assert math.isclose(float(median[0, 0]), np.median(1.0 + 4 * np.arange(1, 11)))


def test_configs_load_with_drakes_yaml_load_typed():
    from kiip_drake.station.lcm import LcmStationConfig
    from kiip_drake.station.ros import RosStationConfig

    lcm = yaml_load_typed(schema=LcmStationConfig, data="""
        lcm_url: memq://
        depth_channel: HEAD_DEPTH
        command_gripper: true
        camera: {width_px: 320, focal_x_px: 277.2}
        matching: {max_interpolation_gap_s: 0.03}
        """, defaults=LcmStationConfig())
    assert lcm.lcm_url == "memq://" and lcm.depth_channel == "HEAD_DEPTH" and lcm.command_gripper
    assert lcm.camera.width_px == 320 and lcm.camera.height_px == 480
    assert lcm.matching.max_interpolation_gap_s == 0.03 and lcm.matching.match_wait_s == 0.25
    lcm.validate()
    ros = yaml_load_typed(schema=RosStationConfig, data="""
        joint_state_topic: /robot/joint_states
        matching: {depth_timeout_s: 2.0}
        """, defaults=RosStationConfig())
    assert ros.joint_state_topic == "/robot/joint_states"
    assert ros.depth_topic == "/hsrb/head_rgbd_sensor/depth_registered/image_rect_raw"
    assert ros.arm_command_topic == "/hsrb/arm_trajectory_controller/command"
    assert ros.gripper_command_topic == "/hsrb/gripper_controller/command"
    assert ros.matching.depth_timeout_s == 2.0
    ros.validate()
    with pytest.raises(ValueError, match="poll_period_s"):
        StampMatchingConfig(poll_period_s=0.1).validate()


def test_default_camera_config_is_the_simulated_head_camera():
    from kiip_drake.station.sim import camera_info_of, head_camera_config
    from kiip_drake.station.stamp_matching import HardwareCameraConfig

    a, b = HardwareCameraConfig().camera_info(), camera_info_of(head_camera_config())
    assert (a.width(), a.height()) == (b.width(), b.height())
    np.testing.assert_allclose(a.intrinsic_matrix(), b.intrinsic_matrix())


def test_lcm_depth_codec_round_trips_and_refuses_other_images():
    from drake import lcmt_image

    from kiip_drake.station.lcm import decode_depth, encode_depth

    depth = np.array([[0.5004, np.inf, 0.0, np.nan], [1.25, 9.0, 0.7777, 2.0]], np.float32)

    def size_ok(d, what):
        assert d.shape == (2, 4), what

    f = decode_depth(encode_depth(depth, 1_234_567, 9, depth_format="32F", compress=False),
                     "CH", size_ok)
    assert f.stamp_s == pytest.approx(1.234567) and f.seq == 9
    np.testing.assert_array_equal(f.depth_m, depth)
    f = decode_depth(encode_depth(depth, 5, 1, depth_format="16U", compress=True), "CH", size_ok)
    np.testing.assert_allclose(f.depth_m, [[0.500, 0, 0, 0], [1.25, 9.0, 0.778, 2.0]], atol=1e-6)
    msg = encode_depth(depth, 5, 1, pixel_format=lcmt_image.PIXEL_FORMAT_RGB)
    with pytest.raises(StationInputError, match="no PIXEL_FORMAT_DEPTH image"):
        decode_depth(msg, "CH", size_ok)
    msg = encode_depth(depth, 5, 1)
    msg.images[0].channel_type = lcmt_image.CHANNEL_TYPE_UINT8
    with pytest.raises(StationInputError, match="channel_type"):
        decode_depth(msg, "CH", size_ok)


def test_ros_depth_codec_reads_16uc1_millimetres_and_32fc1_metres():
    ros = pytest.importorskip("kiip_drake.station.ros")
    try:
        from kiip_drake.station._rospy_path import import_ros
        rospy, sensor_msgs = import_ros("rospy", "sensor_msgs.msg")
    except ImportError as e:
        pytest.skip(str(e))
    depth = np.array([[0.5004, np.inf, 0.0], [1.25, 9.0, 0.7777]], np.float32)

    def size_ok(d, what):
        if d.shape != (2, 3):
            raise StationInputError(f"depth image {what} is {d.shape}")

    m16 = ros.encode_depth(sensor_msgs.Image, rospy, depth, 1700000000.25, "16UC1")
    assert m16.step == 6 and len(m16.data) == 12
    f = ros.decode_depth(m16, "/d", size_ok)
    assert f.stamp_s == pytest.approx(1700000000.25, abs=1e-6)
    np.testing.assert_allclose(f.depth_m, [[0.500, 0, 0], [1.25, 9.0, 0.778]], atol=1e-6)
    m32 = ros.encode_depth(sensor_msgs.Image, rospy, depth, 1.0, "32FC1")
    np.testing.assert_array_equal(ros.decode_depth(m32, "/d", size_ok).depth_m, depth)
    m32.encoding = "rgb8"
    with pytest.raises(StationInputError, match="encoding 'rgb8'; expected '16UC1'"):
        ros.decode_depth(m32, "/d", size_ok)
    big = ros.encode_depth(sensor_msgs.Image, rospy, np.zeros((3, 3), np.float32), 1.0)
    with pytest.raises(StationInputError, match="is"):
        ros.decode_depth(big, "/d", size_ok)


def test_state_output_is_the_frames_state_unless_the_frames_fall_behind():
    """arm.state_measured carries the released frame's interpolated state at its stamp; when
    the frames stop or lag (newest joint state > max_state_lag_s newer) it carries the newest
    joint state instead, whose stamp the depth filter's skew test then rejects with the frame."""
    m = ScriptedMatcher({}, StampMatchingConfig(max_state_lag_s=0.15))
    ctx = m.CreateDefaultContext()
    s = m.step(m._get(ctx), 0.0, [js(0.0, 0.0), js(0.01, 1.0)], [frame(0.005)], [], ())
    s = m.step(s, 1 / 60, [js(0.1, 2.0)], [], [], ())

    def outputs(state):
        ctx.get_mutable_abstract_state(0).set_value(state)
        return m.state_output.Eval(ctx), m.stamp_output.Eval(ctx)[0]

    x, stamp = outputs(s)
    assert stamp == 0.005 and x[-1] == 0.005
    np.testing.assert_allclose(x[:8], 0.5 * Q8)
    s = m.step(s, 0.2, [js(0.2, 3.0)], [], [], ())          # 0.195 s newer than the frame
    x, stamp = outputs(s)
    assert stamp == 0.005 and x[-1] == 0.2
    np.testing.assert_allclose(x[:8], 3.0 * Q8)


def test_a_lasting_backlog_is_cut_to_keep_the_latency_at_one_frame():
    """Frames arrive as fast as they are released: three arriving at once would otherwise
    stay queued for ever (every frame two periods late)."""
    P = 1.0 / 30.0
    m = ScriptedMatcher({}, StampMatchingConfig(max_backlog_s=0.25))
    s = m.step(m._get(m.CreateDefaultContext()), 0.0, [js(-0.05, 0), js(0.0, 0)],
               [frame(-0.03), frame(-0.02), frame(-0.01)], [], ())
    lengths = []
    for j in range(20):                       # one new frame per release period
        t = (j + 0.5) * P
        s = m.step(s, t, [js(t, 0)], [frame(t - 0.005)], [], ())
        lengths.append(len(s.ready))
    # 4 waiting, one released: 3 wait for 0.25 s, then one is cut, and again, down to one.
    assert lengths[:3] == [3, 3, 3] and lengths[-1] == 1, lengths
    assert s.stats.frames_skipped == 2 and s.stats.frames_unmatched == 0
