"""Stopping cleanly on SIGINT and SIGTERM, and temporary folders that never outlive a command.

``kiip_drake.cli.main`` runs every command inside ``interrupts_as_exceptions()``: a SIGINT
(Ctrl-C) or SIGTERM becomes an ``Interrupted`` exception raised in the main thread, so every
``finally`` and ``with`` block on the way out runs (temporary files and folders are removed,
stations and worker pools are closed), and ``main`` prints one line
(``kiip scan: interrupted by SIGTERM``) and returns 128 + the signal number (130 for SIGINT,
143 for SIGTERM), as a shell reports a process killed by that signal.

``temporary_directory(prefix=...)`` is a folder for a command's intermediate files that is
removed when the block ends: normally, on an exception, or on an interrupt. (SIGKILL cannot be
caught; nothing can clean up after it, which is why final files are written atomically.)

``Interrupted`` derives from ``KeyboardInterrupt`` so that code which already waits for Ctrl-C
(``kiip scan --meshcat`` holding its page open) keeps working; ``except Exception`` never
swallows it.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import shutil
import signal
import tempfile
import threading
from pathlib import Path

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A SIGINT or SIGTERM, raised where the main thread was when it arrived."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def __str__(self):
        return f"interrupted by {self.signal_name}"


def _raise_interrupted(signum, frame):
    del frame
    raise Interrupted(signum)


@contextlib.contextmanager
def interrupts_as_exceptions():
    """Inside the block, SIGINT and SIGTERM raise ``Interrupted`` in the main thread; the
    previous handlers are restored afterwards. Outside the main thread (where Python cannot set
    handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _raise_interrupted) for sig in HANDLED_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def workers_born_ignoring_sigint():
    """Around starting worker processes (``multiprocessing.Pool(...)``): SIGINT is ignored in
    the parent meanwhile, and an ignored signal stays ignored across fork and exec, so spawned
    workers ignore Ctrl-C from their first instruction (``ignore_interrupts_in_worker`` only
    runs once their interpreter is up)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def ignore_interrupts_in_worker():
    """A process-pool ``initializer``: workers ignore SIGINT (a Ctrl-C reaches the whole process
    group) and leave stopping to the parent, which terminates the pool as its ``with`` block
    unwinds. Without it every worker prints its own KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def spawn_pool(workers: int, *, maxtasksperchild: int | None = None):
    """A ``multiprocessing.Pool`` of ``workers`` spawned processes (spawn, not fork: each
    gets fresh Drake/VTK state) that ignore SIGINT from birth (``workers_born_ignoring_sigint``,
    ``ignore_interrupts_in_worker``). Use it as ``with spawn_pool(n) as pool:``: leaving the
    block terminates the workers, so an ``Interrupted`` in the parent stops them too."""
    with workers_born_ignoring_sigint():
        return mp.get_context("spawn").Pool(workers, maxtasksperchild=maxtasksperchild,
                                            initializer=ignore_interrupts_in_worker)


@contextlib.contextmanager
def temporary_directory(prefix: str = "kiip-", dir=None):
    """A new folder (a Path) that is removed with everything in it when the block ends, also on
    an exception or an ``Interrupted``."""
    path = Path(tempfile.mkdtemp(prefix=prefix, dir=dir))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)
