"""Matching joint states to depth frames by their stamps, for the hardware station backends.

On the robot the depth camera and the joint encoders are separate streams: frames arrive at
~30 Hz, joint states at ~100 Hz, each with its own header stamp, asynchronously and with some
latency. The Diagram runs on its own clock. This module turns the two streams into what the
perception systems expect from a station (see ``kiip_drake.station``):

* ``head.depth_image_32f`` / ``head.depth_stamp``: one depth frame and its header stamp, and
* ``arm.state_measured``: the joint state *at that stamp*, interpolated linearly between the two
  joint states that bracket it (``match_stamp``),

so DepthMedianFilter's stamp-skew test passes for every matched frame and fails for nothing else.

The receiver (``StampMatcher``) polls its message source every ``poll_period_s``, keeps a short
buffer of joint states, and matches each new frame once a joint state later than the frame has
arrived. Matched pairs wait in a short queue and are released one per ``release_period_s`` (the
depth filter's period) half a period away from the filter's sampling instants, so the filter sees
every released pair exactly once (a backlog that lasts ``max_backlog_s`` is cut by one pair, so
the latency stays near one frame). Frames that cannot be matched (older than the buffer, a gap
between the bracketing joint states wider than ``max_interpolation_gap_s``, or no later joint
state within ``match_wait_s``) are dropped and counted; they never reach the outputs. When the
frames stop or fall behind the joint states by more than ``max_state_lag_s``,
``arm.state_measured`` carries the newest joint state instead (the sequencer still sees the
arm), and its stamp no longer matches the frame's, so the depth filter rejects the frame.

Faults (sticky, reported on the ``fault`` output, a non-empty string): no joint state or no depth
frame at start-up or for longer than the timeouts, frames that keep failing to match (joint
states stale or on another clock), too many joint states out of order, a frame of the wrong
encoding or size, or an error from the source (e.g. the ROS master died).
"""

import bisect
import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from kiip_drake import station as ports
from kiip_drake.systems.joint_state import NUM_MEASURED, STATE_SIZE, make_state

STATION_FAULT = "station.fault"   # abstract str, "" while healthy (hardware backends only)
STATION_STATS = "station.stats"   # abstract MatchingStats (hardware backends only)


class _Immutable:
    """For frozen values kept in abstract state: Drake copies abstract values with deepcopy,
    and an object that is never mutated can be shared instead (the receiver's state holds depth
    images; copying them on every poll would cost more than the whole pipeline)."""

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


@dc.dataclass(frozen=True)
class JointSample(_Immutable):
    """One joint-state message: stamp (s), q (8,) over MEASURED_JOINTS, v (8,) or None when the
    message carries no velocities, and the sender's sequence number (-1 if none)."""

    stamp_s: float
    q: np.ndarray
    v: np.ndarray | None = None
    seq: int = -1


@dc.dataclass(frozen=True)
class DepthFrame(_Immutable):
    """One decoded depth frame: stamp (s), depth (h, w) float32 in metres (0, NaN, inf invalid),
    and the sender's sequence number (-1 if the transport has none)."""

    stamp_s: float
    depth_m: np.ndarray
    seq: int = -1


class StationInputError(ValueError):
    """A message that cannot be used. ``fatal`` ones (wrong encoding or size) end the scan."""

    def __init__(self, message, *, fatal=True):
        super().__init__(message)
        self.fatal = fatal


@dc.dataclass(frozen=True)
class Match(_Immutable):
    """Result of ``match_stamp``: ``status`` is "matched" (q, v set), "wait" (no joint state later
    than the stamp yet), "too_old" (stamp before the oldest buffered state) or "gap" (the
    bracketing states are further apart than allowed; ``gap_s`` says how far)."""

    status: str
    q: np.ndarray | None = None
    v: np.ndarray | None = None
    gap_s: float = 0.0


