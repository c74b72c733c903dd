"""The simulation's truth beside the robot's actions (task.observer.TruthObserver) and its join
with the robot's memory (task.report.join_report), on hand-made inputs: the object in the hand
when the fingers open over a bin is what a placement is joined to."""

from types import SimpleNamespace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator

from kiip_drake.pile.config import PileConfig
from kiip_drake.task.memory import AttemptRecord, CarriedReport, Item, TaskMemory
from kiip_drake.task.observer import TruthObserver, TruthRecords
from kiip_drake.task.planner import TaskStatus
from kiip_drake.task.report import join_report, scan_grids

POSES = [RigidTransform([0.40 + 0.05 * i, 0.0, 0.42]) for i in range(3)]
VELS = [SpatialVelocity(np.zeros(3), np.zeros(3)) for _ in POSES]


def test_the_observer_records_what_the_hand_holds_as_it_opens_over_a_bin():
    obs = TruthObserver(status_model=TaskStatus(), body_poses_model=AbstractValue.Make(POSES),
                        body_velocities_model=AbstractValue.Make(VELS),
                        object_body_indices=[0, 1, 2], lowest_z_of=lambda i, R: -0.01,
                        pile=PileConfig(), period_s=0.1)
    ctx = obs.CreateDefaultContext()
    obs.poses_input.FixValue(ctx, POSES)
    obs.velocities_input.FixValue(ctx, VELS)
    sim = Simulator(obs, ctx)
    steps = [  # (status, held object): attempt 3 lifts object 2, scans 1, bins 0
        (TaskStatus(attempts=((3, np.array([0.5, 0.0, 0.42])),), attempts_checked=1), 2),
        (TaskStatus(attempts=((3, np.array([0.5, 0.0, 0.42])),), attempts_checked=1,
                    scanning=True, scan_index=1), 1),
        (TaskStatus(attempts=((3, np.array([0.5, 0.0, 0.42])),), attempts_checked=1,
                    released=(3, "lego/bridge")), 0),
        (TaskStatus(attempts=((3, np.array([0.5, 0.0, 0.42])),), attempts_checked=1,
                    released=(3, "lego/bridge")), -1),                 # the fingers open
    ]
    for k, (status, held) in enumerate(steps):
        obs.status_input.FixValue(ctx, status)
        obs.held_input.FixValue(ctx, [float(held)])
        sim.AdvanceTo(0.1 * (k + 1))
    r = obs.records(ctx)
    assert r.attempt_target == {3: 2} and r.attempt_held == {3: 2}
    # The reading as the release is named: not the one before it (1), nor after the fingers
    # opened (-1).
    assert r.release_held == {3: 0}
    assert r.placed_object(3) == 0 and r.placed_object(4) == -1
    assert r.scan_held == {1: 1} and r.scan_attempt == {1: 3}
    assert r.scanned_object(3) == 1 and r.scanned_object(4) == -1


