"""``chairodom fusion``: calibrated IMUs + wheel odometry (+ pose fixes) in, ``odom/fused`` out.

The streams are merged into one time order (:mod:`chairodom.common.merge`):
wheel readings at their true instant ``t - wheel_latency_s``, the IMUs first
at ties (in the order given; the first IMU sets the output rate), absolute
pose fixes (``pose/<source>``, never waited for) where their time puts them.
The filter takes them in that order, a sample waiting up to ``max_wait_s``
(0.5 s) for the other streams: past the wheels' latency and period, so the
filter is the offline replay's. Live, each first-IMU sample's pose goes out as
the sample arrives, the filter's estimate carried through the samples still
waiting (:mod:`chairodom.common.lookahead`); a sample the filter takes without
one having gone out (filled from a history) goes out then. With
``max_wait_s=None`` (replays as fast as possible) only the filter's poses go
out, message for message the offline replay's. Each IMU's
calibration comes from a ``--calibration FILE`` (matched by its ``imu`` id) or
from that IMU service's queryable.

A stream ends only at its source's explicit end (its status says ``done``). A
source whose liveliness token vanishes (it died, the router restarted, the
network broke) is waited for, ``source_timeout_s`` from its last data; back in
time, its gap is filled from its history. Not back, its stream ends there and a
finite run fails with :class:`IncompleteRunError`, naming it: an output cut short
never passes for a complete one.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from chairodom.bus import BusOptions, Health, Keys, StopFlag, open_session, publisher
from chairodom.calibration_store import load_calibration
from chairodom.common.errors import CalibrationError, DecodeError, IncompleteRunError
from chairodom.common.lookahead import Lookahead
from chairodom.common.merge import TimeMerger
from chairodom.common.messages import (
    SCHEMA_VERSION,
    FusedOdometry,
    FusionCheckpoint,
    ImuCalibration,
    ImuSample,
    PoseFix,
    StageHealth,
    WheelOdometry,
    decode,
    encode,
)
from chairodom.common.validate import StampGuard, check_imu
from chairodom.dataset import write_bytes_atomic
from chairodom.services.fusion.stage import FusionStage

__all__ = ["FusionServiceOptions", "run"]

END_QUIET_S = 0.5  # a stream whose source is done or gone ends after this long without data

log = logging.getLogger("chairodom.fusion")


def imu_service_name(imu: str) -> str:
    """The health name of the IMU service for ``imu`` (as the IMU service names itself)."""
    return "imu" if imu == "0" else f"imu{imu}"


@dataclass(frozen=True)
class FusionServiceOptions:
    bus: BusOptions
    imus: tuple[str, ...] = ("0",)  # the first sets the output rate
    calibrations: tuple[Path, ...] = ()
    # How long the filter waits for the other streams (s): past the wheels' latency and
    # period, it sees the offline replay's order (the poses go out at once regardless).
    max_wait_s: float | None = 0.5
    # A stream whose stamps skip more than this lost samples: fetched from its history.
    fill_gap_s: float = 0.25
    exit_when_done: bool = False
    # The last published estimate, written each second; a restarted fusion resumes from it
    # instead of jumping back to the origin.
    state: Path | None = None
    # How long a source whose liveliness token vanished is waited for (s from its last data)
    # before its stream is taken as cut short.
    source_timeout_s: float = 30.0

    def sources(self) -> dict[str, str]:
        """Health service name -> merged stream."""
        return {imu_service_name(i): f"imu:{i}" for i in self.imus} | {"encoder": "wheels"}


def run(o: FusionServiceOptions) -> int:
    stop = StopFlag()
    keys = o.bus.keys
    sources = o.sources()
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    with open_session(o.bus) as session:
        health = Health(session, keys, "fusion")
        pub = publisher(session, keys.odom_fused(), lossless=o.max_wait_s is None)

        def feed(kind: str) -> Callable[[zenoh.Sample], None]:
            return lambda s: inbox.put((kind, s.payload.to_bytes()))

        def on_health(s: zenoh.Sample) -> None:
            if str(s.key_expr).rsplit("/", 1)[-1] in sources:
                inbox.put(("health", s.payload.to_bytes()))

        def on_alive(s: zenoh.Sample) -> None:
            name = str(s.key_expr).rsplit("/", 1)[-1]
            if name in sources:
                gone = s.kind == zenoh.SampleKind.DELETE
                inbox.put(("gone" if gone else "alive", name.encode()))

        def on_reply(r: zenoh.Reply) -> None:
            if r.ok is not None:
                inbox.put(("cal", r.ok.payload.to_bytes()))

        subs = [
            *(session.declare_subscriber(keys.imu(i), feed(f"imu:{i}")) for i in o.imus),
            *(session.declare_subscriber(keys.calibration(i), feed("cal")) for i in o.imus),
            session.declare_subscriber(keys.odom_wheels(), feed("wheels")),
            session.declare_subscriber(keys.pose("*"), feed("pose")),
            session.declare_subscriber(keys.health("*"), on_health),
            session.liveliness().declare_subscriber(keys.health("*"), on_alive),
        ]
        try:
            cals = [load_calibration(p) for p in o.calibrations]

            def ask(missing: list[str]) -> None:
                for i in missing:
                    session.get(keys.calibration(i), on_reply)

            _Loop(o, cals, pub, health, ask, _fetcher(session, keys)).run(inbox, stop)
        finally:
            for sub in subs:
                sub.undeclare()
    return 0


def _fetcher(session: zenoh.Session, keys: Keys) -> Callable[[str, float], list[bytes]]:
    def fetch(stream: str, since: float) -> list[bytes]:
        """What a source published on ``stream`` after ``since`` (its history)."""
        for r in session.get(f"{keys.history(stream)}?since={since!r}", timeout=1.0):
            if r.ok is not None:
                try:
                    return msgspec.msgpack.decode(r.ok.payload.to_bytes(), type=list[bytes])
                except msgspec.DecodeError as err:
                    log.warning("bad history of %s: %s", stream, err)
        return []

    return fetch


class _Loop:
    """The fusion's main loop: inbox -> merger -> stage -> ``odom/fused``."""

    def __init__(
        self,
        o: FusionServiceOptions,
        cals: list[ImuCalibration],
        pub: zenoh.Publisher,
        health: Health,
        ask: Callable[[list[str]], object],
        fetch: Callable[[str, float], list[bytes]] | None = None,
    ) -> None:
        self.o, self.pub, self.health, self.ask, self.fetch = o, pub, health, ask, fetch
        self.sources = o.sources()
        self.merger: TimeMerger[object] = TimeMerger(
            o.max_wait_s, [f"imu:{i}" for i in o.imus] + ["wheels"], optional=["pose"]
        )
        self.stage: FusionStage | None = None
        self.latency = 0.0
        self.cals: dict[str, ImuCalibration] = {}
        self.pending: list[tuple[str, bytes, float]] = []  # inputs before the calibrations
        self.rejected_decode = 0
        self.next_ask = 0.0
        self.seen: dict[str, float] = {}  # stream -> when its last message arrived (monotonic)
        self.replayed: dict[str, float] = {}  # stream -> last stamp taken from its history
        self.from_history = 0  # live samples dropped as already replayed from a history
        self.late_since: float | None = None  # since when late inputs wait (monotonic s)
        self.stamps: dict[str, StampGuard] = {}  # stream -> its stamps so far
        self.ending: dict[str, float] = {}  # stream -> when its source said it is done
        self.vanished: dict[str, float] = {}  # stream -> when its source's token went
        self.cut: list[str] = []  # streams whose source vanished for good: what they lack
        self.filled = 0  # samples lost on the way, taken from the sources' histories
        self.notes: dict[str, str] = {}  # what each source last said it is doing
        # Live: each first-IMU sample's pose goes out as it arrives, the exact estimate
        # carried through the samples still waiting for the wheels (see common.lookahead).
        self.look = Lookahead() if o.max_wait_s is not None else None
        self.primary = f"imu:{o.imus[0]}"
        self.shown: set[float] = set()  # stamps published ahead, lately
        self.shown_q: deque[float] = deque()
        self.rebase_due = False  # the filter took a correction the lookahead lacks
        self.last_out: FusedOdometry | None = None  # the filter's latest output
        for c in cals:
            self._calibration(c)

    def _missing(self) -> list[str]:
        return [i for i in self.o.imus if i not in self.cals]

    def _calibration(self, cal: ImuCalibration) -> None:
        """One IMU's calibration; with all of them, the stage starts."""
        if self.stage is not None or cal.imu not in self.o.imus or cal.imu in self.cals:
            return
        self.cals[cal.imu] = cal
        log.info("calibration of IMU %s received", cal.imu)
        if self._missing():
            return
        first, *more = (self.cals[i] for i in self.o.imus)
        self.stage = FusionStage(first, more=more)
        self.latency = first.wheel_latency_s
        log.info("fusing IMUs %s (wheel latency %.3f s)", ",".join(self.o.imus), self.latency)
        cp = _load_state(self.o.state)
        if cp is not None:
            self.stage.engine.resume(cp)
            f = cp.fused
            log.info("resumed from %s: x %.3f m, y %.3f m, yaw %.3f rad (t %.3f)",
                     self.o.state, f.x, f.y, f.yaw, f.t)  # fmt: skip
            self._replay_history(cp.t)
        for k, p, t in self.pending:
            self._take(k, p, t)
        self.pending.clear()

    def _replay_history(self, since: float) -> None:
        """What the sources published while no fusion ran, from their histories: taken
        in before anything live, so the restart loses nothing the sources still hold."""
        if self.fetch is None:
            return
        now = time.monotonic()
        for kind, stream in self._streams().items():
            payloads = self.fetch(stream, since)
            for p in payloads:
                try:
                    self._take(kind, p, now)
                except DecodeError:
                    self.rejected_decode += 1
            if payloads:
                self.replayed[kind] = self.merger.last_key[kind]
            log.info("history of %s: %d messages since t=%.3f", stream, len(payloads), since)

    def _take(self, kind: str, payload: bytes, now: float) -> None:
        """One inbox item into the merger (raises DecodeError for a bad payload)."""
        if kind == "cal":
            self._calibration(decode(payload, ImuCalibration))
        elif kind == "health":
            h = decode(payload, StageHealth)
            if h.note:
                self.notes[h.service] = h.note
            if h.status == "done":  # the end, once its data in flight have come
                self.ending.setdefault(self.sources[h.service], now)
                self.vanished.pop(self.sources[h.service], None)
        elif kind == "gone":  # not an end: it may come back (a router restart)
            stream = self.sources[payload.decode()]
            if stream not in self.ending and not self.merger.ended(stream):  # not after its end
                self.vanished.setdefault(stream, now)
                log.warning("%s vanished: waiting up to %.0f s for it", stream,
                            self.o.source_timeout_s)  # fmt: skip
        elif kind == "alive":
            if self.vanished.pop(self.sources[payload.decode()], None) is not None:
                log.info("%s is back", self.sources[payload.decode()])
        elif self.stage is None:
            self.pending.append((kind, payload, now))
            return
        else:
            self._sample(kind, payload, now)

    def _sample(self, kind: str, payload: bytes, now: float, fill: bool = True) -> None:
        """A wheel reading, IMU sample or pose fix into the merger, keyed by its stamp
        (the wheels' less their latency); ``fill``: first what its stream lost before it."""
        msg: WheelOdometry | PoseFix | ImuSample
        if kind == "wheels":
            msg = decode(payload, WheelOdometry)
            key = msg.t - self.latency
        else:
            msg = decode(payload, PoseFix if kind == "pose" else ImuSample)
            key = msg.t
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
                self._ahead(msg)  # type: ignore[arg-type]

    def _ahead(self, s: ImuSample) -> None:
        """Publish the estimate at a newly arrived IMU sample at once (see ``look``)."""
        if self.stage is None or check_imu(s) is not None:
            return  # the stage refuses and counts it when it comes to it
        out = self.look.add(self.stage.engine, s)  # type: ignore[union-attr]
        if out is None or not math.isfinite(out.x + out.y + out.yaw + out.vx):
            return
        self.pub.put(encode(out))
        self.shown.add(out.t)
        self.shown_q.append(out.t)
        while len(self.shown_q) > 100_000 or (self.shown_q and self.shown_q[0] < out.t - 30.0):
            self.shown.discard(self.shown_q.popleft())

    def _fill(self, kind: str, t: float, now: float) -> None:
        """A stream whose stamps skip ahead lost samples on the way (a router restart, a
        stalled source whose link the router dropped): those its source still holds, from
        its history, go in before this one. Late by then, the stage takes them in by a
        re-run (see :class:`~chairodom.common.lagged.LateInputs`)."""
        guard = self.stamps.setdefault(kind, StampGuard())  # a stray stamp is no reference
        last = guard.last
        if last is not None and self.fetch is not None and t - last > self.o.fill_gap_s:
            self._fetch_gap(kind, last, t, now, guard)
        guard.check(t)

    def _fetch_gap(self, kind: str, last: float, t: float, now: float, guard: StampGuard) -> None:
        kind_of = WheelOdometry if kind == "wheels" else ImuSample
        got = 0
        for p in self.fetch(self._streams()[kind], last):  # type: ignore[misc]
            try:
                stamp = decode(p, kind_of).t
                if last < stamp < t:
                    self._sample(kind, p, now, fill=False)
                    guard.check(stamp)
                    got += 1
            except DecodeError:
                self.rejected_decode += 1
        self.filled += got
        if got:
            log.info("%s: %d samples lost in %.2f s, filled from the history", kind, got, t - last)

    def _streams(self) -> dict[str, str]:
        """Merged stream -> its source's history stream."""
        return {f"imu:{i}": f"imu/{i}" for i in self.o.imus} | {"wheels": "odom/wheels"}

    def _fresh(self, kind: str, key: float) -> bool:
        """False for a live sample the history replay gave already (counted)."""
        if key > self.replayed.get(kind, -math.inf):
            return True
        self.from_history += 1
        return False

    def run(self, inbox: queue.SimpleQueue[tuple[str, bytes]], stop: StopFlag) -> None:
        merger = self.merger
        while not stop:
            deadline = merger.next_deadline()
            timeout = 0.2 if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                kind, payload = inbox.get(timeout=timeout)
            except queue.Empty:
                kind, payload = "", b""
            now = time.monotonic()
            if self.stage is None and now >= self.next_ask:
                self.ask(self._missing())  # the IMU services may have calibrated before we came
                self.next_ask = now + 2.0
            try:
                if kind:
                    self._take(kind, payload, now)
            except DecodeError as err:
                self.rejected_decode += 1
                if self.rejected_decode <= 10 or not self.rejected_decode % 1000:
                    log.warning("rejected payload (%d so far): %s", self.rejected_decode, err)
            idle = inbox.empty()
            if idle:
                self._end_streams(now)
            if self.stage is not None:
                self._release(now)
                self._settle(now, idle)
                self._carry()
            if self._report(idle):
                return

    def _end_streams(self, now: float) -> None:
        """A source that said it is done, or whose liveliness token went (it exited, or
        died), has ended once its data stop coming: that word travels on other keys (the
        token's removal even ahead of data queued behind a slow link), so data of the
        stream may still be on the way. Called with the inbox empty: what had arrived
        is taken, ``seen`` is current."""
        for stream, at in list(self.ending.items()):
            if now - max(at, self.seen.get(stream, -math.inf)) > END_QUIET_S:
                self.merger.end(stream)
                del self.ending[stream]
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
        look, engine = self.look, self.stage.engine  # type: ignore[union-attr]
        if look is None:
            return
        if self.rebase_due or not look.started:
            look.rebase(engine, self.last_out)
            self.rebase_due = False
        else:
            look.trim(engine, self.last_out)

    def _settle(self, now: float, idle: bool) -> None:
        """Late inputs into the estimate (one re-run from a copy before them): when the
        inbox is empty, so a backlog arriving as a burst costs one re-run, or after
        0.2 s of waiting."""
        if not self.stage.waiting:  # type: ignore[union-attr]
            self.late_since = None
            return
        if self.late_since is None:
            self.late_since = now
        if idle or now - self.late_since > 0.2:
            self.rebase_due |= self.stage.settle()  # type: ignore[union-attr]
            self.late_since = None

    def _apply(self, which: str, msg: object, now: float) -> None:
        """One released item through the stage; what it estimates goes out."""
        stage = self.stage
        if which == "wheels":
            out = stage.on_wheels(msg, self._imu_silent(now))  # type: ignore[union-attr, arg-type]
            self.rebase_due = True
        elif which == "pose":
            stage.on_pose(msg)  # type: ignore[union-attr, arg-type]
            self.rebase_due = True
            return
        else:
            out = stage.on_imu(msg)  # type: ignore[union-attr, arg-type]
            if out is not None and which == self.primary:
                self.last_out = out
        # Wheels: only while the IMU is silent (they carry the estimate). An IMU sample's:
        # unless it went out ahead (live), e.g. one filled from a history.
        if out is not None and (which == "wheels" or out.t not in self.shown):
            self.pub.put(encode(out))

    def _imu_silent(self, now: float) -> bool | None:
        """Live: whether the first IMU has been silent (arrivals, wall clock) for longer
        than the engine's IMU gap. Waiting for certainty (replays): the stamps decide,
        as in the offline replay."""
        if self.o.max_wait_s is None:
            return None
        gap = self.stage.engine.cfg.max_imu_gap_s  # type: ignore[union-attr]
        seen = self.seen.get(f"imu:{self.o.imus[0]}")
        return seen is not None and now - seen > gap

    def _silent(self, now: float, after_s: float = 1.0) -> list[str]:
        """The streams that have spoken before and not for ``after_s``: what degrades."""
        m = self.merger
        return [
            f"{k} for {now - t:.1f} s"
            for k, t in sorted(self.seen.items())
            if now - t > after_s and not m.ended(k)
        ]

    def _report(self, idle: bool = True) -> bool:
        """Health now and then; True when a finite run is over."""
        m = self.merger
        ended = all(m.ended(s) for s in self.sources.values())
        done = self.o.exit_when_done and ended and not len(m) and idle  # nothing left to take
        if self.stage is None:
            waiting = "waiting for the calibration of IMU " + ",".join(self._missing())
            if self.o.exit_when_done and ended and idle:
                said = "; ".join(f"{k}: {v}" for k, v in sorted(self.notes.items()))
                raise CalibrationError(
                    f"the run ended before any IMU calibration came ({said or waiting}): "
                    "nothing was fused; give a stored calibration (--calibration FILE)"
                )
            if self.health.due():
                self.health.report(
                    {"pending": len(self.pending)}, status="calibrating", last_error=waiting
                )
            return False
        if done or self.health.due():
            cp = self.stage.engine.checkpoint() if self.o.state is not None else None
            if cp is not None:
                _save_state(self.o.state, cp)  # type: ignore[arg-type]
            st = self.stage
            counts = (
                st.counts.as_dict()
                | {f"engine_{k}": v for k, v in st.engine.counts.items()}
                | {"rejected_decode": self.rejected_decode, "released_late": m.released_late}
                | {"reordered": m.reordered, "from_history": self.from_history}
                | {"filled": self.filled}
                | st.late_counts()
            )
            status, err = ("done" if done else "ok"), st.counts.last_error
            silent = self._silent(time.monotonic())
            if silent and not done:
                status, err = "degraded", "no data from " + ", ".join(silent)
            if self.cut:
                err = self._cut_short()
            self.health.report(counts, status=status, last_error=err, force=done)
        if done:
            time.sleep(0.05)
            if self.cut:
                raise IncompleteRunError(self._cut_short())
        return done

    def _cut_short(self) -> str:
        return (
            f"the run is incomplete: the source of {', '.join(self.cut)} vanished and did "
            f"not come back within {self.o.source_timeout_s:.0f} s"
        )


