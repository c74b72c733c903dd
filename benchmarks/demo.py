"""Benchmarks of the pile-clearing episode.

    python -m benchmarks.demo                 # `kiip demo` end to end: wall time, peak memory
    python -m benchmarks.demo --pile 0 1 2    # 5-object piles on these seeds: grasp success

The first runs ``kiip demo`` (learn the five LEGO structures from 8 scans each, then clear a
pile of their rebuilt versions) in a child process, as from a fresh clone (training scans in a
temporary folder), and samples the resident memory of the whole process tree (the demo and its
scan workers) every 0.2 s. Targets: <= 10 min wall, <= 2 GB peak on 2 cores.

The second clears ``scenarios/lego_clutter.yaml``'s pile on each seed (full 20-pose scans, the
discard bin for every object unless ``--train-data`` gives a ``kiip collect`` folder to fit the
fallback classifier on) and checks every JSON outcome against the simulator's ground truth.
Target: >= 90% of grasp attempts lift an object, over all seeds.

Progress goes to stderr, the report to stdout.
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
    print(out)
    load = os.getloadavg()
    print(f"kiip demo benchmark ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load avg "
          f"{load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f} at the end)")
    print(f"  exit status {proc.returncode}")
    print(f"  wall time   {wall:7.1f} s   (target <= 600 s: {'MET' if wall <= 600 else 'NOT MET'})")
    print(f"  peak memory {peak / 2**30:7.2f} GB  (process tree RSS, sampled every 0.2 s; "
          f"target <= 2 GB: {'MET' if peak <= 2 * 2**30 else 'NOT MET'})")
    if doc:
        t = doc["totals"]
        print(f"  pile: {t['cleared']}/{t['objects']} in bins, {t['correct']}/{t['placed']} "
              f"correct, grasp success {t['successful_attempts']}/{t['attempts']}")
    return 0 if proc.returncode == 0 else 1


def check_against_truth(doc) -> list[str]:
    """Disagreements between the report's outcomes and the simulator's final state."""
    bad = []
    for o in doc["objects"]:
        loc, out = o["final_location"], o["outcome"]
        if out in ("placed", "unscanned") and loc != f"bin:{o['bin']}":
            bad.append(f"{o['name']}: reported {out} in bin {o['bin']!r}, truth {loc}")
        if out == "knocked_off" and loc != "floor":
            bad.append(f"{o['name']}: reported knocked off, truth {loc}")
        if out not in ("placed", "unscanned") and loc.startswith("bin:"):
            bad.append(f"{o['name']}: reported {out}, truth {loc}")
    for a in doc["attempts"]:
        if a["success"] != (a["held_truth"] >= 0):
            bad.append(f"attempt {a['index']}: reported success={a['success']}, truth "
                       f"held {a['held_truth']}")
    return bad


def bench_pile(args) -> int:
    from kiip_drake.commands.run import _all_unknown, print_table
    from kiip_drake.episode import run_episode
    from kiip_drake.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "lego_clutter.yaml")
    classify = _all_unknown
    if args.train_data:
        from kiip_drake.dataset import load_dataset
        from kiip_drake.pile.classify import PoseNormalizedNearestMean
        scans = load_dataset(args.train_data)
        classify = PoseNormalizedNearestMean().fit(
            [d["occupancy"] for d in scans], [d["manifest"]["label"] for d in scans])
    rows, docs = [], []
    for seed in args.pile:
        print(f"[pile] seed {seed}", file=sys.stderr, flush=True)
        c0 = time.process_time()
        r = run_episode(scenario, seed=seed, classify=classify, name="lego_clutter.yaml",
                        log=sys.stderr if args.verbose else None)
        print_table(r)
        doc = json.loads(json.dumps(r.to_json()))
        docs.append(doc)
        rows.append((seed, r.totals(), check_against_truth(doc), time.process_time() - c0))
    if args.json:
        args.json.write_text(json.dumps(docs, indent=1))
    print(f"\npile benchmark: {scenario.pile.num_objects} objects per pile, full "
          f"{scenario.protocol.num_poses}-pose scans")
    print(f"{'seed':>5}{'cleared':>9}{'attempts':>10}{'lifted':>8}{'success':>9}"
          f"{'robot s':>9}{'wall s':>8}{'cpu s':>7}  truth check")
    n_att = n_ok = 0
    for seed, t, bad, cpu in rows:
        n_att += t["attempts"]
        n_ok += t["successful_attempts"]
        print(f"{seed:>5}{t['cleared']:>5}/{t['objects']:<3}{t['attempts']:>10}"
              f"{t['successful_attempts']:>8}{t['grasp_success_rate']:>9.0%}"
              f"{t['sim_time_s']:>9.0f}{t['wall_time_s']:>8.0f}{cpu:>7.0f}  "
              f"{'ok' if not bad else '; '.join(bad)}")
    rate = n_ok / n_att if n_att else float("nan")
    print(f"grasp success over all seeds: {n_ok}/{n_att} = {rate:.0%} (target >= 90%: "
          f"{'MET' if rate >= 0.9 else 'NOT MET'}); all piles cleared: "
          f"{all(t['cleared'] == t['objects'] for _, t, _, _ in rows)}; "
          f"truth checks: {'ok' if not any(b for _, _, b, _ in rows) else 'FAILED'}")
    return 0 if rate >= 0.9 and not any(b for _, _, b, _ in rows) else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0, help="kiip demo's pile seed")
    p.add_argument("--pile", type=int, nargs="*", default=None, metavar="SEED",
                   help="run the pile success-rate benchmark on these seeds instead")
    p.add_argument("--train-data", type=Path, default=None)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--verbose", action="store_true")
    args = p.parse_args(argv)
    if args.pile is not None:
        args.pile = args.pile or [0, 1, 2]
        return bench_pile(args)
    return bench_demo(args)


if __name__ == "__main__":
    sys.exit(main())