def match_stamp(samples, stamp_s: float, max_gap_s: float) -> Match:
    """The joint state at ``stamp_s`` from ``samples`` (JointSamples sorted by strictly increasing
    stamp), interpolated linearly between the bracketing samples t_i <= stamp < t_i+1.

    q is interpolated; v too when both samples carry velocities, otherwise it is the finite
    difference (q_i+1 - q_i) / (t_i+1 - t_i). A stamp at or after the newest sample waits for a
    later one (the bracket must be complete).
    """
    if not samples or stamp_s >= samples[-1].stamp_s:
        return Match("wait")
    if stamp_s < samples[0].stamp_s:
        return Match("too_old")
    stamps = [s.stamp_s for s in samples]
    i = bisect.bisect_right(stamps, stamp_s) - 1
    a, b = samples[i], samples[i + 1]
    gap = b.stamp_s - a.stamp_s
    if gap > max_gap_s:
        return Match("gap", gap_s=gap)
    w = (stamp_s - a.stamp_s) / gap
    q = (1.0 - w) * a.q + w * b.q
    if a.v is not None and b.v is not None:
        v = (1.0 - w) * a.v + w * b.v
    else:
        v = (b.q - a.q) / gap
    return Match("matched", q, v, gap)


@dc.dataclass
class StampMatchingConfig:
    """How the hardware stations match joint states to depth frames, and when they give up.
    Durations are in Diagram (receive) time unless they are about stamps."""

    # Two joint states bracketing a frame's stamp may be at most this far apart (stamps), s.
    max_interpolation_gap_s: float = 0.05
    # A frame waits at most this long (receive time) for a joint state later than its stamp, s.
    match_wait_s: float = 0.25
    # Joint states older than the newest by more than this are forgotten, s.
    joint_buffer_s: float = 2.0
    # The receiver polls its sources at this period, s.
    poll_period_s: float = 1.0 / 120.0
    # One matched pair is released per period (must equal DepthMedianFilter's period), s.
    release_period_s: float = 1.0 / 30.0
    # Matched pairs waiting for release beyond this many are dropped (counted as skipped).
    max_queued_frames: int = 4
    # Frames arrive as fast as they are released, so a backlog (more than one pair waiting
    # after a release) would never drain by itself: one that lasts this long is cut by one
    # pair (counted as skipped), which keeps the latency at about one frame, s.
    max_backlog_s: float = 0.25
    # arm.state_measured is the released frame's joint state unless the newest joint state is
    # newer than that frame by more than this (frames late or stopped): then it is the newest
    # joint state, so the sequencer still sees the arm, and the frame fails the depth filter's
    # stamp-skew test (it is never used with a state not at its stamp), s.
    max_state_lag_s: float = 0.5
    # Faults: no joint state / no depth frame within this long after start, s.
    startup_timeout_s: float = 5.0
    # Faults: no joint state for this long, s.
    joint_state_timeout_s: float = 1.0
    # Faults: no depth frame for this long, s.
    depth_timeout_s: float = 1.5
    # Faults: frames keep arriving but none has matched for this long, s.
    unmatched_timeout_s: float = 1.5
    # Faults: more joint states than this arrived with a stamp before the previous one.
    max_out_of_order_joint_states: int = 5

    def validate(self):
        for f in dc.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"stamp matching field '{f.name}' = {value!r}: expected a "
                                 "positive finite number")
        if self.poll_period_s * 2 > self.release_period_s:
            raise ValueError(f"poll_period_s={self.poll_period_s} must be at most half of "
                             f"release_period_s={self.release_period_s}")


@dc.dataclass
class HardwareCameraConfig:
    """The head depth camera's intrinsics (the real HSR's come from its calibration; the
    defaults are the simulated Xtion's: 640x480, fx = fy = 554.4 px, centre 319.5, 239.5)."""

    width_px: int = 640
    height_px: int = 480
    focal_x_px: float = 554.4
    focal_y_px: float = 554.4
    center_x_px: float = 319.5
    center_y_px: float = 239.5

    def camera_info(self) -> CameraInfo:
        return CameraInfo(self.width_px, self.height_px, self.focal_x_px, self.focal_y_px,
                          self.center_x_px, self.center_y_px)


