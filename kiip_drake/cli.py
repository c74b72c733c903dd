"""The ``kiip`` command line: Kinematically-Informed Interactive Perception on a simulated or
real Toyota HSR."""

import argparse
import importlib
import sys

from kiip_drake.interrupts import Interrupted, interrupts_as_exceptions

# One module per subcommand, each with register(subparsers).
COMMAND_MODULES = (
    "kiip_drake.commands.scan",
    "kiip_drake.commands.demo",
    "kiip_drake.commands.run",
    "kiip_drake.commands.plot",
    "kiip_drake.commands.objects",
    "kiip_drake.commands.collect",
    "kiip_drake.commands.sim_robot",
    "kiip_drake.commands.pretrain",
    "kiip_drake.commands.train",
    "kiip_drake.commands.evaluate",
    "kiip_drake.commands.learn",
    "kiip_drake.commands.classify",
    "kiip_drake.commands.library",
    "kiip_drake.commands.reproduce",
    "kiip_drake.commands.label_scans",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kiip", description=__doc__,
        epilog="`kiip demo` (or `make demo`) scans, learns and clears a pile in a few minutes.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    """Runs one command; returns its exit code. Bad arguments return 2 (argparse's message is
    printed) before any work starts; SIGINT and SIGTERM stop the command with one line on
    stderr and exit code 128 + the signal (130, 143), after its ``finally`` blocks have
    removed temporary files and folders."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        parser.print_help()
        return 0
    with interrupts_as_exceptions():
        try:
            try:
                args = parser.parse_args(argv)
            except SystemExit as e:     # a usage error (printed) or --help: its exit code
                return e.code if isinstance(e.code, int) else 2
            if getattr(args, "func", None) is None:
                parser.print_help()
                return 2
            return args.func(args)
        except Interrupted as e:
            print(f"\nkiip {argv[0]}: {e}; stopped", file=sys.stderr, flush=True)
            return e.exit_code


if __name__ == "__main__":
    sys.exit(main())
