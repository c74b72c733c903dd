"""The task planner's decisions, each a small pure function of measured values (no physics, no
Drake context), so that each can be tested on hand-made inputs (tests/test_task_decisions.py).

Hand angles are hand_motor_joint positions (rad; larger is wider open), widths in m.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from kiip_drake.pile.classify import UNKNOWN
from kiip_drake.pile.config import DISCARD

# With nothing between them the fingers close (under the grasp effort) to at most this above
# the angle of a fully closed hand; with anything between them they stop wider.
MISS_MARGIN_RAD = 0.04
# ... and pads closer than this hold nothing (nothing in the catalogue is this thin).
MIN_HELD_WIDTH_M = 0.005
# Fingers that stay wider than the object plus this after closing were blocked (they came
# down on something).
BLOCKED_MARGIN_M = 0.012
# A drop is seen to land in a bin when the bin shows at least this many new 5 mm voxels.
MIN_NEW_BIN_VOXELS = 6
# ... and counts as placed without a look at the floor with at least this many: fewer leave
# room for an object that bounced out with a few voxels of it seen on the rim (pile seed 45 at
# 63fbba0: 6 voxels, the pyramid on the floor). In the kept pile reports (254 placement checks,
# ``python -m benchmarks.evidence``, benchmarks/results/evidence.txt) that one was the only check
# with 6 to 29 new voxels; all 249 with 30 or more held the object in its bin.
CONFIDENT_BIN_VOXELS = 20
# A drop aimed at one bin is reported in another only with this many times the evidence.
OTHER_BIN_EVIDENCE = 2.0
# The fingers holding nothing for this long during a scan: the object slipped out, s.
DROP_CONFIRM_S = 0.2
# A scan the sequencer reports done is used once its last view is in the grid, or after this
# long without it (the accumulator integrates a view at its next update, 1/30 s), s.
LAST_VIEW_WAIT_S = 0.2
# The fingers closing further than this while lifting: the object moved in the hand, rad.
SLIP_RAD = 0.04


@dc.dataclass(frozen=True)
class HandThresholds:
    """Measured hand angles that tell a grasp's outcome: below ``empty_rad`` the fingers hold
    nothing; above ``blocked_rad`` they stopped on something wider than the object."""

    empty_rad: float
    blocked_rad: float


def hand_thresholds(*, closed_rad: float, angle_for_width, width_m: float,
                    max_width_m: float) -> HandThresholds:
    """The thresholds of a grasp on an object ``width_m`` wide (``angle_for_width``: the
    hand's width -> angle map; ``closed_rad``: the angle of a fully closed hand)."""
    empty = max(closed_rad + MISS_MARGIN_RAD, angle_for_width(MIN_HELD_WIDTH_M))
    blocked = angle_for_width(min(width_m + BLOCKED_MARGIN_M, max_width_m))
    return HandThresholds(float(empty), float(blocked))


def after_close(hand_rad: float, t: HandThresholds, width_m: float) -> tuple[str, str]:
    """("lifted" to go on lifting | "blocked" | "missed", reason) after the fingers closed."""
    if hand_rad > t.blocked_rad:
        return "blocked", (f"blocked: the fingers stopped at {hand_rad:.3f} rad, wider than "
                           f"the {width_m * 1000:.0f} mm object ({t.blocked_rad:.3f} rad): "
                           "they came down on something")
    if hand_rad < t.empty_rad:
        return "missed", (f"missed: fingers closed to {hand_rad:.3f} rad, below "
                          f"{t.empty_rad:.3f} rad (nothing between them; expected a "
                          f"{width_m * 1000:.0f} mm object)")
    return "lifted", "closed on the object"


def after_lift(hand_rad: float, t: HandThresholds) -> tuple[bool, str]:
    """(still held, reason) after lifting."""
    if hand_rad < t.empty_rad:
        return False, f"slipped out while lifting: fingers at {hand_rad:.3f} rad (< " \
                      f"{t.empty_rad:.3f})"
    return True, "lifted"


# The reason of an attempt whose grip slipped while lifting after its re-grip as well
# (handlers._h_lifted): the object is set back down and the attempt fails.
SLIPPED_AGAIN = "slipped again after the re-grip"


def slipping(close_rad: float, lift_rad: float) -> str:
    """Why the grip looks like slipping ("" when it does not): the fingers closed more than
    SLIP_RAD further while lifting, so the object moved between the pads (turned, or slid to
    a narrower part) as its weight came on them. In the kept pile reports
    (``python -m benchmarks.evidence``, benchmarks/results/evidence.txt: 263 first lifts, 13
    of them fell out during the scan), 25 lifts closed further than 0.04 rad, and 7 of the 13
    falls were among them (28% of those, against 3% of the others)."""
    moved = close_rad - lift_rad
    if moved > SLIP_RAD:
        return (f"the fingers closed {moved:.3f} rad further while lifting ({close_rad:.3f} -> "
                f"{lift_rad:.3f}): the object moved between them")
    return ""


def after_failed_attempt(failures_here: int, max_attempts_per_object: int) -> str:
    """"retry" (the next candidate at this place) or "give_up" (ignore this place)."""
    return "give_up" if failures_here >= max_attempts_per_object else "retry"


def when_no_grasp(*, base_home: bool, base_goal, failures_here: int,
                  max_attempts_per_object: int, crowded: bool = False,
                  can_push: bool = False) -> str:
    """What to do when the topmost object has no reachable collision-free grasp: "push" (it
    is ``crowded`` -- the grasps were turned down for the scene in the way -- and a push is
    allowed; or a push instead of giving up), "move_base" (a base pose reaches it),
    "give_up", or "look_again"."""
    if crowded and can_push:
        return "push"
    if base_home and base_goal is not None:
        return "move_base"
    if failures_here + 1 >= max_attempts_per_object:
        return "push" if can_push else "give_up"
    return "look_again"


def crowded(reasons) -> bool:
    """Whether grasp candidates turned down for these reasons (``pile.grasp``'s rejection
    reasons) were turned down because the open hand would hit the scene (neighbours hem the
    object in: a push can help) at least as often as for reach (no IK); width rejections do
    not count either way."""
    reasons = list(reasons)
    hits = [("hit" in r) or ("cannot see" in r) for r in reasons]
    reach = sum("IK" in r and not h for r, h in zip(reasons, hits))
    hits = sum(hits)
    return hits > 0 and hits >= reach


def retry_given_up(*, picked_at_give_ups, picked_now: int, rounds_done: int,
                   max_rounds: int) -> bool:
    """Whether to look again at the objects given up on once the table looks clear but for
    them: there are some (``picked_at_give_ups``: the number of objects picked or pushed when
    each was given up), rounds are left, and the robot has picked or pushed something since
    the last give-up (otherwise the scene is as it was and the same grasps would fail
    again)."""
    picked_at_give_ups = list(picked_at_give_ups)
    return (bool(picked_at_give_ups) and rounds_done < max_rounds
            and picked_now > max(picked_at_give_ups))


def held_during_scan(hand_rad: float, t: HandThresholds) -> bool:
    return hand_rad >= t.empty_rad


def scan_outcome(*, finished: bool, complete: bool, still_held: bool, empty_views: int,
                 num_poses: int, scans_here: int, max_rescans: int) -> str:
    """After a scan: "dropped" (the hand holds nothing), "classify", or "rescan" (more than
    half the views empty with the object still in hand, and rescans left). ``finished``: the
    sequencer ended (done or fault) or the planner stopped the scan early (scan_can_stop); a
    scan cut short by a drop is not."""
    if not still_held:
        return "dropped"
    if finished and complete:
        return "classify"
    if scans_here > max_rescans or empty_views <= num_poses // 2:
        return "classify"
    return "rescan"


def scan_can_stop(answers, *, min_views: int, min_confidence: float, bin_labels) -> str:
    """Why the scan may end now, before its last pose ("" to go on): ``answers`` are the
    classifier's (views, label, confidence, unknown[, occupied voxels]) after each view so far;
    at least ``min_views`` views (``min_views`` 0: never) have been taken since the first one
    that saw the object (a grid with voxels, or, where the answers count none, a label other
    than "" and UNKNOWN, the answers to an empty grid), the
    last answer names a class with a bin, not unknown, at ``min_confidence`` or more, the one
    before it names the same class and is not unknown either (an answer that holds over two
    views, not a one-view flicker), and, when the answers count voxels, the last view added
    some (a view that adds nothing, the object out of the crop, gives the same grid and so the
    same answer again: no confirmation).

    Views are counted from the first that saw the object because the rule's evidence is the
    accuracy against views on the pile's scans, where the first view saw the object in 64 of
    65 (benchmarks/results/scan_views_pile.txt); a scan whose first views saw nothing has seen
    less of it by view ``min_views`` (pile seeds 79 and 80 at 1408c5e: ells first seen at view
    3 and 4, taken for towers at 1.00 from 180 and 138 voxels at view 10)."""
    if min_views <= 0 or len(answers) < 2:
        return ""
    last, previous = answers[-1], answers[-2]
    views, label, conf, unknown = last[:4]
    first = next((a[0] for a in answers
                  if (a[4] > 0 if len(a) > 4 else a[1] not in ("", UNKNOWN))), None)
    if first is None or views - first + 1 < min_views:
        return ""
    if unknown or conf < min_confidence or label not in bin_labels:
        return ""
    if previous[1] != label or previous[3]:
        return ""
    if len(last) > 4 and len(previous) > 4 and last[4] <= previous[4]:
        return ""
    seen = f", the first to see it {first}" if first > 1 else ""
    return (f"{label} at confidence {conf:.2f} after {views} views{seen} (and "
            f"{previous[2]:.2f} after {previous[0]})")


def choose_bin(label: str, confidence: float, unknown: bool, *, min_confidence: float,
               bin_labels) -> tuple[str, str]:
    """(the bin an object goes to, why it is the discard bin): its class's bin, and "", when
    the classifier is sure and the class has a bin; else the discard bin and
    ``discard_reason``'s reason."""
    why = discard_reason(label, confidence, unknown, min_confidence=min_confidence,
                         bin_labels=bin_labels)
    return (DISCARD if why else label), why


def discard_reason(label: str, confidence: float, unknown: bool, *, min_confidence: float,
                   bin_labels) -> str:
    """Why an answer sends the object to the discard bin ("" when it goes to its class's
    bin): no label, the open-set test, a confidence below ``min_confidence``, or a class
    without a bin."""
    if label in ("", UNKNOWN):
        return "no label"
    if unknown:
        return f"unknown: unlike every known class (nearest {label})"
    if confidence < min_confidence:
        return f"unsure: confidence {confidence:.2f} < min_confidence {min_confidence:.2f}"
    if label not in bin_labels:
        return f"no bin for {label}"
    return ""


def regrasp_reason(label: str, confidence: float, unknown: bool, *, below_confidence: float,
                   regrasps_done: int, max_regrasps: int) -> str:
    """Why the robot should set the object it holds down on a free spot of the table and
    pick it up again another way before it decides on a bin ("" when it should not): the
    classifier is unsure (confidence below ``below_confidence``) or finds it unlike every
    known class, and the object has been re-grasped fewer than ``max_regrasps`` times. An
    empty grid (no label) is not a reason: the object was not seen, not seen badly."""
    if regrasps_done >= max_regrasps or label in ("", UNKNOWN):
        return ""
    if unknown:
        return f"unknown: unlike every known class (nearest {label})"
    if confidence < below_confidence:
        return f"unsure: {label} at confidence {confidence:.2f} < {below_confidence:.2f}"
    return ""


def grid_extent_m(occupancy, voxel_size_m: float) -> float:
    """The diagonal of the box holding the middle 96% of a grid's occupied voxels (2nd to 98th
    percentile on each axis, robust to stray voxels), m; 0 for an empty grid."""
    idx = np.argwhere(np.asarray(occupancy) > 0)
    if len(idx) < 2:
        return 0.0
    ext = np.percentile(idx, 98, axis=0) - np.percentile(idx, 2, axis=0) + 1.0
    return float(np.linalg.norm(ext) * voxel_size_m)


def grid_length_m(occupancy, voxel_size_m: float, *, cut_m: float = 0.0) -> float:
    """The extent of a grid's occupied voxels along its k axis (z_G, the approach axis: from
    the palm past the fingertips), first to last occupied layer, plus ``cut_m`` for each end
    of the grid they reach (the object may go on past the crop), m; 0 for an empty grid. Set
    down as it is held, the object stands about this tall."""
    occ = np.asarray(occupancy) > 0
    ks = np.flatnonzero(occ.any(axis=(0, 1)))
    if not len(ks):
        return 0.0
    cut = cut_m * ((ks[0] == 0) + (ks[-1] == occ.shape[2] - 1))
    return float((ks[-1] - ks[0] + 1) * voxel_size_m + cut)


def more_than_one_reason(extent_m: float, max_extent_m: float) -> str:
    """Why the grid is taken to hold more than one object ("" when it is not): it is larger
    (``grid_extent_m``) than ``max_extent_m``, the largest object the robot sorts (0: no
    limit). Two objects lifted together land in one bin and the second is never counted;
    set down, they come apart and are picked one at a time."""
    if max_extent_m > 0 and extent_m > max_extent_m:
        return (f"more than one object in the hand? the grid spans {extent_m * 1000:.0f} mm, "
                f"more than {max_extent_m * 1000:.0f} mm")
    return ""


def fused_answer(first, second):
    """The answer (label, confidence, unknown) from two scans of one object held two ways:
    when both name the same class, that class, at the higher confidence, unknown only if both
    are; otherwise the scan that is surer (an answer not flagged unknown beats one that is,
    then the higher confidence; the second scan on a tie)."""
    if first is None:
        return second
    (l1, c1, u1), (l2, c2, u2) = first, second
    if l1 == l2:
        return l1, max(c1, c2), bool(u1 and u2)
    return first if (not u1, c1) > (not u2, c2) else second


def free_spots(candidates_xy, table_xy, objects_xy, *, clearance_m: float = 0.07,
               seen_radius_m: float = 0.03, min_table_points: int = 30) -> list:
    """Those of ``candidates_xy`` (in the caller's order of preference) where the last look saw
    bare table: at least ``min_table_points`` table points (``table_xy``) within
    ``seen_radius_m`` (the spot was in view, not hidden), and no point above the table
    (``objects_xy``) within ``clearance_m``."""
    table_xy = np.asarray(table_xy, float).reshape(-1, 2)
    objects_xy = np.asarray(objects_xy, float).reshape(-1, 2)
    out = []
    for c in np.asarray(candidates_xy, float).reshape(-1, 2):
        if len(objects_xy) and np.min(np.linalg.norm(objects_xy - c, axis=1)) < clearance_m:
            continue
        if np.sum(np.linalg.norm(table_xy - c, axis=1) < seen_radius_m) < min_table_points:
            continue
        out.append(c)
    return out


# The head camera gives no depth closer than 0.5 m (the HSR Xtion's and its Gazebo plugin's
# cut-off, ../shared/hsr_kinematics.md), along its optical axis, m.
VIEW_MIN_RANGE_M = 0.5


def in_view_range(spots_xy, top_z_m: float, X_WC, *, min_range_m: float = VIEW_MIN_RANGE_M
                  ) -> list:
    """Those of ``spots_xy`` (in their order) where a point at height ``top_z_m`` lies at least
    ``min_range_m`` in front of the camera at ``X_WC`` (depth along its optical axis): an
    object set down there, up to that height, is in the depth range of a look from that pose.
    Pile seeds 78 and 86 at 1408c5e: an object set down for a re-grasp at (0.28, 0.08), its
    top 0.49 m from the camera at home, was not seen by the next look, nor ever again, and was
    left on the table while the robot found "nothing left" (with the torso down, the band of
    the table nearest the robot is seen only up to 2-3 cm above its top)."""
    X_CW = X_WC.inverse()
    out = []
    for xy in np.asarray(spots_xy, float).reshape(-1, 2):
        if (X_CW @ np.array([xy[0], xy[1], top_z_m]))[2] >= min_range_m:
            out.append(xy)
    return out


def placement_seen(new_voxels_by_bin: dict, aimed: str) -> str | None:
    """The bin a drop is seen to have landed in, from the new voxels the look after it found in
    each bin: the aimed bin if it shows at least MIN_NEW_BIN_VOXELS, unless another bin shows
    OTHER_BIN_EVIDENCE times as many (the object bounced over); another bin only with that much
    evidence; None when nothing new is seen anywhere (the placement failed)."""
    hits = {k: n for k, n in new_voxels_by_bin.items() if n >= MIN_NEW_BIN_VOXELS}
    if not hits:
        return None
    best = max(hits, key=hits.get)
    aimed_n = new_voxels_by_bin.get(aimed, 0)
    if best != aimed and hits[best] >= max(OTHER_BIN_EVIDENCE * aimed_n,
                                           OTHER_BIN_EVIDENCE * MIN_NEW_BIN_VOXELS):
        return best
    if aimed in hits:
        return aimed
    # Some evidence elsewhere, not enough to overrule: the aimed bin, if anything was seen
    # in it at all (an object landing on others in a full bin adds few new voxels).
    return aimed if aimed_n > 0 else best


def bins_with_a_dropped_object(new_voxels_by_bin: dict, aimed: str, seen: str | None,
                               dropped: int) -> list[str]:
    """The bins where one of ``dropped`` objects the robot lost (dropped during a scan and seen
    nowhere since) is taken to lie, from the look at the bins after a placement: bins other
    than the aimed one that show at least CONFIDENT_BIN_VOXELS new voxels, the most first, at
    most ``dropped`` of them. Only after a placement seen for sure in its own bin (``seen ==
    aimed`` with CONFIDENT_BIN_VOXELS there): one that failed, went elsewhere or left little
    in its bin may be what shows up in another. (Pile seed 258 at 270d193: a bridge slipped
    out at the scan's first pose, fell into the discard bin and was reported dropped; the
    look at the bins after the next placement saw 150 new voxels there.)"""
    if (dropped <= 0 or seen is None or seen != aimed
            or new_voxels_by_bin.get(aimed, 0) < CONFIDENT_BIN_VOXELS):
        return []
    others = {b: n for b, n in new_voxels_by_bin.items()
              if b != aimed and n >= CONFIDENT_BIN_VOXELS}
    return sorted(others, key=lambda b: (-others[b], b))[:dropped]


def placement_uncertain(new_voxels_by_bin: dict, aimed: str, seen: str | None) -> bool:
    """Whether a placement that ``placement_seen`` put in a bin (the aimed one or another)
    rests on too little evidence to be sure: fewer than CONFIDENT_BIN_VOXELS new voxels there.
    The object may have bounced out: the robot looks at the floor before it counts the object
    as placed. (Until session 23 only the aimed bin's evidence was doubted: seed 4 at ecb5569
    reported a tower in the ell bin on 7 new voxels there; it lay on the floor.)"""
    return seen is not None and new_voxels_by_bin.get(seen, 0) < CONFIDENT_BIN_VOXELS


def base_arrived(odometry_xyt, goal_xyt, *, position_tol_m: float = 0.02,
                 yaw_tol_rad: float = 0.03) -> bool:
    """Whether the measured base pose is at the goal."""
    dx = odometry_xyt[0] - goal_xyt[0]
    dy = odometry_xyt[1] - goal_xyt[1]
    dyaw = (odometry_xyt[2] - goal_xyt[2] + math.pi) % (2 * math.pi) - math.pi
    return math.hypot(dx, dy) <= position_tol_m and abs(dyaw) <= yaw_tol_rad
