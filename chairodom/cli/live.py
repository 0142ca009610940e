"""The live commands: the router, the services, the supervisor, the recorder and viewers."""

from __future__ import annotations

import argparse
from pathlib import Path

from chairodom.common.errors import ChairodomError

from .options import (
    DEFAULT_LISTEN,
    Add,
    bus_args,
    bus_options,
    config_arg,
    full_rate_arg,
    source_args,
    source_options,
)

__all__ = ["register"]


def register(add: Add) -> None:
    """This group's commands, in the order ``chairodom --help`` lists them."""
    from chairodom.adapters.sim import ROUTES

    sp = add("router", _router, "Run a Zenoh router (multicast scouting off).")
    sp.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        default=None,
        help=f"default {DEFAULT_LISTEN} (with --config: the file's)",
    )
    config_arg(sp, "CHAIRODOM_ROUTER_CONFIG", "Zenoh router configuration, e.g. the secure "
               "one of chairodom secure init")  # fmt: skip

    sp = add("imu", _imu, "IMU service: source -> sensors/imu/*, calibrated -> imu/*.")
    bus_args(sp)
    source_args(sp)
    sp.add_argument("--imu", default="0", help="IMU id (several IMUs allowed)")
    sp.add_argument(
        "--calibration", type=Path, metavar="FILE", help="stored (default: calibrate itself)"
    )
    sp.add_argument(
        "--save-calibration",
        type=Path,
        metavar="FILE",
        help="store what it learns of itself (once the mounting yaw is known) for --calibration",
    )
    hw = sp.add_argument_group(
        "i2c source (alias mpu9250): an MPU-9250/9255/6500/6050, ICM-20948 or ICM-42688-P, "
        "found by its WHO_AM_I"
    )
    hw.add_argument("--i2c-bus", "--bus", type=int, default=1, metavar="N", help="/dev/i2c-N")
    hw.add_argument("--address", default="0x68", help="0x68 (AD0 low) or 0x69")
    hw.add_argument(
        "--rate",
        type=float,
        default=100.0,
        metavar="HZ",
        help="output data rate: MPU 1 kHz/(1+N), ICM-20948 1.1 kHz/(1+N), "
        "ICM-42688-P 12.5, 25, 50, 100, 200, 500 or 1000",
    )
    hw.add_argument(
        "--dlpf", type=float, metavar="HZ", help="low-pass bandwidth (default: below rate/2)"
    )
    hw.add_argument(
        "--gyro-fs", type=float, default=500, metavar="DPS", help="250..2000 (42688: 15.625..)"
    )
    hw.add_argument("--accel-fs", type=float, default=4, metavar="G", help="2, 4, 8 or 16")
    hw.add_argument(
        "--fifo",
        action="store_true",
        help="read through the FIFO (for 1 kHz); sim: the samples in the bursts it gives",
    )

    sp = add("encoder", _encoder, "Encoder service: source -> sensors/wheels, -> odom/wheels.")
    bus_args(sp)
    source_args(sp)
    sp.add_argument("--meta", type=Path, metavar="FILE", help="meta.json with the geometry")
    hw = sp.add_argument_group("serial source (the encoder board, firmware/encoder_board)")
    hw.add_argument("--port", default="/dev/ttyACM0", help="prefer a /dev/serial/by-id/ path")
    hw.add_argument("--baud", type=int, default=115200)
    hw = sp.add_argument_group("gpio source (quadrature decoded on this computer)")
    hw.add_argument("--chip", default="/dev/gpiochip0")
    hw.add_argument("--lines", default="17,27,22,23", help="left A,left B,right A,right B")
    hw.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="report rate")
    hw.add_argument("--debounce-us", type=float, default=0.0, metavar="US")
    hw.add_argument("--pull-up", action="store_true", help="for open-collector outputs")

    sp = add("fusion", _fusion, "Fusion service: imu/* + odom/wheels -> odom/fused.")
    bus_args(sp)
    sp.add_argument("--imu", default="0", help="IMU ids to fuse, comma-separated (first: output)")
    sp.add_argument("--calibration", type=Path, metavar="FILE", action="append", help="one per IMU")
    sp.add_argument(
        "--max-wait",
        default="500",
        metavar="MS",
        help="how long the filter waits for the other streams, beyond the wheels' latency "
        "(poses go out at once regardless); none: until they come, poses exact only",
    )
    sp.add_argument("--exit-when-done", action="store_true", help="exit when both sources end")
    sp.add_argument(
        "--source-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="how long a source that vanished is waited for before its stream counts as cut "
        "short (a finite run then fails)",
    )
    sp.add_argument(
        "--state",
        type=Path,
        metavar="FILE",
        help="checkpoint of the estimate (each second); a restart resumes from it",
    )

    sp = add("up", _up, "Start router and services as processes and supervise them.")
    bus_args(sp)
    sp.set_defaults(connect=None)
    sp.add_argument("--listen", default=DEFAULT_LISTEN, metavar="ENDPOINT")
    sp.add_argument(
        "--secure",
        type=Path,
        metavar="DIR",
        help="run in secure mode with the files of chairodom secure init DIR",
    )
    sp.add_argument(
        "--state",
        type=Path,
        metavar="FILE",
        help="the fusion's checkpoint: restarted, it resumes from the last estimate",
    )
    sp.add_argument("--source", default="sim", help="sim or replay:DATASET_DIR")
    sp.add_argument("--speed", type=float, default=1.0)
    sp.add_argument("--calibration", type=Path, metavar="FILE")
    sp.add_argument("--record", type=Path, metavar="FILE", help="record the bus meanwhile")
    sp.add_argument("--laps", type=int, default=1, help="simulated laps (0: forever)")
    sp.add_argument("--sim-route", choices=ROUTES, default="seed-rectangle")
    sp.add_argument("--sim-seed", type=int, default=1)
    sp.add_argument("--imu-rate", type=float, default=100.0, metavar="HZ", help="simulated IMU")
    sp.add_argument("--wheel-rate", type=float, default=50.0, metavar="HZ", help="simulated wheels")
    sp.add_argument(
        "--fifo",
        action="store_true",
        help="the simulated IMU's samples in FIFO bursts, as the I2C driver with --fifo reads",
    )
    sp.add_argument(
        "--evaluate",
        action="store_true",
        help="end with the evaluation table of the live run (needs --record)",
    )

    sp = add("record", _record, "Record the chair's bus to an MCAP file (Foxglove opens it).")
    bus_args(sp)
    sp.add_argument("out", type=Path, metavar="OUT")

    sp = add("play", _play, "Publish a recording again, on its keys.")
    bus_args(sp)
    sp.add_argument("file", type=Path, metavar="FILE")
    sp.add_argument("--speed", type=float, default=1.0, help="0: as fast as possible")

    sp = add("watch", _watch, "Print the live fused pose (what the laptop runs).")
    bus_args(sp)
    sp.add_argument("--json", action="store_true", help="one JSON object per message")
    full_rate_arg(sp)

    sp = add("view", _view, "Serve the live trajectory as a web page (what the laptop opens).")
    bus_args(sp)
    sp.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: the Wi-Fi)")
    sp.add_argument("--port", type=int, default=8765, help="HTTP port (0: any free one)")
    full_rate_arg(sp)

    sp = add("foxglove", _foxglove, "Serve the live bus to Foxglove (a WebSocket server).")
    bus_args(sp)
    sp.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: the Wi-Fi)")
    sp.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one)")
    full_rate_arg(sp)


