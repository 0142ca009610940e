"""``chairodom imu``: the IMU process.

Source -> ``sensors/imu/{imu}`` (raw, sensor frame); calibration ->
``imu/{imu}`` (base frame, biases removed); the calibration in use is served
on ``calibration/imu/{imu}``. It comes from ``--calibration FILE``; for a
replayed run, from the run itself, exactly as the offline replay does; else
from the stream: samples are published raw only until a rest and a
drive-off have been seen.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from chairodom.bus import BusOptions, Health, StopFlag, open_session, publisher
from chairodom.calibration_store import load_calibration
from chairodom.common.calibration import OnlineCalibrator
from chairodom.common.errors import ConfigError
from chairodom.common.messages import ImuCalibration, RawImu, encode
from chairodom.services.imu.stage import ImuStage
from chairodom.services.shell import History, StartGate, pump_bus, pump_rows
from chairodom.sources import SourceOptions

if TYPE_CHECKING:
    from chairodom.hw.mpu9250 import Mpu9250Source

__all__ = ["ImuServiceOptions", "run"]

log = logging.getLogger("chairodom.imu")


@dataclass(frozen=True)
class ImuServiceOptions:
    bus: BusOptions
    source: SourceOptions
    imu: str = "0"
    calibration: Path | None = None


def _rows(
    o: ImuServiceOptions, cal: ImuCalibration | None
) -> tuple[list, ImuCalibration | None, dict]:
    """The source's rows, the run's own calibration for a replay, and the play schedule."""
    src = o.source
    if src.kind == "replay":
        from chairodom.dataset import load_run
        from chairodom.replay import calibrate_run, geometry_of, wheel_odometry
        from chairodom.services.encoder.stage import EncoderStage

        run = load_run(src.spec.path)  # type: ignore[arg-type]
        tables = run.imus()
        if o.imu not in tables:
            raise ConfigError(f"{run.path}: no IMU {o.imu!r} (it has {', '.join(tables)})")
        if cal is None:
            wheels = wheel_odometry(run, EncoderStage(geometry_of(run)))
            cal = calibrate_run(run, wheels, o.imu)
        # One schedule for every IMU of the run (and the encoder): they start together.
        schedule = src.replay_schedule((run.imu.data[0, 0], run.wheels.data[0, 0]))
        return tables[o.imu].data.tolist(), cal, schedule
    from chairodom.sim import simulate_run

    rate = src.sim_rate_hz or 100.0
    sim = simulate_run(src.sim_route, src.sim_seed, imu_rate_hz=rate)
    offset = sim.meta["simulation"]["truth"]["clock_offset_s"]
    return sim.imu.tolist(), cal, src.sim_schedule(sim.duration_s, offset, rate)


class _Imu:
    """Calibration state and the two outputs of one IMU."""

    def __init__(self, o: ImuServiceOptions, cal: ImuCalibration | None, session, health) -> None:  # type: ignore[no-untyped-def]
        keys = o.bus.keys
        self.o, self.health = o, health
        self.stage = ImuStage(cal) if cal is not None else None
        self.online = OnlineCalibrator(imu_id=o.imu) if cal is None else None
        self.pub_raw = publisher(session, keys.raw_imu(o.imu), lossless=o.source.lossless)
        self.pub_imu = publisher(session, keys.imu(o.imu), lossless=o.source.lossless)
        self.pub_cal = publisher(session, keys.calibration(o.imu), lossless=True)
        self.history: History | None = None  # what it published lately, for a restart
        self.cal_key = keys.calibration(o.imu)
        if cal is not None:
            self.pub_cal.put(encode(cal))  # whoever listens learns it at once

    def serve(self, query) -> None:  # type: ignore[no-untyped-def]
        if self.stage is None:
            query.reply_err(b"not calibrated yet")
        else:
            query.reply(self.cal_key, encode(self.stage.applier.cal))

    def handle(self, raw: RawImu) -> None:
        if self.stage is None:
            found = self.online.add(raw)  # type: ignore[union-attr]
            if found is None:
                return
            self.stage = ImuStage(found)
            self.pub_cal.put(encode(found))
            log.info("calibrated, mount rpy %s deg", [round(a, 2) for a in found.mount_rpy_deg])
        out = self.stage.process(raw)
        if out is not None:
            payload = encode(out)
            self.pub_imu.put(payload)
            if self.history is not None:
                self.history.add(out.t, payload)

    def emit(self, raw: RawImu) -> None:
        self.pub_raw.put(encode(raw))
        self.handle(raw)

    def make(self, i: int, row: Sequence[float], emitted: float) -> RawImu:
        t = row[0] if self.o.source.kind == "replay" else emitted  # a driver stamps on receipt
        return RawImu(
            t=t, imu=self.o.imu, seq=i, acc_m_s2=tuple(row[1:4]), gyro_rad_s=tuple(row[4:7])
        )

    def report(
        self,
        rejected_decode: int,
        status: str = "ok",
        force: bool = False,
        device: dict[str, int] | None = None,
    ) -> None:
        extra = {"rejected_decode": rejected_decode} | {
            f"device_{k}": v for k, v in (device or {}).items()
        }
        if self.stage is None:
            err = self.online.last_error  # type: ignore[union-attr]
            self.health.report(extra, status="calibrating", last_error=err, force=force)
            return
        counts = self.stage.counts.as_dict() | extra
        self.health.report(
            counts, status=status, last_error=self.stage.counts.last_error, force=force
        )


def _pump_device(src: Mpu9250Source, imu: _Imu, stop: StopFlag) -> None:
    """The MPU-9250 on I2C: its samples come stamped by the driver; faults show in health."""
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
    live = o.source.kind in ("bus", "mpu9250")
    rows, cal, schedule = _rows(o, cal) if not live else ([], cal, {})
    device = None
    if o.source.kind == "mpu9250":  # the device first: a missing one is a clear error at once
        from chairodom.hw.mpu9250 import open_mpu9250

        device = open_mpu9250(o.source.device, imu=o.imu, stopped=stop.wait)
    with open_session(o.bus) as session:
        gate = StartGate(session, keys) if o.source.wait_start else None
        health = Health(session, keys, "imu" if o.imu == "0" else f"imu{o.imu}")
        imu = _Imu(o, cal, session, health)
        queryable = session.declare_queryable(keys.calibration(o.imu), imu.serve)
        imu.history = History(session, keys.history(f"imu/{o.imu}"))
        try:
            if device is not None:
                _pump_device(device, imu, stop)
            elif o.source.kind == "bus":
                inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
                sub = session.declare_subscriber(
                    keys.raw_imu(o.imu), lambda s: inbox.put(s.payload.to_bytes())
                )
                pump_bus(inbox, RawImu, imu.handle, imu.report, stop)
                sub.undeclare()
            else:
                if gate is not None:
                    schedule["start_at"] = gate.wait(stop)
                if not stop:
                    pump_rows(rows, imu.make, imu.emit, imu.report, stop, **schedule)
                    imu.report(0, "done", force=True)
        finally:
            imu.history.close()
            queryable.undeclare()
    return 0