@dc.dataclass(frozen=True)
class MatchingStats(_Immutable):
    """Counters of a hardware station's receiver (the ``station.stats`` output)."""

    joint_states_received: int = 0
    joint_states_out_of_order: int = 0
    joint_states_duplicate: int = 0
    joint_states_unusable: int = 0
    joint_states_lost: int = 0        # sequence-number gaps (when the transport has them)
    frames_received: int = 0
    frames_lost: int = 0              # sequence-number gaps (when the transport has them)
    frames_matched: int = 0
    frames_unmatched: int = 0
    frames_skipped: int = 0           # matched, but dropped from a full release queue
    frames_released: int = 0
    frames_bad: int = 0

    def as_dict(self) -> dict:
        return dc.asdict(self)


@dc.dataclass(frozen=True)
class _Pair(_Immutable):
    frame: DepthFrame
    q: np.ndarray
    v: np.ndarray


@dc.dataclass(frozen=True)
class _MatcherState(_Immutable):
    start_s: float | None = None
    joints: tuple = ()                 # JointSamples, strictly increasing stamps
    pending: tuple = ()                # (DepthFrame, receipt_s), waiting for a later joint state
    ready: tuple = ()                  # _Pairs waiting for release
    current: _Pair | None = None       # the released pair on the outputs
    seq: int = 0                       # pairs released so far
    next_release_s: float = 0.0
    last_joint_receipt_s: float | None = None
    last_depth_receipt_s: float | None = None
    last_match_receipt_s: float | None = None
    unmatched_recent: int = 0          # frames unmatched since the last match
    last_unmatched: str = ""
    last_unusable: str = ""
    last_out_of_order: str = ""
    cursor: tuple = ()                 # per-source bookkeeping (e.g. the last message keys)
    last_joint_seq: int = -1
    last_frame_seq: int = -1
    backlog_since_s: float | None = None   # since when > 1 pair has waited after a release
    stats: MatchingStats = MatchingStats()
    fault: str = ""


