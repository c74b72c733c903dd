"""``python -m benchmarks.pile --backend ray``: a seed's episode run as a Ray task on a local Ray
instance (started by the benchmark, as ``kiip collect --backend ray`` starts one) gives the
local run's report and JSON, times aside; a ``--ray-address`` without ``--backend ray``, or one
where nothing answers, is refused before any work."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import benchmarks.pile as bench

ROOT = Path(__file__).resolve().parent.parent

# One structure of the evaluation's five on the table, a 3-pose scan, and the classifier that
# knows no class (no training): one episode of ~40 s.
SMALL = """
description: one rebuilt LEGO structure, a short scan
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
  - name: lego/ell@rebuilt
  - name: lego/cross@rebuilt
  - name: lego/bridge@rebuilt
protocol: {roll_count: 3, pitch_poses_deg: [[0.0, 40.0]]}
station: {fidelity: dynamic}
pile: {num_objects: 1}
"""


def mask_columns(lines, header_start: str, columns) -> None:
    """Blanks, in the rows under the header line that starts with ``header_start`` (up to an
    empty line), the right-aligned columns ``columns`` ((label, width): a column ends where its
    label ends)."""
    h = next(i for i, ln in enumerate(lines) if ln.startswith(header_start))
    spans = [(lines[h].index(label) + len(label) - width, lines[h].index(label) + len(label))
             for label, width in columns]
    for i in range(h + 1, len(lines)):
        if not lines[i].strip():
            break
        for a, b in spans:
            lines[i] = lines[i][:a] + "#" * (b - a) + lines[i][b:]


def without_times(report: str) -> list[str]:
    """The report's lines without what a second run of the same seed changes: the header line
    (date, load, backend), the wall-time profile, the wall and cpu seconds, and the wall /
    robot time ratio."""
    lines = report.splitlines()[1:]
    start = next(i for i, ln in enumerate(lines) if ln.startswith("where the wall time went"))
    end = next(i for i, ln in enumerate(lines) if ln.startswith("grasp success over all"))
    lines = lines[:start] + lines[end:]
    mask_columns(lines, "object ", [("scan wall s", 12)])      # task/report.py print_table
    mask_columns(lines, "seed  cleared", [("wall s", 6), ("cpu s", 6)])
    times = r"\d+ s wall\b|wall time \d+ s|wall / robot time [\d.]+x|one core: (NOT )?MET"
    return [re.sub(times, "#", ln) for ln in lines]


def json_without_times(path) -> str:
    docs = json.loads(path.read_text())
    for d in docs:
        del d["profile"], d["totals"]["wall_time_s"]
        for o in d["objects"]:
            del o["scan_wall_s"]
    return json.dumps(docs, indent=1)


def test_a_seed_on_a_local_ray_gives_the_local_report_and_json(tmp_path, monkeypatch):
    """The local run is the command itself (a subprocess, at the same time as the Ray run, to
    halve the test's time); the Ray run is in this process, where the Ray path is watched."""
    import ray

    (tmp_path / "small.yaml").write_text(SMALL)
    common = ["--seeds", "3", "--classifier", "unknown", "--scenario",
              str(tmp_path / "small.yaml")]
    out = {b: ["--out", str(tmp_path / f"{b}.txt"), "--json", str(tmp_path / f"{b}.json")]
           for b in ("local", "ray")}
    calls = []
    real_map = bench.ray_map

    def spy(fn, args, on_done):
        calls.append([a[0] for a in args])
        assert ray.is_initialized()
        return real_map(fn, args, on_done)

    monkeypatch.setattr(bench, "ray_map", spy)
    with open(tmp_path / "local.err", "w") as err:
        local = subprocess.Popen([sys.executable, "-m", "benchmarks.pile", *common,
                                  *out["local"]], cwd=ROOT, stdout=err, stderr=err)
        try:
            code = bench.main(common + ["--backend", "ray"] + out["ray"])
        finally:
            local.wait(timeout=600)
    assert local.returncode == code, (tmp_path / "local.err").read_text()
    assert calls == [[3]]                        # the Ray run's one task: seed 3
    assert not ray.is_initialized()              # the Ray the benchmark started is shut down
    text = {b: (tmp_path / f"{b}.txt").read_text() for b in ("local", "ray")}
    assert "on a local Ray" in text["ray"].splitlines()[0]
    assert "on a local Ray" not in text["local"].splitlines()[0]
    assert without_times(text["ray"]) == without_times(text["local"])
    assert re.search(r"^ +3 +\d/1 ", text["local"], re.M), text["local"]    # seed 3's row
    assert json_without_times(tmp_path / "ray.json") == json_without_times(
        tmp_path / "local.json")
    assert [d["seed"] for d in json.loads((tmp_path / "local.json").read_text())] == [3]


@pytest.mark.parametrize("args, message", [
    (["--ray-address", "127.0.0.1:6379"], "--ray-address '127.0.0.1:6379': needs --backend ray"),
    (["--backend", "ray", "--ray-address", "127.0.0.1:1"],
     "--ray-address '127.0.0.1:1': no Ray cluster answers there"),
    (["--backend", "ray", "--ray-address", "head-node"],
     "--ray-address 'head-node': expected HOST:PORT"),
], ids=["without-backend-ray", "nothing-answers", "not-host-port"])
def test_a_bad_ray_address_is_refused_before_any_work(args, message, monkeypatch, capsys):
    def work(*_a, **_k):
        raise AssertionError("work began before the --ray-address check")

    # The learned classifier (the default) would read the pile-scan bank and train first.
    for name in ("_pile_scans", "run_seed", "ray_session", "ray_map"):
        monkeypatch.setattr(bench, name, work)
    with pytest.raises(SystemExit) as e:
        bench.main(["--seeds", "0", "--out", "-"] + args)
    assert e.value.code == 2
    assert message in capsys.readouterr().err
