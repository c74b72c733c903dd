"""The pick-observe-classify episode on small piles with a short scan protocol: an object with no
grasp is pushed, a forced grasp miss is detected and retried, an object dropped during the scan
is detected, an unsure object is re-grasped, and the JSON
report agrees with the simulator's ground truth (disturbances: test_pile_episode_disturbances.py;
``kiip run --json`` against the truth: test_visual_episode.py, on the run its replay comes
from). (The 10-seed, 5-object check is ``python -m benchmarks.pile``.)"""

import json

import numpy as np
import pytest

from kiip_drake.task.episode import FaultInjection, run_episode
from kiip_drake.task.report import truth_disagreements
from tests.helpers import PerScan
from tests.test_pile_physics import SHORT, lego_scenario


def by_label(occupancy):
    return "lego/tower", 0.9, False


def check_against_truth(result):
    """The report's per-object outcomes agree with where the simulator has the objects."""
    doc = json.loads(json.dumps(result.to_json()))        # the JSON round trip
    assert truth_disagreements(doc) == []
    assert doc["totals"]["attempts"] == len(doc["attempts"])
    return doc


def test_a_push_a_forced_miss_and_a_drop_during_the_scan_are_each_handled():
    """One object, three disturbances in a row. The first look's grasp choice finds every
    candidate in collision, as in a nest (FaultInjection.no_grasp_looks): the robot pushes
    the object with its closed fingers instead of giving up (truth: it moved about the push's
    5 cm and stayed on the table), and looks again. The first attempt where it went closes on
    nothing (a forced miss) and is retried; the object slips out during the scan (an injected
    drop) and is picked again."""
    sc = lego_scenario(1)
    faults = FaultInjection(miss_attempts=(1,), drop_scans={1: 2}, no_grasp_looks=(1,))
    result = run_episode(sc, seed=3, classify=by_label, protocol=SHORT, faults=faults,
                         log=None)
    doc = check_against_truth(result)
    (push,) = doc["pushes"]
    assert push["object"] == 0 and push["attempts_before"] == 0
    assert 0.03 <= push["moved_m"] <= 0.08, push
    assert push["why"].startswith("no collision-free grasp")
    assert any("push 1: push the object" in e for e in result.events)
    assert doc["objects"][0]["pushes"] == 1 and doc["totals"]["pushes"] == 1
    assert doc["objects"][0]["final_location"].startswith("bin:") or \
        doc["objects"][0]["final_location"] == "table"            # never off the table
    a = result.attempts
    # The attempts were made where the push left it, not where it was.
    xy = np.array(a[1].grasp.split("[")[1].split("]")[0].split(", ")[:2], float)
    assert np.linalg.norm(xy - push["object_xy"]) > 0.02
    assert not a[0].success and a[0].reason.startswith("missed"), a[0]
    assert a[0].held_truth == -1                       # truth: the fingers closed on nothing
    assert a[1].success and a[1].held_truth == 0       # retried with the next grasp: lifted
    assert any("dropped during the scan" in e for e in result.events)
    assert any("injected drop" in e for e in result.events)
    # After the drop the object is picked again (or given up on where it fell): in no case
    # is it reported placed without being in its bin.
    assert doc["objects"][0]["scans"] >= 1
    # The grids the robot classified, with the truth of what each attempt held: the dropped
    # scan was never classified; every classified one is of obj0, as judged.
    classified = [e for e in result.events if "classified as" in e]
    assert len(result.scans) == len(classified) >= 1
    for sc in result.scans:
        assert sc["object"] == 0 and sc["true_label"] == sc_label(sc, result)
        assert sc["predicted"] == "lego/tower" and sc["confidence"] == 0.9
        assert sc["occupancy"].shape == (SHORT.grid_size,) * 3 and sc["occupancy"].any()
        assert a[sc["attempt"] - 1].success and a[sc["attempt"] - 1].held_truth == 0


def test_an_unsure_object_is_set_down_and_picked_up_again_another_way():
    """The first scan's answer is unsure (0.55 < PileConfig.regrasp_below_confidence): the
    robot sets the object down on a free spot of the table, picks it up again closing along
    another axis, scans it again and sorts it on the two scans' fused answer. The truth: both
    attempts held the one object, it lay on the table in between, and it ends in its bin."""
    # (Per scan, not per call: the planner classifies the grid after each view.)
    unsure_first = PerScan(lambda scan, occupancy: ("lego/tower", 0.55 if scan == 0 else 0.95,
                                                    False))

    result = run_episode(lego_scenario(1), seed=3, classify=unsure_first, protocol=SHORT,
                         log=None)
    doc = check_against_truth(result)
    a = result.attempts
    assert len(a) == 2 and all(x.success and x.held_truth == 0 for x in a), a
    assert a[0].purpose == ""
    assert a[1].purpose == "re-grasp of attempt 1 (unsure: lego/tower at confidence 0.55 < 0.80)"
    down = [e for e in result.events if "setting the object down at" in e]
    assert len(down) == 1, result.events
    grips = [e for e in result.events if ": grasp pad centre" in e]
    axes = [float(e.split("closing axis ")[1].split(" deg")[0]) for e in grips]
    d = abs(axes[0] - axes[1]) % 180
    assert min(d, 180 - d) >= 30, grips                          # held another way
    assert any("re-grasp of attempt 1: this scan 'lego/tower' 0.95, before 'lego/tower' "
               "0.55 -> 'lego/tower' 0.95" in e for e in result.events)
    o = doc["objects"][0]
    assert o["regrasps"] == 1 and o["attempts"] == 2 and o["scans"] == 2
    assert o["outcome"] == "placed" and o["final_location"] == "bin:lego/tower"
    assert doc["totals"]["regrasps"] == 1
    # Both scans were classified; the robot's grids of the same object.
    assert [sc["attempt"] for sc in result.scans] == [1, 2]
    assert all(sc["object"] == 0 for sc in result.scans)


def sc_label(scan, result):
    return result.objects[scan["object"]].true_label


def location_from_truth(pile, xyz):
    """Where an object whose origin is at ``xyz`` (the simulator's final pose) is, from the
    scene's geometry alone: 'bin:<label>', 'table' or 'floor' (independent of the episode's
    own bookkeeping)."""
    x, y, z = xyz
    for b in pile["bins"]:
        (cx, cy), (sx, sy) = b["center_m"], b["inner_size_m"]
        if abs(x - cx) <= sx / 2 and abs(y - cy) <= sy / 2 and z < pile["table_height_m"] + 0.1:
            return f"bin:{b['label']}"
    (tx, ty), (tsx, tsy) = pile["table_center_m"], pile["table_size_m"]
    if abs(x - tx) <= tsx / 2 and abs(y - ty) <= tsy / 2 and z > pile["table_height_m"] - 0.01:
        return "table"
    return "floor" if z < pile["table_height_m"] - 0.05 else "?"


