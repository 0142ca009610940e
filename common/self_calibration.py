"""An IMU calibrating itself on the chair, online: first the rest, then the mounting yaw.

Fed the raw samples (sensor axes) and, where there are wheels, their
odometer, in time order:

1. **Rest.** The samples are summed in blocks of ``block_s``; a block is
   still when the gyro's and the accelerometer's standard deviations over the
   ``window_s`` centred on it are below ``k_noise`` times their noise floor
   (the 10th percentile of the windows seen so far, within absolute bounds,
   as the batch finder :func:`~.rest.quiet_mask` does over a whole run) and,
   with wheels, no wheel turned within ``wheel_margin_s`` of it (silent wheels
   are no evidence: a block waits until the wheel stream has passed it). The
   first run of still blocks lasting ``min_rest_s`` gives the gyro bias (its
   mean rate), the up direction (its mean specific force; the seed's roll and
   pitch, as the shortest-arc quaternion ``q_tilt`` onto base z) and the
   accelerometer's bias along gravity. From then on the heading can be fused:
   its rate needs only the up axis and the gyro bias.
2. **Mounting yaw** (:mod:`.mounting_yaw`), on every block after the rest:
   the levelled horizontal specific force ``(R_tilt (a - b_a - g u))_xy``
   with ``u`` the up direction carried by the gyro (``du/dt = -w x u``) so that
   a slope does not pass for an acceleration, re-set from gravity at every
   later rest of ``rerest_s``. On a level floor the carried change ``d`` from
   the last rest's up is nothing but the gyro's noise and bias error, which
   grow with the time ``tau`` since that rest and, times g, would leak into
   the acceleration just as a push does; so ``d`` is shrunk towards zero
   unless it stands well above them (``|d|^2 -> |d|^2 - (3 sigma)^2``, positive
   part, ``sigma^2 = s_g^2 (dt tau + tau^2 / n_rest)``, ``s_g`` the rest's gyro
   noise per axis and sample); the rate about the chair's up axis; and, with
   wheels, the chair's forward acceleration, the second difference of their
   odometer at the block centres (counts are exact; differentiating speeds
   over jittered stamps is not). Once the yaw's uncertainty is below the gate
   the forward axis is *known*; the estimate keeps improving as the chair
   drives. The mounting is ``q_imu_to_base = q_z(-beta) q_tilt``.

A given mounting (``known_q``: a dataset's ``imu_to_base``) skips step 2: the
rest then gives the biases only. Pure: no clock, no I/O; the same object runs
in the offline replay and in the IMU service.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, TypedDict, cast

import numpy as np

from .errors import CalibrationError
from .frames import (
    euler_from_matrix,
    quat_from_axis_angle,
    quat_from_two_vectors,
    quat_mul,
    quat_normalize,
    quat_to_matrix,
    wrap_angle,
)
from .messages import CalibrationQuality, ImuCalibration
from .mounting_yaw import MountingYaw, MountingYawConfig

__all__ = ["ImuSelfCalibration", "SelfCalibrationConfig", "calibrate_imu"]

Vec3 = tuple[float, float, float]


class _RestQuality(TypedDict):
    """The rest's part of :class:`CalibrationQuality`."""

    rest_start_t: float
    rest_end_t: float
    rest_samples: int
    gravity_measured_m_s2: float
    gravity_residual_m_s2: float
    gyro_noise_rad_s: float
    tilt_deg: float


class _YawQuality(TypedDict, total=False):
    """The mounting yaw's part of :class:`CalibrationQuality` (none when given)."""

    drive_acc_m_s2: float
    yaw_consistency: float
    yaw_spread_deg: float
    yaw_n_eff: float
    yaw_evidence_s: float
    yaw_gain: float
    yaw_known_t: float


