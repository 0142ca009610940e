"""Finding rest: batch (for calibration) and online (for the fusion's zero-velocity updates).

Batch: a sample is quiet when the standard deviation of the gyro and of the
accelerometer over a window around it are both below a threshold. The
thresholds adapt to the sensor: ``k`` times the noise floor (the 10th
percentile of the windowed deviations over the run), clipped to absolute
bounds so that a run with no rest at all cannot pass its motion off as
noise. Where wheel data exist, the wheels must also be still.

Online: the chair is stationary when the wheels have reported no travel for
``hold_s`` *and* the IMU has been quiet for as long: the mean square of the
rate and of the specific-force magnitude error within a few noise sigmas
(no vibration), and the running *mean* of the yaw rate within a few sigmas
of that mean (no slow creep: a chair still turning at 0.2 deg/s passes the
mean-square test but must not be taken for rest, or the rest would teach
the filter a false gyro bias). Wheels and IMU are both needed: quiet wheels
alone would make a dead encoder look like rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["RestConfig", "StationaryDetector", "find_rest_segments", "quiet_mask"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RestConfig:
    window_s: float = 0.5
    k_noise: float = 4.0
    gyro_floor_rad_s: tuple[float, float] = (0.002, 0.03)  # clip range of the gyro threshold
    acc_floor_m_s2: tuple[float, float] = (0.01, 0.3)  # clip range of the accel threshold


def _rolling_std(x: Array, n: int) -> Array:
    """Centered rolling standard deviation of each column, norm over columns."""
    n = max(2, min(n, len(x)))
    c1 = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    c2 = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x * x]), axis=0)
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0).sum(axis=1)
    std = np.sqrt(var)
    pad_l = (n - 1) // 2
    return np.concatenate(
        [np.full(pad_l, std[0]), std, np.full(len(x) - len(std) - pad_l, std[-1])]
    )


def quiet_mask(
    t: Array, acc: Array, gyro: Array, cfg: RestConfig | None = None
) -> NDArray[np.bool_]:
    """Per-sample: is the IMU quiet (no motion visible) around this sample?"""
    cfg = cfg or RestConfig()
    if len(t) < 4:
        return np.zeros(len(t), dtype=bool)
    rate = (len(t) - 1) / (t[-1] - t[0])
    n = round(cfg.window_s * rate)
    sg = _rolling_std(gyro, n)
    sa = _rolling_std(acc, n)
    g_thr = float(np.clip(cfg.k_noise * np.percentile(sg, 10), *cfg.gyro_floor_rad_s))
    a_thr = float(np.clip(cfg.k_noise * np.percentile(sa, 10), *cfg.acc_floor_m_s2))
    return (sg < g_thr) & (sa < a_thr)


def find_rest_segments(
    t: Array, still: NDArray[np.bool_], min_duration_s: float
) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of still samples lasting at least ``min_duration_s``."""
    edges = np.diff(np.concatenate([[0], still.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return [
        (int(a), int(b))
        for a, b in zip(starts, ends, strict=True)
        if t[b - 1] - t[a] >= min_duration_s
    ]


class StationaryDetector:
    """Online zero-velocity detector from wheel travel and IMU quietness."""

    def __init__(
        self,
        gyro_noise_rad_s: float,
        acc_noise_m_s2: float,
        gravity_m_s2: float,
        *,
        hold_s: float = 1.0,
        tau_s: float = 0.25,
        k_sigma: float = 3.0,
        wheel_timeout_s: float = 0.3,
    ) -> None:
        self.g = gravity_m_s2
        self.gyro_noise_z = max(gyro_noise_rad_s, 1e-4) / math.sqrt(3.0)
        self.gyro_thr2 = (k_sigma * max(gyro_noise_rad_s, 1e-4)) ** 2
        self.acc_thr2 = (k_sigma * max(acc_noise_m_s2, 1e-3)) ** 2
        self.k_mean = k_sigma + 1.0
        self._wz_mean = 0.0
        self.hold_s, self.tau_s, self.wheel_timeout_s = hold_s, tau_s, wheel_timeout_s
        self._gyro_e2 = math.inf  # EMA of |w|^2 (starts "not quiet")
        self._acc_e2 = math.inf
        self._t_imu: float | None = None
        self._quiet_since: float | None = None
        self._still_since: float | None = None
        self._t_wheel: float | None = None
        self._mean_known = False  # the yaw rate's mean is known (primed): not one sample's

    def prime(self, since: float) -> None:
        """The chair has been still since ``since`` (s): a calibration's rest that goes
        on as the fusion starts. Stationary at once while the samples stay quiet and the
        wheels still, instead of after ``hold_s`` more (which would leave a rest only a
        little longer than the calibration's with nothing to teach the filter)."""
        self._quiet_since = self._still_since = since
        self._wz_mean, self._mean_known = 0.0, True  # the rest's, its bias removed

    def on_wheels(self, t: float, moved: bool) -> None:
        """Feed whether any wheel travelled over the last interval."""
        if not moved:
            if self._still_since is None:
                self._still_since = t
        else:
            self._still_since = None
        self._t_wheel = t

    def on_imu(
        self,
        t: float,
        wx: float,
        wy: float,
        wz: float,
        ax: float,
        ay: float,
        az: float,
        bias_sigma_rad_s: float = 0.0,
    ) -> bool:
        """Feed a calibrated IMU sample (``wz``: bias-corrected); return whether the chair
        is stationary now.

        ``bias_sigma_rad_s``: how uncertain the bias removed from ``wz`` is. A mean rate
        within it is no evidence of a slow turn: with a calibration from an earlier
        power-up the bias has moved, and the stop is exactly where it is learnt again.
        """
        w2 = wx * wx + wy * wy + wz * wz
        da = math.sqrt(ax * ax + ay * ay + az * az) - self.g
        if self._t_imu is None or not math.isfinite(self._gyro_e2):
            self._gyro_e2, self._acc_e2 = w2, da * da
            if not self._mean_known:
                self._wz_mean = wz
            a = 1.0
        else:
            a = min(1.0, (t - self._t_imu) / self.tau_s)
            self._gyro_e2 += a * (w2 - self._gyro_e2)
            self._acc_e2 += a * (da * da - self._acc_e2)
            self._wz_mean += a * (wz - self._wz_mean)
        self._t_imu = t
        # Spread of an exponential mean of white noise: sigma * sqrt(a / (2 - a)).
        spread = self.gyro_noise_z * math.sqrt(a / (2.0 - a))
        mean_thr = self.k_mean * math.sqrt(spread * spread + bias_sigma_rad_s * bias_sigma_rad_s)
        if (
            self._gyro_e2 < self.gyro_thr2
            and self._acc_e2 < self.acc_thr2
            and abs(self._wz_mean) < mean_thr
        ):
            if self._quiet_since is None:
                self._quiet_since = t
        else:
            self._quiet_since = None
        return self.stationary(t)

    def stationary(self, t: float) -> bool:
        if self._quiet_since is None or self._still_since is None or self._t_wheel is None:
            return False
        if t - self._t_wheel > self.wheel_timeout_s:
            return False  # wheels silent: no evidence of rest
        return (t - self._quiet_since >= self.hold_s) and (t - self._still_since >= self.hold_s)
