"""The TaskPlanner system on hand-made inputs (FixValue, no physics): a missed grasp is
detected from the hand's measured angle and recovered from; a scan hands the arm and head to
the WristSequencer through the control_mode output and takes them back when the sequencer
reports the scan done; a base goal that is not reached is a named fault and a safe stop."""

import copy
import dataclasses as dc

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageDepth32F

from kiip_drake.pile.config import PileConfig
from kiip_drake.pile.grasp import GraspCandidate
from kiip_drake.protocol import KiipProtocol
from kiip_drake.scan_pose import scan_start_q
from kiip_drake.robot import HsrKinematics
from kiip_drake.station.sim import camera_info_of, head_camera_config
from kiip_drake.systems.joint_state import make_state
from kiip_drake.task import decisions as dec
from kiip_drake.task.actions import AwaitScan, MoveBase, Then
from kiip_drake.task.clearance import PATH_RAISES_M
from kiip_drake.task.memory import AttemptRecord, Item, PushRecord, Region
from kiip_drake.task.planner import PLANNER, SEQUENCER, Measured, TaskPlanner

SHORT = KiipProtocol(roll_count=3, pitch_poses_deg=[[0.0, 40.0]])


@pytest.fixture(scope="module")
def planner():
    q0, _ = scan_start_q(SHORT, HsrKinematics(), 0.5)
    return TaskPlanner(pile=PileConfig(), protocol=SHORT,
                       camera_info=camera_info_of(head_camera_config()), scan_q0=q0)


def fixed_context(planner, *, hand_rad=0.3, hand_speed=0.0, odometry=(0, 0, 0),
                  scan_id=0, done=0.0, views=0):
    ctx = planner.CreateDefaultContext()
    q = planner.q_perceive_home.copy()
    q[7] = hand_rad
    planner.arm_state_input.FixValue(ctx, make_state(q, np.zeros(8), 0.0))
    planner.depth_input.FixValue(ctx, ImageDepth32F(640, 480))
    planner.depth_stamp_input.FixValue(ctx, [0.0])
    planner.odometry_input.FixValue(ctx, np.r_[odometry, 0, 0, 0, 0.0])
    planner.hand_state_input.FixValue(ctx, [hand_rad, hand_speed, 0.0, 0.0])
    planner.scan_done_input.FixValue(ctx, [done])
    planner.scan_fault_input.FixValue(ctx, "")
    planner.scan_id_input.FixValue(ctx, [scan_id])
    planner.views_input.FixValue(ctx, [views])
    planner.empty_views_input.FixValue(ctx, [0])
    planner.occupancy_input.FixValue(ctx, np.zeros((30, 30, 30), np.uint8))
    planner.label_input.FixValue(ctx, "")
    planner.confidence_input.FixValue(ctx, [0.0])
    planner.unknown_input.FixValue(ctx, [0.0])
    return ctx


def set_state(planner, ctx, **fields):
    s = copy.deepcopy(planner._get(ctx))
    for k, v in fields.items():
        setattr(s, k, v)
    ctx.get_mutable_abstract_state(0).set_value(s)
    return s


def grasp(q):
    return GraspCandidate(np.array([0.4, 0.05, 0.42]), np.array([1.0, 0, 0]), 0.016, 0.5,
                          -0.9, 0.1, 1.0, np.zeros(3), q, q, q)


def test_a_missed_grasp_is_detected_and_the_next_look_follows(planner):
    ctx = fixed_context(planner, hand_rad=-0.85)           # fingers closed on nothing
    s = set_state(planner, ctx, queue=(Then("closed"),))
    q = planner.q_perceive_home
    g = grasp(q)
    th = dec.hand_thresholds(closed_rad=-0.9, angle_for_width=planner.kin.hand_motor_for_width,
                             width_m=g.width_m, max_width_m=planner.max_w)
    s.mem.attempts.append(AttemptRecord(1, (0.4, 0.05, 0.42), "g"))
    s.mem.regions.append(Region(np.array([0.4, 0.05])))
    s.cur = dict(grasp=g, attempt=1, region=0, thresholds=th, seg=None)
    ctx.get_mutable_abstract_state(0).set_value(s)
    sim = Simulator(planner, ctx)
    sim.AdvanceTo(0.04)
    mem = planner.memory(ctx)
    a = mem.attempts[0]
    assert a.checked and not a.success and a.reason.startswith("missed"), a
    assert a.hand_after_close_rad == pytest.approx(-0.85)
    assert mem.regions[0].failures == 1
    assert planner.status(ctx).mode == "recover"
    assert any("attempt 1 failed: missed" in e for e in mem.events)
    # The hand opens (position control, no grasp effort) and the arm goes to the look pose.
    assert planner.effort_output.Eval(ctx)[0] == 0.0
    names = [type(a).__name__ for a in planner._get(ctx).queue]
    assert "PlayArm" in names and names[-1] == "Then"
    assert planner._get(ctx).queue[-1].name == "look"
    assert mem.regions[0].blocked == ()                # a miss blocks no axis
    # Blocked (the fingers came down on something): the place remembers the closing axis.
    ctx = fixed_context(planner)
    s = set_state(planner, ctx, queue=(Then("attempt_failed", ("blocked: the fingers ...",)),))
    s.mem.attempts.append(AttemptRecord(1, (0.4, 0.05, 0.42), "g"))
    s.mem.regions.append(Region(np.array([0.4, 0.05])))
    s.cur = dict(grasp=g, attempt=1, region=0, thresholds=th, seg=None)
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    r = planner.memory(ctx).regions[0]
    assert r.failures == 1 and len(r.blocked) == 1 and np.allclose(r.blocked[0], g.closing_W)


def test_a_scan_hands_the_arm_to_the_sequencer_and_takes_it_back(planner):
    ctx = fixed_context(planner, hand_rad=0.2)
    th = dec.HandThresholds(empty_rad=-0.5, blocked_rad=0.9)
    s = set_state(planner, ctx, queue=(AwaitScan(1, 100.0), Then("event", ("after",))))
    s.cur = dict(thresholds=th, attempt=1)
    s.mem.items.append(Item(attempt=1))
    ctx.get_mutable_abstract_state(0).set_value(s)
    sim = Simulator(planner, ctx)
    sim.AdvanceTo(0.04)
    assert int(planner.control_mode_output.Eval(ctx)) == SEQUENCER
    assert planner.scan_command_output.Eval(ctx)[0] == 1
    assert planner.status(ctx).scanning
    sim.AdvanceTo(0.5)
    planner.hand_state_input.FixValue(ctx, [0.19, 0.0, 0.0, 0.0])     # closed 0.01 rad
    sim.AdvanceTo(1.0)
    # The sequencer reports scan 1 done with every view.
    planner.scan_id_input.FixValue(ctx, [1])
    planner.scan_done_input.FixValue(ctx, [1.0])
    planner.views_input.FixValue(ctx, [SHORT.num_poses])
    sim.AdvanceTo(1.04)
    assert int(planner.control_mode_output.Eval(ctx)) == PLANNER
    assert planner.scan_command_output.Eval(ctx)[0] == 0
    r = planner._get(ctx).cur["scan"]
    assert r["complete"] and r["held"] and not r["dropped"], r
    # The hand's angle every 0.25 s of the scan: at the planner's first 30 Hz update at or
    # after 1/30, 0.283, 0.533, 0.783 and 1.033 s (the scan ends at that update).
    assert np.allclose(r["hand_rad"], [0.2, 0.2, 0.19, 0.19, 0.19]), r["hand_rad"]
    assert any(e.endswith("after") for e in planner.memory(ctx).events)


