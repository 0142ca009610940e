"""Faults of the live pipeline on a real router: a killed fusion resumes where it was."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import msgspec
from live import bus, chairodom, endpoint, free_port, processes, stop, wait_for

from chairodom.bus import Keys, open_session
from chairodom.calibration_store import save_calibration
from chairodom.common.messages import (
    FusedOdometry,
    ImuCalibration,
    ImuSample,
    StageHealth,
    WheelOdometry,
    decode,
    encode,
)

KEYS = Keys()


def _drive(session, t0: float, t1: float, travel0: float, v: float = 0.5) -> float:  # type: ignore[no-untyped-def]
    """Publish a straight drive at ``v`` from ``t0`` to ``t1`` (IMU 100 Hz, wheels 50 Hz)."""
    travel = travel0
    n = round((t1 - t0) * 100)
    for k in range(1, n + 1):
        t = t0 + k * 0.01
        session.put(KEYS.imu(), encode(ImuSample(t=t, acc_m_s2=(0.0, 0.0, 9.81),
                                                 gyro_rad_s=(0.0, 0.0, 0.0))))  # fmt: skip
        if k % 2 == 0:
            travel += v * 0.02
            session.put(KEYS.odom_wheels(), encode(WheelOdometry(
                t=t, dt=0.02, x=travel, y=0.0, yaw=0.0, distance_m=travel, travel_m=travel,
                moved=True, t_v=t - 0.01, vx=v, wz=0.0, left_m_s=v, right_m_s=v,
                left_m=v * 0.02, right_m=v * 0.02)))  # fmt: skip
        if k % 20 == 0:
            time.sleep(0.002)  # let the fusion keep up; order is kept either way
    return travel


def test_a_killed_fusion_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    cal = tmp_path / "cal.json"
    level = ImuCalibration(t=0.0, q_imu_to_base=(1.0, 0.0, 0.0, 0.0), gyro_bias_rad_s=(0, 0, 0),
                           acc_bias_m_s2=(0, 0, 0))  # fmt: skip
    save_calibration(cal, level)
    state = tmp_path / "fusion-state.json"
    port = free_port()
    fused: list[FusedOdometry] = []
    health: list[StageHealth] = []
    fusion_cmd = ("fusion", "--connect", endpoint(port), "--calibration", str(cal),
                  "--state", str(state))  # fmt: skip
    with processes(chairodom("router", "--listen", endpoint(port))), open_session(bus(port)) as s:

        def collect(into: list, kind: type):  # type: ignore[no-untyped-def, type-arg]
            return lambda x: into.append(decode(x.payload.to_bytes(), kind))

        s.declare_subscriber(KEYS.odom_fused(), collect(fused, FusedOdometry))
        s.declare_subscriber(KEYS.health("fusion"), collect(health, StageHealth))
        fusion = chairodom(*fusion_cmd)
        try:
            wait_for(lambda: bool(health), 30, "the fusion's health")
            travel = _drive(s, 0.0, 4.0, 0.0)
            wait_for(lambda: bool(fused) and fused[-1].t >= 3.9, 20, "the drive fused")
            before = fused[-1]
            assert before.x > 1.0
            wait_for(lambda: state.exists() and msgspec.json.decode(
                state.read_bytes(), type=FusedOdometry).t >= 3.9, 10, "the checkpoint")  # fmt: skip
            fusion.send_signal(signal.SIGKILL)
            fusion.wait(10)
        finally:
            stop(fusion)
        n = len(fused)
        health.clear()
        with processes(chairodom(*fusion_cmd)):
            wait_for(lambda: bool(health), 30, "the restarted fusion's health")
            _drive(s, 4.0, 5.0, travel)
            wait_for(lambda: len(fused) > n and fused[-1].t >= 4.9, 20, "the drive after it")
        after = fused[n]
    assert abs(after.x - before.x) < 0.05, (before.x, after.x)  # resumed, no jump to 0
    assert fused[-1].x > before.x + 0.3  # and drives on from there
