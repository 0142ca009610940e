"""The offline commands: a run on disk replayed, scored, simulated, converted; benchmarks."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .options import Add

__all__ = ["register"]


def register(add: Add) -> None:
    """This group's commands, in the order ``chairodom --help`` lists them."""
    from chairodom.adapters.sim import PROFILES, ROUTES
    from chairodom.adapters.sim.routes import STARTS
    from chairodom.adapters.sim.terrain import TERRAINS

    sp = add("replay", _replay, "Replay a recorded run offline through the estimators.")
    sp.add_argument(
        "dataset", metavar="DATASET_DIR", help="run directory (dataset format) or its MCAP"
    )
    sp.add_argument("--out", required=True, metavar="OUT_DIR", help="where to write odom CSVs")
    sp.add_argument("--calibration", metavar="FILE", help="stored IMU calibration (JSON)")

    sp = add("evaluate", _evaluate, "Replay a run and compare every estimator with ground truth.")
    sp.add_argument(
        "dataset", metavar="DATASET_DIR", help="run directory (dataset format) or its MCAP"
    )
    sp.add_argument("--out", metavar="DIR", help="also write the replay outputs here")
    sp.add_argument("--plot", metavar="FILE.png", help="draw the trajectories")
    sp.add_argument("--tum", metavar="DIR", help="write TUM trajectory files for evo here")
    sp.add_argument("--json", action="store_true", help="print one JSON object instead")
    sp.add_argument("--calibration", metavar="FILE", help="stored IMU calibration (JSON)")

    sp = add("simulate", _simulate, "Simulate a wheelchair run into a dataset directory.")
    sp.add_argument("out", metavar="OUT_DIR")
    sp.add_argument("--route", choices=ROUTES, default="seed-rectangle")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--profile", choices=PROFILES, default="typical", help="sensor error sizes")
    sp.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ")
    sp.add_argument("--wheel-rate", type=float, default=50.0, metavar="HZ")
    sp.add_argument("--duration", type=float, metavar="S", help="run length (route 'long')")
    sp.add_argument(
        "--mount-tilt-deg",
        type=float,
        metavar="DEG",
        help="tilt every IMU exactly this far from level, 0..90 (default: random within 30)",
    )
    sp.add_argument(
        "--imus",
        type=int,
        choices=range(1, 5),
        default=1,
        metavar="N",
        help="IMUs on the chair, 1..4 (imu.csv, then imu-1.csv ...)",
    )
    sp.add_argument("--terrain", choices=TERRAINS, default="flat", help="floor under the route")
    sp.add_argument(
        "--vibration",
        type=float,
        default=0.0,
        metavar="M_S2",
        help="frame vibration: rms specific force at 0.6 m/s, 0..5 (default 0: off)",
    )
    sp.add_argument(
        "--vibration-band", metavar="LO,HI", help="its frequency band in Hz (default 1,8)"
    )
    sp.add_argument(
        "--start",
        choices=STARTS,
        default="rest",
        help="rest (as usual), turn (first an in-place turn) or moving (recorded at speed)",
    )
    sp.add_argument(
        "--accel",
        type=float,
        metavar="M_S2",
        help="cruise acceleration of straights and paths, 0.05..0.5 (default 0.4)",
    )

    sp = add("export", _export, "Turn a bus recording (MCAP) into a dataset directory.")
    sp.add_argument("recording", type=Path, metavar="REC")
    sp.add_argument("out", type=Path, metavar="OUT_DIR")
    sp.add_argument("--meta", type=Path, help="the chair's meta.json (default: the attached one)")
    sp.add_argument("--chair", default="chair0")
    sp.add_argument("--imu", default=None, help="only this IMU (default: every one recorded)")

    sp = add("import", _import, "Turn a dataset directory into an MCAP recording.")
    sp.add_argument("dataset", type=Path, metavar="DATASET_DIR")
    sp.add_argument("out", type=Path, metavar="OUT.mcap")
    sp.add_argument("--chair", default="chair0")

    sp = add("rosbag", _rosbag, "Turn a bus recording into a ROS 2 bag (MCAP, CDR).")
    sp.add_argument("recording", type=Path, metavar="REC")
    sp.add_argument("out", type=Path, metavar="OUT_DIR")
    sp.add_argument("--chair", default="chair0")
    sp.add_argument("--imu", default="0", help="the IMU whose samples go on /imu/data")

    sp = add("bench", _bench, "Measure replay throughput, or live latency and CPU over the bus.")
    sp.add_argument("what", choices=["replay", "latency"])
    sp.add_argument("--minutes", type=float, default=10.0, help="replay: simulated run length")
    sp.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument(
        "--rates",
        type=float,
        nargs="+",
        default=[100.0, 1000.0],
        metavar="HZ",
        help="latency: sensor rates to measure",
    )
    sp.add_argument("--seconds", type=float, default=20.0, help="latency: per setup")
    sp.add_argument(
        "--no-hardware",
        dest="hardware",
        action="store_false",
        help="latency: leave out the chair's own 1 kHz setup (IMU FIFO, 200 Hz encoder board)",
    )