def test_a_scan_keeps_the_answer_after_each_view_and_stops_once_it_is_sure():
    """The classifier's answer is kept after each new view; with stop_scan_min_views set, the
    scan ends at the first view past it whose sure answer repeats the view before's: the arm
    goes back to the planner, the sequencer is told to stop, and the scan counts as complete."""
    pile = PileConfig(stop_scan_min_views=2, stop_scan_confidence=0.9)
    q0, _ = scan_start_q(SHORT, HsrKinematics(), 0.5)
    planner = TaskPlanner(pile=pile, protocol=SHORT, scan_q0=q0,
                          camera_info=camera_info_of(head_camera_config()))
    ctx = fixed_context(planner, hand_rad=0.2, scan_id=1)
    s = set_state(planner, ctx, queue=(AwaitScan(1, 100.0), Then("event", ("after",))))
    s.cur = dict(thresholds=dec.HandThresholds(empty_rad=-0.5, blocked_rad=0.9), attempt=1)
    ctx.get_mutable_abstract_state(0).set_value(s)
    sim = Simulator(planner, ctx)
    # The accumulator still holds the last scan's grid for a moment: not this scan's answer.
    planner.views_input.FixValue(ctx, [SHORT.num_poses])
    planner.label_input.FixValue(ctx, "lego/cross")
    planner.confidence_input.FixValue(ctx, [1.0])
    sim.AdvanceTo(0.1)
    answers = [(1, "lego/ell", 0.95), (2, "lego/tower", 0.92), (3, "lego/tower", 0.96)]
    for views, label, conf in answers:
        grid = np.zeros((30, 30, 30), np.uint8)
        grid.flat[:10 * views] = 1                         # each view adds 10 voxels
        planner.occupancy_input.FixValue(ctx, grid)
        planner.views_input.FixValue(ctx, [views])
        planner.label_input.FixValue(ctx, label)
        planner.confidence_input.FixValue(ctx, [conf])
        sim.AdvanceTo(sim.get_context().get_time() + 0.1)
        # Views 1 and 2 do not stop it (one answer; then a changed one); view 3 does.
        assert planner.status(ctx).scanning == (views < 3), views
    assert int(planner.control_mode_output.Eval(ctx)) == PLANNER
    assert planner.scan_command_output.Eval(ctx)[0] == 0
    r = planner._get(ctx).cur["scan"]
    assert r["complete"] and r["finished"] and r["views"] == 3 < SHORT.num_poses, r
    assert r["stopped_early"].startswith("lego/tower at confidence 0.96 after 3 views")
    assert r["view_answers"] == tuple((v, lab, c, False, 10 * v) for v, lab, c in answers)


@pytest.mark.parametrize("last_view_integrated", [True, False])
def test_a_scan_done_waits_for_its_last_view_to_reach_the_grid(planner, last_view_integrated):
    """The sequencer is done once the depth filter completed the last view; the accumulator
    integrates it at its next update. The planner takes the grid once the last view is in
    it, or after decisions.LAST_VIEW_WAIT_S without it (then the scan is incomplete)."""
    ctx = fixed_context(planner, hand_rad=0.2, scan_id=1, views=SHORT.num_poses - 1)
    s = set_state(planner, ctx, queue=(AwaitScan(1, 100.0), Then("event", ("after",))))
    s.cur = dict(thresholds=dec.HandThresholds(empty_rad=-0.5, blocked_rad=0.9), attempt=1)
    ctx.get_mutable_abstract_state(0).set_value(s)
    sim = Simulator(planner, ctx)
    sim.AdvanceTo(0.5)
    planner.scan_done_input.FixValue(ctx, [1.0])          # done, the last view not yet in
    sim.AdvanceTo(0.6)
    assert planner.status(ctx).scanning
    if last_view_integrated:
        planner.views_input.FixValue(ctx, [SHORT.num_poses])
        sim.AdvanceTo(0.65)
    else:
        sim.AdvanceTo(0.5 + dec.LAST_VIEW_WAIT_S + 0.05)
    assert not planner.status(ctx).scanning
    r = planner._get(ctx).cur["scan"]
    assert r["finished"] and r["complete"] == last_view_integrated, r
    assert r["views"] == SHORT.num_poses - (0 if last_view_integrated else 1)


