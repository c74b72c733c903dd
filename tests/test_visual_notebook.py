"""The notebooks run top to bottom (nbclient) and show their figures."""

import base64
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def run_notebook(path: Path, cwd: Path, monkeypatch, *, cell_timeout_s: int = 120):
    monkeypatch.setenv("KIIP_NOTEBOOK_OUT", str(cwd / "out"))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=cell_timeout_s, kernel_name="python3",
                   resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def outputs(nb, mime):
    return [o["data"][mime] for cell in nb.cells if cell.cell_type == "code"
            for o in cell.get("outputs", []) if mime in o.get("data", {})]


def test_01_scan_an_object(tmp_path, monkeypatch):
    nb = run_notebook(NOTEBOOKS / "01_scan_an_object.ipynb", tmp_path, monkeypatch)
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "complete: True" in text and "Meshcat (live): http://localhost:" in text
    pngs = outputs(nb, "image/png")
    from kiip_drake.viz.browser import find_chromium
    assert len(pngs) >= (2 if find_chromium() else 1)      # the grid plot (+ the screenshot)
    for data in pngs:
        raw = base64.b64decode(data)
        assert raw.startswith(b"\x89PNG") and len(raw) > 20_000
    html = outputs(nb, "text/html")
    assert any("<iframe srcdoc=" in h and "MeshCat" in h for h in html)
    out = tmp_path / "out"
    for name in ("scan.npz", "grid.png", "scan.html"):
        assert (out / name).is_file(), name



def check_notebook(nb, *, figures: int, min_png_bytes: int = 20_000) -> str:
    """No errors; ``figures`` PNG figures (plus the Meshcat screenshot when Chromium is
    installed), each a real PNG; a Meshcat replay embedded. Returns the printed text."""
    from kiip_drake.viz.browser import find_chromium

    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors, [f"{o.ename}: {o.evalue}" for o in errors]
    pngs = outputs(nb, "image/png")
    assert len(pngs) == figures + (1 if find_chromium() else 0), len(pngs)
    for data in pngs:
        raw = base64.b64decode(data)
        assert raw.startswith(b"\x89PNG") and len(raw) > min_png_bytes, len(raw)
    html = outputs(nb, "text/html")
    assert any("<iframe srcdoc=" in h and "MeshCat" in h for h in html)
    text = "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))
    assert "Meshcat (live): http://localhost:" in text
    return text


def test_02_learn_and_classify(tmp_path, monkeypatch):
    import re

    from kiip_drake.learning.library import ObjectLibrary

    nb = run_notebook(NOTEBOOKS / "02_learn_and_classify.ipynb", tmp_path, monkeypatch,
                      cell_timeout_s=300)
    # Training curve, confusion matrix, the new scan's grid.
    text = check_notebook(nb, figures=3)
    assert "9 training scans, 6 test scans and 1 scan of the held-out object" in text
    assert "learned 'lego/tower' from 3 scans: no classifier yet" in text
    assert "learned 'lego/pyramid' from 3 scans: retrained ol-e2e" in text
    assert re.search(r"accuracy \d+\.\d% \(\d/6 scans\)", text)
    # The held-out object is unknown; the new scan of a known object gets its label.
    assert "held-out household/soda_can: unknown (nearest known category" in text
    truth, predicted = re.search(r"new scan: true label (\S+), predicted (\S+) ",
                                 text).groups()
    assert truth == "lego/tower" and predicted == truth
    out = tmp_path / "out"
    for name in ("training_curve.png", "confusion.png", "new_scan_grid.png", "new_scan.html"):
        assert (out / name).is_file(), name
    with ObjectLibrary(out / "library.sqlite") as library:
        assert sorted(library.categories()) == [("lego/cross", 3), ("lego/pyramid", 3),
                                                ("lego/tower", 3)]
        assert library.latest_model().class_names == ["lego/cross", "lego/pyramid",
                                                      "lego/tower"]


def test_03_clear_a_pile(tmp_path, monkeypatch):
    import json

    from tests.test_visual_episode import html_scene

    nb = run_notebook(NOTEBOOKS / "03_clear_a_pile.ipynb", tmp_path, monkeypatch,
                      cell_timeout_s=600)
    text = check_notebook(nb, figures=1)           # the outcomes plot
    assert "15 scans of 5 structures" in text
    assert "true label" in text and "totals: " in text
    out = tmp_path / "out"
    report = json.loads((out / "episode.json").read_text())
    objects = report["objects"]
    assert len(objects) == 2
    for o in objects:                               # the table shows every object
        assert f"{o['name']:<8}{o['true_label']:<16}" in text
    scans = sum(o["scans"] for o in objects)
    assert scans >= 1 and text.count(" views, ") == scans
    for name in ("outcomes.png", "episode.html"):
        assert (out / name).is_file(), name
    objects_set, tracks = html_scene((out / "episode.html").read_text())
    assert any(p.startswith("/drake/pile/hsrb/base_link/") for p in objects_set)
    assert "/drake/pile/hsrb/arm_lift_link" in tracks
    for k in range(1, scans + 1):
        assert any(p.startswith(f"/kiip/scans/{k:02d}/inspect/grid/voxels/")
                   for p in objects_set), k


def test_04_replay_hardware_data(tmp_path, monkeypatch):
    import numpy as np

    from kiip_drake.scanfile import load_scan

    nb = run_notebook(NOTEBOOKS / "04_replay_hardware_data.ipynb", tmp_path, monkeypatch,
                      cell_timeout_s=300)
    text = check_notebook(nb, figures=1)           # the replayed grid
    assert "live scan over LCM: complete" in text
    assert "on HSR_HEAD_DEPTH" in text and "on HSR_JOINT_STATE" in text
    assert "replay: complete" in text
    assert "replayed grid identical to the live grid: True" in text
    assert "exit code 0" in text
    out = tmp_path / "out"
    for name in ("scan.lcmlog", "replay.npz", "replay_grid.png", "replay.html",
                 "replay_cli.html"):
        assert (out / name).is_file(), name
    replay = load_scan(out / "replay.npz")
    assert replay["complete"] and np.all(np.isnan(replay["X_GO"]))   # no truth on hardware
