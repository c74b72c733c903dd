"""Benchmarks of the pile-clearing episode.

    python -m benchmarks.demo                 # `kiip demo` end to end: wall time, peak memory
    python -m benchmarks.demo --pile 0 1 2    # = python -m benchmarks.pile --seeds 0 1 2

The first runs ``kiip demo`` (learn the five LEGO structures from 8 scans each, then clear a
pile of their rebuilt versions) in a child process, as from a fresh clone (training scans in a
temporary folder), and samples the resident memory of the whole process tree (the demo and its
scan workers) every 0.2 s. Targets: <= 10 min wall, <= 2 GB peak on 2 cores.

The second is ``benchmarks/pile.py`` (see there): ``scenarios/lego_clutter.yaml``'s pile on
each seed, every JSON outcome checked against the simulator's ground truth.

Progress goes to stderr, the report to stdout and to ``benchmarks/results/demo.txt``.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kiip_drake.task.report import truth_disagreements

from benchmarks._report import write_report

ROOT = Path(__file__).resolve().parent.parent


def _tree_rss_bytes(pid: int) -> int:
    """Resident memory of ``pid`` and all its descendants (Linux /proc)."""
    children = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(d))
        except (OSError, ValueError, IndexError):
            continue
    total, todo = 0, [pid]
    page = os.sysconf("SC_PAGE_SIZE")
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * page
        except (OSError, ValueError):
            pass
        todo += children.get(p, [])
    return total


def bench_demo(args) -> int:
    with tempfile.TemporaryDirectory(prefix="kiip_bench_") as tmp:
        report = Path(tmp) / "demo.json"
        cmd = [sys.executable, "-m", "kiip_drake.cli", "demo", "--json", str(report),
               "--seed", str(args.seed)]
        print(f"[demo] {' '.join(cmd)}", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, _tree_rss_bytes(proc.pid))
            time.sleep(0.2)
        wall = time.perf_counter() - t0
        out = proc.stdout.read()
        doc = json.loads(report.read_text()) if report.exists() else None
    load = os.getloadavg()
    lines = [out.rstrip("\n"), "",
             f"kiip demo benchmark ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load avg "
             f"{load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f} at the end)",
             f"  exit status {proc.returncode}",
             f"  wall time   {wall:7.1f} s   (target <= 600 s: "
             f"{'MET' if wall <= 600 else 'NOT MET'})",
             f"  peak memory {peak / 2**30:7.2f} GB  (process tree RSS, sampled every 0.2 s; "
             f"target <= 2 GB: {'MET' if peak <= 2 * 2**30 else 'NOT MET'})"]
    if doc:
        t = doc["totals"]
        bad = truth_disagreements(doc)
        lines.append(f"  pile: {t['cleared']}/{t['objects']} in bins, {t['correct']}/"
                     f"{t['placed']} correct, grasp success {t['successful_attempts']}/"
                     f"{t['attempts']}; truth check {'ok' if not bad else '; '.join(bad)}")
    write_report("\n".join(lines) + "\n", args.out)
    return 0 if proc.returncode == 0 else 1


def bench_pile(args) -> int:
    """``--pile``: the 3-seed pile benchmark (``benchmarks/pile.py``)."""
    from benchmarks import pile
    argv = ["--seeds", *map(str, args.pile)]
    if args.train_data:
        argv += ["--train-data", str(args.train_data)]
    if args.json:
        argv += ["--json", str(args.json)]
    if args.verbose:
        argv += ["--verbose"]
    return pile.main(argv)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0, help="kiip demo's pile seed")
    p.add_argument("--pile", type=int, nargs="*", default=None, metavar="SEED",
                   help="run the pile success-rate benchmark on these seeds instead")
    p.add_argument("--train-data", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "demo.txt",
                   help="kiip demo's report file ('-': none)")
    args = p.parse_args(argv)
    if args.pile is not None:
        args.pile = args.pile or [0, 1, 2]
        return bench_pile(args)
    return bench_demo(args)


if __name__ == "__main__":
    sys.exit(main())
