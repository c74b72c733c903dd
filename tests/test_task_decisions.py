"""The task planner's decisions on hand-made inputs (no physics): each rule of the loop, and
the planner system itself driven through a grasp and a scan with fixed inputs."""

import dataclasses as dc

import numpy as np
import pytest

from kiip_drake.pile.config import DISCARD
from kiip_drake.task import decisions as dec
from kiip_drake.task.motion_plan import BaseMotion

# A hand whose closed angle is -0.8 rad and whose angle grows 20 rad per metre of width.
TH = dec.hand_thresholds(closed_rad=-0.8, angle_for_width=lambda w: -0.8 + 20.0 * w,
                         width_m=0.016, max_width_m=0.1)


def test_hand_thresholds_from_the_hand_model():
    assert TH.empty_rad == pytest.approx(max(-0.8 + 0.04, -0.8 + 20 * 0.005))   # -0.7
    assert TH.blocked_rad == pytest.approx(-0.8 + 20 * (0.016 + 0.012))        # -0.24


@pytest.mark.parametrize("hand, what", [(-0.78, "missed"), (-0.5, "lifted"),
                                        (-0.1, "blocked")])
def test_a_missed_grasp_leads_to_the_next_candidate_and_a_blocked_one_too(hand, what):
    outcome, reason = dec.after_close(hand, TH, 0.016)
    assert outcome == what
    assert f"{hand:.3f}" in reason or what == "lifted"
    # After a failure, the next candidate at this place, until the limit: then give up.
    assert dec.after_failed_attempt(1, 3) == "retry"
    assert dec.after_failed_attempt(3, 3) == "give_up"


def test_an_object_slipping_out_while_lifting_is_a_failed_attempt():
    assert dec.after_lift(-0.5, TH) == (True, "lifted")
    ok, reason = dec.after_lift(-0.75, TH)
    assert not ok and "slipped out" in reason and "-0.750" in reason


def test_an_out_of_reach_target_leads_to_a_base_move():
    goal = ("right", np.array([0.5, -0.3, 1.57]))
    assert dec.when_no_grasp(base_home=True, base_goal=goal, failures_here=0,
                             max_attempts_per_object=3) == "move_base"
    # Away from home (already moved), or no pose reaches it: look again, then give up.
    assert dec.when_no_grasp(base_home=False, base_goal=goal, failures_here=0,
                             max_attempts_per_object=3) == "look_again"
    assert dec.when_no_grasp(base_home=True, base_goal=None, failures_here=2,
                             max_attempts_per_object=3) == "give_up"


def test_fingers_closing_further_while_lifting_is_a_slip():
    assert dec.slipping(0.186, 0.064).startswith("the fingers closed 0.122 rad further")
    assert dec.slipping(0.30, 0.30 - dec.SLIP_RAD + 1e-3) == ""
    assert dec.slipping(0.30, 0.31) == ""            # opened a little: no slip


def test_a_crowded_object_is_pushed_before_the_base_moves_or_the_robot_gives_up():
    goal = ("right", np.array([0.5, -0.3, 1.57]))
    kw = dict(base_home=True, base_goal=goal, failures_here=0, max_attempts_per_object=3)
    # Hemmed in (the grasps were turned down for the scene in the way): a push first.
    assert dec.when_no_grasp(**kw, crowded=True, can_push=True) == "push"
    # Out of reach (not crowded), or no pushes left: the base moves, as before.
    assert dec.when_no_grasp(**kw, crowded=False, can_push=True) == "move_base"
    assert dec.when_no_grasp(**kw, crowded=True, can_push=False) == "move_base"
    # Where the robot would give up, a push if one is allowed.
    kw.update(base_goal=None, failures_here=2)
    assert dec.when_no_grasp(**kw, can_push=True) == "push"
    assert dec.when_no_grasp(**kw, can_push=False) == "give_up"
    kw.update(failures_here=0)
    assert dec.when_no_grasp(**kw, can_push=True) == "look_again"


def test_crowded_means_mostly_collisions_not_reach():
    hit = "the open hand would hit the scene at every depth"
    ik = "no IK solution"
    assert dec.crowded([hit, hit, ik])
    assert dec.crowded(["the open hand (tilted 3 deg by the IK) hits 12 scene points 2 cm "
                        "before the grasp"])
    assert not dec.crowded([hit, ik, ik])
    assert not dec.crowded(["the open hand (tilted 3 deg by the IK) hits 12 scene points", ik,
                            ik])
    assert not dec.crowded(["width out of range"])
    assert not dec.crowded([])


