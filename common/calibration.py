"""IMU calibration: biases, gravity direction and mounting yaw, as one quaternion.

At rest (a period found in the data, not a fixed window):

* gyro bias ``b_g`` = mean gyro;
* gravity direction ``g_hat`` = mean specific force / its norm. The seed's
  roll and pitch (eq. 2.8-2.9, ``phi = atan2(g_y, g_z)``, ``theta`` from
  ``g_x`` against the y-z magnitude) are this direction; here the tilt is the
  shortest-arc quaternion ``q_tilt`` taking ``g_hat`` onto base +z;
* accelerometer bias: only its component along gravity is observable from
  one pose, ``b_a = g_hat (|a_mean| - g)``; the rest is indistinguishable
  from tilt and is absorbed by ``q_tilt`` (exactly right while the chair is
  on a floor as level as the calibration spot).

Then, when the chair drives off straight, the levelled horizontal specific
force ``a_h = (R(q_tilt)(a - b_a))_xy`` points along the chair's forward axis,
scaled by its forward acceleration ``alpha``. With wheel data, ``alpha`` is
the wheels' acceleration and the sensor's forward direction in the levelled
frame is ``beta = atan2(sum alpha a_hy, sum alpha a_hx)`` (the least-squares
direction: deceleration counts too, with its sign); without wheels it is the
principal axis of ``a_h``, signed by the first push. The mounting is

    q_imu_to_base = q_z(-beta) * q_tilt

(the seed's eq. 2.11 yaw, without its acos sign ambiguity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import CalibrationError
from .frames import (
    euler_from_matrix,
    quat_from_axis_angle,
    quat_from_two_vectors,
    quat_mul,
    quat_normalize,
    quat_to_matrix,
)
from .messages import CalibrationQuality, ImuCalibration, ImuSample, RawImu
from .rest import RestConfig, find_rest_segments, quiet_mask

__all__ = [
    "CalibrationApplier",
    "CalibrationConfig",
    "calibrate_imu",
    "estimate_wheel_latency",
    "mounting_yaw",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationConfig:
    min_rest_s: float = 3.0
    drive_window_s: float = 2.5  # drive-off samples used for the mounting yaw
    max_turn_rate_rad_s: float = 0.15  # drive-off samples turning faster are not "straight"
    min_drive_acc_m_s2: float = 0.05  # RMS horizontal acceleration needed for the yaw
    min_consistency: float = 0.6
    rest: RestConfig = field(default_factory=RestConfig)


def _rest_before_motion(
    t: Array, acc: Array, gyro: Array, wheel_moving_at: Array | None, cfg: CalibrationConfig
) -> tuple[int, int]:
    quiet = quiet_mask(t, acc, gyro, cfg.rest)
    still = quiet if wheel_moving_at is None else quiet & ~wheel_moving_at
    segments = find_rest_segments(t, still, cfg.min_rest_s)
    if wheel_moving_at is not None and wheel_moving_at.any():
        first_motion = int(np.argmax(wheel_moving_at))
        segments = [s for s in segments if s[0] < first_motion]
    if not segments:
        raise CalibrationError(
            f"no rest of at least {cfg.min_rest_s:g} s found before the chair moves: "
            "keep the chair still at the start"
        )
    return segments[0]


def mounting_yaw(a_h: Array, forward_acc: Array | None = None) -> tuple[float, float, float, float]:
    """Direction of forward acceleration in the levelled sensor frame.

    Returns ``(beta, consistency, rms_acc, sigma_beta)`` (rad, 0..1, m/s^2, rad).
    """
    rms = float(np.sqrt(np.mean(np.sum(a_h * a_h, axis=1))))
    if forward_acc is not None:
        c = float(np.sum(forward_acc * a_h[:, 0]))
        s = float(np.sum(forward_acc * a_h[:, 1]))
        beta = math.atan2(s, c)
        u = np.array([math.cos(beta), math.sin(beta)])
        along = a_h @ u
        across = a_h @ np.array([-u[1], u[0]])
        denom = math.sqrt(float(np.sum(forward_acc**2)) * float(np.sum(a_h * a_h)))
        consistency = math.hypot(c, s) / denom if denom > 0 else 0.0
        gain = float(np.sum(forward_acc * along)) / max(float(np.sum(forward_acc**2)), 1e-12)
        resid = float(np.std(across))
        sigma = resid / max(abs(gain) * math.sqrt(float(np.sum(forward_acc**2))), 1e-12)
        return beta, consistency, rms, sigma
    scatter = a_h.T @ a_h
    w, v = np.linalg.eigh(scatter)
    u = v[:, 1]
    # Sign: the push starts by accelerating forward.
    proj = a_h @ u
    big = np.flatnonzero(np.abs(proj) > 0.5 * np.max(np.abs(proj)))
    if proj[big[0]] < 0:
        u = -u
    beta = math.atan2(u[1], u[0])
    consistency = 1.0 - float(w[0] / max(w[1], 1e-12))
    sigma = math.sqrt(max(w[0], 0.0) / max(w[1], 1e-12) / len(a_h))
    return beta, consistency, rms, sigma


def calibrate_imu(
    t: Array,
    acc: Array,
    gyro: Array,
    *,
    gravity_m_s2: float = 9.81,
    wheel_t: Array | None = None,
    wheel_s: Array | None = None,
    known_q_imu_to_base: tuple[float, float, float, float] | None = None,
    imu_id: str = "0",
    cfg: CalibrationConfig | None = None,
    rest: tuple[int, int] | None = None,
    pushes: list[tuple[int, int]] | None = None,
) -> ImuCalibration:
    """Calibrate one IMU from a recorded start: rest, then a straight drive-off.

    ``t, acc, gyro``: IMU samples (s, m/s^2, rad/s; sensor axes). ``wheel_t,
    wheel_s``: the chair's signed forward travel from the wheels, cumulative
    (s, m), optional; with them the rest must also be wheel-still and the yaw
    uses the wheels' acceleration.
    ``known_q_imu_to_base``: a mounting known in advance; only biases are fitted.
    ``rest``, ``pushes``: index ranges ``[i0, i1)`` of the rest and of one or more
    forward pushes when the caller knows them (the guided procedure), instead of
    finding the rest and taking the drive-off window after it; several pushes
    average down the noise of the mounting yaw.
    Raises CalibrationError when the data cannot support the result.
    """
    cfg = cfg or CalibrationConfig()
    moving_at = None
    if wheel_t is not None and wheel_s is not None:
        moving = np.concatenate([[0.0], (np.diff(wheel_s) != 0).astype(float)])
        # A sample is "wheel-moving" if the wheels moved within half a window of it.
        moving_at = np.interp(t, wheel_t, moving) > 0
        near = round(0.5 * cfg.rest.window_s * (len(t) - 1) / (t[-1] - t[0]))
        if near > 0:
            moving_at = np.convolve(moving_at, np.ones(2 * near + 1), mode="same") > 0
    i0, i1 = rest if rest is not None else _rest_before_motion(t, acc, gyro, moving_at, cfg)
    a_rest, g_rest = acc[i0:i1], gyro[i0:i1]
    a_mean = a_rest.mean(axis=0)
    g_norm = float(np.linalg.norm(a_mean))
    g_hat = a_mean / g_norm
    b_g = g_rest.mean(axis=0)
    b_a = g_hat * (g_norm - gravity_m_s2)
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(g_hat[2])))))
    quality = dict(
        rest_start_t=float(t[i0]),
        rest_end_t=float(t[i1 - 1]),
        rest_samples=i1 - i0,
        gravity_measured_m_s2=g_norm,
        gravity_residual_m_s2=float(np.sqrt(np.mean(np.sum((a_rest - a_mean) ** 2, axis=1)))),
        gyro_noise_rad_s=float(np.sqrt(np.mean(np.sum((g_rest - b_g) ** 2, axis=1)))),
        tilt_deg=tilt_deg,
    )
    if abs(g_norm - gravity_m_s2) > 0.1 * gravity_m_s2:
        raise CalibrationError(
            f"specific force at rest is {g_norm:.2f} m/s^2, not near g={gravity_m_s2:g}: "
            "wrong accelerometer scale or units"
        )
    if known_q_imu_to_base is not None:
        q = quat_normalize(known_q_imu_to_base)
        return _result(imu_id, t[i1 - 1], q, b_g, b_a, gravity_m_s2, quality, "given")
    q_tilt = quat_from_two_vectors(g_hat, [0.0, 0.0, 1.0])
    R_tilt = quat_to_matrix(q_tilt)
    if pushes is None:
        pushes = [(i1, int(np.searchsorted(t, t[i1 - 1] + cfg.drive_window_s)))]
    idx = np.concatenate([np.arange(a, b) for a, b in pushes])
    noise = quality["gyro_noise_rad_s"] / math.sqrt(3.0)  # per axis, per sample
    up = np.concatenate(
        [_up_during(t[a:b], gyro[a:b] - b_g, g_hat, noise, i1 - i0) for a, b in pushes]
    )
    lev = (acc[idx] - b_a - gravity_m_s2 * up) @ R_tilt.T + [0.0, 0.0, gravity_m_s2]
    w_vert = (gyro[idx] - b_g) @ R_tilt.T[:, 2]
    straight = np.abs(w_vert) < cfg.max_turn_rate_rad_s
    a_h = lev[straight, :2]
    if len(a_h) < 5:
        raise CalibrationError("no straight drive-off after the rest: drive forward to calibrate")
    fwd = None
    if wheel_t is not None and wheel_s is not None:
        fwd = _wheel_acceleration(t[idx][straight], wheel_t, wheel_s)
    beta, consistency, rms, sigma = mounting_yaw(a_h, fwd)
    quality.update(
        drive_acc_m_s2=rms, yaw_consistency=consistency, yaw_spread_deg=math.degrees(sigma)
    )
    if rms < cfg.min_drive_acc_m_s2:
        raise CalibrationError(
            f"drive-off acceleration {rms:.3f} m/s^2 is too weak for the mounting yaw "
            f"(need {cfg.min_drive_acc_m_s2:g}): push forward more briskly"
        )
    if consistency < cfg.min_consistency:
        raise CalibrationError(
            f"drive-off acceleration is not along one axis (consistency {consistency:.2f} < "
            f"{cfg.min_consistency:g}): drive straight forward"
        )
    q = quat_normalize(quat_mul(quat_from_axis_angle([0, 0, 1], -beta), q_tilt))
    return _result(imu_id, t[i1 - 1], q, b_g, b_a, gravity_m_s2, quality, "drive-off")


def _up_during(t: Array, w: Array, up0: Array, noise_rad_s: float, n_rest: int) -> Array:
    """The up direction in sensor axes through a push that starts at ``up0``.

    A push onto a slope pitches the chair: left as at rest, the gravity the
    accelerometer feels would turn into a forward or sideways acceleration and
    skew the mounting yaw. The gyro carries it (``du/dt = -w x u``). On a level
    floor the carried tilt is only the gyro's noise and bias error (about
    0.02 deg over a push), yet times g it is a sizeable part of a gentle
    push's acceleration; so the change is shrunk towards zero unless it stands
    well above that noise (``|d|^2 -> |d|^2 - (3 sigma)^2``, positive part).
    """
    out = np.empty((len(t), 3))
    up0 = np.asarray(up0, dtype=float)
    u = up0.copy()
    dt_mean = (t[-1] - t[0]) / max(len(t) - 1, 1) if len(t) > 1 else 0.0
    for k in range(len(t)):
        tau = t[k] - t[0]
        var = noise_rad_s**2 * (dt_mean * tau + tau**2 / max(n_rest, 1))
        d = u - up0
        d2 = float(d @ d)
        keep = max(0.0, 1.0 - 9.0 * var / d2) if d2 > 0 else 0.0
        v = up0 + keep * d
        out[k] = v / np.linalg.norm(v)
        if k + 1 < len(t):
            wm = 0.5 * (w[k] + w[k + 1])
            u = u - np.cross(wm, u) * (t[k + 1] - t[k])
            u /= np.linalg.norm(u)
    return out


def estimate_wheel_latency(
    t_gyro: Array,
    w_gyro: Array,
    t_wheel: Array,
    w_wheel: Array,
    *,
    max_lag_s: float = 0.5,
    step_s: float = 0.01,
    min_corr: float = 0.8,
    min_rate_rms_rad_s: float = 0.05,
) -> tuple[float, float]:
    """Delay of the wheel stream behind the gyro, from the yaw rates both see.

    The wheels' yaw rate is a scaled (track width, skid) copy of the gyro's,
    so their correlation, which is blind to that scale, peaks at the delay:
    ``L = argmax_L corr(w_gyro(t), w_wheel(t + L))`` over ``[-max_lag, max_lag]``,
    refined by a parabola through the peak. Returns ``(L, peak correlation)``;
    ``(0.0, corr)`` when the run turns too little or the peak is weak.
    """
    t0 = max(t_gyro[0], t_wheel[0]) + max_lag_s
    t1 = min(t_gyro[-1], t_wheel[-1]) - max_lag_s
    if t1 - t0 < 10.0:
        return 0.0, 0.0
    grid = np.arange(t0, t1, step_s)
    g = np.interp(grid, t_gyro, w_gyro)
    if float(np.sqrt(np.mean(g * g))) < min_rate_rms_rad_s:
        return 0.0, 0.0
    g = g - g.mean()
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * step_s, step_s)
    corr = np.empty(len(lags))
    for i, lag in enumerate(lags):
        x = np.interp(grid + lag, t_wheel, w_wheel)
        x = x - x.mean()
        den = math.sqrt(float(np.dot(g, g)) * float(np.dot(x, x)))
        corr[i] = float(np.dot(g, x)) / den if den > 0 else 0.0
    k = int(np.argmax(corr))
    peak = float(corr[k])
    if peak < min_corr or k in (0, len(lags) - 1):
        return 0.0, peak
    c0, c1, c2 = corr[k - 1], corr[k], corr[k + 1]
    den = c0 - 2 * c1 + c2
    frac = 0.5 * (c0 - c2) / den if den < 0 else 0.0
    return float(lags[k] + frac * step_s), peak


def _wheel_acceleration(t: Array, wheel_t: Array, wheel_s: Array, h: float = 0.25) -> Array:
    """Forward acceleration at times ``t`` from the wheels' cumulative travel.

    A second difference over +-h of the travel itself: counts are exact, so
    this is not troubled by timestamp jitter the way differentiating
    ``travel / dt`` speeds twice is.
    """
    s0 = np.interp(t, wheel_t, wheel_s)
    return (np.interp(t + h, wheel_t, wheel_s) - 2 * s0 + np.interp(t - h, wheel_t, wheel_s)) / (
        h * h
    )


def _result(
    imu_id: str,
    t: float,
    q: Array,
    b_g: Array,
    b_a: Array,
    gravity: float,
    quality: dict[str, float | int],
    yaw_source: str,
) -> ImuCalibration:
    rpy = euler_from_matrix(quat_to_matrix(q))
    return ImuCalibration(
        t=float(t),
        imu=imu_id,
        q_imu_to_base=tuple(float(c) for c in q),  # type: ignore[arg-type]
        gyro_bias_rad_s=tuple(float(c) for c in b_g),  # type: ignore[arg-type]
        acc_bias_m_s2=tuple(float(c) for c in b_a),  # type: ignore[arg-type]
        gravity_m_s2=gravity,
        mount_rpy_deg=tuple(math.degrees(a) for a in rpy),  # type: ignore[arg-type]
        quality=CalibrationQuality(yaw_source=yaw_source, **quality),  # type: ignore[arg-type]
    )


class CalibrationApplier:
    """Applies an :class:`ImuCalibration`: ``v_base = R (v_sensor - b)``."""

    def __init__(self, cal: ImuCalibration) -> None:
        self.cal = cal
        self.R = quat_to_matrix(cal.q_imu_to_base)
        self._r = [tuple(float(c) for c in row) for row in self.R]
        self._bg = cal.gyro_bias_rad_s
        self._ba = cal.acc_bias_m_s2

    def apply_arrays(self, acc: Array, gyro: Array) -> tuple[Array, Array]:
        """Vectorised form for whole recordings: (n, 3) arrays in, base axes out."""
        return (acc - np.asarray(self._ba)) @ self.R.T, (gyro - np.asarray(self._bg)) @ self.R.T

    def apply(self, raw: RawImu) -> ImuSample:
        """One sample (plain floats: a 3x3 product in Python beats numpy at this size)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r
        (ax, ay, az), (bx, by, bz) = raw.acc_m_s2, self._ba
        ax, ay, az = ax - bx, ay - by, az - bz
        (gx, gy, gz), (bx, by, bz) = raw.gyro_rad_s, self._bg
        gx, gy, gz = gx - bx, gy - by, gz - bz
        return ImuSample(
            t=raw.t,
            imu=raw.imu,
            seq=raw.seq,
            acc_m_s2=(
                r00 * ax + r01 * ay + r02 * az,
                r10 * ax + r11 * ay + r12 * az,
                r20 * ax + r21 * ay + r22 * az,
            ),
            gyro_rad_s=(
                r00 * gx + r01 * gy + r02 * gz,
                r10 * gx + r11 * gy + r12 * gz,
                r20 * gx + r21 * gy + r22 * gz,
            ),
        )


