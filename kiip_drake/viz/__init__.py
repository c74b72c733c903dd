"""Inspecting KIIP scans and pile episodes: Meshcat scenes (``viz.scan_meshcat`` for a scan,
``viz.episode_meshcat`` for a ``kiip run`` / ``kiip demo`` episode), headless-browser
screenshots (``viz.browser``) and the command-line options that turn them on.

This module imports nothing heavy, so that commands can register their options cheaply::

    from kiip_drake.viz import add_meshcat_arguments
    add_meshcat_arguments(parser)               # --meshcat, --meshcat-port, --html, ...
    ...
    from kiip_drake.viz.scan_meshcat import session_from_args
    viz = session_from_args(args)               # a no-op session when none was asked for
    scan = build_sim_scan(..., add_systems=viz.add_systems)
    with viz.running():
        result = run_scan(scan, realtime_rate=viz.realtime_rate)
"""


def add_meshcat_arguments(parser) -> None:
    """Adds the visualization options of a command that runs a KIIP Diagram (their values are
    checked while parsing: see kiip_drake/validate.py)."""
    from kiip_drake.validate import nonnegative_float_arg, output_file_arg, port_arg

    g = parser.add_argument_group("inspection")
    g.add_argument("--meshcat", action="store_true",
                   help="show the run live in Meshcat on localhost (the URL is printed)")
    g.add_argument("--meshcat-port", type=port_arg, metavar="PORT",
                   help="Meshcat's port (default: the first free one from 7000)")
    g.add_argument("--html", type=output_file_arg(".html", ".htm"), metavar="FILE",
                   help="write a self-contained Meshcat replay of the run (.html)")
    g.add_argument("--realtime-rate", type=nonnegative_float_arg, metavar="R",
                   help="pace the simulation at R x real time (default: 1.0 with --meshcat, "
                        "else as fast as possible)")
    g.add_argument("--keep-open", type=nonnegative_float_arg, metavar="SECONDS", default=None,
                   help="with --meshcat: keep serving the page this long after the run "
                        "(default: until Enter on a terminal, 0 otherwise)")