def test_a_scan_records_its_wall_time_beside_its_robot_time(planner, monkeypatch):
    """The report's per-object scan wall s: this machine's seconds from the scan's start
    (_h_scan) to its end (_h_scanned), added over the object's scans; no decision reads it."""
    from kiip_drake.task import handlers
    from kiip_drake.task.planner import Measured

    from types import SimpleNamespace

    clock = iter([100.0, 103.5, 200.0, 201.25])
    monkeypatch.setattr(handlers, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    ctx = fixed_context(planner, hand_rad=0.2)
    s = copy.deepcopy(planner._get(ctx))
    s.cur = dict(attempt=1, scans_here=0)
    s.mem.items.append(Item(attempt=1))
    s.mem.attempts.append(AttemptRecord(1, (0.4, 0.05, 0.42), "g1", success=True))
    m = Measured(t=5.0, q=np.zeros(8), v=np.zeros(8), stamp_s=5.0, odometry=np.zeros(3),
                 hand=np.array([0.2, 0.0]))
    done = dict(sim_s=18.7, hand_rad=(0.2, 0.2), occupancy=None, complete=True, finished=True,
                held=True, dropped=False, empty=0, faults=[], views=SHORT.num_poses)
    for _ in range(2):
        planner._h_scan(s, m)
        s.cur["scan"] = done
        planner._h_scanned(s, m)
    item = s.mem.items[0]
    assert item.scans == 2 and item.scan_sim_s == pytest.approx(37.4)
    assert item.scan_wall_s == pytest.approx(3.5 + 1.25)


def test_the_carry_leaves_the_scan_straight_up_from_where_it_ended(planner):
    """After the scan the arm rises from the measured last pose, the wrist where the scan left
    it; the path to the bin is then shorter than by way of the first scan pose (its wrist roll
    5 rad from the last one's)."""
    from kiip_drake.motion import joint_path
    from kiip_drake.task.actions import PlayArm
    from kiip_drake.task.motion_plan import scan_raised_q, with_hand
    from kiip_drake.task.planner import Measured

    # The paper's 20 poses: the last (a pitch pose) has the wrist rolled to pi.
    _, targets = scan_start_q(KiipProtocol(), HsrKinematics(), 0.5)
    last = np.r_[targets[-1], 0.2]
    ctx = fixed_context(planner, hand_rad=0.2)
    s = copy.deepcopy(planner._get(ctx))
    s.queue = ()
    q = planner.q_perceive_home
    g = dc.replace(grasp(q), point_G=np.array([0.0, 0.0, 0.075]))     # held at the pads
    s.cur = dict(grasp=g, attempt=1)
    m = Measured(t=5.0, q=last, v=np.zeros(8), stamp_s=5.0, odometry=np.zeros(3),
                 hand=np.array([0.2, 0.0]))
    planner._h_carry(s, m, planner.pile.bins[0].label)
    move = s.queue[0]
    assert isinstance(move, PlayArm) and len(move.waypoints) == 3, s.mem.events
    up = move.waypoints[0]
    assert up[0] == pytest.approx(last[0] + 0.3) and np.allclose(up[1:7], last[1:7])
    assert up[7] == g.hand_close_rad                            # the grip held
    v = planner.ik.v_upper

    def duration(waypoints):
        return joint_path([last, *waypoints], v).end_time()

    via_first = (with_hand(scan_raised_q(planner.ik, planner.scan_q0), g.hand_close_rad),
                 *move.waypoints[1:])
    assert duration(move.waypoints) < duration(via_first) - 3.0


def test_fingers_closing_on_nothing_during_a_scan_end_it_as_a_drop(planner):
    ctx = fixed_context(planner, hand_rad=-0.8)             # below empty_rad: nothing held
    s = set_state(planner, ctx, queue=(AwaitScan(1, 100.0),))
    s.cur = dict(thresholds=dec.HandThresholds(empty_rad=-0.5, blocked_rad=0.9))
    ctx.get_mutable_abstract_state(0).set_value(s)
    sim = Simulator(planner, ctx)
    sim.AdvanceTo(0.1)
    assert planner.status(ctx).scanning                    # not yet: 0.2 s to confirm
    sim.AdvanceTo(0.4)
    r = planner._get(ctx).cur["scan"]
    assert r["dropped"] and not r["finished"]
    assert int(planner.control_mode_output.Eval(ctx)) == PLANNER


def test_a_base_goal_not_reached_is_a_named_fault_and_a_safe_stop(planner):
    ctx = fixed_context(planner, odometry=(0.0, 0.0, 0.0))  # the base never moves
    set_state(planner, ctx, queue=(MoveBase(((0, 0, 0), (0.0, -0.2, 0.0)), timeout_s=1.0),
                                   Then("look")))
    sim = Simulator(planner, ctx)
    sim.AdvanceTo(8.0)
    st = planner.status(ctx)
    assert st.done and st.fault.startswith("base goal not reached"), st
    assert "[0.0, -0.2, 0.0]" in st.fault
    assert planner._get(ctx).queue == ()                 # the plan is dropped
    # The base is held where its command was when the fault struck.
    assert planner._get(ctx).base_motion is None


def test_places_given_up_on_are_looked_at_again_once_the_pile_has_changed(planner):
    """The table looks clear but for a place given up on (its ignore box hides it): after a
    pick since the give-up the robot forgets the box and looks again, once
    (PileConfig.max_retry_rounds); with nothing picked since, the episode ends."""
    from pydrake.math import RigidTransform

    from kiip_drake.task.memory import GiveUp

    def segment(items_picked):
        ctx = fixed_context(planner)
        s = set_state(planner, ctx, queue=(Then("segment"),), home_looks=3)
        s.last_look = dict(cloud=np.zeros((0, 3)), X_WC=RigidTransform(),
                           depth=ImageDepth32F(640, 480))
        s.mem.given_up.append(GiveUp(np.array([0.5, 0.0, 0.43]), 2, -1, "no grasp", 0))
        s.mem.ignore_boxes.append((np.array([0.45, -0.05, 0.4]), np.array([0.55, 0.05, 0.5])))
        s.mem.regions.append(Region(np.array([0.5, 0.0]), failures=3))
        s.mem.items.extend(Item(attempt=k + 1) for k in range(items_picked))
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.02)
        return planner._get(ctx)

    s = segment(items_picked=1)
    assert s.mem.retry_rounds == 1 and s.mem.ignore_boxes == [] and s.mem.regions == []
    assert any("looking at them again (round 1 of 1)" in e for e in s.mem.events)
    assert type(s.queue[0]).__name__ == "Look"           # the next look has begun
    s = segment(items_picked=0)         # the pile is as it was when the robot gave up
    assert s.mem.retry_rounds == 0 and len(s.mem.ignore_boxes) == 1
    # Nothing to retry: the whole table is looked at from the bins view before the end.
    assert [type(a).__name__ for a in s.queue] == ["PlayArm", "Look", "Then"], s.queue
    assert s.queue[1].purpose == "table" and s.queue[2].name == "table_checked"


def _table_check(planner, cloud_W, X_WC, *, queue, home_looks=2, table_check_look=-1):
    ctx = fixed_context(planner, hand_rad=1.0)
    s = set_state(planner, ctx, queue=queue, home_looks=home_looks,
                  table_check_look=table_check_look)
    s.last_look = dict(cloud=cloud_W, X_WC=X_WC, depth=None)
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    return planner._get(ctx)


