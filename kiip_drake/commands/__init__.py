"""``kiip`` subcommands. Each module defines ``register(subparsers)``; ``kiip_drake.cli`` lists
the modules, so adding a command touches only its own module and one line of that list."""

import sys


def progress_printer(stream=None):
    """A ``progress(done, total)`` callback that draws a one-line bar (on stderr by default,
    looked up at call time so redirections apply)."""
    def show(done, total):
        out = stream or sys.stderr
        bar = "#" * done + "." * (total - done)
        end = "\n" if done >= total else ""
        print(f"\r  views [{bar}] {done}/{total}", end=end, file=out, flush=True)
    return show
