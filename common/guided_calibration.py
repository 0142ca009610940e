"""The seed study's calibration procedure, as a state machine fed one IMU sample at a time.

The estimation is the chair's own self-calibration
(:class:`~.self_calibration.ImuSelfCalibration`, IMU only: a person pushes, no
wheels are needed); this module only guides the person and decides when the
result is good enough:

1. *Keep the chair still.* The self-calibration's rest finder decides; motion
   restarts the rest; after ``rest_s`` of rest the biases and the up axis are in.
2. *Push forward, then stop.* The push is the levelled horizontal
   acceleration, averaged over ``push_avg_s``, exceeding ``push_m_s2``; once
   the chair is still again (``stop_s``; or ``drive_window_s`` after the push,
   asking for the stop) the mounting yaw estimate (its principal direction,
   signed by that first push) and its uncertainty are read: the push and the
   braking both count. While the uncertainty is above ``target_yaw_deg`` the
   procedure asks to *push again* (up to ``max_pushes``); every push adds to
   the one estimate.

The machine says what happened through :class:`Step` values, so a terminal
shell can print the prompts and a test can drive it with synthetic motion.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import cast

import msgspec

from .calibration import CalibrationApplier
from .messages import ImuCalibration, RawImu
from .self_calibration import ImuSelfCalibration, SelfCalibrationConfig

__all__ = ["GuidedImuCalibration", "GuidedSettings", "Phase", "Step"]


class Phase(Enum):
    REST = "keep the chair still"
    PUSH = "push the chair straight forward"
    STOP = "stop the chair"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class Step:
    """What the last sample changed: a new phase, a restarted rest, or a result."""

    phase: Phase
    message: str


@dataclass(frozen=True)
class GuidedSettings:
    rest_s: float = 4.0
    stop_s: float = 1.0  # stillness after a push (the estimate is read then)
    push_m_s2: float = 0.15  # levelled horizontal acceleration that counts as the push
    push_avg_s: float = 0.1
    drive_window_s: float = 8.0  # from the push: if the chair is not still by then, stop it
    push_timeout_s: float = 30.0
    target_yaw_deg: float = 0.2  # 1-sigma mounting-yaw uncertainty to stop asking for pushes
    max_pushes: int = 6
    gravity_m_s2: float = 9.81


class GuidedImuCalibration:
    """Feed raw samples with :meth:`feed`; the result is in :attr:`result` once DONE."""

    def __init__(self, settings: GuidedSettings | None = None, imu_id: str = "0") -> None:
        self.s = settings or GuidedSettings()
        cfg = SelfCalibrationConfig(min_rest_s=self.s.rest_s, max_rest_s=30.0)
        self.learn = ImuSelfCalibration(self.s.gravity_m_s2, imu_id, cfg, wheels=False)
        self.phase = Phase.REST
        self.result: ImuCalibration | None = None
        self.reason = ""
        self.pushes: list[float] = []  # when each push was seen (s)
        self._was_still = False
        self._h: deque[tuple[float, float, float]] = deque()  # t, horizontal acceleration
        self._applier: CalibrationApplier | None = None
        self._waiting_since = 0.0
        self._push: float | None = None  # when the current push was seen

    def feed(self, raw: RawImu) -> Step | None:
        if self.phase in (Phase.DONE, Phase.FAILED):
            return None
        self.learn.on_imu(raw.t, raw.acc_m_s2, raw.gyro_rad_s)
        if self.phase is Phase.REST:
            return self._rest_phase(raw)
        if self.phase is Phase.STOP:
            return self._stop_phase(raw)
        return self._push_phase(raw)

    def _rest_phase(self, raw: RawImu) -> Step | None:
        still = self.learn.still_s > 0.0
        was, self._was_still = self._was_still, still
        if self.learn.levelled or self.learn.still_s >= self.s.rest_s:
            # The rest is taken whole when it ends, when the push begins: a stored
            # calibration has no fusion after it to refine its biases over the remainder.
            return self._ask_push(
                raw, f"rest of {self.learn.still_s:.1f} s recorded: now push the chair "
                "straight forward"
            )  # fmt: skip
        if still and not was:
            return Step(Phase.REST, "still: hold it")
        if was and not still:
            return Step(Phase.REST, "moving: keep the chair still")
        return None

    def _ask_push(self, raw: RawImu, message: str) -> Step:
        self.phase, self._push, self._waiting_since = Phase.PUSH, None, raw.t
        self._h.clear()
        return Step(Phase.PUSH, message)

    def _stop_phase(self, raw: RawImu) -> Step | None:
        if self.learn.still_s < self.s.stop_s:
            return None
        if self._push is not None:  # the push before it ended with this stop
            return self._solve(raw)
        return self._ask_push(raw, f"push {len(self.pushes) + 1}: push straight forward again")

    def _push_phase(self, raw: RawImu) -> Step | None:
        if self._applier is None:
            cal = self.learn.calibration()
            if cal is None:  # the rest is taken once the push has begun
                if raw.t - self._waiting_since > self.s.push_timeout_s:
                    return self._fail(f"no push within {self.s.push_timeout_s:.0f} s")
                return None
            self._applier = CalibrationApplier(cal)
        if self._push is None:
            ax, ay, _ = self._applier.apply(raw).acc_m_s2
            h = self._h
            h.append((raw.t, ax, ay))
            while h[0][0] < raw.t - self.s.push_avg_s:
                h.popleft()
            if raw.t - self._waiting_since > self.s.push_timeout_s:
                return self._fail(f"no push within {self.s.push_timeout_s:.0f} s")
            mx = sum(x[1] for x in h) / len(h)
            my = sum(x[2] for x in h) / len(h)
            if math.hypot(mx, my) > self.s.push_m_s2:
                self._push = raw.t
                return Step(Phase.PUSH, "push detected: keep going straight")
            return None
        if self.learn.still_s >= self.s.stop_s and raw.t - self._push > self.s.stop_s:
            return self._solve(raw)  # pushed, and stopped again
        if raw.t - self._push < self.s.drive_window_s:
            return None
        self.phase = Phase.STOP  # the estimate is read once it has stopped
        return Step(Phase.STOP, "stop the chair")

    def _solve(self, raw: RawImu) -> Step:
        yaw = self.learn.yaw
        push, self._push = self._push, None
        if not math.isfinite(yaw.sigma):
            if len(self.pushes) + 1 >= self.s.max_pushes:
                return self._fail("no straight push seen: " + self.learn.status())
            return self._ask_push(raw, "that push did not count (not straight?): push again")
        self.pushes.append(cast(float, push))  # solved only once a push was seen
        spread = math.degrees(yaw.sigma)
        if spread <= self.s.target_yaw_deg or len(self.pushes) >= self.s.max_pushes:
            self.learn.adopt()
            cal = self.learn.calibration()
            assert cal is not None and cal.quality is not None
            quality = msgspec.structs.replace(cal.quality, yaw_source="pushes")
            self.result, self.phase = msgspec.structs.replace(cal, quality=quality), Phase.DONE
            return Step(
                Phase.DONE,
                f"calibrated from {len(self.pushes)} push(es), mounting yaw +-{spread:.2f} deg",
            )
        return self._ask_push(
            raw, f"mounting yaw +-{spread:.2f} deg so far: push {len(self.pushes) + 1}, again"
        )

    def _fail(self, reason: str) -> Step:
        self.phase, self.reason = Phase.FAILED, reason
        return Step(Phase.FAILED, reason)
