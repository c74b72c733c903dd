"""What the robot remembers during a pile episode: its attempts, the objects it lifted
(``Item``), places it gave up on, what it saw on the floor and in the bins, and the event log.

Only robot-side data goes in here (measured signals and what the planner decided). The
TaskPlanner keeps a ``TaskMemory`` in its abstract state; Drake copies abstract state on every
event, so ``__deepcopy__`` copies the containers only: their elements are never changed in
place (records are replaced with ``dc.replace``; arrays and sets are replaced, not mutated).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np


@dc.dataclass(frozen=True)
class AttemptRecord:
    index: int
    p_W: tuple                  # the grasp's pad centre, m
    grasp: str
    success: bool = False
    reason: str = ""
    hand_after_close_rad: float = 0.0
    hand_after_lift_rad: float = 0.0
    checked: bool = False       # the outcome after the lift (or the failure) is known
    purpose: str = ""           # e.g. "re-grasp of attempt 3 (unsure: ...)"; "" for a pick
    # Why the object was set back down and gripped again right after the first lift (the
    # grip looked like slipping, decisions.slipping), "" when it was not.
    regrip: str = ""
    # The hand's measured angle during each of this attempt's scans (a tuple per scan), rad,
    # every SCAN_HAND_SAMPLE_S of robot time: how the grip held while the wrist turned
    # (benchmarks.evidence reads it).
    scan_hand_rad: tuple = ()
    # The classifier's answer after each view of each scan (a tuple per scan of (views, label,
    # confidence, unknown, occupied voxels)): what a scan stopped after fewer views would have
    # decided (benchmarks.scan_views reads it).
    scan_view_answers: tuple = ()


# How often the hand's angle is kept during a scan, s.
SCAN_HAND_SAMPLE_S = 0.25


@dc.dataclass(frozen=True)
class Item:
    """An object the robot lifted (its attempt ``attempt``) and what became of it."""

    attempt: int
    scans: int = 0
    scan_sim_s: float = 0.0
    scan_wall_s: float = 0.0
    predicted: str = ""
    confidence: float = float("nan")
    unknown: bool = False
    bin: str = ""
    # Why it went to the discard bin (decisions.discard_reason), "" otherwise.
    why: str = ""
    # placed | unscanned | misplaced | dropped | fell_into_bin (dropped, then seen in a bin) |
    # set_down (on the table, to be re-grasped) | carrying (still in hand)
    outcome: str = "carrying"
    # The grid the classifier judged ((n, n, n) uint8), None before: the robot's own scan of
    # the item, kept for learning and evaluation (``task.report.scan_grids``).
    grid: np.ndarray | None = None
    # The attempt that lifted the same object before it was set down to be re-grasped, -1.
    regrasp_of: int = -1


@dc.dataclass(frozen=True)
class SetDown:
    """An object set down on the table at ``p_W`` (attempt ``attempt`` held it) to be picked
    up again another way: why, the answer so far (label, confidence, unknown), how many
    times this object has been set down (1 for the first), and the hand's closing axis as it
    let go (the way it was held; the re-grasp prefers another)."""

    p_W: np.ndarray
    attempt: int
    why: str
    answer: tuple
    regrasps: int = 1
    closing_W: np.ndarray = dc.field(default_factory=lambda: np.zeros(3))  # the hand's y_G


@dc.dataclass(frozen=True)
class PushRecord:
    """A push (``pile.push``): the object's centre (x, y) before it, the direction and the
    distance, why the robot pushed, and how many grasp attempts came before it."""

    index: int
    object_xy: tuple
    direction_W: tuple
    distance_m: float
    why: str
    attempts_before: int
    done: bool = False          # the fingers have been lifted away after it


@dc.dataclass(frozen=True)
class GiveUp:
    p_W: np.ndarray
    look: int                   # the look it was seen in
    attempt: int = -1           # the last attempt at it, if any
    why: str = ""               # why the robot gave up on it
    picked_before: int = 0      # objects the robot had lifted or pushed by then


@dc.dataclass(frozen=True)
class FloorSighting:
    p_W: np.ndarray
    why: str


@dc.dataclass(frozen=True)
class CarriedReport:
    """Part of the pile gone with attempt ``attempt``'s pick (seen in look ``look`` before it)
    and seen nowhere else: it went along into ``bin`` ("" when the bin is unknown)."""

    p_W: np.ndarray
    voxels: int
    attempt: int
    look: int
    bin: str


@dc.dataclass(frozen=True)
class Region:
    """A place on the table the robot tries to pick from: failures there, the grasps tried
    (pad centre, closing axis) so as not to repeat them, and the axes that were blocked."""

    xy: np.ndarray
    failures: int = 0
    tried: tuple = ()
    # Closing axes (W) of attempts here whose fingers were blocked (came down on something):
    # the next candidates close along another axis first.
    blocked: tuple = ()
    # Directions (W) the object here was pushed in, and whether the next choice here is a push
    # (the grasp attempts here ran out).
    pushed: tuple = ()
    push_due: bool = False


@dc.dataclass
class TaskMemory:
    events: list = dc.field(default_factory=list)
    attempts: list = dc.field(default_factory=list)          # AttemptRecord
    items: list = dc.field(default_factory=list)             # Item
    given_up: list = dc.field(default_factory=list)          # GiveUp
    floor_sightings: list = dc.field(default_factory=list)   # FloorSighting
    carried: list = dc.field(default_factory=list)           # CarriedReport
    regions: list = dc.field(default_factory=list)           # Region
    ignore_boxes: list = dc.field(default_factory=list)      # (lo, hi) world boxes
    bin_seen: dict = dc.field(default_factory=dict)          # bin label -> frozenset of voxels
    home_look: dict = dc.field(default_factory=dict)         # objects_W, look index
    base_moves: list = dc.field(default_factory=list)        # (xy, side) tried
    retry_rounds: int = 0                                    # given-up objects looked at again
    retry_look: int = 0                                      # the home look of the last retry
    set_downs: list = dc.field(default_factory=list)         # SetDown
    pushes: list = dc.field(default_factory=list)            # PushRecord
    regrasp_pending: SetDown | None = None                   # set down, not yet picked again
    # Attempts whose object was dropped during its scan since the last look at the bins and
    # not seen since (decisions.bins_with_a_dropped_object): a later look at the bins saw
    # the bins as they were then, so older drops cannot be what it finds new.
    drops_unseen: list = dc.field(default_factory=list)
    scan_sim_total_s: float = 0.0

    def __deepcopy__(self, memo):
        return TaskMemory(**{f.name: _copy_container(getattr(self, f.name))
                             for f in dc.fields(self)})

    # --- records ------------------------------------------------------------------------
    def attempt(self, index: int) -> AttemptRecord:
        return self.attempts[index - 1]

    def update_attempt(self, index: int, **changes) -> None:
        self.attempts[index - 1] = dc.replace(self.attempts[index - 1], **changes)

    def item_index(self, attempt: int) -> int:
        for k, it in enumerate(self.items):
            if it.attempt == attempt:
                return k
        raise KeyError(f"no item lifted by attempt {attempt}")

    def update_item(self, attempt: int, **changes) -> None:
        k = self.item_index(attempt)
        self.items[k] = dc.replace(self.items[k], **changes)

    def changes(self) -> int:
        """How many times the robot changed the pile on purpose: objects lifted and pushes."""
        return len(self.items) + len(self.pushes)

    def region_of(self, xy, radius_m: float = 0.025) -> int:
        """Index of the region nearest ``xy`` within ``radius_m`` of it, moved to ``xy`` (a new
        one if none). The record follows its object: fingers that come down on an object
        shove it, and pile seed 2 at d7ef9f5 had a pyramid blocked seven times running, each
        attempt shoving it 1 cm on, so that after three the place was more than 2.5 cm from
        where its record was kept; every later attempt started a new record, and the push
        due after three failures never came."""
        xy = np.asarray(xy, float)
        d = [np.linalg.norm(r.xy - xy) for r in self.regions]
        if d and min(d) < radius_m:
            k = int(np.argmin(d))
            self.regions[k] = dc.replace(self.regions[k], xy=xy)
            return k
        self.regions.append(Region(xy))
        return len(self.regions) - 1


def _copy_container(v):
    if isinstance(v, list):
        return list(v)
    if isinstance(v, dict):
        return dict(v)
    return v
