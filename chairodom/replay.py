"""Offline replay: a recorded run through the same stages as the live services, in process.

The wheel readings go through the encoder stage first (it needs nothing
else), the IMU is calibrated from the run itself unless a stored calibration
is given, then IMU samples and wheel odometry are merged in timestamp order
(IMU first at equal stamps) into the fusion stage. The IMU-only dead
reckoning rides along on the calibrated samples for the comparison table.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from chairodom.common.calibration import (
    CalibrationApplier,
    calibrate_imu,
    estimate_wheel_latency,
)
from chairodom.common.fusion import FusionConfig
from chairodom.common.imu_dr import ImuDeadReckoner
from chairodom.common.kinematics import DiffDriveGeometry
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    PoseFix,
    RawImu,
    RawWheels,
    WheelOdometry,
)
from chairodom.dataset import Run, RunMeta, write_csv
from chairodom.progress import Progress
from chairodom.services.encoder.stage import EncoderStage
from chairodom.services.fusion.stage import FusionStage
from chairodom.services.imu.stage import ImuStage

__all__ = [
    "FUSED_COLUMNS",
    "ReplayResult",
    "calibrate_run",
    "geometry_of",
    "geometry_of_meta",
    "replay_run",
    "wheel_odometry",
    "write_outputs",
]

Array = NDArray[np.float64]

FUSED_COLUMNS = (
    "t", "x", "y", "yaw", "vx", "wz", "var_x", "var_y", "var_yaw",
    "gyro_bias", "stationary", "slip", "degraded", "cov_xy",
)  # fmt: skip
WHEEL_COLUMNS = ("t", "x", "y", "yaw", "vx", "wz")
IMU_COLUMNS = ("t", "x", "y", "yaw")


@dataclass
class ReplayResult:
    fused: Array  # rows of FUSED_COLUMNS
    wheel: Array  # rows of WHEEL_COLUMNS
    imu: Array  # rows of IMU_COLUMNS
    calibration: ImuCalibration
    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    wheel_model: dict[str, float] = field(default_factory=dict)  # learned against the gyro
    more_calibrations: list[ImuCalibration] = field(default_factory=list)  # IMUs after the first


def geometry_of(run: Run) -> DiffDriveGeometry:
    return geometry_of_meta(run.meta)


def geometry_of_meta(m: RunMeta) -> DiffDriveGeometry:
    """The wheel geometry a run's metadata states (nominal: as measured with a tape)."""
    return DiffDriveGeometry(
        wheel_radius_m=m.wheel_radius_m,
        track_width_m=m.track_width_m,
        ticks_per_rev=m.ticks_per_rev,
        encoder_bits=m.encoder_bits,
        left_sign=m.left_sign,
        right_sign=m.right_sign,
        wheel_radius_left_m=m.wheel_radius_left_m,
        wheel_radius_right_m=m.wheel_radius_right_m,
    )


def wheel_odometry(run: Run, stage: EncoderStage) -> list[WheelOdometry]:
    """All wheel readings of the run through the encoder stage."""
    rows = run.wheels.data.tolist()
    out: list[WheelOdometry] = []
    if run.wheel_kind == "ticks":
        readings = (
            RawWheels(t=t, seq=i, left_ticks=int(a), right_ticks=int(b))
            for i, (t, a, b) in enumerate(rows)
        )
    else:
        readings = (
            RawWheels(t=t, seq=i, left_rad_s=a, right_rad_s=b) for i, (t, a, b) in enumerate(rows)
        )
    for r in readings:
        o = stage.process(r)
        if o is not None:
            out.append(o)
    return out


def calibrate_run(run: Run, wheels: list[WheelOdometry], imu: str = "0") -> ImuCalibration:
    """Calibrate an IMU from the run itself: rest, drive-off, then the wheel latency."""
    d = run.imus()[imu].data
    cal = calibrate_imu(
        d[:, 0],
        d[:, 1:4],
        d[:, 4:7],
        gravity_m_s2=run.meta.gravity_m_s2,
        wheel_t=np.array([w.t for w in wheels]),
        wheel_s=np.array([w.travel_m for w in wheels]),
        known_q_imu_to_base=run.meta.imu_to_base if imu == "0" else None,
    )
    _, gyro_base = CalibrationApplier(cal).apply_arrays(d[:, 1:4], d[:, 4:7])
    latency, corr = estimate_wheel_latency(
        d[:, 0],
        gyro_base[:, 2],
        np.array([w.t_v for w in wheels]),
        np.array([w.wz for w in wheels]),
    )
    quality = msgspec.structs.replace(cal.quality, latency_corr=corr)
    return msgspec.structs.replace(cal, imu=imu, wheel_latency_s=latency, quality=quality)


def _imu_rows_in_time_order(run: Run) -> list[tuple[float, int, list[float]]]:
    """``(t, imu index, row)`` of every IMU of the run, by time (the first IMU first at ties)."""
    tables = list(run.imus().values())
    rows = [(r[0], k, r) for k, table in enumerate(tables) for r in table.data.tolist()]
    if len(tables) > 1:
        rows.sort(key=lambda x: (x[0], x[1]))
    return rows


def pose_fixes(run: Run) -> list[PoseFix]:
    """The run's ``poses.csv`` as pose messages (none without the file)."""
    if run.poses is None:
        return []
    out = []
    for t, x, y, yaw, s_xy, s_yaw, has_yaw in run.poses.data.tolist():
        v = s_xy * s_xy
        cov = (v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, s_yaw * s_yaw)
        out.append(PoseFix(t=t, source="poses", x=x, y=y, yaw=yaw, cov=cov, has_yaw=has_yaw > 0))
    return out


