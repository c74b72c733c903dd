"""Files that are whole or absent: written to a temporary file beside the target, flushed to
disk, then renamed over it. A crash or a signal mid-write leaves the previous file (or none),
never half of one, and the temporary is removed."""

import os
import tempfile
from pathlib import Path


def write_atomic(path, write) -> Path:
    """Calls ``write(f)`` on a binary file that becomes ``path`` atomically once it returns
    (creating parent folders); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_bytes_atomic(path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (creating parent folders); returns the path."""
    return write_atomic(path, lambda f: f.write(data))


def write_text_atomic(path, text: str) -> Path:
    """``write_bytes_atomic`` of ``text`` as UTF-8."""
    return write_bytes_atomic(path, text.encode("utf-8"))