def test_a_placement_is_joined_to_the_object_binned_not_the_one_first_held():
    """Pile seed 1 at ad61ff6: attempt 3 lifted an ell (object 1) with a bridge (object 0);
    the ell slipped out on the way to the scan, the bridge was scanned and binned as a
    bridge; attempt 5 picked the ell from the table and binned it."""
    m = TaskMemory()
    m.attempts = [AttemptRecord(3, (0.41, 0.08, 0.42), "g3", success=True, checked=True),
                  AttemptRecord(5, (0.49, -0.09, 0.42), "g5", success=True, checked=True)]
    grid = np.zeros((30, 30, 30), np.uint8)
    m.items = [Item(3, scans=1, predicted="lego/bridge", confidence=1.0, bin="lego/bridge",
                    outcome="placed", grid=grid),
               Item(5, scans=1, predicted="lego/ell", confidence=1.0, bin="lego/ell",
                    outcome="placed", grid=grid)]
    objects = [SimpleNamespace(name=f"obj{i}", label=lab)
               for i, lab in enumerate(("lego/bridge", "lego/ell", "lego/tower"))]
    final = dict(final_locations=["bin:lego/bridge", "bin:lego/ell", "table"],
                 final_xyz=np.zeros((3, 3)))
    truth = TruthRecords(attempt_target={3: 1, 5: 1}, attempt_held={3: 1, 5: 1},
                         release_held={3: 0, 5: 1})
    records, attempts = join_report(m, truth, objects, **final)
    assert [(r.outcome, r.bin, r.predicted) for r in records] == [
        ("placed", "lego/bridge", "lego/bridge"), ("placed", "lego/ell", "lego/ell"),
        ("left", "", "")]
    assert [a.held_truth for a in attempts] == [1, 1]   # the lift's own check is unchanged
    assert [g["true_label"] for g in scan_grids(m, truth, objects)] == ["lego/bridge",
                                                                        "lego/ell"]
    # A grid's label is what the hand held as its scan began: here attempt 3 scanned the
    # tower (object 2), whatever it lifted or binned.
    scanned = TruthRecords(attempt_target={3: 1, 5: 1}, attempt_held={3: 1, 5: 1},
                           release_held={3: 0, 5: 1}, scan_held={4: 2, 6: 1},
                           scan_attempt={4: 3, 6: 5})
    assert [g["true_label"] for g in scan_grids(m, scanned, objects)] == ["lego/tower",
                                                                          "lego/ell"]
    # Joined by the first-held object (as before), the bridge's placement went to the ell
    # and the bridge was "left" while in its bin.
    truth = TruthRecords(attempt_target={3: 1, 5: 1}, attempt_held={3: 1, 5: 1})
    records, _ = join_report(m, truth, objects, **final)
    assert records[0].outcome == "left"
    # Nothing squeezed as the fingers opened (-1): the held object at the lift decides.
    truth = TruthRecords(attempt_target={3: 1, 5: 1}, attempt_held={3: 0, 5: 1},
                         release_held={3: -1, 5: 1})
    records, _ = join_report(m, truth, objects, **final)
    assert records[0].outcome == "placed" and records[0].bin == "lego/bridge"


def test_a_carried_report_skips_the_object_binned_not_the_one_first_held():
    """Attempt 3 closed on object 0 and lifted object 1 with it; object 1 became the squeezed
    one and was binned, object 0 rode along into the bin. The carried report (at object 0's
    place in the look before the pick) names object 0: the exclusion is of what was binned."""
    m = TaskMemory()
    m.attempts = [AttemptRecord(3, (0.40, 0.0, 0.42), "g3", success=True, checked=True)]
    m.items = [Item(3, scans=1, predicted="lego/ell", confidence=1.0, bin="lego/ell",
                    outcome="placed")]
    look = np.array([[0.40, 0.0, 0.42], [0.43, 0.02, 0.42], [0.55, 0.10, 0.43]])
    m.carried = [CarriedReport(np.array([0.40, 0.0, 0.42]), 40, 3, 7, "lego/ell")]
    objects = [SimpleNamespace(name=f"obj{i}", label=lab)
               for i, lab in enumerate(("lego/tower", "lego/ell", "lego/cross"))]
    final = dict(final_locations=["bin:lego/ell", "bin:lego/ell", "table"],
                 final_xyz=np.zeros((3, 3)))
    truth = TruthRecords(attempt_target={3: 0}, attempt_held={3: 0}, release_held={3: 1},
                         look_positions={7: look})
    records, _ = join_report(m, truth, objects, **final)
    assert [(r.outcome, r.bin) for r in records] == [
        ("carried", "lego/ell"), ("placed", "lego/ell"), ("left", "")]
    # An object a later attempt lifted (object 2 by attempt 4, squeezed only as it was
    # released over the cross bin, and bounced out onto the floor: misplaced) was not carried
    # along earlier: a claim near it is not joined to it.
    m.attempts.append(AttemptRecord(4, (0.55, 0.10, 0.43), "g4", success=True, checked=True))
    m.items.append(Item(4, scans=1, predicted="lego/cross", confidence=1.0, bin="lego/cross",
                        outcome="misplaced"))
    m.carried = [CarriedReport(np.array([0.55, 0.10, 0.43]), 40, 3, 7, "lego/ell")]
    truth = TruthRecords(attempt_target={3: 0, 4: 2}, attempt_held={3: 0, 4: -1},
                         release_held={3: 1, 4: 2}, look_positions={7: look})
    records, _ = join_report(m, truth, objects, final_locations=[
        "bin:lego/ell", "bin:lego/ell", "floor"], final_xyz=np.zeros((3, 3)))
    assert [(r.outcome, r.bin) for r in records] == [
        ("left", ""), ("placed", "lego/ell"), ("knocked_off", "lego/cross")]