def _corrections(run: Run, wheels: list[WheelOdometry], latency_s: float) -> list[tuple]:
    """Wheel readings (at their true instant, latency removed) and pose fixes, in the
    order the live fusion's merger gives them: by time, wheels first at ties."""
    events = [(w.t - latency_s, 0, k, w) for k, w in enumerate(wheels)]
    events += [(p.t, 1, k, p) for k, p in enumerate(pose_fixes(run))]
    if run.poses is not None:
        events.sort(key=lambda e: e[:3])
    return events


def _no_sink(stream: str, message: msgspec.Struct) -> None:
    pass


def replay_run(
    run: Run,
    calibration: ImuCalibration | None = None,
    cfg: FusionConfig | None = None,
    progress: bool = False,
    sink: Callable[[str, msgspec.Struct], None] | None = None,
) -> ReplayResult:
    """Run the encoder, IMU and fusion stages over a whole run (all its IMUs).

    ``sink(stream, message)``, if given, sees the messages the live services would
    have published, in the fusion's order: ``"imu"`` (the first IMU's calibrated
    samples), ``"wheels"`` (wheel odometry) and ``"fused"``."""
    encoder = EncoderStage(geometry_of(run))
    wheels = wheel_odometry(run, encoder)
    ids = list(run.imus())
    cal = calibration or calibrate_run(run, wheels)
    cals = [cal, *(calibrate_run(run, wheels, i) for i in ids[1:])]
    imu_stages = [ImuStage(c) for c in cals]
    fusion = FusionStage(cal, cfg, cals[1:], keep_s=0.0)  # merged in order here: no re-runs
    imu_dr = ImuDeadReckoner()
    imu_rows = _imu_rows_in_time_order(run)
    fused_rows: list[tuple[float, ...]] = []
    imu_out: list[tuple[float, float, float, float]] = []
    bar = Progress(len(imu_rows), "replay") if progress else None
    events = _corrections(run, wheels, cal.wheel_latency_s)
    event_key = [e[0] for e in events]
    j, nw = 0, len(events)
    seqs = [0] * len(ids)

    emit = sink or _no_sink

    def add(f: FusedOdometry | None) -> None:
        if f is not None:
            emit("fused", f)
            c = f.cov_pose
            fused_rows.append(
                (f.t, f.x, f.y, f.yaw, f.vx, f.wz, c[0], c[4], c[8], f.gyro_bias_rad_s,
                 f.stationary, f.slip, f.degraded, c[1])
            )  # fmt: skip

    def correct(event: tuple) -> None:
        if event[1] == 0:
            emit("wheels", event[3])
            add(fusion.on_wheels(event[3]))  # an estimate only while the IMU is silent
        else:
            fusion.on_pose(event[3])

    for i, (t, k, (_, ax, ay, az, gx, gy, gz)) in enumerate(imu_rows):
        while j < nw and event_key[j] < t:
            correct(events[j])
            j += 1
        raw = RawImu(t=t, imu=ids[k], seq=seqs[k], acc_m_s2=(ax, ay, az), gyro_rad_s=(gx, gy, gz))
        seqs[k] += 1
        s = imu_stages[k].process(raw)
        if s is None:
            continue
        if k == 0:
            imu_out.append(imu_dr.update(s))
            emit("imu", s)
        add(fusion.on_imu(s))
        if bar is not None and not i % 512:
            bar.update(i)
    while j < nw:
        correct(events[j])
        j += 1
    if bar is not None:
        bar.close()
    wheel_rows = [(w.t, w.x, w.y, w.yaw, w.vx, w.wz) for w in wheels]
    # The wheel estimate starts, like the others, at the pose 0 of the first reading.
    first = run.wheels.data[0, 0]
    wheel_arr = np.array([(first, 0.0, 0.0, 0.0, 0.0, 0.0), *wheel_rows], dtype=float)
    imu_counts = {
        "imu" if k == 0 else f"imu_{ids[k]}": st.counts.as_dict() for k, st in enumerate(imu_stages)
    }
    return ReplayResult(
        fused=np.array(fused_rows, dtype=float).reshape(-1, len(FUSED_COLUMNS)),
        wheel=wheel_arr,
        imu=np.array(imu_out, dtype=float).reshape(-1, 4),
        calibration=cal,
        counts={
            "encoder": encoder.counts.as_dict(),
            **imu_counts,
            "fusion": fusion.counts.as_dict()
            | {f"engine_{k}": v for k, v in fusion.engine.counts.items()}
            | fusion.late_counts(),
            "dropped_rows": {k: sum(v.values()) for k, v in run.dropped().items()},
        },
        wheel_model=fusion.engine.wheel_model_summary(),
        more_calibrations=cals[1:],
    )


def write_outputs(result: ReplayResult, out_dir: str | Path) -> None:
    """``odom.csv``, ``wheel_odom.csv``, ``imu_odom.csv``, ``calibration.json``, ``replay.json``."""
    from chairodom.calibration_store import save_calibration

    out = Path(out_dir)
    pose = ["%.6f", "%.6f", "%.6f", "%.7f"]
    write_csv(
        out / "odom.csv",
        FUSED_COLUMNS,
        result.fused,
        [*pose, "%.5f", "%.6f", "%.4g", "%.4g", "%.4g", "%.4g", "%d", "%d", "%d", "%.4g"],
    )
    write_csv(out / "wheel_odom.csv", WHEEL_COLUMNS, result.wheel, [*pose, "%.5f", "%.6f"])
    write_csv(out / "imu_odom.csv", IMU_COLUMNS, result.imu, pose)
    save_calibration(out / "calibration.json", result.calibration)
    for c in result.more_calibrations:
        save_calibration(out / f"calibration-{c.imu}.json", c)
    summary = {"counts": result.counts, "wheel_model": result.wheel_model}
    (out / "replay.json").write_text(json.dumps(summary, indent=2) + "\n")
