"""The simulated station: its ports, its arm, and its camera."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType

from kiip_drake import station as ports
from kiip_drake.objects import parse_object_spec
from kiip_drake.objects.grasp import Grasp
from kiip_drake.robot import CAMERA_FRAME, GRIPPER_FRAME, HsrKinematics
from kiip_drake.scan import build_sim_scan, run_scan
from kiip_drake.station.sim import MakeSimStation, SimStationConfig

Q0 = np.array([0.2, -1.57, -1.57, -1.57, 0.0, -0.28, -0.99, 0.3])


def make_station(noise=False, spec="box:0.05,0.03,0.07", X_GO=None):
    config = SimStationConfig()
    config.noise.enabled = noise
    grasp = Grasp(X_GO or RigidTransform([0, 0, 0.05]), 0.03, 0.1)
    return MakeSimStation(object_model=parse_object_spec(spec), grasp=grasp, config=config,
                          initial_q=Q0)


def test_station_exports_the_common_ports_with_their_types():
    st = make_station().diagram
    vec, abstract = PortDataType.kVectorValued, PortDataType.kAbstractValued
    expected_in = {ports.ARM_POSITION_COMMANDED: (vec, 5), ports.HEAD_POSITION_COMMANDED: (vec, 2),
                   ports.HAND_POSITION_COMMANDED: (vec, 1)}
    expected_out = {ports.ARM_STATE_MEASURED: (vec, 17), ports.DEPTH_STAMP: (vec, 1),
                    ports.DEPTH_IMAGE: (abstract, 0), ports.CHEAT_X_GO: (abstract, 0),
                    ports.CHEAT_LABEL: (abstract, 0)}
    for name, (kind, size) in expected_in.items():
        port = st.GetInputPort(name)
        assert port.get_data_type() == kind and port.size() == size
    for name, (kind, size) in expected_out.items():
        port = st.GetOutputPort(name)
        assert port.get_data_type() == kind and port.size() == size
    assert set(ports.STATION_PORTS) <= set(expected_in) | set(expected_out)


def run_station(station, body_cmd, hand_cmd, until_s):
    b = DiagramBuilder()
    b.AddSystem(station.diagram)
    b.ExportInput(station.diagram.GetInputPort(ports.ARM_POSITION_COMMANDED), "arm")
    b.ExportInput(station.diagram.GetInputPort(ports.HEAD_POSITION_COMMANDED), "head")
    b.ExportInput(station.diagram.GetInputPort(ports.HAND_POSITION_COMMANDED), "hand")
    d = b.Build()
    sim = Simulator(d)
    d.GetInputPort("arm").FixValue(sim.get_mutable_context(), np.asarray(body_cmd)[:5])
    d.GetInputPort("head").FixValue(sim.get_mutable_context(), np.asarray(body_cmd)[5:7])
    d.GetInputPort("hand").FixValue(sim.get_mutable_context(), [hand_cmd])
    sim.AdvanceTo(until_s)
    return station.diagram.GetMyContextFromRoot(sim.get_context())


def test_arm_follows_commands_within_velocity_limits():
    station = make_station()
    cmd = Q0[:7].copy()
    cmd[4] = 1.0          # wrist_roll +1 rad at 1.5 rad/s: 0.667 s
    cmd[0] = 0.3          # arm_lift +0.1 m at 0.2 m/s: 0.5 s
    ctx = run_station(station, cmd, 0.3, 0.3)
    state = station.diagram.GetOutputPort(ports.ARM_STATE_MEASURED).Eval(ctx)
    q, v, stamp = state[:8], state[8:16], state[16]
    # After 0.3 s: roll moved 1.5 * 0.3 = 0.45 rad, lift 0.2 * 0.3 = 0.06 m (the update at
    # t = 0.3 itself is the 31st, so allow one period).
    assert q[4] == pytest.approx(0.45, abs=0.016) and v[4] == pytest.approx(1.5)
    assert q[0] == pytest.approx(0.26, abs=0.003) and v[0] == pytest.approx(0.2)
    assert stamp == pytest.approx(0.3, abs=0.011)
    station = make_station()
    ctx = run_station(station, cmd, 0.3, 1.0)
    state = station.diagram.GetOutputPort(ports.ARM_STATE_MEASURED).Eval(ctx)
    np.testing.assert_allclose(state[:7], cmd, atol=1e-12)
    np.testing.assert_array_equal(state[8:16], np.zeros(8))


def test_commands_beyond_limits_are_clipped_and_nan_is_named():
    station = make_station()
    cmd = Q0[:7].copy()
    cmd[4] = 10.0
    ctx = run_station(station, cmd, 0.3, 5.0)
    q = station.diagram.GetOutputPort(ports.ARM_STATE_MEASURED).Eval(ctx)[:8]
    assert q[4] == pytest.approx(3.67)
    cmd[2] = np.nan
    with pytest.raises(Exception, match="arm_roll_joint"):
        run_station(make_station(), cmd, 0.3, 0.05)


def test_camera_sees_the_held_object_where_the_kinematics_put_it():
    """The depth at the pixel of the object's near face equals its distance along the optical
    axis, computed with the perception kinematics (no noise)."""
    station = make_station(spec="box:0.05,0.05,0.05")
    ctx = run_station(station, Q0[:7], 0.3, 0.0)
    image = station.diagram.GetOutputPort(ports.DEPTH_IMAGE).Eval(ctx)
    depth = np.asarray(image.data)[:, :, 0]
    assert depth.shape == (480, 640)
    kin = HsrKinematics()
    kin.set_measured(Q0)
    X_CG = kin.X_AB(CAMERA_FRAME, GRIPPER_FRAME)
    p_C = X_CG.multiply([0.0, 0.0, 0.05])  # the box centre
    u = int(round(554.4 * p_C[0] / p_C[2] + 319.5))
    v = int(round(554.4 * p_C[1] / p_C[2] + 239.5))
    # The visible face is 2.5 cm (half the box) nearer than the centre, give or take the tilt.
    assert p_C[2] - 0.045 < depth[v, u] < p_C[2] - 0.015
    # Far background (nothing behind the robot's hand out to 9.2 m) reads +inf.
    assert np.isinf(depth[0, 0])


def _scan_counting_renders(render_every_frame):
    scan = build_sim_scan(object_model=parse_object_spec("box:0.05,0.03,0.07"), grasp_seed=1,
                          station_config=SimStationConfig(render_every_frame=render_every_frame))
    noise = scan.station.noise
    renders = []
    clean_render = noise._clean_render
    noise._clean_render = lambda depth: renders.append(1) or clean_render(depth)
    return run_scan(scan), len(renders)


def test_render_once_per_pose_gives_the_scan_of_rendering_every_frame():
    """The arm stands still while a pose's 10 frames are taken, so the station renders each
    pose once (20 renders, not 200) and draws every frame's noise from that render: the grid,
    the views' joint positions and stamps are exactly those of rendering every frame."""
    once, renders_once = _scan_counting_renders(False)
    every, renders_every = _scan_counting_renders(True)
    assert once.complete and every.complete
    assert (renders_once, renders_every) == (20, 200)
    np.testing.assert_array_equal(once.counts, every.counts)
    np.testing.assert_array_equal(once.wrist_poses, every.wrist_poses)
    np.testing.assert_array_equal(once.stamps, every.stamps)
