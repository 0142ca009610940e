"""``chairodom imu``: the IMU process.

Source -> ``sensors/imu/{imu}`` (raw, sensor frame); calibration ->
``imu/{imu}`` (base frame, biases removed); the calibration in use is served
on ``calibration/imu/{imu}`` and announced there when it changes. It comes
from ``--calibration FILE``; for a replayed run, from the run itself, exactly
as the offline replay does; for the simulated chair started alone (joining its
lap under way, see chairodom.services.sources), from a lap of its own route; else from the
stream: the IMU calibrates itself
(:class:`~chairodom.common.self_calibration.ImuSelfCalibration`), reading the
wheel odometry on ``odom/wheels`` where an encoder service publishes it
(rest needs still wheels, the mounting yaw their acceleration; with no wheel
reading in the first ``wheels_wait_s`` it goes on with the IMU alone).
Calibrated samples flow from the first rest on; health says what the
calibration waits for. ``--save-calibration FILE`` stores what it learnt,
for the next start's ``--calibration``.
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import zenoh

from chairodom.adapters.calibration_store import load_calibration, save_calibration
from chairodom.adapters.dataset import raw_imu
from chairodom.common.errors import ConfigError, DecodeError
from chairodom.common.messages import (
    ImuCalibration,
    ImuSample,
    RawImu,
    RawWheels,
    WheelOdometry,
    decode,
    encode,
    imu_service_name,
)
from chairodom.common.self_calibration import ImuSelfCalibration
from chairodom.services.bus import BusOptions, Health, StopFlag, open_session, publisher
from chairodom.services.imu.stage import ImuStage, process_table
from chairodom.services.shell import SensorOutputs, StartGate, health_counts, pump_source
from chairodom.services.sources import SourceOptions

if TYPE_CHECKING:
    from chairodom.adapters.hw.imu_i2c import ImuSource
    from chairodom.adapters.sim import SimRun

__all__ = ["ImuServiceOptions", "run"]

log = logging.getLogger("chairodom.imu")


@dataclass(frozen=True)
class ImuServiceOptions:
    bus: BusOptions
    source: SourceOptions
    imu: str = "0"
    calibration: Path | None = None
    save_calibration: Path | None = None  # where to store what the IMU learns of itself
    wheels_wait_s: float = 10.0  # no wheel reading this long after the first sample: IMU alone
    announce_s: float = 10.0  # a refined calibration is announced at most this often


@dataclass
class _Replayed:
    """A replayed run's calibrated samples, computed as the offline replay does (one per
    row; None before the first rest) and the calibration in use at each."""

    samples: list[list[ImuSample]]
    calibrations: list[ImuCalibration | None]


def _rows(
    o: ImuServiceOptions, cal: ImuCalibration | None
) -> tuple[list, _Replayed | None, dict, ImuCalibration | None]:
    """The source's rows, a replayed run's own calibrated samples, the play schedule and
    the calibration to start with."""
    src = o.source
    if src.kind == "replay":
        from chairodom.adapters.dataset import load_run
        from chairodom.services.replay import imu_outputs

        assert src.spec.path is not None  # replay:DIR
        run = load_run(src.spec.path)
        tables = run.imus()
        if o.imu not in tables:
            raise ConfigError(f"{run.path}: no IMU {o.imu!r} (it has {', '.join(tables)})")
        samples, cals, _ = imu_outputs(run, o.imu, cal)
        # One schedule for every IMU of the run (and the encoder): they start together.
        schedule = src.replay_schedule((run.imu.data[0, 0], run.wheels.data[0, 0]))
        return tables[o.imu].data.tolist(), _Replayed(samples, cals), schedule, cal
    from chairodom.adapters.sim import simulate_run

    rate = src.sim_rate_hz or 100.0
    sim = simulate_run(src.sim_route, src.sim_seed, imu_rate_hz=rate)
    offset = sim.meta["simulation"]["truth"]["clock_offset_s"]
    poll = 0.0
    if src.sim_fifo:  # as an MPU-9250's FIFO is read
        from chairodom.adapters.hw.imu_i2c import fifo_poll_s
        from chairodom.adapters.hw.mpu9250 import FIFO_FRAMES

        poll = fifo_poll_s(rate, FIFO_FRAMES)
    schedule = src.sim_schedule(sim.duration_s, offset, poll)
    if cal is None and src.start_at is None and not src.wait_start and src.sim_laps is None:
        cal = _calibration_of_a_lap(sim)
    return sim.imu.tolist(), None, schedule, cal


SIM_CALIBRATION_S = 20.0  # a lap's first rest and drive: the mounting yaw known ("driving")


def _calibration_of_a_lap(sim: SimRun) -> ImuCalibration | None:
    """What this service learns of itself over the start of a lap of the simulated route
    (the stage it runs live, fed the lap's IMU rows and wheel readings in time order), as
    if calibrated on an earlier lap: a real chair's config/calibration.json. Started
    alone (compose), the simulated chair joins the lap under way, most often moving:
    without it the IMU would wait for the route's next rest, and the fusion with it.
    Only the first ``SIM_CALIBRATION_S``, and not through chairodom.services.replay, whose import
    alone took 2 s: the start is what this is for."""
    from chairodom.services.encoder.service import sim_geometry
    from chairodom.services.encoder.stage import EncoderStage

    encoder = EncoderStage(sim_geometry(sim))
    end = sim.imu[0, 0] + SIM_CALIBRATION_S
    odometry = []
    for i, (t, left, right) in enumerate(sim.wheels.tolist()):
        if t >= end:
            break
        w = encoder.process(RawWheels(t=t, seq=i, left_ticks=int(left), right_ticks=int(right)))
        if w is not None:
            odometry.append(w)
    learn = ImuSelfCalibration(imu_id="0")
    rows = itertools.takewhile(lambda row: row[0] < end, sim.imu.tolist())
    for _ in process_table(ImuStage(learn=learn), rows, odometry):
        pass
    learn.adopt()
    return learn.calibration()


class _Imu:
    """Calibration state and the two outputs of one IMU."""

    def __init__(
        self,
        o: ImuServiceOptions,
        cal: ImuCalibration | None,
        replayed: _Replayed | None,
        session: zenoh.Session,
        health: Health,
    ) -> None:
        keys = o.bus.keys
        self.o, self.health, self.replayed = o, health, replayed
        self.stage: ImuStage | None = None
        if replayed is None and cal is not None:
            self.stage = ImuStage(cal)
        elif replayed is None:
            self.stage = ImuStage(learn=ImuSelfCalibration(imu_id=o.imu))
        self.wheels: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self.wheel_seen = False
        self.first_t: float | None = None
        self.outputs = SensorOutputs(
            session, keys, keys.raw_imu(o.imu), keys.imu(o.imu), o.source.lossless
        )
        # Announced at the rest and again as the yaw is refined, mid-run: a blocking put
        # behind a slow laptop would stall this stream (a fusion that misses one asks the
        # queryable below every 2 s until it has a calibration).
        self.pub_cal = publisher(session, keys.calibration(o.imu), lossless=o.source.lossless)
        self.cal_key = keys.calibration(o.imu)
        self.current: ImuCalibration | None = cal
        self._announced: tuple[ImuCalibration | None, bool, float] = (None, False, -math.inf)
        self._saved: ImuCalibration | None = None
        if cal is not None:
            self.pub_cal.put(encode(cal))  # whoever listens learns it at once

    def serve(self, query: zenoh.Query) -> None:
        if self.current is None:
            query.reply_err(b"not calibrated yet")
        else:
            query.reply(self.cal_key, encode(self.current))

    def on_wheels(self, s: zenoh.Sample) -> None:
        self.wheels.put(s.payload.to_bytes())  # taken in order on the sample thread

    def _take_wheels(self, t: float) -> None:
        stage = self.stage
        while True:
            try:
                payload = self.wheels.get_nowait()
            except queue.Empty:
                break
            try:
                w = decode(payload, WheelOdometry)
            except DecodeError:
                continue  # the fusion counts bad wheel payloads; here they are only a hint
            self.wheel_seen = True
            if stage is not None and math.isfinite(w.t) and math.isfinite(w.travel_m):
                stage.on_wheels(w)
        learn = stage.learn if stage is not None else None
        if learn is not None and learn.wheels and not self.wheel_seen:
            if self.first_t is None:
                self.first_t = t
            elif t - self.first_t > self.o.wheels_wait_s:
                log.warning("no wheel odometry in %.0f s: calibrating from the IMU alone",
                            self.o.wheels_wait_s)  # fmt: skip
                learn.imu_only()

    def handle(self, raw: RawImu, i: int = -1) -> None:
        if self.replayed is not None:  # as the offline replay computed it
            ok = 0 <= i < len(self.replayed.samples)
            outs = self.replayed.samples[i] if ok else []
            cal = self.replayed.calibrations[i] if ok else None
        else:
            self._take_wheels(raw.t)
            stage = cast(ImuStage, self.stage)  # made whenever nothing is replayed
            outs = stage.process(raw)
            cal = stage.calibration
        if cal is not None:
            self._announce(cal, outs[-1].forward_known if outs else False, raw.t)
        for out in outs:  # at the first rest also those since its end, if the chair moved
            self.outputs.put(out)

    def _announce(self, cal: ImuCalibration, forward: bool, t: float) -> None:
        """On ``calibration/imu/{imu}``: the first calibration, the one that brings the
        forward axis, then a refined one now and then (and stored, if asked)."""
        self.current = cal
        last, was, at = self._announced
        if cal is last or (forward == was and last is not None and t - at < self.o.announce_s):
            return
        self._announced = (cal, forward, t)
        self.pub_cal.put(encode(cal))
        q = cal.quality
        log.info("calibration: mount rpy %s deg (%s)", [round(a, 2) for a in cal.mount_rpy_deg],
                 self.status())  # fmt: skip
        if self.o.save_calibration is not None and forward and q is not None:
            self.save()

    def save(self) -> None:
        cal = self.current
        if self.o.save_calibration is None or cal is None or cal is self._saved:
            return
        if cal.quality is not None and cal.quality.yaw_source == "none":
            return  # the mounting yaw is not known yet: nothing worth recalling
        try:
            save_calibration(self.o.save_calibration, cal, keep_backup=True)
            self._saved = cal
        except OSError as err:
            log.warning("cannot store the calibration in %s: %s", self.o.save_calibration, err)

    def status(self) -> str:
        if self.stage is not None:
            return self.stage.status()
        return "the run's own calibration" if self.current is not None else "waiting for a rest"

    def emit(self, raw: RawImu) -> None:
        self.outputs.put_raw(raw)
        self.handle(raw, raw.seq)

    def make(self, i: int, row: Sequence[float], emitted: float) -> RawImu:
        t = row[0] if self.o.source.kind == "replay" else emitted  # a driver stamps on receipt
        return raw_imu(row, i, self.o.imu, t)

    def report(
        self,
        rejected_decode: int,
        status: str = "ok",
        force: bool = False,
        device: dict[str, int] | None = None,
    ) -> None:
        stage = self.stage.counts if self.stage is not None else None
        counts = health_counts(stage, rejected_decode, device)
        err = self.stage.counts.last_error if self.stage is not None else ""
        if self.current is None and status == "ok":
            status = "calibrating"
        self.health.report(counts, status=status, last_error=err, force=force, note=self.status())


def _say(line: str) -> None:
    """``found ICM-20948 (WHO_AM_I 0xea) at 0x68 on /dev/i2c-1`` for whoever started it."""
    print(f"chairodom imu: {line}", file=sys.stderr, flush=True)


def _pump_device(src: ImuSource, imu: _Imu, stop: StopFlag) -> None:
    """The IMU on I2C: its samples come stamped by the driver; faults show in health."""
    with src:
        for raw in src:
            imu.emit(raw)
            imu.report(0, device=src.counts)
            if stop:
                break


def run(o: ImuServiceOptions) -> int:
    stop = StopFlag()
    keys = o.bus.keys
    cal = load_calibration(o.calibration) if o.calibration else None
    live = o.source.kind in ("bus", "i2c")
    rows, replayed, schedule, cal = _rows(o, cal) if not live else ([], None, {}, cal)
    device = None
    if o.source.kind == "i2c":  # the device first: a missing one is a clear error at once
        from chairodom.adapters.hw.imu_i2c import ImuConfig, open_i2c_imu

        config = cast(ImuConfig, o.source.device)  # the i2c source's (options.py)
        device = open_i2c_imu(config, imu=o.imu, stopped=stop.wait, announce=_say)
    with open_session(o.bus) as session:
        gate = StartGate(session, keys) if o.source.wait_start else None
        health = Health(session, keys, imu_service_name(o.imu))
        imu = _Imu(o, cal, replayed, session, health)
        queryable = session.declare_queryable(keys.calibration(o.imu), imu.serve)
        wheels = session.declare_subscriber(keys.odom_wheels(), imu.on_wheels)
        try:
            if device is not None:
                _pump_device(device, imu, stop)
            else:
                pump_source(
                    session,
                    keys,
                    o.source.kind,
                    keys.raw_imu(o.imu),
                    RawImu,
                    imu,
                    rows,
                    schedule,
                    gate,
                    stop,
                )
        finally:
            imu.save()
            wheels.undeclare()
            imu.outputs.close()
            queryable.undeclare()
    return 0