def _replay(args: argparse.Namespace) -> int:
    from chairodom.adapters.calibration_store import load_calibration
    from chairodom.adapters.convert import open_run
    from chairodom.services.replay import replay_run, write_outputs

    with open_run(args.dataset) as run:
        cal = load_calibration(args.calibration) if args.calibration else None
        result = replay_run(run, cal, progress=True)
    write_outputs(result, args.out)
    dropped = result.counts["dropped_rows"]
    note = f", dropped rows {dropped}" if dropped else ""
    print(f"replayed {run.meta.name}: {len(result.fused)} fused poses -> {args.out}{note}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from chairodom.adapters.calibration_store import load_calibration
    from chairodom.adapters.convert import open_run
    from chairodom.evaluate import (
        ESTIMATORS,
        evaluate_replay,
        format_table,
        plot_trajectories,
        write_tum,
    )
    from chairodom.services.replay import replay_run, write_outputs

    with open_run(args.dataset) as run:
        cal = load_calibration(args.calibration) if args.calibration else None
        result = replay_run(run, cal, progress=not args.json)
        ev = evaluate_replay(run, result)
        if args.out:
            write_outputs(result, args.out)
            evaluation = json.dumps(ev.as_dict(), indent=2) + "\n"
            (Path(args.out) / "evaluation.json").write_text(evaluation)
        if args.plot:
            plot_trajectories(run, result, ev, args.plot)
        if args.tum:
            estimates = {name: getattr(result, attr) for name, attr in ESTIMATORS}
            assert run.truth is not None
            write_tum(run.truth.data, estimates, args.tum)
    print(json.dumps(ev.as_dict()) if args.json else format_table(ev))
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from chairodom.adapters.sim import simulate
    from chairodom.adapters.sim.vibration import DEFAULT_BAND_HZ, parse_band

    band = DEFAULT_BAND_HZ if args.vibration_band is None else parse_band(args.vibration_band)
    r = simulate(
        args.out,
        route=args.route,
        seed=args.seed,
        imu_rate_hz=args.imu_rate,
        wheel_rate_hz=args.wheel_rate,
        duration_s=args.duration,
        profile=args.profile,
        mount_tilt_deg=args.mount_tilt_deg,
        imu_count=args.imus,
        terrain=args.terrain,
        vibration_m_s2=args.vibration,
        vibration_band_hz=band,
        start=args.start,
        accel_m_s2=args.accel,
    )
    floor = "" if args.terrain == "flat" else f", {args.terrain} floor"
    start = "" if args.start == "rest" else f", {args.start} start"
    shake = f", vibration {args.vibration:g} m/s^2" if args.vibration else ""
    imus = f" (IMU 0 of {args.imus})" if args.imus > 1 else ""
    print(
        f"simulated {args.route} (seed {args.seed}{floor}{start}{shake}): {r.duration_s:.1f} s, "
        f"{r.n_imu} IMU{imus} and {r.n_wheels} wheel rows -> {r.path}"
    )
    return 0


def _export(args: argparse.Namespace) -> int:
    from chairodom.adapters.convert import export_recording
    from chairodom.common.keys import Keys

    out = export_recording(args.recording, args.meta, args.out, Keys(args.chair), args.imu)
    print(f"exported {args.recording} -> {out}")
    return 0


def _import(args: argparse.Namespace) -> int:
    from chairodom.adapters.convert import import_run
    from chairodom.common.keys import Keys

    out = import_run(args.dataset, args.out, Keys(args.chair))
    print(f"imported {args.dataset} -> {out}")
    return 0


def _rosbag(args: argparse.Namespace) -> int:
    from chairodom.common.keys import Keys
    from chairodom.ros2bag import export_ros2_bag

    counts = export_ros2_bag(args.recording, args.out, Keys(args.chair), args.imu)
    print(f"{args.out}: " + ", ".join(f"{n} on {topic}" for topic, n in counts.items()))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.what == "latency":
        from chairodom.bench_latency import bench_latency

        print(
            bench_latency(rates_hz=tuple(args.rates), seconds=args.seconds, hardware=args.hardware)
        )
        return 0
    from chairodom.bench_replay import bench_replay

    print(bench_replay(minutes=args.minutes, imu_rate_hz=args.imu_rate, seed=args.seed))
    return 0
