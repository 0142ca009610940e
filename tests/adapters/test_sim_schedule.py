"""The simulated chair started alone moves at once, and its IMU and encoder processes,
started apart, still play one route on one clock (``chairodom.services.sources.play``)."""

from __future__ import annotations

import pytest

from chairodom.adapters.sim import simulate_run
from chairodom.services.sources import SourceOptions, SourceSpec, play


class FakeClock:
    """Wall-clock time that moves only when ``play`` waits: no real sleeping."""

    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now

    def wait(self, timeout: float) -> bool:
        self.now += timeout
        return False


def first_emissions(rows: list, schedule: dict, started: float, n: int = 3) -> list:
    clock = FakeClock(started)
    out = []
    for i, row, at in play(rows, stopped=clock.wait, clock=clock, **schedule):
        out.append((i, row[0], at))
        if len(out) == n:
            break
    return out


def test_the_sim_starts_at_once_and_both_sensors_agree_on_the_route_time() -> None:
    src = SourceOptions(SourceSpec("sim"))
    imu = simulate_run("seed-rectangle", 1, imu_rate_hz=100.0)
    wheels = simulate_run("seed-rectangle", 1, wheel_rate_hz=50.0)
    offset = imu.meta["simulation"]["truth"]["clock_offset_s"]
    s_imu = src.sim_schedule(imu.duration_s, offset)
    s_wheels = src.sim_schedule(wheels.duration_s, offset)
    assert s_imu["lap_s"] == s_wheels["lap_s"]  # whatever the rates
    lap_s = s_imu["lap_s"]
    base = 1_800_000_000.0 // lap_s * lap_s
    t_imu = base + 0.3 * lap_s  # the IMU container starts 30 % into a lap ...
    t_wheels = t_imu + 2.7  # ... the encoder's 2.7 s later
    got_imu = first_emissions(imu.imu.tolist(), s_imu, t_imu)
    got_wheels = first_emissions(wheels.wheels.tolist(), s_wheels, t_wheels)
    for got, started, period in ((got_imu, t_imu, 0.01), (got_wheels, t_wheels, 0.02)):
        assert got[0][0] > 0  # joined the lap under way, not its start ...
        assert got[0][2] - started <= period + 1e-6  # ... at once: the next sample
        for _, t_row, at in got:  # emitted at the route time its row says, one clock
            assert at - base == pytest.approx(t_row - offset, abs=1e-6)


def test_the_sim_imu_started_alone_is_calibrated_from_the_start() -> None:
    """Joining a lap under way, most often moving, it cannot wait for a rest; under ``up``
    (a shared start at the route's first rest) it still calibrates itself as before."""
    from chairodom.services.bus import BusOptions
    from chairodom.services.imu.service import ImuServiceOptions, _rows

    alone = ImuServiceOptions(bus=BusOptions(), source=SourceOptions(SourceSpec("sim")))
    *_, cal = _rows(alone, None)
    assert cal is not None and cal.quality is not None and cal.quality.yaw_source == "driving"
    under_up = ImuServiceOptions(
        bus=BusOptions(), source=SourceOptions(SourceSpec("sim"), start_at=1.8e9, sim_laps=1)
    )
    *_, cal = _rows(under_up, None)
    assert cal is None


def test_through_the_fifo_the_samples_come_in_bursts_each_once_with_its_own_instant() -> None:
    """``--fifo``: what the I2C driver reading a quarter of an MPU-9250's FIFO gives at
    1 kHz, 10 or 11 samples every 10.5 ms, in order and each once, although the simulated
    link below swapped and repeated rows."""
    from chairodom.adapters.hw.imu_i2c import fifo_poll_s
    from chairodom.adapters.hw.mpu9250 import FIFO_FRAMES

    poll = fifo_poll_s(1000.0, FIFO_FRAMES)
    rows = [[k * 0.001, float(k)] for k in range(1000)]
    rows[100], rows[101] = rows[101], rows[100]  # swapped by the link
    rows.insert(500, rows[500])  # and repeated
    clock = FakeClock(2000.0)
    got = [(i, row[0], at, clock.now) for i, row, at in
           play(rows, speed=1.0, start_at=2000.0, stopped=clock.wait, clock=clock,
                poll_s=poll)]  # fmt: skip
    assert poll == pytest.approx(0.0105)
    stamps = [at for _, _, at, _ in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps) == 1000
    for _, t_row, at, _ in got:  # each stamped at its own instant, as the driver does
        assert at == pytest.approx(2000.0 + t_row, abs=1e-9)
    reads = sorted({now for *_, now in got})
    assert len(reads) == pytest.approx(1000 * 0.001 / poll, abs=1)
    assert all(now >= at for _, _, at, now in got)  # read after it was taken
    assert max(now - at for _, _, at, now in got) <= poll + 1e-9
