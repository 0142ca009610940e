"""The accuracy report of issue 5: a scenario matrix on the simulator, the DRIVE Warthog runs.

    .venv/bin/python tests/acceptance.py [sim] [warthog] [--seeds 1,2,3]

Per run: fused and plain-gyrodometry APE (tests/baseline.py, no chairodom code),
their ratio, the end-error reduction against wheels-only odometry, and the
share of fused poses whose reported 2-sigma position ellipse holds the truth;
on the Warthog runs also the effective track width the fusion learnt online
against the one a batch least-squares fit over the whole run finds
(``chairodom calibrate wheels``' fit). Summaries at the end of each table.
"""

from __future__ import annotations

import math
import statistics
import sys
import tempfile
from pathlib import Path

from accuracy import WARTHOG, WARTHOG_RUNS, Scores, score

from chairodom.calibrate import _wheel_data_from_run
from chairodom.common.wheel_calibration import fit_wheel_geometry
from chairodom.sim import simulate

# (name, simulate() keywords): heavy slip, arcs, tilted mounts, 10-minute runs, 400 Hz, slopes.
SCENARIOS: list[tuple[str, dict]] = [
    ("rectangle slippery", dict(route="seed-rectangle", profile="slippery")),
    ("figure-eight slippery", dict(route="figure-eight", profile="slippery")),
    ("slalom slippery", dict(route="slalom", profile="slippery")),
    ("long slippery 10 min", dict(route="long", profile="slippery", duration_s=600)),
    ("long typical 10 min", dict(route="long", profile="typical", duration_s=600)),
    ("long 400 Hz 10 min", dict(route="long", profile="typical", duration_s=600, imu_rate_hz=400)),
    ("figure-eight 400 Hz", dict(route="figure-eight", profile="typical", imu_rate_hz=400)),
    ("rectangle mount 35 deg", dict(route="seed-rectangle", profile="typical", mount_tilt_deg=35)),
    ("figure-eight mount 35 deg", dict(route="figure-eight", profile="typical", mount_tilt_deg=35)),
    ("rectangle ramp", dict(route="seed-rectangle", profile="typical", terrain="ramp")),
    ("figure-eight hilly", dict(route="figure-eight", profile="typical", terrain="hilly")),
]


def _row(s: Scores, extra: str = "") -> str:
    return (
        f"{s.name:34} fused {s.fused_ape:6.3f} gyro {s.gyro_ape:6.3f} ratio {s.ape_ratio:5.3f} | "
        f"end {s.fused_end:6.3f} wheels {s.wheels_end:6.2f} -{s.end_reduction_pct:5.1f} % | "
        f"2-sigma {100 * s.within_2sigma:5.1f} %{extra}"
    )


def sim_matrix(seeds: list[int]) -> list[Scores]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, kw in SCENARIOS:
            for seed in seeds:
                d = Path(tmp) / f"{name.replace(' ', '-')}-{seed}"
                simulate(d, seed=seed, **kw)
                s = score(d, f"{name} s{seed}")
                out.append(s)
                print(_row(s), flush=True)
    ratios = [s.ape_ratio for s in out]
    reds = [s.end_reduction_pct for s in out]
    print(
        f"SIM {len(out)} runs: median APE ratio {statistics.median(ratios):.3f} (target <= 0.8), "
        f"end reduction >= 95 % on {sum(r >= 95 for r in reds)}/{len(out)} "
        f"(median {statistics.median(reds):.1f} %), 2-sigma containment mean "
        f"{100 * statistics.mean(s.within_2sigma for s in out):.1f} % (median "
        f"{100 * statistics.median(s.within_2sigma for s in out):.1f} %)"
    )
    return out


def batch_track_m(run_dir: Path) -> float:
    """The track width that best explains the gyro over the whole run (least squares;
    the excitation the guided wheel calibration insists on is relaxed: these runs
    were not driven for it)."""
    t_w, phi_l, phi_r, t_g, rate, r_nom = _wheel_data_from_run(run_dir)
    fit = fit_wheel_geometry(
        t_w, phi_l, phi_r, t_g, rate, r_nom, min_turn_rad=math.pi, min_straight_m=0.5
    )
    return fit.track_width_m


def warthog() -> list[tuple[Scores, float]]:
    out = []
    for name in WARTHOG_RUNS:
        s = score(WARTHOG / name, name)
        b = batch_track_m(WARTHOG / name)
        rel = s.track_learned_m / b - 1.0 if s.track_learned_m else float("nan")
        out.append((s, rel))
        track = f" | track {s.track_learned_m:.3f} m vs batch {b:.3f} m ({100 * rel:+.1f} %)"
        print(_row(s, track), flush=True)
    ratios = [s.ape_ratio for s, _ in out]
    rels = [abs(r) for _, r in out]
    print(
        f"WARTHOG {len(out)} runs: median APE ratio {statistics.median(ratios):.3f} "
        "(target <= 0.9), "
        f"max {max(ratios):.3f} (target <= 1.1); learnt track within 10 % of the batch fit on "
        f"{sum(r <= 0.10 for r in rels)}/{len(out)} (worst {100 * max(rels):.1f} %)"
    )
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    seeds = [1, 2, 3]
    if "--seeds" in args:
        seeds = [int(x) for x in args[args.index("--seeds") + 1].split(",")]
    parts = [a for a in args if a in ("sim", "warthog")] or ["sim", "warthog"]
    if "sim" in parts:
        sim_matrix(seeds)
    if "warthog" in parts:
        if WARTHOG.is_dir():
            warthog()
        else:
            print(f"no DRIVE Warthog data at {WARTHOG}: skipped")
