"""Headless Chromium looks at the live Meshcat page during a scan and at the exported HTML
replay; the pixels must show the robot and the voxel grid.

Each check compares a screenshot of the scene with screenshots of the *same* page in which the
robot, the grid, or both (background only) are hidden: the pixels that change when the robot is
hidden are the robot's (grey and white), those that change when the grid is hidden are the
grid's (viridis colours), and both must differ from the background-only render.
"""

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from kiip_drake.objects import parse_object_spec
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scan import build_sim_scan
from kiip_drake.viz.browser import (BrowserError, changed_pixels, find_chromium, load_rgb,
                                    saturation, settled_screenshot)
from kiip_drake.viz.scan_meshcat import KiipMeshcat, ROOT, start_meshcat

if find_chromium() is None:
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Chromium for the browser tests: apt-get install chromium")
    pytest.skip("no Chromium (apt-get install chromium)", allow_module_level=True)

SIZE = (960, 640)
ROBOT = "/drake/robot"
GRIDS = (f"{ROOT}/inspect/grid/voxels", f"{ROOT}/gripper/grid")


def _set_visible(meshcat, paths, visible):
    for path in paths:
        meshcat.SetProperty(path, "visible", visible)


def check_robot_and_grid(full, no_robot, no_grid, background):
    """Asserts on the pixels (see the module docstring); returns the masks for reporting."""
    a, bg = load_rgb(full), load_rgb(background)
    robot = changed_pixels(a, load_rgb(no_robot))
    grid = changed_pixels(a, load_rgb(no_grid))
    scene = changed_pixels(a, bg)
    n = a.shape[0] * a.shape[1]
    assert robot.sum() > 0.03 * n, f"robot covers only {robot.sum()} px"
    assert grid.sum() > 1500, f"grid covers only {grid.sum()} px"
    # The robot is white and grey; the grid is coloured by point count (viridis).
    assert np.median(saturation(a[robot])) < 0.25
    assert np.median(saturation(a[grid])) > 0.35
    # Where the robot and the grid are, the background-only render shows something else, and
    # that is background: grey, unsaturated.
    assert scene[robot].mean() > 0.9 and scene[grid].mean() > 0.9
    assert np.median(saturation(bg[robot | grid])) < 0.15
    # Robot and grid are different places in the picture.
    assert (robot & grid).sum() < 0.2 * grid.sum()
    return robot, grid


def _four_shots(take, meshcat, tmp_path, tag):
    shots = {}
    shots["full"] = take(tmp_path / f"{tag}_full.png")
    _set_visible(meshcat, [ROBOT], False)
    shots["no_robot"] = take(tmp_path / f"{tag}_no_robot.png")
    _set_visible(meshcat, [ROBOT], True)
    _set_visible(meshcat, GRIDS, False)
    shots["no_grid"] = take(tmp_path / f"{tag}_no_grid.png")
    _set_visible(meshcat, [ROBOT, ROOT], False)
    shots["background"] = take(tmp_path / f"{tag}_background.png")
    _set_visible(meshcat, [ROBOT, ROOT, *GRIDS], True)
    return shots


def test_a_settled_screenshot_waits_for_a_page_that_agrees_with_itself(tmp_path):
    still = tmp_path / "still.html"
    still.write_text("<body style='margin:0;background:rgb(200,40,40)'></body>")
    png = settled_screenshot(still, tmp_path / "still.png", size=(64, 48), virtual_time_ms=100)
    assert png == tmp_path / "still.png" and sorted(p.name for p in tmp_path.iterdir()) == [
        "still.html", "still.png"]                   # the tries are not left behind
    assert (load_rgb(png) == [200, 40, 40]).all()


