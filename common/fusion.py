"""Fusion engine: feeds time-ordered IMU and wheel messages to the EKF.

The caller delivers messages in time order (the offline replay sorts them;
the live service buffers a short window), a wheel reading at its true
instant ``t - wheel_latency_s`` (the calibrated delay of the wheel stream
behind the IMU). At equal times the IMU sample goes first, so a wheel
interval is compared with the gyro over exactly that interval. One
:class:`FusedOdometry` comes out per IMU sample; wheel messages only correct
the state.

Per IMU sample (trapezoid of this and the previous sample):

1. the tilt filter (:mod:`.tilt`) carries the up direction ``u`` with the
   gyro and corrects it slowly with gravity, except while the chair turns and
   just after, when the IMU, wherever it sits off the turn centre (an unknown
   lever arm), feels centripetal and tangential accelerations that would pass
   for tilt;
2. the EKF predicts with the heading rate (the seed's eq. 2.7, the Euler yaw
   rate ``(w_y sin(roll) + w_z cos(roll)) / cos(pitch)``, which is what a
   tilted chair's heading does, unlike the base z rate or the rate about the
   vertical), the forward linear acceleration ``f_x - g u_x`` (gravity
   removed on slopes) and ``cos(pitch)``, which projects the travel onto
   the horizontal.

Rest is decided by :class:`~chairodom.common.stationary.StationaryDetector`; while
stationary the EKF holds the pose and each wheel message becomes a
zero-velocity update, which refines the gyro bias (the seed's "assume zero",
done with the filter instead of a dead band). The rest also gives the gyro's
x and y biases, which carry the tilt: their mean rate at rest, averaged over
up to ``xy_bias_tau_s`` of rest (a calibration's few seconds of rest, or a
stored one from another power-up, leaves them off by a few mrad/s: carried
for the tilt filter's 5 s, that is a 0.5 deg tilt, 0.1 m/s^2 of gravity in
the forward acceleration).

A self-calibrating IMU delivers samples as soon as its rest has given the
up axis and the gyro bias, before its mounting yaw is known
(``ImuSample.forward_known`` False): the heading needs only the up axis, so
it is fused from then on. What needs the forward axis waits until the yaw
is known (``forward_since``): the forward acceleration as the speed's input
(the wheels alone carry the speed until then), the accelerometer's speed as
slip evidence (the spin rule alone decides), and the tilt correction while
the chair speeds up or brakes (until then it is made only while the wheels
say the chair's own acceleration is small). When the mounting yaw in use
changes (``ImuSample.mount_yaw_rad``), the tilt state turns with the axes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import cast

import numpy as np

from .ekf import EkfNoise, OdomEKF, State
from .messages import (
    FusedOdometry,
    FusionCheckpoint,
    ImuCalibration,
    ImuSample,
    PoseFix,
    WheelOdometry,
)
from .stationary import StationaryDetector
from .tilt import TiltConfig, TiltFilter
from .wheel_model import SlipMonitor, WheelModelConfig, WheelStep

__all__ = ["FusionConfig", "FusionEngine"]

Vec3 = tuple[float, float, float]
# Plain ints for the per-sample paths (numpy indexes an IntEnum at half the speed), and the
# flat indices of the pose's 3x3 covariance block.
_X, _Y, _YAW, _V, _BG, _BA, _KG = (
    int(m) for m in (State.X, State.Y, State.YAW, State.V, State.BG, State.BA, State.KG)
)
_COV_POSE = np.array([r * len(State) + c for r in range(3) for c in range(3)])


@dataclass(frozen=True)
class FusionConfig:
    noise: EkfNoise = field(default_factory=EkfNoise)
    wheel_timeout_s: float = 0.5  # wheels silent longer: output is degraded
    max_wheel_lag_s: float = 0.25  # older wheel messages are stale and dropped
    max_imu_gap_s: float = 0.5  # a longer IMU gap is not integrated (degraded)
    tilt_tau_s: float = 5.0  # accelerometer time constant of the tilt filter
    # The IMU's distance from the turn axis, unknown (1 sigma, m): in a turn it feels a
    # centripetal and a tangential acceleration that would pass for tilt, and the tilt
    # filter takes the accelerometer with that much more noise ...
    tilt_lever_arm_m: float = 0.5
    # ... held through a turn: a bias over this long (s), not noise that fresh samples
    # average down (0.5 m alone bent the ideal slalom over hills: 5.4 mm APE, was 2.2, now 1.6)
    tilt_turn_bias_s: float = 16.0
    tilt_turn_tau_s: float = 0.1  # smoothing of the turn rate's derivative (tangential part)
    wheel_acc_tau_s: float = 0.15  # smoothing of the wheel speed for its acceleration
    rest_guard_s: float = 0.3  # zero-velocity updates wait this long for motion to show
    slip_hold_s: float = 0.3  # how long a slipping wheel keeps the slip flag up
    wheel_model: WheelModelConfig = field(default_factory=WheelModelConfig)
    default_track_width_m: float = 0.6  # slip check's prior when the wheels do not say
    max_pose_lag_s: float = 1.0  # older absolute poses are stale and dropped
    # Without the forward axis the tilt is corrected only while the wheels' acceleration is
    # below this (the chair's own acceleration cannot be taken out along an unknown axis).
    blind_tilt_max_acc_m_s2: float = 0.05
    # A calibration's rest counts as this stream's when the first sample follows it within this.
    fresh_rest_s: float = 2.0
    xy_bias_tau_s: float = 60.0  # the x/y gyro biases: a mean over this much rest (s)


def _finite(values: list[float] | tuple[float, ...], n: int) -> bool:
    """``n`` values, all finite (a checkpoint's, before they go into the filter)."""
    return len(values) == n and all(math.isfinite(v) for v in values)


class FusionEngine:
    """Stateful fusion of one IMU stream and the wheel odometry."""

    def __init__(self, cal: ImuCalibration, cfg: FusionConfig | None = None) -> None:
        self.cfg = cfg or FusionConfig()
        q = cal.quality
        gyro_noise = max((q.gyro_noise_rad_s if q else 0.003) / math.sqrt(3.0), 1e-4)
        acc_noise = max(q.gravity_residual_m_s2 if q else 0.05, 1e-3)
        self.g = cal.gravity_m_s2
        self.latency = cal.wheel_latency_s
        self.ekf = OdomEKF(replace(self.cfg.noise, gyro_noise_rad_s=gyro_noise))
        # A calibration made from this very stream (offline replay, or at start-up) leaves
        # only the noise of its rest mean in the bias, and its rest must not be used twice;
        # one from an earlier session knows nothing of today's turn-on bias.
        self._cal_rest = (q.rest_start_t, q.rest_end_t) if q else None
        self._bias_sigma_fresh = max(
            gyro_noise / math.sqrt(q.rest_samples) if q else math.inf,
            self.cfg.noise.min_gyro_bias_rad_s,
        )
        self.rest = StationaryDetector(gyro_noise * math.sqrt(3.0), acc_noise, self.g)
        self.tilt = TiltFilter(self.g, TiltConfig(tau_s=self.cfg.tilt_tau_s))
        self.t: float | None = None  # filter time: the last IMU stamp (or wheel, without IMU)
        self._t_imu = -math.inf  # the last IMU stamp
        self._prev: tuple[Vec3, Vec3] | None = None
        self._w_last = 0.0  # last heading rate (rad/s)
        self._a_last = 0.0  # last forward linear acceleration (m/s^2)
        self._w_int = 0.0  # its integral since the last wheel message
        self._a_int = 0.0  # ... and the forward acceleration's
        self._w_dt = 0.0
        self._w_n = 0
        self._rest_queue: deque[tuple[float, float, int, float, float, float]] = deque()
        self._wx_int = self._wy_int = 0.0  # x and y rates integrated since the last wheel message
        self.bias_xy = [0.0, 0.0]  # the gyro's x and y biases left after the calibration (rad/s)
        self._bias_xy_s = 0.0  # seconds of rest they are the mean of
        self._v_wheel: float | None = None
        self._a_wheel = 0.0
        self._t_wheel: float | None = None
        self._t_slip = -math.inf
        self._psi = 0.0  # integral of the raw heading rate up to self.t (rad)
        self._psi_wheel: float | None = None  # ... at the previous wheel reading
        self._odo = 0.0  # the wheels' odometer, slip removed (m)
        self._travel_prev = 0.0  # the wheel odometry's own odometer at the last reading
        self.slip_monitor: SlipMonitor | None = None
        self.stationary = False
        self._wz_prev: float | None = None  # the turn rate, and its derivative, smoothed
        self._wz_dot = 0.0
        # what a turn adds to the acceleration is a bias held through it: a tilt step sees
        # it this many times over
        self._turn_bias = math.sqrt(self.cfg.tilt_turn_bias_s / self.tilt.cfg.update_period_s)
        self._imu_gap = False  # the IMU stream had a gap the wheels have not bridged yet
        self._yaw_wheels: float | None = None  # the wheel odometry's heading, last reading
        self._resumed_track = 0.0  # the track width learnt before a restart (m; 0: none)
        self._resume_t = math.inf  # the checkpoint's time, when resumed
        self._frame_yaw: float | None = None  # mount yaw of the axes the state is kept in
        self.forward = True  # the IMU's forward axis is known
        self.forward_since: float | None = None  # since when (s; None: not yet)
        self.counts = {
            "imu": 0, "wheels": 0, "stale": 0, "gap": 0, "slip": 0, "gated": 0,
            "pose": 0, "pose_gated": 0, "bridged": 0, "wheels_only": 0,
        }  # fmt: skip

    def on_imu(self, s: ImuSample) -> FusedOdometry | None:
        """Predict to this sample and return the fused estimate (None if out of order)."""
        t, f, w = s.t, s.acc_m_s2, s.gyro_rad_s
        if self.t is not None and not t > self.t:
            self.counts["stale"] += 1
            return None
        self.counts["imu"] += 1
        if s.mount_yaw_rad != self._frame_yaw or s.forward_known != self.forward:
            self._frame(s, t)
        bg = self.ekf.x.item(_BG)
        bg_sigma = math.sqrt(self.ekf.P.item(_BG, _BG))
        self.stationary = self.rest.on_imu(t, w[0], w[1], w[2] - bg, *f, bg_sigma)
        gap = False
        if self.t is None:
            self._start(t)
            # Calibrated at a rest just before (the first rest, which may go on): up is exactly
            # the rest's, base z, whereas this sample may already be a push.
            self.tilt.start((0.0, 0.0, self.g) if self._cal_rest is not None else f)
            # Resumed: if the IMU samples since the checkpoint are lost (no history to
            # replay), the first wheel reading bridges the time; if not, the gyro has it.
            self._imu_gap = t - self._resume_t > self.cfg.max_imu_gap_s
        elif t - self.t > self.cfg.max_imu_gap_s:
            gap = True
            self.counts["gap"] += 1
            self._imu_gap = True  # the next wheel reading bridges it
        else:
            self._predict(t - self.t, w, f, bg)
        self.t = self._t_imu = t
        self._prev = (w, f)
        return self._output(t, gap)

    def _frame(self, s: ImuSample, t: float) -> None:
        """The sample's axes: turn what is kept in the old ones; note the forward axis."""
        if self._frame_yaw is not None and s.mount_yaw_rad != self._frame_yaw:
            d = s.mount_yaw_rad - self._frame_yaw
            self.tilt.turn_about_z(d)
            c, sn = math.cos(d), math.sin(d)
            bx, by = self.bias_xy
            self.bias_xy = [c * bx - sn * by, sn * bx + c * by]
            if self._prev is not None:
                self._prev = cast(
                    tuple[Vec3, Vec3],
                    tuple((c * v[0] - sn * v[1], sn * v[0] + c * v[1], v[2]) for v in self._prev),
                )
        self._frame_yaw = s.mount_yaw_rad
        if s.forward_known and (not self.forward or self.forward_since is None):
            self.forward_since = t
        self.forward = s.forward_known

    @property
    def t_imu(self) -> float:
        """The last IMU sample's stamp (s; -inf before the first)."""
        return self._t_imu

    def checkpoint(self) -> FusionCheckpoint | None:
        """What a restarted engine needs to go on from here (see :meth:`resume`): the
        estimate now and the wheel odometry it has taken in, consistent with each other.
        None before the first IMU sample."""
        if self.t is None:
            return None
        now = self._output(self.t, False)
        travel = self._travel_prev if self._yaw_wheels is not None else None
        tilt, last = self.tilt, self._prev
        return FusionCheckpoint(
            t=self.t,
            fused=now,
            wheel_travel_m=travel,
            wheel_yaw=self._yaw_wheels,
            filter_states=[s.name for s in State],
            filter_x=self.ekf.x[:, 0].tolist(),
            filter_cov=self.ekf.P.ravel().tolist(),
            tilt_up=tilt.u,
            tilt_offset=cast(Vec3, tuple(tilt.beta.tolist())),
            tilt_cov=tilt.P.ravel().tolist(),
            last_gyro_rad_s=last[0] if last else None,
            last_acc_m_s2=last[1] if last else None,
            frame_mount_yaw_rad=self._frame_yaw,
            gyro_bias_xy_rad_s=(self.bias_xy[0], self.bias_xy[1], self._bias_xy_s),
            forward_known=self.forward,
        )

    def resume(self, cp: FusionCheckpoint) -> None:
        """Continue from a previous run's checkpoint (a crash, a restart): its pose, the
        pose's covariance, the speed and the gyro bias, instead of the origin. If the
        first IMU sample comes much later than the checkpoint (nobody replayed what the
        sources published meanwhile), the first wheel reading bridges the time, as after
        an IMU gap. Before the first IMU sample only."""
        if self.t is not None:
            raise RuntimeError("resume() must come before the first IMU sample")
        last = cp.fused
        x, P = self.ekf.x, self.ekf.P
        x[State.X, 0], x[State.Y, 0], x[State.YAW, 0] = last.x, last.y, last.yaw
        x[State.V, 0], x[State.BG, 0] = last.vx, last.gyro_bias_rad_s
        self._resume_t = cp.t
        P[:3, :3] = np.array(last.cov_pose, dtype=float).reshape(3, 3)
        self._resumed_track = last.track_width_m  # the learnt one, for the bridge
        if cp.wheel_travel_m is not None and cp.wheel_yaw is not None:
            self._travel_prev = cp.wheel_travel_m
            self._yaw_wheels = cp.wheel_yaw
        self._resume_filter(cp)

    def _resume_filter(self, cp: FusionCheckpoint) -> None:
        """The whole filter, tilt and last IMU sample, when the checkpoint has them (and
        they are sound): the first sample after it is then integrated from ``cp.t`` as
        if no restart had happened (or, after a long one, is a gap the wheels bridge)."""
        n = len(State)
        same = cp.filter_states == [s.name for s in State]
        if same and _finite(cp.filter_x, n) and _finite(cp.filter_cov, n * n):
            self.ekf.x[:, 0] = cp.filter_x
            self.ekf.x[State.D, 0] = 0.0  # an odometer: only its changes count, as _odo's
            self.ekf.P[:, :] = np.reshape(cp.filter_cov, (n, n))
        g, f, u, beta = cp.last_gyro_rad_s, cp.last_acc_m_s2, cp.tilt_up, cp.tilt_offset
        sound = g and f and u and beta and _finite([*g, *f, *u, *beta], 12)
        # sound: none of them is None
        if sound and _finite(cp.tilt_cov, 36) and math.hypot(*cast(Vec3, u)) > 0.5:
            self.tilt.restore(cast(Vec3, u), cast(Vec3, beta), np.reshape(cp.tilt_cov, (6, 6)))
            self._start(cp.t)
            self.t = self._t_imu = cp.t
            self._prev = cast(tuple[Vec3, Vec3], (g, f))
            if cp.frame_mount_yaw_rad is not None and math.isfinite(cp.frame_mount_yaw_rad):
                self._frame_yaw = cp.frame_mount_yaw_rad  # the axes they are kept in
                self.forward = cp.forward_known
                self.forward_since = cp.t if cp.forward_known else None
            b = cp.gyro_bias_xy_rad_s
            if b is not None and _finite(list(b), 3):
                self.bias_xy, self._bias_xy_s = [b[0], b[1]], max(b[2], 0.0)

    def _start(self, t: float) -> None:
        """First sample: choose the bias prior by whether the calibration is from this stream
        (its rest just before: a self-calibration delivers its first sample a little after)."""
        if self._cal_rest is not None and t <= self._cal_rest[1] + self.cfg.fresh_rest_s:
            self.ekf.P[State.BG, State.BG] = self._bias_sigma_fresh**2
            # A self-calibration takes its rest while the chair still rests: what is left
            # of it refines the bias at once (the first motion ends it as any rest).
            self.rest.prime(self._cal_rest[0])
        else:
            self._cal_rest = None

    def _predict(self, dt: float, w: Vec3, f: Vec3, bg: float) -> None:
        assert self._prev is not None
        pw, pf = self._prev
        wx, wy = 0.5 * (w[0] + pw[0]), 0.5 * (w[1] + pw[1])
        self._wx_int += wx * dt
        self._wy_int += wy * dt
        bx, by = self.bias_xy
        wm = (wx - bx, wy - by, 0.5 * (w[2] + pw[2]))
        fm = (0.5 * (f[0] + pf[0]), 0.5 * (f[1] + pf[1]), 0.5 * (f[2] + pf[2]))
        v = self.ekf.x.item(_V)
        wz = wm[2] - bg
        self.tilt.propagate(dt, (wm[0], wm[1], wz))
        # In a turn the IMU, off the turn centre by an unknown lever arm, feels a centripetal
        # and a tangential acceleration that would pass for tilt: the accelerometer counts
        # for less then, not for nothing (frozen through a long turn, the gyro-carried up
        # precessed by the accelerometer offset: 1.7 deg rms roll on a flat figure-eight).
        if self._wz_prev is not None:
            k = dt / (self.cfg.tilt_turn_tau_s + dt)
            self._wz_dot += k * ((wz - self._wz_prev) / dt - self._wz_dot)
        self._wz_prev = wz
        turn = (wz * wz + abs(self._wz_dot)) * self.cfg.tilt_lever_arm_m * self._turn_bias
        if self.forward:
            self.tilt.observe(dt, fm, self._a_wheel, v * wz, turn)
        elif abs(self._a_wheel) < self.cfg.blind_tilt_max_acc_m_s2:
            # nor is the turn's lateral acceleration known along an unknown axis
            self.tilt.observe(dt, fm, 0.0, 0.0, turn + abs(v * wz) * self._turn_bias)
        w_v, c2 = self.tilt.heading_rate(wm)  # seed eq. 2.7; c2 = cos^2(pitch)
        # The accelerometer's own up; without the forward axis, no acceleration at all.
        self._a_last = fm[0] - self.g * self.tilt.gravity_x() if self.forward else 0.0
        self.ekf.propagate(
            dt, w_v, self._a_last, math.sqrt(c2), hold=self.stationary, accel=self.forward
        )
        self._w_int += w_v * dt
        self._a_int += self._a_last * dt
        self._psi += w_v * dt
        self._w_dt += dt
        self._w_n += 1
        self._w_last = w_v

    def on_wheels(self, w: WheelOdometry, imu_silent: bool | None = None) -> FusedOdometry | None:
        """Correct the state with one wheel interval. While the IMU is silent the wheels
        carry the estimate alone: then this returns it (degraded), as ``on_imu`` does
        otherwise. Silent: ``imu_silent`` when the caller knows (live, from arrival
        times: an IMU stream merely delayed must not be overtaken, its samples would all
        be stale), else judged by the stamps (the reading more than ``max_imu_gap_s``
        after the last IMU sample: right when the streams come in time order)."""
        t_w = w.t - self.latency  # the reading's true instant, on the IMU's clock
        if self.t is None or t_w < self.t - self.cfg.max_wheel_lag_s:
            self.counts["stale"] += 1
            return None
        if imu_silent is None:
            imu_silent = t_w - self._t_imu > self.cfg.max_imu_gap_s
        if imu_silent and t_w > self.t:
            self.t = t_w  # the filter moves on with the wheels ...
            self._imu_gap = True  # ... which bridge the time without the IMU
            self.counts["wheels_only"] += 1
        self.counts["wheels"] += 1
        self.rest.on_wheels(t_w, w.moved)
        self._track_wheel_acceleration(w)
        if self.stationary:
            self._queue_rest(t_w)
        else:
            self._rest_queue.clear()  # the last moments before motion were not rest after all
        self._slip_check(w, t_w)
        self._w_int = self._a_int = self._w_dt = self._wx_int = self._wy_int = 0.0
        self._w_n = 0
        self._t_wheel = t_w
        return self._output(t_w, True) if imu_silent and self.t == t_w else None

    def _slip_check(self, w: WheelOdometry, t_w: float) -> None:
        """Pass the interval through the slip monitor; the released ones update the EKF."""
        mon = self.slip_monitor
        if mon is None:
            b = w.track_width_m or self.cfg.default_track_width_m
            mon = self.slip_monitor = SlipMonitor(b, self.cfg.wheel_model)
        x = self.ekf.x
        d_l = w.left_m if w.left_m is not None else w.left_m_s * w.dt
        d_r = w.right_m if w.right_m is not None else w.right_m_s * w.dt
        assert self.t is not None
        psi = self._psi - self._w_last * (self.t - t_w)
        prev = self._psi_wheel
        self._psi_wheel = psi
        missed = w.travel_m - self._travel_prev - 0.5 * (d_l + d_r)
        self._travel_prev = w.travel_m
        if prev is None or abs(missed) > 1e-6:
            # First reading, or readings were lost: the gyro's heading change cannot be
            # matched to this interval. Its travel (and the lost one) go in unchecked.
            mon.reset()
            step = WheelStep(missed + 0.5 * (d_l + d_r), False)
        else:
            dpsi = psi - prev - x.item(_BG) * w.dt
            dv = self._a_int - x.item(_BA) * self._w_dt if self.forward else None
            step = mon.push(t_w, w.dt, d_l, d_r, dpsi, x.item(_V), dv)
        if step.slip:
            self._t_slip = t_w
            self.counts["slip"] += 1
        if step.retro_m:
            self.ekf.shift_travel(step.retro_m)
        self._odo += step.retro_m + step.travel_m
        if self._imu_gap:
            self._bridge(w, t_w)
        self._yaw_wheels = w.yaw
        if not self.ekf.update_travel(self._odo, self.t - t_w):
            self._t_slip = t_w
            self.counts["gated"] += 1

    def _bridge(self, w: WheelOdometry, t_w: float) -> None:
        """After an IMU gap (a lost link, a restarted IMU service) the chair went on: its
        wheels say how far and, scaled to the learnt track width, how much it turned."""
        self._imu_gap = False
        if self._yaw_wheels is None:
            return
        dyaw = w.yaw - self._yaw_wheels
        learnt = self._track_width() or self._resumed_track
        if learnt and w.track_width_m:
            dyaw *= w.track_width_m / learnt  # the wheel odometry's yaw is for the tape track
        assert self.t is not None
        self.ekf.coast(self._odo, self.t - t_w, dyaw)
        self.counts["bridged"] += 1

    def on_pose(self, p: PoseFix) -> bool:
        """Fuse one absolute pose; False if stale, from the future or gated out."""
        lead = None if self.t is None else self.t - p.t
        if lead is None or not -0.05 <= lead <= self.cfg.max_pose_lag_s:
            self.counts["stale"] += 1
            return False
        x = self.ekf.x
        w_now = (
            0.0
            if self.stationary
            else (self._w_last - x[State.BG, 0].item()) * (1.0 + x[State.KG, 0].item())
        )
        cov = np.array(p.cov, dtype=float).reshape(3, 3)
        if self.ekf.update_pose((p.x, p.y, p.yaw), cov, lead, w_now, p.has_yaw) is None:
            self.counts["pose_gated"] += 1
            return False
        self.counts["pose"] += 1
        return True

    def _queue_rest(self, t_w: float) -> None:
        """Zero-velocity updates, applied ``rest_guard_s`` late.

        The detector notices motion some tens of ms after it starts (the first tick,
        the IMU's running means); an interval is used only once the rest has lasted
        that much longer, so the onset of motion never teaches the filter a bias. The
        calibration's own rest is skipped: its mean is the bias prior already.
        """
        if not (self._cal_rest and t_w <= self._cal_rest[1]):
            if self._w_dt > 0:
                k = 1.0 / self._w_dt
                w_bar, wx, wy = self._w_int * k, self._wx_int * k, self._wy_int * k
            else:  # no IMU sample since the last reading: its rate holds
                w_bar, wx, wy = self._w_last, 0.0, 0.0
            self._rest_queue.append((t_w, w_bar, self._w_n, wx, wy, self._w_dt))
        q = self._rest_queue
        while q and q[0][0] <= t_w - self.cfg.rest_guard_s:
            _, w_bar, n, wx, wy, dt = q.popleft()
            self.ekf.update_rest(w_bar, n)
            if dt <= 0.0:
                continue
            self._bias_xy_s += dt
            k = dt / min(self._bias_xy_s, self.cfg.xy_bias_tau_s)
            self.bias_xy[0] += k * (wx - self.bias_xy[0])
            self.bias_xy[1] += k * (wy - self.bias_xy[1])

    def wheel_model_summary(self) -> dict[str, float]:
        """What the wheels-against-gyro model has learnt (empty before any wheel reading)."""
        mon = self.slip_monitor
        if mon is None:
            return {}
        fit = mon.fit
        k_l, k_r = fit.radius_scales
        return {
            "track_width_m": fit.track_width_m,
            "radius_scale_left": k_l,
            "radius_scale_right": k_r,
            "residual_rad": fit.resid_rms_rad,
            "windows": fit.windows,
            "turned_rad": fit.turned_rad,
            "ready": fit.ready,
            "slip_episodes": mon.episodes,
            # The EKF's scale states: 1 unless absolute poses have taught them.
            "gyro_scale": 1.0 + self.ekf.x[State.KG, 0].item(),
            "distance_scale": 1.0 + self.ekf.x[State.KD, 0].item(),
        }

    def _track_wheel_acceleration(self, w: WheelOdometry) -> None:
        """Smoothed forward acceleration from wheel speed: the tilt filter's motion model."""
        if self._v_wheel is None:
            self._v_wheel = w.vx
            return
        k = min(1.0, w.dt / self.cfg.wheel_acc_tau_s)
        v_new = self._v_wheel + k * (w.vx - self._v_wheel)
        self._a_wheel += k * ((v_new - self._v_wheel) / w.dt - self._a_wheel)
        self._v_wheel = v_new

    def _track_width(self) -> float:
        mon = self.slip_monitor
        return mon.fit.track_width_m if mon is not None and mon.fit.ready else 0.0

    def _output(self, t: float, gap: bool) -> FusedOdometry:
        x = self.ekf.x[:, 0].tolist()
        P = self.ekf.P
        roll, pitch = self.tilt.roll_pitch()
        wheels_ok = self._t_wheel is not None and t - self._t_wheel <= self.cfg.wheel_timeout_s
        return FusedOdometry(
            t=t,
            x=x[_X],
            y=x[_Y],
            yaw=x[_YAW],
            roll=roll,
            pitch=pitch,
            vx=x[_V],
            wz=0.0 if self.stationary else (self._w_last - x[_BG]) * (1.0 + x[_KG]),
            cov_pose=tuple(P.ravel()[_COV_POSE].tolist()),
            var_vx=P.item(_V, _V),
            gyro_bias_rad_s=x[_BG],
            stationary=self.stationary,
            slip=t - self._t_slip <= self.cfg.slip_hold_s,
            degraded=gap or not wheels_ok,
            track_width_m=self._track_width(),
            forward_known=self.forward,
        )
