"""The ``kiip`` command line."""

import argparse
import sys
from pathlib import Path


def _progress_printer(stream=sys.stderr):
    def show(views, poses):
        bar = "#" * views + "." * (poses - views)
        end = "\n" if views >= poses else ""
        print(f"\r  views [{bar}] {views}/{poses}", end=end, file=stream, flush=True)
    return show


def _scan(args) -> int:
    from kiip_drake.config import ConfigError
    from kiip_drake.metrics import precision_recall, truth_surface_voxels
    from kiip_drake.objects import ObjectSpecError, parse_object_spec
    from kiip_drake.protocol import KiipProtocol, load_protocol
    from kiip_drake.scan import build_sim_scan, run_scan
    from kiip_drake.scanfile import save_scan
    from kiip_drake.station.sim import SimStationConfig

    try:
        obj = parse_object_spec(args.object)
        protocol = load_protocol(args.protocol) if args.protocol else KiipProtocol()
        config = SimStationConfig()
        config.noise.enabled = not args.no_noise
        config.noise.seed = args.noise_seed
        scan = build_sim_scan(object_model=obj, grasp_seed=args.grasp_seed, protocol=protocol,
                              station_config=config)
    except (ObjectSpecError, ConfigError, ValueError, FileNotFoundError) as e:
        print(f"kiip scan: error: {e}", file=sys.stderr)
        return 2
    print(f"scanning {obj.spec} (grasp seed {args.grasp_seed}, "
          f"{'no noise' if args.no_noise else f'noise seed {args.noise_seed}'}, "
          f"{protocol.num_poses} wrist poses)", file=sys.stderr)
    result = run_scan(scan, progress=_progress_printer())
    truth = truth_surface_voxels(
        obj, result.X_GO, grid_origin_G=result.grid_origin_G, voxel_size_m=result.voxel_size_m,
        grid_size=protocol.grid_size, exclude_boxes_G=scan.gripper_boxes_G,
        exclude_margin_m=protocol.gripper_margin_m)
    precision, recall, strict = precision_recall(result.occupancy, truth)
    out = save_scan(args.out, result)
    print(f"wrote {out}: {int(result.occupancy.sum())} occupied voxels, "
          f"{result.sim_time_s:.1f} s robot time in {result.wall_time_s:.2f} s wall")
    print(f"vs. the true surface: precision {precision:.3f}, recall {recall:.3f} "
          f"(strict {strict:.3f})")
    for fault in result.faults:
        print(f"FAULT: {fault}", file=sys.stderr)
    return 0 if result.complete else 1


def _demo(args) -> int:
    """Until the pile-clearing episode exists: scan a few primitives and print the table."""
    from kiip_drake.metrics import precision_recall, truth_surface_voxels
    from kiip_drake.objects import parse_object_spec
    from kiip_drake.scan import build_sim_scan, run_scan

    rows = []
    for spec, seed in [("box:0.05,0.03,0.07", 3), ("cylinder:0.033,0.09", 1),
                       ("sphere:0.03", 2)]:
        obj = parse_object_spec(spec)
        scan = build_sim_scan(object_model=obj, grasp_seed=seed)
        print(f"scanning {spec} (grasp seed {seed})", file=sys.stderr)
        r = run_scan(scan, progress=_progress_printer())
        truth = truth_surface_voxels(
            obj, r.X_GO, grid_origin_G=r.grid_origin_G, voxel_size_m=r.voxel_size_m,
            grid_size=scan.protocol.grid_size, exclude_boxes_G=scan.gripper_boxes_G,
            exclude_margin_m=scan.protocol.gripper_margin_m)
        rows.append((spec, seed, int(r.occupancy.sum()), *precision_recall(r.occupancy, truth),
                     r.sim_time_s, r.wall_time_s, r.complete))
    print(f"{'object':<22}{'seed':>5}{'voxels':>8}{'prec':>7}{'recall':>8}{'strict':>8}"
          f"{'robot s':>9}{'wall s':>8}  complete")
    for spec, seed, nv, p, rc, st, ts, tw, ok in rows:
        print(f"{spec:<22}{seed:>5}{nv:>8}{p:>7.3f}{rc:>8.3f}{st:>8.3f}{ts:>9.1f}{tw:>8.2f}  {ok}")
    return 0 if all(r[-1] for r in rows) else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="kiip", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    scan = sub.add_parser("scan", help="scan one held object on the simulated HSR")
    scan.add_argument("--object", required=True,
                      help="box:a,b,c | cylinder:r,h | sphere:r (metres)")
    scan.add_argument("--grasp-seed", type=int, default=0)
    scan.add_argument("--noise-seed", type=int, default=0)
    scan.add_argument("--no-noise", action="store_true", help="ideal depth (no sensor noise)")
    scan.add_argument("--protocol", type=Path, help="protocol YAML (keys override defaults)")
    scan.add_argument("--out", type=Path, required=True, help="scan file to write (.npz)")
    scan.set_defaults(func=_scan)
    demo = sub.add_parser("demo", help="the default demonstration")
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["demo"])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
