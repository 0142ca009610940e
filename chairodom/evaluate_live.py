"""The evaluation table of a live run: what the bus carried, against the truth.

``chairodom up --record FILE --evaluate`` scores the fused and wheel odometry
exactly as they were published (from the recording). The fused estimate
starts when the IMU is levelled (at once with a stored calibration, once its
first rest has lasted 3 s otherwise) and is aligned to the truth there.
The IMU-only column is computed here from the recorded raw samples with the
last calibration the IMU service announced (its mounting yaw learnt while
driving), from where the fused odometry starts (at rest), as the offline
replay does. The truth is the simulator's
(shifted to the wall clock the sources played on) or the replayed run's
``ground_truth.csv``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from chairodom.adapters.recording import read_recording
from chairodom.common.calibration import CalibrationApplier
from chairodom.common.errors import DatasetError
from chairodom.common.imu_dead_reckoning import ImuDeadReckoner
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    RawImu,
    RawWheels,
    WheelOdometry,
    decode,
)
from chairodom.common.self_calibration import SelfCalibrationConfig
from chairodom.evaluate import evaluate_estimates, format_table
from chairodom.services.sources import parse_source

if TYPE_CHECKING:
    from chairodom.services.up import UpOptions

__all__ = ["estimates_from_recording", "evaluate_live"]


def estimates_from_recording(path, keys) -> dict[str, np.ndarray]:
    """``t, x, y, yaw`` rows of the fused, wheel and IMU-only estimates in a recording."""
    fused, wheel, imu, raw = [], [], [], []
    first_wheel = None
    cal = None
    for _, key, payload in read_recording(path):
        if key == keys.odom_fused():
            f = decode(payload, FusedOdometry)
            fused.append((f.t, f.x, f.y, f.yaw))
        elif key == keys.odom_wheels():
            w = decode(payload, WheelOdometry)
            wheel.append((w.t, w.x, w.y, w.yaw))
        elif key == keys.raw_wheels() and first_wheel is None:
            first_wheel = decode(payload, RawWheels).t
        elif key == keys.raw_imu():
            raw.append(decode(payload, RawImu))
        elif key == keys.calibration():
            cal = decode(payload, ImuCalibration)  # the last: the best the IMU learnt
    if not fused:
        raise DatasetError(f"{path}: no fused odometry recorded")
    if first_wheel is not None:  # the wheel estimate starts at pose 0 at its first reading
        wheel.insert(0, (first_wheel, 0.0, 0.0, 0.0))
    if cal is not None:  # from the fused odometry's start, as the offline replay does
        dr, applier = ImuDeadReckoner(), CalibrationApplier(cal)
        t0 = min(f[0] for f in fused)
        imu = [dr.update(applier.apply(r)) for r in raw if r.t >= t0]
    return {k: np.array(sorted(v)) for k, v in (("encoder", wheel), ("imu", imu), ("fused", fused))}


def evaluate_live(o: UpOptions, start_at: float | None) -> str:
    spec = parse_source(o.source)
    est = estimates_from_recording(o.record, o.bus_keys())
    if spec.kind == "sim":
        from chairodom.adapters.sim import simulate_run

        sim = simulate_run(
            o.sim_route, o.sim_seed, imu_rate_hz=o.imu_rate_hz, wheel_rate_hz=o.wheel_rate_hz
        )
        truth = sim.truth.copy()
        truth[:, 0] += start_at - sim.meta["simulation"]["truth"]["clock_offset_s"]
        name = f"live {sim.meta['name']}"
    else:
        from chairodom.adapters.dataset import load_run

        assert spec.path is not None
        run = load_run(spec.path)
        if run.truth is None:
            raise DatasetError(f"{spec.path}: no ground_truth.csv to evaluate against")
        truth, name = run.truth.data, f"live {run.meta.name}"
    started = est["fused"][0, 0] - truth[0, 0]
    rest_s = SelfCalibrationConfig().max_rest_s  # when the IMU service takes its first rest
    note = f"\nfused odometry from t+{started:.1f} s"
    note += f" (once the IMU's first rest had lasted {rest_s:g} s)"
    return format_table(evaluate_estimates(name, truth, est)) + (note if started > 1.0 else "")
