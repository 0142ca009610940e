"""Differential-drive wheel odometry.

Each wheel's travel over an interval is ``d_i = sign_i * delta_ticks_i /
ticks_per_rev * 2 pi r`` (counters wrap at ``2**bits``: the difference is
taken modulo that and mapped to the signed half-range), or, for chairs that
report wheel speed, ``d_i = omega_i(k-1) * r * dt`` (the previous reading
holds until the next; speeds are taken as +forward already, the signs apply
to counter differences only, as the dataset format defines them). The chair's motion is then

    d = (d_r + d_l) / 2            dyaw = (d_r - d_l) / B

and the pose advances on the exact circular arc (REP-103 signs):

    x += d / dyaw * (sin(yaw + dyaw) - sin(yaw))
    y -= d / dyaw * (cos(yaw + dyaw) - cos(yaw))

falling back to the midpoint straight line when ``|dyaw|`` is tiny, where the
arc formula loses precision.

A counter's speeds are its travel over its interval, taken as at least half the usual
interval: readings a host stamps on arrival can come in bursts microseconds apart (a
scheduler or USB hiccup), where one count over one interval reads as tens of m/s.
Regular readings use their own interval, as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ConfigError
from .messages import RawWheels, WheelOdometry

__all__ = ["ARC_EPS_RAD", "DiffDriveGeometry", "WheelOdometer", "integrate_arc", "tick_delta"]

ARC_EPS_RAD = 1e-9
SPEED_WINDOW_S = 0.005  # the fusion judges a counter step's speed over at least this


def tick_delta(prev: int, cur: int, bits: int | None) -> int:
    """Signed counter difference, unwrapping one wrap-around of a ``bits``-wide counter."""
    d = cur - prev
    if bits is None:
        return d
    span = 1 << bits
    return (d + (span >> 1)) % span - (span >> 1)


def integrate_arc(
    x: float, y: float, yaw: float, d: float, dyaw: float
) -> tuple[float, float, float]:
    """Advance a pose by travel ``d`` (m) and heading change ``dyaw`` (rad) on a circle."""
    if abs(dyaw) > ARC_EPS_RAD:
        k = d / dyaw
        y1 = yaw + dyaw
        return x + k * (math.sin(y1) - math.sin(yaw)), y - k * (math.cos(y1) - math.cos(yaw)), y1
    mid = yaw + 0.5 * dyaw
    return x + d * math.cos(mid), y + d * math.sin(mid), yaw + dyaw


@dataclass(frozen=True)
class DiffDriveGeometry:
    """Wheel geometry and encoder setup (nominal or calibrated)."""

    wheel_radius_m: float
    track_width_m: float
    ticks_per_rev: float | None = None  # None: the chair reports wheel speed
    encoder_bits: int | None = None  # None: counters never wrap
    left_sign: int = 1
    right_sign: int = 1
    wheel_radius_left_m: float | None = None  # per-wheel radii, if calibrated
    wheel_radius_right_m: float | None = None

    def __post_init__(self) -> None:
        if not (self.wheel_radius_m > 0 and self.track_width_m > 0):
            raise ConfigError("wheel radius and track width must be > 0")
        if self.ticks_per_rev is not None and not self.ticks_per_rev > 0:
            raise ConfigError("ticks_per_rev must be > 0")
        if self.left_sign not in (1, -1) or self.right_sign not in (1, -1):
            raise ConfigError("wheel signs must be +1 or -1")

    @property
    def radii(self) -> tuple[float, float]:
        return (
            self.wheel_radius_left_m or self.wheel_radius_m,
            self.wheel_radius_right_m or self.wheel_radius_m,
        )


class WheelOdometer:
    """Turns raw wheel readings into :class:`WheelOdometry`, one per reading after the first."""

    def __init__(self, geometry: DiffDriveGeometry) -> None:
        self.geometry = geometry
        r_l, r_r = geometry.radii
        tpr = geometry.ticks_per_rev or 1.0
        self._m_per_tick = (r_l * 2 * math.pi / tpr, r_r * 2 * math.pi / tpr)
        self._radii = (r_l, r_r)
        self._prev: RawWheels | None = None
        self.x = self.y = self.yaw = 0.0
        self.distance_m = self.travel_m = 0.0
        self._dt_typical: float | None = None  # s, the readings' usual interval

    def reset(self) -> None:
        self._prev = None
        self.x = self.y = self.yaw = self.distance_m = self.travel_m = 0.0
        self._dt_typical = None

    def _counter_speeds(self, dt: float, dl: float, dr: float) -> tuple[float, float]:
        """Each wheel's speed over its interval, taken as at least half the usual one."""
        typ = self._dt_typical
        # Each interval moves it by 1 % at most by a factor 2: bursts and gaps hardly.
        typ = dt if typ is None else typ + 0.01 * (min(max(dt, 0.5 * typ), 2 * typ) - typ)
        self._dt_typical = typ
        span = max(dt, 0.5 * typ)
        return dl / span, dr / span

    def wheel_travel(self, prev: RawWheels, cur: RawWheels) -> tuple[float, float]:
        """Travel of the left and right wheel (m, +forward) between two readings."""
        g = self.geometry
        if cur.left_ticks is not None and cur.right_ticks is not None:
            if prev.left_ticks is None or prev.right_ticks is None:
                raise ValueError("wheel reading switched from speeds to ticks")
            dl = tick_delta(prev.left_ticks, cur.left_ticks, g.encoder_bits) * g.left_sign
            dr = tick_delta(prev.right_ticks, cur.right_ticks, g.encoder_bits) * g.right_sign
            return dl * self._m_per_tick[0], dr * self._m_per_tick[1]
        if prev.left_rad_s is None or prev.right_rad_s is None:
            raise ValueError("wheel reading has neither ticks nor speeds")
        dt = cur.t - prev.t
        return prev.left_rad_s * self._radii[0] * dt, prev.right_rad_s * self._radii[1] * dt

    def update(self, reading: RawWheels) -> WheelOdometry | None:
        """Integrate one reading; None for the first (it only sets the reference)."""
        prev = self._prev
        if prev is not None and not reading.t > prev.t:
            raise ValueError(f"wheel reading at t={reading.t} is not after t={prev.t}")
        if prev is None:
            self._prev = reading
            return None
        dl, dr = self.wheel_travel(prev, reading)
        self._prev = reading
        dt = reading.t - prev.t
        d = 0.5 * (dl + dr)
        dyaw = (dr - dl) / self.geometry.track_width_m
        self.x, self.y, self.yaw = integrate_arc(self.x, self.y, self.yaw, d, dyaw)
        self.distance_m += abs(d)
        self.travel_m += d
        if reading.left_rad_s is not None and reading.right_rad_s is not None:
            t_v = reading.t
            vl = reading.left_rad_s * self._radii[0]
            vr = reading.right_rad_s * self._radii[1]
        else:
            t_v = reading.t - 0.5 * dt
            vl, vr = self._counter_speeds(dt, dl, dr)
        return WheelOdometry(
            t=reading.t,
            seq=reading.seq,
            dt=dt,
            x=self.x,
            y=self.y,
            yaw=self.yaw,
            distance_m=self.distance_m,
            travel_m=self.travel_m,
            moved=dl != 0.0 or dr != 0.0,
            t_v=t_v,
            vx=0.5 * (vl + vr),
            wz=(vr - vl) / self.geometry.track_width_m,
            left_m_s=vl,
            right_m_s=vr,
            left_m=dl,
            right_m=dr,
            track_width_m=self.geometry.track_width_m,
        )
