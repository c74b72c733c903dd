"""``kiip collect SCENARIO --out DIR``: a dataset of scan files plus a manifest."""

import sys
from pathlib import Path

from kiip_drake.ray_backend import check_ray_address
from kiip_drake.validate import output_dir_arg, positive_int_arg


def register(subparsers):
    p = subparsers.add_parser("collect", help="collect a scenario's scans into a dataset folder")
    p.add_argument("scenario", type=Path, help="scenario YAML (scenarios/*.yaml)")
    p.add_argument("--out", type=output_dir_arg(), required=True,
                   help="dataset folder (created; resumable)")
    p.add_argument("--workers", type=positive_int_arg, default=1,
                   help="parallel scans (processes, >= 1)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--ray-address", default=None,
                   help="an existing Ray cluster (default: start a local Ray instance)")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.config import ConfigError
    from kiip_drake.dataset import check_collectable, collect
    from kiip_drake.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
        check_collectable(scenario, args.out)
        if args.ray_address is not None:
            check_ray_address(args.ray_address, args.backend)
    except (ConfigError, ValueError) as e:
        print(f"kiip collect: error: {e}", file=sys.stderr)
        return 2
    manifest = collect(scenario, args.out, workers=args.workers, backend=args.backend,
                       ray_address=args.ray_address)
    n = len(manifest["scans"])
    incomplete = [r["file"] for r in manifest["scans"] if not r["complete"]]
    print(f"{args.out}: {n} scans, manifest {args.out / 'manifest.json'}")
    for f in incomplete:
        print(f"INCOMPLETE: {f}", file=sys.stderr)
    return 0 if not incomplete else 1
