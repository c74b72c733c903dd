"""PNG figures (kiip_drake.plots) and the ``kiip plot`` command."""

import types

import numpy as np
import pytest

from kiip_drake import plots
from kiip_drake.cli import main
from kiip_drake.scanfile import save_scan
from kiip_drake.viz.browser import find_chromium, load_rgb, saturation


def shell_counts(n=30, radius=9.0, seed=0):
    """Point counts of a spherical shell of voxels (a stand-in for a scan)."""
    ijk = np.indices((n, n, n)).reshape(3, -1).T
    r = np.linalg.norm(ijk + 0.5 - n / 2, axis=1)
    counts = np.zeros(n ** 3, np.int32)
    on = np.abs(r - radius) < 1.0
    counts[on] = np.random.default_rng(seed).integers(1, 40, on.sum())
    return counts.reshape(n, n, n)


def assert_png(path, width, height):
    assert path.is_file()
    rgb = load_rgb(path)
    assert rgb.shape == (height, width, 3)
    assert rgb.std() > 10          # not a blank page
    return rgb


def test_plot_grid_of_counts_and_of_occupancy(tmp_path):
    counts = shell_counts()
    out = plots.plot_grid(counts, tmp_path / "a" / "counts.png", title="shell",
                          voxel_size_m=0.1 / 30, grid_origin_G=[-0.05, -0.05, 0.0], min_points=4)
    rgb = assert_png(out, 1320, 836)
    # Coloured (viridis) voxels are drawn, not just axes.
    assert (saturation(rgb) > 0.5).sum() > 5000
    occ = plots.plot_grid((shell_counts(12, 4.0) >= 4).astype(np.uint8),
                          tmp_path / "occupancy.png")
    assert_png(occ, 1320, 836)
    empty = plots.plot_grid(np.zeros((8, 8, 8)), tmp_path / "empty.png")
    assert empty.is_file()


@pytest.mark.parametrize("bad", [np.zeros((3, 4, 5)), np.zeros((4, 4)), -np.ones((4, 4, 4)),
                                 np.full((4, 4, 4), np.nan)])
def test_plot_grid_rejects_bad_grids(tmp_path, bad):
    with pytest.raises(ValueError, match="grid"):
        plots.plot_grid(bad, tmp_path / "x.png")


def test_plot_grid_projections_puts_two_crops_on_common_gripper_axes(tmp_path):
    # A 3-voxel-long bar at the far end of the paper's crop and the same bar 3 cm further
    # out in the pile's: both drawn, blue, on one z_G axis; no rows is an error.
    a = np.zeros((30, 30, 30), np.uint8)
    a[14:16, 14:16, 27:30] = 1
    rows = [("obj", [("paper", a, [-0.05, -0.05, 0.0], 0.1 / 30),
                     ("pile", a, [-0.05, -0.05, 0.03], 0.1 / 30)])]
    rgb = assert_png(plots.plot_grid_projections(rows, tmp_path / "p.png", title="t"),
                     1364, 275)
    assert (saturation(rgb) > 0.5).sum() > 100
    with pytest.raises(ValueError, match="at least one grid"):
        plots.plot_grid_projections([], tmp_path / "q.png")


def test_plot_confusion(tmp_path):
    m = np.array([[5, 1, 0], [0, 6, 0], [1, 0, 4]])
    assert_png(plots.plot_confusion(m, ["mug", "can", "box"], tmp_path / "c.png"), 577, 445)
    with_unknown = np.hstack([m, [[1], [0], [2]]])
    assert plots.plot_confusion(with_unknown, ["mug", "can", "box"], tmp_path / "u.png",
                                normalize=False).is_file()
    with pytest.raises(ValueError, match="class names"):
        plots.plot_confusion(m, ["mug", "can"], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="counts"):
        plots.plot_confusion(-m, ["mug", "can", "box"], tmp_path / "bad.png")


def test_plot_accuracy_vs_grips_accepts_mappings_and_rows(tmp_path):
    table = {"FG": {1: [0.5, 0.6], 2: [0.7, 0.72], 5: [0.9, 0.85]},
             "OL-E2E": [(1, 0.3), (2, 0.5), (5, 0.8)]}
    assert_png(plots.plot_accuracy_vs_grips(table, tmp_path / "a.png", chance=1 / 3), 704, 462)
    rows = [("FG-OL", 1, 0.4), ("FG-OL", 3, 0.7),
            {"method": "FG", "grips": 1, "accuracy": 0.5}]
    assert plots.plot_accuracy_vs_grips(rows, tmp_path / "rows.png").is_file()
    assert plots._accuracy_rows(rows)["FG-OL"][3.0].tolist() == [0.7]
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        plots.plot_accuracy_vs_grips({"FG": {1: 1.5}}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="empty"):
        plots.plot_accuracy_vs_grips({}, tmp_path / "bad.png")


