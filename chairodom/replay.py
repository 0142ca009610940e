"""Offline replay: a recorded run through the same stages as the live services, in process.

The wheel readings go through the encoder stage first (it needs nothing
else). The delay of the wheel stream behind the IMU is measured on the run
(the yaw rates both see, once the IMU's first rest has given its up axis).
Then IMU samples and wheel odometry are merged in timestamp order (IMU first
at equal stamps): the wheels go to the IMU stages, which calibrate
themselves from the stream as the live IMU service does (unless a stored
calibration is given), and to the fusion stage, which starts with the first
calibrated sample, at the IMU's first rest. The IMU-only dead reckoning
rides along on the calibrated samples for the comparison table.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from numpy.typing import NDArray

from chairodom.common.calibration import CalibrationApplier, estimate_wheel_latency
from chairodom.common.errors import CalibrationError
from chairodom.common.frames import quat_to_matrix
from chairodom.common.fusion import FusionConfig
from chairodom.common.imu_dr import ImuDeadReckoner
from chairodom.common.kinematics import DiffDriveGeometry
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    ImuSample,
    PoseFix,
    RawImu,
    RawWheels,
    WheelOdometry,
)
from chairodom.common.self_calibration import ImuSelfCalibration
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
    fusion_info: dict[str, object] = field(default_factory=dict)  # from when, and why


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
    first rest, or for a rejected row; those since the rest ended, at its end) and the
    calibration in use then (with the wheels' latency), and the stage at the end: what
    the live IMU service of a replayed run publishes, exactly as offline."""
    wheels = wheel_odometry(run, EncoderStage(geometry_of(run)))
    latency = (calibration.wheel_latency_s, 0.0) if calibration else wheel_latency(run, wheels)
    stage = _imu_stage(run, imu, latency[0], calibration)
    keys = [w.t - latency[0] for w in wheels]
    out: list[list[ImuSample]] = []
    cals: list[ImuCalibration | None] = []
    seen: tuple[ImuCalibration | None, ImuCalibration | None] = (None, None)
    j = 0
    for i, (t, ax, ay, az, gx, gy, gz) in enumerate(run.imus()[imu].data.tolist()):
        while j < len(wheels) and keys[j] < t:
            stage.on_wheels(wheels[j])
            j += 1
        raw = RawImu(t=t, imu=imu, seq=i, acc_m_s2=(ax, ay, az), gyro_rad_s=(gx, gy, gz))
        out.append(stage.process(raw))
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
    return (
        f"{run.path}: the IMU never rests (no {stage.learn.cfg.min_rest_s:g} s with the IMU "  # type: ignore[union-attr]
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
    stages = [_imu_stage(run, i, latency[0], calibration if k == 0 else None)  # type: ignore[index]
              for k, i in enumerate(ids)]  # fmt: skip
    loop = _ReplayLoop(run, wheels, stages, latency[0], cfg, sink or _no_sink)  # type: ignore[index]
    loop.run(progress)
    if loop.fusion is None:
        raise CalibrationError(_no_rest(run, stages[0]))
    fusion = loop.fusion
    cals = [_final_calibration(st, latency) for st in stages]  # type: ignore[arg-type]
    wheel_rows = [(w.t, w.x, w.y, w.yaw, w.vx, w.wz) for w in wheels]
    # The wheel estimate starts, like the others, at the pose 0 of the first reading.
    first = run.wheels.data[0, 0]
    wheel_arr = np.array([(first, 0.0, 0.0, 0.0, 0.0, 0.0), *wheel_rows], dtype=float)
    imu_counts = {
        "imu" if k == 0 else f"imu_{ids[k]}": st.counts.as_dict() for k, st in enumerate(stages)
    }
    return ReplayResult(
        fused=np.array(loop.fused_rows, dtype=float).reshape(-1, len(FUSED_COLUMNS)),
        wheel=wheel_arr,
        imu=np.array(loop.imu_only(cals[0]), dtype=float).reshape(-1, 4),  # type: ignore[arg-type]
        calibration=cals[0],  # type: ignore[arg-type]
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
    stages; the fusion stage comes in with the first IMU's first calibrated samples (the
    end of its first rest) and takes, in time order, what came since then."""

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
        self.cfg, self.emit = cfg, emit
        self.ids = list(run.imus())
        self.fusion: FusionStage | None = None
        self.t_start: float | None = None
        self.fused_rows: list[tuple[float, ...]] = []
        self.raw0: list[RawImu] = []  # the first IMU's good samples, for the IMU-only estimate
        self._held: list[tuple[float, int, int, ImuSample]] = []  # calibrated, not yet fused
        self._recent: deque[tuple] = deque()  # corrections of the last seconds, before fusion
        self.first_imu_t = float(run.imu.data[0, 0]) if len(run.imu.data) else 0.0

    def run(self, progress: bool) -> None:
        rows = _imu_rows_in_time_order(self.run_)
        events = _corrections(self.run_, self.wheels, self.latency)
        keys = [e[0] for e in events]
        bar = Progress(len(rows), "replay") if progress else None
        j, nw = 0, len(events)
        seqs = [0] * len(self.ids)
        for i, (t, k, (_, ax, ay, az, gx, gy, gz)) in enumerate(rows):
            while j < nw and keys[j] < t:
                self._correct(events[j])
                j += 1
            imu = self.ids[k]
            raw = RawImu(t=t, imu=imu, seq=seqs[k], acc_m_s2=(ax, ay, az), gyro_rad_s=(gx, gy, gz))
            seqs[k] += 1
            st = self.stages[k]
            bad = st.counts.rejected
            samples = st.process(raw)
            if k == 0 and st.counts.rejected == bad:
                self.raw0.append(raw)
            if self.fusion is None:
                self._before_fusion(k, samples)
            else:
                for s in samples:
                    self._imu(k, s)
            if bar is not None and not i % 512:
                bar.update(i)
        while j < nw:
            self._correct(events[j])
            j += 1
        if bar is not None:
            bar.close()

    def _imu(self, k: int, s: ImuSample) -> None:
        if k == 0:
            self.emit("imu", s)
        self._add(self.fusion.on_imu(s))  # type: ignore[union-attr]

    def _before_fusion(self, k: int, samples: list[ImuSample]) -> None:
        """Calibrated samples are kept until the fusion can start: once every IMU has its
        calibration, or the first has had one for 5 s (an IMU that never rests is left
        out). Then they go in with the corrections since the first of them, in time order
        (IMU first at equal stamps), as the live fusion takes what it kept meanwhile."""
        cals = [st.calibration for st in self.stages]
        if cals[0] is None or not samples:
            return
        self._held += [(s.t, 0, k, s) for s in samples]
        t0 = min(x[0] for x in self._held)
        self.t_start = t0
        if any(c is None for c in cals) and samples[-1].t - t0 < 5.0:
            return
        first = msgspec.structs.replace(cals[0], wheel_latency_s=self.latency)
        more = [c for c in cals[1:] if c is not None]
        self.fusion = FusionStage(first, self.cfg, more, keep_s=0.0)  # in order: no re-runs
        later = [(e[0], 1, i, e) for i, e in enumerate(self._recent) if e[0] >= t0]
        for _, kind, k2, item in sorted([*self._held, *later], key=lambda x: x[:3]):
            if kind == 0:
                self._imu(k2, item)
            else:
                self._to_fusion(item)
        self._held, self._recent = [], deque()

    def _correct(self, event: tuple) -> None:
        if event[1] == 0:
            for st in self.stages:
                st.on_wheels(event[3])
        if self.fusion is not None:
            self._to_fusion(event)
            return
        self._recent.append(event)
        while self._recent and self._recent[0][0] < event[0] - 10.0:
            self._recent.popleft()

    def _to_fusion(self, event: tuple) -> None:
        if event[1] == 0:
            self.emit("wheels", event[3])
            self._add(self.fusion.on_wheels(event[3]))  # type: ignore[union-attr]
        else:
            self.fusion.on_pose(event[3])  # type: ignore[union-attr]

    def _add(self, f: FusedOdometry | None) -> None:
        if f is not None:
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
    summary = {
        "fusion": result.fusion_info,
        "counts": result.counts,
        "wheel_model": result.wheel_model,
    }
    (out / "replay.json").write_text(json.dumps(summary, indent=2) + "\n")
