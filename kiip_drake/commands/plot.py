"""``kiip plot``: pictures of results — a scan file's grid (slices and a 3D view, matplotlib),
or a screenshot of a recorded Meshcat replay (``kiip scan --html``) in headless Chromium."""

import sys
from pathlib import Path

from kiip_drake.validate import input_file_arg, nonnegative_int_arg, output_file_arg, size_arg


def register(subparsers):
    p = subparsers.add_parser(
        "plot", help="PNG of a scan file's grid, or a screenshot of a Meshcat replay (.html)")
    p.add_argument("input", type=input_file_arg, help="a scan file (.npz) or a Meshcat replay (.html)")
    p.add_argument("--out", type=output_file_arg(".png"), required=True, help="PNG to write")
    p.add_argument("--title", help="figure title (scan files; default: the object and label)")
    p.add_argument("--occupancy", action="store_true",
                   help="plot the occupancy grid instead of the point counts")
    p.add_argument("--size", type=size_arg, default="1280x800", metavar="WxH",
                   help="screenshot size in pixels (replays; default 1280x800)")
    p.add_argument("--wait-ms", type=nonnegative_int_arg, default=30000, metavar="MS",
                   help="page time before the screenshot (replays; default 30000: the end of "
                        "a 20-pose scan's replay; virtual time, shot in a few seconds)")
    p.set_defaults(func=run)


def run(args) -> int:
    suffix = args.input.suffix.lower()
    try:
        if suffix in (".html", ".htm"):
            from kiip_drake.viz.browser import BrowserError, screenshot
            try:
                out = screenshot(args.input, args.out, size=args.size,
                                 virtual_time_ms=args.wait_ms)
            except BrowserError as e:
                print(f"kiip plot: error: {e}", file=sys.stderr)
                return 2
        else:
            from kiip_drake.plots import plot_grid
            from kiip_drake.scanfile import ScanFileError, load_scan
            try:
                d = load_scan(args.input)
            except ScanFileError as e:
                print(f"kiip plot: error: {e}", file=sys.stderr)
                return 2
            title = args.title or (f"{d['object']} ({args.input.name}"
                                   + ("" if d["complete"] else ", INCOMPLETE") + ")")
            grid = d["occupancy"] if args.occupancy else d["counts"]
            min_points = None
            if not args.occupancy and d["occupancy"].any():
                # The threshold the scan used: the smallest count among its occupied voxels.
                min_points = int(d["counts"][d["occupancy"] > 0].min())
            out = plot_grid(grid, args.out, title=title, voxel_size_m=d["voxel_size"],
                            grid_origin_G=d["grid_origin_G"], min_points=min_points)
    except (OSError, ValueError) as e:
        print(f"kiip plot: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
