"""The episode report: what the robot did (attempts, scans, where it put things) joined with the
simulator's ground truth (what each grasp really held, where each object really ended), and the
check of one against the other (``truth_disagreements``).

The robot's side (``task.planner``) knows objects only as what it picked: its ``Item`` records
(one per object lifted) and its sightings. The join to the true objects is made here, after the
episode, from the sim-only ``task.observer.TruthObserver``'s records; nothing here feeds a
decision.
"""

from __future__ import annotations

import dataclasses as dc
import math
import sys

import numpy as np

# Dropped during a scan, then seen in a bin where nothing was being placed
# (``decisions.bins_with_a_dropped_object``): in that bin, by no intent of the robot's.
FELL_INTO_BIN = "fell_into_bin"
# Outcomes that put the object in the bin the report names.
IN_BIN_OUTCOMES = ("placed", "unscanned", "carried", FELL_INTO_BIN)
# A pick's outcomes when the object left the hand during its scan: that scan was never
# classified, so what the object was taken for before (a set-down's answer) stands.
LOST_AT_SCAN = ("dropped", FELL_INTO_BIN)
# Let go over the bin the report names, but the look at the bins saw too little new there
# and the look at the floor nothing new: in that bin, or somewhere the robot cannot see
# (pile seed 8 at 9afc7ce: an ell that bounced out behind the table, hidden from the head by
# the table top, was reported placed).
UNCONFIRMED = "unconfirmed"
# A true object is matched to a robot-side position when its origin is within this, m (or,
# where the truth has the object's pose, its surface: ``nearest_object``).
MATCH_RADIUS_M = 0.06
# Spacing of the surface points an object's distance is measured to, m.
_SURFACE_SPACING_M = 0.004


@dc.dataclass
class Attempt:
    index: int
    target_truth: int          # object the grasp was aimed at (ground truth), -1 if none
    held_truth: int            # object in the hand after the lift (ground truth), -1 if none
    success: bool              # the robot believes it holds an object after lifting
    reason: str
    grasp: str
    hand_after_close_rad: float
    hand_after_lift_rad: float
    purpose: str = ""          # the robot's reason for the attempt beyond a pick (a re-grasp)
    regrip: str = ""           # why it gripped again after the first lift (a slip), or ""
    # The hand's angle during each of the attempt's scans (a list per scan, samples
    # task.memory.SCAN_HAND_SAMPLE_S apart), rad.
    scan_hand_rad: list = dc.field(default_factory=list)
    # The classifier's answer after each view of each scan (a list per scan of [views, label,
    # confidence, unknown, occupied voxels]): ``benchmarks.scan_views`` reads it.
    scan_view_answers: list = dc.field(default_factory=list)


@dc.dataclass
class ObjectRecord:
    index: int
    name: str
    true_label: str
    predicted: str = ""
    confidence: float = float("nan")
    unknown: bool = False
    attempts: int = 0
    # Times the robot set it down on the table to pick it up again another way.
    regrasps: int = 0
    # Times the robot pushed it (pile.push) because it could not grasp it where it lay.
    pushes: int = 0
    scans: int = 0
    scan_sim_s: float = 0.0
    scan_wall_s: float = 0.0
    bin: str = ""
    # placed | unscanned | carried (all three: seen in ``bin``; carried: it left the pile
    # with another object's pick, unscanned) | unconfirmed (UNCONFIRMED: perhaps in ``bin``)
    # | misplaced (dropped over a bin but not seen in one) | knocked_off | given_up | dropped
    # | fell_into_bin (FELL_INTO_BIN: dropped at its scan, then seen in ``bin``) | left
    outcome: str = "left"
    final_location: str = ""   # ground truth at the end: bin:<label> | table | floor | hand
    final_xyz_m: list = dc.field(default_factory=list)   # ground truth: its origin in W at the end
    # The robot's reason for a discard (decisions.discard_reason) or a give-up, "" otherwise.
    why: str = ""


