"""The fusion stage: validate inputs, combine the IMUs, run the fusion engine."""

from __future__ import annotations

from collections.abc import Sequence

from chairodom.common.fusion import FusionConfig, FusionEngine
from chairodom.common.imu_array import ImuArray
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    ImuSample,
    PoseFix,
    WheelOdometry,
)
from chairodom.common.validate import StampGuard, check_imu, check_pose, check_wheel_odometry
from chairodom.services.stage import StageCounts

__all__ = ["FusionStage"]


def _gyro_noise(cal: ImuCalibration) -> float:
    return cal.quality.gyro_noise_rad_s if cal.quality else 0.003


class FusionStage:
    """Calibrated IMU and wheel odometry in (time order); one fused odometry per sample
    of the first IMU.

    With more calibrations than the first, their IMUs join it in an
    :class:`~chairodom.common.imu_array.ImuArray`: every sample of any of them
    advances the filter; the output keeps the first IMU's rate.
    """

    def __init__(
        self,
        calibration: ImuCalibration,
        cfg: FusionConfig | None = None,
        more: Sequence[ImuCalibration] = (),
    ) -> None:
        self.engine = FusionEngine(calibration, cfg)
        self.primary = calibration.imu
        cals = [calibration, *more]
        if len({c.imu for c in cals}) != len(cals):
            raise ValueError("two calibrations for one IMU id")
        self.array = ImuArray({c.imu: _gyro_noise(c) for c in cals})
        self.counts = StageCounts("fusion")
        self.stamps = {c.imu: StampGuard() for c in cals} | {"wheels": StampGuard()}

    def on_imu(self, s: ImuSample) -> FusedOdometry | None:
        self.counts.received()
        reason = check_imu(s)
        if reason is None and s.imu in self.stamps:
            reason = self.stamps[s.imu].check(s.t)
        if reason is not None:
            self.counts.reject(reason, f"imu {s.imu} t={s.t}")
            return None
        v = self.array.add(s)
        if v is None:
            self.counts.reject("unknown_imu", f"imu {s.imu!r} t={s.t}")
            return None
        out = self.engine.on_imu(v)
        if out is None:
            self.counts.reject("stale", f"imu {s.imu} t={s.t}")
            return None
        if s.imu != self.primary:
            return None  # it has advanced the filter; the output keeps the first IMU's rate
        self.counts.published()
        return out

    def on_wheels(self, w: WheelOdometry, imu_silent: bool | None = None) -> FusedOdometry | None:
        """Corrects the state; returns an estimate only while the IMU is silent (see
        :meth:`FusionEngine.on_wheels`)."""
        self.counts.received()
        reason = check_wheel_odometry(w) or self.stamps["wheels"].check(w.t)
        if reason is not None:
            self.counts.reject(reason, f"wheels t={w.t}")
            return None
        out = self.engine.on_wheels(w, imu_silent)
        if out is not None:
            self.counts.published()
        return out

    def on_pose(self, p: PoseFix) -> None:
        self.counts.received()
        reason = check_pose(p)
        if reason is not None:
            self.counts.reject(reason, f"pose t={p.t}")
            return
        if not self.engine.on_pose(p):
            self.counts.reject("pose_unused", f"pose t={p.t}: stale or inconsistent")
