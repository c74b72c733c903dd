"""The TaskPlanner's handlers: one per step of the loop, each deciding (with ``task.decisions``)
and putting the next plan steps in front of the plan. A mixin of ``planner.TaskPlanner``; each
handler reads only the planner's state ``s`` and the measured values ``m``.

Modes (``s.mode``): look, segment, choose_grasp, push, approach, close, lift, regrip, scan,
classify, carry, drop, verify, recover, move_base, look_floor, done, fault.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np

from kiip_drake.motion import HAND, MotionError
from kiip_drake.pile import reach
from kiip_drake.pile.config import DISCARD
from kiip_drake.pile.grasp import WRIST_PLANE_Y_M, expected_approach, grasp_candidates
from kiip_drake.pile.push import push_candidates
from kiip_drake.pile.perception import (bin_voxels, new_voxels, perceive, topmost_segment,
                                        vanished_objects)
from kiip_drake.task import decisions as dec
from kiip_drake.task.clearance import (PATH_RAISES_M, TableTops, gripper_points_G,
                                       held_points_G, lowest_raise)
from kiip_drake.task.report import FELL_INTO_BIN, UNCONFIRMED
from kiip_drake.task.actions import (AwaitScan, CloseHand, Look, MoveBase, OpenHand, PlayArm,
                                     Then, Wait)
from kiip_drake.task.memory import (AttemptRecord, CarriedReport, FloorSighting, GiveUp, Item,
                                    PushRecord, SetDown)
from kiip_drake.task.motion_plan import (SET_DOWN_CUT_M, SET_DOWN_FOOTPRINT_CLEAR_M,
                                         footprint_clearance_m, floor_clusters, floor_views,
                                         look_pose, occupied_points_G, occupied_points_W,
                                         place_poses, scan_raised_q, set_down_candidates,
                                         set_down_height_m, set_down_poses, with_hand)

OPEN_HAND_RAD = 1.0
GRASP_EFFORT_NM = 1.2
# The base moves for a target only when the wrist plane would move by more than this, m, and
# at most this far on the home side.
MIN_BASE_SHIFT_M = 0.04
MAX_BASE_SHIFT_M = 0.3
# The object set down for a re-grasp is looked for within this of where it was let go, m.
REGRASP_NEAR_M = 0.05
# Free set-down spots tried with the IK (and the footprint of the held grid there, kept
# motion_plan.SET_DOWN_FOOTPRINT_CLEAR_M from walls, edges and objects), nearest the wrist
# plane first.
MAX_SET_DOWN_SPOTS_TRIED = 24
# An object this near a push's start or end is the one that was pushed, m.
PUSHED_NEAR_M = 0.03
# Table points (m above the fitted table top, at most) that show a spot is bare and in view.
TABLE_POINT_TOL_M = 0.004


class LoopHandlers:
    """The handlers (``_h_<name>``) of TaskPlanner's ``Then`` steps."""

    # --- looking at the pile ----------------------------------------------------------------
    def _h_start(self, s, m):
        # What the bins hold before anything is dropped: the reference of the first check.
        self._push(s, PlayArm((self.q_bins_view,)), Look(self.perception.frames, "bins"),
                   Then("bins_reference"), PlayArm((s.q_perceive,)), Then("look"))

    def _h_bins_reference(self, s, m):
        self._see_bins(s, s.last_look["cloud"])

    def _h_look(self, s, m):
        s.mode = "look"
        limit = self.pile.max_total_attempts
        if len(s.mem.attempts) >= limit or s.looks >= 4 * limit:
            self._event(s, m, f"stopping after {len(s.mem.attempts)} attempts and {s.looks} "
                        "looks (limits)")
            self._push(s, Then("finish"))
            return
        if not self.base_home and not s.base_for_target:
            self._push(s, *self._base_steps(s, np.zeros(3)),
                       Then("event", ("base back at home",)), Then("look"))
            return
        # After a base move for a target (or a failed attempt away from home) the look is
        # from there, at the object near the target.
        s.near_target = s.base_for_target and not self.base_home
        s.base_for_target = False
        s.looks += 1
        self._push(s, Look(self.perception.frames, "pile", delay_s=0.2), Then("segment"))

    def _h_event(self, s, m, msg):
        self._event(s, m, msg)

    def _h_segment(self, s, m):
        s.mode = "segment"
        home = self.base_home
        view = self._perceive_last_look(s)
        if home:
            if s.pending_account:
                self._account_for_pile(s, m, view)
            s.home_looks += 1
            s.mem.home_look = dict(objects_W=view.objects_W, look=s.home_looks,
                                   table_xy=_table_xy(view))
        regrasp = s.mem.regrasp_pending if home else None
        seg = None
        if regrasp is not None:
            seg = topmost_segment(view, self.perception, near_xy=regrasp.p_W[:2],
                                  near_radius_m=REGRASP_NEAR_M)
            if seg is None:
                self._event(s, m, f"the object set down at {np.round(regrasp.p_W, 3).tolist()} "
                            f"(attempt {regrasp.attempt}) is not seen there any more")
                s.mem.regrasp_pending = regrasp = None
        if seg is None:
            seg = topmost_segment(view, self.perception,
                                  near_xy=None if home else s.target_xy)
        if seg is None and not home:
            self._push(s, Then("look"))
            return
        if seg is None and s.mem.ignore_boxes and dec.retry_given_up(
                picked_at_give_ups=[g.picked_before for g in s.mem.given_up
                                    if g.look > s.mem.retry_look],
                picked_now=s.mem.changes(), rounds_done=s.mem.retry_rounds,
                max_rounds=self.pile.max_retry_rounds):
            s.mem.retry_rounds += 1
            s.mem.retry_look = s.home_looks
            self._event(s, m, f"the table is clear but for {len(s.mem.ignore_boxes)} place(s) "
                        f"given up on, and the pile has changed since: looking at them again "
                        f"(round {s.mem.retry_rounds} of {self.pile.max_retry_rounds})")
            s.mem.ignore_boxes, s.mem.regions = [], []
            self._push(s, Then("look"))
            return
        if seg is None and s.table_check_look != s.home_looks:
            # Nothing seen from home: first a look at the whole table from the bins view. From
            # home, with the torso down, the table's band nearest the robot lies nearer than
            # the depth camera's 0.5 m (decisions.in_view_range): pile seed 201 at 05d222d left
            # an ell 3.6 cm from the table's near edge there, and found "nothing left".
            s.table_check_look, s.mode = s.home_looks, "look"
            self._push(s, PlayArm((self._open_q(self.q_bins_view),)),
                       Look(self.perception.frames, "table"), Then("table_checked"))
            return
        if seg is None:
            self._nothing_left(s, m)
            return
        s.cur = dict(seg=seg, view=view, from_home=home, regrasp_of=regrasp,
                     target_from_home=s.cur.get("target_from_home") if not home else None)
        self._push(s, Then("choose_grasp"))

    def _nothing_left(self, s, m):
        self._event(s, m, "nothing left on the table")
        self._push(s, *self._floor_check_from(s, self._open_q(s.q_perceive), "at the end"),
                   Then("finish"))

    def _perceive_last_look(self, s):
        """The SceneView of the last look (pile.perception.perceive), the places given up on
        left out."""
        look = s.last_look
        return perceive(look["cloud"], look["X_WC"], self.pile, self.perception,
                        ignore_boxes_W=s.mem.ignore_boxes, depth=look["depth"],
                        camera_info=self.camera_info)

    def _h_table_checked(self, s, m):
        """The look at the whole table from the bins view (the torso raised) after the look
        from home saw nothing: an object it shows is picked as one seen from home (the arm
        back in the pile view first, where the grasp's motion starts)."""
        s.mode = "segment"
        view = self._perceive_last_look(s)
        seg = topmost_segment(view, self.perception)
        if seg is None:
            self._nothing_left(s, m)
            return
        xy = [round(float(v), 3) for v in seg.top_face_xy()]
        self._event(s, m, f"nothing seen from home, but the look at the whole table from the "
                    f"bins view shows an object at {xy} "
                    f"({len(seg.p_W)} points)")
        s.cur = dict(seg=seg, view=view, from_home=True, regrasp_of=None,
                     target_from_home=None)
        self._push(s, PlayArm((self._open_q(s.q_perceive),)), Then("choose_grasp"))

    def _h_finish(self, s, m):
        s.mode = "done"
        s.status = dc.replace(s.status, done=True)

    # --- choosing a grasp -------------------------------------------------------------------
    def _h_choose_grasp(self, s, m):
        s.mode = "choose_grasp"
        seg, view = s.cur["seg"], s.cur["view"]
        top_xy = seg.p_W[np.argmax(seg.p_W[:, 2]), :2]
        # The place's record (failures, grasps tried, blocked axes) is keyed by the top face's
        # middle, not the highest point: on seed 125 of sessions 22's benchmark the highest
        # point of a tower lying on its side moved along it between looks, a new record was
        # started, and a blocked grasp was tried again as it was.
        k = s.mem.region_of(seg.top_face_xy())
        region = s.mem.regions[k]
        if region.push_due:
            # The grasp attempts here ran out: a push instead of giving up, if there is one.
            why = f"{region.failures} failed attempts"
            if not (self._try_push(s, m, seg, view, k, why)
                    or self._try_push(s, m, seg, view, k, why, spread=True)):
                self._give_up(s, m, seg, f"{region.failures} failed attempts, and no push")
                self._push(s, Then("look"))
            return
        rejected = []
        again = s.cur.get("regrasp_of")
        unlike = list(region.blocked) + ([again.closing_W] if again is not None else [])
        forced = s.home_looks in self.forced_no_grasp and self.base_home
        cands = [] if forced else grasp_candidates(
            seg, view, self.ik, m.q, config=self.grasp_config, skip=list(region.tried),
            rejected=rejected, unlike=unlike)
        if forced:
            rejected.append(("every axis", "the open hand would hit the scene at every depth "
                                           "(forced for this look)"))
        if cands:
            self._begin_attempt(s, m, cands[0], k)
            return
        goal = self._base_goal_for(seg, s.mem.base_moves, view=view, region=region,
                                   unlike=unlike) if self.base_home else None
        why = "; ".join(sorted({r for _, r in rejected}))[:300] or "no candidate axis"
        kw = dict(base_home=self.base_home, base_goal=goal, failures_here=region.failures,
                  max_attempts_per_object=self.pile.max_attempts_per_object)
        # An object pushed already and still without a grasp is not hemmed in by neighbours
        # (the push found its way clear): the base moves for it first, as before pushes.
        crowded = dec.crowded(r for _, r in rejected) and not self._pushed_before(s, seg)
        what = dec.when_no_grasp(**kw, crowded=crowded, can_push=self._pushes_left(s))
        if what == "push":
            if self._try_push(s, m, seg, view, k, f"no collision-free grasp: {why}"):
                return
            what = dec.when_no_grasp(**kw)
        if what == "move_base":
            side, pose = goal
            s.mem.base_moves.append((np.asarray(top_xy, float), side))
            self._event(s, m, f"no grasp on the topmost object at "
                        f"{np.round(top_xy, 3).tolist()} from here: driving to the table's "
                        f"{side} side, wrist plane over it)")
            s.base_for_target, s.target_xy = True, np.asarray(top_xy, float)
            s.cur["target_from_home"] = seg.p_W
            look_at = [top_xy[0], top_xy[1], self.pile.table_height_m]
            self._push(s, *self._base_steps(s, pose, look_at=look_at), Then("look"))
            return
        s.mem.regions[k] = dc.replace(region, failures=region.failures + 1)
        self._event(s, m, f"no reachable collision-free grasp on the topmost object at "
                    f"{np.round(top_xy, 3).tolist()} ({len(seg.p_W)} points): {why}")
        if what == "give_up":
            if self._try_push(s, m, seg, view, k, f"no grasp and no push: {why}", spread=True):
                return
            self._give_up(s, m, seg, "no grasp")
        self._push(s, Then("look"))

    # --- pushing ----------------------------------------------------------------------------
    def _pushes_left(self, s) -> bool:
        return len(s.mem.pushes) < self.pile.max_pushes

    @staticmethod
    def _pushed_before(s, seg) -> bool:
        """Whether ``seg``'s object is one pushed before: its centre within PUSHED_NEAR_M of
        where a push started or of where it should have left the object."""
        c = seg.p_W[:, :2].mean(axis=0)
        for p in s.mem.pushes:
            start = np.asarray(p.object_xy, float)
            end = start + p.distance_m * np.asarray(p.direction_W, float)[:2]
            if min(np.linalg.norm(c - start), np.linalg.norm(c - end)) < PUSHED_NEAR_M:
                return True
        return False

    def _try_push(self, s, m, seg, view, k, why, *, spread: bool = False) -> bool:
        """Plans a push of ``seg``'s object (``pile.push``) and puts its steps, then a look, in
        the plan; False (with the reasons in the log) when there is none or no push is left.
        ``spread``: a push into the neighbours (``push_candidates(spread=True)``), the last
        thing tried before giving up on an object hemmed in on every side."""
        if not self._pushes_left(s):
            return False
        region = s.mem.regions[k]
        rejected = []
        plans = push_candidates(seg, view, self.ik, m.q, self.pile, tried=region.pushed,
                                spread=spread, rejected=rejected)
        if not plans:
            reasons = "; ".join(sorted({r for _, r in rejected}))[:300] or "no direction left"
            self._event(s, m, f"no {'spreading push' if spread else 'push'} either ({reasons})")
            return False
        if spread:
            why = f"spreading the nest, into {plans[0].swept} points of other objects: {why}"
        plan = plans[0]
        index = len(s.mem.pushes) + 1
        s.mem.pushes.append(PushRecord(index, tuple(round(float(v), 4) for v in plan.object_xy),
                                       tuple(round(float(v), 4) for v in plan.direction_W),
                                       plan.distance_m,
                                       why, len(s.mem.attempts)))
        # The same object where it lies gets fresh attempts after a push that did not move
        # it (but not the grasps already tried, nor the same push).
        s.mem.regions[k] = dc.replace(region, failures=0, push_due=False,
                                      pushed=region.pushed + (plan.direction_W,))
        self._event(s, m, f"push {index}: {plan.describe()} ({why})")
        s.mode = "push"
        self._push(s, PlayArm(plan.waypoints), Then("pushed", (index,)),
                   PlayArm((self._open_q(s.q_perceive),)), Then("look"))
        return True

    def _h_pushed(self, s, m, index):
        s.mem.pushes[index - 1] = dc.replace(s.mem.pushes[index - 1], done=True)

    def _begin_attempt(self, s, m, g, region_k):
        s.mode = "approach"
        index = len(s.mem.attempts) + 1
        region = s.mem.regions[region_k]
        s.mem.regions[region_k] = dc.replace(region, tried=region.tried + ((g.p_W, g.closing_W),))
        again = s.cur.get("regrasp_of")
        purpose = f"re-grasp of attempt {again.attempt} ({again.why})" if again else ""
        s.mem.attempts.append(AttemptRecord(index, tuple(np.round(g.p_W, 5)), g.describe(),
                                            purpose=purpose))
        forced = index in self.forced_miss
        self._event(s, m, f"attempt {index}: grasp {g.describe()}"
                    + (f", {purpose}" if purpose else "") + (" (forced miss)" if forced else ""))
        th = dec.hand_thresholds(closed_rad=max(self.kin.coupling.q_lower[HAND],
                                                g.hand_close_rad),
                                 angle_for_width=self.kin.hand_motor_for_width,
                                 width_m=g.width_m, max_width_m=self.max_w)
        s.cur.update(grasp=g, attempt=index, region=region_k, thresholds=th,
                     X_WG=self.ik.X_WG(g.q_grasp), base_home_at_pick=self.base_home,
                     scans_here=0)
        above = with_hand(g.q_lift, g.hand_open_rad)
        if forced:
            # The fingers close at the pre-grasp, 8 cm above the object: on nothing.
            steps = [PlayArm((above, g.q_pregrasp))]
        else:
            steps = [PlayArm((above, g.q_pregrasp, g.q_grasp))]
        self._push(s, *steps, CloseHand(GRASP_EFFORT_NM), Then("closed"))

    # --- closing and lifting ----------------------------------------------------------------
    def _h_closed(self, s, m):
        s.mode = "close"
        g, th, k = s.cur["grasp"], s.cur["thresholds"], s.cur["attempt"]
        h = float(m.hand[0])
        s.mem.update_attempt(k, hand_after_close_rad=h)
        what, reason = dec.after_close(h, th, g.width_m)
        if what == "blocked":
            self._push(s, OpenHand(g.hand_open_rad),
                       PlayArm((with_hand(g.q_grasp, g.hand_open_rad),
                                with_hand(g.q_lift, g.hand_open_rad))),
                       Then("attempt_failed", (reason,)))
        elif what == "missed":
            self._push(s, Then("attempt_failed", (reason,)))
        else:
            s.mode = "lift"
            self._push(s, PlayArm((g.q_lift,)), Then("lifted"))

    def _h_lifted(self, s, m):
        th, k = s.cur["thresholds"], s.cur["attempt"]
        h = float(m.hand[0])
        ok, reason = dec.after_lift(h, th)
        s.mem.update_attempt(k, hand_after_lift_rad=h)
        if not ok:
            self._push(s, Then("attempt_failed", (reason,)))
            return
        slip = dec.slipping(s.mem.attempt(k).hand_after_close_rad, h)
        if slip:
            g = s.cur["grasp"]
            s.mode = "regrip"
            # Down to where the pads closed, and let go: the object is back on the table as
            # it was held (let go higher, it would fall and turn).
            down = (PlayArm((with_hand(g.q_grasp, g.hand_close_rad),)),
                    OpenHand(g.hand_open_rad), Wait(0.3))
            if s.mem.attempt(k).regrip:
                # It slipped again after the re-grip: this grip will not hold through the
                # scan's turns (in the pile runs of sessions 15-20, 4 of 9 such lifts dropped
                # the object during the scan, against 7 of the 56 other second lifts). Fail
                # the attempt: the next one takes another grasp, not along this axis.
                self._push(s, *down, PlayArm((with_hand(g.q_lift, g.hand_open_rad),)),
                           Then("attempt_failed", (f"{dec.SLIPPED_AGAIN}: {slip}",)))
                return
            # Hold on: grip it again, once, before the scan's turns can shake it out.
            s.mem.update_attempt(k, regrip=slip)
            self._event(s, m, f"attempt {k}: {slip}; setting it back down to grip it again")
            self._push(s, *down, CloseHand(GRASP_EFFORT_NM), Then("closed"))
            return
        s.mem.update_attempt(k, success=True, reason=reason, checked=True)
        self._event(s, m, f"attempt {k}: lifted; hand {s.mem.attempt(k).hand_after_close_rad:.3f}"
                    f" rad after closing, {h:.3f} after lifting")
        s.mem.regions.pop(s.cur["region"])
        again = s.cur.get("regrasp_of")
        if again is not None:
            s.mem.regrasp_pending = None
        s.mem.items.append(Item(attempt=k, regrasp_of=again.attempt if again else -1))
        # The pile as seen from home before this pick, and what of it is the picked object:
        # its segment (seen from home and, when the base moved for it, from there).
        s.cur["before_pick"] = dict(s.mem.home_look)
        picked = [s.cur["seg"].p_W]
        if not s.cur["from_home"] and s.cur.get("target_from_home") is not None:
            picked.append(s.cur["target_from_home"])
        s.cur["picked_W"] = picked
        self._push(s, Then("to_scan"))

    def _h_attempt_failed(self, s, m, reason):
        s.mode = "recover"
        k, rk = s.cur["attempt"], s.cur["region"]
        s.mem.update_attempt(k, success=False, reason=reason, checked=True)
        region = s.mem.regions[rk]
        # An axis the fingers were blocked on, or slipped along twice, is avoided here.
        blocked = region.blocked + ((np.asarray(s.cur["grasp"].closing_W, float),)
                                    if reason.startswith(("blocked", dec.SLIPPED_AGAIN))
                                    else ())
        s.mem.regions[rk] = region = dc.replace(region, failures=region.failures + 1,
                                                blocked=blocked)
        self._event(s, m, f"attempt {k} failed: {reason}")
        s.base_for_target = not self.base_home
        if s.base_for_target and s.target_xy is None:
            s.target_xy = s.cur["seg"].p_W[np.argmax(s.cur["seg"].p_W[:, 2]), :2]
        steps = [OpenHand(OPEN_HAND_RAD), PlayArm((self._open_q(s.q_perceive),))]
        steps += self._floor_check_from(s, with_hand(s.q_perceive, OPEN_HAND_RAD),
                                        f"after failed attempt {k}")
        if dec.after_failed_attempt(region.failures, self.pile.max_attempts_per_object) \
                == "give_up":
            if self._pushes_left(s):
                # Looked at again first: the next choice here is a push (or, with none, the
                # give-up).
                s.mem.regions[rk] = dc.replace(region, push_due=True)
            else:
                steps.append(Then("give_up_here", (f"{region.failures} failed attempts",)))
        self._push(s, *steps, Then("look"))

    def _h_give_up_here(self, s, m, why):
        self._give_up(s, m, s.cur["seg"], why, attempt=s.cur.get("attempt", -1))

    def _give_up(self, s, m, seg, why, attempt=-1):
        lo = seg.p_W.min(axis=0) - [0.03, 0.03, 0.01]
        hi = seg.p_W.max(axis=0) + [0.03, 0.03, 0.06]
        s.mem.ignore_boxes.append((lo, hi))
        p = seg.p_W.mean(axis=0)
        pending = s.mem.regrasp_pending
        if pending is not None and np.all((pending.p_W >= lo) & (pending.p_W <= hi)):
            s.mem.regrasp_pending = None
        s.mem.given_up.append(GiveUp(p, s.home_looks, attempt, why, s.mem.changes()))
        self._event(s, m, f"giving up on the object at {np.round(p, 3).tolist()} ({why})")

    # --- the scan ---------------------------------------------------------------------------
    def _h_to_scan(self, s, m):
        s.mode = "scan"
        g = s.cur["grasp"]
        q_up = g.q_lift.copy()
        q_up[0] = min(q_up[0] + 0.12, self.ik.q_upper[0])      # straight up, then over
        hand = g.hand_close_rad
        up, high = with_hand(q_up, hand), with_hand(scan_raised_q(self.ik, self.scan_q0), hand)
        first = with_hand(self.scan_q0, hand)
        goal = self.scan_base_pose
        first_scan = s.cur["scans_here"] == 0
        if not first_scan and np.allclose(self._base_goal, goal, atol=1e-6):
            steps = [PlayArm((high, first))]                   # a rescan: still there
        elif not self.base_home:
            # Picked away from home: up and in, clear of the table, then to the scan's place
            # with it.
            s.q_perceive = self.q_perceive_home
            steps = [PlayArm((up, high)), self._drive(s, goal),
                     Then("event", (f"base back {self._scan_place} with the object",)),
                     PlayArm((first,))]
        else:
            if first_scan:
                # Only as high over the scan pose as keeps the hand, the object and the
                # forearm clear of the table and the pile (task.clearance), not 0.3 m always.
                slide = not np.allclose(goal, 0.0, atol=1e-6)
                high = with_hand(self._way_in_raised(s, g, up, first, goal if slide
                                                       else None), hand)
            if np.allclose(goal, 0.0, atol=1e-6):
                steps = [PlayArm(((up,) if first_scan else ()) + (high, first))]
            else:
                # Up and in over the robot first: the slide along the table moves the hand.
                steps = [PlayArm(((up,) if first_scan else ()) + (high,)),
                         self._drive(s, goal), PlayArm((first,))]
        self._push(s, *steps, Then("scan"))

    @property
    def scan_base_pose(self) -> np.ndarray:
        """Where the base stands for a scan (PileConfig.scan_base_shift_m; W, no turn)."""
        return np.array([*self.pile.scan_base_shift_m, 0.0], float)

    @property
    def _scan_place(self) -> str:
        shift = self.pile.scan_base_shift_m
        return "at home" if not np.any(shift) else \
            f"at the scan's place ({np.round(shift, 3).tolist()} m from home)"

    def _h_scan(self, s, m):
        s.scan_id += 1
        s.cur["scans_here"] += 1
        # This machine's clock, for the report only (the scan's wall time against its robot
        # time: how far a simulation runs behind the robot); no decision reads it.
        s.cur["scan_wall_t0"] = time.perf_counter()
        timeout = (self.protocol.num_poses + 1) * self.protocol.pose_timeout_s
        self._push(s, AwaitScan(s.scan_id, timeout), Then("scanned"))

    def _h_scanned(self, s, m):
        r, k = s.cur["scan"], s.cur["attempt"]
        it = s.mem.items[s.mem.item_index(k)]
        t0 = s.cur.pop("scan_wall_t0", None)
        wall = 0.0 if t0 is None else time.perf_counter() - t0
        s.mem.update_item(k, scans=it.scans + 1, scan_sim_s=it.scan_sim_s + r["sim_s"],
                          scan_wall_s=it.scan_wall_s + wall)
        s.mem.update_attempt(k, scan_hand_rad=s.mem.attempt(k).scan_hand_rad
                             + (tuple(r.get("hand_rad", ())),),
                             scan_view_answers=s.mem.attempt(k).scan_view_answers
                             + (tuple(r.get("view_answers", ())),))
        s.mem.scan_sim_total_s += r["sim_s"]
        vox = 0 if r["occupancy"] is None else int(r["occupancy"].sum())
        early = r.get("stopped_early", "")
        self._event(s, m, f"scan {s.scan_id}: {'complete' if r['complete'] else 'INCOMPLETE'} "
                    f"in {r['sim_s']:.1f} s robot time, {vox} voxels"
                    + (f"; stopped after {r['views']} of {self.protocol.num_poses} views: "
                       f"{early}" if early else ""))
        what = dec.scan_outcome(finished=r["finished"], complete=r["complete"],
                                still_held=r["held"] and not r["dropped"],
                                empty_views=r["empty"], num_poses=self.protocol.num_poses,
                                scans_here=s.cur["scans_here"],
                                max_rescans=self.pile.max_rescans)
        if what == "dropped":
            self._event(s, m, f"object dropped during the scan (hand at {m.hand[0]:.3f} rad, "
                        f"{r['views']} views)")
            s.mem.update_item(k, outcome="dropped")
            s.mem.drops_unseen.append(k)
            q = self._open_q(s.q_perceive)
            self._push(s, OpenHand(OPEN_HAND_RAD), PlayArm((q,)), Wait(0.5),
                       *self._floor_check_from(s, q, "after the drop"), Then("look"))
        elif what == "rescan":
            self._event(s, m, f"rescanning ({'; '.join(r['faults'])[:200]})")
            self._push(s, Then("to_scan"))
        else:
            if not r["complete"]:
                self._event(s, m, f"using the scan with {r['empty']} empty views")
            self._push(s, Then("classify"))
        if what != "rescan" and not self.base_home:
            # Home first, holding the scan's last pose: every step after a scan (the carry, a
            # set-down, the look for a dropped object) is planned from home.
            self._push(s, self._drive(s, np.zeros(3)))

    # --- classify, carry, drop, verify ------------------------------------------------------
    def _h_classify(self, s, m):
        s.mode = "classify"
        label, conf, unknown = answer = self._classifier_answer()
        again = s.cur.get("regrasp_of")
        if again is not None:
            label, conf, unknown = dec.fused_answer(again.answer, answer)
            before = "not used" if again.answer is None else _answer_text(again.answer)
            self._event(s, m, f"re-grasp of attempt {again.attempt}: this scan "
                        f"{_answer_text(answer)}, before {before} -> "
                        f"{_answer_text((label, conf, unknown))}")
        s.cur["answer"] = (label, conf, unknown)
        grid = s.cur["scan"]["occupancy"]
        s.cur["picked_W"].append(occupied_points_W(self.protocol, grid, s.cur["X_WG"]))
        done = again.regrasps if again else 0
        s.mem.update_item(s.cur["attempt"], predicted=label, confidence=conf, unknown=unknown,
                          grid=grid)
        two = dec.more_than_one_reason(dec.grid_extent_m(grid, self.protocol.voxel_size_m),
                                       self.pile.max_object_extent_m)
        if two and done >= self.pile.max_regrasps_per_object:
            # Still two with no re-grasp left (pile seed 49 at 63fbba0: a cross and a bridge
            # came up together twice and went into one bin, the bridge unseen): the discard
            # bin, with the second object reported as carried along there, from where the
            # pair was picked (the centre of the picked segment: both objects' points).
            s.cur["also_held"] = s.cur["seg"].p_W.mean(axis=0)
            self._to_bin(s, m, label, conf, unknown, f"still {two} after {done} re-grasp(s), "
                         "both to the discard bin: ", discard=f"{two}, after {done} re-grasp(s)")
            return
        if two:
            s.cur["answer"] = None          # not the answer of one object
            regrasp_why = two
        else:
            regrasp_why = dec.regrasp_reason(
                label, conf, unknown, below_confidence=self.pile.regrasp_below_confidence,
                regrasps_done=done, max_regrasps=self.pile.max_regrasps_per_object)
        if regrasp_why:
            s.mem.update_item(s.cur["attempt"], why=f"re-grasp: {regrasp_why}")
            self._push(s, Then("set_down", (regrasp_why,)))
            return
        self._to_bin(s, m, label, conf, unknown, "")

    def _to_bin(self, s, m, label, conf, unknown, before, discard=""):
        """The bin the answer sends the held object to (``decisions.choose_bin``; the discard
        bin whatever the answer when ``discard`` says why), recorded with its reason, then the
        carry there. ``before``: what the event says first."""
        use, why = dec.choose_bin(label, conf, unknown, min_confidence=self.pile.min_confidence,
                                  bin_labels=[b.label for b in self.pile.bins])
        if discard:
            use, why = DISCARD, discard
        self._event(s, m, f"{before}classified as {label!r} (confidence {conf:.2f}"
                    f"{', unknown' if unknown else ''}) -> bin {use!r}")
        s.mem.update_item(s.cur["attempt"], why=why)
        s.status = dc.replace(s.status, classified=(s.scan_id, label, conf, unknown, use))
        self._push(s, Then("carry", (use,)))

    # --- re-grasp: set the object down on a free spot, pick it up again another way --------
    def _h_set_down(self, s, m, why):
        s.mode = "set_down"
        g, answer = s.cur["grasp"], s.cur["answer"]
        look = s.mem.home_look
        spots = dec.free_spots(set_down_candidates(self.pile, WRIST_PLANE_Y_M),
                               look.get("table_xy", np.zeros((0, 2))),
                               look["objects_W"][:, :2])
        occupancy = s.cur["scan"]["occupancy"]
        try:
            h = set_down_height_m(self.protocol, occupancy, g.point_G)
        except ValueError:
            spots = []
        # Where the next look, from home, sees it: let go as it is held, it stands about its
        # grid's length along the approach axis tall, and the camera sees its top from above.
        top = self.pile.table_height_m + dec.grid_length_m(
            occupancy, self.protocol.voxel_size_m, cut_m=SET_DOWN_CUT_M)
        spots = dec.in_view_range(spots, top, self.ik.X_WC(self.q_perceive_home))
        held_G = occupied_points_G(self.protocol, occupancy)
        for xy in spots[:MAX_SET_DOWN_SPOTS_TRIED]:
            spot = np.array([xy[0], xy[1], self.pile.table_height_m])
            a = expected_approach(spot + [0.0, 0.0, h], self.ik.X_WB())
            try:
                over, release = set_down_poses(self.ik, spot, h, g.point_G, a,
                                               g.hand_close_rad, g.q_grasp)
            except MotionError:
                continue
            footprint = self.ik.X_WG(release).multiply(held_G.T).T[:, :2]
            if footprint_clearance_m(self.pile, footprint, look["objects_W"][:, :2]) \
                    < SET_DOWN_FOOTPRINT_CLEAR_M:
                continue
            self._event(s, m, f"{why}: setting the object down at "
                        f"{np.round(spot[:2], 3).tolist()} to pick it up again another way")
            self._push(s, PlayArm(self._raised_after_scan(s, m, g, over) + (release,)),
                       OpenHand(OPEN_HAND_RAD),
                       Wait(0.3), PlayArm((self._open_q(over), self._open_q(s.q_perceive))),
                       Then("set_down_done", (spot, why, self.ik.X_WG(release).rotation()
                                              .matrix()[:, 1].copy())))
            return
        label, conf, unknown = s.cur["answer"] = answer or self._classifier_answer()
        self._to_bin(s, m, label, conf, unknown, f"{why}, but no free spot on the table within "
                     f"reach ({len(spots)} free seen where the look from home would see the "
                     "object): ")

    def _h_set_down_done(self, s, m, spot, why, closing_W):
        k, again = s.cur["attempt"], s.cur.get("regrasp_of")
        answer = s.cur["answer"]
        rec = SetDown(np.asarray(spot, float), k, why, None if answer is None else tuple(answer),
                      (again.regrasps if again else 0) + 1, np.asarray(closing_W, float))
        s.mem.set_downs.append(rec)
        s.mem.regrasp_pending = rec
        s.mem.update_item(k, outcome="set_down", bin="")
        if s.cur.get("before_pick"):
            s.pending_account = dict(before=s.cur["before_pick"], attempt=k, where=None,
                                     picked_W=np.concatenate(s.cur["picked_W"]))
        s.cur = {}
        self._push(s, Then("look"))

    def _h_carry(self, s, m, label):
        s.mode = "carry"
        g = s.cur["grasp"]
        b = self.pile.bin_for(label)
        s.cur["bin"] = label
        occupancy = s.cur.get("scan", {}).get("occupancy")
        held_G = None if occupancy is None else occupied_points_G(self.protocol, occupancy)
        try:
            placing = place_poses(self.ik, self.pile, b, g.point_G, self.scan_q0,
                                  g.hand_close_rad, held_G=held_G)
        except MotionError as e:
            self._event(s, m, f"cannot place: {e}; letting go here")
            s.cur["placed"] = False
            self._push(s, OpenHand(OPEN_HAND_RAD), Wait(0.5),
                       PlayArm((self._open_q(self.q_bins_view),)), Then("verify"))
            return
        s.cur["placed"] = True
        if placing.room_m is not None:
            self._event(s, m, f"placing: the grid's footprint leaves {placing.room_m * 1e3:.0f} "
                        f"mm on its tightest side in bin {label!r}, the pads moved by "
                        f"{np.round(np.multiply(placing.shift_m, 1e3)).astype(int).tolist()} mm"
                        + (", the wrist turned for room" if placing.turned else ""))
        carry, release = placing.carry, placing.release
        self._push(s, PlayArm(self._raised_after_scan(s, m, g, carry) + (release,)),
                   Then("release", (carry, release)))

    def _raised_after_scan(self, s, m, g, to_q):
        """The way out of a scan towards ``to_q`` (over a bin, over a set-down spot): straight
        up from where it ended (``m.q``, measured), the grip held, then there. Going back to
        the first pose's wrist roll instead (as before) turned the wrist 5 rad from the last
        pose's, and back towards the bin's: 8.4 s of the carry, against 3.8 s for the lift
        alone (``motion.segment_duration_s``). Up only as far as keeps the hand, the object
        (its grid) and the forearm clear of the table (task.clearance): the waypoints."""
        q = with_hand(m.q, g.hand_close_rad)
        occupancy = s.cur.get("scan", {}).get("occupancy")
        held = None if occupancy is None else occupied_points_G(self.protocol, occupancy)
        if (held is None or not len(held)) and s.cur.get("seg") is not None:
            held = held_points_G(self.ik, g.q_grasp, s.cur["seg"].p_W,
                                 self.pile.table_height_m)
        if held is None or not len(held):
            r = PATH_RAISES_M[-1]            # nothing known of the object: the full raise
        else:
            r = lowest_raise(self.ik, lambda r: [(None, [q, scan_raised_q(self.ik, q, r), to_q])],
                             np.concatenate([gripper_points_G(self.ik, q), held]),
                             self._table_tops(s))
        return ((scan_raised_q(self.ik, q, r),) if r > 0 else ()) + (to_q,)

    def _way_in_raised(self, s, g, up, first, slide_to):
        """The pose over the first scan pose on the way in from ``up`` (over the pick): the
        first scan pose raised by ``clearance.lowest_raise`` (the base sliding to
        ``slide_to`` on the way, unless None)."""
        if s.cur.get("seg") is None:
            return scan_raised_q(self.ik, first, PATH_RAISES_M[-1])    # the object unknown
        pts = np.concatenate([gripper_points_G(self.ik, up),
                              held_points_G(self.ik, g.q_grasp, s.cur["seg"].p_W,
                                            self.pile.table_height_m)])

        def legs(r):
            via = scan_raised_q(self.ik, first, r)
            if slide_to is None:
                return [(None, [up, via, first])]
            mid = 0.5 * (np.asarray(self.ik.base_pose, float) + slide_to)
            return [(None, [up, via]), (mid, [via, via]), (slide_to, [via, first])]
        return scan_raised_q(self.ik, first, lowest_raise(self.ik, legs, pts, self._table_tops(s)))

    def _table_tops(self, s):
        """The table as the last look from home saw it (task.clearance)."""
        return TableTops.of(self.pile, s.mem.home_look.get("objects_W", np.zeros((0, 3))))

    def _h_release(self, s, m, carry, release):
        s.mode = "drop"
        s.status = dc.replace(s.status, released=(s.cur["attempt"], s.cur["bin"]))
        self._push(s, OpenHand(OPEN_HAND_RAD), Wait(0.5),
                   PlayArm((self._open_q(carry),)), PlayArm((self._open_q(self.q_bins_view),)),
                   Then("verify"))

    def _h_verify(self, s, m):
        s.mode = "verify"
        self._push(s, Wait(0.4), Look(self.perception.frames, "bins"), Then("verified"))

    def _h_verified(self, s, m):
        """The look at the bins after a drop: where the object was seen to land. What else
        left the pile with it is worked out at the next look at the pile from home."""
        k, aimed = s.cur["attempt"], s.cur["bin"]
        new = self._see_bins(s, s.last_look["cloud"])
        where = dec.placement_seen(new, aimed) if s.cur["placed"] else None
        if where == aimed:
            self._event(s, m, f"placement checked: {new[aimed]} new voxels seen in bin "
                        f"{aimed!r}")
        elif where is not None:
            self._event(s, m, f"placement: the object was aimed at bin {aimed!r} but is seen "
                        f"in bin {where!r} ({new[where]} new voxels)")
        elif s.cur["placed"]:
            self._event(s, m, f"PLACEMENT FAILED: nothing new seen in bin {aimed!r} "
                        f"({new[aimed]} new voxels; others: {new}); looking for it on the "
                        "table and floor")
        lost = list(s.mem.drops_unseen)
        for b in dec.bins_with_a_dropped_object(new, aimed, where, len(lost)):
            a = lost.pop()                                 # the latest drop first
            s.mem.update_item(a, bin=b, outcome=FELL_INTO_BIN)
            self._event(s, m, f"{new[b]} new voxels in bin {b!r}, where nothing was placed: "
                        f"the object dropped at attempt {a} is taken to have fallen in there")
        s.mem.drops_unseen = []          # the bins are seen as they are now (_see_bins)
        if s.cur.get("before_pick"):
            s.pending_account = dict(before=s.cur["before_pick"], attempt=k, where=where,
                                     picked_W=np.concatenate(s.cur["picked_W"]))
            if s.cur.get("also_held") is not None:
                p = np.asarray(s.cur["also_held"], float)
                s.mem.carried.append(CarriedReport(p, 0, k, s.cur["before_pick"]["look"],
                                                   where or ""))
                self._event(s, m, f"a second object, picked with attempt {k} near "
                            f"{np.round(p, 3).tolist()}, is reported carried along"
                            + (f" into bin {where!r}" if where else ""))
        scanned = s.cur.get("answer") is not None
        outcome = ("placed" if scanned else "unscanned") if where else (
            "misplaced" if s.cur["placed"] else "dropped")
        s.mem.update_item(k, bin=where or aimed, outcome=outcome)
        s.cur = {}
        q = self._open_q(s.q_perceive)
        steps = [PlayArm((q,))]
        if where is None:
            steps += self._floor_check_from(s, q, "after a failed placement")
        elif dec.placement_uncertain(new, aimed, where):
            self._event(s, m, f"placement uncertain: only {new[where]} new voxels in bin "
                        f"{where!r}; looking at the floor")
            steps += self._floor_check_from(s, q, f"after the uncertain placement of attempt "
                                            f"{k}", attempt=k)
            steps.append(Then("placement_unconfirmed", (k,)))
        self._push(s, *steps, Then("look"))

    def _h_placement_unconfirmed(self, s, m, attempt):
        """After the floor look that checked an uncertain placement: not seen on the floor
        either, the object is reported ``unconfirmed`` (in its bin, or where the head cannot
        see), not placed."""
        k = s.mem.item_index(attempt)
        if k is not None and s.mem.items[k].outcome == "placed":
            s.mem.update_item(attempt, outcome=UNCONFIRMED)
            self._event(s, m, f"the placement of attempt {attempt} in bin "
                        f"{s.mem.items[k].bin!r} is unconfirmed: too little new seen there, "
                        "nothing new on the floor")

    def _account_for_pile(self, s, m, after):
        """After a placement, at the next look from home (``after``, a SceneView): what else
        left the pile with that pick (carried along with the held object), from the look at
        home before the pick."""
        p, s.pending_account = s.pending_account, {}
        for v in vanished_objects(p["before"]["objects_W"], after.objects_W, p["picked_W"]):
            self._event(s, m, f"{v.voxels} voxels of the pile around "
                        f"{np.round(v.centroid_W, 3).tolist()} left with attempt "
                        f"{p['attempt']} and are seen nowhere on the table: another object "
                        f"was carried along" + (f", into bin {p['where']!r}" if p["where"]
                                                else ""))
            s.mem.carried.append(CarriedReport(v.centroid_W, v.voxels, p["attempt"],
                                               p["before"]["look"], p["where"] or ""))

    def _see_bins(self, s, cloud) -> dict:
        """New voxels in each bin since the last home look; updates the memory."""
        new = {}
        for b in self.pile.bins:
            v = frozenset(bin_voxels(cloud, self.pile, b.label))
            new[b.label] = new_voxels(set(s.mem.bin_seen.get(b.label, frozenset())), set(v))
            s.mem.bin_seen[b.label] = v
        return new

    # --- the floor, the base ----------------------------------------------------------------
    def _floor_check_from(self, s, q, why, attempt=-1):
        """Steps: look at the floor round the table from each view the head reaches, then
        back to ``q``. ``attempt``: the item whose uncertain placement the look checks (an
        object newly seen on the floor is taken to be it: not in its bin)."""
        q = np.asarray(q, float)
        steps = []
        for target in floor_views(self.pile):
            try:
                q_look = self.ik.aim_head_at(q, target)
            except MotionError:
                continue
            steps += [PlayArm((q_look,), settle_s=0.1), Look(3, "floor"),
                      Then("floor_seen", (why, attempt))]
        return steps + [PlayArm((q,), settle_s=0.1)]

    def _h_floor_seen(self, s, m, why, attempt=-1):
        s.mode = "look_floor"
        for p in floor_clusters(s.last_look["cloud"], self.pile, s.base_pose):
            if any(np.linalg.norm(p - f.p_W) < 0.03 for f in s.mem.floor_sightings):
                continue
            s.mem.floor_sightings.append(FloorSighting(p, why))
            self._event(s, m, f"object knocked off the table (seen on the floor at "
                        f"{np.round(p, 3).tolist()} m, checked {why}); it is left there")
            if s.mem.drops_unseen:       # the latest object lost at its scan is seen: here
                s.mem.drops_unseen.pop()
            k = s.mem.item_index(attempt) if attempt >= 0 else None
            if k is not None and s.mem.items[k].outcome == "placed":
                s.mem.update_item(attempt, outcome="misplaced")
                self._event(s, m, f"the object of attempt {attempt} is not in bin "
                            f"{s.mem.items[k].bin!r}: it bounced out onto the floor")

    def _base_steps(self, s, goal, *, look_at=None, holding=False):
        """Steps: drive the base to ``goal`` round the table (``reach.base_path``), then (not
        ``holding``) the look pose there (at home: the pile view)."""
        steps = [self._drive(s, goal)]
        at_home = bool(np.allclose(goal, 0.0, atol=1e-6))
        if at_home:
            q = self.q_perceive_home
        else:
            saved = self.ik.base_pose
            self.ik.base_pose = np.asarray(goal, float)
            try:
                q = look_pose(self.ik, self.q_perceive_home, look_at if look_at is not None
                              else [*self.pile.drop_center_m, self.pile.table_height_m])
            finally:
                self.ik.base_pose = saved
        s.q_perceive = q
        if not holding:
            steps.append(PlayArm((self._open_q(q),), settle_s=0.1))
        return steps

    def _drive(self, s, goal) -> MoveBase:
        """The base from where it is to ``goal`` round the table (``reach.base_path``)."""
        path = reach.base_path(np.array(s.base_pose, float), np.asarray(goal, float),
                               self.pile)
        return MoveBase(tuple(np.asarray(p, float) for p in path))

    def _base_goal_for(self, seg, tried, *, view=None, region=None, unlike=()):
        """Where to drive the base to pick ``seg`` from when nothing reaches it from home
        (``reach.reach_poses`` not yet tried here, at most two per place, that the IK
        confirms, and -- given the home look's ``view`` -- where ``grasp_candidates`` on that
        look finds a grasp from there). Returns (side, pose) or None.

        The home look's cloud shows less of the scene than the look from the side will (what
        the pile hides from home is missing), so a grasp it turns down for the scene in the
        way is turned down from the side as well, and the trip is not made: in the pile
        benchmark's reports of sessions 20-21, 14 of 55 trips (40 s of robot time each) found
        no grasp from the side."""
        top = seg.p_W[np.argmax(seg.p_W[:, 2])]
        done = [side for xy, side in tried if np.linalg.norm(xy - top[:2]) < 0.03]
        if len(done) >= 2:
            return None
        for side, pose in reach.reach_poses(top[:2], self.pile, max_shift_m=MAX_BASE_SHIFT_M):
            if side in done or (side == "near" and abs(pose[1]) <= MIN_BASE_SHIFT_M):
                continue
            if self._can_reach_from(pose, top - [0.0, 0.0, 0.01]) and (
                    view is None or self._grasps_from(pose, seg, view, region, unlike)):
                return side, pose
        return None

    def _grasps_from(self, base_pose, seg, view, region, unlike) -> bool:
        """Whether ``grasp_candidates`` finds a grasp of ``seg`` in ``view`` with the base at
        ``base_pose`` (the arm seeded at the look pose there, as it will be), or turns one
        down for want of an IK solution: the segment seen from home gives other grasp centres
        and axes than the look from the side will, and only the scene in the way is the same
        from there (a bridge at the table's far right corner: every candidate from the right
        side without IK from home, picked from there at once after the look there)."""
        saved = np.array(self.ik.base_pose, float)
        self.ik.base_pose = np.asarray(base_pose, float)
        rejected = []
        try:
            top = seg.p_W[np.argmax(seg.p_W[:, 2])]
            q = look_pose(self.ik, self.q_perceive_home,
                          [top[0], top[1], self.pile.table_height_m])
            return bool(grasp_candidates(
                seg, view, self.ik, q, config=self.grasp_config,
                skip=list(region.tried) if region is not None else [], unlike=list(unlike),
                rejected=rejected)) or any(why.startswith("no IK") for _, why in rejected)
        finally:
            self.ik.base_pose = saved

    def _can_reach_from(self, base_pose, p_W) -> bool:
        """Whether the arm, with the base at ``base_pose``, reaches a top-down grasp at
        ``p_W`` and a pre-grasp 8 cm over it (IK only, before driving there)."""
        saved = np.array(self.ik.base_pose, float)
        self.ik.base_pose = np.asarray(base_pose, float)
        try:
            seed = with_hand(self.q_perceive_home, OPEN_HAND_RAD)
            a = expected_approach(p_W, self.ik.X_WB())
            c = self.ik.X_WB().rotation().multiply([1.0, 0.0, 0.0])
            for dz in (0.0, 0.08):
                r = self.ik.solve_grasp(np.asarray(p_W) + [0, 0, dz], a, c, q_seed=seed,
                                        angle_tol_rad=0.35, closing_tol_rad=1.6)
                if r is None:
                    return False
                seed = r.q
            return True
        finally:
            self.ik.base_pose = saved


def _table_xy(view, step: int = 4) -> np.ndarray:
    """x, y of every ``step``-th point the view saw on the bare table top (where a spot was
    in view and empty)."""
    p = view.p_W
    on = np.abs(p[:, 2] - view.table_z_m) <= TABLE_POINT_TOL_M
    return np.ascontiguousarray(p[on][::step, :2])


def _answer_text(answer) -> str:
    label, conf, unknown = answer
    return f"{label!r} {conf:.2f}{' unknown' if unknown else ''}"