@dc.dataclass
class EpisodeResult:
    scenario: str
    seed: int
    objects: list
    attempts: list
    events: list
    pile_settled: bool
    pile_sim_s: float
    sim_time_s: float
    wall_time_s: float
    stability: dict
    # Where the wall time went (``task.profile``): {phase: seconds}.
    profile: dict = dc.field(default_factory=dict)
    # The classified grids with their truth (``scan_grids``; simulation only; not in the JSON).
    scans: list = dc.field(default_factory=list, repr=False)
    # The pushes (``push_reports``): the robot's record, with the truth in simulation.
    pushes: list = dc.field(default_factory=list)

    def totals(self) -> dict:
        n_att = len(self.attempts)
        ok = sum(a.success for a in self.attempts)
        placed = [o for o in self.objects if o.outcome == "placed"]
        regrasps = sum(o.regrasps for o in self.objects)
        correct = sum(o.predicted == o.true_label for o in placed)
        own_bin = sum(o.final_location == f"bin:{o.true_label}" for o in self.objects)
        return dict(objects=len(self.objects), cleared=sum(o.final_location.startswith("bin:")
                                                           for o in self.objects),
                    placed=len(placed), correct=correct, own_bin=own_bin, attempts=n_att,
                    regrasps=regrasps, pushes=len(self.pushes),
                    successful_attempts=ok,
                    grasp_success_rate=(ok / n_att) if n_att else float("nan"),
                    accuracy=(correct / len(placed)) if placed else float("nan"),
                    sim_time_s=self.sim_time_s, wall_time_s=self.wall_time_s)

    def to_json(self) -> dict:
        return dict(scenario=self.scenario, seed=self.seed,
                    objects=[dc.asdict(o) for o in self.objects],
                    attempts=[dc.asdict(a) for a in self.attempts], events=self.events,
                    pile=dict(settled=self.pile_settled, sim_s=self.pile_sim_s),
                    pushes=self.pushes, stability=self.stability, profile=self.profile,
                    totals=self.totals())


def hand_samples(scans) -> list:
    """An attempt's per-scan hand samples (``AttemptRecord.scan_hand_rad``) for the JSON."""
    return [[round(float(h), 5) for h in scan] for scan in scans]


def view_answers(scans) -> list:
    """An attempt's per-scan, per-view answers (``AttemptRecord.scan_view_answers``) for the
    JSON."""
    return [[[int(a[0]), str(a[1]), float(a[2]), bool(a[3]), *map(int, a[4:])] for a in scan]
            for scan in scans]


def truth_disagreements(doc: dict) -> list[str]:
    """Where an episode report (``EpisodeResult.to_json()``, or its JSON read back) disagrees
    with the simulator's ground truth: an object reported in a bin that is elsewhere, one
    reported knocked off that is not on the floor, one reported unconfirmed in a bin that is
    neither there nor on the floor, one in a bin the report does not know of,
    one still in the hand, an attempt reported lifted that held nothing (or the reverse)."""
    bad = []
    for o in doc["objects"]:
        loc, out = o["final_location"], o["outcome"]
        if out in IN_BIN_OUTCOMES and loc != f"bin:{o['bin']}":
            bad.append(f"{o['name']}: reported {out} in bin {o['bin']!r}, truth {loc}")
        if out == "knocked_off" and loc != "floor":
            bad.append(f"{o['name']}: reported knocked off, truth {loc}")
        if out == UNCONFIRMED and loc not in (f"bin:{o['bin']}", "floor"):
            bad.append(f"{o['name']}: reported {out} in bin {o['bin']!r}, truth {loc}")
        if (out not in IN_BIN_OUTCOMES and loc.startswith("bin:")
                and not (out == UNCONFIRMED and loc == f"bin:{o['bin']}")):
            bad.append(f"{o['name']}: reported {out}, truth {loc}")
        if loc == "hand":
            bad.append(f"{o['name']}: still in the hand at the end")
    for a in doc["attempts"]:
        if a["success"] != (a["held_truth"] >= 0):
            bad.append(f"attempt {a['index']}: reported success={a['success']}, truth "
                       f"held {a['held_truth']}")
    return bad


def nearest_truth(positions, p_W, *, exclude=(), radius_m: float = MATCH_RADIUS_M) -> int:
    """Index of the true object origin (``positions`` (N, 3)) nearest ``p_W`` within
    ``radius_m``, skipping ``exclude``; -1 if none."""
    if positions is None or not len(positions):
        return -1
    return _nearest(np.linalg.norm(np.asarray(positions) - np.asarray(p_W), axis=1), exclude,
                    radius_m)


def _nearest(d, exclude, radius_m: float) -> int:
    """Index of the smallest of the distances ``d`` below ``radius_m``, skipping ``exclude``;
    -1 if none."""
    d = np.array(d, float)
    for i in exclude:
        if 0 <= i < len(d):
            d[i] = np.inf
    k = int(np.argmin(d)) if len(d) else -1
    return k if k >= 0 and d[k] < radius_m else -1


# Surface samples per model, keyed by id() while the entry holds the model (ObjectModel is
# not hashable; two models may share a spec).
_SURFACE_O: dict = {}


def _surface_O(model) -> np.ndarray:
    entry = _SURFACE_O.get(id(model))
    if entry is None or entry[0] is not model:
        entry = _SURFACE_O[id(model)] = (
            model, np.asarray(model.sample_surface_O(_SURFACE_SPACING_M)))
    return entry[1]


def _distance_O(model, p_O) -> float:
    """From a point in O to the object: 0 inside it, else to the nearest surface sample."""
    if model.contains_O(p_O[None])[0]:
        return 0.0
    return float(np.min(np.linalg.norm(_surface_O(model) - p_O, axis=1)))