def _load_state(path: Path | None) -> FusionCheckpoint | None:
    """The checkpoint, if there is a sound one (a bad one is reported, not fatal)."""
    if path is None or not path.exists():
        return None
    try:
        cp = msgspec.json.decode(path.read_bytes(), type=FusionCheckpoint)
    except (OSError, msgspec.DecodeError) as err:
        log.warning("ignoring the state file %s: %s", path, err)
        return None
    f = cp.fused
    numbers = (f.x, f.y, f.yaw, f.gyro_bias_rad_s, *f.cov_pose, cp.wheel_travel_m or 0.0,
               cp.wheel_yaw or 0.0)  # fmt: skip
    if cp.schema != SCHEMA_VERSION or len(f.cov_pose) != 9:
        log.warning("ignoring the state file %s: schema %d or its covariance", path, cp.schema)
        return None
    if not all(math.isfinite(v) for v in numbers):
        log.warning("ignoring the state file %s: not finite", path)
        return None
    return cp


def _save_state(path: Path, cp: FusionCheckpoint) -> None:
    """Written whole (temp file + rename): a kill at any moment leaves the last good one."""
    try:
        write_bytes_atomic(path, msgspec.json.encode(cp))
    except OSError as err:
        log.warning("cannot write the state file %s: %s", path, err)