@pytest.mark.parametrize("kw, expected", [
    (dict(finished=True, complete=True, still_held=True, empty_views=0), "classify"),
    (dict(finished=True, complete=False, still_held=False, empty_views=0), "dropped"),
    (dict(finished=False, complete=False, still_held=False, empty_views=3), "dropped"),
    # A scan fault with more than half the views empty and the object in hand: rescan.
    (dict(finished=True, complete=False, still_held=True, empty_views=12), "rescan"),
    # ... but only max_rescans times; with few empty views the scan is used as it is.
    (dict(finished=True, complete=False, still_held=True, empty_views=12, scans_here=2),
     "classify"),
    (dict(finished=True, complete=False, still_held=True, empty_views=3), "classify"),
])
def test_a_scan_fault_leads_to_a_rescan_and_a_drop_is_told_apart(kw, expected):
    args = dict(num_poses=20, scans_here=1, max_rescans=1)
    args.update(kw)
    assert dec.scan_outcome(**args) == expected


def test_the_bin_follows_the_label_only_when_the_classifier_is_sure():
    bins = ["lego/tower", "lego/ell", DISCARD]
    kw = dict(min_confidence=0.5, bin_labels=bins)
    assert dec.choose_bin("lego/tower", 0.9, False, **kw)[0] == "lego/tower"
    assert dec.choose_bin("lego/tower", 0.4, False, **kw)[0] == DISCARD        # unsure
    assert dec.choose_bin("lego/tower", 0.9, True, **kw)[0] == DISCARD         # unknown
    assert dec.choose_bin("lego/cross", 0.9, False, **kw)[0] == DISCARD        # no such bin
    assert dec.choose_bin("", 1.0, False, **kw)[0] == DISCARD                  # empty grid
    assert dec.choose_bin("lego/tower", 0.4, False, **kw) == (
        DISCARD, "unsure: confidence 0.40 < min_confidence 0.50")
    # The reason the report gives for each discard ("" for a class bin).
    assert dec.discard_reason("lego/tower", 0.9, False, **kw) == ""
    assert dec.discard_reason("lego/tower", 0.4, False, **kw) == \
        "unsure: confidence 0.40 < min_confidence 0.50"
    assert dec.discard_reason("lego/tower", 0.9, True, **kw) == \
        "unknown: unlike every known class (nearest lego/tower)"
    assert dec.discard_reason("lego/cross", 0.9, False, **kw) == "no bin for lego/cross"
    assert dec.discard_reason("", 1.0, False, **kw) == "no label"


def test_a_placement_is_seen_in_the_aimed_bin_unless_another_clearly_wins():
    assert dec.placement_seen({"a": 20, "b": 0}, "a") == "a"
    assert dec.placement_seen({"a": 0, "b": 0}, "a") is None      # not seen: look at floor
    assert dec.placement_seen({"a": 2, "b": 30}, "a") == "b"      # bounced over
    # Seed 3's case: the object landed on others in the aimed bin (few new voxels there)
    # and the look saw a little more change in a neighbour: not enough to overrule.
    assert dec.placement_seen({"a": 4, "b": 9}, "a") == "a"
    assert dec.placement_seen({"a": 0, "b": 9}, "a") == "b"


def test_a_lost_object_is_taken_to_be_in_a_bin_that_shows_new_voxels_where_nothing_was_placed():
    f = dec.bins_with_a_dropped_object
    # Seed 258: the cross's placement seen in its bin (130 new voxels); the discard bin,
    # where nothing went, shows the bridge that slipped out of the hand at its scan (150).
    assert f({"cross": 130, "discard": 150, "ell": 3}, "cross", "cross", 1) == ["discard"]
    assert f({"tower": 80, "discard": 95, "ell": 40}, "tower", "tower", 1) == ["discard"]
    assert f({"tower": 80, "discard": 95, "ell": 40}, "tower", "tower", 2) == ["discard", "ell"]
    assert f({"tower": 80, "discard": 19}, "tower", "tower", 1) == []      # too little there
    assert f({"tower": 80, "discard": 95}, "tower", "tower", 0) == []      # nothing was lost
    # The placement itself went elsewhere or was not seen: what is new elsewhere may be it.
    assert f({"tower": 5, "discard": 95}, "tower", "discard", 1) == []
    assert f({"tower": 12, "discard": 23}, "tower", "tower", 1) == []      # unsure in its bin
    assert f({"tower": 0, "discard": 0, "ell": 50}, "tower", None, 1) == []


