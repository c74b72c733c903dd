# No `from __future__ import annotations`: Drake's yaml_load_typed needs real types.
"""``PileConfig``: the ``pile:`` section of a scenario (table, drop region, bins, attempts).

World frame W = the robot's base_link at the start (the base stays at the origin): +x ahead of
the robot, +y to its left, +z up. Units are in the field names.

```yaml
pile:
  num_objects: 5                 # 0: all the scenario's objects (one of each)
  table_center_m: [0.45, 0.06]   # x, y of the table top's centre
  table_size_m: [0.46, 0.52]     # x, y extents
  table_height_m: 0.40           # height of the table top
  drop_center_m: [0.43, 0.06]    # x, y: where the pile is dropped
  drop_spread_m: 0.02            # each drop lands within +-this of the centre (x and y)
  bins:                          # one per class label, plus the discard bin
    - {label: lego/tower, center_m: [0.24, 0.24]}
  max_attempts_per_object: 3
```
"""

import dataclasses as dc
import math

DISCARD = "discard"


@dc.dataclass
class BinConfig:
    """An open box on the table: ``label`` is the class it collects (``discard``: unknown or
    unsure objects). ``center_m`` is its centre x, y on the table top."""

    label: str = DISCARD
    center_m: list[float] = dc.field(default_factory=lambda: [0.3, 0.24])
    inner_size_m: list[float] = dc.field(default_factory=lambda: [0.07, 0.10])
    wall_height_m: float = 0.04
    wall_thickness_m: float = 0.004


def _default_bins():
    """The five LEGO classes on the robot's left (each holds two or three of the objects), the
    discard bin on its right, large enough for a whole pile of unknown objects (all within the
    arm's reach from the home base pose)."""
    labels = ["lego/tower", "lego/pyramid", "lego/ell", "lego/cross", "lego/bridge"]
    return [BinConfig(label=lab, center_m=[0.26 + 0.075 * i, 0.245],
                      inner_size_m=[0.066, 0.10]) for i, lab in enumerate(labels)] + [
        BinConfig(label=DISCARD, center_m=[0.335, -0.115], inner_size_m=[0.15, 0.11])]


