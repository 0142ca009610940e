"""Zero-velocity detection: rest needs still wheels *and* a quiet IMU."""

from __future__ import annotations

import numpy as np

from chairodom.common.stationary import StationaryDetector, find_rest_segments, quiet_mask

G = 9.81
SIGMA = 0.0012  # per-axis gyro noise, rad/s (MPU-9250 at 100 Hz)


def _run(
    det: StationaryDetector,
    seconds: float,
    *,
    wz: float = 0.0,
    vib: float = 0.0,
    wheels: str = "still",
    seed: int = 0,
) -> list[bool]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(round(seconds * 100)):
        t = k * 0.01
        if k % 2 == 0 and wheels != "silent":
            det.on_wheels(t, wheels == "moving")
        w = rng.normal(0, SIGMA, 3)
        a = rng.normal(0, 0.01 + vib, 3)
        out.append(det.on_imu(t, w[0], w[1], w[2] + wz, a[0], a[1], G + a[2]))
    return out


def _detector() -> StationaryDetector:
    return StationaryDetector(SIGMA * np.sqrt(3), 0.017, G)


def test_still_wheels_and_quiet_imu_is_rest_after_the_hold_time() -> None:
    det = _detector()
    flags = _run(det, 3.0)
    assert not any(flags[:95])  # not before the 1 s hold
    assert all(flags[150:])


def test_silent_wheels_are_no_evidence_of_rest() -> None:
    assert not any(_run(_detector(), 3.0, wheels="silent"))


def test_moving_wheels_are_not_rest_even_with_a_quiet_imu() -> None:
    assert not any(_run(_detector(), 3.0, wheels="moving"))  # a smooth straight drive


def test_vibration_is_not_rest() -> None:
    assert not any(_run(_detector(), 3.0, vib=0.3))


def test_slow_creep_is_not_rest() -> None:
    # 0.2 deg/s: inside the noise of single samples, but not of their mean.
    flags = _run(_detector(), 4.0, wz=0.0035)
    assert sum(flags) < 0.05 * len(flags)


def test_batch_rest_segments() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0, 20, 0.01)
    gyro = rng.normal(0, SIGMA, (len(t), 3))
    acc = rng.normal(0, 0.01, (len(t), 3)) + np.array([0.0, 0.0, G])
    moving = (t > 6) & (t < 12)
    gyro[moving, 2] += 0.5 * np.sin(3 * t[moving])
    acc[moving, 0] += 0.3 * np.cos(2 * t[moving])
    quiet = quiet_mask(t, acc, gyro)
    segs = find_rest_segments(t, quiet, 3.0)
    assert len(segs) == 2
    (a0, a1), (b0, b1) = segs
    assert t[a0] < 0.5 and 5.5 < t[a1 - 1] <= 6.3
    assert 11.7 <= t[b0] < 12.5 and t[b1 - 1] > 19.5


def test_a_primed_detector_is_at_rest_at_once_and_still_sees_motion() -> None:
    """A calibration's rest that goes on: no second hold time before the zero-velocity
    updates, but the first motion ends it as any rest."""
    det = _detector()
    det.prime(-3.0)
    flags = _run(det, 1.0)
    assert all(flags[1:])  # from the first wheel reading on
    moving = _detector()
    moving.prime(-3.0)
    assert not any(_run(moving, 1.0, wheels="moving"))
    shaken = _detector()
    shaken.prime(-3.0)
    assert sum(_run(shaken, 1.0, vib=0.3)) <= 3  # the IMU's means see it within samples
