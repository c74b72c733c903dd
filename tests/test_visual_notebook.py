"""The notebooks run top to bottom (nbclient) and show their figures."""

import base64
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def run_notebook(path: Path, cwd: Path, monkeypatch):
    monkeypatch.setenv("KIIP_NOTEBOOK_OUT", str(cwd / "out"))
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=120, kernel_name="python3",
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

