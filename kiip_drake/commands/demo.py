"""``kiip demo``: the default demonstration."""

import sys

from kiip_drake.commands import progress_printer


def register(subparsers):
    p = subparsers.add_parser("demo", help="the default demonstration (also: kiip with no "
                              "arguments)")
    p.set_defaults(func=run)


def run(args) -> int:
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
        r = run_scan(scan, progress=progress_printer())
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