class StampMatcher(LeafSystem):
    """Receives joint states and depth frames from a message source and outputs matched
    (frame, joint state at the frame's stamp) pairs on the station's ports.

    .. pydrake_system::

        name: StampMatcher
        output_ports:
        - state_measured
        - depth_image_32f
        - depth_stamp
        - latest_joint_state
        - fault
        - stats

    Subclasses supply the messages: ``_receive(context, state)`` returns
    ``(joint_samples, frames, errors, cursor)``, where joint samples and frames may also be
    StationInputErrors (unusable messages) and ``cursor`` is the new source bookkeeping stored in
    the state. All of the receiver's state is one abstract state changed only by the periodic
    unrestricted update every ``poll_period_s``; the outputs are functions of it:

    * ``state_measured`` [q, v, stamp]: the released pair's joint state at its frame's stamp;
      the newest joint state instead before the first release and whenever it is newer than the
      released frame by more than ``max_state_lag_s`` (stamp NaN before any joint state).
    * ``depth_image_32f``, ``depth_stamp``: the released frame (all NaN / NaN before any, so the
      depth filter counts them as stale).
    * ``latest_joint_state``: the newest joint state as received (for command timing).
    * ``fault``: "" or the first fault, prefixed with ``name``. ``stats``: MatchingStats.
    """

    def __init__(self, camera_info: CameraInfo, config: StampMatchingConfig, *,
                 joint_source: str, depth_source: str, name: str = "station"):
        super().__init__()
        config.validate()
        self._config = config
        self._w, self._h = camera_info.width(), camera_info.height()
        self._joint_source, self._depth_source = joint_source, depth_source
        self._name = name
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_MatcherState()))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self.state_output = self.DeclareVectorOutputPort(
            "state_measured", STATE_SIZE, self._calc_state, prerequisites_of_calc=ticket)
        self.depth_output = self.DeclareAbstractOutputPort(
            "depth_image_32f", lambda: AbstractValue.Make(ImageDepth32F()), self._calc_depth,
            prerequisites_of_calc=ticket)
        self.stamp_output = self.DeclareVectorOutputPort(
            "depth_stamp", 1, self._calc_stamp, prerequisites_of_calc=ticket)
        self.latest_joint_output = self.DeclareVectorOutputPort(
            "latest_joint_state", STATE_SIZE, self._calc_latest, prerequisites_of_calc=ticket)
        self.fault_output = self.DeclareAbstractOutputPort(
            "fault", lambda: AbstractValue.Make(""),
            lambda c, o: o.set_value(self._get(c).fault), prerequisites_of_calc=ticket)
        self.stats_output = self.DeclareAbstractOutputPort(
            "stats", lambda: AbstractValue.Make(MatchingStats()),
            lambda c, o: o.set_value(self._get(c).stats), prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.poll_period_s, 0.0, self._update)

    # --- for subclasses -------------------------------------------------------------------
    def _receive(self, context, state: _MatcherState):
        raise NotImplementedError

    def check_frame(self, depth_m: np.ndarray, what: str) -> None:
        """Raises a fatal StationInputError unless ``depth_m`` has the camera's size."""
        check_depth_size(depth_m, what, self._w, self._h)

    # --- the update -----------------------------------------------------------------------
    def _get(self, context) -> _MatcherState:
        return context.get_abstract_state(self._state_index).get_value()

    def _update(self, context, state):
        old = self._get(context)
        if old.fault:
            return
        new = self.step(old, context.get_time(), *self._receive(context, old))
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    def step(self, s: _MatcherState, t: float, joints_in, frames_in, errors, cursor):
        """One poll at receive time ``t``: a pure function from the old state and the new
        messages to the new state (public so that tests can drive it with hand-made stamps)."""
        c = self._config
        st = dc.asdict(s.stats)
        fault = ""
        start = t if s.start_s is None else s.start_s
        joints = list(s.joints)
        last_unusable, last_ooo = s.last_unusable, s.last_out_of_order
        last_joint_receipt, last_depth_receipt = s.last_joint_receipt_s, s.last_depth_receipt_s
        last_joint_seq, last_frame_seq = s.last_joint_seq, s.last_frame_seq
        for e in errors:
            fault = fault or str(e)
        for j in joints_in:
            if isinstance(j, StationInputError):
                st["joint_states_unusable"] += 1
                last_unusable = str(j)
                if j.fatal:
                    fault = fault or str(j)
                continue
            st["joint_states_received"] += 1
            last_joint_receipt = t
            if j.seq >= 0:
                if last_joint_seq >= 0 and j.seq > last_joint_seq + 1:
                    st["joint_states_lost"] += j.seq - last_joint_seq - 1
                last_joint_seq = max(last_joint_seq, j.seq)
            if joints and j.stamp_s < joints[-1].stamp_s:
                st["joint_states_out_of_order"] += 1
                last_ooo = (f"stamp {j.stamp_s:.6f} s arrived after {joints[-1].stamp_s:.6f} s")
            elif joints and j.stamp_s == joints[-1].stamp_s:
                st["joint_states_duplicate"] += 1
            else:
                joints.append(j)
        if joints:
            oldest = joints[-1].stamp_s - c.joint_buffer_s
            k = 0
            while k < len(joints) - 2 and joints[k].stamp_s < oldest:
                k += 1
            joints = joints[k:]
        pending = list(s.pending)
        for f in frames_in:
            if isinstance(f, StationInputError):
                st["frames_bad"] += 1
                if f.fatal:
                    fault = fault or str(f)
                continue
            st["frames_received"] += 1
            last_depth_receipt = t
            if f.seq >= 0:
                if last_frame_seq >= 0 and f.seq > last_frame_seq + 1:
                    st["frames_lost"] += f.seq - last_frame_seq - 1
                last_frame_seq = max(last_frame_seq, f.seq)
            pending.append((f, t))
        ready = list(s.ready)
        still_pending = []
        last_match = s.last_match_receipt_s
        unmatched_recent, last_unmatched = s.unmatched_recent, s.last_unmatched
        for frame, receipt in sorted(pending, key=lambda p: p[0].stamp_s):
            m = match_stamp(joints, frame.stamp_s, c.max_interpolation_gap_s)
            reason = ""
            if m.status == "matched":
                ready.append(_Pair(frame, m.q, m.v))
                st["frames_matched"] += 1
                last_match, unmatched_recent = t, 0
                continue
            if m.status == "wait":
                if t - receipt <= c.match_wait_s:
                    still_pending.append((frame, receipt))
                    continue
                newest = joints[-1].stamp_s if joints else math.nan
                reason = (f"no joint state later than its stamp within {c.match_wait_s} s "
                          f"(newest joint state is {frame.stamp_s - newest:.3f} s older than "
                          "the frame)") if joints else "no joint state at all"
            elif m.status == "too_old":
                reason = (f"its stamp is {joints[0].stamp_s - frame.stamp_s:.3f} s older than "
                          "the oldest buffered joint state")
            else:
                reason = (f"the joint states around its stamp are {m.gap_s:.3f} s apart "
                          f"(max_interpolation_gap_s = {c.max_interpolation_gap_s})")
            st["frames_unmatched"] += 1
            unmatched_recent += 1
            last_unmatched = f"frame stamped {frame.stamp_s:.6f} s: {reason}"
        if len(still_pending) > 60:   # a burst of frames with no joint states: bound memory
            st["frames_unmatched"] += len(still_pending) - 60
            unmatched_recent += len(still_pending) - 60
            still_pending = still_pending[-60:]
        pending = still_pending
        current, seq, next_release = s.current, s.seq, s.next_release_s
        if s.start_s is None:
            next_release = t + 0.5 * c.release_period_s
        backlog_since = s.backlog_since_s
        if t >= next_release - 1e-9:
            if len(ready) > c.max_queued_frames:
                st["frames_skipped"] += len(ready) - c.max_queued_frames
                ready = ready[-c.max_queued_frames:]
            if ready:
                current, ready = ready[0], ready[1:]
                seq += 1
                st["frames_released"] += 1
            if len(ready) < 2:
                backlog_since = None
            elif backlog_since is None:
                backlog_since = t
            elif t - backlog_since >= c.max_backlog_s - 1e-9:
                ready, backlog_since = ready[1:], t
                st["frames_skipped"] += 1
            P = c.release_period_s
            next_release = (math.floor((t - 0.5 * P) / P + 1e-6) + 1.5) * P
        if not fault:
            fault = self._health(t, start, joints, last_joint_receipt, last_depth_receipt,
                                 last_match, unmatched_recent, last_unmatched, last_unusable,
                                 st)
        if not fault and st["joint_states_out_of_order"] > c.max_out_of_order_joint_states:
            fault = (f"{st['joint_states_out_of_order']} joint states on {self._joint_source} "
                     f"arrived out of order (more than max_out_of_order_joint_states = "
                     f"{c.max_out_of_order_joint_states}); the last: {last_ooo}")
        if fault:
            fault = f"{self._name}: {fault}"
        return _MatcherState(
            start_s=start, joints=tuple(joints), pending=tuple(pending), ready=tuple(ready),
            current=current, seq=seq, next_release_s=next_release,
            last_joint_receipt_s=last_joint_receipt, last_depth_receipt_s=last_depth_receipt,
            last_match_receipt_s=last_match, unmatched_recent=unmatched_recent,
            last_unmatched=last_unmatched, last_unusable=last_unusable,
            last_out_of_order=last_ooo, cursor=cursor, last_joint_seq=last_joint_seq,
            last_frame_seq=last_frame_seq, backlog_since_s=backlog_since,
            stats=MatchingStats(**st), fault=fault)

    def _health(self, t, start, joints, last_joint, last_depth, last_match, unmatched_recent,
                last_unmatched, last_unusable, st) -> str:
        c = self._config
        if last_joint is None:
            if t - start > c.startup_timeout_s:
                extra = f" (unusable messages: {last_unusable})" if last_unusable else ""
                return (f"no joint state on {self._joint_source} within "
                        f"{c.startup_timeout_s} s of start{extra}")
        elif t - last_joint > c.joint_state_timeout_s:
            return (f"no joint state on {self._joint_source} for {t - last_joint:.2f} s "
                    f"(joint_state_timeout_s = {c.joint_state_timeout_s})")
        if last_depth is None:
            if t - start > c.startup_timeout_s:
                return (f"no depth frame on {self._depth_source} within "
                        f"{c.startup_timeout_s} s of start")
        elif t - last_depth > c.depth_timeout_s:
            return (f"no depth frame on {self._depth_source} for {t - last_depth:.2f} s "
                    f"(depth_timeout_s = {c.depth_timeout_s}; {st['frames_received']} received "
                    "so far)")
        if last_joint is not None and last_depth is not None and unmatched_recent > 0:
            since = start if last_match is None else last_match
            if t - since > c.unmatched_timeout_s:
                span = (f"joint states span [{joints[0].stamp_s:.3f}, {joints[-1].stamp_s:.3f}]"
                        " s" if joints else "no joint states")
                return (f"{unmatched_recent} depth frames on {self._depth_source} in the last "
                        f"{t - since:.2f} s had no joint state on {self._joint_source} to "
                        f"interpolate at their stamps (joint states stale, or on another "
                        f"clock?); {span}; last: {last_unmatched}")
        return ""

    # --- outputs --------------------------------------------------------------------------
    def _calc_state(self, context, output):
        s = self._get(context)
        p = s.current
        if p is not None and s.joints[-1].stamp_s - p.frame.stamp_s <= self._config.max_state_lag_s:
            output.SetFromVector(make_state(p.q, p.v, p.frame.stamp_s))
        else:
            self._calc_latest(context, output)

    def _calc_latest(self, context, output):
        s = self._get(context)
        if s.joints:
            j = s.joints[-1]
            v = j.v if j.v is not None else np.zeros(NUM_MEASURED)
            output.SetFromVector(make_state(j.q, v, j.stamp_s))
        else:
            output.SetFromVector(make_state(np.zeros(NUM_MEASURED), np.zeros(NUM_MEASURED),
                                            math.nan))

    def _calc_depth(self, context, output):
        s = self._get(context)
        image = ImageDepth32F(self._w, self._h)
        image.mutable_data[:, :, 0] = np.nan if s.current is None else s.current.frame.depth_m
        output.set_value(image)

    def _calc_stamp(self, context, output):
        s = self._get(context)
        output.SetAtIndex(0, math.nan if s.current is None else s.current.frame.stamp_s)

    def released_count(self, context) -> int:
        return self._get(context).seq