def test_a_home_look_that_sees_nothing_is_followed_by_a_look_at_the_whole_table(planner):
    """From home the table's near band lies nearer than the depth camera's 0.5 m: a tower
    (16 x 16 mm, 38 mm tall) 2.5 cm from the near edge is not in range there (so the home
    look shows only the table), but it is from the bins view. After the home look the robot
    looks from the bins view, finds the tower and goes back to the pile view to choose a
    grasp on it; with an empty table from there too, the episode ends with its floor check.
    The whole table is looked at once per home look."""
    from tests.test_pile_push import TABLE, TZ, box_points

    near = (0.245, 0.06)
    X_home = planner.ik.X_WC(planner.q_perceive_home)
    X_bins = planner.ik.X_WC(planner.q_bins_view)
    assert dec.in_view_range([near], TZ, X_home) == []
    assert len(dec.in_view_range([near], TZ + 0.038, X_bins)) == 1
    table = np.vstack([TABLE, [[x, y, TZ] for x in np.arange(0.23, 0.25, 0.005)
                               for y in np.arange(-0.15, 0.28, 0.005)]])
    s = _table_check(planner, table, X_home, queue=(Then("segment"),))
    assert [type(a).__name__ for a in s.queue] == ["PlayArm", "Look", "Then"], s.queue
    assert np.allclose(s.queue[0].waypoints[-1][:7], planner.q_bins_view[:7])
    assert s.table_check_look == s.home_looks == 3 and not s.mem.events   # this look's
    # The bins view shows the tower: it becomes the object to grasp, as one seen from home.
    tower = box_points(*near, 0.008, 0.008, 0.038, step=0.001)
    s = _table_check(planner, np.vstack([table, tower]), X_bins,
                     queue=(Then("table_checked"),), table_check_look=2)
    assert any("nothing seen from home, but the look at the whole table from the bins view "
               "shows an object at [0.245, 0.06]" in e for e in s.mem.events), s.mem.events
    assert np.allclose(s.cur["seg"].p_W.mean(axis=0)[:2], near, atol=0.003)
    assert s.cur["from_home"] and not any("nothing left" in e for e in s.mem.events)
    assert [type(a).__name__ for a in s.queue] == ["PlayArm", "Then"]
    assert s.queue[1].name == "choose_grasp"
    assert np.allclose(s.queue[0].waypoints[-1][:7], planner.q_perceive_home[:7])
    # Nothing from the bins view either: the end, after the floor check.
    s = _table_check(planner, table, X_bins, queue=(Then("table_checked"),),
                     table_check_look=3)
    assert any("nothing left on the table" in e for e in s.mem.events), s.mem.events
    assert s.queue[-1].name == "finish", s.queue
    # A home look that sees nothing again after its table check is the end at once.
    s = _table_check(planner, table, X_home, queue=(Then("segment"),), table_check_look=3)
    assert any("nothing left on the table" in e for e in s.mem.events), s.mem.events


def test_an_object_on_the_floor_after_an_uncertain_placement_is_not_counted_in_its_bin(
        planner, monkeypatch):
    """The floor look after a placement seen on too little evidence: an object newly seen on
    the floor is taken to be the one just dropped, which is then not in its bin."""
    import kiip_drake.task.handlers as handlers

    def after_floor_look(clusters, queue, first_outcome):
        monkeypatch.setattr(handlers, "floor_clusters", lambda cloud, pile, base: clusters)
        ctx = fixed_context(planner)
        s = set_state(planner, ctx, queue=(Then("floor_seen",
                                                ("after the uncertain placement", 3)),) + queue)
        s.last_look = dict(cloud=None)
        s.mem.items.extend([Item(attempt=1, bin="lego/tower", outcome=first_outcome),
                            Item(attempt=3, bin="lego/ell", outcome="placed")])
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.02)
        return planner.memory(ctx)

    mem = after_floor_look([np.array([0.5, -0.34, 0.01])], (), "placed")
    assert [it.outcome for it in mem.items] == ["placed", "misplaced"]
    assert len(mem.floor_sightings) == 1
    assert any("attempt 3 is not in bin 'lego/ell'" in e for e in mem.events)
    # Nothing new on the floor: the placement stays unconfirmed, not placed (pile seed 8 at
    # 9afc7ce: the ell had bounced out behind the table, where the head cannot see), and the
    # step after the floor look leaves an item the floor look found alone.
    mem = after_floor_look([], (Then("placement_unconfirmed", (3,)),
                                Then("placement_unconfirmed", (1,))), "misplaced")
    assert [it.outcome for it in mem.items] == ["misplaced", "unconfirmed"]
    assert any("placement of attempt 3 in bin 'lego/ell' is unconfirmed" in e
               for e in mem.events), mem.events


def test_an_unsure_answer_sets_the_object_down_on_a_free_spot_to_regrasp_it(planner):
    """The classifier unsure (0.6 < PileConfig.regrasp_below_confidence 0.8): the object is
    set down on a spot the last look saw bare, away from the pile, and the next pick is to be
    near it; with no bare table in view it goes to a bin as before (min_confidence 0.5)."""
    from pydrake.math import RigidTransform

    from kiip_drake.pile.config import PileConfig as P

    import dataclasses as dc

    g = dc.replace(grasp(planner.q_perceive_home), hand_close_rad=0.2,
                   point_G=np.array([0.0, 0.0, 0.08]))
    occ = np.zeros((30, 30, 30), np.uint8)
    occ[12:18, 12:18, 14:22] = 1

    def classify(table_xy, confidence=0.6, grid=occ):
        ctx = fixed_context(planner)
        planner.label_input.FixValue(ctx, "lego/ell")
        planner.confidence_input.FixValue(ctx, [confidence])
        s = set_state(planner, ctx, queue=(Then("classify"),), q_perceive=planner.q_perceive_home)
        s.cur = dict(grasp=g, attempt=1, scan=dict(occupancy=grid), X_WG=RigidTransform(),
                     picked_W=[np.zeros((0, 3))])
        s.mem.items.append(Item(attempt=1))
        s.mem.home_look = dict(objects_W=np.array([[0.43, 0.06, 0.43]]), look=1,
                               table_xy=table_xy)
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.04)
        return planner._get(ctx)

    c, size = np.array(P().table_center_m), np.array(P().table_size_m)
    table = np.array([[x, y] for x in np.arange(c[0] - size[0] / 2, c[0] + size[0] / 2, 0.004)
                      for y in np.arange(c[1] - size[1] / 2, c[1] + size[1] / 2, 0.004)])
    s = classify(table)
    assert s.mem.items[0].why == "re-grasp: unsure: lego/ell at confidence 0.60 < 0.80"
    down = [e for e in s.mem.events if "setting the object down at" in e]
    assert len(down) == 1, s.mem.events
    xy = np.array(eval(down[0].split("down at ")[1].split(" to pick")[0]))
    assert np.linalg.norm(xy - [0.43, 0.06]) >= 0.07               # clear of the pile
    # ... and where the look from home sees it: the grid's 8 voxels of 3.3 mm along z_G above
    # the table are at least 0.5 m from the camera (it sees nothing nearer).
    X_CW = planner.ik.X_WC(planner.q_perceive_home).inverse()
    assert (X_CW @ np.array([xy[0], xy[1], P().table_height_m + 0.027]))[2] >= 0.5
    assert s.mode != "fault", s.mem.events[-1]
    assert s.motion is not None                          # on its way over the spot
    steps = [type(a).__name__ for a in s.queue]
    assert steps[-4:] == ["OpenHand", "Wait", "PlayArm", "Then"], steps
    assert s.queue[-1].name == "set_down_done"
    # Out of the scan straight up from where the arm is (here the measured perceive pose) by
    # one of the raises task.clearance tries, the grip held, then over the spot.
    way, q = s.queue[0].waypoints, planner.q_perceive_home
    assert len(way) in (2, 3) and all(w[7] == g.hand_close_rad for w in way)
    if len(way) == 3:
        assert np.allclose(way[0][1:7], q[1:7])
        assert any(way[0][0] - q[0] == pytest.approx(r) for r in PATH_RAISES_M[1:])
    # Sure of its answer, but the grid spans more than one LEGO structure can (85 mm): two
    # objects in the hand; set down, and the first scan's answer is not to be used.
    big = np.zeros((30, 30, 30), np.uint8)
    big[2:28, 10:14, 3:25] = 1                   # 26 x 4 x 22 voxels of 3.3 mm: 114 mm
    s = classify(table, confidence=1.0, grid=big)
    assert s.mem.items[0].why.startswith("re-grasp: more than one object in the hand? the "
                                         "grid spans 114 mm"), s.mem.items[0].why
    assert s.cur["answer"] is None and s.queue[-1].name == "set_down_done"
    # Its 22 voxels along z_G stand 73 mm tall: the spot is one where that top is at least
    # 0.5 m from the camera at home (the first candidates, nearer, are not).
    down = [e for e in s.mem.events if "setting the object down at" in e]
    xy = np.array(eval(down[-1].split("down at ")[1].split(" to pick")[0]))
    assert (X_CW @ np.array([xy[0], xy[1], P().table_height_m + 0.0733]))[2] >= 0.5
    # ... and where the 114 mm footprint, as the release holds it, keeps room for the fingers
    # from the bins, the table's edges and the pile.
    from kiip_drake.task.motion_plan import (SET_DOWN_FOOTPRINT_CLEAR_M, footprint_clearance_m,
                                             occupied_points_G)
    release = s.queue[0].waypoints[-1]
    fp = planner.ik.X_WG(release).multiply(occupied_points_G(planner.protocol, big).T).T
    assert footprint_clearance_m(planner.pile, fp[:, :2], [[0.43, 0.06]]) \
        >= SET_DOWN_FOOTPRINT_CLEAR_M
    s = classify(np.zeros((0, 2)))                                   # no bare table seen
    assert any("no free spot on the table" in e and "-> bin 'lego/ell'" in e
               for e in s.mem.events), s.mem.events
    assert s.mem.items[0].why == ""


