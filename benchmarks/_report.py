"""Shared by the benchmark commands: print a report and keep it under benchmarks/results/."""

import sys
from pathlib import Path


def write_report(text: str, out: Path) -> None:
    """Prints ``text`` and writes it to ``out`` (``-``: print only)."""
    print(text)
    if str(out) != "-":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}", file=sys.stderr)
