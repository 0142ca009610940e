"""The fusion's stream policy (order, start, gaps, end, silence) with a fake clock: the
loop both the fusion service and the offline replay run, without a bus."""

from __future__ import annotations

import math

import msgspec
import pytest

from chairodom.common.errors import CalibrationError
from chairodom.common.messages import (
    CalibrationQuality,
    FusedOdometry,
    ImuCalibration,
    ImuSample,
    StageHealth,
    WheelOdometry,
    encode,
)
from chairodom.services.fusion.loop import END_QUIET_S, FusionLoop, LoopIO, LoopOptions

V = 0.5  # m/s, the drive's speed after its first second
IMU_DT, WHEEL_DT = 0.01, 0.02


def _cal(imu: str = "0") -> ImuCalibration:
    q = CalibrationQuality(
        rest_start_t=0.0, rest_end_t=1.0, rest_samples=100, gravity_measured_m_s2=9.81,
        gravity_residual_m_s2=0.02, gyro_noise_rad_s=0.002, tilt_deg=0.0, yaw_source="given",
    )  # fmt: skip
    return ImuCalibration(t=1.0, imu=imu, q_imu_to_base=(1.0, 0.0, 0.0, 0.0),
                          gyro_bias_rad_s=(0, 0, 0), acc_bias_m_s2=(0, 0, 0),
                          quality=q)  # fmt: skip


def _speed(t: float) -> float:
    return 0.0 if t < 1.0 else min(V, 0.5 * (t - 1.0))  # at rest, then 0.5 m/s^2 up to V


def _stream(
    t0: float = 0.0, t1: float = 4.0, imus: tuple[str, ...] = ("0",)
) -> list[tuple[str, msgspec.Struct]]:
    """A straight drive: IMU samples every 10 ms, wheel readings every 20 ms, by time."""
    out: list[tuple[float, int, str, msgspec.Struct]] = []
    for i in range(round(t0 / IMU_DT), round(t1 / IMU_DT) + 1):
        t = round(i * IMU_DT, 6)
        a = 0.5 if 1.0 <= t < 1.0 + V / 0.5 else 0.0
        for k, imu in enumerate(imus):
            s = ImuSample(t=t, imu=imu, acc_m_s2=(a, 0.0, 9.81), gyro_rad_s=(0.0, 0.0, 0.0))
            out.append((t, k, f"imu:{imu}", s))
    travel = 0.0
    for i in range(1, round(t1 / WHEEL_DT) + 1):
        t = round(i * WHEEL_DT, 6)
        v = _speed(t - WHEEL_DT / 2)
        travel += v * WHEEL_DT
        w = WheelOdometry(
            t=t, dt=WHEEL_DT, x=travel, y=0, yaw=0, distance_m=travel, travel_m=travel,
            moved=v > 0, t_v=t - WHEEL_DT / 2, vx=v, wz=0.0, left_m_s=v, right_m_s=v,
        )  # fmt: skip
        if t > t0:
            out.append((t, 100, "wheels", w))
    out.sort(key=lambda e: e[:2])
    return [(kind, m) for _, _, kind, m in out]


class _Out:
    """What the loop did outside: poses published, health reported, histories asked."""

    def __init__(self, history: list[bytes] | None = None, unreachable: int = 0) -> None:
        self.poses: list[FusedOdometry] = []
        self.reports: list[tuple[str, str]] = []
        self.history = history or []
        self.unreachable = unreachable  # the first fetches get no answer
        self.fetches = 0
        self.asked: list[list[str]] = []

    def io(self) -> LoopIO:
        def report(counts: dict[str, int], status: str, err: str, final: bool) -> None:
            self.reports.append((status, err))

        def fetch(stream: str, since: float) -> list[bytes]:
            self.fetches += 1
            return list(self.history) if self.fetches > self.unreachable else []

        return LoopIO(self.poses.append, self.asked.append, fetch, report)