@dataclass(frozen=True)
class SelfCalibrationConfig:
    block_s: float = 0.1
    window_s: float = 0.5  # the quiet test's window, centred on a block
    min_rest_s: float = 3.0
    # The first rest is taken once it has lasted this long (or when it ends, if sooner): the
    # stream is fused from then on, while the chair still rests (the fusion refines the
    # biases over the remainder). Longer buys a better mean, but the samples since the
    # rest's end come out at once when it ends (it is known a moment later): a burst.
    max_rest_s: float = 3.0
    k_noise: float = 4.0
    gyro_floor_rad_s: tuple[float, float] = (0.002, 0.03)  # clip range of the gyro threshold
    acc_floor_m_s2: tuple[float, float] = (0.01, 0.3)  # clip range of the accel threshold
    floor_windows: int = 3000  # the noise floor's memory (windows)
    wheel_margin_s: float = 0.25
    rerest_s: float = 1.0  # a later rest this long re-sets the carried up direction
    # The accelerometer's horizontal bias over g (20 mg: 0.02 rad): the rest's up is off
    # the true vertical by that much, so carrying it through a turn moves it by as much
    # times the angle turned, which is no tilt at all.
    acc_tilt_offset_rad: float = 0.02
    rest_rate_rad_s: float = 0.005  # after the first rest: a later one turns slower than this
    acc_shift_m_s2: float = 0.03  # a rest's mean specific force moving this much: a push
    gyro_shift_rad_s: float = 0.005  # ... its mean rate: a turn
    gravity_tolerance: float = 0.1  # |mean specific force at rest| within 10 % of g
    yaw: MountingYawConfig = field(default_factory=MountingYawConfig)


class _Floor:
    """A running low percentile of the last ``size`` values (a sorted list beside the
    order they came in: insertion and removal are memory moves, not sorts)."""

    def __init__(self, size: int, q: float = 0.1) -> None:
        self.size, self.q = size, q
        self._order: deque[float] = deque()
        self._sorted: list[float] = []

    def add(self, v: float) -> None:
        self._order.append(v)
        bisect.insort(self._sorted, v)
        if len(self._order) > self.size:
            old = self._order.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, old)]

    def value(self) -> float:
        s = self._sorted
        return s[min(len(s) - 1, int(self.q * len(s)))] if s else math.inf


class _Block:
    """Sums of one block's samples: raw (for rest) and levelled (for the yaw)."""

    __slots__ = ("a", "aa", "g", "gg", "h", "lev", "n", "t0", "up")

    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.n = 0
        self.a = [0.0, 0.0, 0.0]
        self.aa = [0.0, 0.0, 0.0]
        self.g = [0.0, 0.0, 0.0]
        self.gg = [0.0, 0.0, 0.0]
        self.lev = 0  # samples levelled (after the rest calibration)
        self.h = [0.0, 0.0]  # levelled horizontal specific force, its mean
        self.up = 0.0  # rate about the up axis, its mean


def _rotated(u: Vec3, w: Vec3, dt: float) -> Vec3:
    """``u`` turned by the rotation vector ``w dt`` (Rodrigues)."""
    wx, wy, wz = w[0] * dt, w[1] * dt, w[2] * dt
    a = math.sqrt(wx * wx + wy * wy + wz * wz)
    if a < 1e-12:
        return u
    kx, ky, kz = wx / a, wy / a, wz / a
    c, s = math.cos(a), math.sin(a)
    dot = kx * u[0] + ky * u[1] + kz * u[2]
    cx, cy, cz = ky * u[2] - kz * u[1], kz * u[0] - kx * u[2], kx * u[1] - ky * u[0]
    return (
        u[0] * c + cx * s + kx * dot * (1.0 - c),
        u[1] * c + cy * s + ky * dot * (1.0 - c),
        u[2] * c + cz * s + kz * dot * (1.0 - c),
    )