def nearest_object(truth, look: int, objects, p_W, *, exclude=(),
                   radius_m: float = MATCH_RADIUS_M) -> int:
    """Index of the true object nearest ``p_W`` at look ``look`` within ``radius_m``,
    skipping ``exclude``; -1 if none, or if the truth has no record of that look.

    With the objects' orientations at the look (``truth.look_rotations``) and their models,
    the distance is to the object (0 inside it, else to its surface). A robot-side position
    is a point of what the camera saw of an object (the centre of the voxels that vanished
    with a pick, a segment's centre), and an object's origin may lie far from it: seed 72's
    carried ell, whose origin is at one end of the L (an origin 6 cm away matched nothing).
    Without them, the origin's distance (``nearest_truth``). Only the poses at the look
    decide, never where the objects ended, so the join cannot be made to agree with the
    final truth it is checked against."""
    positions = truth.look_positions.get(look)
    rotations = truth.look_rotations.get(look)
    models = [getattr(o, "model", None) for o in objects]
    if positions is None or rotations is None or any(m is None for m in models):
        return nearest_truth(positions, p_W, exclude=exclude, radius_m=radius_m)
    return _nearest([_distance_O(m, np.asarray(R).T @ (np.asarray(p_W) - np.asarray(p)))
                     for m, p, R in zip(models, positions, rotations)], exclude, radius_m)


# Outcomes a later robot-side finding may overwrite (an object given up on may be found on the
# floor, one that was dropped may turn up carried into a bin, ...).
_OPEN = ("left", "dropped", "given_up", "misplaced", UNCONFIRMED)


def scan_grids(memory, truth, objects) -> list[dict]:
    """The grids the robot classified in a simulated episode, joined with the truth: one dict
    per lifted item that was classified, {attempt, object (index), true_label, predicted,
    confidence, unknown, occupancy}, the object the one in the hand as the item's last scan
    began (else ``placed_object``'s); true_label "" when the truth does not know what the
    attempt held. The robot's pile scans, for evaluating classifiers offline
    (``benchmarks.pile --save-scans``)."""
    out = []
    for item in memory.items:
        if item.grid is None:
            continue
        i = truth.scanned_object(item.attempt)
        i = i if i >= 0 else truth.placed_object(item.attempt)
        out.append(dict(attempt=item.attempt, object=i,
                        true_label=objects[i].label if i >= 0 else "",
                        predicted=item.predicted, confidence=float(item.confidence),
                        unknown=bool(item.unknown), occupancy=np.asarray(item.grid, np.uint8)))
    return out


def join_report(memory, truth, objects, *, final_locations, final_xyz) -> tuple[list, list]:
    """(ObjectRecords, Attempts) of an episode: the robot's ``memory``
    (``task.memory.TaskMemory``) joined with the observer's ``truth`` (``TruthRecords``) over
    the scene's ``objects`` (SceneObjects), and the final ground truth per object."""
    records = [ObjectRecord(i, o.name, o.label) for i, o in enumerate(objects)]
    attempts = []
    for a in memory.attempts:
        target = truth.attempt_target.get(a.index, -1)
        held = truth.attempt_held.get(a.index, -1)
        attempts.append(Attempt(a.index, target, held, a.success, a.reason, a.grasp,
                                a.hand_after_close_rad, a.hand_after_lift_rad, a.purpose,
                                a.regrip, hand_samples(a.scan_hand_rad),
                                view_answers(a.scan_view_answers)))
        if target >= 0:
            records[target].attempts += 1
    for g in memory.given_up:
        i = truth.attempt_target.get(g.attempt, -1) if g.attempt >= 0 else -1
        if i < 0:
            i = nearest_object(truth, g.look, objects, g.p_W)
        if i >= 0 and records[i].outcome == "left":
            records[i].outcome, records[i].why = "given_up", g.why
    for item in memory.items:
        i = truth.placed_object(item.attempt)
        if i < 0:
            continue
        r = records[i]
        r.scans += item.scans
        r.scan_sim_s += item.scan_sim_s
        r.scan_wall_s += item.scan_wall_s
        if item.outcome in LOST_AT_SCAN:
            r.outcome = item.outcome
            if item.outcome == FELL_INTO_BIN:
                r.bin = item.bin
            continue
        if item.outcome == "set_down":
            # On the table to be picked again: what the later pick finds decides the rest.
            r.regrasps += 1
            r.predicted, r.confidence, r.unknown = item.predicted, item.confidence, item.unknown
            r.why = item.why
            continue
        r.predicted, r.confidence, r.unknown = item.predicted, item.confidence, item.unknown
        r.bin, r.outcome, r.why = item.bin, item.outcome, item.why
    # What the robot saw on the floor first: a sighting is an observation of where an object
    # is, a carried report an inference from what vanished from the pile (seed 8: the ell
    # that bounced out of its bin was also taken for an object carried along earlier).
    for f in memory.floor_sightings:
        i = nearest_truth(final_xyz, f.p_W)
        if i >= 0 and records[i].outcome in _OPEN:
            records[i].outcome = "knocked_off"
    # A carried report names an object the robot did not pick itself: the nearest of those
    # its other records leave unaccounted for (seed 72: the pile's change the robot saw after
    # pick 1 was a tower's top, which it picked and placed later; the ell that went along,
    # 4 cm from there, was not matched and was reported left while in its bin).
    # Nor one that a later attempt lifted from the table (seed 8 at ecb5569: a claim at pick 2
    # was joined to the ell picked at attempt 4 and dropped during its scan, as "carried").
    for c in memory.carried:
        held = truth.placed_object(c.attempt)
        done = tuple(k for k, r in enumerate(records) if r.outcome not in _OPEN)
        later = tuple(i for a in memory.attempts if a.index > c.attempt
                      for i in (truth.attempt_held.get(a.index, -1),
                                truth.release_held.get(a.index, -1)))
        i = nearest_object(truth, c.look, objects, c.p_W, exclude=(held,) + done + later)
        if i >= 0 and records[i].outcome in _OPEN:
            records[i].outcome = "carried" if c.bin else "misplaced"
            records[i].bin = c.bin or ""
    for r in records:
        r.final_location = final_locations[r.index]
        r.final_xyz_m = [float(v) for v in final_xyz[r.index]]
        if r.final_location == "floor" and r.outcome in ("left", "dropped", "misplaced"):
            r.outcome = "knocked_off"
    return records, attempts