def _loop(out: _Out, **kw: object) -> FusionLoop:
    opts = {"max_wait_s": None, "exit_when_done": True} | kw
    return FusionLoop(LoopOptions(**opts), out.io())


def _end(loop: FusionLoop, now: float, names: tuple[str, ...] = ("imu", "encoder")) -> bool:
    for n in names:
        loop.take("health", encode(StageHealth(t=now, service=n, status="done")), now)
    loop.step(now, True)
    return loop.step(now + END_QUIET_S + 0.01, True)


def _run(msgs, arrive, **kw: object) -> tuple[_Out, FusionLoop]:
    """Feed ``msgs`` (after a calibration) at the arrival times ``arrive(kind, msg)``."""
    out = _Out()
    loop = _loop(out, **kw)
    loop.take("cal", encode(_cal()), 0.0)
    timed = sorted(((arrive(k, m), i, k, m) for i, (k, m) in enumerate(msgs)), key=lambda e: e[:2])
    now = 0.0
    for now, _, kind, m in timed:
        loop.take(kind, encode(m), now)
        loop.step(now, True)
    assert _end(loop, now + 0.1)
    return out, loop


def test_waiting_for_certainty_the_arrival_order_does_not_matter() -> None:
    """The wheels 0.3 s late, or the IMU in bursts of 50 samples: the same poses, bit for
    bit, as when everything comes in time order (the offline replay's order)."""
    msgs = _stream()
    ref, _ = _run(msgs, lambda k, m: m.t)
    late, _ = _run(msgs, lambda k, m: m.t + (0.3 if k == "wheels" else 0.0))
    bursts, _ = _run(msgs, lambda k, m: math.ceil(m.t / 0.5) * 0.5 if k != "wheels" else m.t)
    assert len(ref.poses) == round(4.0 / IMU_DT) + 1
    assert ref.poses == late.poses == bursts.poses
    assert ref.poses[-1].x == pytest.approx(0.25 + 2.0 * V, abs=0.02)


def test_live_each_imu_sample_goes_out_as_it_arrives() -> None:
    """Live (max_wait 0.5 s), wheel readings arrive 0.2 s late: each IMU sample's pose is
    published as the sample is taken (from the filter's first estimate on), once, in
    order, and the last is the exact filter's within a millimetre (the lookahead carried
    through the samples still waiting)."""
    msgs = _stream()
    exact, _ = _run(msgs, lambda k, m: m.t)
    out = _Out()
    loop = _loop(out, max_wait_s=0.5)
    loop.take("cal", encode(_cal()), 0.0)
    timed = sorted((m.t + (0.2 if k == "wheels" else 0.0), i, k, m) for i, (k, m) in
                   enumerate(msgs))  # fmt: skip
    at_once = 0
    for now, _, kind, m in timed:
        before = len(out.poses)
        loop.take(kind, encode(m), now)
        at_once += kind == "imu:0" and len(out.poses) == before + 1 and out.poses[-1].t == m.t
        loop.step(now, True)
    assert _end(loop, timed[-1][0] + 0.1)
    stamps = [p.t for p in out.poses]
    assert stamps == [p.t for p in exact.poses]  # each once, nothing held back
    # All on arrival but the first 0.2 s: then the filter has no estimate yet to carry
    # (they go out, in order, as it gets one).
    assert at_once >= len(stamps) - round(0.2 / IMU_DT) - 2
    assert abs(out.poses[-1].x - exact.poses[-1].x) < 1e-3