class OnlineCalibrator:
    """Calibrates a live IMU stream: buffers raw samples until a rest and a drive-off are in.

    Without wheel data the mounting yaw comes from the push itself (principal
    axis of the levelled acceleration, signed by the first push). Tries once per
    ``retry_s`` of new data; the last reason it could not is in ``last_error``.
    """

    def __init__(
        self,
        gravity_m_s2: float = 9.81,
        imu_id: str = "0",
        cfg: CalibrationConfig | None = None,
        *,
        max_buffer_s: float = 120.0,
        retry_s: float = 1.0,
    ) -> None:
        self.cfg = cfg or CalibrationConfig()
        self.gravity, self.imu_id = gravity_m_s2, imu_id
        self.max_buffer_s, self.retry_s = max_buffer_s, retry_s
        self._t: list[float] = []
        self._rows: list[tuple[float, ...]] = []
        self._next_try = -math.inf
        self.last_error = "waiting for a rest period"

    def add(self, raw: RawImu) -> ImuCalibration | None:
        self._t.append(raw.t)
        self._rows.append((*raw.acc_m_s2, *raw.gyro_rad_s))
        if raw.t - self._t[0] > self.max_buffer_s:
            cut = int(np.searchsorted(self._t, raw.t - 0.5 * self.max_buffer_s))
            del self._t[:cut], self._rows[:cut]
        if raw.t < self._next_try:
            return None
        self._next_try = raw.t + self.retry_s
        t = np.asarray(self._t)
        d = np.asarray(self._rows)
        try:
            cal = calibrate_imu(
                t, d[:, :3], d[:, 3:], gravity_m_s2=self.gravity, imu_id=self.imu_id, cfg=self.cfg
            )
        except CalibrationError as err:
            self.last_error = str(err)
            return None
        if cal.quality is None or cal.quality.rest_end_t + self.cfg.drive_window_s > t[-1]:
            self.last_error = "drive-off still in progress"
            return None
        return cal
