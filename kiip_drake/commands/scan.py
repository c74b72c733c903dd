"""``kiip scan``: scan one held object on the simulated HSR and write a scan file."""

import sys
from pathlib import Path

from kiip_drake.commands import progress_printer


def register(subparsers):
    p = subparsers.add_parser("scan", help="scan one held object on the simulated HSR")
    p.add_argument("--object", required=True, help="a catalogue name (kiip objects), box:a,b,c | cylinder:r,h | sphere:r "
                   "(metres), or a YAML object file")
    p.add_argument("--grasp-seed", type=int, default=0)
    p.add_argument("--noise-seed", type=int, default=0)
    p.add_argument("--no-noise", action="store_true", help="ideal depth (no sensor noise)")
    p.add_argument("--protocol", type=Path, help="protocol YAML (keys override the defaults)")
    p.add_argument("--out", type=Path, required=True, help="scan file to write (.npz)")
    p.set_defaults(func=run)


def run(args) -> int:
    from kiip_drake.config import ConfigError
    from kiip_drake.metrics import precision_recall, truth_surface_voxels
    from kiip_drake.objects import ObjectSpecError
    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.protocol import KiipProtocol, load_protocol
    from kiip_drake.scan import build_sim_scan, run_scan
    from kiip_drake.scanfile import save_scan
    from kiip_drake.station.sim import SimStationConfig

    try:
        obj = get_object(args.object)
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
    result = run_scan(scan, progress=progress_printer())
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


