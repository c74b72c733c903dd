"""Pile episodes with world disturbances (split from test_pile_episode.py so that the two files
run in parallel under pytest-xdist): an object knocked off the table is found on the floor, one
carried along with a pick is accounted for, an object pushed out of reach from home is picked
from another side of the table (a push by the robot itself: test_pile_episode.py), one nearer
the robot than the look from home sees is found from the bins view, and a grip
that slips while lifting is gripped again, and set down when it slips again."""

from kiip_drake.task.episode import FaultInjection, run_episode
from tests.test_pile_episode import by_label, check_against_truth
from tests.test_pile_physics import SHORT, lego_scenario


def test_knocked_off_and_carried_along_objects_are_found_and_the_rest_is_cleared():
    """Three objects: one is knocked onto the floor before the first look, one comes along
    with the first pick into its bin (injected), the picked one is placed: the robot finds
    the first on the floor and misses the second on the table after the placement."""
    sc = lego_scenario(3)
    result = run_episode(sc, seed=4, classify=by_label, protocol=SHORT,
                         faults=FaultInjection(knock_off={1: 1}, carry_along=(1,)), log=None)
    doc = check_against_truth(result)
    objs = {o["name"]: o for o in doc["objects"]}
    assert objs["obj1"]["outcome"] == "knocked_off"
    assert any("knocked off the table" in e for e in result.events)
    by_outcome = {}
    for o in doc["objects"]:
        by_outcome.setdefault(o["outcome"], []).append(o)
    assert len(by_outcome.get("placed", [])) == 1, doc["objects"]
    assert len(by_outcome.get("carried", [])) == 1, result.events
    for o in by_outcome["placed"] + by_outcome["carried"]:
        assert o["final_location"] == "bin:lego/tower", o
    assert by_outcome["carried"][0]["scans"] == 0            # it went along unscanned
    assert any("carried along, into bin 'lego/tower'" in e for e in result.events)
    assert len(result.attempts) == 1                          # nothing left to pick
    t = result.totals()
    assert t["grasp_success_rate"] >= 0.5
    assert result.stability["min_bottom_above_floor_m"] > -0.002   # nothing through the floor
    assert result.stability["min_bottom_above_table_m"] > -0.002   # nor through the table
    assert result.stability["max_object_speed_m_s"] < 3.0          # no explosion (a fall is < 3)


def test_an_object_out_of_reach_from_home_is_picked_from_another_side():
    """An object pushed to the table's far right corner (0.57 m in front of home, where the
    arm cannot come down on it): the base drives round the table to its right side, the
    robot picks it from there, drives back with it (to the scan's place beside home), scans
    it and bins it."""
    sc = lego_scenario(1)
    result = run_episode(sc, seed=3, classify=by_label, protocol=SHORT,
                         faults=FaultInjection(move_to={1: (0, (0.57, -0.15))}), log=None)
    doc = check_against_truth(result)
    assert any("the table's right side" in e for e in result.events), result.events
    assert any("base back at the scan's place ([0.0, 0.06] m from home) with the object" in e
               for e in result.events)
    (o,) = doc["objects"]
    assert o["outcome"] == "placed" and o["final_location"] == "bin:lego/tower", o
    assert o["attempts"] == 1 and o["scans"] == 1
    assert not any("carried along" in e for e in result.events)     # no false alarm


def test_an_object_nearer_the_robot_than_the_home_look_sees_is_found_and_binned():
    """An object pushed to 2.5 cm from the table's near edge, where from home it lies nearer
    than the depth camera's 0.5 m (pile seed 201 at 05d222d left an ell there): the look from
    home sees nothing, the look at the whole table from the bins view finds it, and the
    robot picks it, scans it and bins it; then both looks see nothing, and the episode
    ends."""
    sc = lego_scenario(1)
    result = run_episode(sc, seed=3, classify=by_label, protocol=SHORT,
                         faults=FaultInjection(move_to={1: (0, (0.245, 0.06))}), log=None)
    doc = check_against_truth(result)
    seen = [e for e in result.events if "the look at the whole table from the bins view "
            "shows an object at" in e]
    assert len(seen) == 1, result.events
    (o,) = doc["objects"]
    assert o["outcome"] == "placed" and o["final_location"] == "bin:lego/tower", o
    assert any("nothing left on the table" in e for e in result.events)


def test_a_grip_that_slips_while_lifting_is_gripped_again_and_set_down_if_it_slips_again():
    """Pile seed 2's first pick (a pyramid) closes 0.12 rad further as it is lifted: in the
    pile benchmark before the re-grip it fell out during its scan. The robot sets it back
    down where it was picked and grips it again. The second lift closes 0.074 rad further
    again, so the robot sets it down once more, lets go and fails the attempt (a grip that
    slips twice will not hold through the scan's turns). The truth: the hand holds nothing
    at the check, and the pyramid lies on the table where it was picked. One pick only
    (max_total_attempts 1)."""
    import numpy as np

    sc = lego_scenario(5, max_total_attempts=1)
    result = run_episode(sc, seed=2, classify=by_label, protocol=SHORT, log=None)
    doc = check_against_truth(result)
    (a,) = result.attempts
    assert a.regrip.startswith("the fingers closed 0.122 rad further"), a
    assert not a.success and a.reason.startswith("slipped again after the re-grip: the "
                                                 "fingers closed 0.074 rad further"), a
    assert a.target_truth >= 0 and a.held_truth == -1
    # The report keeps the second grip's angles (the first close's are in the regrip).
    first = float(a.regrip.split("(")[1].split(" ->")[0])
    assert abs(a.hand_after_close_rad - first) > 1e-3, a
    assert any("setting it back down to grip it again" in e for e in result.events)
    assert any("attempt 1 failed: slipped again after the re-grip" in e for e in result.events)
    assert not result.scans                                  # never scanned
    o = doc["objects"][a.target_truth]
    assert o["true_label"] == "lego/pyramid" and o["final_location"] == "table", o
    pad = np.array(a.grasp.split("[")[1].split("]")[0].split(", ")[:2], float)
    assert np.linalg.norm(np.asarray(o["final_xyz_m"][:2]) - pad) < 0.04, (o, pad)
