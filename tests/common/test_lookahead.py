"""The poses published ahead of the exact filter are the filter's own prediction."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import msgspec

from chairodom.adapters.dataset import load_run
from chairodom.adapters.sim import simulate
from chairodom.common.fusion import FusionEngine
from chairodom.common.lookahead import Lookahead
from chairodom.common.messages import FusedOdometry, ImuSample, WheelOdometry
from chairodom.services.replay import replay_run


def _inputs(tmp_path: Path) -> tuple[FusionEngine, list[tuple[str, msgspec.Struct]]]:
    """A simulated run's calibrated IMU samples and wheel odometry, in the fusion's order,
    and an engine for them."""
    simulate(tmp_path / "run", seed=2)
    msgs: list[tuple[str, msgspec.Struct]] = []
    r = replay_run(load_run(tmp_path / "run"), sink=lambda k, m: msgs.append((k, m)))
    return FusionEngine(r.calibration), [(k, m) for k, m in msgs if k != "fused"]


def _feed(engine: FusionEngine, kind: str, m: msgspec.Struct) -> FusedOdometry | None:
    if kind == "imu":
        return engine.on_imu(m)
    return engine.on_wheels(m)


def test_ahead_of_the_wheels_it_predicts_as_the_filter_does(tmp_path: Path) -> None:
    """At several moments of a drive, 0.2 s of IMU samples without their wheel readings:
    carried by the lookahead (raw acceleration) and by a copy of the filter itself, the
    poses agree to a millimetre (headings to 0.05 deg); after a rebase on the filter that
    took the wheels, the lookahead carries that filter instead."""
    engine, msgs = _inputs(tmp_path)
    imu_at = [i for i, (k, _) in enumerate(msgs) if k == "imu"]
    checked = 0
    last: FusedOdometry | None = None
    stops = {imu_at[len(imu_at) * j // 7] for j in range(1, 7)}
    for i, (kind, m) in enumerate(msgs):
        out = _feed(engine, kind, m)
        if kind == "imu" and out is not None:
            last = out
        if i not in stops or last is None:
            continue
        ahead = [s for k, s in msgs[i + 1 :] if k == "imu"][:20]
        ref = copy.deepcopy(engine)
        exact = [ref.on_imu(s) for s in ahead]
        look = Lookahead(tau_s=0.0)
        look.rebase(engine, last)
        preds = [look.add(engine, s) for s in ahead]
        for e, p in zip(exact, preds, strict=True):
            assert e is not None and p is not None and e.t == p.t
            assert math.hypot(e.x - p.x, e.y - p.y) < 1e-3, (e, p)
            # The lookahead holds the tilt; the filter corrects it, which tilts the heading
            # rate's axis: in this run's spin on the spot (pitch 2.6 deg, moving 0.05 deg
            # in 0.2 s) the headings part by 0.036 deg over the 0.2 s, elsewhere < 0.004.
            assert abs(e.yaw - p.yaw) < math.radians(0.05)
            assert abs(e.vx - p.vx) < 5e-3
        checked += 1
    assert checked == 6
    assert engine.counts["wheels"] > 100  # the drive had its wheel corrections


def test_a_rebase_takes_the_wheel_correction_in(tmp_path: Path) -> None:
    """Samples ahead, then the filter takes their wheel readings: after a rebase the
    lookahead's pose at the newest stamp is the filter's carried on from its corrected
    state, not the uncorrected prediction."""
    engine, msgs = _inputs(tmp_path)
    half = len(msgs) // 2
    last: FusedOdometry | None = None
    for kind, m in msgs[:half]:
        out = _feed(engine, kind, m)
        last = out if kind == "imu" and out is not None else last
    look = Lookahead(tau_s=0.0)
    look.rebase(engine, last)
    window = msgs[half : half + 40]
    imu = [m for k, m in window if k == "imu"]
    preds = [look.add(engine, s) for s in imu]
    assert all(p is not None for p in preds)
    wheels = [m for k, m in window if k == "wheels"]
    assert wheels and all(isinstance(w, WheelOdometry) for w in wheels)
    # The filter takes the window in order, all but the last IMU sample.
    for kind, m in window:
        if m is imu[-1]:
            break
        out = _feed(engine, kind, m)
        last = out if kind == "imu" and out is not None else last
    look.rebase(engine, last)
    ref = copy.deepcopy(engine)
    want = ref.on_imu(imu[-1])
    fresh = Lookahead(tau_s=0.0)
    fresh.rebase(engine, last)
    again = fresh.add(engine, ImuSample(**msgspec.structs.asdict(imu[-1])))
    assert want is not None and again is not None
    assert math.hypot(want.x - again.x, want.y - again.y) < 1e-3
    assert look._pending and look._pending[-1][0] is imu[-1]  # the one not taken stays
