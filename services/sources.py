"""Where a service's raw samples come from: a simulated chair or a recorded run.

``--source sim``: the simulator's chair driving in real time. Both the IMU
and the encoder process simulate the same seeded run and play their own
sensor on one schedule, ``start_at + lap * lap_s + (t_i - t_0)``; each sample
is stamped with the host clock when it is emitted, as a driver would. With no
``start_at`` given, laps are aligned to multiples of the lap length on the
wall clock, so processes started separately (compose) agree without talking; a
process joins the lap under way at its current route time, so a chair started
alone moves at once instead of waiting for the next lap (up to a minute). The
lap length is the same for every sensor (the route's duration plus a fixed
``SIM_LAP_PAD_S``), whatever its rate: otherwise the wall-clock lap numbers
(about 3e7 laps since 1970) would put each sensor at another place on the route.
With ``sim_fifo`` the IMU's samples come as the I2C driver reading the FIFO
gives them: in bursts, each stamped with its own instant.

``--source replay:DIR``: a recorded run at ``speed`` times real time, keeping
the run's own timestamps; ``speed = 0`` emits as fast as the bus accepts.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from chairodom.common.errors import ConfigError

if TYPE_CHECKING:  # the drivers import their device libraries: only where one is used
    from chairodom.adapters.hw.encoder_gpio import GpioConfig
    from chairodom.adapters.hw.encoder_serial import SerialConfig
    from chairodom.adapters.hw.imu_i2c import ImuConfig

__all__ = ["SourceOptions", "SourceSpec", "parse_source", "play"]

Row = Sequence[float]


HARDWARE = ("i2c", "serial", "gpio")
ALIASES = {"mpu9250": "i2c"}  # the I2C IMU source's old name, when it read MPUs only
SIM_LAP_PAD_S = 0.05  # between two laps of the simulated chair; longer than any sample period


@dataclass(frozen=True)
class SourceSpec:
    kind: str  # "sim", "replay", "bus", or a hardware driver: "i2c", "serial", "gpio"
    path: Path | None = None

    def __str__(self) -> str:
        return f"replay:{self.path}" if self.kind == "replay" else self.kind


@dataclass(frozen=True)
class SourceOptions:
    """Where a sensor service's samples come from, and on what schedule."""

    spec: SourceSpec
    speed: float = 1.0  # replay: times real time; 0 as fast as the bus accepts
    start_at: float | None = None  # shared start (wall clock)
    wait_start: bool = False  # wait for chairodom up's start signal instead
    sim_route: str = "seed-rectangle"
    sim_seed: int = 1
    sim_rate_hz: float | None = None  # None: the sensor's usual rate
    sim_laps: int | None = None  # None: forever
    # The simulated IMU delivered as the I2C driver reads a FIFO: in bursts, each sample
    # with its own stamp (at 1 kHz every 10.5 ms), not each on its own.
    sim_fifo: bool = False
    device: ImuConfig | SerialConfig | GpioConfig | None = None  # a hardware source's driver

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def lossless(self) -> bool:
        """Replaying as fast as possible: block rather than lose; live: never block."""
        return self.spec.kind == "replay" and self.speed == 0

    def replay_schedule(self, first_times: tuple[float, float]) -> dict[str, object]:
        """For a recorded run: one clock, the run's, for the IMU and the wheel process."""
        return {"speed": self.speed, "start_at": self.start_at, "laps": 1, "t0": min(first_times)}

    def sim_schedule(self, duration_s: float, clock_offset_s: float, poll_s: float = 0.0) -> dict:
        """For the simulated chair: real time, laps of the route end to end, one lap length
        for every sensor (see the module's docstring); ``poll_s``: in bursts (see :func:`play`)."""
        lap_s = duration_s + SIM_LAP_PAD_S
        return {
            "speed": 1.0,
            "start_at": self.start_at,
            "laps": self.sim_laps,
            "lap_s": lap_s,
            "t0": clock_offset_s,
            "poll_s": poll_s,
        }


