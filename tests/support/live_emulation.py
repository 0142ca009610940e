"""The live fusion emulated in process, deterministically: the offline replay's calibrated
samples and wheel readings fed to the live ``FusionLoop`` (default settings: the
lookahead, ``max_wait_s`` 0.5) in the order a replay at ``--speed 1`` delivers them, each
at its own stamp. Its published poses against the offline replay's at the same stamp
reproduce ``live_vs_offline.py`` to about 0.2 cm in seconds instead of minutes: the
bench for trying lookahead changes.

    .venv/bin/python tests/support/live_emulation.py grass-2024-7-29-14h4s53 [--worst 8]

``--truth 0.2`` also scores both against the run's ground truth where it matters here,
locally: the distance travelled over the last 0.2 s (about the wheels' latency on DRIVE)
by the live pose (from the offline pose that long before) and by the offline one, each
against the truth's, over the windows in which the truth moved more than 2 cm.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from accuracy import WARTHOG
from live_vs_offline import at_stamps, drive_start

from chairodom.adapters.dataset import load_run
from chairodom.common.messages import FusedOdometry, encode
from chairodom.services.fusion.loop import FusionLoop, LoopIO, LoopOptions
from chairodom.services.replay import FUSED_COLUMNS, replay_run


def arrivals(
    msgs: list[tuple[str, Any]], burst_s: float = 0.0, encoded: bool = False
) -> list[tuple[float, str, Any]]:
    """``(now, stream, payload)`` of a replay's IMU samples and wheel readings in the order
    a live run delivers them: each at its stamp (``burst_s``: the IMU's in FIFO reads that
    often), ties IMU first; ``encoded``: as bytes, as the bus carries them."""
    out = []
    for kind, m in msgs:
        if kind == "fused":
            continue
        imu = kind == "imu"
        now = math.ceil(m.t / burst_s) * burst_s if imu and burst_s else m.t
        out.append((now, not imu, "imu:0" if imu else "wheels", encode(m) if encoded else m))
    out.sort(key=lambda e: e[:2])
    return [(now, stream, p) for now, _, stream, p in out]


def feed(loop: FusionLoop, order: list[tuple[float, str, Any]]) -> None:
    """The inputs into the loop, one step after everything that arrived at once."""
    i = 0
    while i < len(order):
        now = order[i][0]
        while i < len(order) and order[i][0] == now:
            loop.take(order[i][1], order[i][2], now)
            i += 1
        loop.step(now, True)


def emulate(run_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The offline fused rows; per row the first pose (x, y) the live loop published at
    its stamp (NaN where none was), and its distance (m) from the offline one."""
    msgs: list[tuple[str, Any]] = []
    res = replay_run(load_run(run_dir), sink=lambda k, m: msgs.append((k, m)))
    published: dict[float, tuple[float, float]] = {}

    def publish(o: FusedOdometry) -> None:
        published.setdefault(o.t, (o.x, o.y))

    loop = FusionLoop(LoopOptions(max_wait_s=0.5), LoopIO(publish=publish), [res.calibration])
    feed(loop, arrivals(msgs))
    off = res.fused
    live = at_stamps(off, published)
    return off, live, np.hypot(*(live - off[:, 1:3]).T)


def against_truth(run_dir: Path, off: np.ndarray, live: np.ndarray, window_s: float) -> str:
    """The distance travelled over ``window_s`` by the live and the offline poses, each
    against the ground truth's (p50/p95/p99 of the difference, cm)."""
    gt = load_run(run_dir).truth
    if gt is None:
        return "  no ground truth"
    t = off[:, 0]
    n = max(1, round(window_s / float(np.median(np.diff(t)))))
    gx, gy = (np.interp(t, gt.col("t"), gt.col(k)) for k in ("x", "y"))
    truth = np.hypot(gx[n:] - gx[:-n], gy[n:] - gy[:-n])
    offline = np.hypot(*(off[n:, 1:3] - off[:-n, 1:3]).T)
    ahead = np.hypot(*(live[n:] - off[:-n, 1:3]).T)
    use = (truth > 0.02) & np.isfinite(ahead)
    p = (50, 95, 99)
    e_off, e_live = (np.percentile(np.abs(x[use] - truth[use]), p) * 100 for x in (offline, ahead))
    return (
        f"  over {n * float(np.median(np.diff(t))):.2f} s windows ({int(use.sum())} moving), "
        f"distance travelled against the truth's, p50/p95/p99 cm: offline "
        f"{'/'.join(f'{v:.2f}' for v in e_off)}, live {'/'.join(f'{v:.2f}' for v in e_live)}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="DRIVE Warthog log names, or dataset directories")
    ap.add_argument("--worst", type=int, default=0, help="list the N worst moments")
    ap.add_argument("--truth", type=float, metavar="S", help="score against ground truth")
    a = ap.parse_args()
    col = FUSED_COLUMNS.index
    for name in a.runs:
        run_dir = Path(name) if Path(name).is_dir() else WARTHOG / name
        off, live, d = emulate(run_dir)
        drive = d[drive_start(off) :]
        p = np.nanpercentile
        print(f"{run_dir.name}: published {int(np.isfinite(d).sum())}/{len(d)}; all p50 "
              f"{p(d, 50) * 100:.2f} p99 {p(d, 99) * 100:.2f} cm; drive p99 "
              f"{p(drive, 99) * 100 if drive.size else math.nan:.2f} max "
              f"{np.nanmax(d) * 100:.2f} cm")  # fmt: skip
        for i in sorted(np.argsort(-np.nan_to_num(d))[: a.worst]):
            r = off[i]
            print(f"  t+{r[0] - off[0, 0]:7.2f} s  {d[i] * 100:5.2f} cm  vx {r[col('vx')]:5.2f} "
                  f"wz {r[col('wz')]:5.2f} stationary {int(r[col('stationary')])} "
                  f"slip {int(r[col('slip')])}")  # fmt: skip
        if a.truth:
            print(against_truth(run_dir, off, live, a.truth))
    return 0


if __name__ == "__main__":
    sys.exit(main())