def test_settling_compares_each_shot_with_the_earlier_ones_and_names_a_page_that_never_settles(
        tmp_path, monkeypatch):
    # The browser stood in for by a fake that draws a given colour per call: a page that
    # differs at every load must give the named error whatever the machine's load (a real
    # page with a random colour once loaded twice alike on CI's loaded cores).
    from PIL import Image

    from kiip_drake.viz import browser

    def fake(colours):
        calls = iter(colours)

        def shoot(target, png, **kwargs):
            Image.new("RGB", (64, 48), next(calls)).save(png)
            return Path(png)
        return shoot

    monkeypatch.setattr(browser, "screenshot", fake([(255, 0, 0), (0, 255, 0), (0, 255, 0)]))
    png = settled_screenshot("page.html", tmp_path / "p.png", max_shots=3)
    assert (load_rgb(png) == [0, 255, 0]).all()     # settled at the third shot
    # A page whose loads alternate between two pictures settles on the first one seen twice.
    monkeypatch.setattr(browser, "screenshot", fake([(255, 0, 0), (0, 255, 0), (255, 0, 0)]))
    png = settled_screenshot("page.html", tmp_path / "p.png", max_shots=3)
    assert (load_rgb(png) == [255, 0, 0]).all()
    monkeypatch.setattr(browser, "screenshot", fake([(255, 0, 0), (0, 255, 0), (0, 0, 255)]))
    with pytest.raises(BrowserError, match=r"flicker.html did not settle: consecutive "
                                           r"screenshots differ in \[3072, 3072\] pixels"):
        settled_screenshot("flicker.html", tmp_path / "flicker.png", max_shots=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png"]   # no tries left behind


@pytest.fixture(scope="module")
def meshcat():
    return start_meshcat()


def test_live_meshcat_page_during_a_scan_shows_the_robot_and_the_grid(meshcat, tmp_path):
    viz = KiipMeshcat(meshcat)
    scan = build_sim_scan(object_model=parse_object_spec("box:0.05,0.03,0.07"), grasp_seed=3,
                          protocol=KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]]),
                          add_systems=viz.add_to_builder)
    n = scan.protocol.num_poses
    simulator = Simulator(scan.systems.diagram)
    while viz.visualizer.views_drawn < 2 and simulator.get_context().get_time() < 20:
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.25)
    assert 2 <= viz.visualizer.views_drawn < n          # mid-scan

    def take(png):
        return settled_screenshot(meshcat.web_url(), png, size=SIZE, virtual_time_ms=3000)
    shots = _four_shots(take, meshcat, tmp_path, "live")
    check_robot_and_grid(**shots)

    # The scan goes on to the end with the page served.
    while viz.visualizer.views_drawn < n and simulator.get_context().get_time() < 30:
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.5)
    assert viz.visualizer.views_drawn == n


def test_exported_html_replays_the_scan_without_a_server(tmp_path):
    meshcat = start_meshcat()
    viz = KiipMeshcat(meshcat)
    scan = build_sim_scan(object_model=parse_object_spec("cylinder:0.03,0.08"), grasp_seed=0,
                          protocol=KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]]),
                          add_systems=viz.add_to_builder)
    viz.start_recording()
    Simulator(scan.systems.diagram).AdvanceTo(9.0)
    viz.stop_recording()
    assert viz.visualizer.views_drawn == scan.protocol.num_poses
    html = viz.save_html(tmp_path / "replay.html")
    replay_s = viz.visualizer.last_time
    # The same page with the robot / grid / both hidden (the parents' visibility is not
    # animated, so the replay keeps them hidden).
    variants = {"full": html.read_text()}
    for key, hidden in (("no_robot", [ROBOT]), ("no_grid", list(GRIDS)),
                        ("background", [ROBOT, ROOT])):
        _set_visible(meshcat, hidden, False)
        variants[key] = viz.static_html()
        _set_visible(meshcat, hidden, True)
    del meshcat, viz       # the server is gone: the files must stand alone

    def take(key):
        page = tmp_path / f"html_{key}.html"
        if key != "full":
            page.write_text(variants[key])
        else:
            page = html                     # the exported file itself, unchanged
        return settled_screenshot(page, tmp_path / f"html_{key}.png", size=SIZE,
                                  virtual_time_ms=int(1000 * replay_s) + 3000)

    with ThreadPoolExecutor(2) as pool:          # independent pages: two at a time
        shots = dict(zip(variants, pool.map(take, variants)))
    check_robot_and_grid(**shots)
