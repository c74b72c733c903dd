"""The steps a TaskPlanner's plan is made of. A plan is a tuple of these in the planner's
abstract state; the planner carries out the first one, and a ``Then`` step calls the planner's
handler of that name (a decision), which puts the next steps in front of the plan.

All are frozen dataclasses: the planner replaces them as they progress (Drake copies the
planner's state on every event; nothing in it is changed in place).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np


@dc.dataclass(frozen=True)
class PlayArm:
    """A rest-to-rest joint path (8 MEASURED_JOINTS) from the current command through
    ``waypoints``, each followed by its dwell; done ``settle_s`` after its end."""

    waypoints: tuple
    dwell_s: tuple = ()
    settle_s: float = 0.15
    end_s: float | None = None        # set when it starts


@dc.dataclass(frozen=True)
class MoveBase:
    """Drives the omni base along ``path`` ((x, y, yaw) waypoints, W) and waits until the
    odometry is at the last one (``timeout_s`` after the path's end: a fault)."""

    path: tuple
    end_s: float | None = None
    timeout_s: float = 5.0


@dc.dataclass(frozen=True)
class Look:
    """Takes ``frames`` depth frames with the robot at rest, each paired with the joint state
    of its stamp, after ``delay_s``; their median is the look (``purpose`` names it)."""

    frames: int
    purpose: str
    delay_s: float = 0.0
    start_s: float | None = None
    depths: tuple = ()
    qs: tuple = ()
    last_stamp_s: float = -np.inf


@dc.dataclass(frozen=True)
class Wait:
    duration_s: float
    end_s: float | None = None


@dc.dataclass(frozen=True)
class CloseHand:
    """The grasp action: closing with ``effort_Nm`` until the fingers stall (speed below
    ``stall_speed_rad_s`` after ``min_s``) or ``max_s``."""

    effort_Nm: float
    min_s: float = 0.3
    max_s: float = 1.5
    stall_speed_rad_s: float = 0.05
    start_s: float | None = None


@dc.dataclass(frozen=True)
class OpenHand:
    """Ends the grasp: position control of the hand at ``angle_rad``."""

    angle_rad: float


@dc.dataclass(frozen=True)
class AwaitScan:
    """Hands the arm to the WristSequencer for scan ``scan_id`` and waits for it to end (done,
    with its last view in the grid, or fault), for the classifier to be sure early enough
    (decisions.scan_can_stop), for the fingers to close on nothing (the object slipped out),
    or for ``timeout_s``."""

    scan_id: int
    timeout_s: float
    start_s: float | None = None
    empty_since_s: float | None = None
    # The hand's angle, sampled every task.memory.SCAN_HAND_SAMPLE_S on average (at the first
    # planner update at or after each due time), and when the next sample is due.
    hand_rad: tuple = ()
    hand_due_s: float = 0.0
    # The classifier's answer on the grid after each view (views, label, confidence,
    # unknown, occupied voxels): the early stop reads it, and the report keeps it.
    view_answers: tuple = ()
    # When the sequencer reported the scan done with views still to integrate, s.
    done_s: float | None = None


@dc.dataclass(frozen=True)
class Then:
    """Calls the planner's handler ``name`` with ``args``."""

    name: str
    args: tuple = ()
