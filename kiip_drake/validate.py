"""Checks that every command runs on its arguments before it does any work.

The ``*_arg`` functions are argparse ``type=`` callables: argparse calls them while parsing, so
a bad value stops the command with ``kiip CMD: error: argument --out: ...`` (exit code 2)
before anything is simulated, trained or moved. Each message names the value and what was
expected. The plain ``check_*`` functions do the same checks for library code and raise
``InputError`` (a ValueError).

    p.add_argument("--out", type=output_file_arg(".npz"), required=True)
    p.add_argument("--out", type=output_dir_arg(), required=True)
    p.add_argument("--workers", type=positive_int_arg, default=1)
    p.add_argument("--seed", type=seed_arg, default=0)
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path

# numpy's SeedSequence / default_rng take any integer >= 0; keep seeds within 64 bits so that
# they also fit torch.manual_seed and the scan files' metadata.
MAX_SEED = 2**63 - 1


class InputError(ValueError):
    """An argument, path or value that a command cannot use; the message names it."""


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        if p.is_symlink():          # a dangling link: writing through it would fail
            return p
        p = p.parent
    return p


def _check_writable_dir(folder: Path, what: str):
    """Raises InputError unless a file can be created in ``folder`` (tried for real: os.access
    says yes to root where creating fails, e.g. in /proc). The folder's times are put back,
    so that a refused command leaves even the folder's listing as it was."""
    try:
        before = os.stat(folder)
        fd, probe = tempfile.mkstemp(prefix=".kiip-write-check.", dir=folder)
    except OSError as e:
        raise InputError(f"{what}: cannot write in {str(folder)!r} ({e.strerror})") from None
    os.close(fd)
    os.unlink(probe)
    try:
        os.utime(folder, ns=(before.st_atime_ns, before.st_mtime_ns))
    except OSError:
        pass


def check_output_file(value, *, suffixes=(), what="output file", overwrite=True,
                      probe_write=True) -> Path:
    """``value`` as a Path a file can be written to: not empty, not an existing folder, no
    existing file among its parent folders, the name ends with one of ``suffixes`` (if given),
    and (``probe_write``) the nearest existing folder is writable. Missing parent folders are
    fine (they are created when the file is written). Nothing is left behind here."""
    text = str(value)
    if not text.strip():
        raise InputError(f"{what} {text!r}: expected a file name, got an empty path")
    path = Path(text).expanduser()
    shown = repr(text)
    if path.is_dir():
        raise InputError(f"{what} {shown} is an existing folder: expected a file path"
                         + (f" ending in {' or '.join(suffixes)}" if suffixes else ""))
    if text.endswith(os.sep):
        raise InputError(f"{what} {shown} ends with '{os.sep}': expected a file path")
    if suffixes and not path.name.lower().endswith(tuple(s.lower() for s in suffixes)):
        raise InputError(f"{what} {shown}: expected a file name ending in "
                         f"{' or '.join(suffixes)}")
    if path.exists():
        if not path.is_file():
            raise InputError(f"{what} {shown} exists and is not a regular file")
        if not overwrite:
            raise InputError(f"{what} {shown} already exists (refusing to overwrite it)")
    anchor = _nearest_existing(path.parent)
    if not anchor.is_dir():
        raise InputError(f"{what} {shown}: {str(anchor)!r} is not a folder (a file, or a "
                         "dangling link, stands where a parent folder should be)")
    if probe_write:
        _check_writable_dir(anchor, f"{what} {shown}")
    return path


def check_output_dir(value, *, what="output folder") -> Path:
    """``value`` as a Path of a folder to write into (existing or to be created): not empty,
    not an existing file, its nearest existing ancestor a writable folder."""
    text = str(value)
    if not text.strip():
        raise InputError(f"{what} {text!r}: expected a folder path, got an empty path")
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {text!r} is an existing file: expected a folder (new or "
                         "existing)")
    anchor = _nearest_existing(path)
    if not anchor.is_dir():
        raise InputError(f"{what} {text!r}: {str(anchor)!r} is not a folder (a file, or a "
                         "dangling link, stands where a parent folder should be)")
    _check_writable_dir(anchor, f"{what} {text!r}")
    return path


def check_input_file(value, *, what="input file") -> Path:
    text = str(value)
    path = Path(text).expanduser()
    if not text.strip():
        raise InputError(f"{what} {text!r}: expected a file path, got an empty path")
    if path.is_dir():
        raise InputError(f"{what} {text!r} is a folder: expected a file")
    if not path.exists():
        raise InputError(f"{what} {text!r}: no such file")
    return path


def check_input_dir(value, *, what="input folder", must_hold=None, kind="folder") -> Path:
    """``value`` as an existing folder (holding the file ``must_hold``, if given)."""
    text = str(value)
    path = Path(text).expanduser()
    if not text.strip():
        raise InputError(f"{what} {text!r}: expected a {kind}, got an empty path")
    if not path.exists():
        raise InputError(f"{what} {text!r}: no such {kind}")
    if not path.is_dir():
        raise InputError(f"{what} {text!r} is a file: expected a {kind}")
    if must_hold and not (path / must_hold).is_file():
        raise InputError(f"{what} {text!r}: no {must_hold} in it: expected a {kind}")
    return path


