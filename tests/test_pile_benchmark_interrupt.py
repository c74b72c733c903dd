"""``python -m benchmarks.pile --jobs 2`` stopped by SIGTERM or Ctrl-C: the episodes running in
its worker processes stop with it (before, they ran on to their end as orphans, minutes of two
cores), it says so and exits 128 + the signal, and the seeds that had finished keep their
reports in ``--json`` (written as each one ends)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_pile_benchmark_ray import SMALL

ROOT = Path(__file__).resolve().parent.parent


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue            # gone meanwhile
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_benchmark_stops_its_episodes_and_says_so(tmp_path, sig):
    (tmp_path / "small.yaml").write_text(SMALL)
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.pile", "--seeds", "3", "4", "--jobs", "2",
             "--classifier", "unknown", "--scenario", str(tmp_path / "small.yaml"),
             "--out", "-", "--json", str(tmp_path / "run.json")],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and not all(
                f"seed {s}: start" in err_path.read_text() for s in (3, 4)):
            time.sleep(0.1)
        assert proc.poll() is None, err_path.read_text()
        assert all(f"seed {s}: start" in err_path.read_text() for s in (3, 4)), \
            err_path.read_text()
        # Both episodes are running, one per worker: nothing has finished.
        workers = [p for p in children(proc.pid) if alive(p)]
        assert len(workers) >= 2, workers
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)    # a terminal's Ctrl-C reaches the whole process group
        else:
            proc.send_signal(sig)       # kill PID: the benchmark's process only
        proc.wait(timeout=60)
    finally:
        proc.kill()
    text = err_path.read_text()
    assert proc.returncode == 128 + sig, text
    assert text.strip().splitlines()[-1] == (
        f"[pile] interrupted by {signal.Signals(sig).name}: stopped; the finished seeds' "
        f"reports are in {tmp_path / 'run.json'}"), text
    assert "Traceback" not in text, text
    deadline = time.time() + 10
    while time.time() < deadline and any(alive(p) for p in workers):
        time.sleep(0.1)
    assert not any(alive(p) for p in workers), [p for p in workers if alive(p)]
    assert not (tmp_path / "run.json").exists()     # no seed had finished