def test_the_base_has_arrived_only_within_its_tolerances():
    assert dec.base_arrived([0.5, -0.3, 3.14], [0.51, -0.3, -3.14])     # yaw wraps
    assert not dec.base_arrived([0.5, -0.3, 0.0], [0.55, -0.3, 0.0])
    assert not dec.base_arrived([0.5, -0.3, 0.0], [0.5, -0.3, 0.1])


def test_base_motion_is_smooth_rest_to_rest_through_its_waypoints():
    m = BaseMotion.through([(0, 0, 0), (0.3, 0, 0), (0.3, 0, 1.0)], t0=10.0)
    assert np.allclose(m.value(10.0), [0, 0, 0])
    assert np.allclose(m.value(m.times_s[1]), [0.3, 0, 0])
    assert np.allclose(m.value(m.end_s + 1.0), [0.3, 0, 1.0])
    # The first leg: 0.3 m at 0.15 m/s peak -> 3 s; halfway in time, halfway in distance.
    T = m.times_s[1] - m.times_s[0] - 0.2
    assert T == pytest.approx(3.0)
    assert m.value(10.0 + T / 2)[0] == pytest.approx(0.15)
    ts = np.linspace(10.0, m.end_s, 400)
    v = np.diff([m.value(t)[0] for t in ts]) / np.diff(ts)
    assert np.max(np.abs(v)) <= 0.15 + 1e-3


def test_given_up_places_are_retried_only_after_the_pile_changed_and_rounds_are_left():
    kw = dict(rounds_done=0, max_rounds=1)
    assert dec.retry_given_up(picked_at_give_ups=[0, 2], picked_now=3, **kw)
    assert not dec.retry_given_up(picked_at_give_ups=[0, 3], picked_now=3, **kw)  # no change
    assert not dec.retry_given_up(picked_at_give_ups=[], picked_now=3, **kw)      # none
    assert not dec.retry_given_up(picked_at_give_ups=[0], picked_now=3, rounds_done=1,
                                  max_rounds=1)                                  # done


def test_a_placement_on_little_evidence_is_uncertain():
    # Seed 8 (the shipped classifier): 2 new voxels in the aimed bin, and the ell had
    # bounced out onto the floor.
    assert dec.placement_uncertain({"a": 2, "b": 7}, "a", dec.placement_seen({"a": 2, "b": 7},
                                                                               "a"))
    # Seed 45 at 63fbba0: 6 new voxels (MIN_NEW_BIN_VOXELS, seen as placed), the pyramid
    # on the floor.
    assert dec.placement_seen({"a": 6, "b": 0}, "a") == "a"
    assert dec.placement_uncertain({"a": 6, "b": 0}, "a", "a")
    assert dec.placement_uncertain({"a": 19, "b": 0}, "a", "a")
    assert not dec.placement_uncertain({"a": 20, "b": 0}, "a", "a")
    assert not dec.placement_uncertain({"a": 0, "b": 30}, "a", "b")    # seen elsewhere
    # Seed 4 at ecb5569: aimed at the tower bin, 7 new voxels in the ell bin only (seen
    # there), and the tower on the floor: as little evidence in another bin is doubted too.
    assert dec.placement_seen({"a": 0, "b": 7}, "a") == "b"
    assert dec.placement_uncertain({"a": 0, "b": 7}, "a", "b")
    assert not dec.placement_uncertain({"a": 0, "b": 0}, "a", None)    # failed: floor anyway


