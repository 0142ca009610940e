"""How far the live pipeline in real time is from the offline replay of the same run.

For each run, ``chairodom up --source replay:DIR --speed S`` (default settings) on a
router of its own on loopback, recording the bus; each fused pose as published (the
first one per stamp: what a subscriber saw) is compared with the offline replay's pose
at the same stamp. Prints per run: poses published / offline, the final poses' distance
and the distance at p50 / p99 / max, over the whole run and over the drive only (from
the first offline pose that has moved 5 cm: the rest before it adds exact zeros).

    .venv/bin/python tests/support/live_vs_offline.py --speeds 1,2 \\
        DRIVE:grass-2024-7-29-14h8s51 DRIVE:grass-2024-7-29-14h4s53 sim:1 sim:2 sim:3

``DRIVE:NAME`` is a DRIVE Warthog log in ../shared; ``sim:SEED`` the simulated seed
rectangle, written to a temporary directory first.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from accuracy import WARTHOG
from live import chairodom, endpoint, free_port

from chairodom.adapters.dataset import load_run
from chairodom.adapters.recording import read_recording
from chairodom.adapters.sim import simulate
from chairodom.common.keys import Keys
from chairodom.common.messages import FusedOdometry, decode
from chairodom.services.replay import replay_run


def published(recording: Path) -> dict[float, tuple[float, float]]:
    """The first fused pose published per stamp, in the order the recorder got them."""
    out: dict[float, tuple[float, float]] = {}
    key = Keys().odom_fused()
    for _, k, payload in read_recording(recording):
        if k == key:
            f = decode(payload, FusedOdometry)
            out.setdefault(f.t, (f.x, f.y))
    return out


def at_stamps(offline: np.ndarray, poses: dict[float, tuple[float, float]]) -> np.ndarray:
    """Per offline row, the pose (x, y) published at its stamp (NaN where none was)."""
    return np.array([poses.get(t, (np.nan, np.nan)) for t in offline[:, 0]]).reshape(-1, 2)


def drive_start(offline: np.ndarray) -> int:
    """The first row whose offline pose has moved 5 cm (the row count if none has): the
    rest before it adds exact zeros."""
    moved = np.hypot(*(offline[:, 1:3] - offline[0, 1:3]).T) > 0.05
    return int(moved.argmax()) if moved.any() else len(offline)


def _stats(d: np.ndarray) -> str:
    if d.size == 0:
        return "none"
    p50, p99 = np.percentile(d, [50, 99]) * 100
    return f"p50 {p50:.2f} p99 {p99:.2f} max {d.max() * 100:.2f} cm"


def compare(run_dir: Path, speed: float, tmp: Path) -> str:
    offline = replay_run(load_run(run_dir)).fused
    rec = tmp / f"live-{run_dir.name}-{speed:g}.mcap"
    port = free_port()
    up = chairodom("up", "--listen", endpoint(port), "--source", f"replay:{run_dir}",
                   "--speed", repr(speed), "--record", str(rec))  # fmt: skip
    try:
        _, err = up.communicate(timeout=60 + 2 * (offline[-1, 0] - offline[0, 0]) / speed)
    except subprocess.TimeoutExpired:
        up.kill()
        return f"{run_dir.name} x{speed:g}: up timed out"
    if up.returncode != 0:
        return f"{run_dir.name} x{speed:g}: up exit {up.returncode}: {err.strip()[-300:]}"
    live = published(rec)
    t = offline[:, 0]
    d = np.hypot(*(at_stamps(offline, live) - offline[:, 1:3]).T)
    drive = drive_start(offline)
    n = int(np.isfinite(d).sum())
    return (
        f"{run_dir.name} x{speed:g}: published {n}/{len(t)} (+{len(live) - n} at other "
        f"stamps); final {d[-1] * 100:.2f} cm; all {_stats(d[np.isfinite(d)])}; drive "
        f"(from t+{t[min(drive, len(t) - 1)] - t[0]:.1f} s) "
        f"{_stats(d[drive:][np.isfinite(d[drive:])])}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="DRIVE:NAME or sim:SEED")
    ap.add_argument("--speeds", default="1,2")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="chairodom-live-") as t:
        tmp = Path(t)
        for spec in a.runs:
            kind, name = spec.split(":", 1)
            if kind == "sim":
                run_dir = tmp / f"sim-{name}"
                simulate(run_dir, route="seed-rectangle", seed=int(name))
            else:
                run_dir = WARTHOG / name
            for speed in (float(s) for s in a.speeds.split(",")):
                print(compare(run_dir, speed, tmp), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
