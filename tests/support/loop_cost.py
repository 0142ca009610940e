"""The fusion's own work per IMU sample, in process: the live ``FusionLoop`` (its
lookahead, default settings) fed a simulated 1 kHz run's calibrated samples and wheel
readings in the order they would arrive, without a bus or other processes. The bus's and
the machine's share of what ``chairodom bench latency`` measures is the difference.

``--paced`` feeds the same inputs a second time at their real pace (sleeping until each
arrival, as the fusion service waits for its inbox; ``--spin``: waiting in a busy loop
instead) and prints both, with the time spent in the loop itself: on this machine the
same work takes about twice as long when it comes in pieces with idle time between them,
which is most of the gap to the live figure.

``--profile`` splits the time back to back by part (cProfile's own time of each
function, C functions' given to the module that called them; the shares are of the
profiled run, scaled to the unprofiled time per sample).

    .venv/bin/python tests/support/loop_cost.py 200 0.0105 [--paced [--spin]]  # FIFO, 200 Hz
    .venv/bin/python tests/support/loop_cost.py 1000 0 [--paced] [--profile]    # 1 kHz wheels
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path
from typing import Any

from live_emulation import arrivals, feed

from chairodom.adapters.dataset import load_run
from chairodom.adapters.sim import simulate
from chairodom.common.messages import FusedOdometry, ImuCalibration, encode
from chairodom.services.fusion.loop import FusionLoop, LoopIO, LoopOptions
from chairodom.services.replay import replay_run


def _loop(cal: ImuCalibration, out: list[bytes]) -> FusionLoop:
    def publish(o: FusedOdometry) -> None:
        out.append(encode(o))

    return FusionLoop(LoopOptions(max_wait_s=0.5), LoopIO(publish=publish), [cal])


def _paced(
    loop: FusionLoop, order: list[tuple[float, str, Any]], spin: bool
) -> tuple[float, float, float]:
    """``feed`` at the inputs' own pace: (CPU s, wall s, s spent in the loop's calls)."""
    wall0, t0, cpu0 = time.monotonic(), order[0][0], time.process_time()
    i, work = 0, 0.0
    while i < len(order):
        now = order[i][0]
        due = wall0 + now - t0
        while spin and time.monotonic() < due:
            pass
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        a = time.perf_counter()
        while i < len(order) and order[i][0] == now:
            loop.take(order[i][1], order[i][2], now)
            i += 1
        loop.step(now, True)
        work += time.perf_counter() - a
    return time.process_time() - cpu0, time.monotonic() - wall0, work


# The parts of a sample's work, by the module its time is spent in.
PARTS = {
    "common/ekf.py": "EKF (prediction, updates)",
    "common/tilt.py": "tilt filter",
    "common/stationary.py": "rest detector",
    "common/wheel_model.py": "slip monitor (wheel model)",
    "common/fusion.py": "engine (its inputs, slip check, output)",
    "common/lookahead.py": "lookahead (poses at once)",
    "common/time_merge.py": "time merge",
    "common/validate.py": "input checks",
    "common/messages.py": "decoding",
    "services/fusion/loop.py": "loop (stream policy)",
    "services/fusion/stage.py": "stage (checks, NaN guard)",
    "common/late_inputs.py": "stage (late-input copies)",
    "common/imu_array.py": "stage (IMU array)",
    "services/stage.py": "stage (counts)",
    "tests/support/loop_cost.py": "publishing (encoding)",
    "tests/support/live_emulation.py": "feeding (the shell's part)",
}


def _part(path: str) -> str:
    return next((v for k, v in PARTS.items() if path.endswith(k)), "other")


def _profile(
    cal: ImuCalibration, order: list[tuple[float, str, Any]], per_sample_us: float
) -> list[str]:
    """The time back to back by part, us per IMU sample."""
    prof = cProfile.Profile()
    loop = _loop(cal, [])
    prof.runcall(feed, loop, order)
    stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
    parts: dict[str, float] = {}
    for (path, _, _), (_, _, own, _, callers) in stats.items():
        if path != "~":
            parts[_part(path)] = parts.get(_part(path), 0.0) + own
            continue
        called = sum(c[2] for c in callers.values()) or 1.0  # a C function: by its callers
        for (cpath, _, _), c in callers.items():
            parts[_part(cpath)] = parts.get(_part(cpath), 0.0) + own * c[2] / called
    total = sum(parts.values())
    return [f"  {name:40s} {per_sample_us * t / total:5.1f} us  {100 * t / total:4.1f} %"
            for name, t in sorted(parts.items(), key=lambda kv: -kv[1])]  # fmt: skip


def main(
    wheel_hz: int, burst_s: float, paced: bool = False, spin: bool = False, profile: bool = False
) -> str:
    run_dir = Path(tempfile.mkdtemp(prefix="chairodom-loop-cost-")) / "run"
    simulate(run_dir, route="long", seed=1, imu_rate_hz=1000, wheel_rate_hz=wheel_hz,
             duration_s=40)  # fmt: skip
    msgs: list[tuple[str, Any]] = []
    res = replay_run(load_run(run_dir), sink=lambda k, m: msgs.append((k, m)))
    order = arrivals(msgs, burst_s, encoded=True)
    out: list[bytes] = []
    loop = _loop(res.calibration, out)
    n_imu = sum(1 for k, _ in msgs if k == "imu")
    t0 = time.process_time()
    feed(loop, order)
    cpu = time.process_time() - t0
    lines = [
        f"{n_imu} IMU samples, {len(order) - n_imu} wheel readings, {len(out)} published: "
        f"{1e6 * cpu / n_imu:.0f} us per IMU sample = {1e5 * cpu / n_imu:.1f} % of a core at 1 kHz"
    ]
    if profile:
        lines.append("by part, back to back (us per IMU sample, share):")
        lines += _profile(res.calibration, order, 1e6 * cpu / n_imu)
    if paced:
        again: list[bytes] = []
        cpu_p, wall, work = _paced(_loop(res.calibration, again), order, spin)
        same = "the same poses" if again == out else "OTHER POSES than back to back"
        how = "waiting in a busy loop" if spin else "sleeping between arrivals"
        lines.append(
            f"paced in real time ({wall:.0f} s, {how}): CPU {1e6 * cpu_p / n_imu:.0f} us per "
            f"IMU sample = {100 * cpu_p / wall:.1f} % of a core; in the loop's calls "
            f"{1e6 * work / n_imu:.0f} us per sample, {work / cpu:.2f}x the time back to back "
            f"({same})"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("wheel_hz", type=int, nargs="?", default=200)
    ap.add_argument("burst_s", type=float, nargs="?", default=0.0105, help="IMU FIFO read period")
    ap.add_argument("--paced", action="store_true", help="also fed at the real pace")
    ap.add_argument("--spin", action="store_true", help="paced: wait by spinning, not sleeping")
    ap.add_argument("--profile", action="store_true", help="the time by part")
    a = ap.parse_args()
    print(main(a.wheel_hz, a.burst_s, a.paced, a.spin, a.profile))