def test_inputs_before_the_calibration_wait_and_the_filter_starts_at_the_first_sample() -> None:
    """The wheels from t=0, the IMU's samples from its rest's end at t=1 s, then its
    calibration: the filter starts at t=1 s with what it holds; earlier wheel readings
    have nothing to correct and are counted as such."""
    wheels = [(k, m) for k, m in _stream(0.0, 3.0) if k == "wheels"]
    imu = [(k, m) for k, m in _stream(1.0, 3.0) if k != "wheels"]
    out = _Out()
    loop = _loop(out)
    for kind, m in sorted(wheels + imu, key=lambda e: e[1].t):
        loop.take(kind, encode(m), 0.0)
        loop.step(0.0, True)
    assert not out.poses and out.asked == [["0"]]
    loop.take("cal", encode(_cal()), 0.1)
    loop.step(0.1, True)
    assert _end(loop, 0.2)
    assert loop.t_start == 1.0 and out.poses[0].t == 1.0 and len(out.poses) == len(imu)
    assert loop.before_start == sum(1 for _, w in wheels if w.t < 1.0)


@pytest.mark.parametrize("max_wait_s", [0.5, None])
def test_an_imu_that_never_calibrates_is_left_out(max_wait_s: float | None) -> None:
    """Two IMUs, only the first calibrates. Live, the start waits 5 s of its stamps for
    the second; waiting for certainty (a replay as fast as possible, where the arrival
    order says nothing), until the second's stream ends. Either way the first is fused
    alone, from its first sample: the same poses."""
    msgs = _stream(1.0, 8.0, imus=("0", "1"))
    out = _Out()
    loop = _loop(out, imus=("0", "1"), max_wait_s=max_wait_s)
    loop.take("cal", encode(_cal("0")), 0.0)
    for kind, m in msgs:
        if kind != "imu:1":  # its service publishes nothing before it is calibrated
            loop.take(kind, encode(m), m.t)
            loop.step(m.t, True)
        if m.t < 5.99:
            assert not out.poses, m.t
    assert bool(out.poses) is (max_wait_s is not None)
    assert _end(loop, 9.0, ("imu", "imu1", "encoder"))
    assert loop.left_out == ["1"]
    assert out.poses[0].t == 1.0 and out.poses[-1].t == 8.0
    assert sorted({p.t for p in out.poses}) == [m.t for k, m in msgs if k == "imu:0"]


def test_a_late_calibration_is_judged_by_its_stamp() -> None:
    """Waiting for certainty, the second IMU's calibration arriving after the first
    IMU's samples (its service was slower): stamped 2 s after the first's first sample
    it joins; stamped 6 s after, it is left out."""
    for late_s, joins in ((2.0, True), (6.0, False)):
        out = _Out()
        loop = _loop(out, imus=("0", "1"))
        loop.take("cal", encode(_cal("0")), 0.0)
        for kind, m in _stream(1.0, 8.0):
            loop.take(kind, encode(m), 0.0)
        assert loop.stage is None
        cal1 = msgspec.structs.replace(_cal("1"), t=1.0 + late_s)
        loop.take("cal", encode(cal1), 0.0)
        assert loop.stage is not None and (loop.left_out == []) is joins


def test_a_finite_run_ends_only_at_its_sources_done() -> None:
    """A pause is no end: a finite run ends once every source said it is done and its
    data stopped coming for END_QUIET_S."""
    out = _Out()
    loop = _loop(out)
    loop.take("cal", encode(_cal()), 0.0)
    for kind, m in _stream(0.0, 1.0):
        loop.take(kind, encode(m), m.t)
    assert not any(loop.step(now, True) for now in (1.0, 10.0, 20.0))
    loop.take("health", encode(StageHealth(t=0, service="imu", status="done")), 20.0)
    loop.take("health", encode(StageHealth(t=0, service="encoder", status="done")), 20.0)
    assert not loop.step(20.0 + END_QUIET_S - 0.01, True)
    assert loop.step(20.0 + END_QUIET_S + 0.01, True)
    assert loop.incomplete() is None and out.reports[-1][0] == "done"