def check_depth_size(depth_m: np.ndarray, what: str, width: int, height: int) -> None:
    """Raises a fatal StationInputError unless ``depth_m`` is ``height`` x ``width``."""
    h, w = depth_m.shape[:2]
    if (w, h) != (width, height):
        raise StationInputError(f"depth image {what} is {w}x{h}, expected {width}x{height} "
                                "(the station's camera config)")


def positions_by_name(names, values, wanted, what) -> np.ndarray:
    """Picks ``wanted`` joint names out of (``names``, ``values``); raises a non-fatal
    StationInputError naming the missing joints."""
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in wanted if n not in index]
    if missing:
        raise StationInputError(f"{what} lacks joints {missing}", fatal=False)
    if len(values) < len(names):
        raise StationInputError(f"{what} has {len(names)} names but {len(values)} values",
                                fatal=False)
    return np.array([values[index[n]] for n in wanted], float)


@dc.dataclass
class HardwareStation:
    """A built hardware station Diagram and its handles."""

    diagram: object
    camera_info: object
    matcher: StampMatcher
    config: object
    close: object = lambda: None
    # The robot moves in real time: a Simulator running this station must be paced at this
    # rate (Simulator.set_target_realtime_rate), or its timeouts mean nothing.
    realtime_rate: float = 1.0

    def stats(self, root_context) -> dict:
        ctx = self.matcher.GetMyContextFromRoot(root_context)
        return self.matcher.stats_output.Eval(ctx).as_dict()


def export_station_ports(builder, matcher, arm_input, hand_input, fault_output=None):
    """Exports a hardware station's ports: the commands into ``arm_input`` / ``hand_input``,
    ``station.STATION_PORTS`` from the matcher, and the hardware diagnostics (``station.fault``
    from ``fault_output``, the matcher's by default)."""
    ports.export_body_command_inputs(builder, arm_input)
    builder.ExportInput(hand_input, ports.HAND_POSITION_COMMANDED)
    builder.ExportOutput(matcher.state_output, ports.ARM_STATE_MEASURED)
    builder.ExportOutput(matcher.depth_output, ports.DEPTH_IMAGE)
    builder.ExportOutput(matcher.stamp_output, ports.DEPTH_STAMP)
    builder.ExportOutput(fault_output or matcher.fault_output, STATION_FAULT)
    builder.ExportOutput(matcher.stats_output, STATION_STATS)
