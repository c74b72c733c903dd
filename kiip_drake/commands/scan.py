"""``kiip scan``: scan one held object on the simulated HSR and write a scan file."""

import sys
from pathlib import Path

from kiip_drake.commands import progress_printer
from kiip_drake.validate import finite_float_arg, output_file_arg, seed_arg
from kiip_drake.viz import add_meshcat_arguments


def register(subparsers):
    p = subparsers.add_parser("scan", help="scan one held object on the simulated HSR")
    p.add_argument("--object", required=True, help="a catalogue name (kiip objects), box:a,b,c | cylinder:r,h | sphere:r "
                   "(metres), or a YAML object file")
    p.add_argument("--grasp-seed", type=seed_arg, default=0)
    p.add_argument("--noise-seed", type=seed_arg, default=0)
    p.add_argument("--no-noise", action="store_true", help="ideal depth (no sensor noise)")
    p.add_argument("--protocol", type=Path, help="protocol YAML (keys override the defaults)")
    p.add_argument("--out", type=output_file_arg(".npz"), required=True,
                   help="scan file to write (.npz); checked before the scan starts")
    add_meshcat_arguments(p)
    hw = p.add_argument_group("hardware (see README 'On the robot')")
    hw.add_argument("--backend", choices=("sim", "lcm", "ros"), default="sim",
                    help="sim: the simulated HSR; lcm / ros: the robot (or `kiip sim-robot`)")
    hw.add_argument("--station-config", type=Path,
                    help="LcmStationConfig / RosStationConfig YAML (channels, topics, camera)")
    hw.add_argument("--lcm-url", help="LCM URL (default: the station config's)")
    hw.add_argument("--replay", type=Path,
                    help="replay a recording instead of the live robot: an LCM log (lcm) or a "
                    "ROS 1 bag (ros)")
    hw.add_argument("--gripper-rad", type=finite_float_arg,
                    help="command hand_motor_joint to this angle (default: leave the grip)")
    p.set_defaults(func=run)


def run(args) -> int:
    if getattr(args, "backend", "sim") != "sim":
        from kiip_drake.commands.sim_robot import run_hardware_scan
        return run_hardware_scan(args)
    from kiip_drake.config import ConfigError
    from kiip_drake.objects import ObjectSpecError
    from kiip_drake.objects.catalogue import get_object
    from kiip_drake.protocol import KiipProtocol, load_protocol
    from kiip_drake.scan import build_sim_scan, run_scan, score_scan
    from kiip_drake.scanfile import save_scan
    from kiip_drake.station.sim import SimStationConfig
    from kiip_drake.viz.scan_meshcat import session_from_args

    try:
        obj = get_object(args.object)
        protocol = load_protocol(args.protocol) if args.protocol else KiipProtocol()
        config = SimStationConfig()
        config.noise.enabled = not args.no_noise
        config.noise.seed = args.noise_seed
        viz = session_from_args(args)   # --meshcat / --html (a no-op session without them)
        scan = build_sim_scan(object_model=obj, grasp_seed=args.grasp_seed, protocol=protocol,
                              station_config=config, add_systems=viz.add_systems)
    except (ObjectSpecError, ConfigError, ValueError, FileNotFoundError) as e:
        print(f"kiip scan: error: {e}", file=sys.stderr)
        return 2
    print(f"scanning {obj.spec} (grasp seed {args.grasp_seed}, "
          f"{'no noise' if args.no_noise else f'noise seed {args.noise_seed}'}, "
          f"{protocol.num_poses} wrist poses)", file=sys.stderr)
    with viz.running():
        result = run_scan(scan, progress=progress_printer(), realtime_rate=viz.realtime_rate)
    precision, recall, strict = score_scan(scan, result)
    out = save_scan(args.out, result)
    print(f"wrote {out}: {int(result.occupancy.sum())} occupied voxels, "
          f"{result.sim_time_s:.1f} s robot time in {result.wall_time_s:.2f} s wall")
    print(f"vs. the true surface: precision {precision:.3f}, recall {recall:.3f} "
          f"(strict {strict:.3f})")
    for fault in result.faults:
        print(f"FAULT: {fault}", file=sys.stderr)
    viz.hold()
    return 0 if result.complete else 1


