"""Soak benchmark of the ROS station path: does it sustain 30 Hz depth and 100 Hz joint states?

    python -m benchmarks.ros_soak [--minutes 5] [--object box:0.05,0.03,0.07] [--grasp-seed 3]

Starts a roscore on 127.0.0.1 (a free port) and ``kiip sim-robot --ros`` (noise on, real time),
then runs one scan Diagram with the ROS station in real time for ``--minutes``: the paper's 20
wrist poses repeated back to back (the views keep adding up in one grid). It reports:

* transport: messages received per topic, lost (gaps in header.seq over the whole soak) and the
  received rates;
* the station's receiver: frames matched / unmatched / skipped (full release queue), and the
  depth filter's rejections;
* latency, from a depth frame's header stamp (the sim-robot's wall clock) to (a) the frame being
  released to the perception systems and (b) its view's points reaching the grid (for the
  newest frame of each view), both measured with this process's wall clock in a Simulator
  monitor (one step, <= 1/120 s, of resolution);
* memory: this process's resident set size sampled every 10 s, and its slope after the first
  minute;
* the grid's precision / recall against the true object at the sim-robot's grasp (the same seed
  gives the same grasp).

Processes it starts are ended when it finishes (also on Ctrl-C). Not a test: a table on stdout.
"""

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def log(msg):
    print(f"[ros_soak] {msg}", file=sys.stderr, flush=True)


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def descendants_of(pid):
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int(
                    (entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        todo += kids
    return out


def stop(proc, sig):
    kids = descendants_of(proc.pid)
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
            proc.wait(10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    for pid in [proc.pid] + kids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(5)


def percentiles(values_s):
    if not values_s:
        return "n/a"
    ms = np.asarray(values_s) * 1e3
    return (f"{np.percentile(ms, 50):7.1f} {np.percentile(ms, 95):7.1f} {ms.max():7.1f} "
            f"{len(ms):7d}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--object", default="box:0.05,0.03,0.07")
    ap.add_argument("--grasp-seed", type=int, default=3)
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="kiip_ros_soak_"))
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp / "ros_home"),
               ROS_LOG_DIR=str(tmp / "ros_log"), PYTHONUNBUFFERED="1")
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME",
                                           "ROS_HOME", "ROS_LOG_DIR")})
    procs = []

    def start(cmd, name):
        f = open(tmp / f"{name}.log", "w")
        p = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        procs.append((p, name))
        return p

    try:
        return soak(args, tmp, start)
    finally:
        for p, name in reversed(procs):
            stop(p, signal.SIGINT if name == "roscore" else signal.SIGTERM)
        sim_log = tmp / "sim-robot.log"
        if sim_log.exists():
            for line in sim_log.read_text().splitlines():
                if "stopped at" in line:
                    print(f"sim-robot: {line.split(': ', 1)[1]}")