def test_a_vanished_source_is_waited_for_and_named_when_it_stays_away() -> None:
    """The encoder's liveliness token goes (a router restart): back within the timeout,
    nothing is cut; away for good, its stream ends there and the run says so."""
    for back in (True, False):
        out = _Out()
        loop = _loop(out, source_timeout_s=30.0)
        loop.take("cal", encode(_cal()), 0.0)
        for kind, m in _stream(0.0, 1.0):
            loop.take(kind, encode(m), m.t)
        loop.take("gone", b"encoder", 1.0)
        assert not loop.step(30.9, True)
        if back:
            loop.take("alive", b"encoder", 30.5)
            loop.take("wheels", encode(_stream(1.0, 1.02)[-1][1]), 30.5)
        loop.take("health", encode(StageHealth(t=0, service="imu", status="done")), 31.0)
        loop.step(31.5, True)
        assert loop.step(32.0, True) is not back
        if back:
            assert loop.incomplete() is None
        else:
            why = loop.incomplete()
            assert why is not None and "wheels (its last data t=1.000)" in why, why


def test_in_a_finite_run_a_source_silent_past_the_timeout_is_gone() -> None:
    """No word of the encoder's token (the fusion subscribed after it went): its silence
    past the timeout ends its stream all the same, and the run says it is cut short."""
    out = _Out()
    loop = _loop(out, source_timeout_s=30.0)
    loop.take("cal", encode(_cal()), 0.0)
    for kind, m in _stream(0.0, 1.0):
        loop.take(kind, encode(m), m.t)
    loop.take("health", encode(StageHealth(t=0, service="imu", status="done")), 1.0)
    assert not loop.step(30.9, True)
    assert loop.step(31.1, True)
    why = loop.incomplete()
    assert why is not None and "wheels (its last data t=1.000)" in why, why


@pytest.mark.parametrize("unreachable", [0, 2])
def test_samples_lost_on_the_way_come_from_the_history(unreachable: int) -> None:
    """Half a second of the IMU stream lost (a router restart): the next sample's stamp
    skips, the source's history gives the missing ones, every stamp is fused and the
    estimate is the offline one. A history not reachable at first (its source still
    reconnecting) is asked again."""
    msgs = _stream()
    lost = [m for k, m in msgs if k == "imu:0" and 2.0 < m.t < 2.5]
    out = _Out(history=[encode(m) for m in lost], unreachable=unreachable)
    loop = _loop(out, max_wait_s=0.5)
    loop.take("cal", encode(_cal()), 0.0)
    for kind, m in msgs:
        if m not in lost:
            loop.take(kind, encode(m), m.t)
            loop.step(m.t, True)
    assert _end(loop, 5.0)
    assert loop.filled == len(lost) == 49 and out.fetches == 1 + unreachable
    # Filled at once, they go out in order; a second later, by a re-run, out of order.
    assert sorted({p.t for p in out.poses}) == [m.t for k, m in msgs if k == "imu:0"]
    offline, _ = _run(msgs, lambda k, m: m.t)
    assert abs(out.poses[-1].x - offline.poses[-1].x) < 1e-3


def test_a_bad_payload_is_counted_and_the_loop_goes_on() -> None:
    out = _Out()
    loop = _loop(out)
    loop.take("cal", encode(_cal()), 0.0)
    loop.take("imu:0", b"\x93not a sample", 0.0)
    loop.take("wheels", encode(_cal()), 0.0)  # the wrong message on the key
    loop.take("imu:9", encode(_stream(0.0, 0.0)[0][1]), 0.0)  # an IMU it does not fuse
    loop.take("health", encode(StageHealth(t=0, service="lidar", status="done")), 0.0)
    for kind, m in _stream(0.0, 1.0):
        loop.take(kind, encode(m), 0.0)
    assert _end(loop, 1.0)
    assert loop.rejected_decode == 3 and len(out.poses) == 101


def test_a_run_that_ends_before_any_calibration_says_so() -> None:
    out = _Out()
    loop = _loop(out)
    for kind, m in _stream(0.0, 1.0):
        loop.take(kind, encode(m), 0.0)
    with pytest.raises(CalibrationError, match="before any IMU calibration"):
        _end(loop, 1.0)