class _Window:
    """The sums of a few blocks: their count, means and standard deviations."""

    __slots__ = ("a", "g", "n", "sa", "sg")

    def __init__(self, blocks: list[_Block]) -> None:
        n = 0
        a, aa, g, gg = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        for b in blocks:
            n += b.n
            for k in range(3):
                a[k] += b.a[k]
                aa[k] += b.aa[k]
                g[k] += b.g[k]
                gg[k] += b.gg[k]
        self.n = n
        if n < 2:
            self.a = self.g = (0.0, 0.0, 0.0)
            self.sa = self.sg = math.inf
            return
        self.a = cast(Vec3, tuple(x / n for x in a))
        self.g = cast(Vec3, tuple(x / n for x in g))
        self.sa = math.sqrt(sum(max(aa[k] / n - self.a[k] ** 2, 0.0) for k in range(3)))
        self.sg = math.sqrt(sum(max(gg[k] / n - self.g[k] ** 2, 0.0) for k in range(3)))


class ImuSelfCalibration:
    """Rest, then mounting yaw, from one IMU's raw stream (and the wheels')."""

    def __init__(
        self,
        gravity_m_s2: float = 9.81,
        imu_id: str = "0",
        cfg: SelfCalibrationConfig | None = None,
        *,
        wheels: bool = True,
        known_q: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.cfg = c = cfg or SelfCalibrationConfig()
        self.g, self.imu_id, self.wheels = gravity_m_s2, imu_id, wheels
        self.known_q = None if known_q is None else tuple(quat_normalize(known_q).tolist())
        self.yaw = MountingYaw(c.yaw, wheels=wheels)
        self._half = max(1, round(0.5 * c.window_s / c.block_s))  # blocks each side
        self._t0: float | None = None
        self._cur: _Block | None = None
        self._closed: deque[_Block] = deque()  # closed blocks not yet decided
        self._ctx: deque[_Block] = deque(maxlen=self._half)  # decided blocks before them
        self._floor_g = _Floor(c.floor_windows)
        self._floor_a = _Floor(c.floor_windows)
        self._wheel_t: list[float] = []  # wheel reading stamps (s) ...
        self._wheel_s: list[float] = []  # ... and the odometer then (m)
        self._moved: deque[tuple[float, float]] = deque()  # (t, dt) of readings that moved
        self._cover = -math.inf if wheels else math.inf  # the wheels' latest stamp
        self._seg: list[_Block] = []  # the still blocks of the current rest
        # their samples, acc and gyro summed: [int, list[float], list[float]]
        self._seg_sum: list[Any] = [0, [0.0] * 3, [0.0] * 3]
        self._refused = ""  # why a rest was not taken
        # The rest calibration, once found.
        self.rest: tuple[float, float, int] | None = None  # t0, t1, samples
        self._bg: Vec3 = (0.0, 0.0, 0.0)
        self._ba: Vec3 = (0.0, 0.0, 0.0)
        self._tilt: np.ndarray | None = None  # q_tilt
        self._R: tuple[Vec3, Vec3, Vec3] | None = None  # R(q_tilt), rows
        self._u: Vec3 = (0.0, 0.0, 1.0)  # up in sensor axes, carried by the gyro
        self._u0: Vec3 = (0.0, 0.0, 1.0)  # ... as last seen at rest
        self._t_u0 = 0.0  # when
        self._turned = 0.0  # the angle turned about up since then (rad)
        self._s_g2 = 0.0  # the rest's gyro noise variance per axis and sample ((rad/s)^2)
        self._dt = 0.01  # the mean sample period (s)
        self._quality = cast(_RestQuality, {})  # filled in by the rest
        self.t_rest = math.nan  # when the rest calibration was found (s, stream time)
        self.t_known = math.nan  # when the yaw became known
        self.t_last = -math.inf
        self.note = "waiting for a rest: keep the chair still"
        self.version = 0  # bumped whenever the calibration in use changes
        self._applied_beta = 0.0
        self._cal: ImuCalibration | None = None

    # -- input ------------------------------------------------------------------------
    def on_travel(self, t: float, odometer_m: float, moved: bool, dt: float) -> None:
        """One wheel reading at ``t`` (s, on the IMU's clock: its latency removed): the
        signed forward odometer (m) and whether a wheel turned over the last ``dt`` s."""
        if not self.wheels or not t > self._cover:
            return
        self._cover = t
        self._wheel_t.append(t)
        self._wheel_s.append(odometer_m)
        if moved:
            self._moved.append((t, dt))
        self._decide()

    def imu_only(self) -> None:
        """No wheels after all (no encoder on the bus): judge rest by the IMU alone and
        take the yaw from the pushes themselves."""
        if not self.wheels:
            return
        self.wheels = False
        self._cover = math.inf
        if not self.yaw.known:
            self.yaw = MountingYaw(self.cfg.yaw, wheels=False)
        self._decide()

    def on_imu(self, t: float, acc: Vec3, gyro: Vec3) -> None:
        """One raw sample (s, m/s^2, rad/s; sensor axes), stamps increasing."""
        c = self.cfg
        if self._t0 is None:
            self._t0 = t
            self._cur = _Block(t)
        b = self._cur
        assert b is not None
        while t >= b.t0 + c.block_s:
            if self._R is not None:
                self._level(b)
            self._closed.append(b)
            b = self._cur = _Block(b.t0 + c.block_s)
        self.t_last = t
        b.n += 1
        ax, ay, az = acc
        gx, gy, gz = gyro
        s = b.a
        s[0] += ax
        s[1] += ay
        s[2] += az
        s = b.aa
        s[0] += ax * ax
        s[1] += ay * ay
        s[2] += az * az
        s = b.g
        s[0] += gx
        s[1] += gy
        s[2] += gz
        s = b.gg
        s[0] += gx * gx
        s[1] += gy * gy
        s[2] += gz * gz
        if self._closed:
            self._decide()

    def _level(self, b: _Block) -> None:
        """The block's levelled horizontal specific force and rate about up, from its
        means; the up direction carried through it by the gyro (the block's mean rate,
        a rotation exact for a constant rate)."""
        if b.n == 0:
            return
        k = 1.0 / b.n
        bg, ba, R = self._bg, self._ba, self._R
        assert R is not None
        w = (b.g[0] * k - bg[0], b.g[1] * k - bg[1], b.g[2] * k - bg[2])
        a = (b.a[0] * k - ba[0], b.a[1] * k - ba[1], b.a[2] * k - ba[2])
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
        w_up = r20 * w[0] + r21 * w[1] + r22 * w[2]
        T = self.cfg.block_s
        self._turned += abs(w_up) * T
        u_start = self._u
        u_end = _rotated(u_start, w, -T)  # du/dt = -w x u
        self._u = u_end
        ux, uy, uz = u_start[0] + u_end[0], u_start[1] + u_end[1], u_start[2] + u_end[2]
        # The carried change, shrunk unless it stands above what the gyro's errors make
        # and what carrying the accelerometer's up (tilted by its bias) about the true
        # vertical in a turn makes.
        u0 = self._u0
        n = math.sqrt(ux * ux + uy * uy + uz * uz)
        dx, dy, dz = ux / n - u0[0], uy / n - u0[1], uz / n - u0[2]
        d2 = dx * dx + dy * dy + dz * dz
        tau = b.t0 + 0.5 * T - self._t_u0
        assert self.rest is not None
        var = self._s_g2 * (self._dt * tau + tau * tau / self.rest[2])
        var += (self.cfg.acc_tilt_offset_rad * self._turned) ** 2
        keep = 1.0 - 9.0 * var / d2 if d2 > 9.0 * var else 0.0
        ux, uy, uz = u0[0] + keep * dx, u0[1] + keep * dy, u0[2] + keep * dz
        n = math.sqrt(ux * ux + uy * uy + uz * uz)
        g = self.g / n
        lx, ly, lz = a[0] - g * ux, a[1] - g * uy, a[2] - g * uz
        b.h[0] = r00 * lx + r01 * ly + r02 * lz
        b.h[1] = r10 * lx + r11 * ly + r12 * lz
        b.up = w_up
        b.lev = b.n

    # -- decisions, block by block ----------------------------------------------------
    def _decide(self) -> None:
        """Decide every closed block whose window and wheel evidence are complete."""
        c, h = self.cfg, self._half
        while len(self._closed) > h:
            j = self._closed[0]
            last = self._closed[h]
            if last.t0 + c.block_s + c.wheel_margin_s > self._cover:
                return  # the wheels have not said yet whether they turned meanwhile
            window = [*self._ctx, *list(self._closed)[: h + 1]]
            self._closed.popleft()
            self._rest_step(j, window)
            self._yaw_step(j)
            self._ctx.append(j)
            self._prune(j.t0)

    def _still(self, j: _Block, window: list[_Block]) -> bool:
        c = self.cfg
        w = _Window(window)
        sg, sa = w.sg, w.sa
        if math.isfinite(sg):
            self._floor_g.add(sg)
            self._floor_a.add(sa)
        if j.n == 0 or not math.isfinite(sg):
            return False
        lo_g, hi_g = c.gyro_floor_rad_s
        lo_a, hi_a = c.acc_floor_m_s2
        g_thr = min(max(c.k_noise * self._floor_g.value(), lo_g), hi_g)
        a_thr = min(max(c.k_noise * self._floor_a.value(), lo_a), hi_a)
        if not (sg < g_thr and sa < a_thr):
            return False
        if self._shifted(w):
            return False
        if self.rest is not None and not self._no_turn(w):
            return False
        lo = window[0].t0 - c.wheel_margin_s
        hi = window[-1].t0 + c.block_s + c.wheel_margin_s
        return not any(t > lo and t - dt < hi for t, dt in self._moved)

    def _shifted(self, w: _Window) -> bool:
        """A steady push is as quiet as a rest (a constant acceleration has no spread):
        the window's mean must not have moved away from the rest's so far."""
        if len(self._seg) < 2 * self._half:
            return False
        c = self.cfg
        n_s, sum_a, sum_g = self._seg_sum
        for mean, total, spread, floor in (
            (w.a, sum_a, w.sa, c.acc_shift_m_s2),
            (w.g, sum_g, w.sg, c.gyro_shift_rad_s),
        ):
            d2 = sum((mean[k] - total[k] / n_s) ** 2 for k in range(3))
            if d2 > max(floor, 4.0 * spread / math.sqrt(w.n)) ** 2:
                return True
        return False

    def _seg_clear(self) -> None:
        self._seg = []
        self._seg_sum = [0, [0.0] * 3, [0.0] * 3]

    def _seg_add(self, j: _Block) -> None:
        self._seg.append(j)
        n, a, g = self._seg_sum
        self._seg_sum[0] = n + j.n
        for k in range(3):
            a[k] += j.a[k]
            g[k] += j.g[k]

    def _no_turn(self, w: _Window) -> bool:
        """Once the bias is known: a steady turn is as quiet as a rest (its rate and its
        centripetal acceleration are constant), but its mean rate is not the bias."""
        bg = self._bg
        rate = math.sqrt(sum((w.g[k] - bg[k]) ** 2 for k in range(3)))
        return rate < max(self.cfg.rest_rate_rad_s, 4.0 * math.sqrt(3.0 * self._s_g2 / w.n))

    def _rest_step(self, j: _Block, window: list[_Block]) -> None:
        """The first rest is taken once it has lasted ``max_rest_s`` (by default as soon as
        it is one: the chair is fused while it still rests), or when it ends."""
        if not self._still(j, window):
            if self.rest is None and self._span() >= self.cfg.min_rest_s:
                self._calibrate_rest(self._seg, j)
            self._seg_clear()
            return
        self._seg_add(j)
        span = self._span()
        if self.rest is None:
            self.note = (
                f"waiting for a rest: keep the chair still ({span:.1f} s of "
                f"{self.cfg.min_rest_s:g} s){self._refused}"
            )
            if span >= max(self.cfg.max_rest_s, self.cfg.min_rest_s):
                self._calibrate_rest(self._seg, None)
        elif span >= self.cfg.rerest_s:
            n, total, _ = self._seg_sum
            a = [total[k] / n for k in range(3)]
            norm = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
            if abs(norm - self.g) < self.cfg.gravity_tolerance * self.g:
                self._u = self._u0 = (a[0] / norm, a[1] / norm, a[2] / norm)
                self._t_u0, self._turned = self.t_last, 0.0

    def _span(self) -> float:
        seg = self._seg
        return seg[-1].t0 + self.cfg.block_s - seg[0].t0 if seg else 0.0

    def _calibrate_rest(self, seg: list[_Block], moving: _Block | None) -> None:
        """Biases and up from the rest ``seg``; the blocks after it (``moving``, the first
        one after, being decided, and those still open) are levelled from their samples."""
        n = sum(b.n for b in seg)
        a = np.array([sum(b.a[k] for b in seg) for k in range(3)]) / n
        g_mean = np.array([sum(b.g[k] for b in seg) for k in range(3)]) / n
        aa = np.array([sum(b.aa[k] for b in seg) for k in range(3)]) / n
        gg = np.array([sum(b.gg[k] for b in seg) for k in range(3)]) / n
        norm = float(np.linalg.norm(a))
        if abs(norm - self.g) > self.cfg.gravity_tolerance * self.g:
            self._refused = (
                f"; a rest was refused: specific force at rest is {norm:.2f} m/s^2, not near "
                f"g={self.g:g}: wrong accelerometer scale or units"
            )
            self.note = "waiting for a rest" + self._refused
            self._seg_clear()
            return
        up = a / norm
        t0, t1 = seg[0].t0, seg[-1].t0 + self.cfg.block_s
        self.rest = (t0, t1, n)
        self._bg = tuple(g_mean.tolist())
        self._ba = tuple((up * (norm - self.g)).tolist())
        q_tilt = quat_from_two_vectors(up, [0.0, 0.0, 1.0])
        self._tilt = q_tilt
        if self.known_q is None:  # levelled samples are for learning the yaw
            self._R = cast(
                tuple[Vec3, Vec3, Vec3],
                tuple(tuple(float(x) for x in row) for row in quat_to_matrix(q_tilt)),
            )
        self._u = self._u0 = tuple(up.tolist())
        self._t_u0 = t1
        self._s_g2 = max(float(np.sum(gg - g_mean * g_mean)), 0.0) / 3.0
        self._dt = (t1 - t0) / max(n - 1, 1)
        self._quality = _RestQuality(
            rest_start_t=t0,
            rest_end_t=t1,
            rest_samples=n,
            gravity_measured_m_s2=norm,
            gravity_residual_m_s2=float(math.sqrt(max(float(np.sum(aa - a * a)), 0.0))),
            gyro_noise_rad_s=float(math.sqrt(max(float(np.sum(gg - g_mean * g_mean)), 0.0))),
            tilt_deg=math.degrees(math.acos(max(-1.0, min(1.0, float(up[2]))))),
        )
        self.t_rest = self.t_last
        if self.known_q is not None:
            self.t_known = self.t_last
        if self._R is not None:
            # The rest itself, for the yaw's filters: no acceleration, no turning (in its
            # own levelling, exactly), so that the first push is seen as a change from rest.
            for _ in seg[-round(self.cfg.yaw.turn_guard_s / self.cfg.block_s) :]:
                self.yaw.add((0.0, 0.0), 0.0, 0.0, 0.0)
            for b in [*([moving] if moving is not None else []), *self._closed]:
                self._level(b)  # the closed blocks after the rest (the open one, later)
        self._changed()

    def _yaw_step(self, j: _Block) -> None:
        if self.rest is None or self.known_q is not None:
            return
        if j.lev == 0:
            if j.t0 < self.rest[1]:
                return
            if j.n == 0 or not self._seg or self._seg[-1] is not j:
                self.yaw.add((0.0, 0.0), math.inf, 0.0)  # a gap: it breaks the stretch
                return
            # Still, but before the rest calibration came (not levelled): at rest.
            h, up = (0.0, 0.0), 0.0
        else:
            h, up = (j.h[0], j.h[1]), j.up
        if self.wheels:
            alpha, v = self._wheel_motion(j.t0 + 0.5 * self.cfg.block_s)
            self.yaw.add(h, up, alpha, v)
        else:
            self.yaw.add(h, up)
        was = math.isfinite(self.t_known)
        if self.yaw.known and not was:
            self.t_known = self.t_last
        if (self.yaw.known and not was) or (
            self.yaw.known
            and abs(wrap_angle(self.yaw.beta - self._applied_beta)) > math.radians(0.01)
        ):
            self._changed()
        elif not self.yaw.known and abs(self.yaw.beta - self._applied_beta) > math.radians(0.5):
            self._changed()  # the provisional axis, for whoever looks before it is known
        self._yaw_note()

    def _yaw_note(self) -> None:
        y = self.yaw
        if not math.isfinite(y.sigma):
            self.note = "levelled; mounting yaw: waiting for a straight speed change"
            return
        s = f"mounting yaw +-{math.degrees(y.sigma):.2f} deg (n_eff {y.n_eff:.1f})"
        self.note = s if y.known else s + ": drive straight, speed up and brake"

    def _wheel_motion(self, tc: float) -> tuple[float, float]:
        """The chair's forward acceleration and speed at ``tc`` from the odometer: a
        second and a first difference over the block period (m/s^2, m/s)."""
        h = self.cfg.block_s
        s0, s1, s2 = (self._odometer(tc + d) for d in (-h, 0.0, h))
        return (s2 - 2.0 * s1 + s0) / (h * h), (s2 - s0) / (2.0 * h)

    def _odometer(self, t: float) -> float:
        ts, ss = self._wheel_t, self._wheel_s
        if not ts:
            return 0.0
        i = bisect.bisect_right(ts, t)
        if i == 0:
            return ss[0]
        if i == len(ts):
            return ss[-1]
        ta, tb = ts[i - 1], ts[i]
        return ss[i - 1] + (ss[i] - ss[i - 1]) * (t - ta) / (tb - ta)

    def _prune(self, t: float) -> None:
        keep = t - 2.0
        ts = self._wheel_t
        if len(ts) > 200 and ts[100] < keep:  # now and then, in one go
            i = bisect.bisect_left(ts, keep) - 1
            if i > 0:
                del ts[:i], self._wheel_s[:i]
        m = self._moved
        while m and m[0][0] < keep:
            m.popleft()

    def adopt(self) -> None:
        """Put the latest yaw estimate in use now, known or not (the end of a recording)."""
        self.yaw.solve()
        if self.rest is not None and self.known_q is None and self.yaw.beta != self._applied_beta:
            self._changed()

    def _changed(self) -> None:
        self._applied_beta = self.yaw.beta
        self._cal = None
        self.version += 1

    # -- output ---------------------------------------------------------------------
    @property
    def still_s(self) -> float:
        """How long the chair has been still, as far as decided (s; 0 when moving)."""
        seg = self._seg
        return seg[-1].t0 + self.cfg.block_s - seg[0].t0 if seg else 0.0

    def moved_since(self, t: float) -> bool | None:
        """Whether a wheel has turned after ``t`` (s), as far as the wheels have said
        (None without wheels: the IMU's undecided samples cannot tell yet)."""
        if not self.wheels:
            return None
        return any(tr > t for tr, _ in self._moved)

    @property
    def levelled(self) -> bool:
        """The rest is in: biases and up are known (the heading can be fused)."""
        return self.rest is not None

    @property
    def forward_known(self) -> bool:
        """The forward axis is known (a given mounting, or the yaw learnt well enough)."""
        return self.rest is not None and (self.known_q is not None or math.isfinite(self.t_known))

    @property
    def mount_yaw_rad(self) -> float:
        """The yaw of the mounting in use about base z (rad): ``q = q_z(this) q_tilt``."""
        return -self._applied_beta

    def calibration(self) -> ImuCalibration | None:
        """The calibration in use now (None before the rest)."""
        if self.rest is None:
            return None
        if self._cal is None:
            self._cal = self._build()
        return self._cal

    def _build(self) -> ImuCalibration:
        y = self.yaw
        if self.known_q is not None:
            q, source = np.array(self.known_q), "given"
            extra: _YawQuality = {}
        else:
            assert self._tilt is not None
            q = quat_normalize(
                quat_mul(quat_from_axis_angle([0, 0, 1], -self._applied_beta), self._tilt)
            )
            source = "driving" if self.forward_known else "none"
            extra = _YawQuality(
                drive_acc_m_s2=y.rms_m_s2,
                yaw_consistency=y.consistency,
                yaw_spread_deg=math.degrees(y.sigma) if math.isfinite(y.sigma) else 180.0,
                yaw_n_eff=y.n_eff,
                yaw_evidence_s=y.evidence_s,
                yaw_gain=y.gain,
                yaw_known_t=self.t_known if math.isfinite(self.t_known) else 0.0,
            )
        rpy = euler_from_matrix(quat_to_matrix(q))
        return ImuCalibration(
            t=self.t_last,
            imu=self.imu_id,
            q_imu_to_base=cast(tuple[float, float, float, float], tuple(float(v) for v in q)),
            gyro_bias_rad_s=self._bg,
            acc_bias_m_s2=self._ba,
            gravity_m_s2=self.g,
            mount_rpy_deg=cast(Vec3, tuple(math.degrees(a) for a in rpy)),
            quality=CalibrationQuality(yaw_source=source, **self._quality, **extra),
        )

    def status(self) -> str:
        """One line for health: what the calibration waits for, or how good it is."""
        return self.note if self.known_q is None or self.rest is None else "given mounting"


def calibrate_imu(
    t: np.ndarray,
    acc: np.ndarray,
    gyro: np.ndarray,
    *,
    gravity_m_s2: float = 9.81,
    wheel_t: np.ndarray | None = None,
    wheel_s: np.ndarray | None = None,
    known_q_imu_to_base: tuple[float, float, float, float] | None = None,
    imu_id: str = "0",
    cfg: SelfCalibrationConfig | None = None,
    require_yaw: bool = False,
) -> ImuCalibration:
    """The self-calibration run over whole recordings (s, m/s^2, rad/s; sensor axes),
    with the wheels' cumulative forward travel ``wheel_s`` (m) at ``wheel_t`` (s, on
    the IMU's clock) if there are wheels. The calibration at the end of the data.

    CalibrationError when no rest is found or, with ``require_yaw``, when the mounting
    yaw is not known by the end (the reason says what was missing).
    """
    wheels = wheel_t is not None and wheel_s is not None
    cal = ImuSelfCalibration(gravity_m_s2, imu_id, cfg, wheels=wheels, known_q=known_q_imu_to_base)
    events: list[tuple[float, int, int]] = [(float(x), 1, i) for i, x in enumerate(t)]
    if wheels:
        assert wheel_t is not None
        events += [(float(x), 0, i) for i, x in enumerate(wheel_t)]
        events.sort()
    prev_s = None
    for tt, kind, i in events:
        if kind == 1:
            cal.on_imu(tt, tuple(acc[i].tolist()), tuple(gyro[i].tolist()))
        else:
            assert wheel_s is not None
            s = float(wheel_s[i])
            cal.on_travel(tt, s, prev_s is not None and s != prev_s, 0.0)
            prev_s = s
    cal.adopt()
    out = cal.calibration()
    if out is None:
        raise CalibrationError(
            f"no rest of at least {cal.cfg.min_rest_s:g} s found ({cal.note}): "
            "keep the chair still for a few seconds"
        )
    if require_yaw and not cal.forward_known:
        raise CalibrationError(f"the mounting yaw is not known yet: {cal.note}")
    return out