def soak(args, tmp, start) -> int:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import EventStatus

    from kiip_drake.metrics import precision_recall, truth_surface_voxels
    from kiip_drake.objects import parse_object_spec
    from kiip_drake.objects.grasp import sample_grasp
    from kiip_drake.protocol import KiipProtocol
    from kiip_drake.robot import HsrKinematics
    from kiip_drake.scan import build_station_scan, collect_result
    from kiip_drake.scan_pose import scan_start_q
    from kiip_drake.station.ros import MakeRosStation, RosInterface, RosStationConfig
    from kiip_drake.station.ros import wait_for_master

    duration_s = args.minutes * 60.0
    start(["roscore", "-p", os.environ["ROS_MASTER_URI"].rsplit(":", 1)[1]], "roscore")
    wait_for_master(30.0)
    log(f"roscore up at {os.environ['ROS_MASTER_URI']}")
    sim = start([sys.executable, "-m", "kiip_drake.cli", "sim-robot", "--ros", "--object",
                 args.object, "--grasp-seed", str(args.grasp_seed), "--duration-s",
                 str(duration_s + 120)], "sim-robot")
    deadline = time.monotonic() + 60
    while "is up" not in (tmp / "sim-robot.log").read_text():
        if sim.poll() is not None or time.monotonic() > deadline:
            print((tmp / "sim-robot.log").read_text(), file=sys.stderr)
            return 1
        time.sleep(0.1)
    log("sim-robot up")

    obj = parse_object_spec(args.object)
    protocol = KiipProtocol()
    kin = HsrKinematics()
    grasp = sample_grasp(obj, kin, np.random.default_rng(args.grasp_seed))
    q0, _ = scan_start_q(protocol, kin, grasp.hand_motor_rad)
    kin.set_measured(q0)
    truth = truth_surface_voxels(obj, grasp.X_GO, grid_origin_G=protocol.grid_origin_G,
                                 voxel_size_m=protocol.voxel_size_m,
                                 grid_size=protocol.grid_size,
                                 exclude_boxes_G=kin.gripper_boxes_G(),
                                 exclude_margin_m=protocol.gripper_margin_m)
    config = RosStationConfig()
    interface = RosInterface(config)
    time.sleep(1.0)   # connections up
    joint_topic, depth_topic = config.joint_state_topic, config.depth_topic

    # One Diagram for the whole soak: the paper's 20 poses, repeated to fill the duration (so
    # memory is measured in the steady state of one running station; every new Diagram with
    # Python systems costs a few MB that pydrake does not give back, see the README).
    base_protocol = KiipProtocol()
    poses_deg = np.degrees(base_protocol.wrist_poses())
    repeats = int(np.ceil(duration_s / 22.0)) + 1
    protocol = KiipProtocol(pitch_poses_deg=base_protocol.pitch_poses_deg + [
        [float(r), float(p)] for _ in range(repeats - 1) for r, p in poses_deg])
    n = protocol.num_poses
    log(f"one scan of {n} wrist poses ({repeats} x 20), stopped after {args.minutes} min")

    release_latency, grid_latency, rss, view_times = [], [], [(0.0, rss_mb())], []
    station = MakeRosStation(config, interface=interface)
    scan = build_station_scan(station=station, protocol=protocol, object_model=obj)
    s = scan.systems
    simulator = Simulator(s.diagram)
    context = simulator.get_mutable_context()
    m_ctx = station.matcher.GetMyContextFromRoot(context)
    acc_ctx = s.accumulator.GetMyContextFromRoot(context)
    seq_ctx = s.sequencer.GetMyContextFromRoot(context)
    seen = {"released": 0, "views": 0, "stamp": float("nan"), "next_rss": 10.0}
    t_start = time.monotonic()

    def monitor(root):
        del root
        now = time.time()
        released = station.matcher.released_count(m_ctx)
        if released != seen["released"]:
            seen["released"] = released
            release_latency.append(now - station.matcher.stamp_output.Eval(m_ctx)[0])
        views = int(s.accumulator.views_integrated_output.Eval(acc_ctx)[0])
        if views != seen["views"]:
            seen["views"] = views
            view_times.append(time.monotonic() - t_start)
            # The newest frame the filter can have taken for this view is the pair released
            # before this step: its stamp was recorded at the previous step.
            grid_latency.append(now - seen["stamp"])
        seen["stamp"] = station.matcher.stamp_output.Eval(m_ctx)[0]
        elapsed = time.monotonic() - t_start
        if elapsed >= seen["next_rss"]:
            rss.append((elapsed, rss_mb()))
            seen["next_rss"] += 10.0
        if (views >= n or elapsed > duration_s or s.sequencer.phase_name(seq_ctx) == "fault"
                or station.matcher.fault_output.Eval(m_ctx)):
            return EventStatus.ReachedTermination(s.accumulator, "soak finished")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(1.0)
    interface.discard_pending()   # what arrived while the Diagram was being built
    base = {k: list(v) for k, v in interface.received.items()}
    wall0 = time.perf_counter()
    simulator.AdvanceTo(duration_s + 60.0)
    result = collect_result(scan, context, time.perf_counter() - wall0)
    simulator.clear_monitor()
    station.close()
    totals = dict(result.station_stats or {})
    for i, k in enumerate(("rejected_motion", "rejected_stale", "rejected_duplicate")):
        totals[k] = int(result.frames_rejected[i])
    precision, recall, _ = precision_recall(result.occupancy, truth)
    views = len(result.wrist_poses)
    faults = [f for f in result.faults if "stopped after" not in f]
    elapsed = time.monotonic() - t_start
    rss.append((elapsed, rss_mb()))
    print(f"\nROS soak: {elapsed / 60:.1f} min, {views} views integrated in one scan Diagram "
          f"({views / max(1.0, elapsed) * 60:.0f} per min), object {args.object}, grasp seed "
          f"{args.grasp_seed}, ROS_MASTER_URI {os.environ['ROS_MASTER_URI']}")
    print(f"\n{'topic':58s} {'received':>9s} {'lost':>6s} {'lost %':>7s} {'rate Hz':>8s}")
    worst = 0.0
    for topic in (joint_topic, depth_topic):
        n_msgs, first, last = interface.received[topic]
        got = n_msgs - base[topic][0]
        expected = (last - first + 1) if first >= 0 else 0
        lost = max(0, expected - n_msgs)
        pct = 100.0 * lost / expected if expected else 0.0
        worst = max(worst, pct)
        print(f"{topic:58s} {got:9d} {lost:6d} {pct:7.3f} {got / elapsed:8.1f}")
    print("\nstation receiver: " + ", ".join(f"{k} {v}" for k, v in totals.items()))
    matched = totals.get("frames_matched", 0)
    unmatched = totals.get("frames_unmatched", 0)
    skipped = totals.get("frames_skipped", 0)
    print(f"frames unmatched {unmatched} ({100.0 * unmatched / max(1, matched + unmatched):.3f} "
          f"%), skipped from a full release queue {skipped} "
          f"({100.0 * skipped / max(1, matched):.3f} %)")
    print(f"\n{'latency (ms)':44s} {'p50':>7s} {'p95':>7s} {'max':>7s} {'n':>7s}")
    print(f"{'depth stamp -> released to perception':44s} {percentiles(release_latency)}")
    print(f"{'depth stamp -> points in the grid (newest)':44s} {percentiles(grid_latency)}")
    mb = [m for _, m in rss]
    warm = [(t, m) for t, m in rss if t >= 60.0] or rss
    slope = (np.polyfit([t for t, _ in warm], [m for _, m in warm], 1)[0] * 60
             if len(warm) > 2 else float("nan"))
    print(f"\nmemory RSS (MB): start {mb[0]:.0f}, at 1 min {warm[0][1]:.0f}, end {mb[-1]:.0f}, "
          f"max {max(mb):.0f}; slope after the first minute {slope:+.2f} MB/min")
    print(f"grid vs. the true object: precision {precision:.3f}, recall {recall:.3f}")
    if faults:
        print(f"FAULTS: {faults}")
    flat = not (slope > 1.0)
    ok = worst < 1.0 and not faults and flat
    print(f"\nverdict: {'PASS' if ok else 'FAIL'} (< 1 % lost on each topic, no fault, memory "
          "slope <= 1 MB/min after the first minute)")
    interface.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
