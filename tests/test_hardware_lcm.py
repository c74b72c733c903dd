"""The LCM station: the same Diagram as in simulation, fed over LCM (memq:// only) by the
simulated robot speaking the robot's interface in the same process; a log of the live run
replays to the same grid; faults end the scan with a clear report."""

import time

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder, PortDataType

from kiip_drake import station as ports
from kiip_drake.cli import main
from kiip_drake.commands.sim_robot import SimRobotFaults, add_sim_robot
from kiip_drake.metrics import precision_recall, truth_surface_voxels
from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scan import build_sim_scan, build_station_scan, run_scan
from kiip_drake.scanfile import load_scan, save_scan
from kiip_drake.station.lcm import (LcmLogRecorder, LcmRobotTransport, LcmStationConfig,
                                    MakeLcmStation)
from kiip_drake.station.stamp_matching import STATION_FAULT, STATION_STATS

SPEC, SEED = "box:0.05,0.03,0.07", 3
SHORT = dict(roll_count=3, pitch_poses_deg=[])
HARDWARE_DIAGNOSTICS = {STATION_FAULT, STATION_STATS}
SIM_ONLY = {ports.CHEAT_X_GO, ports.CHEAT_LABEL, "query_object"}


def port_signatures(system):
    """{name: (data type, size, value type)} of a system's input and output ports."""
    def sig(port):
        kind = port.get_data_type()
        value = (type(port.Allocate().get_value()).__name__
                 if kind == PortDataType.kAbstractValued else None)
        return kind, port.size(), value

    ins = {system.get_input_port(i).get_name(): sig(system.get_input_port(i))
           for i in range(system.num_input_ports())}
    outs = {system.get_output_port(i).get_name(): sig(system.get_output_port(i))
            for i in range(system.num_output_ports())}
    return ins, outs


def assert_same_ports_as_sim(hardware_diagram):
    from tests.test_station import make_station

    sim_in, sim_out = port_signatures(make_station().diagram)
    hw_in, hw_out = port_signatures(hardware_diagram)
    assert hw_in == sim_in                      # the two command inputs, same types
    for name in ports.STATION_PORTS:
        assert name in (hw_in | hw_out)
        assert (hw_in | hw_out)[name] == (sim_in | sim_out)[name], name
    assert set(hw_out) - set(sim_out) == HARDWARE_DIAGNOSTICS
    assert set(sim_out) - set(hw_out) == SIM_ONLY


def test_lcm_station_exports_the_simulated_stations_ports(tmp_path):
    assert_same_ports_as_sim(MakeLcmStation(LcmStationConfig(lcm_url="memq://")).diagram)
    log = tmp_path / "one.lcmlog"
    import lcm

    f = lcm.EventLog(str(log), "w", overwrite=True)
    f.write_event(0, "HSR_JOINT_STATE", b"")
    f.close()
    assert_same_ports_as_sim(MakeLcmStation(log_path=log).diagram)


def scan_over_lcm(protocol, *, faults=None, record=None, depth_format="16U",
                  command_gripper=False):
    """The simulated robot and the LCM scan in one process (one Diagram) sharing a memq://
    DrakeLcm: they meet only on the LCM channels."""
    obj = parse_object_spec(SPEC)
    lcm = DrakeLcm("memq://")
    config = LcmStationConfig(lcm_url="memq://", command_gripper=command_gripper)
    builder = DiagramBuilder()
    robot = add_sim_robot(builder, transport=LcmRobotTransport(lcm, config,
                                                               depth_format=depth_format),
                          object_model=obj, grasp_seed=SEED, protocol=protocol, faults=faults)
    recorder = builder.AddSystem(LcmLogRecorder(lcm, record)) if record else None
    station = MakeLcmStation(config, lcm=lcm)
    scan = build_station_scan(station=station, protocol=protocol,
                              hand_motor_rad=robot.grasp.hand_motor_rad, object_model=obj,
                              builder=builder)
    result = run_scan(scan)
    if recorder is not None:
        recorder.close()
    return robot, scan, result


def score(occupancy, protocol, grasp, gripper_boxes):
    obj = parse_object_spec(SPEC)
    truth = truth_surface_voxels(obj, grasp.X_GO, grid_origin_G=protocol.grid_origin_G,
                                 voxel_size_m=protocol.voxel_size_m,
                                 grid_size=protocol.grid_size, exclude_boxes_G=gripper_boxes,
                                 exclude_margin_m=protocol.gripper_margin_m)
    precision, recall, _ = precision_recall(occupancy, truth)
    return precision, recall