def test_a_footprints_clearance_is_its_least_distance_to_walls_edges_and_objects():
    from kiip_drake.task.motion_plan import footprint_clearance_m

    pile = PileConfig()
    b = pile.bins[0]
    outer_y = b.center_m[1] - b.inner_size_m[1] / 2 - b.wall_thickness_m
    x = b.center_m[0]
    # 2 cm in front of the first bin's -y wall (the bins stand side by side along x).
    assert footprint_clearance_m(pile, [[x, outer_y - 0.02]]) == pytest.approx(0.02)
    assert footprint_clearance_m(pile, [[x, b.center_m[1]]]) == 0.0          # over the bin
    edge_x = pile.table_center_m[0] + pile.table_size_m[0] / 2
    assert footprint_clearance_m(pile, [[edge_x - 0.01, 0.0]]) == pytest.approx(0.01)
    assert footprint_clearance_m(pile, [[edge_x + 0.01, 0.0]]) == 0.0        # off the table
    assert footprint_clearance_m(pile, [[0.45, 0.0]], [[0.45, 0.025]]) == pytest.approx(0.025)
    assert footprint_clearance_m(pile, np.zeros((0, 2))) == np.inf


def test_two_objects_still_together_after_the_regrasp_go_to_discard_and_are_both_reported(
        planner, monkeypatch):
    """Set down as "more than one object" and picked up again, and the grid still spans more
    than one LEGO structure can: no second re-grasp (max 1); both go to the discard bin, and
    the look after the drop reports a second object carried along there, from the centre of
    the picked segment (pile seed 49 at 63fbba0 put a cross and a bridge in one class bin
    unseen)."""
    from pydrake.math import RigidTransform

    import kiip_drake.task.handlers as handlers
    from kiip_drake.pile.config import DISCARD
    from kiip_drake.pile.perception import Segment
    from kiip_drake.task.memory import SetDown

    import dataclasses as dc

    g = dc.replace(grasp(planner.q_perceive_home), hand_close_rad=0.2,
                   point_G=np.array([0.0, 0.0, 0.08]))
    big = np.zeros((30, 30, 30), np.uint8)
    big[2:28, 10:14, 3:25] = 1                   # 114 mm
    spot = np.array([0.32, 0.08, 0.4])
    first = SetDown(spot, 2, "more than one object in the hand? the grid spans 92 mm, more "
                    "than 85 mm", None)
    ctx = fixed_context(planner)
    planner.label_input.FixValue(ctx, "lego/ell")
    planner.confidence_input.FixValue(ctx, [0.96])
    s = set_state(planner, ctx, queue=(Then("classify"),), q_perceive=planner.q_perceive_home)
    pair = np.array([[0.30, 0.08, 0.43], [0.36, 0.08, 0.43]])     # the picked segment's points
    s.cur = dict(grasp=g, attempt=3, scan=dict(occupancy=big), X_WG=RigidTransform(),
                 picked_W=[np.zeros((0, 3))], regrasp_of=first, seg=Segment(pair, pair, 0, 0.43),
                 before_pick=dict(look=4, objects_W=np.zeros((0, 3))))
    s.mem.items.append(Item(attempt=3, regrasp_of=2))
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    s = planner._get(ctx)
    assert s.mode != "fault", s.mem.events[-1]
    assert any("still more than one object in the hand? the grid spans 114 mm" in e
               and "-> bin 'discard'" in e for e in s.mem.events), s.mem.events
    item = s.mem.items[0]
    assert item.predicted == "lego/ell" and item.why.endswith("after 1 re-grasp(s)")
    assert s.cur["bin"] == DISCARD and np.allclose(s.cur["also_held"], [0.33, 0.08, 0.43])
    # The look at the bins after the drop: new voxels in the discard bin.
    monkeypatch.setattr(handlers.LoopHandlers, "_see_bins",
                        lambda self, s, cloud: {b.label: (40 if b.label == DISCARD else 0)
                                                for b in self.pile.bins})
    s.cur["placed"] = True
    s.queue, s.motion = (Then("verified"),), None
    s.last_look = dict(cloud=np.zeros((0, 3)))
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.04)
    mem = planner.memory(ctx)
    assert mem.items[0].outcome == "placed" and mem.items[0].bin == DISCARD
    (c,) = mem.carried
    assert np.allclose(c.p_W, [0.33, 0.08, 0.43]) and c.attempt == 3 and c.look == 4
    assert c.bin == DISCARD and any("reported carried along into bin 'discard'" in e
                                    for e in mem.events)