@dc.dataclass
class PileConfig:
    """A pile-clearing episode in dynamic fidelity (see the module docstring)."""

    fidelity: str = "dynamic"
    num_objects: int = 0
    table_center_m: list[float] = dc.field(default_factory=lambda: [0.45, 0.06])
    table_size_m: list[float] = dc.field(default_factory=lambda: [0.46, 0.52])
    table_height_m: float = 0.40
    table_thickness_m: float = 0.03
    drop_center_m: list[float] = dc.field(default_factory=lambda: [0.43, 0.06])
    drop_spread_m: float = 0.02
    # Each object is released this far above the current top of the pile, then settles.
    drop_height_m: float = 0.03
    settle_time_s: float = 0.6
    # The pile counts as settled when every object is slower than these.
    settle_speed_m_s: float = 0.005
    settle_spin_rad_s: float = 0.2
    bins: list[BinConfig] = dc.field(default_factory=_default_bins)
    # A class's bin is used when the classifier is at least this confident and not "unknown".
    min_confidence: float = 0.5
    max_attempts_per_object: int = 3
    # Re-grasp: an object the classifier is unsure of (confidence below this) or finds
    # unlike every known class is set down on a free spot of the table and picked up again
    # another way, up to ``max_regrasps_per_object`` times; the scans' answers are then fused
    # (task.decisions.fused_answer). 0 (or max 0) turns it off.
    regrasp_below_confidence: float = 0.8
    max_regrasps_per_object: int = 1
    # A grid larger than this (the diagonal of its occupied voxels' box, task.decisions
    # .grid_extent_m) holds more than one object: they are set down to come apart, and the
    # first scan's answer is not used (0: no limit). The default is for the LEGO structures:
    # of 94 labelled pile scans (benchmarks.pile seeds 0-9, 20-29) 89 span at most 79 mm (the
    # kinematic training scans too); of the five over 84 mm, two held a second structure that
    # went into the same bin unseen (seeds 22, 27: the report's truth check failed) and three
    # one structure, for which the re-grasp costs time only.
    max_object_extent_m: float = 0.085
    # Pushes (pile.push) in an episode: an object with no collision-free grasp where it lies
    # (the open hand would hit its neighbours), or whose grasp attempts ran out, is pushed a
    # few centimetres away from what hems it in, and looked at again. 0 turns it off.
    max_pushes: int = 4
    # When the table looks clear but for objects given up on, and the robot has picked
    # or pushed something since the last give-up (the pile changed: a neighbour that blocked the fingers
    # may be gone), it looks at them again with fresh attempts, up to this many times.
    max_retry_rounds: int = 1
    # Rescans of an object still in hand whose scan had more than half its views empty (it
    # may have shifted in the fingers); a scan with fewer empty views is used as it is.
    max_rescans: int = 1
    # Stopping a scan early: after at least ``stop_scan_min_views`` views counted from the
    # first that saw the object, the scan ends at the first view whose answer names a class
    # with a bin, not unknown, at a confidence of at least ``stop_scan_confidence``, the view
    # before it naming the same class (not unknown), and the view having added voxels
    # (task.decisions.scan_can_stop). 0 views: every scan runs all the protocol's poses. The
    # confidence must be at least min_confidence and regrasp_below_confidence (a stop on an
    # answer that sends the object to discard, or to a re-grasp, would save nothing).
    stop_scan_min_views: int = 0
    stop_scan_confidence: float = 0.95
    # Where the base stands for a scan: this (x, y) slide from home, m, in the base frame at
    # home (no turn). The scan's poses are the same relative to the robot (so are the grids),
    # but they hold the crop over the table and not over its edge: with the default table, at
    # home the roll poses hold the crop's centre at y -0.14, 6 cm inside the table's -y edge,
    # and an object that fell from the hand during its scan bounced off onto the floor (6 of
    # 13 such drops in 40 benchmark piles, sessions 20-21). The base slides back home before
    # the object is carried, set down or looked for. [0, 0]: the scan at home.
    scan_base_shift_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.06])
    # The episode gives up after this many grasp attempts in all.
    max_total_attempts: int = 25
    # Simulation shortcut, never seen by the robot (task.episode.PileParking): while an object
    # is scanned, the objects resting away from the hand are taken out of the contact
    # simulation (in free fall far away) and put back exactly where they rested afterwards; a
    # scan is ~19 s of robot time, and resting contacts are most of a step's cost.
    park_pile_during_scan: bool = True
    # Simulation shortcut, never seen by the robot (station.sleep.ObjectSleep): objects at
    # rest with no robot link or moving object near them sleep (their floating joint locked,
    # their resting contacts filtered out) and wake the moment something comes near.
    sleep_resting_objects: bool = True
    # Dynamic station settings.
    time_step_s: float = 0.002

    def validate(self):
        def need(ok, field, expected):
            if not ok:
                raise ValueError(f"pile field '{field}' = {getattr(self, field)!r}: "
                                 f"expected {expected}")
        need(self.fidelity == "dynamic", "fidelity", "'dynamic' (the pile needs contact physics)")
        need(self.num_objects >= 0, "num_objects", "an integer >= 0 (0: all objects)")
        for name, n in (("table_center_m", 2), ("table_size_m", 2), ("drop_center_m", 2)):
            v = getattr(self, name)
            need(len(v) == n and all(math.isfinite(x) and abs(x) < 5 for x in v), name,
                 f"{n} numbers in metres")
        need(all(0.05 <= s <= 3.0 for s in self.table_size_m), "table_size_m",
             "extents in metres in [0.05, 3]")
        need(0.05 <= self.table_height_m <= 1.2, "table_height_m", "metres in [0.05, 1.2]")
        need(0.0 <= self.drop_spread_m <= 0.2, "drop_spread_m", "metres in [0, 0.2]")
        need(len(self.scan_base_shift_m) == 2
             and all(math.isfinite(x) and abs(x) <= 0.15 for x in self.scan_base_shift_m),
             "scan_base_shift_m", "[x, y] in metres, each within +-0.15 (a slide beside the "
             "table, not a drive round it)")
        need(0.0 < self.drop_height_m <= 0.5, "drop_height_m", "metres in (0, 0.5]")
        need(self.max_attempts_per_object >= 1, "max_attempts_per_object", "an integer >= 1")
        need(self.max_pushes >= 0, "max_pushes", "an integer >= 0 (0: no pushes)")
        need(self.max_rescans >= 0, "max_rescans", "an integer >= 0")
        need(self.stop_scan_min_views >= 0, "stop_scan_min_views",
             "an integer >= 0 (0: every scan runs all its poses)")
        need(0.0 <= self.stop_scan_confidence <= 1.0, "stop_scan_confidence",
             "a number in [0, 1]")
        floor = max(self.min_confidence,
                    self.regrasp_below_confidence if self.max_regrasps_per_object else 0.0)
        need(self.stop_scan_min_views == 0 or self.stop_scan_confidence >= floor,
             "stop_scan_confidence", f"at least min_confidence and regrasp_below_confidence "
             f"({floor}) when stop_scan_min_views is set")
        need(self.max_retry_rounds >= 0, "max_retry_rounds", "an integer >= 0")
        need(0.0 <= self.min_confidence <= 1.0, "min_confidence", "a number in [0, 1]")
        need(0.0 <= self.regrasp_below_confidence <= 1.0, "regrasp_below_confidence",
             "a number in [0, 1]")
        need(self.max_regrasps_per_object >= 0, "max_regrasps_per_object", "an integer >= 0")
        need(0.0 <= self.max_object_extent_m <= 1.0, "max_object_extent_m",
             "metres in [0, 1] (0: no limit)")
        need(1e-4 <= self.time_step_s <= 0.01, "time_step_s", "seconds in [1e-4, 0.01]")
        labels = [b.label for b in self.bins]
        need(len(set(labels)) == len(labels), "bins", "one bin per label (labels repeat)")
        need(DISCARD in labels, "bins", f"a bin labelled '{DISCARD}'")
        for b in self.bins:
            need(len(b.center_m) == 2 and len(b.inner_size_m) == 2, "bins",
                 "center_m [x, y] and inner_size_m [x, y] in metres")

    def bin_for(self, label: str) -> BinConfig:
        for b in self.bins:
            if b.label == label:
                return b
        return self.bin_for(DISCARD)