def test_a_silent_stream_degrades_the_health() -> None:
    """Live, the wheels stop: after a second without them the health says which."""
    out = _Out()
    loop = _loop(out, max_wait_s=0.5, exit_when_done=False)
    loop.take("cal", encode(_cal()), 0.0)
    for kind, m in _stream(0.0, 3.0):
        if kind != "wheels" or m.t < 1.0:
            loop.take(kind, encode(m), m.t)
            loop.step(m.t, True)
    status, err = out.reports[-1]
    assert status == "degraded" and err.startswith("no data from wheels for 2.0 s"), err


def test_live_arrivals_of_a_simulated_run_stay_on_the_offline_poses(tmp_path) -> None:
    """The service's loop, live settings (max_wait 0.5 s), fed a simulated run as its
    services publish it (IMU samples at their stamps, as the IMU stage gives them out,
    wheel readings at theirs): every stamp published, each within a centimetre of the
    offline replay's pose at that stamp, and the last one on it."""
    from chairodom.adapters.dataset import load_run
    from chairodom.adapters.sim import simulate
    from chairodom.services.encoder.stage import EncoderStage
    from chairodom.services.replay import geometry_of, imu_outputs, replay_run, wheel_odometry

    simulate(tmp_path / "run", route="figure-eight", seed=2)
    run = load_run(tmp_path / "run")
    offline = replay_run(run).fused
    samples, cals, _ = imu_outputs(run)
    events: list[tuple[float, int, str, msgspec.Struct]] = []
    announced = False
    for t, out, cal in zip(run.imu.data[:, 0].tolist(), samples, cals, strict=True):
        if cal is not None and not announced:
            events.append((t, 0, "cal", cal))
            announced = True
        events += [(t, 1, "imu:0", s) for s in out]
    events += [(w.t, 2, "wheels", w) for w in wheel_odometry(run, EncoderStage(geometry_of(run)))]
    events.sort(key=lambda e: e[:2])
    got = _Out()
    loop = _loop(got, max_wait_s=0.5)
    for now, _, kind, m in events:
        loop.take(kind, m, now)  # the Structs themselves: an in-process transport
        loop.step(now, True)
    assert _end(loop, events[-1][0] + 0.1)
    first: dict[float, FusedOdometry] = {}
    for p in got.poses:
        first.setdefault(p.t, p)
    assert sorted(first) == offline[:, 0].tolist()
    gaps = sorted(math.hypot(first[t].x - x, first[t].y - y) for t, x, y in offline[:, :3])
    assert gaps[int(0.99 * len(gaps))] < 0.01 and gaps[-1] < 0.02, gaps[-5:]
    last = got.poses[-1]
    assert math.hypot(last.x - offline[-1, 1], last.y - offline[-1, 2]) < 0.005


def test_live_a_finite_run_ends_at_its_last_imu_sample_as_offline() -> None:
    """A last wheel reading stamped just after the last IMU sample is released only when
    the IMU's stream ends (its source done, then quiet): by then the IMU has been silent
    by arrivals, and live took it for a gap to bridge, publishing one pose more than the
    offline replay (seen by the Wi-Fi test's recorder: 53,560 fused stamps for 53,559
    IMU samples). An ending stream is no gap: its stamps decide, as offline."""
    msgs = _stream(0.0, 2.0)
    last = msgs[-1][1]
    extra = msgspec.structs.replace(last, t=last.t + 0.001, dt=0.001, t_v=last.t + 0.0005)
    for max_wait_s in (None, 0.5):
        out = _Out()
        loop = _loop(out, max_wait_s=max_wait_s)
        loop.take("cal", encode(_cal()), 0.0)
        for kind, m in [*msgs, ("wheels", extra)]:
            loop.take(kind, encode(m), m.t)
            loop.step(m.t, True)
        assert _end(loop, 2.1)
        imu_t = {m.t for k, m in msgs if k == "imu:0"}
        assert {p.t for p in out.poses} == imu_t, (max_wait_s, max(p.t for p in out.poses))
