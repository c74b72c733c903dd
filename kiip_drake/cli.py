"""The ``kiip`` command line: Kinematically-Informed Interactive Perception on a simulated or
real Toyota HSR."""

import argparse
import importlib
import sys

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
    "kiip_drake.commands.reproduce",
)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="kiip", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv or ["demo"])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