def test_an_object_lost_at_its_scan_is_found_in_a_bin_by_the_next_look_at_the_bins(
        planner, monkeypatch):
    """Attempt 2's object slipped out during its scan and was not seen on the table or the
    floor (item "dropped", in drops_unseen). After attempt 3's placement, seen in its own bin
    (130 new voxels), the look at the bins also finds 150 new voxels in the discard bin, where
    nothing went: the lost object is taken to lie there (pile seed 258 at 270d193, reported
    dropped while in that bin). A drop from before the last look at the bins is not."""
    import kiip_drake.task.handlers as handlers
    from kiip_drake.pile.config import DISCARD
    from kiip_drake.task.report import FELL_INTO_BIN

    new = {"lego/cross": 130, DISCARD: 150}
    monkeypatch.setattr(handlers.LoopHandlers, "_see_bins",
                        lambda self, s, cloud: {b.label: new.get(b.label, 0)
                                                for b in self.pile.bins})

    def verify(drops_unseen):
        ctx = fixed_context(planner)
        s = set_state(planner, ctx, queue=(Then("verified"),),
                      q_perceive=planner.q_perceive_home)
        s.mem.items += [Item(attempt=1, outcome="dropped"), Item(attempt=2, outcome="dropped"),
                        Item(attempt=3, predicted="lego/cross", confidence=0.99)]
        s.mem.drops_unseen = list(drops_unseen)
        s.cur = dict(attempt=3, bin="lego/cross", placed=True,
                     answer=("lego/cross", 0.99, False))
        s.last_look = dict(cloud=np.zeros((0, 3)))
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.02)
        return planner.memory(ctx)

    mem = verify([2])
    assert [(i.attempt, i.outcome, i.bin) for i in mem.items] == [
        (1, "dropped", ""), (2, FELL_INTO_BIN, DISCARD), (3, "placed", "lego/cross")]
    assert any("150 new voxels in bin 'discard', where nothing was placed: the object dropped "
               "at attempt 2 is taken to have fallen in there" in e for e in mem.events)
    assert mem.drops_unseen == []                  # the bins are seen as they are now
    # Two lost since the last look, one bin with something new: the latest drop.
    mem = verify([1, 2])
    assert [i.outcome for i in mem.items] == ["dropped", FELL_INTO_BIN, "placed"]
    # Both drops were before the last look at the bins (seen then, as they were): what is new
    # in the discard bin now is not one of them.
    mem = verify([])
    assert [i.outcome for i in mem.items] == ["dropped", "dropped", "placed"]
    assert not any("where nothing was placed" in e for e in mem.events)


def test_a_set_down_object_is_remembered_for_the_next_pick(planner):
    ctx = fixed_context(planner)
    s = set_state(planner, ctx, queue=(Then("set_down_done", (
        np.array([0.5, 0.08, 0.4]), "unsure: x", np.array([0.0, 1.0, 0.0]))),))
    s.cur = dict(attempt=2, answer=("lego/ell", 0.6, False))
    s.mem.items.append(Item(attempt=2))
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    mem = planner.memory(ctx)
    assert mem.items[0].outcome == "set_down" and mem.items[0].bin == ""
    p = mem.regrasp_pending
    assert p is mem.set_downs[0] and p.attempt == 2 and p.regrasps == 1
    assert p.answer == ("lego/ell", 0.6, False) and np.allclose(p.closing_W, [0, 1, 0])


def _push_scene():
    """The tower and the brick of tests/test_pile_push.py's first scene, as a view."""
    from tests.test_pile_push import box_points, scene
    return scene(box_points(0.43, 0.06, 0.008, 0.008, 0.038),
                 box_points(0.43, 0.14, 0.03, 0.008, 0.019))


def _choose(planner, *, home_looks=1, region=None, pushes=0, pushed=(), seg_view=None):
    ctx = fixed_context(planner, hand_rad=1.0)
    seg, view = seg_view or _push_scene()
    s = set_state(planner, ctx, queue=(Then("choose_grasp"),), home_looks=home_looks)
    s.cur = dict(seg=seg, view=view, from_home=True, regrasp_of=None)
    if region is not None:
        s.mem.regions.append(region)
    s.mem.pushes.extend(PushRecord(k + 1, (0.3, 0.0), (1.0, 0.0, 0.0), 0.05, "x", 0)
                        for k in range(pushes))
    s.mem.pushes.extend(pushed)
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    return planner._get(ctx)


def test_a_place_is_known_again_by_its_top_face_not_its_highest_point(planner):
    """A tower lying on its side (60 x 16 mm, 16 mm tall) whose highest point, by 0.5 mm of
    depth noise, is at its far end, 2.8 cm from its middle: the attempt is counted in the
    record of the place already kept at the top face's middle, where the grasps tried and
    the blocked axes are, not in a new one."""
    from tests.test_pile_push import box_points, scene
    lying = box_points(0.43, 0.06, 0.03, 0.008, 0.016)
    lying[np.argmin(np.linalg.norm(lying - [0.458, 0.06, 9.0], axis=1)), 2] += 0.0005
    seg, view = scene(lying)
    assert np.linalg.norm(seg.p_W[np.argmax(seg.p_W[:, 2]), :2] - [0.43, 0.06]) > 0.025
    assert np.allclose(seg.top_face_xy(), [0.43, 0.06], atol=0.002)
    s = _choose(planner, region=Region(np.array([0.43, 0.06]), failures=1),
                seg_view=(seg, view))
    assert s.mode == "approach", s.mem.events
    assert len(s.mem.regions) == 1 and s.cur["region"] == 0
    assert s.mem.regions[0].failures == 1 and len(s.mem.regions[0].tried) == 1


@pytest.fixture(scope="module")
def nest_planner():
    """A planner whose grasp choice at home look 1 finds every candidate in collision (the
    test hook of FaultInjection.no_grasp_looks)."""
    q0, _ = scan_start_q(SHORT, HsrKinematics(), 0.5)
    return TaskPlanner(pile=PileConfig(), protocol=SHORT,
                       camera_info=camera_info_of(head_camera_config()), scan_q0=q0,
                       forced_no_grasp_looks=(1,))


def test_an_object_with_no_grasp_for_its_neighbours_is_pushed_then_looked_at(nest_planner):
    s = _choose(nest_planner)
    (push,) = s.mem.pushes
    assert push.direction_W[1] < -0.8 and push.attempts_before == 0     # away from the brick
    assert push.why.startswith("no collision-free grasp: the open hand would hit the scene")
    assert any(e.split("] ", 1)[1].startswith("push 1: push the object at [0.43, 0.06]")
               for e in s.mem.events), s.mem.events
    steps = [(type(a).__name__, getattr(a, "name", "")) for a in s.queue]
    assert steps[-4:] == [("PlayArm", ""), ("Then", "pushed"), ("PlayArm", ""),
                          ("Then", "look")], steps
    assert s.mode == "push" and s.mem.regions[0].pushed and not s.mem.given_up
    assert len(s.queue[-4].waypoints) >= 8          # down, along the push, up
    # The same object again (where the push should have left it), still without a grasp:
    # not hemmed in after all, so the base moves (or the robot looks again), no second push.
    pushed = PushRecord(1, (0.43, 0.11), (0.0, -1.0, 0.0), 0.05, "x", 0)
    s = _choose(nest_planner, pushed=[pushed])
    assert len(s.mem.pushes) == 1
    assert any("driving to the table's" in e or "no reachable collision-free grasp" in e
               for e in s.mem.events), s.mem.events
    # No pushes left (PileConfig.max_pushes): the base moves or the robot looks again, as
    # before pushes existed.
    n = PileConfig().max_pushes
    s = _choose(nest_planner, pushes=n)
    assert len(s.mem.pushes) == n and not any(f"push {n + 1}:" in e for e in s.mem.events)
    assert any("driving to the table's" in e or "no reachable collision-free grasp" in e
               for e in s.mem.events), s.mem.events


