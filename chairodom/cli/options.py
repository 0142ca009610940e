"""What several commands share: the bus options, the source options, the shared flags.

Each is defined once here; the command groups (:mod:`.offline`, :mod:`.live`,
:mod:`.setup`) use them.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from chairodom.common.errors import ChairodomError

if TYPE_CHECKING:
    from chairodom.adapters.hw.encoder_gpio import GpioConfig
    from chairodom.adapters.hw.encoder_serial import SerialConfig
    from chairodom.adapters.hw.imu_i2c import ImuConfig
    from chairodom.services.bus import BusOptions
    from chairodom.services.sources import SourceOptions

__all__ = [
    "DEFAULT_LISTEN",
    "Add",
    "bus_args",
    "bus_options",
    "config_arg",
    "full_rate_arg",
    "say",
    "source_args",
    "source_options",
    "start_at",
]

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"

# add(name, handler, help) -> the subcommand's parser: how a group registers its commands.
Add = Callable[[str, Callable[[argparse.Namespace], int], str], argparse.ArgumentParser]


def config_arg(sp: argparse.ArgumentParser, env: str, what: str) -> None:
    """``--config FILE``, defaulting to ``$env``: the secure mode's Zenoh files."""
    sp.add_argument(
        "--config",
        dest="zenoh_config",
        type=Path,
        metavar="FILE",
        default=os.environ.get(env) or None,
        help=f"{what}; default ${env}",
    )


def bus_args(sp: argparse.ArgumentParser) -> None:
    """How a process on the bus finds it: ``--connect``, ``--chair``, ``--config``."""
    sp.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="router endpoint, e.g. tcp/192.168.1.20:7447 (default loopback)",
    )
    sp.add_argument("--chair", default="chair0", help="chair id in the key expressions")
    config_arg(sp, "CHAIRODOM_ZENOH_CONFIG", "Zenoh client configuration (chairodom "
               "secure init writes them)")  # fmt: skip


def full_rate_arg(sp: argparse.ArgumentParser) -> None:
    """A viewer's choice of the full-rate keys over the 20 Hz ``view/`` streams."""
    sp.add_argument(
        "--full-rate",
        action="store_true",
        help="every message (the full-rate keys) instead of the 20 Hz view/ streams; "
        "needs a link that carries them (~2.7 Mbit/s of fused poses at 1 kHz)",
    )


def source_args(sp: argparse.ArgumentParser) -> None:
    """Where a sensor service's samples come from: the simulator, a replayed run, the bus."""
    from chairodom.adapters.sim import ROUTES

    sp.add_argument("--source", default="sim", help="sim, replay:DATASET_DIR or bus")
    sp.add_argument("--speed", type=float, default=1.0, help="replay speed (0: flat out)")
    sp.add_argument(
        "--start-at",
        metavar="UNIX_TIME|wait",
        help="shared start of the schedule (set by chairodom up)",
    )
    sp.add_argument("--sim-route", choices=ROUTES, default="seed-rectangle")
    sp.add_argument("--sim-seed", type=int, default=1)
    sp.add_argument("--sim-rate", type=float, metavar="HZ")
    sp.add_argument("--laps", type=int, help="simulated laps (default: forever)")


def bus_options(args: argparse.Namespace, mode: str = "client") -> BusOptions:
    """The bus options of a command. Any process on the bus also gets a short GIL switch:
    a busy Python thread holds the GIL for 5 ms by default, and Zenoh's callbacks (so the
    latency, and how fast the link drains) would wait for it."""
    from chairodom.services.bus import DEFAULT_ENDPOINT, BusOptions

    sys.setswitchinterval(0.0005)
    config = getattr(args, "zenoh_config", None)
    default = [] if config else [DEFAULT_ENDPOINT]  # a config file names its own endpoints
    return BusOptions(
        connect=tuple(args.connect or default), chair=args.chair, mode=mode, config=config
    )


def start_at(text: str | None) -> tuple[float | None, bool]:
    """``--start-at``: a Unix time, or ``wait`` for chairodom up's start signal."""
    if text is None:
        return None, False
    if text == "wait":
        return None, True
    try:
        return float(text), False
    except ValueError:
        raise ChairodomError(f"--start-at takes a Unix time or 'wait', got {text!r}") from None


def say(line: str) -> None:
    """A line for the person at the terminal, on stderr (stdout may be piped)."""
    print(f"chairodom: {line}", file=sys.stderr, flush=True)


def source_options(args: argparse.Namespace) -> SourceOptions:
    from chairodom.services.sources import SourceOptions, parse_source

    at, wait = start_at(args.start_at)
    device: ImuConfig | SerialConfig | GpioConfig | None = None
    if args.source in ("i2c", "mpu9250"):
        from chairodom.adapters.hw.imu_i2c import ImuConfig

        device = ImuConfig(
            bus=args.i2c_bus,
            address=int(args.address, 0),
            rate_hz=args.rate,
            dlpf_hz=args.dlpf,
            gyro_fs_dps=args.gyro_fs,
            accel_fs_g=args.accel_fs,
            use_fifo=args.fifo,
        )
    elif args.source == "serial":
        from chairodom.adapters.hw.encoder_serial import SerialConfig

        device = SerialConfig(port=args.port, baud=args.baud)
    elif args.source == "gpio":
        from chairodom.adapters.hw.encoder_gpio import GpioConfig

        device = GpioConfig(
            lines=tuple(int(x) for x in args.lines.split(",")),
            chip=args.chip,
            rate_hz=args.rate,
            debounce_ns=int(args.debounce_us * 1000),
            pull_up=args.pull_up,
        )
    return SourceOptions(
        spec=parse_source(args.source),
        speed=args.speed,
        start_at=at,
        wait_start=wait,
        sim_route=args.sim_route,
        sim_seed=args.sim_seed,
        sim_rate_hz=args.sim_rate,
        sim_laps=args.laps,
        sim_fifo=getattr(args, "fifo", False),  # the IMU's (the encoder has no FIFO)
        device=device,
    )
