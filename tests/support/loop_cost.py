"""The fusion's own work per IMU sample, in process: the live ``FusionLoop`` (its
lookahead, default settings) fed a simulated 1 kHz run's calibrated samples and wheel
readings in the order they would arrive, without a bus, a clock or other processes.
The bus's and the machine's share of what ``chairodom bench latency`` measures is the
difference.

    .venv/bin/python tests/support/loop_cost.py 200 0.0105   # 200 Hz wheels, FIFO bursts
    .venv/bin/python tests/support/loop_cost.py 1000 0       # 1 kHz wheels, each alone
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from live_emulation import arrivals, feed

from chairodom.adapters.dataset import load_run
from chairodom.adapters.sim import simulate
from chairodom.common.messages import FusedOdometry, encode
from chairodom.services.fusion.loop import FusionLoop, LoopIO, LoopOptions
from chairodom.services.replay import replay_run


def main(wheel_hz: int, burst_s: float) -> str:
    run_dir = Path(tempfile.mkdtemp(prefix="chairodom-loop-cost-")) / "run"
    simulate(run_dir, route="long", seed=1, imu_rate_hz=1000, wheel_rate_hz=wheel_hz,
             duration_s=40)  # fmt: skip
    msgs: list[tuple[str, Any]] = []
    res = replay_run(load_run(run_dir), sink=lambda k, m: msgs.append((k, m)))
    order = arrivals(msgs, burst_s, encoded=True)
    out: list[bytes] = []

    def publish(o: FusedOdometry) -> None:
        out.append(encode(o))

    loop = FusionLoop(LoopOptions(max_wait_s=0.5), LoopIO(publish=publish), [res.calibration])
    n_imu = sum(1 for k, _ in msgs if k == "imu")
    t0 = time.process_time()
    feed(loop, order)
    cpu = time.process_time() - t0
    return (
        f"{n_imu} IMU samples, {len(order) - n_imu} wheel readings, {len(out)} published: "
        f"{1e6 * cpu / n_imu:.0f} us per IMU sample = {1e5 * cpu / n_imu:.1f} % of a core at 1 kHz"
    )


if __name__ == "__main__":
    print(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200,
               float(sys.argv[2]) if len(sys.argv) > 2 else 0.0105))  # fmt: skip