def test_the_attempts_at_a_place_run_out_into_a_push_or_else_a_give_up(planner):
    """A region whose attempts ran out (push_due, set by the failed attempt): the next
    choice there is a push; with no push possible (pushed that way and every other way
    already), the robot gives up on it."""
    import math

    seg, _ = _push_scene()
    top = seg.p_W[np.argmax(seg.p_W[:, 2]), :2]
    s = _choose(planner, region=Region(top, failures=3, push_due=True))
    assert len(s.mem.pushes) == 1 and s.mem.pushes[0].why == "3 failed attempts"
    assert s.mem.regions[0].failures == 0 and not s.mem.regions[0].push_due
    every = tuple(np.array([math.cos(a), math.sin(a), 0.0])
                  for a in np.radians(np.arange(0, 360, 15)))
    s = _choose(planner, region=Region(top, failures=3, push_due=True, pushed=every))
    assert not s.mem.pushes
    assert [g.why for g in s.mem.given_up] == ["3 failed attempts, and no push"]
    assert any("no push either" in e for e in s.mem.events)


def test_a_nest_whose_attempts_ran_out_gets_a_spreading_push_before_a_give_up(planner):
    """The tower hemmed in on three sides (tests/test_pile_push.py's nest), its attempts run
    out: no push leads out of the nest, so the robot pushes it into the neighbours (one of
    its pushes) instead of giving up; with pushes already tried every way it gives up."""
    import math

    from tests.test_pile_push import nest

    seg, view = nest()
    top = seg.top_face_xy()
    s = _choose(planner, region=Region(top, failures=3, push_due=True), seg_view=(seg, view))
    (push,) = s.mem.pushes
    assert push.why.startswith("spreading the nest, into ") and push.why.endswith(
        "points of other objects: 3 failed attempts"), push.why
    assert push.direction_W[1] > 0.8 and not s.mem.given_up and s.mode == "push"
    assert any("no push either" in e for e in s.mem.events)
    every = tuple(np.array([math.cos(a), math.sin(a), 0.0])
                  for a in np.radians(np.arange(0, 360, 15)))
    s = _choose(planner, region=Region(top, failures=3, push_due=True, pushed=every),
                seg_view=(seg, view))
    assert not s.mem.pushes and [g.why for g in s.mem.given_up] == [
        "3 failed attempts, and no push"]
    assert any("no spreading push either" in e for e in s.mem.events)


def test_the_last_failed_attempt_at_a_place_makes_the_next_choice_there_a_push(planner):
    """The third failure at a place (max_attempts_per_object): with pushes left the region
    is marked for a push and nothing is given up yet; with none left, the give-up follows
    as before."""
    g = grasp(planner.q_perceive_home)
    th = dec.hand_thresholds(closed_rad=-0.9, angle_for_width=planner.kin.hand_motor_for_width,
                             width_m=g.width_m, max_width_m=planner.max_w)

    def fail(pushes):
        ctx = fixed_context(planner)
        s = set_state(planner, ctx, queue=(Then("attempt_failed", ("missed: x",)),))
        s.mem.attempts.append(AttemptRecord(1, (0.4, 0.05, 0.42), "g"))
        s.mem.regions.append(Region(np.array([0.4, 0.05]), failures=2))
        s.mem.pushes.extend(PushRecord(k + 1, (0.3, 0.0), (1.0, 0.0, 0.0), 0.05, "x", 0)
                            for k in range(pushes))
        s.cur = dict(grasp=g, attempt=1, region=0, thresholds=th, seg=None)
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.02)
        return planner._get(ctx)

    s = fail(pushes=0)
    assert s.mem.regions[0].push_due and s.mem.regions[0].failures == 3
    assert "give_up_here" not in [getattr(a, "name", "") for a in s.queue]
    s = fail(pushes=PileConfig().max_pushes)
    assert not s.mem.regions[0].push_due
    assert "give_up_here" in [getattr(a, "name", "") for a in s.queue]


def test_a_grip_that_slips_while_lifting_is_set_down_and_gripped_again_once(planner):
    """The fingers closed 0.12 rad further while lifting (decisions.slipping): the object
    goes back down, the hand opens and closes again (the grasp action), and the same
    attempt goes on from there. A second slip after the re-grip sets the object back down
    where it was picked and fails the attempt, its closing axis to be avoided there."""
    import dataclasses as dc

    g = dc.replace(grasp(planner.q_perceive_home), hand_close_rad=-0.5)
    th = dec.hand_thresholds(closed_rad=-0.9, angle_for_width=planner.kin.hand_motor_for_width,
                             width_m=g.width_m, max_width_m=planner.max_w)

    def lifted(regrip=""):
        ctx = fixed_context(planner, hand_rad=0.064)
        s = set_state(planner, ctx, queue=(Then("lifted"),))
        s.mem.attempts.append(AttemptRecord(1, (0.4, 0.05, 0.42), "g",
                                            hand_after_close_rad=0.186, regrip=regrip))
        s.mem.regions.append(Region(np.array([0.4, 0.05])))
        s.cur = dict(grasp=g, attempt=1, region=0, thresholds=th, seg=None, from_home=True,
                     regrasp_of=None, scans_here=0)
        s.mem.home_look = dict(objects_W=np.zeros((0, 3)), look=1, table_xy=np.zeros((0, 2)))
        s.cur["seg"] = type("Seg", (), dict(p_W=np.zeros((1, 3))))()
        ctx.get_mutable_abstract_state(0).set_value(s)
        Simulator(planner, ctx).AdvanceTo(0.02)
        return planner._get(ctx)

    s = lifted()
    a = s.mem.attempts[0]
    assert a.regrip.startswith("the fingers closed 0.122 rad further") and not a.checked
    assert s.mode == "regrip" and not s.mem.items
    steps = [type(x).__name__ for x in s.queue]
    assert steps == ["PlayArm", "OpenHand", "Wait", "CloseHand", "Then"], steps
    assert s.queue[-1].name == "closed"
    # The arm goes back down to where the pads closed.
    assert np.allclose(s.queue[0].waypoints[0][:7], g.q_grasp[:7])
    s = lifted(regrip="once already")
    assert not s.mem.attempts[0].checked and not s.mem.items and s.mode == "regrip"
    steps = [type(x).__name__ for x in s.queue]
    assert steps == ["PlayArm", "OpenHand", "Wait", "PlayArm", "Then"], steps
    assert np.allclose(s.queue[0].waypoints[0][:7], g.q_grasp[:7])     # down where picked
    assert np.allclose(s.queue[3].waypoints[0][:7], g.q_lift[:7])      # up, hand open
    assert s.queue[3].waypoints[0][7] == g.hand_open_rad
    (reason,) = s.queue[-1].args
    assert s.queue[-1].name == "attempt_failed"
    assert reason == ("slipped again after the re-grip: the fingers closed 0.122 rad "
                      "further while lifting (0.186 -> 0.064): the object moved between them")
    # The failed attempt: the place's failures count it, and its axis is avoided there.
    ctx = fixed_context(planner)
    s.queue = (s.queue[-1],)
    ctx.get_mutable_abstract_state(0).set_value(s)
    Simulator(planner, ctx).AdvanceTo(0.02)
    s = planner._get(ctx)
    a = s.mem.attempts[0]
    assert a.checked and not a.success and a.reason == reason
    assert s.mem.regions[0].failures == 1
    assert len(s.mem.regions[0].blocked) == 1
    assert np.allclose(s.mem.regions[0].blocked[0], g.closing_W)


