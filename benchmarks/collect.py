"""Benchmark: collecting the LEGO training set (80 scans: 16 grasps x 5 structures).

    python -m benchmarks.collect [--scenario scenarios/lego_learn.yaml] [--workers 1 2]
                                 [--backends local ray]

Prints wall time, scans per second and the CPU time of the collecting processes for each
backend and worker count, and checks that the manifests agree. Target (issue 14): 80 scans in
<= 40 s wall with 2 workers (issue 3's was 3 minutes). The CPU column is what a machine shared
with other work cannot inflate much: with W workers on W idle cores the wall time is about
CPU / W. (Ray's workers are not this process's children: its CPU column reads "-".)
"""

import argparse
import os
import resource
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "lego_learn.yaml")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["local"], choices=["local", "ray"],
                        help="collect backends to run, each with every worker count "
                             "(default: local)")
    args = parser.parse_args(argv)

    import drake  # noqa: F401
    from kiip_drake.dataset import collect
    from kiip_drake.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    n = sum(scenario.grasps_of(e) for e in scenario.objects)
    print(f"# kiip collect benchmark: {args.scenario.name}, {n} scans; {os.cpu_count()} cores, "
          f"{platform.processor() or platform.machine()}, load {os.getloadavg()[0]:.2f}")
    print(f"{'backend':>8}{'workers':>8}{'wall s':>10}{'scans/s':>10}{'s/scan':>9}"
          f"{'CPU s':>9}{'load':>7}  target <= {TARGET_S:.0f} s with 2 workers")
    manifests = []
    for backend in args.backends:
        for w in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                cpu0 = _cpu_s()
                t0 = time.perf_counter()
                m = collect(scenario, tmp, workers=w, backend=backend, progress=True)
                wall = time.perf_counter() - t0
                cpu = _cpu_s() - cpu0
            manifests.append([r["sha256"] for r in m["scans"]])
            target = ("MET" if wall <= TARGET_S else "NOT MET") if w == 2 else ""
            print(f"{backend:>8}{w:>8}{wall:>10.1f}{n / wall:>10.2f}{wall / n:>9.2f}"
                  f"{'-' if backend == 'ray' else f'{cpu:.1f}':>9}{os.getloadavg()[0]:>7.2f}  "
                  f"{target}", flush=True)
    same = all(m == manifests[0] for m in manifests)
    print(f"manifests identical across worker counts and backends: {same}")
    return 0 if same else 1


TARGET_S = 40.0


def _cpu_s() -> float:
    """User + system CPU seconds of this process and of its children that have exited."""
    own, kids = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                      resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


if __name__ == "__main__":
    sys.exit(main())