def parse_source(text: str) -> SourceSpec:
    """``sim``, ``replay:DATASET_DIR``, ``bus`` (raw samples published by someone else),
    or a device: ``i2c`` (an MPU-9250/6500/6050, ICM-20948 or ICM-42688-P found by its
    WHO_AM_I; ``mpu9250`` is the same), ``serial`` or ``gpio`` (wheel encoders)."""
    text = ALIASES.get(text, text)
    if text in ("sim", "bus", *HARDWARE):
        return SourceSpec(text)
    if text.startswith("replay:") and len(text) > len("replay:"):
        return SourceSpec("replay", Path(text[len("replay:") :]))
    raise ConfigError(
        f"unknown source {text!r}: use sim, replay:DATASET_DIR, bus, i2c (or mpu9250), "
        "serial or gpio"
    )


def play(
    rows: Sequence[Row],
    *,
    speed: float,
    start_at: float | None,
    stopped: Callable[[float], bool],
    lap_s: float | None = None,
    laps: int | None = 1,
    t0: float | None = None,
    clock: Callable[[], float] = time.time,
    poll_s: float = 0.0,
) -> Iterator[tuple[int, Row, float]]:
    """Yield ``(index, row, emitted_at)`` on schedule; ``stopped(timeout)`` waits and says stop.

    ``speed`` > 0 paces by the rows' first column; 0 does not pace. ``laps=None``
    repeats forever (``lap_s`` apart), for the simulated chair. ``t0``: the row time
    that maps to ``start_at`` (default the first row's), shared by processes that play
    different files of one run. ``poll_s`` > 0 (paced): the rows come in bursts, every
    ``poll_s`` of the clock, those due by then, each with its own due time as
    ``emitted_at``: what a driver reading a sensor's FIFO gives.
    """
    if not rows:
        return
    if speed < 0 or not math.isfinite(speed):
        raise ConfigError(f"speed must be >= 0, got {speed!r}")
    t0 = rows[0][0] if t0 is None else t0
    lap_s = lap_s if lap_s is not None else (rows[-1][0] - t0) / max(speed, 1e-9)
    if start_at is None:
        now = clock()
        start_at = math.floor(now / lap_s) * lap_s if laps is None else now
    times = [r[0] for r in rows]
    lap, first = 0, True
    while laps is None or lap < laps:
        base = start_at + lap * lap_s
        if laps is None and base + lap_s < clock():
            lap += 1  # joined late: skip the laps that are over
            continue
        begin = 0
        if first and speed > 0:  # joined mid-lap: what is past is past
            begin = bisect.bisect_left(times, t0 + (clock() - base) * speed)
        first = False
        if poll_s > 0 and speed > 0:
            for when, burst in _bursts(rows, begin, base, t0, speed, poll_s):
                if when > clock() and stopped(when - clock()):
                    return
                yield from ((k, row, due) for due, k, row in burst)
        elif not (yield from _one_by_one(rows, begin, base, t0, speed, stopped, clock)):
            return
        lap += 1


def _one_by_one(
    rows: Sequence[Row],
    begin: int,
    base: float,
    t0: float,
    speed: float,
    stopped: Callable[[float], bool],
    clock: Callable[[], float],
) -> Generator[tuple[int, Row, float], None, bool]:
    """The rows from ``begin``, each at its time (``speed`` 0: at once), stamped with the
    clock as they go out; False if stopped."""
    for i in range(begin, len(rows)):
        row = rows[i]
        if speed > 0:
            delay = base + (row[0] - t0) / speed - clock()
            if delay > 0 and stopped(delay):
                return False
        elif stopped(0.0):
            return False
        yield i, row, clock()
    return True


def _bursts(
    rows: Sequence[Row], begin: int, base: float, t0: float, speed: float, poll_s: float
) -> Iterator[tuple[float, list[tuple[float, int, Row]]]]:
    """The rows from ``begin`` as a FIFO read every ``poll_s`` gives them: each read's
    time and ``(due, index, row)`` of the rows due by then, in order and each once (the
    simulated serial link's swaps and repeats are no FIFO's)."""
    burst: list[tuple[float, int, Row]] = []
    when, last = -math.inf, -math.inf
    for i in range(begin, len(rows)):
        due = base + (rows[i][0] - t0) / speed
        read = math.ceil(due / poll_s) * poll_s
        if read != when and burst:
            burst.sort()
            last = burst[-1][0]
            yield when, burst
            burst = []
        when = read
        if due > last and all(due != d for d, _, _ in burst):
            burst.append((due, i, rows[i]))
    if burst:
        burst.sort()
        yield when, burst
