"""``kiip run --meshcat --html --json`` on a one-object pile: the JSON report agrees with the
simulator's ground truth, the episode's HTML replay (one Diagram,
one clock) holds the robot, the pile and the scan's KIIP grid, the scan's content is shown from
the scan's start and its camera and hand content hidden at its end, the grid's views appear
within the scan, and headless Chromium sees the robot and the grid on the live page.

The pixel check is test_visual_browser's: screenshots of the same page with the robot, the grid,
or both hidden."""

import base64
import re
import msgpack
import pytest

from kiip_drake.cli import main
from kiip_drake.viz import episode_meshcat
from kiip_drake.viz.browser import find_chromium, settled_screenshot

SCENARIO = """\
description: one rebuilt LEGO structure on the table (tests/test_visual_episode.py)
seed: 3
objects:
  - name: lego/tower@rebuilt
  - name: lego/pyramid@rebuilt
protocol: {roll_count: 3, pitch_poses_deg: [[0.0, 40.0]]}
station:
  fidelity: dynamic
pile:
  num_objects: 1
"""
SIZE = (960, 640)


def html_commands(html: str):
    """The Meshcat commands (msgpack) embedded in a Meshcat.StaticHtml page."""
    for m in re.finditer(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)',
                         html):
        yield msgpack.unpackb(base64.b64decode(m.group(1)), raw=False, strict_map_key=False)


def html_scene(html: str):
    """(paths of the objects set, {animated path: [(time, property or 'transform')]})."""
    objects, tracks = set(), {}
    for c in html_commands(html):
        if c.get("type") == "set_object":
            objects.add(c["path"])
        elif c.get("type") == "set_animation":
            for a in c["animations"]:
                for clip_track in a["clip"]["tracks"]:
                    tracks.setdefault(a["path"], []).append(
                        (clip_track["name"], list(clip_track["keys"])))
    return objects, tracks


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("episode")
    scenario = tmp / "one_object.yaml"
    scenario.write_text(SCENARIO)
    html = tmp / "episode.html"
    sessions = []
    make_session = episode_meshcat.episode_session_from_args

    def keep(args, out=None):             # the test keeps the session (and its Meshcat)
        sessions.append(make_session(args, out))
        return sessions[-1]

    mp = pytest.MonkeyPatch()
    mp.setattr(episode_meshcat, "episode_session_from_args", keep)
    try:
        code = main(["run", str(scenario), "--meshcat", "--html", str(html), "--json",
                     str(tmp / "episode.json"), "--save-scans", str(tmp / "bank"),
                     "--realtime-rate", "0", "--keep-open", "0", "--quiet"])
    finally:
        mp.undo()
    assert code == 0
    return tmp, html, sessions[0].viz


def test_kiip_run_writes_an_html_replay_of_the_robot_the_pile_and_the_kiip_grid(
        episode, capfd):
    tmp, html, viz = episode
    assert viz.url.startswith("http://localhost:")
    assert len(viz.scans) >= 1 and viz.scans[0].views == 4
    page = html.read_text()
    assert "MeshCat" in page
    objects, tracks = html_scene(page)
    for link in ("base_link", "arm_lift_link", "hand_palm_link", "head_tilt_link"):
        # The robot of the task Diagram, and its motion.
        assert any(p.startswith(f"/drake/pile/hsrb/{link}/") for p in objects), link
        assert f"/drake/pile/hsrb/{link}" in tracks
    assert not any(p.startswith("/drake/scan") for p in objects)     # no second Diagram
    assert any(p.startswith("/drake/pile/table") for p in objects)
    assert any(p.startswith("/drake/pile/obj0/") for p in objects)
    grids = [p for p in objects if p.startswith("/kiip/scans/01/inspect/grid/voxels/")]
    assert len(grids) == 4                          # the grid after each of the 4 views
    assert "/kiip/scans/01/inspect/label/answer" in objects
    # The scan's camera content is shown from the scan's start and hidden at its end, on the
    # episode's one clock.
    fps = 1.0 / viz.config.scan.publish_period_s
    scan = viz.scans[0]
    (name, keys), = [t for t in tracks["/kiip/scans/01/camera"] if t[0].endswith("visible")]
    frames = [(k["time"], k["value"]) for k in keys]
    shown = [t for t, v in frames if v is True]
    hidden = [t for t, v in frames if v is False]
    assert shown and abs(shown[0] - scan.start_s * fps) <= 1
    assert hidden and abs(hidden[-1] - scan.end_s * fps) <= 1
    assert scan.start_s > 5.0                       # after the pile, the look and the pick
    # The grid's views appear within the scan.
    voxel_frames = [k["time"] for p, ts in tracks.items()
                    if p.startswith("/kiip/scans/01/inspect/grid/voxels/")
                    for n, ks in ts for k in ks if k["value"] is True]
    assert voxel_frames and all(scan.start_s * fps <= f <= scan.end_s * fps + 1
                                for f in voxel_frames)


