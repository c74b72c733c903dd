"""The benchmark commands (``python -m benchmarks.X``) import and parse their options: they are
run by hand, not by the tests, so a broken import or option would otherwise go unnoticed until
someone needs the numbers."""

import importlib
from pathlib import Path

import pytest

MODULES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "benchmarks")
                 .glob("*.py") if not p.stem.startswith("_"))


def test_every_benchmark_is_listed():
    assert {"pile", "demo", "pipeline"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_benchmark_imports_and_shows_its_help(name, capsys):
    mod = importlib.import_module(f"benchmarks.{name}")
    with pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0
    assert "usage" in capsys.readouterr().out
