"""The fusion's stream policy, without a transport or a clock: what the service and the
offline replay both run, so that offline = live holds by construction.

Inputs come as ``(kind, payload)`` with the time they arrived (``now``, seconds on any
monotonic clock): ``imu:<id>``, ``wheels``, ``pose`` (encoded messages, or the Structs
themselves from an in-process source), ``cal`` (an IMU's calibration), ``health``,
``alive`` and ``gone`` (a source's status and liveliness). The streams are merged into
one time order (:mod:`chairodom.common.time_merge`): wheel readings at their true instant
``t - wheel_latency_s``, the IMUs first at ties (in the order given; the first IMU sets
the output rate), absolute pose fixes (never waited for) where their time puts them.

- **Start.** The filter starts at the first IMU's first calibrated sample, with each
  further IMU whose calibration is stamped within ``wait_others_s`` of it (by the
  stamps: the arrival order of a replay as fast as possible does not decide; an IMU
  that never rests is left out when its stream ends, or live when the first IMU's
  samples are that far on); what came meanwhile (live: the last ``HOLD_S``), it takes
  then, from that sample's stamp on. A restarted fusion goes on from its
  checkpoint, with what the sources published since, from their histories.
- **Order.** A sample waits up to ``max_wait_s`` (0.5 s) for the other streams: past the
  wheels' latency and period, so the filter sees the offline replay's order. With
  ``max_wait_s=None`` it waits for certainty (the offline replay, replays as fast as
  possible): the exact, deterministic order.
- **Publish at once.** Live, each first-IMU sample's pose goes out as the sample arrives,
  the filter's estimate carried through the samples still waiting
  (:mod:`chairodom.common.lookahead`); a sample the filter takes without one having gone
  out (filled from a history) goes out then.
- **Gaps.** A stream whose stamps skip more than ``fill_gap_s`` lost samples on the way:
  those its source still holds come from its history; late by then, the stage takes
  them in by a re-run (:mod:`chairodom.common.late_inputs`).
- **End.** A stream ends only at its source's explicit end (its status says ``done``),
  once its data stop coming. A source whose liveliness token vanishes (it died, the
  router restarted) is waited for, ``source_timeout_s`` from its last data; back in
  time, its gap is filled from its history; not back, its stream ends there and
  :meth:`FusionLoop.incomplete` names it. In a finite run a source silent that long
  counts as gone whether or not word of its token came.

Everything outside is a callback of :class:`LoopIO`: publishing, asking for a
calibration, fetching a history, the health report, the checkpoint.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar, cast

import msgspec

from chairodom.common.errors import CalibrationError, DecodeError, log_rejected
from chairodom.common.fusion import FusionConfig
from chairodom.common.lookahead import Lookahead
from chairodom.common.messages import (
    FusedOdometry,
    FusionCheckpoint,
    ImuCalibration,
    ImuSample,
    Message,
    PoseFix,
    StageHealth,
    WheelOdometry,
    decode,
    imu_service_name,
)
from chairodom.common.time_merge import TimeMerger
from chairodom.common.validate import StampGuard, check_imu
from chairodom.services.fusion.stage import FusionStage, finite_output

__all__ = ["END_QUIET_S", "FusionLoop", "LoopIO", "LoopOptions"]

END_QUIET_S = 0.5  # a stream whose source is done or gone ends after this long without data
ASK_EVERY_S = 2.0  # how often the calibrations still missing are asked for
HOLD_S = 60.0  # inputs before the start are kept this long (s of arrivals)
GAP_RETRY_S, GAP_TRIES = 0.5, 4  # a lost stretch's history asked again this often

log = logging.getLogger("chairodom.fusion")

M = TypeVar("M", bound=Message)
Payload = bytes | msgspec.Struct


@dataclass(frozen=True)
class LoopOptions:
    imus: tuple[str, ...] = ("0",)  # the first sets the output rate
    # How long the filter waits for the other streams (s); None: until they are certain.
    max_wait_s: float | None = 0.5
    # A stream whose stamps skip more than this lost samples: fetched from its history.
    fill_gap_s: float = 0.25
    exit_when_done: bool = False
    # How long a source whose liveliness token vanished is waited for (s from its last
    # data) before its stream is taken as cut short.
    source_timeout_s: float = 30.0
    report_every_s: float = 1.0  # health (and checkpoint) period
    # How late a wheel reading or fix may come and still be taken in exactly (a re-run);
    # 0 for inputs known to come in order (the offline replay: no copies to keep).
    keep_s: float = 10.0
    # How long (s of the first IMU's stamps) the start waits for the other IMUs.
    wait_others_s: float = 5.0

    def sources(self) -> dict[str, str]:
        """Health service name -> merged stream."""
        return {imu_service_name(i): f"imu:{i}" for i in self.imus} | {"encoder": "wheels"}


@dataclass
class _Gap:
    """A stretch of a stream lost on the way: stamps strictly between ``lo`` and ``hi``."""

    kind: str
    lo: float
    hi: float
    got: set[float] = field(default_factory=set)  # the stamps filled so far
    tries: int = 0
    next_try: float = 0.0


def _nothing(*_: object) -> None:
    pass


@dataclass
class LoopIO:
    """What the loop does outside itself."""

    publish: Callable[[FusedOdometry], None]
    ask: Callable[[list[str]], object] = _nothing  # request these IMUs' calibrations
    fetch: Callable[[str, float], list[bytes]] | None = None  # a stream's history since t
    # (counts, status, last_error, final): every report_every_s, and once at the end
    report: Callable[[dict[str, int], str, str, bool], None] = _nothing
    save: Callable[[FusionCheckpoint], None] | None = None  # the checkpoint, with the report
    trace: Callable[[str, msgspec.Struct], None] | None = None  # inputs as the filter takes them


def _decoded(payload: Payload, kind: type[M]) -> M:
    return payload if isinstance(payload, kind) else decode(cast(bytes, payload), kind)


class FusionLoop:
    """Inputs -> merger -> :class:`FusionStage` -> published poses (see the module)."""

    def __init__(
        self,
        o: LoopOptions,
        io: LoopIO,
        cals: list[ImuCalibration] | tuple[ImuCalibration, ...] = (),
        cfg: FusionConfig | None = None,
        resume: FusionCheckpoint | None = None,
    ) -> None:
        self.o, self.io, self.cfg, self.resume = o, io, cfg, resume
        self.sources = o.sources()
        self.merger: TimeMerger[Message] = TimeMerger(
            o.max_wait_s, [f"imu:{i}" for i in o.imus] + ["wheels"], optional=["pose"]
        )
        self.stage: FusionStage | None = None
        self.latency = 0.0
        self.cals: dict[str, ImuCalibration] = {}
        self.pending: deque[tuple[str, Payload, float]] = deque()  # inputs before the start
        self.first_primary_t: float | None = None  # the first IMU's first (calibrated) sample
        self.last_primary_t = -math.inf  # and its newest before the start
        self.left_out: list[str] = []  # further IMUs not calibrated in time
        self.t_start: float | None = None  # the stamp the filter starts at
        self.before_start = 0  # inputs stamped before it: dropped
        self.rejected_decode = 0
        self.next_ask = 0.0
        self.next_report = 0.0
        self.seen: dict[str, float] = {}  # stream -> when its last message arrived
        self.replayed: dict[str, float] = {}  # stream -> last stamp taken from its history
        self.from_history = 0  # live samples dropped as already replayed from a history
        self.late_since: float | None = None  # since when late inputs wait
        self.stamps: dict[str, StampGuard] = {}  # stream -> its stamps so far
        self.ending: dict[str, float] = {}  # stream -> when its source said it is done
        self.vanished: dict[str, float] = {}  # stream -> when its source's token went
        self.cut: list[str] = []  # streams whose source vanished for good: what they lack
        self.filled = 0  # samples lost on the way, taken from the sources' histories
        self.gaps: list[_Gap] = []  # lost stretches whose history is to be asked again
        self.unfilled = 0  # lost stretches their sources' histories did not have
        self.notes: dict[str, str] = {}  # what each source last said it is doing
        self.look = Lookahead() if o.max_wait_s is not None else None
        self.primary = f"imu:{o.imus[0]}"
        self.shown: set[float] = set()  # stamps published ahead, lately
        self.shown_q: deque[float] = deque()
        self.rebase_due = False  # the filter took a correction the lookahead lacks
        self.last_out: FusedOdometry | None = None  # the filter's latest output
        for c in cals:
            self._calibration(c, 0.0)

    # -- what the shell calls -------------------------------------------------------

    def take(self, kind: str, payload: Payload, now: float) -> None:
        """One input (a bad payload is counted and logged, never raised)."""
        try:
            self._take(kind, payload, now)
        except DecodeError as err:
            self.rejected_decode += 1
            n = self.rejected_decode
            log_rejected(log, n, "rejected payload (%d so far): %s", n, err)

    def step(self, now: float, idle: bool) -> bool:
        """Release, settle and report what is due at ``now`` (``idle``: no input is
        waiting to be taken); True when a finite run is over."""
        if self.stage is None and now >= self.next_ask:
            self.io.ask(self._missing())  # the IMU services may have calibrated before us
            self.next_ask = now + ASK_EVERY_S
        if idle:
            self._end_streams(now)
        if self.gaps:
            self._retry_gaps(now)
        if self.stage is not None:
            self._release(now)
            self._settle(now, idle)
            self._carry()
        return self._report(now, idle)

    def timeout(self, now: float) -> float:
        """How long the shell may wait for the next input before :meth:`step` is due."""
        deadline = self.merger.next_deadline()
        return 0.2 if deadline is None else max(0.0, deadline - now)

    def incomplete(self) -> str | None:
        """Why the output is cut short, if it is (a source vanished for good)."""
        if not self.cut:
            return None
        return (
            f"the run is incomplete: the source of {', '.join(self.cut)} vanished and did "
            f"not come back within {self.o.source_timeout_s:.0f} s"
        )

    def counts(self) -> dict[str, int]:
        """The health counters (the stage's, the engine's, the loop's)."""
        st, m = self.stage, self.merger
        held = {"pending": len(self.pending), "before_start": self.before_start}
        if st is None:
            return held
        return (
            held
            | st.counts.as_dict()
            | {f"engine_{k}": v for k, v in st.engine.counts.items()}
            | {"rejected_decode": self.rejected_decode, "released_late": m.released_late}
            | {"reordered": m.reordered, "from_history": self.from_history}
            | {"filled": self.filled, "unfilled": self.unfilled}
            | st.late_counts()
        )

    # -- the start ------------------------------------------------------------------

    def _missing(self) -> list[str]:
        return [i for i in self.o.imus if i not in self.cals]

    def _calibration(self, cal: ImuCalibration, now: float) -> None:
        """One IMU's calibration; the stage starts once it is known which join."""
        if self.stage is not None or cal.imu not in self.o.imus or cal.imu in self.cals:
            return
        self.cals[cal.imu] = cal
        log.info("calibration of IMU %s received", cal.imu)
        self._try_start(now)

    def _joins(self, imu: str) -> bool | None:
        """Whether a further IMU joins the start (None: not known yet). By the stamps, so
        that the arrival order (a replay as fast as possible) does not decide: it joins
        if its calibration is stamped within ``wait_others_s`` of the first IMU's first
        calibrated sample; not if it is later, or its stream ended without one, or
        (live, where nothing is waited for long) the first IMU's samples are that far on."""
        t0 = self.first_primary_t
        cal = self.cals.get(imu)
        if cal is not None:
            return None if t0 is None else cal.t < t0 + self.o.wait_others_s
        stream = f"imu:{imu}"
        if stream in self.ending or self.merger.ended(stream):
            return False
        live_on = self.o.max_wait_s is not None and t0 is not None
        if live_on and self.last_primary_t - cast(float, t0) >= self.o.wait_others_s:
            return False
        return None

    def _try_start(self, now: float) -> None:
        if self.stage is not None or self.o.imus[0] not in self.cals:
            return
        joins = {i: self._joins(i) for i in self.o.imus[1:]}
        if any(j is None for j in joins.values()):
            return
        self.left_out = [i for i, j in joins.items() if not j]
        self._make_stage(now)

    def _make_stage(self, now: float) -> None:
        """The stage, with the IMUs that join (a restarted fusion from its checkpoint,
        then what the sources published meanwhile); the inputs held go in once the first
        IMU's first sample is there."""
        first, *more = (self.cals[i] for i in self.o.imus if i not in self.left_out)
        if self.left_out:
            log.warning("IMU %s not calibrated within %.0f s of the first: fusing without it",
                        ",".join(self.left_out), self.o.wait_others_s)  # fmt: skip
        self.stage = FusionStage(first, self.cfg, more, keep_s=self.o.keep_s)
        self.latency = first.wheel_latency_s
        ids = [i for i in self.o.imus if i not in self.left_out]
        log.info("fusing IMUs %s (wheel latency %.3f s)", ",".join(ids), self.latency)
        if self.resume is not None:
            self.stage.engine.resume(self.resume)
            f = self.resume.fused
            log.info("resumed: x %.3f m, y %.3f m, yaw %.3f rad (t %.3f)",
                     f.x, f.y, f.yaw, f.t)  # fmt: skip
            self.t_start = self.resume.t  # it goes on from there
            self._replay_history(self.resume.t, now)
        if self.t_start is not None or self.first_primary_t is not None:
            self._flush()

    def _hold(self, kind: str, payload: Payload, now: float) -> None:
        """An input before the filter can take it: kept (live: ``HOLD_S`` of arrivals;
        waiting for certainty, all of them, as the decision may wait for the end). A
        first-IMU sample is kept decoded: its stamp decides the start."""
        sample: ImuSample | None = None
        if kind == self.primary:
            with contextlib.suppress(DecodeError):  # refused and counted when taken
                sample = _decoded(payload, ImuSample)
        q = self.pending
        q.append((kind, payload if sample is None else sample, now))
        while self.o.max_wait_s is not None and q[0][2] < now - HOLD_S:
            q.popleft()
            self.before_start += 1
        if sample is None or not math.isfinite(sample.t):
            return
        if self.first_primary_t is None:
            self.first_primary_t = sample.t
        self.last_primary_t = max(self.last_primary_t, sample.t)
        if self.stage is None:
            self._try_start(now)
        else:
            self._flush()

    def _flush(self) -> None:
        """The inputs held, from the start on (the first IMU's first sample): those
        stamped before it have nothing to correct, the filter begins there."""
        held, self.pending = self.pending, deque()
        if self.t_start is None:
            self.t_start = self._first_stamp(held)
        for k, p, t in held:
            m = self._from_start(k, p)
            if m is not None:
                self.take(k, m, t)

    def _first_stamp(self, held: deque[tuple[str, Payload, float]]) -> float:
        for k, p, _ in held:
            if k == self.primary and isinstance(p, ImuSample) and math.isfinite(p.t):
                return p.t
        return -math.inf  # none sound: the stage refuses and counts them as they go in

    def _from_start(self, kind: str, payload: Payload) -> Payload | None:
        """A held input, decoded, if it is stamped at or after the start (None, counted,
        if before; as it came if it does not decode: refused and counted when taken)."""
        if kind not in self.merger.last_key:
            return payload
        try:
            msg = _decoded(payload, _KINDS.get(kind, ImuSample))
        except DecodeError:
            return payload
        key = msg.t - self.latency if kind == "wheels" else msg.t
        assert self.t_start is not None  # set by _flush, the only caller
        if key >= self.t_start or not math.isfinite(key):
            return msg
        self.before_start += 1
        return None

    def _replay_history(self, since: float, now: float) -> None:
        """What the sources published while no fusion ran, from their histories: taken
        in before anything live, so the restart loses nothing the sources still hold."""
        if self.io.fetch is None:
            return
        for kind, stream in self._streams().items():
            payloads = self.io.fetch(stream, since)
            for p in payloads:
                self.take(kind, p, now)
            if payloads:
                self.replayed[kind] = self.merger.last_key[kind]
            log.info("history of %s: %d messages since t=%.3f", stream, len(payloads), since)

    # -- inputs ---------------------------------------------------------------------

    def _take(self, kind: str, payload: Payload, now: float) -> None:
        """One input into the merger (raises DecodeError for a bad payload)."""
        if kind == "cal":
            self._calibration(_decoded(payload, ImuCalibration), now)
        elif kind == "health":
            h = _decoded(payload, StageHealth)
            stream = self.sources.get(h.service)
            if stream is None:
                return  # not one of ours
            if h.note:
                self.notes[h.service] = h.note
            if h.status == "done":  # the end, once its data in flight have come
                self.ending.setdefault(stream, now)
                self.vanished.pop(stream, None)
                self._try_start(now)  # an IMU that ends uncalibrated is left out
        elif kind in ("gone", "alive"):
            self._liveliness(kind == "gone", self.sources.get(_name(payload)), now)
        elif kind not in self.merger.last_key:
            raise DecodeError(f"no stream {kind!r} here (streams: {list(self.merger.last_key)})")
        elif self.t_start is None:
            self._hold(kind, payload, now)
        else:
            self._sample(kind, payload, now)

    def _liveliness(self, gone: bool, stream: str | None, now: float) -> None:
        """A source's token went (not an end: it may come back, as after a router
        restart) or came back."""
        if stream is None:
            return
        if not gone:
            if self.vanished.pop(stream, None) is not None:
                log.info("%s is back", stream)
        elif stream not in self.ending and not self.merger.ended(stream):  # not after its end
            self.vanished.setdefault(stream, now)
            log.warning("%s vanished: waiting up to %.0f s for it", stream,
                        self.o.source_timeout_s)  # fmt: skip

    def _sample(self, kind: str, payload: Payload, now: float, fill: bool = True) -> None:
        """A wheel reading, IMU sample or pose fix into the merger, keyed by its stamp
        (the wheels' less their latency); ``fill``: first what its stream lost before it."""
        msg = _decoded(payload, _KINDS.get(kind, ImuSample))
        key = msg.t - self.latency if kind == "wheels" else msg.t
        if not math.isfinite(key):
            self._apply(kind, msg, now)  # the stage refuses and counts it: it has no place
            return
        if kind != "pose":
            self.seen[kind] = now
            if fill:
                self._fill(kind, msg.t, now)
        if kind == "pose" or self._fresh(kind, key):
            self.merger.push(kind, key, msg, now)
            if fill and kind == self.primary and self.look is not None:
                self._ahead(cast(ImuSample, msg))

    def _ahead(self, s: ImuSample) -> None:
        """Publish the estimate at a newly arrived IMU sample at once (see ``look``)."""
        if self.stage is None or check_imu(s) is not None:
            return  # the stage refuses and counts it when it comes to it
        assert self.look is not None  # called only with a lookahead
        out = self.look.add(self.stage.engine, s)
        if out is None or not finite_output(out):
            return
        self.io.publish(out)
        self.shown.add(out.t)
        self.shown_q.append(out.t)
        while len(self.shown_q) > 100_000 or (self.shown_q and self.shown_q[0] < out.t - 30.0):
            self.shown.discard(self.shown_q.popleft())

    def _fill(self, kind: str, t: float, now: float) -> None:
        """A stream whose stamps skip ahead lost samples on the way (a router restart, a
        stalled source whose link the router dropped): those its source still holds, from
        its history, go in before this one. Late by then, the stage takes them in by a
        re-run (see :class:`~chairodom.common.late_inputs.LateInputs`). A history not
        reachable yet (its source still reconnecting) is asked again, ``GAP_RETRY_S``
        apart, until the gap is covered or ``GAP_TRIES`` asks went unanswered."""
        guard = self.stamps.setdefault(kind, StampGuard())  # a stray stamp is no reference
        last = guard.last
        if last is not None and self.io.fetch is not None and t - last > self.o.fill_gap_s:
            gap = _Gap(kind, last, t, next_try=now + GAP_RETRY_S)
            self._fetch_gap(gap, now, guard)
            if not self._covered(gap):
                self.gaps.append(gap)
        guard.check(t)

    def _fetch_gap(self, gap: _Gap, now: float, guard: StampGuard | None = None) -> None:
        kind_of = _KINDS.get(gap.kind, ImuSample)
        got = 0
        assert self.io.fetch is not None  # a gap is kept only with a history to fetch
        for p in self.io.fetch(self._streams()[gap.kind], gap.lo):
            try:
                stamp = decode(p, kind_of).t
                if gap.lo < stamp < gap.hi and stamp not in gap.got:
                    self._sample(gap.kind, p, now, fill=False)
                    if guard is not None:
                        guard.check(stamp)
                    gap.got.add(stamp)
                    got += 1
            except DecodeError:
                self.rejected_decode += 1
        self.filled += got
        if got:
            log.info("%s: %d samples lost in %.2f s, filled from the history", gap.kind, got,
                     gap.hi - gap.lo)  # fmt: skip

    def _covered(self, gap: _Gap) -> bool:
        """No hole left in the gap longer than a stream may skip."""
        pts = sorted([gap.lo, *gap.got, gap.hi])
        return max(b - a for a, b in itertools.pairwise(pts)) <= self.o.fill_gap_s

    def _retry_gaps(self, now: float) -> None:
        for gap in list(self.gaps):
            if now < gap.next_try:
                continue
            gap.tries += 1
            gap.next_try = now + GAP_RETRY_S
            self._fetch_gap(gap, now)
            if self._covered(gap):
                self.gaps.remove(gap)
            elif gap.tries >= GAP_TRIES:
                self.gaps.remove(gap)
                self.unfilled += 1
                log.warning("%s: %.2f s from t=%.3f lost, not in its source's history",
                            gap.kind, gap.hi - gap.lo, gap.lo)  # fmt: skip

    def _streams(self) -> dict[str, str]:
        """Merged stream -> its source's history stream."""
        return {f"imu:{i}": f"imu/{i}" for i in self.o.imus} | {"wheels": "odom/wheels"}

    def _fresh(self, kind: str, key: float) -> bool:
        """False for a live sample the history replay gave already (counted)."""
        if key > self.replayed.get(kind, -math.inf):
            return True
        self.from_history += 1
        return False

    # -- the filter -----------------------------------------------------------------

    def _end_streams(self, now: float) -> None:
        """A source that said it is done, or whose liveliness token went (it exited, or
        died), has ended once its data stop coming: that word travels on other keys (the
        token's removal even ahead of data queued behind a slow link), so data of the
        stream may still be on the way. Called with no input waiting: ``seen`` is current."""
        for stream, at in list(self.ending.items()):
            if now - max(at, self.seen.get(stream, -math.inf)) > END_QUIET_S:
                self.merger.end(stream)
                del self.ending[stream]
        if self.o.exit_when_done:  # a finite run: silence that long is a source gone too
            for stream, at in self.seen.items():  # (its token's removal may never reach us)
                quiet = now - at > self.o.source_timeout_s
                if quiet and stream not in self.ending and not self.merger.ended(stream):
                    self.vanished.setdefault(stream, at)
        for stream, at in list(self.vanished.items()):
            if now - max(at, self.seen.get(stream, -math.inf)) > self.o.source_timeout_s:
                last = self.stamps[stream].last if stream in self.stamps else None
                self.cut.append(f"{stream} (its last data t={last:.3f})" if last else stream)
                log.error("%s vanished for %.0f s: its stream ends here, cut short", stream,
                          self.o.source_timeout_s)  # fmt: skip
                self.merger.end(stream)
                del self.vanished[stream]

    def _release(self, now: float) -> None:
        for which, msg in self.merger.pop(now):
            self._apply(which, msg, now)

    def _carry(self) -> None:
        """Move the lookahead's start to the filter now: from scratch after a correction
        it lacks (a wheel reading, a fix, a re-run), else by letting go of what the filter
        has taken."""
        assert self.stage is not None  # called once the filter runs
        look, engine = self.look, self.stage.engine
        if look is None:
            return
        if self.rebase_due or not look.started:
            first = not look.started
            look.rebase(engine, self.last_out)
            self.rebase_due = False
            if first and look.started:  # what arrived before it could go out, in order
                for s in self.merger.waiting(self.primary):
                    self._ahead(cast(ImuSample, s))
        else:
            look.trim(engine, self.last_out)

    def _settle(self, now: float, idle: bool) -> None:
        """Late inputs into the estimate (one re-run from a copy before them): when no
        input is waiting, so a backlog arriving as a burst costs one re-run, or after
        0.2 s of waiting."""
        assert self.stage is not None  # called once the filter runs
        if not self.stage.waiting:
            self.late_since = None
            return
        if self.late_since is None:
            self.late_since = now
        if idle or now - self.late_since > 0.2:
            stage = self.stage
            for out in stage.settle():
                if out.t not in self.shown:  # late, but never out: the exact one now
                    self.io.publish(out)
            self.rebase_due |= stage.rerun
            self.late_since = None

    def _apply(self, which: str, msg: Message, now: float) -> None:
        """One released item through the stage; what it estimates goes out."""
        stage, trace = self.stage, self.io.trace
        assert stage is not None  # items are released once the filter runs
        if which == "wheels":
            if trace is not None:
                trace("wheels", msg)
            out = stage.on_wheels(cast(WheelOdometry, msg), self._imu_silent(now))
            self.rebase_due = True
        elif which == "pose":
            stage.on_pose(cast(PoseFix, msg))
            self.rebase_due = True
            return
        else:
            if which == self.primary and trace is not None:
                trace("imu", msg)
            out = stage.on_imu(cast(ImuSample, msg))
            if out is not None and which == self.primary:
                self.last_out = out
        # Wheels: only while the IMU is silent (they carry the estimate). An IMU sample's:
        # unless it went out ahead (live), e.g. one filled from a history.
        if out is not None and (which == "wheels" or out.t not in self.shown):
            self.io.publish(out)

    def _imu_silent(self, now: float) -> bool | None:
        """Live: whether the first IMU has been silent (arrivals) for longer than the
        engine's IMU gap. Waiting for certainty (replays), or once the first IMU's
        stream is ending (its source done, or ended): the stamps decide. An ending
        stream is no gap to bridge, and its last wheel reading, released only when the
        stream ends, would otherwise always find it silent (one pose more than offline)."""
        p = self.primary
        if self.o.max_wait_s is None or p in self.ending or self.merger.ended(p):
            return None
        assert self.stage is not None  # called from _apply, once the filter runs
        gap = self.stage.engine.cfg.max_imu_gap_s
        seen = self.seen.get(self.primary)
        return seen is not None and now - seen > gap

    def _silent(self, now: float, after_s: float = 1.0) -> list[str]:
        """The streams that have spoken before and not for ``after_s``: what degrades."""
        m = self.merger
        return [
            f"{k} for {now - t:.1f} s"
            for k, t in sorted(self.seen.items())
            if now - t > after_s and not m.ended(k)
        ]

    def _report(self, now: float, idle: bool) -> bool:
        """Health now and then; True when a finite run is over."""
        m = self.merger
        ended = all(m.ended(s) for s in self.sources.values())
        done = self.o.exit_when_done and ended and not len(m) and idle  # nothing left to take
        due = now >= self.next_report
        if due:
            self.next_report = now + self.o.report_every_s
        if self.stage is None:
            waiting = "waiting for the calibration of IMU " + ",".join(self._missing())
            if self.o.exit_when_done and ended and idle:
                said = "; ".join(f"{k}: {v}" for k, v in sorted(self.notes.items()))
                raise CalibrationError(
                    f"the run ended before any IMU calibration came ({said or waiting}): "
                    "nothing was fused; give a stored calibration (--calibration FILE)"
                )
            if due:
                self.io.report(self.counts(), "calibrating", waiting, False)
            return False
        if done or due:
            cp = self.stage.engine.checkpoint() if self.io.save is not None else None
            if cp is not None:  # none before the filter's first estimate
                assert self.io.save is not None  # cp is made only for it
                self.io.save(cp)
            status, err = ("done" if done else "ok"), self.stage.counts.last_error
            silent = self._silent(now)
            if silent and not done:
                status, err = "degraded", "no data from " + ", ".join(silent)
            err = self.incomplete() or err
            self.io.report(self.counts(), status, err, done)
        return done


_KINDS: dict[str, type[Message]] = {"wheels": WheelOdometry, "pose": PoseFix}


def _name(payload: Payload) -> str:
    return payload.decode() if isinstance(payload, bytes) else str(payload)
