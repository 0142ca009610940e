"""The IMU stage: validate a raw sample, apply the calibration (base axes, biases removed)."""

from __future__ import annotations

from chairodom.common.calibration import CalibrationApplier
from chairodom.common.messages import ImuCalibration, ImuSample, RawImu
from chairodom.common.validate import check_imu
from chairodom.services.stage import StageCounts

__all__ = ["ImuStage"]


class ImuStage:
    """Raw sensor-frame samples in, calibrated base-frame :class:`ImuSample` out."""

    def __init__(self, calibration: ImuCalibration) -> None:
        self.applier = CalibrationApplier(calibration)
        self.counts = StageCounts("imu")
        self._t: float | None = None

    def process(self, raw: RawImu) -> ImuSample | None:
        self.counts.received()
        reason = check_imu(raw)
        if reason is None and self._t is not None and not raw.t > self._t:
            reason = "time_not_increasing"
        if reason is not None:
            self.counts.reject(reason, f"imu {raw.imu} t={raw.t}")
            return None
        self._t = raw.t
        self.counts.published()
        return self.applier.apply(raw)