def test_an_unsure_or_unknown_answer_asks_for_a_regrasp_once():
    kw = dict(below_confidence=0.8, regrasps_done=0, max_regrasps=1)
    assert dec.regrasp_reason("lego/ell", 0.6, False, **kw) == \
        "unsure: lego/ell at confidence 0.60 < 0.80"
    assert dec.regrasp_reason("lego/ell", 0.95, True, **kw) == \
        "unknown: unlike every known class (nearest lego/ell)"
    assert dec.regrasp_reason("lego/ell", 0.8, False, **kw) == ""          # sure enough
    assert dec.regrasp_reason("", 0.0, True, **kw) == ""                   # nothing seen
    assert dec.regrasp_reason("lego/ell", 0.6, False,
                              **dict(kw, regrasps_done=1)) == ""           # done once
    assert dec.regrasp_reason("lego/ell", 0.6, False, **dict(kw, max_regrasps=0)) == ""


def test_two_scans_answers_fuse_to_the_surer_one():
    assert dec.fused_answer(("a", 0.6, False), ("a", 0.7, False)) == ("a", 0.7, False)
    assert dec.fused_answer(("a", 0.9, True), ("a", 0.7, False)) == ("a", 0.9, False)
    assert dec.fused_answer(("a", 0.9, True), ("a", 0.7, True)) == ("a", 0.9, True)
    assert dec.fused_answer(("a", 0.6, False), ("b", 0.9, False)) == ("b", 0.9, False)
    assert dec.fused_answer(("a", 0.95, False), ("b", 0.9, False)) == ("a", 0.95, False)
    # A class answer beats an unknown one whatever the confidences; a tie: the second scan.
    assert dec.fused_answer(("a", 0.5, False), ("b", 0.99, True)) == ("a", 0.5, False)
    assert dec.fused_answer(("a", 0.7, False), ("b", 0.7, False)) == ("b", 0.7, False)


def test_a_set_down_spot_must_be_seen_bare_and_clear_of_every_object():
    grid = np.array([[x, y] for x in np.arange(0.0, 0.3, 0.005)
                     for y in np.arange(0.0, 0.1, 0.005)])          # table seen at y < 0.1
    objects = np.array([[0.05, 0.05]])
    cands = [[0.05, 0.05],          # on the object
             [0.10, 0.05],          # 5 cm from it: too close (clearance 7 cm)
             [0.20, 0.25],          # off the part of the table in view
             [0.20, 0.05],          # free
             [0.15, 0.05]]          # free too, later in the order
    free = dec.free_spots(cands, grid, objects, clearance_m=0.07)
    assert [list(np.round(c, 3)) for c in free] == [[0.2, 0.05], [0.15, 0.05]]
    assert dec.free_spots(cands, np.zeros((0, 2)), objects) == []      # nothing in view
    assert len(dec.free_spots(cands, grid, np.zeros((0, 2)))) == 4     # nothing on it


def test_a_set_down_spot_must_be_in_the_depth_range_of_the_look():
    """A camera 1.4 m up looking straight down: depth is the height difference: a point
    0.51 m below it is seen, one 0.49 m below it is too near."""
    from pydrake.math import RigidTransform, RotationMatrix

    X_WC = RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, 1.4])
    # (grid_length_m: how tall the held object stands when set down as it is held.)
    g = np.zeros((30, 30, 30), np.uint8)
    g[10:12, 10:20, 5:17] = 1                                  # 12 voxels along k
    assert dec.grid_length_m(g, 0.005, cut_m=0.03) == pytest.approx(0.06)
    g[11, 11, 29] = 1                                          # one voxel at the far end
    assert dec.grid_length_m(g, 0.005) == pytest.approx(0.125)
    assert dec.grid_length_m(g, 0.005, cut_m=0.03) == pytest.approx(0.155)   # may go on
    assert dec.grid_length_m(np.zeros_like(g), 0.005) == 0.0
    spots = [[0.1, 0.0], [0.3, -0.2]]
    assert len(dec.in_view_range(spots, 0.45, X_WC)) == 2                  # 0.95 m: seen
    assert dec.in_view_range(spots, 0.91, X_WC) == []                      # 0.49 m
    assert len(dec.in_view_range(spots, 0.89, X_WC)) == 2                  # 0.51 m
    # Tilted 45 deg about x (looking down and along +y): depth is along the tilted axis, so
    # of two spots at the same height the one further along +y is deeper.
    X_WC = RigidTransform(RotationMatrix.MakeXRotation(np.pi + np.pi / 4), [0.0, 0.0, 1.0])
    near, far = [0.0, 0.1], [0.0, 0.6]
    # depth = (y - 0) sin 45 + (1.0 - z) cos 45, at z = 0.5: 0.42 and 0.78 m
    assert [list(x) for x in dec.in_view_range([near, far], 0.5, X_WC)] == [far]


