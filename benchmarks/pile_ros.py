"""The pile task over ROS against direct simulation (issue 13's benchmark row).

    python -m benchmarks.pile_ros                                   # lego_clutter, seed 0
    python -m benchmarks.pile_ros --scenario S.yaml --seed 3 --model m.pt --depth-rate-hz 15
    python -m benchmarks.pile_ros --learn scenarios/lego_learn.yaml  # kiip demo's classifier

Over ROS: a roscore on 127.0.0.1 (a free port) with ``/use_sim_time``, ``kiip sim-robot --ros
--scenario S --seed N --truth-json T`` and ``kiip run S --seed N --backend ros --json F``;
the simulated robot is stopped (SIGINT) when the run ends and writes its truth. Direct: ``kiip
run S --seed N --json D`` in one process. The same classifier for both (``--model``, or
``--learn``: each run collects the learning scenario's scans and fits on them before it
starts, as ``kiip demo``; else every object to the discard bin). It prints, for each: robot
time, wall time (the episode's, from its report: learning not included), the objects in
each bin (over ROS: as the robot reported them and as the simulation's truth has them; they
must agree), and the ratio of the wall times. Processes it starts are ended when it finishes
(also on Ctrl-C). Not a test: a table on stdout (and ``--out``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
import xmlrpc.client
from pathlib import Path

from benchmarks._report import write_report
from benchmarks.ros_soak import free_port, stop
from kiip_drake.task.report import IN_BIN_OUTCOMES

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "pile_ros.txt"


def log(msg):
    print(f"[pile_ros] {msg}", file=sys.stderr, flush=True)


def _wait_text(path: Path, text: str, proc, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in path.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"no {text!r} in {path}:\n{path.read_text()}")
        time.sleep(0.2)


def over_ros(args, tmp: Path, classifier: list) -> dict:
    """One run over ROS: robot and wall time, bins reported and true."""
    from kiip_drake.station.ros import wait_for_master

    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(tmp / "ros_home"),
               ROS_LOG_DIR=str(tmp / "ros_log"), PYTHONUNBUFFERED="1")
    procs = []

    def start(cmd, name):
        f = open(tmp / f"{name}.log", "w")
        procs.append((subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True),
                      name))
        return procs[-1][0]

    kiip = [sys.executable, "-m", "kiip_drake.cli"]
    truth, report = tmp / "truth.json", tmp / "ros.json"
    try:
        start(["roscore", "-p", str(port)], "roscore")
        os.environ["ROS_MASTER_URI"] = env["ROS_MASTER_URI"]
        wait_for_master(30.0)
        xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).setParam("/pile_ros",
                                                                  "/use_sim_time", True)
        robot = start(kiip + ["sim-robot", "--ros", "--scenario", str(args.scenario), "--seed",
                              str(args.seed), "--truth-json", str(truth), "--depth-rate-hz",
                              str(args.depth_rate_hz)], "sim-robot")
        _wait_text(tmp / "sim-robot.log", "is up", robot, 600)
        log("sim-robot up")
        w0 = time.monotonic()
        run = start(kiip + ["run", str(args.scenario), "--seed", str(args.seed), "--backend",
                            "ros", "--json", str(report), *classifier], "run")
        rc = run.wait()
        wall = time.monotonic() - w0
        stop(robot, signal.SIGINT)
    finally:
        for p, name in reversed(procs):
            stop(p, signal.SIGINT if name == "roscore" else signal.SIGTERM)
    doc, true = json.loads(report.read_text()), json.loads(truth.read_text())
    reported = collections.Counter(o["bin"] for o in doc["objects"]
                                   if o["outcome"] in IN_BIN_OUTCOMES)
    actual = collections.Counter(o["final_location"][4:] for o in true["objects"]
                                 if o["final_location"].startswith("bin:"))
    return dict(rc=rc, fault=doc["fault"], robot_s=doc["totals"]["sim_time_s"],
                wall_s=doc["totals"]["wall_time_s"], process_wall_s=wall,
                reported=dict(reported), truth=dict(actual), objects=len(true["objects"]),
                own_bin=sum(o["final_location"] == f"bin:{o['label']}" for o in true["objects"]),
                held_back_s=doc["profile"].get("runner.held_back_s", 0.0))


def direct(args, tmp: Path, classifier: list) -> dict:
    report = tmp / "direct.json"
    w0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "kiip_drake.cli", "run", str(args.scenario),
                        "--seed", str(args.seed), "--json", str(report), "--quiet",
                        *classifier], stdin=subprocess.DEVNULL, capture_output=True, text=True)
    wall = time.monotonic() - w0
    doc = json.loads(report.read_text())
    bins = collections.Counter(o["final_location"][4:] for o in doc["objects"]
                               if o["final_location"].startswith("bin:"))
    return dict(rc=r.returncode, robot_s=doc["totals"]["sim_time_s"],
                wall_s=doc["totals"]["wall_time_s"], process_wall_s=wall, truth=dict(bins),
                objects=len(doc["objects"]),
                own_bin=sum(o["final_location"] == f"bin:{o['true_label']}"
                            for o in doc["objects"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lego_clutter.yaml")
    ap.add_argument("--seed", type=int, default=0)
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--model", type=Path, default=None, help="a kiip train checkpoint")
    which.add_argument("--learn", type=Path, default=None,
                       help="a learning scenario (kiip run --learn)")
    ap.add_argument("--depth-rate-hz", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=RESULTS, help="- to print only")
    args = ap.parse_args(argv)
    classifier = (["--model", str(args.model)] if args.model else
                  ["--learn", str(args.learn)] if args.learn else [])
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="kiip_pile_ros_") as tmp:
        ros = over_ros(args, Path(tmp), classifier)
        log(f"over ROS: {ros}")
        sim = direct(args, Path(tmp), classifier)
        log(f"direct: {sim}")
    lines = [f"# python -m benchmarks.pile_ros --scenario {args.scenario.name} --seed "
             f"{args.seed} --depth-rate-hz {args.depth_rate_hz:g} "
             f"({' '.join(classifier) or 'every object to discard'})",
             f"# {platform.node()}, {os.cpu_count()} cores, load {load:.1f} at the start",
             "", "| run | exit | robot s | episode wall s | wall / robot | process wall s | "
             "objects in bins |", "|---|---|---|---|---|---|---|"]
    for name, r in (("over ROS (sim-robot + kiip run --backend ros)", ros),
                    ("direct (kiip run, one process)", sim)):
        bins = ", ".join(f"{k} {v}" for k, v in sorted(r["truth"].items())) or "none"
        lines.append(f"| {name} | {r['rc']} | {r['robot_s']:.1f} | {r['wall_s']:.0f} | "
                     f"{r['wall_s'] / max(r['robot_s'], 1e-9):.2f} | "
                     f"{r['process_wall_s']:.0f} | {bins} "
                     f"(of {r['objects']}) |")
    agree = ros["reported"] == ros["truth"]
    lines += ["", f"over ROS: the robot reported {ros['reported']}, the simulation's truth "
              f"has {ros['truth']}: {'agree' if agree else 'DISAGREE'}; fault: "
              f"{ros['fault'] or 'none'}; the runner held its clock back {ros['held_back_s']:.1f}"
              " s in all (slow handlers)",
              f"in their own class bin: over ROS {ros['own_bin']}/{ros['objects']}, direct "
              f"{sim['own_bin']}/{sim['objects']} (the runs' grasps and scans differ: no "
              "sleeping objects and no shared noise stream in the simulated robot)",
              f"wall time over ROS / direct: {ros['wall_s'] / sim['wall_s']:.2f}"]
    write_report("\n".join(lines) + "\n", args.out)
    return 0 if agree and ros["rc"] == 0 and sim["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