def test_an_object_dropped_at_its_scan_and_seen_in_a_bin_is_reported_there():
    """Pile seed 258 at 270d193: attempt 2's bridge slipped out at the scan's first pose and
    fell into the discard bin; the look at the bins after the next placement saw it there
    (decisions.bins_with_a_dropped_object) and the planner marked the item fell_into_bin.
    The report has it in that bin, which the truth check accepts; as dropped it did not."""
    from kiip_drake.task.report import FELL_INTO_BIN, IN_BIN_OUTCOMES, truth_disagreements
    m = TaskMemory()
    m.attempts = [AttemptRecord(2, (0.30, 0.08, 0.42), "g2", success=True, checked=True),
                  AttemptRecord(3, (0.40, 0.04, 0.42), "g3", success=True, checked=True)]
    m.items = [Item(2, scans=1, bin="discard", outcome=FELL_INTO_BIN),
               Item(3, scans=1, predicted="lego/cross", confidence=1.0, bin="lego/cross",
                    outcome="placed")]
    objects = [SimpleNamespace(name=f"obj{i}", label=lab)
               for i, lab in enumerate(("lego/bridge", "lego/cross"))]
    truth = TruthRecords(attempt_target={2: 0, 3: 1}, attempt_held={2: 0, 3: 1},
                         release_held={3: 1})
    final = dict(final_locations=["bin:discard", "bin:lego/cross"], final_xyz=np.zeros((2, 3)))
    records, attempts = join_report(m, truth, objects, **final)
    assert [(r.outcome, r.bin) for r in records] == [(FELL_INTO_BIN, "discard"),
                                                     ("placed", "lego/cross")]
    assert FELL_INTO_BIN in IN_BIN_OUTCOMES

    def doc(recs):
        return {"objects": [dict(name=r.name, outcome=r.outcome, bin=r.bin,
                                 final_location=r.final_location) for r in recs],
                "attempts": [dict(index=a.index, success=a.success, held_truth=a.held_truth)
                             for a in attempts]}

    assert truth_disagreements(doc(records)) == []
    m.items[0] = Item(2, scans=1, outcome="dropped")            # before: reported dropped
    records, _ = join_report(m, truth, objects, **final)
    assert truth_disagreements(doc(records)) == ["obj0: reported dropped, truth bin:discard"]
    # It was the re-grasp of a set-down object (attempt 1, unsure at 0.68): that answer is
    # what the report keeps, as the lost pick's scan was never classified.
    m.attempts.insert(0, AttemptRecord(1, (0.30, 0.08, 0.42), "g1", success=True,
                                       checked=True))
    m.items = [Item(1, scans=1, predicted="lego/ell", confidence=0.68, outcome="set_down"),
               Item(2, scans=1, bin="discard", outcome=FELL_INTO_BIN, regrasp_of=1),
               m.items[1]]
    truth = TruthRecords(attempt_target={1: 0, 2: 0, 3: 1}, attempt_held={1: 0, 2: 0, 3: 1},
                         release_held={3: 1})
    records, attempts = join_report(m, truth, objects, **final)
    r = records[0]
    assert (r.outcome, r.bin, r.predicted, r.confidence) == (FELL_INTO_BIN, "discard",
                                                              "lego/ell", 0.68)
    assert truth_disagreements(doc(records)) == []