def test_lcm_scan_matches_the_direct_simulated_scan_and_its_log_replays_to_the_same_grid(
        tmp_path, capsys):
    protocol = KiipProtocol()
    direct = build_sim_scan(object_model=parse_object_spec(SPEC), grasp_seed=SEED)
    d = run_scan(direct)
    log = tmp_path / "live.lcmlog"
    robot, scan, live = scan_over_lcm(protocol, record=log, command_gripper=True)
    assert live.complete, live.faults
    assert robot.grasp.X_GO.IsExactlyEqualTo(direct.grasp.X_GO)   # the same grasp
    assert live.X_GO is None                                      # no truth on "hardware"
    stats = live.station_stats
    assert stats["frames_unmatched"] == 0 and stats["frames_bad"] == 0
    assert stats["frames_lost"] == 0 and stats["joint_states_out_of_order"] == 0
    assert stats["frames_received"] > 30 * 15 and stats["joint_states_received"] > 100 * 15
    assert live.frames_rejected[1] <= 2       # stale: only before the first frame arrives
    p_direct = score(d.occupancy, protocol, direct.grasp, direct.gripper_boxes_G)
    p_live = score(live.occupancy, protocol, direct.grasp, direct.gripper_boxes_G)
    print(f"\nprecision/recall direct {p_direct}, lcm {p_live}")
    np.testing.assert_allclose(p_live, p_direct, atol=0.05)
    np.testing.assert_allclose(live.wrist_poses, protocol.wrist_poses(), atol=0.005)

    # Replay the recorded log through the same Diagram, with `kiip scan --backend lcm`.
    out = tmp_path / "replay.npz"
    t0 = time.perf_counter()
    assert main(["scan", "--backend", "lcm", "--replay", str(log), "--object", SPEC,
                 "--out", str(out)]) == 0
    replay = load_scan(out)
    assert "complete" in capsys.readouterr().out
    assert replay["complete"] and np.all(np.isnan(replay["X_GO"]))
    np.testing.assert_array_equal(replay["counts"], live.counts)
    np.testing.assert_array_equal(replay["stamps"], live.stamps)
    assert time.perf_counter() - t0 < 30


def test_dropped_depth_frames_are_counted_and_the_scan_still_completes():
    protocol = KiipProtocol(**SHORT)
    faults = SimRobotFaults(depth_drop_fraction=0.3, seed=1)
    robot, scan, r = scan_over_lcm(protocol, faults=faults, depth_format="32F")
    assert r.complete, r.faults
    # The station counts the gaps in the frames' sequence numbers (drops before the first or
    # after the last frame it received leave no gap).
    lost, dropped = r.station_stats["frames_lost"], robot.wire.frames_dropped
    assert dropped > 10 and dropped - 3 <= lost <= dropped
    assert score(r.occupancy, protocol, robot.grasp, scan.gripper_boxes_G)[0] > 0.9


@pytest.mark.parametrize("faults, expected, within_s", [
    (SimRobotFaults(depth_stop_after_s=1.0),
     "station (lcm): no depth frame on HSR_HEAD_DEPTH for 1.5", 3.0),
    (SimRobotFaults(joint_stamp_offset_s=-0.5),
     "had no joint state on HSR_JOINT_STATE to interpolate at their stamps (joint states "
     "stale", 3.0),
    (SimRobotFaults(depth_size_px=[320, 240]), "is 320x240, expected 640x480", 0.5),
    (SimRobotFaults(depth_encoding="rgb8"), "has no PIXEL_FORMAT_DEPTH image", 0.5),
    (SimRobotFaults(arm_jitter_rad=0.02), "arm did not settle at wrist pose 0 within 2.0 s", 2.5),
], ids=["depth-stops", "joints-stale", "wrong-size", "wrong-encoding", "arm-never-settles"])
def test_lcm_faults_end_the_scan_with_a_clear_report(tmp_path, faults, expected, within_s):
    protocol = KiipProtocol(**SHORT, pose_timeout_s=2.0)
    _, _, r = scan_over_lcm(protocol, faults=faults)
    assert not r.complete
    assert any(expected in f for f in r.faults), r.faults
    assert r.sim_time_s < within_s, r.sim_time_s
    save_scan(tmp_path / "faulted.npz", r)
    d = load_scan(tmp_path / "faulted.npz")
    assert not d["complete"] and any(expected in f for f in d["faults"])


def test_kiip_sim_robot_lcm_publishes_in_real_time(capsys):
    """The command itself (its own bus here: memq:// reaches no other process, so the scans
    above put the robot and the scan in one process)."""
    t0 = time.perf_counter()
    assert main(["sim-robot", "--lcm", "--lcm-url", "memq://", "--object", SPEC,
                 "--duration-s", "0.5", "--fault", "depth-drop:0.5"]) == 0
    err = capsys.readouterr().err
    assert "lcm robot holding box:0.05,0.03,0.07" in err and "stopped at t=0.50 s" in err
    assert time.perf_counter() - t0 > 0.5
    assert main(["sim-robot", "--object", SPEC]) == 2    # --ros or --lcm is required
    assert main(["sim-robot", "--lcm", "--lcm-url", "memq://", "--object", SPEC,
                 "--fault", "warp-drive"]) == 2
    assert "--fault 'warp-drive'" in capsys.readouterr().err