def push_reports(memory, truth=None, records=()) -> list[dict]:
    """One dict per push in the robot's ``memory``: its index, the pushed object's x, y, the
    direction, the distance and why (robot side); with the observer's ``truth``
    (``TruthRecords``, simulation) also the object it moved (index, -1: none near), how far
    that object went (m; NaN before the fingers were lifted away) and how far the others did,
    and each pushed object's ``ObjectRecord.pushes`` in ``records`` is counted."""
    out = []
    for p in memory.pushes:
        d = dict(index=p.index, object_xy=[float(v) for v in p.object_xy],
                 direction=[float(v) for v in p.direction_W], distance_m=float(p.distance_m),
                 why=p.why, attempts_before=p.attempts_before)
        if truth is not None:
            i = truth.push_target.get(p.index, -1)
            before, after = truth.push_before.get(p.index), truth.push_after.get(p.index)
            known = after if before is None else before
            moved = (np.full(0 if known is None else len(known), np.nan)
                     if before is None or after is None
                     else np.linalg.norm(np.asarray(after) - np.asarray(before), axis=1))
            d.update(object=int(i),
                     moved_m=float(moved[i]) if 0 <= i < len(moved) else float("nan"),
                     others_moved_m=float(np.max(np.delete(moved, i), initial=0.0))
                     if 0 <= i < len(moved) else float("nan"))
            if 0 <= i < len(records):
                records[i].pushes += 1
        out.append(d)
    return out


def print_table(result, stream=None):
    out = stream or sys.stdout
    print(f"\n{'object':<8}{'true label':<16}{'predicted':<16}{'conf':>6}{'attempts':>9}"
          f"{'re-grasps':>10}{'pushes':>7}{'scan robot s':>13}{'scan wall s':>12}  outcome (ground truth)",
          file=out)
    for o in result.objects:
        conf = "" if math.isnan(o.confidence) else f"{o.confidence:.2f}"
        pred = (o.predicted + ("?" if o.unknown else "")) or "-"
        print(f"{o.name:<8}{o.true_label:<16}{pred:<16}{conf:>6}{o.attempts:>9}"
              f"{o.regrasps:>10}{o.pushes:>7}{o.scan_sim_s:>13.1f}{o.scan_wall_s:>12.1f}  {o.outcome} "
              f"({o.final_location}){': ' + o.why if o.why else ''}", file=out)
    t = result.totals()
    rate = "n/a" if math.isnan(t["grasp_success_rate"]) else f"{t['grasp_success_rate']:.0%}"
    acc = "n/a" if math.isnan(t["accuracy"]) else f"{t['accuracy']:.0%}"
    print(f"\ntotals: {t['cleared']}/{t['objects']} objects in bins, {t['correct']}/"
          f"{t['placed']} classified correctly ({acc}), grasp attempts {t['attempts']} of "
          f"which {t['successful_attempts']} lifted an object ({rate}); "
          f"{t['sim_time_s']:.0f} s robot time in {t['wall_time_s']:.0f} s wall", file=out)