def parse_int(text, *, what="value", minimum=None, maximum=None) -> int:
    try:
        n = int(str(text).strip())
    except ValueError:
        raise InputError(f"{what} {text!r}: expected an integer") from None
    if minimum is not None and n < minimum:
        raise InputError(f"{what} {text!r}: expected an integer >= {minimum}")
    if maximum is not None and n > maximum:
        raise InputError(f"{what} {text!r}: expected an integer <= {maximum}")
    return n


def parse_float(text, *, what="value", minimum=None, maximum=None, allow_inf=False,
                open_minimum=False) -> float:
    """A float from ``text``; NaN is always refused, infinity unless ``allow_inf``."""
    try:
        x = float(str(text).strip())
    except ValueError:
        raise InputError(f"{what} {text!r}: expected a number") from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise InputError(f"{what} {text!r}: expected a finite number")
    if minimum is not None and (x < minimum or (open_minimum and x == minimum)):
        raise InputError(f"{what} {text!r}: expected a number {'>' if open_minimum else '>='} "
                         f"{minimum}")
    if maximum is not None and x > maximum:
        raise InputError(f"{what} {text!r}: expected a number <= {maximum}")
    return x


def check_seed(value, *, what="seed") -> int:
    """A seed: an integer in [0, 2**63 - 1] (numpy refuses negative seeds)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{what} = {value!r}: expected an integer in [0, {MAX_SEED}]")
    if not 0 <= value <= MAX_SEED:
        raise InputError(f"{what} = {value}: expected an integer in [0, {MAX_SEED}]")
    return value


# --- argparse type= callables --------------------------------------------------------------

def _argtype(check):
    """Wraps a check so that argparse reports its InputError as a usage error."""
    def parse(text):
        try:
            return check(text)
        except InputError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    parse.__name__ = getattr(check, "__name__", "value")
    return parse


def output_file_arg(*suffixes, overwrite=True):
    """``type=`` for a file to write (see ``check_output_file``)."""
    f = _argtype(lambda t: check_output_file(t, suffixes=suffixes, what="path",
                                             overwrite=overwrite))
    f.__name__ = "output file"
    return f


def output_dir_arg():
    """``type=`` for a folder to write into (see ``check_output_dir``)."""
    f = _argtype(lambda t: check_output_dir(t, what="path"))
    f.__name__ = "output folder"
    return f


def input_file_arg(text):
    """``type=`` for a file that must exist."""
    return _argtype(lambda t: check_input_file(t, what="path"))(text)


def input_dir_arg(text):
    """``type=`` for a folder that must exist."""
    return _argtype(lambda t: check_input_dir(t, what="path"))(text)


def dataset_dir_arg(text):
    """``type=`` for a ``kiip collect`` dataset folder (one that holds its manifest.json)."""
    return _argtype(lambda t: check_input_dir(t, what="path", must_hold="manifest.json",
                                              kind="dataset folder (kiip collect --out)"))(text)


def positive_int_arg(text) -> int:
    """``type=`` for counts such as ``--workers`` and ``--epochs``: an integer >= 1."""
    return _argtype(lambda t: parse_int(t, minimum=1))(text)


def int_range_arg(minimum: int, maximum: int):
    """``type=`` for a count with an upper bound too (a typo of 100000 scans is refused)."""
    f = _argtype(lambda t: parse_int(t, minimum=minimum, maximum=maximum))
    f.__name__ = f"integer in [{minimum}, {maximum}]"
    return f


def nonnegative_int_arg(text) -> int:
    return _argtype(lambda t: parse_int(t, minimum=0))(text)


def seed_arg(text) -> int:
    """``type=`` for ``--seed``, ``--grasp-seed``, ``--noise-seed``: an integer in
    [0, 2**63 - 1]."""
    return _argtype(lambda t: parse_int(t, minimum=0, maximum=MAX_SEED))(text)


def finite_float_arg(text) -> float:
    """``type=`` for an angle or offset: any finite number."""
    return _argtype(lambda t: parse_float(t))(text)


def positive_float_arg(text) -> float:
    return _argtype(lambda t: parse_float(t, minimum=0.0, open_minimum=True))(text)


def nonnegative_float_arg(text) -> float:
    """``type=`` for durations and rates that may be 0 (e.g. ``--realtime-rate 0``)."""
    return _argtype(lambda t: parse_float(t, minimum=0.0))(text)


def size_arg(text) -> tuple[int, int]:
    """``type=`` for an image size ``WxH`` in pixels (each in [1, 16384]); returns (W, H)."""
    def parse(t):
        parts = str(t).lower().split("x")
        if len(parts) != 2:
            raise InputError(f"value {t!r}: expected WxH in pixels, e.g. 1280x800")
        return tuple(parse_int(x, what=f"value {t!r}: size", minimum=1, maximum=16384)
                     for x in parts)
    return _argtype(parse)(text)


def port_arg(text) -> int:
    """``type=`` for a TCP port: an integer in [1, 65535]."""
    return _argtype(lambda t: parse_int(t, minimum=1, maximum=65535))(text)


positive_int_arg.__name__ = "integer >= 1"
nonnegative_int_arg.__name__ = "integer >= 0"
seed_arg.__name__ = "seed"
positive_float_arg.__name__ = "number > 0"
finite_float_arg.__name__ = "number"
size_arg.__name__ = "WxH"
nonnegative_float_arg.__name__ = "number >= 0"
input_file_arg.__name__ = "input file"
input_dir_arg.__name__ = "input folder"
dataset_dir_arg.__name__ = "dataset folder"