@pytest.mark.skipif(find_chromium() is None and not __import__("os").environ.get("CI"),
                    reason="no Chromium (apt-get install chromium)")
def test_the_live_page_after_the_episode_shows_the_robot_and_the_last_grid(episode):
    """The live page (what ``--meshcat`` serves) at the end: the robot back at its look pose,
    the pile cleared, the last scan's grid beside it. (A replay mid-scan moves
    between screenshots; its content is checked above.)"""
    from tests.test_visual_browser import check_robot_and_grid

    tmp, html, viz = episode
    meshcat = viz.meshcat
    meshcat.DeleteRecording()          # a page opened now shows the scene, not the replay
    meshcat.PublishRecording()
    grid = [f"{viz.scans[-1].root}/inspect/grid/voxels"]
    robot = ["/drake/pile/hsrb"]
    shots = {}

    # The answer's billboard is hidden in every shot (it is not what is checked here): its
    # texture arrives in some page loads within the screenshot's virtual time and not in
    # others (CI: consecutive loads differed by exactly its 12628 pixels), and a picture with
    # it against one without would count it as the grid. Each shot is also taken until the
    # page has settled (a load can miss the whole scene).
    answer = [f"{viz.scans[-1].root}/inspect/label"]

    def take(key, hidden):
        for path in hidden + answer:
            meshcat.SetProperty(path, "visible", False)
        shots[key] = settled_screenshot(viz.url, tmp / f"live_{key}.png", size=SIZE,
                                        virtual_time_ms=3000, max_shots=5)
        for path in hidden + answer:
            meshcat.SetProperty(path, "visible", True)

    # Once more if the pixels do not add up: CI at 86ff83a (no viewer change since a green
    # run of the same test) got a settled "background" shot that still showed most of the
    # robot (63% of its pixels unchanged), a page load that missed the hiding. A scene that is
    # really wrong fails both rounds.
    for round_ in range(2):
        for key, hidden in (("full", []), ("no_robot", robot), ("no_grid", grid),
                            ("background", ["/drake", "/kiip"])):
            take(key, hidden)
        try:
            check_robot_and_grid(**shots)
            break
        except AssertionError:
            if round_:
                raise


def test_kiip_run_json_outcomes_match_the_ground_truth(episode):
    """The same ``kiip run SCENARIO --json --save-scans`` (no classifier: every object to the
    discard bin): the pile is cleared, every grasp lifted what the robot says it did, every
    object's reported outcome and bin agree with its final pose in the simulator (from the
    scene's geometry alone), and the classified grids are saved, labelled with what the hand
    held; a second run of the same seed into the bank is refused before it starts."""
    import dataclasses as dc
    import json

    from kiip_drake.learning.pile_bank import load_pile_scans
    from kiip_drake.scenario import load_scenario
    from tests.test_pile_episode import location_from_truth

    tmp, _, _ = episode
    scenario = tmp / "one_object.yaml"
    out = json.loads((tmp / "episode.json").read_text())
    saved = load_pile_scans(tmp / "bank")
    assert 1 <= len(saved) <= sum(o["scans"] for o in out["objects"])
    assert {d["true_label"] for d in saved} <= {o["true_label"] for o in out["objects"]}
    assert main(["run", str(scenario), "--quiet", "--save-scans", str(tmp / "bank")]) == 2
    pile = dc.asdict(load_scenario(scenario).pile)      # what kiip run read
    assert len(out["objects"]) == 1
    for o in out["objects"]:
        truth = location_from_truth(pile, o["final_xyz_m"])
        assert o["final_location"] == truth, o
        assert o["outcome"] in ("placed", "unscanned"), o         # cleared...
        assert truth == f"bin:{o['bin']}" == "bin:discard", o     # ...into the bin it says
        assert o["attempts"] >= 1 and o["scans"] >= 1, o
    assert out["totals"]["cleared"] == 1
    for a in out["attempts"]:
        assert a["success"] == (a["held_truth"] >= 0), a
    assert out["totals"]["grasp_success_rate"] >= 0.5
    assert any("placement checked" in e for e in out["events"])   # verified by looking


def test_kiip_run_and_demo_reject_a_bad_realtime_rate_before_running(tmp_path, capsys):
    scenario = tmp_path / "one_object.yaml"
    scenario.write_text(SCENARIO)
    assert main(["run", str(scenario), "--html", str(tmp_path / "x.html"),
                 "--realtime-rate", "-1"]) == 2
    assert "argument --realtime-rate: value '-1': expected a number >= 0" in \
        capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()
    # kiip demo takes the same options, checked before it learns anything.
    assert main(["demo", "--meshcat", "--realtime-rate", "-1"]) == 2
    assert "kiip demo: error: argument --realtime-rate: value '-1': expected a number >= 0" in \
        capsys.readouterr().err
