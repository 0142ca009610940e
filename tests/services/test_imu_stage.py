"""The IMU stage learning its calibration: the first rest is taken while the chair still
rests, so samples flow from then on with no backlog coming out at once."""

from __future__ import annotations

import numpy as np
from synth import rest_then_push

from chairodom.common.messages import ImuSample, WheelOdometry
from chairodom.common.self_calibration import ImuSelfCalibration
from chairodom.services.imu.stage import ImuStage, process_table


def _wheels(d: dict) -> list[WheelOdometry]:
    """The synthetic run's odometer as wheel readings (straight: only the travel counts)."""
    out, prev = [], 0.0
    for k, (t, s) in enumerate(zip(d["wheel_t"].tolist(), d["wheel_s"].tolist(), strict=True)):
        v = (s - prev) * 100.0
        out.append(WheelOdometry(t=t, seq=k, dt=0.01, x=s, y=0.0, yaw=0.0, distance_m=s,
                                 travel_m=s, moved=s != prev, t_v=t - 0.005, vx=v, wz=0.0,
                                 left_m_s=v, right_m_s=v))  # fmt: skip
        prev = s
    return out


def _outputs(rest_s: float, wheels: bool = True) -> tuple[list[list[ImuSample]], ImuStage]:
    d = rest_then_push(np.eye(3), rest_s=rest_s, gyro_bias=(0.01, -0.02, 0.005),
                       gyro_noise=0.002, acc_noise=0.01)  # fmt: skip
    rows = np.column_stack([d["t"], d["acc"], d["gyro"]]).tolist()
    stage = ImuStage(learn=ImuSelfCalibration(wheels=wheels))
    return list(process_table(stage, rows, _wheels(d) if wheels else [])), stage


def test_a_long_rest_is_taken_at_three_seconds_and_nothing_comes_out_at_once() -> None:
    """The decision on the rest's last block needs the wheels through the window after
    it: they have said the chair was still meanwhile, so that backlog is let go."""
    outs, stage = _outputs(rest_s=8.0)
    first = next(i for i, o in enumerate(outs) if o)
    cal = stage.calibration
    assert cal is not None and cal.quality is not None
    assert 3.0 <= cal.quality.rest_end_t - cal.quality.rest_start_t < 3.2
    assert outs[first][0].t < 3.6  # fused while the chair still rests (it moves at 8 s)
    assert all(len(o) == 1 for o in outs[first:])  # one out per sample in, from the first
    assert stage.counts.c["calibrating"] == first
    assert np.allclose(cal.gyro_bias_rad_s, (0.01, -0.02, 0.005), atol=3e-4)


def test_without_wheels_the_samples_since_the_rest_come_out_with_it() -> None:
    """The IMU's own samples after the rest's last decided block are not judged yet:
    they may hold the start of a push, so they come out with the calibration."""
    outs, stage = _outputs(rest_s=8.0, wheels=False)
    cal = stage.calibration
    assert cal is not None and cal.quality is not None
    released = next(o for o in outs if o)
    assert len(released) > 10
    assert released[0].t >= cal.quality.rest_end_t
    stamps = [s.t for o in outs for s in o]
    assert stamps == sorted(stamps) and len(stamps) == len(set(stamps))
