"""The encoder stage: validate raw wheel readings, integrate wheel odometry."""

from __future__ import annotations

from chairodom.common.kinematics import DiffDriveGeometry, WheelOdometer
from chairodom.common.messages import RawWheels, WheelOdometry
from chairodom.common.validate import check_wheels
from chairodom.services.stage import StageCounts

__all__ = ["EncoderStage"]


class EncoderStage:
    """Raw :class:`RawWheels` in, :class:`WheelOdometry` out (none for the first reading)."""

    def __init__(self, geometry: DiffDriveGeometry) -> None:
        self.odometer = WheelOdometer(geometry)
        self.counts = StageCounts("encoder")
        self._t: float | None = None

    def process(self, raw: RawWheels) -> WheelOdometry | None:
        self.counts.received()
        reason = check_wheels(raw)
        if reason is None and self._t is not None and not raw.t > self._t:
            reason = "time_not_increasing"
        if reason is not None:
            self.counts.reject(reason, f"wheels t={raw.t}")
            return None
        self._t = raw.t
        try:
            odom = self.odometer.update(raw)
        except ValueError as err:
            self.counts.reject("inconsistent", str(err))
            return None
        if odom is not None:
            self.counts.published()
        return odom
