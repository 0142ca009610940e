"""Offline replay: a recorded run through the same stages and the same fusion loop as
the live services, in process.

The wheel readings go through the encoder stage first (it needs nothing
else). The delay of the wheel stream behind the IMU is measured on the run
(the yaw rates both see, once the IMU's first rest has given its up axis).
Then the IMU rows and the corrections (wheel odometry at its true instant,
pose fixes) go in time order to the IMU stages, which calibrate themselves
from the stream as the live IMU service does (unless a stored calibration is
given), and what the live services would publish (calibrations, calibrated
samples, wheel odometry, pose fixes, at the end their ``done``) goes into the
fusion service's own loop (:class:`~chairodom.services.fusion.loop.FusionLoop`)
over an in-process transport: it waits for certainty, and the stamps are its
clock. So offline = live holds by construction. The IMU-only dead reckoning
rides along on the calibrated samples for the comparison table.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from chairodom.adapters.dataset import Run, raw_imu, raw_wheels, write_csv
from chairodom.common.calibration import CalibrationApplier, estimate_wheel_latency
from chairodom.common.errors import CalibrationError
from chairodom.common.frames import quat_to_matrix
from chairodom.common.fusion import FusionConfig
from chairodom.common.imu_dead_reckoning import ImuDeadReckoner
from chairodom.common.kinematics import DiffDriveGeometry
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    ImuSample,
    PoseFix,
    RawImu,
    StageHealth,
    WheelOdometry,
)
from chairodom.common.self_calibration import ImuSelfCalibration
from chairodom.services.encoder.stage import EncoderStage
from chairodom.services.fusion.loop import FusionLoop, LoopIO, LoopOptions
from chairodom.services.fusion.stage import FusionStage
from chairodom.services.imu.stage import ImuStage, process_table
from chairodom.services.progress import Progress

__all__ = [
    "FUSED_COLUMNS",
    "ReplayResult",
    "calibrate_run",
    "geometry_of",
    "imu_outputs",
    "replay_run",
    "wheel_latency",
    "wheel_odometry",
    "write_outputs",
]

Array = NDArray[np.float64]

FUSED_COLUMNS = (
    "t", "x", "y", "yaw", "vx", "wz", "var_x", "var_y", "var_yaw",
    "gyro_bias", "stationary", "slip", "degraded", "cov_xy",
)  # fmt: skip
WHEEL_COLUMNS = ("t", "x", "y", "yaw", "vx", "wz")
IMU_ODOM_COLUMNS = ("t", "x", "y", "yaw")  # imu_odom.csv (dataset.IMU_COLUMNS: imu.csv)


@dataclass
class ReplayResult:
    fused: Array  # rows of FUSED_COLUMNS
    wheel: Array  # rows of WHEEL_COLUMNS
    imu: Array  # rows of IMU_ODOM_COLUMNS
    calibration: ImuCalibration
    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    wheel_model: dict[str, float] = field(default_factory=dict)  # learned against the gyro
    more_calibrations: list[ImuCalibration] = field(default_factory=list)  # IMUs after the first
    fusion_info: dict[str, object] = field(default_factory=dict)  # from when, and why


def geometry_of(run: Run) -> DiffDriveGeometry:
    return run.meta.geometry()


def wheel_odometry(run: Run, stage: EncoderStage) -> list[WheelOdometry]:
    """All wheel readings of the run through the encoder stage."""
    out: list[WheelOdometry] = []
    kind = run.wheel_kind
    for r in (raw_wheels(row, kind, i) for i, row in enumerate(run.wheels.data.tolist())):
        o = stage.process(r)
        if o is not None:
            out.append(o)
    return out


def wheel_latency(run: Run, wheels: list[WheelOdometry], imu: str = "0") -> tuple[float, float]:
    """How much later the wheel readings come than the IMU's samples, and the peak
    correlation that says so: the yaw rates both see (the IMU's needs only its up axis
    and gyro bias, from its first rest). ``(0, 0)`` without a rest or enough turning."""
    d = run.imus()[imu].data
    cal = ImuSelfCalibration(run.meta.gravity_m_s2, imu)
    k = 0
    for row in d.tolist():
        while k < len(wheels) and wheels[k].t < row[0]:
            w = wheels[k]
            cal.on_travel(w.t, w.travel_m, w.moved, w.dt)
            k += 1
        cal.on_imu(row[0], (row[1], row[2], row[3]), (row[4], row[5], row[6]))
        if cal.levelled:
            break
    rest = cal.calibration()
    if rest is None:
        return 0.0, 0.0
    up = quat_to_matrix(rest.q_imu_to_base)[2]  # base z in sensor axes: its yaw is no matter
    rate = (d[:, 4:7] - np.asarray(rest.gyro_bias_rad_s)) @ up
    return estimate_wheel_latency(
        d[:, 0], rate, np.array([w.t_v for w in wheels]), np.array([w.wz for w in wheels])
    )


def _imu_stage(
    run: Run, imu: str, latency_s: float, calibration: ImuCalibration | None = None
) -> ImuStage:
    """The stage of one IMU: a stored calibration, or one learnt from the stream (the
    dataset's ``imu_to_base``, for the first IMU, is a given mounting)."""
    if calibration is not None:
        return ImuStage(msgspec.structs.replace(calibration, imu=imu))
    known = run.meta.imu_to_base if imu == "0" else None
    learn = ImuSelfCalibration(run.meta.gravity_m_s2, imu, known_q=known)
    return ImuStage(learn=learn, latency_s=latency_s)


def _final_calibration(stage: ImuStage, latency: tuple[float, float]) -> ImuCalibration | None:
    """What the stage learnt by the end of the run (its latest yaw estimate in use), with
    the wheels' latency: a calibration file for ``--calibration``."""
    if stage.learn is not None:
        stage.learn.adopt()
        cal = stage.learn.calibration()
    else:
        cal = stage.calibration
    if cal is None:
        return None
    q = cal.quality
    if q is not None and stage.learn is not None:
        q = msgspec.structs.replace(q, latency_corr=latency[1])
    return msgspec.structs.replace(cal, wheel_latency_s=latency[0], quality=q)


def imu_outputs(
    run: Run, imu: str = "0", calibration: ImuCalibration | None = None
) -> tuple[list[list[ImuSample]], list[ImuCalibration | None], ImuStage]:
    """One IMU's stage over the run as :func:`replay_run` runs it: per row of its table
    the calibrated samples it gives out then (none while it waits for the end of its
    first rest, or for a rejected row; at the rest, those the wheels say moved) and the
    calibration in use then (with the wheels' latency), and the stage at the end: what
    the live IMU service of a replayed run publishes, exactly as offline."""
    wheels = wheel_odometry(run, EncoderStage(geometry_of(run)))
    latency = (calibration.wheel_latency_s, 0.0) if calibration else wheel_latency(run, wheels)
    stage = _imu_stage(run, imu, latency[0], calibration)
    out: list[list[ImuSample]] = []
    cals: list[ImuCalibration | None] = []
    seen: tuple[ImuCalibration | None, ImuCalibration | None] = (None, None)
    for samples in process_table(stage, run.imus()[imu].data.tolist(), wheels, imu):
        out.append(samples)
        cal = stage.calibration
        if cal is not seen[0]:
            with_latency = (
                None if cal is None else msgspec.structs.replace(cal, wheel_latency_s=latency[0])
            )
            seen = (cal, with_latency)
        cals.append(seen[1])
    return out, cals, stage


def calibrate_run(run: Run, wheels: list[WheelOdometry], imu: str = "0") -> ImuCalibration:
    """The calibration an IMU learns from the run itself (as :func:`replay_run`'s), at the
    end of the run, with the wheels' latency. CalibrationError if it never rests."""
    _, _, stage = imu_outputs(run, imu)
    cal = _final_calibration(stage, wheel_latency(run, wheels, imu))
    if cal is None:
        raise CalibrationError(_no_rest(run, stage))
    return cal


def _no_rest(run: Run, stage: ImuStage) -> str:
    assert stage.learn is not None  # a stage given a calibration needs no rest
    return (
        f"{run.path}: the IMU never rests (no {stage.learn.cfg.min_rest_s:g} s with the IMU "
        "quiet and the wheels still anywhere in the run): nothing to fuse without a stored "
        "calibration (--calibration FILE)"
    )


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
    events: list[tuple[float, int, int, WheelOdometry | PoseFix]]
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

    ``calibration``: a stored one for the first IMU (the fusion then starts with the
    first sample); without it every IMU calibrates itself from the stream and the
    fusion starts at the first IMU's first rest. CalibrationError (exit 2) only when
    that never comes. ``sink(stream, message)``, if given, sees the messages the live
    services would have published, in the fusion's order: ``"imu"`` (the first IMU's
    calibrated samples), ``"wheels"`` (wheel odometry) and ``"fused"``."""
    encoder = EncoderStage(geometry_of(run))
    wheels = wheel_odometry(run, encoder)
    ids = list(run.imus())
    found = wheel_latency(run, wheels) if calibration is None else None
    latency = (calibration.wheel_latency_s, 0.0) if calibration is not None else found
    assert latency is not None  # found, without a calibration
    stages = [_imu_stage(run, i, latency[0], calibration if k == 0 else None)
              for k, i in enumerate(ids)]  # fmt: skip
    loop = _ReplayLoop(run, wheels, stages, latency[0], cfg, sink or _no_sink)
    loop.run(progress)
    if loop.fusion is None:
        raise CalibrationError(_no_rest(run, stages[0]))
    fusion = loop.fusion
    cals = [_final_calibration(st, latency) for st in stages]
    wheel_rows = [(w.t, w.x, w.y, w.yaw, w.vx, w.wz) for w in wheels]
    # The wheel estimate starts, like the others, at the pose 0 of the first reading.
    first = run.wheels.data[0, 0]
    wheel_arr = np.array([(first, 0.0, 0.0, 0.0, 0.0, 0.0), *wheel_rows], dtype=float)
    imu_counts = {
        "imu" if k == 0 else f"imu_{ids[k]}": st.counts.as_dict() for k, st in enumerate(stages)
    }
    cal0 = cals[0]
    assert cal0 is not None  # the fusion ran: the first IMU was calibrated
    return ReplayResult(
        fused=np.array(loop.fused_rows, dtype=float).reshape(-1, len(FUSED_COLUMNS)),
        wheel=wheel_arr,
        imu=np.array(loop.imu_only(cal0), dtype=float).reshape(-1, 4),
        calibration=cal0,
        counts={
            "encoder": encoder.counts.as_dict(),
            **imu_counts,
            "fusion": fusion.counts.as_dict()
            | {f"engine_{k}": v for k, v in fusion.engine.counts.items()}
            | fusion.late_counts(),
            "dropped_rows": {k: sum(v.values()) for k, v in run.dropped().items()},
        },
        wheel_model=fusion.engine.wheel_model_summary(),
        more_calibrations=[c for c in cals[1:] if c is not None],
        fusion_info=loop.info(stages[0]),
    )


class _ReplayLoop:
    """The run's IMU rows and corrections (wheels, pose fixes) in time order through the
    IMU stages and into the fusion service's own loop (:class:`FusionLoop`), as the
    live services would publish them, over an in-process transport: the loop waits
    for certainty (``max_wait_s=None``), the stamps are its clock. It starts the filter
    when the IMU calibrations come, as the live fusion does."""

    def __init__(
        self,
        run: Run,
        wheels: list[WheelOdometry],
        stages: list[ImuStage],
        latency_s: float,
        cfg: FusionConfig | None,
        emit: Callable[[str, msgspec.Struct], None],
    ) -> None:
        self.run_, self.wheels, self.stages, self.latency = run, wheels, stages, latency_s
        self.emit = emit
        self.ids = list(run.imus())
        self.fused_rows: list[tuple[float, ...]] = []
        self.raw0: list[RawImu] = []  # the first IMU's good samples, for the IMU-only estimate
        self.first_imu_t = float(run.imu.data[0, 0]) if len(run.imu.data) else 0.0
        opts = LoopOptions(imus=tuple(self.ids), max_wait_s=None, exit_when_done=True, keep_s=0.0)
        self.loop = FusionLoop(opts, LoopIO(self._add, trace=emit), cfg=cfg)
        self._announced = [False] * len(self.ids)

    @property
    def fusion(self) -> FusionStage | None:
        return self.loop.stage

    @property
    def t_start(self) -> float | None:
        return self.loop.t_start

    def run(self, progress: bool) -> None:
        rows = _imu_rows_in_time_order(self.run_)
        events = _corrections(self.run_, self.wheels, self.latency)
        keys = [e[0] for e in events]
        bar = Progress(len(rows), "replay") if progress else None
        j, nw = 0, len(events)
        seqs = [0] * len(self.ids)
        loop, t = self.loop, self.first_imu_t
        for i, (t, k, row) in enumerate(rows):
            while j < nw and keys[j] < t:
                self._correct(events[j], t)
                j += 1
            imu = self.ids[k]
            raw = raw_imu(row, seqs[k], imu)
            seqs[k] += 1
            st = self.stages[k]
            bad = st.counts.rejected
            samples = st.process(raw)
            if k == 0 and st.counts.rejected == bad:
                self.raw0.append(raw)
            if not self._announced[k] and st.calibration is not None:
                cal = msgspec.structs.replace(st.calibration, wheel_latency_s=self.latency)
                loop.take("cal", cal, t)
                self._announced[k] = True
            for s in samples:
                loop.take(f"imu:{imu}", s, t)
            loop.step(t, True)
            if bar is not None and not i % 512:
                bar.update(i)
        while j < nw:
            self._correct(events[j], t)
            j += 1
        self._end(t)
        if bar is not None:
            bar.close()

    def _correct(self, event: tuple, now: float) -> None:
        if event[1] == 0:
            for st in self.stages:
                st.on_wheels(event[3])
            self.loop.take("wheels", event[3], now)
        else:
            self.loop.take("pose", event[3], now)

    def _end(self, now: float) -> None:
        """The sources say they are done; the loop takes what it holds and ends."""
        for name in self.loop.sources:
            self.loop.take("health", StageHealth(t=now, service=name, status="done"), now)
        for _ in range(10):
            now += 1.0
            try:
                if self.loop.step(now, True):
                    return
            except CalibrationError:
                return  # never calibrated: replay_run says why

    def _add(self, f: FusedOdometry) -> None:
        self.emit("fused", f)
        c = f.cov_pose
        self.fused_rows.append(
            (f.t, f.x, f.y, f.yaw, f.vx, f.wz, c[0], c[4], c[8], f.gyro_bias_rad_s,
             f.stationary, f.slip, f.degraded, c[1])
        )  # fmt: skip

    def imu_only(self, cal: ImuCalibration) -> list[tuple[float, float, float, float]]:
        """The IMU-only dead reckoning (a comparison, not a product) over the samples the
        fusion took, calibrated as the IMU was at the end: it has no wheels to learn
        the forward axis with, so it is given the one learnt."""
        dr, apply = ImuDeadReckoner(), CalibrationApplier(cal).apply
        t0 = self.t_start if self.t_start is not None else float("inf")
        return [dr.update(apply(r)) for r in self.raw0 if r.t >= t0]

    def info(self, first: ImuStage) -> dict[str, object]:
        """From when the run is fused, and why then (replay.json's ``fusion``)."""
        cal = first.calibration
        q = cal.quality if cal is not None else None
        eng = self.fusion.engine if self.fusion is not None else None
        t0 = self.t_start
        out: dict[str, object] = {
            "from_t": t0,
            "from_s": None if t0 is None else t0 - self.first_imu_t,
            "forward_from_t": eng.forward_since if eng is not None else None,
        }
        if first.learn is None:
            out["why"] = "stored calibration: fused from the first sample"
        elif q is not None:
            out["why"] = (
                f"the IMU's first rest ({q.rest_start_t - self.first_imu_t:.1f}-"
                f"{q.rest_end_t - self.first_imu_t:.1f} s) gave its up axis and gyro bias"
            )
            out["mounting"] = first.learn.status()
        return out


def write_outputs(result: ReplayResult, out_dir: str | Path) -> None:
    """``odom.csv``, ``wheel_odom.csv``, ``imu_odom.csv``, ``calibration.json``, ``replay.json``."""
    from chairodom.adapters.calibration_store import save_calibration

    out = Path(out_dir)
    pose = ["%.6f", "%.6f", "%.6f", "%.7f"]
    write_csv(
        out / "odom.csv",
        FUSED_COLUMNS,
        result.fused,
        [*pose, "%.5f", "%.6f", "%.4g", "%.4g", "%.4g", "%.4g", "%d", "%d", "%d", "%.4g"],
    )
    write_csv(out / "wheel_odom.csv", WHEEL_COLUMNS, result.wheel, [*pose, "%.5f", "%.6f"])
    write_csv(out / "imu_odom.csv", IMU_ODOM_COLUMNS, result.imu, pose)
    save_calibration(out / "calibration.json", result.calibration)
    for c in result.more_calibrations:
        save_calibration(out / f"calibration-{c.imu}.json", c)
    summary = {
        "fusion": result.fusion_info,
        "counts": result.counts,
        "wheel_model": result.wheel_model,
    }
    (out / "replay.json").write_text(json.dumps(summary, indent=2) + "\n")
