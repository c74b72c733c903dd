"""Benchmark: collecting the LEGO training set (80 scans: 16 grasps x 5 structures).

    python -m benchmarks.collect [--scenario scenarios/lego_learn.yaml] [--workers 1 2]

Prints wall time and scans per second for each worker count, and checks that the manifests
agree. Target (issue 3): 80 scans in <= 3 minutes wall on 2 cores.
"""

import argparse
import os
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
    args = parser.parse_args(argv)

    import drake  # noqa: F401
    from kiip_drake.dataset import collect
    from kiip_drake.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    n = sum(scenario.grasps_of(e) for e in scenario.objects)
    print(f"# kiip collect benchmark: {args.scenario.name}, {n} scans; {os.cpu_count()} cores, "
          f"{platform.processor() or platform.machine()}, load {os.getloadavg()[0]:.2f}")
    print(f"{'workers':>8}{'wall s':>10}{'scans/s':>10}{'s/scan':>9}  target <= 180 s")
    manifests = []
    for w in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            m = collect(scenario, tmp, workers=w, progress=True)
            wall = time.perf_counter() - t0
        manifests.append([r["sha256"] for r in m["scans"]])
        print(f"{w:>8}{wall:>10.1f}{n / wall:>10.2f}{wall / n:>9.2f}  "
              f"{'MET' if wall <= 180 else 'NOT MET'}", flush=True)
    same = all(m == manifests[0] for m in manifests)
    print(f"manifests identical across worker counts: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