def test_set_down_spots_avoid_the_bins_and_edges_and_the_height_follows_the_grid():
    from kiip_drake.pile.config import PileConfig
    from kiip_drake.protocol import KiipProtocol
    from kiip_drake.task.motion_plan import (SET_DOWN_CLEAR_M, SET_DOWN_CUT_M,
                                             set_down_candidates, set_down_height_m)

    pile = PileConfig()
    spots = set_down_candidates(pile, 0.078)
    c, size = np.array(pile.table_center_m), np.array(pile.table_size_m)
    assert len(spots) > 20
    assert np.all(np.abs(spots - c) <= size / 2 - 0.06 + 1e-9)
    for b in pile.bins:
        half = np.array(b.inner_size_m) / 2 + b.wall_thickness_m + 0.05
        assert not np.any(np.all(np.abs(spots - b.center_m) <= half - 1e-9, axis=1))
    # Nearest the wrist plane first (2 cm rows), then nearest the pile's drop centre.
    rows = np.round(np.abs(spots[:, 1] - 0.078) / 0.02)
    assert np.all(np.diff(rows) >= 0)
    assert abs(spots[0][1] - 0.078) <= 0.01
    # The paper's crop: z_G from 0 to 0.10 m, 30 voxels. Occupied up to voxel k = 20 (its far
    # face at 21 * 0.1 / 30 = 0.07 m), pads at z_G 0.05: the pads 0.02 m + clearance above.
    proto = KiipProtocol()
    g = np.zeros((30, 30, 30), np.uint8)
    g[10:15, 10:15, 5:21] = 1
    z0 = proto.grid_origin_G[2]
    far = z0 + 21 * proto.voxel_size_m
    assert set_down_height_m(proto, g, [0, 0, 0.05]) == pytest.approx(
        far - 0.05 + SET_DOWN_CLEAR_M)
    g[12, 12, 29] = 1                                     # runs to the crop's far end
    assert set_down_height_m(proto, g, [0, 0, 0.05]) == pytest.approx(
        z0 + 0.1 - 0.05 + SET_DOWN_CLEAR_M + SET_DOWN_CUT_M)
    with pytest.raises(ValueError, match="empty grid"):
        set_down_height_m(proto, np.zeros_like(g), [0, 0, 0.05])


def test_a_grid_larger_than_any_object_is_taken_to_hold_two():
    g = np.zeros((30, 30, 30), np.uint8)
    assert dec.grid_extent_m(g, 0.01) == 0.0
    g[0:3, 0:4, 0:12] = 1                               # 3 x 4 x 12 voxels of 1 cm
    assert dec.grid_extent_m(g, 0.01) == pytest.approx(0.13)   # the box's diagonal, 13 cm
    g2 = g.copy()
    g2[29, 29, 29] = 1                                  # one stray voxel: robust to it
    assert dec.grid_extent_m(g2, 0.01) == pytest.approx(dec.grid_extent_m(g, 0.01), abs=0.01)
    assert dec.more_than_one_reason(0.092, 0.085) == (
        "more than one object in the hand? the grid spans 92 mm, more than 85 mm")
    assert dec.more_than_one_reason(0.08, 0.085) == ""
    assert dec.more_than_one_reason(0.5, 0.0) == ""                 # no limit
    # The first scan held two objects: only the second scan's answer counts.
    assert dec.fused_answer(None, ("b", 0.6, False)) == ("b", 0.6, False)


