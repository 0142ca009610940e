"""The IMU stage: validate a raw sample, calibrate it (base axes, biases removed).

The calibration is either complete and fixed (a stored file), or learnt from
the stream itself (:class:`~chairodom.common.self_calibration.ImuSelfCalibration`,
which also reads the wheels): then nothing comes out before the first rest is
in (by default once it has lasted 3 s, the chair still resting), and the samples
say whether their forward axis is known yet and which mounting yaw turned them
(see :class:`~chairodom.common.messages.ImuSample`). The samples between the
rest's last decided block and the one that completed it (the decision needs the
window after a block: ~0.5 s) are let go when the wheels say the chair has not
moved since (they would come out at once, a burst of old samples, and tell the
fusion only that the chair rests); if it has moved, or there are no wheels, they
come out with it, so that no motion is lost.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Sequence

from chairodom.adapters.dataset import raw_imu
from chairodom.common.calibration import CalibrationApplier
from chairodom.common.messages import ImuCalibration, ImuSample, RawImu, WheelOdometry
from chairodom.common.self_calibration import ImuSelfCalibration
from chairodom.common.validate import check_imu
from chairodom.services.stage import StageCounts

__all__ = ["ImuStage", "process_table"]


class ImuStage:
    """Raw sensor-frame samples in, calibrated base-frame :class:`ImuSample` out.

    ``calibration``: a complete one; else ``learn`` calibrates from the stream
    (rest, then the mounting yaw while driving). ``latency_s``: how much later the
    wheel readings arrive than this IMU's samples (their stamps are moved back by it).
    """

    def __init__(
        self,
        calibration: ImuCalibration | None = None,
        *,
        learn: ImuSelfCalibration | None = None,
        latency_s: float = 0.0,
    ) -> None:
        if (calibration is None) == (learn is None):
            raise ValueError("an IMU stage needs a calibration or a self-calibration")
        self.learn = learn
        self.latency_s = latency_s
        self.applier = CalibrationApplier(calibration) if calibration is not None else None
        self.counts = StageCounts("imu")
        self._t: float | None = None
        self._version = -1
        self._waiting: deque[RawImu] = deque()  # samples before the calibration, lately

    @property
    def calibration(self) -> ImuCalibration | None:
        """The calibration in use now (None while waiting for the first rest)."""
        return self.applier.cal if self.applier is not None else None

    def status(self) -> str:
        """What the calibration waits for, or how good it is (for health)."""
        return self.learn.status() if self.learn is not None else "stored calibration"

    def on_wheels(self, w: WheelOdometry) -> None:
        """A wheel reading, for the self-calibration (rest needs still wheels; the yaw
        their acceleration)."""
        if self.learn is not None:
            self.learn.on_travel(w.t - self.latency_s, w.travel_m, w.moved, w.dt)

    def process(self, raw: RawImu) -> list[ImuSample]:
        """The calibrated sample (none while waiting for the first rest; at its end, also
        those that came since it ended)."""
        self.counts.received()
        reason = check_imu(raw)
        if reason is None and self._t is not None and not raw.t > self._t:
            reason = "time_not_increasing"
        if reason is not None:
            self.counts.reject(reason, f"imu {raw.imu} t={raw.t}")
            return []
        self._t = raw.t
        learn, first = self.learn, self.applier is None
        if learn is not None:
            learn.on_imu(raw.t, raw.acc_m_s2, raw.gyro_rad_s)
            if learn.version != self._version:
                self._version = learn.version
                cal = learn.calibration()
                if cal is not None:
                    self.applier = CalibrationApplier(cal, learn.forward_known)
        if self.applier is None:
            self.counts.c["calibrating"] += 1  # not an error: waiting for the first rest
            self._waiting.append(raw)
            while self._waiting and self._waiting[0].t < raw.t - 5.0:
                self._waiting.popleft()
            return []
        batch = [raw]
        if first and self._waiting:
            q = self.applier.cal.quality
            since = q.rest_end_t if q is not None else raw.t
            if learn is None or learn.moved_since(since) is not False:
                batch = [r for r in self._waiting if r.t >= since] + batch
                self.counts.c["calibrating"] -= len(batch) - 1
            self._waiting.clear()
        for _ in batch:
            self.counts.published()
        return [self.applier.apply(r) for r in batch]


def process_table(
    stage: ImuStage,
    rows: Iterable[Sequence[float]],
    wheels: Sequence[WheelOdometry],
    imu: str = "0",
) -> Iterator[list[ImuSample]]:
    """``stage`` over an IMU table's rows (``t, ax, ay, az, gx, gy, gz``), the wheel
    odometry put in before each row whose stamp follows the reading's true instant
    (``t - stage.latency_s``): the order the live IMU service of a replayed run sees.
    Yields the stage's output per row; stop early by leaving the loop."""
    j = 0
    for i, row in enumerate(rows):
        t = row[0]
        while j < len(wheels) and wheels[j].t - stage.latency_s < t:
            stage.on_wheels(wheels[j])
            j += 1
        yield stage.process(raw_imu(row, i, imu))