def _router(args: argparse.Namespace) -> int:
    from chairodom.services.router import run_router

    listen = args.listen or ([] if args.zenoh_config else [DEFAULT_LISTEN])
    return run_router(tuple(listen), config=args.zenoh_config)


def _imu(args: argparse.Namespace) -> int:
    from chairodom.services.imu.service import ImuServiceOptions, run

    return run(
        ImuServiceOptions(
            bus=bus_options(args),
            source=source_options(args),
            imu=args.imu,
            calibration=args.calibration,
            save_calibration=args.save_calibration,
        )
    )


def _encoder(args: argparse.Namespace) -> int:
    from chairodom.services.encoder.service import EncoderServiceOptions, run

    return run(
        EncoderServiceOptions(bus=bus_options(args), source=source_options(args), meta=args.meta)
    )


def _fusion(args: argparse.Namespace) -> int:
    from chairodom.services.fusion.loop import LoopOptions
    from chairodom.services.fusion.service import FusionServiceOptions, run

    wait = None if args.max_wait == "none" else float(args.max_wait) / 1000.0
    loop = LoopOptions(
        imus=tuple(i.strip() for i in args.imu.split(",") if i.strip()),
        max_wait_s=wait,
        exit_when_done=args.exit_when_done,
        source_timeout_s=args.source_timeout,
    )
    return run(
        FusionServiceOptions(
            bus=bus_options(args),
            loop=loop,
            calibrations=tuple(args.calibration or ()),
            state=args.state,
        )
    )


def _up(args: argparse.Namespace) -> int:
    from chairodom.services.up import UpOptions, run_up

    o = UpOptions(
        source=args.source,
        connect=tuple(args.connect or ()),
        listen=args.listen,
        chair=args.chair,
        speed=args.speed,
        calibration=args.calibration,
        record=args.record,
        laps=None if args.laps == 0 else args.laps,
        sim_route=args.sim_route,
        sim_seed=args.sim_seed,
        imu_rate_hz=args.imu_rate,
        wheel_rate_hz=args.wheel_rate,
        imu_fifo=args.fifo,
        verbose=args.verbose,
        secure=args.secure,
        state=args.state,
    )
    if args.evaluate and not args.record:
        raise ChairodomError("--evaluate needs --record FILE (it scores what the bus carried)")
    result = run_up(o)
    if result.code == 0 and args.evaluate:
        from chairodom.evaluate_live import evaluate_live

        print(evaluate_live(o, result.start_at))
    return result.code


def _record(args: argparse.Namespace) -> int:
    from chairodom.services.recorder import run_record

    return run_record(bus_options(args), args.out)


def _play(args: argparse.Namespace) -> int:
    from chairodom.services.recorder import run_play

    return run_play(bus_options(args), args.file, speed=args.speed)


def _watch(args: argparse.Namespace) -> int:
    from chairodom.services.watch import run_watch

    return run_watch(bus_options(args), as_json=args.json, full_rate=args.full_rate)


def _view(args: argparse.Namespace) -> int:
    from chairodom.services.web_view import run_view

    return run_view(bus_options(args), host=args.host, port=args.port, full_rate=args.full_rate)


def _foxglove(args: argparse.Namespace) -> int:
    from chairodom.services.foxglove_view import run_foxglove

    return run_foxglove(bus_options(args), host=args.host, port=args.port, full_rate=args.full_rate)