def test_plot_training_curve(tmp_path):
    epochs = np.arange(30)
    out = plots.plot_training_curve(np.exp(-epochs / 5) + 0.01, tmp_path / "t.png",
                                    val_losses=np.exp(-epochs / 6) + 0.05,
                                    accuracy=np.linspace(0.3, 0.95, 30),
                                    val_accuracy=np.linspace(0.3, 0.9, 30))
    assert_png(out, 704, 440)
    assert plots.plot_training_curve({"FG": [3, 2, 1], "OL-E2E": [2, 1.5, 1.2]},
                                     tmp_path / "several.png", xlabel="step").is_file()
    with pytest.raises(ValueError, match="finite"):
        plots.plot_training_curve([1.0, np.nan], tmp_path / "bad.png")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        plots.plot_training_curve([1.0, 0.5], tmp_path / "bad.png", accuracy=[0.5, 2.0])


def test_plot_episode(tmp_path):
    def obj(name, label, predicted, unknown, attempts, scan_s, outcome, where):
        return dict(name=name, true_label=label, predicted=predicted, unknown=unknown,
                    attempts=attempts, scan_sim_s=scan_s, outcome=outcome, final_location=where)
    report = dict(objects=[
        obj("obj0", "lego/tower", "lego/tower", False, 1, 8.0, "placed", "bin:lego/tower"),
        obj("obj1", "lego/cross", "lego/ell", True, 2, 16.0, "placed", "bin:discard"),
        obj("obj2", "lego/ell", "", False, 3, 0.0, "given_up", "table")],
        totals=dict(objects=3, cleared=2, placed=2, correct=1, attempts=6,
                    successful_attempts=3))
    rgb = assert_png(plots.plot_episode(report, tmp_path / "episode.png"), 880, 335)
    assert (saturation(rgb) > 0.5).sum() > 3000           # the coloured outcome bars
    with pytest.raises(ValueError, match="objects"):
        plots.plot_episode({"objects": []}, tmp_path / "bad.png")


def fake_scan_file(path):
    counts = shell_counts(radius=8.0)
    result = types.SimpleNamespace(
        occupancy=(counts >= 4).astype(np.uint8), counts=counts, voxel_size_m=0.1 / 30,
        grid_origin_G=np.array([-0.05, -0.05, 0.0]), X_GO=np.eye(4), object="sphere:0.027",
        label="sphere:0.027", wrist_poses=np.zeros((20, 2)), stamps=np.arange(20.0),
        complete=True, faults=[], protocol_digest="test")
    return save_scan(path, result)


def test_kiip_plot_scan_file(tmp_path, capsys):
    scan = fake_scan_file(tmp_path / "scan.npz")
    out = tmp_path / "grid.png"
    assert main(["plot", str(scan), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert_png(out, 1320, 836)
    assert main(["plot", str(tmp_path / "missing.npz"), "--out", str(out)]) == 2
    assert "missing.npz': no such file" in capsys.readouterr().err


@pytest.mark.skipif(find_chromium() is None, reason="no Chromium (apt-get install chromium)")
def test_kiip_plot_html_takes_a_screenshot(tmp_path, capsys):
    page = tmp_path / "page.html"
    page.write_text("<html><body style='margin:0;background:rgb(200,30,30)'></body></html>")
    out = tmp_path / "shot.png"
    assert main(["plot", str(page), "--out", str(out), "--size", "320x200",
                 "--wait-ms", "200"]) == 0
    rgb = load_rgb(out)
    assert rgb.shape == (200, 320, 3)
    np.testing.assert_allclose(rgb[100, 160], [200, 30, 30], atol=3)
    assert main(["plot", str(page), "--out", str(out), "--size", "big"]) == 2


def test_voxel_quads_are_the_exposed_faces_wound_outwards():
    filled = np.zeros((4, 4, 4), bool)
    filled[1, 1, 1] = filled[1, 2, 1] = True          # two voxels sharing a face
    quads, ijk, direction = plots.voxel_quads(filled)
    assert quads.shape == (10, 4, 3) and ijk.shape == (10, 3)
    for quad, d in zip(quads, direction):
        normal = np.cross(quad[1] - quad[0], quad[2] - quad[1])
        outward = np.zeros(3)
        outward[d // 2] = 1 if d % 2 else -1
        assert normal @ outward > 0
    # The shared face (between j=1 and j=2) is not among them.
    assert not any(d in (2, 3) and q[:, 1].min() == q[:, 1].max() == 2
                   for q, d in zip(quads, direction))
