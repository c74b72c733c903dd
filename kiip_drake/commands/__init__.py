"""``kiip`` subcommands. Each module defines ``register(subparsers)``; ``kiip_drake.cli`` lists
the modules, so adding a command touches only its own module and one line of that list.

What a new command gets for free:
- argument checks before any work, by giving its options the shared ``type=`` validators of
  ``kiip_drake.validate`` (``output_file_arg(".npz")``, ``output_dir_arg()``,
  ``positive_int_arg``, ``seed_arg``, ...): a bad value is a one-line usage error naming it
  (exit code 2);
- SIGINT / SIGTERM as a clean stop: ``cli.main`` runs the command inside
  ``interrupts.interrupts_as_exceptions()``, so its ``finally`` / ``with`` blocks run, and
  prints one line with exit code 130 / 143. Intermediate files go in
  ``interrupts.temporary_directory()``; final files are written with ``kiip_drake.atomic``
  (or ``scanfile.save_scan``)."""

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