def _handle(planner, name, *, base_goal, cur, m=None, mem=()):
    """The planner's state after its handler ``name`` ran once with the base at (and last
    sent to) ``base_goal``, ``s.cur`` = ``cur``; returns the plan it made."""
    ctx = fixed_context(planner, hand_rad=0.2, odometry=base_goal)
    s = copy.deepcopy(planner._get(ctx))
    s.queue, s.base_pose, s.cur = (), np.asarray(base_goal, float), cur
    for item in mem:
        (s.mem.items if isinstance(item, Item) else s.mem.attempts).append(item)
    saved = planner._base_goal
    planner._base_goal = np.asarray(base_goal, float)
    try:
        getattr(planner, name)(s, m)
    finally:
        planner._base_goal = saved
    return s.queue


def _scan_steps(planner, *, base_goal, scans_here):
    """The steps _h_to_scan plans for the grasp held from the home look pose."""
    return _handle(planner, "_h_to_scan", base_goal=base_goal,
                   cur=dict(grasp=grasp(planner.q_perceive_home), scans_here=scans_here))


def _after_scan(planner, *, base_goal, empty):
    scan = dict(sim_s=18.7, hand_rad=(0.2,), occupancy=None, complete=empty == 0,
                finished=True, held=True, dropped=False, empty=empty, faults=[],
                views=SHORT.num_poses)
    m = Measured(t=5.0, q=np.zeros(8), v=np.zeros(8), stamp_s=5.0,
                 odometry=np.asarray(base_goal, float), hand=np.array([0.2, 0.0]))
    return _handle(planner, "_h_scanned", base_goal=base_goal, m=m,
                   cur=dict(attempt=1, scans_here=1, scan=scan),
                   mem=(Item(attempt=1), AttemptRecord(1, (0.4, 0.05, 0.42), "g1",
                                                       success=True)))


def test_the_scan_is_taken_with_the_base_slid_along_the_table_then_home_again(planner):
    """PileConfig.scan_base_shift_m (default [0, 0.06]): the object is raised over the robot,
    the base slides 6 cm to the left, the scan starts; after it the base drives home before
    anything else (the carry is planned from home). A rescan stays where it is."""
    from kiip_drake.task.actions import PlayArm

    assert planner.pile.scan_base_shift_m == [0.0, 0.06]
    up, slide, first, then = _scan_steps(planner, base_goal=(0, 0, 0), scans_here=0)
    assert isinstance(up, PlayArm) and len(up.waypoints) == 2        # up, then in
    assert isinstance(slide, MoveBase) and np.allclose(slide.path[-1], [0.0, 0.06, 0.0])
    assert np.allclose(slide.path[0], 0.0) and len(slide.path) == 2  # a straight slide
    assert isinstance(first, PlayArm) and np.allclose(first.waypoints[0][:7], planner.scan_q0[:7])
    assert then == Then("scan")
    # After the scan: home first, then the classification.
    home, classify = _after_scan(planner, base_goal=(0, 0.06, 0), empty=0)
    assert isinstance(home, MoveBase) and np.allclose(home.path[-1], 0.0)
    assert classify == Then("classify")
    # More than half the views empty: a rescan from where the base is.
    (rescan,) = _after_scan(planner, base_goal=(0, 0.06, 0), empty=SHORT.num_poses)
    assert rescan == Then("to_scan")
    again, then = _scan_steps(planner, base_goal=(0, 0.06, 0), scans_here=1)
    assert isinstance(again, PlayArm) and len(again.waypoints) == 2 and then == Then("scan")


def test_with_no_scan_slide_the_scan_is_at_home_as_before():
    from kiip_drake.task.actions import PlayArm

    q0, _ = scan_start_q(SHORT, HsrKinematics(), 0.5)
    p = TaskPlanner(pile=PileConfig(scan_base_shift_m=[0.0, 0.0]), protocol=SHORT,
                    camera_info=camera_info_of(head_camera_config()), scan_q0=q0)
    way, then = _scan_steps(p, base_goal=(0, 0, 0), scans_here=0)
    assert isinstance(way, PlayArm) and len(way.waypoints) == 3 and then == Then("scan")
    assert _after_scan(p, base_goal=(0, 0, 0), empty=0) == (Then("classify"),)


@pytest.mark.parametrize("shift", [[0.0], [0.0, 0.2], [float("nan"), 0.0]])
def test_a_bad_scan_slide_is_named(shift):
    with pytest.raises(ValueError, match="scan_base_shift_m"):
        PileConfig(scan_base_shift_m=shift).validate()


def test_the_base_drives_to_a_side_only_if_the_home_look_shows_a_grasp_from_there(planner):
    """_base_goal_for: a tower at the table's far right corner, out of reach from home, is
    reached from a side; the same tower walled in by four taller blocks 12 mm away still has
    a side the arm reaches (the IK alone), but no grasp from there in the home look's cloud
    (the open hand would hit the walls from every side): no trip."""
    from tests.test_pile_push import box_points, scene

    tower = box_points(0.57, -0.15, 0.008, 0.008, 0.038)
    seg, view = scene(tower)
    side, pose = planner._base_goal_for(seg, [], view=view)
    assert side in ("right", "far") and np.linalg.norm(pose[:2]) > 0.1
    walls = [box_points(0.57 + dx, -0.15 + dy, hx, hy, 0.05)
             for dx, dy, hx, hy in ((0.024, 0, 0.004, 0.03), (-0.024, 0, 0.004, 0.03),
                                    (0, 0.024, 0.03, 0.004), (0, -0.024, 0.03, 0.004))]
    seg, view = scene(tower, *walls)
    assert planner._base_goal_for(seg, []) is not None
    assert planner._base_goal_for(seg, [], view=view) is None
