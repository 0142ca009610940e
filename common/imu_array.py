"""Several IMUs as one: a virtual IMU from calibrated samples in base axes.

Each IMU is calibrated on its own (mounting, biases), so every calibrated
sample is already in base axes. The array's sample at the instant of any
IMU's sample is the weighted mean of each IMU's latest sample, weights the
inverse variance of its gyro noise:

    y = sum_i w_i y_i / sum_i w_i,      w_i = 1 / sigma_i^2

Averaging N units divides the white noise by sqrt(N) and, as their
turn-on biases, scale and cross-axis errors are independent, their residual
errors too (on average). The stream has the IMUs' combined rate; the others'
latest samples are held (at most one period old), which delays them by half
a period on average, a lag the heading recovers once the turn ends. An IMU
silent for longer than ``max_age_s`` drops out of the mean until it returns.
"""

from __future__ import annotations

import math

from .messages import ImuSample

__all__ = ["ImuArray"]

Vec3 = tuple[float, float, float]


class ImuArray:
    """Combines the calibrated samples of several IMUs, in time order."""

    def __init__(self, gyro_noise_rad_s: dict[str, float], max_age_s: float = 0.05) -> None:
        if not gyro_noise_rad_s:
            raise ValueError("an IMU array needs at least one IMU")
        self.weights = {k: 1.0 / max(v, 1e-6) ** 2 for k, v in gyro_noise_rad_s.items()}
        self.max_age_s = max_age_s
        self.primary = next(iter(self.weights))
        self._label = 0.0  # the first IMU's mount yaw: the axes of the combined samples
        self._latest: dict[str, tuple[float, Vec3, Vec3]] = {}
        self.counts = {"combined": 0, "unknown": 0}

    @property
    def ids(self) -> list[str]:
        return list(self.weights)

    def add(self, s: ImuSample) -> ImuSample | None:
        """The array's sample at ``s.t`` (None for an IMU not in the array; an array of
        one passes its stream through, whatever its id).

        Only IMUs whose forward axis is known are combined (the others' x and y are a
        guess each of its own): until the first IMU's is, its samples pass alone."""
        if len(self.weights) == 1:
            return s
        if s.imu not in self.weights:
            self.counts["unknown"] += 1
            return None
        if s.imu == self.primary:
            self._label = s.mount_yaw_rad
            if not s.forward_known:
                self._latest.clear()
                return s
        if not s.forward_known:
            self._latest.pop(s.imu, None)
            return None
        self._latest[s.imu] = (s.t, s.acc_m_s2, s.gyro_rad_s)
        ax = ay = az = gx = gy = gz = wsum = 0.0
        for imu, (t, f, g) in self._latest.items():
            if s.t - t > self.max_age_s:
                continue
            w = self.weights[imu]
            wsum += w
            ax += w * f[0]
            ay += w * f[1]
            az += w * f[2]
            gx += w * g[0]
            gy += w * g[1]
            gz += w * g[2]
        if not (wsum > 0.0 and math.isfinite(wsum)):
            return s
        self.counts["combined"] += 1
        k = 1.0 / wsum
        return ImuSample(
            t=s.t,
            imu=s.imu,
            seq=s.seq,
            acc_m_s2=(ax * k, ay * k, az * k),
            gyro_rad_s=(gx * k, gy * k, gz * k),
            mount_yaw_rad=self._label,
        )