def test_a_scan_stops_early_only_on_a_sure_answer_that_holds_over_two_views():
    bins = ("lego/tower", "lego/ell")
    stop = lambda answers, views=4, conf=0.9: dec.scan_can_stop(  # noqa: E731
        answers, min_views=views, min_confidence=conf, bin_labels=bins)
    # The answers after each view from the first (views 1 and 2 saw the object too).
    before = [(1, "lego/ell", 0.5, False), (2, "lego/tower", 0.6, False)]
    sure = before + [(3, "lego/tower", 0.93, False), (4, "lego/tower", 0.97, False)]
    assert stop(sure) == "lego/tower at confidence 0.97 after 4 views (and 0.93 after 3)"
    assert stop(sure, views=0) == ""                                   # off
    assert stop(sure, views=5) == ""                                   # too few views
    assert stop(sure[-1:]) == ""                                       # one answer only
    assert stop(sure, conf=0.98) == ""                                 # not sure enough
    assert stop(before + [(3, "lego/ell", 0.99, False), sure[3]]) == ""   # changed its mind
    assert stop(sure[:3] + [(4, "lego/tower", 0.97, True)]) == ""      # unknown
    assert stop(before + [(3, "lego/tower", 0.9, True), sure[3]]) == ""   # unknown before
    assert stop(before + [(3, "lego/cross", 0.99, False), (4, "lego/cross", 0.99, False)]
                ) == ""                                                # no bin
    assert stop([(k, "", 0.0, True) for k in (1, 2, 3, 4)]) == ""      # nothing seen
    # With the grids' voxels: the last view must have added some (an empty view repeats the
    # grid, and so the answer, of the view before).
    grew = [(1, "lego/ell", 0.5, False, 30), (2, "lego/tower", 0.6, False, 70),
            (3, "lego/tower", 0.93, False, 120), (4, "lego/tower", 0.97, False, 150)]
    assert stop(grew).startswith("lego/tower at confidence 0.97")
    assert stop(grew[:3] + [(4, "lego/tower", 0.97, False, 120)]) == ""
    # Views count from the first that saw the object: views 1 and 2 saw nothing, so view 5
    # is the third of the object, and view 6 the fourth.
    late = [(1, "", 0.0, False, 0), (2, "", 0.0, False, 0), (3, "lego/tower", 0.93, False, 40),
            (4, "lego/tower", 0.97, False, 90)]
    late += [(5, "lego/tower", 0.98, False, 130)]
    assert stop(late) == ""
    assert stop(late + [(6, "lego/tower", 0.98, False, 150)]) == (
        "lego/tower at confidence 0.98 after 6 views, the first to see it 3 (and 0.98 after 5)")
    assert stop(late, views=3).startswith("lego/tower at confidence 0.98 after 5 views, the ")
    # Without voxel counts, the first view with a label is the first to see it.
    assert stop([a[:4] for a in late]) == ""
    assert stop([a[:4] for a in late], views=3) != ""
    # ... nor one answering "unknown" to an empty grid (a nearest-mean classifier does).
    assert stop([(1, "unknown", 0.0, True)] + [a[:4] for a in late[1:]]) == ""


def test_a_stop_confidence_below_the_bin_or_regrasp_threshold_is_refused_by_name():
    from kiip_drake.pile.config import PileConfig
    PileConfig(stop_scan_min_views=13, stop_scan_confidence=0.95).validate()
    PileConfig(stop_scan_min_views=0, stop_scan_confidence=0.1).validate()       # off
    with pytest.raises(ValueError, match="stop_scan_confidence.*0.8"):
        PileConfig(stop_scan_min_views=13, stop_scan_confidence=0.7).validate()
    with pytest.raises(ValueError, match="stop_scan_min_views"):
        PileConfig(stop_scan_min_views=-1).validate()


def test_a_places_record_follows_its_object_as_blocked_grasps_shove_it():
    """Pile seed 2 at d7ef9f5: each blocked attempt shoved a pyramid 1 cm on (pad centres at
    x = 0.453, 0.441, 0.433, 0.423, ...). The place's record follows it, so its failures add
    up (and the push due after three comes); an object 5 cm away has its own record, and of
    two records within reach the nearer one is used."""
    from kiip_drake.task.memory import TaskMemory

    mem = TaskMemory()
    for x in (0.453, 0.441, 0.433, 0.423, 0.413, 0.403):
        k = mem.region_of((x, 0.036))
        mem.regions[k] = dc.replace(mem.regions[k], failures=mem.regions[k].failures + 1)
    assert len(mem.regions) == 1 and mem.regions[0].failures == 6
    assert np.allclose(mem.regions[0].xy, [0.403, 0.036])
    assert mem.region_of((0.353, 0.036)) == 1                 # 5 cm on: another object
    assert mem.region_of((0.385, 0.036)) == 0                 # 1.8 cm from 0, 3.2 cm from 1
    assert mem.region_of((0.365, 0.036)) == 1 and len(mem.regions) == 2
