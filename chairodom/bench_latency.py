"""``chairodom bench latency``: the live pipeline's latency, loss and CPU, as processes.

For each setup (a rate for the IMU and the encoders, each sample on its own; the
chair's own 1 kHz hardware, the IMU read through its FIFO in bursts and the encoder
board at 200 Hz), ``chairodom up`` runs the simulated chair on a private loopback
port, calibrating itself as a chair without a stored calibration does (the rest at
the start, then the mounting yaw while it drives), and this process subscribes like
any client. Latency and loss cover the whole run from the first fused pose (the
moment the calibration comes in included: a backlog released then would show as a
burst); CPU a window after a warm-up. A fused pose's ``t`` is the host time at which
the simulated driver emitted its IMU sample (through the FIFO: the sample's own
instant, as the driver stamps it, so its wait in the FIFO counts too), so arrival
minus ``t`` is the whole path source -> IMU service -> router -> fusion -> router ->
here; the raw and calibrated IMU, timed alike, show where along it the time goes.
Callbacks only stamp and keep payloads, to add little to what they measure. Printed,
never asserted.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import itertools
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from chairodom.common.errors import ChairodomError
from chairodom.common.messages import Message

if TYPE_CHECKING:
    import zenoh

__all__ = ["bench_latency", "children"]

START_TIMEOUT_S = 30.0  # until fused poses flow
WARMUP_S = 2.0
GRACE_S = 1.0  # after the window, for the fused poses of its last samples
STOP_TIMEOUT_S = 15.0
Log = list[tuple[float, bytes]]  # (reception time.time(), payload)
M = TypeVar("M", bound=Message)


def _free_port() -> int:
    """A TCP port free on loopback now (the router binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def children(pid: int) -> dict[int, str]:
    """The supervisor's children by pid, named by their ``chairodom`` subcommand."""
    try:
        pids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return {}
    out: dict[int, str] = {}
    for p in map(int, pids):
        with contextlib.suppress(OSError):
            args = Path(f"/proc/{p}/cmdline").read_bytes().decode().split("\0")
            if "chairodom" in args:  # not yet, while it is being exec'd
                sub = [a for a in args[args.index("chairodom") + 1 :] if a and a[0] != "-"]
                out[p] = sub[0] if sub else "?"
    return out


def _stat(pid: int) -> list[str]:
    """Fields 3.. of ``/proc/<pid>/stat`` (state, ppid, ...); [] once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return []


def _running_ours(pid: int) -> bool:
    """Still running a chairodom process (not a zombie, not a reused pid)."""
    with contextlib.suppress(OSError):
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        return _stat(pid)[:1] not in ([], ["Z"]) and b"chairodom" in cmd
    return False


def _machine_ticks() -> tuple[int, int]:
    """(busy, total) clock ticks of all CPUs, to see what else loads the machine."""
    ticks = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return sum(ticks) - ticks[3] - ticks[4], sum(ticks)  # minus idle and iowait


def _timer_jitter(seconds: float = 3.0) -> str:
    """How late 1 ms sleeps wake on this machine: the floor under every latency below."""
    late, end = [], time.monotonic() + seconds
    while (t := time.monotonic()) < end:
        time.sleep(0.001)
        late.append(time.monotonic() - t - 0.001)
    return f"timer check, 1 ms sleeps wake late by: {_stats_ms(late)}"


def _stats_ms(lat_s: list[float]) -> str:
    if not lat_s:
        return "no samples"
    a = np.asarray(lat_s) * 1e3
    med, p99 = np.percentile(a, [50, 99])
    return f"median {med:6.2f}  p99 {p99:6.2f}  max {a.max():7.2f} ms  (n={a.size})"


def _in_window(log: Log, kind: type[M], w0: float, w1: float) -> list[tuple[float, M]]:
    """Decoded messages of a log whose own ``t`` lies in the window, with reception times."""
    from chairodom.common.messages import decode

    msgs = ((r, decode(p, kind)) for r, p in log)
    return [(r, m) for r, m in msgs if w0 <= m.t <= w1]


def _stop(up: subprocess.Popen[bytes]) -> str:
    """SIGINT, as Ctrl-C would; SIGKILL if it has not gone in ``STOP_TIMEOUT_S``."""
    t0 = time.monotonic()
    up.send_signal(signal.SIGINT)
    with contextlib.suppress(subprocess.TimeoutExpired):
        return f"exit {up.wait(STOP_TIMEOUT_S)} after {time.monotonic() - t0:.1f} s"
    up.kill()
    return f"KILLED after {STOP_TIMEOUT_S:.0f} s (exit {up.wait()})"


@dataclass
class _Capture:
    """What one run left: the message logs, the window, CPU and health at both ends."""

    endpoint: str
    logs: dict[str, Log] = field(default_factory=lambda: {"fused": [], "imu": [], "raw": []})
    health: list[dict[str, int]] = field(default_factory=list)  # latest fusion counts
    procs: dict[int, str] = field(default_factory=dict)  # pid -> service ("up" itself too)
    cpu: list[dict[int, int]] = field(default_factory=list)  # utime+stime ticks: start, end
    machine: list[tuple[int, int]] = field(default_factory=list)  # busy, total: start, end
    window: tuple[float, float] = (0.0, 0.0)  # time.time(): the CPU's
    first_t: float = 0.0  # the first fused pose's stamp: latency and loss from here
    wall_s: float = 0.0  # monotonic length of the window
    own_cpu_s: float = 0.0  # this process's CPU in the window
    stopped: str = ""
    left: list[str] = field(default_factory=list)


def _measure(cmd: list[str], endpoint: str, seconds: float, logfile: Path) -> _Capture:
    """Start ``up``, subscribe, wait for fused poses, measure one window, stop everything."""
    from chairodom.common.keys import Keys
    from chairodom.common.messages import FusedOdometry, StageHealth, decode
    from chairodom.services.bus import BusOptions, open_session

    latest: list[dict[str, int]]
    keys, cap, latest = Keys(), _Capture(endpoint), [{}]

    def keep(log: Log) -> Callable[[zenoh.Sample], None]:
        return lambda s: log.append((time.time(), s.payload.to_bytes()))

    def on_health(s: zenoh.Sample) -> None:
        latest[0] = decode(s.payload.to_bytes(), StageHealth).counts

    def snapshot() -> None:
        cap.procs |= children(up.pid)
        cap.cpu.append({p: int(f[11]) + int(f[12]) for p in cap.procs if (f := _stat(p))})
        cap.machine.append(_machine_ticks())
        cap.health.append(latest[0])

    with logfile.open("wb") as log_out:
        up = subprocess.Popen(cmd, stdout=log_out, stderr=subprocess.STDOUT)
    cap.procs[up.pid] = "up"
    try:
        with open_session(BusOptions(connect=(endpoint,))) as session:
            subs = [
                session.declare_subscriber(keys.odom_fused(), keep(cap.logs["fused"])),
                session.declare_subscriber(keys.imu(), keep(cap.logs["imu"])),
                session.declare_subscriber(keys.raw_imu(), keep(cap.logs["raw"])),
                session.declare_subscriber(keys.health("fusion"), on_health),
            ]
            deadline = time.monotonic() + START_TIMEOUT_S
            while not cap.logs["fused"]:
                cap.procs |= children(up.pid)
                if up.poll() is not None or time.monotonic() > deadline:
                    raise ChairodomError(f"no fused poses (up exit {up.poll()}); see {logfile}")
                time.sleep(0.1)
            cap.first_t = decode(cap.logs["fused"][0][1], FusedOdometry).t
            time.sleep(WARMUP_S)
            snapshot()
            w0, m0, pt0 = time.time(), time.monotonic(), time.process_time()
            time.sleep(seconds)
            cap.wall_s, cap.own_cpu_s = time.monotonic() - m0, time.process_time() - pt0
            cap.window = (w0, time.time())
            snapshot()
            time.sleep(GRACE_S)
            for sub in subs:
                sub.undeclare()
    finally:
        cap.stopped = _stop(up)
        for p, name in cap.procs.items():  # our own descendants: none may stay behind
            if p != up.pid and _running_ours(p):
                cap.left.append(f"{name} (pid {p})")
                os.kill(p, signal.SIGKILL)
    return cap


@dataclass(frozen=True)
class Setup:
    """One measured configuration of the simulated chair's sensors."""

    imu_hz: float
    wheel_hz: float
    fifo: bool = False  # the IMU's samples in FIFO bursts (the I2C driver's --fifo)

    def __str__(self) -> str:
        imu = f"{self.imu_hz:g} Hz IMU" + (" read through its FIFO (bursts)" if self.fifo else "")
        return f"{imu} + {self.wheel_hz:g} Hz encoders"


# The chair's own hardware at 1 kHz: an MPU-9250 read through its FIFO (a quarter of it,
# 10 samples, every 10.5 ms) and the encoder board (firmware/encoder_board: 200 Hz).
CHAIR_1KHZ = Setup(1000.0, 200.0, fifo=True)


def _report(setup: Setup, cap: _Capture, logfile: Path) -> str:
    """The block of one setup: latency per hop, loss by time stamp, CPU, health, shutdown."""
    from chairodom.common.messages import FusedOdometry, ImuSample, RawImu

    w0, w1 = cap.first_t, cap.window[1]
    raw = _in_window(cap.logs["raw"], RawImu, w0, w1)
    imu = _in_window(cap.logs["imu"], ImuSample, w0, w1)
    fused = _in_window(cap.logs["fused"], FusedOdometry, w0, w1 + GRACE_S)
    raw_t, imu_t, fused_t = ({m.t for _, m in x} for x in (raw, imu, fused))
    imu_at = {m.t: r for r, m in imu}
    hop = [r - imu_at[m.t] for r, m in fused if m.t in imu_at]
    seen_t = raw_t | imu_t | {t for t in fused_t if t <= w1}
    seqs = sorted({m.seq for _, m in raw} | {m.seq for _, m in imu})
    unseen = sum(b - a - 1 for a, b in itertools.pairwise(seqs) if b > a + 1)
    tck = os.sysconf("SC_CLK_TCK")
    cpu = []
    for p, name in sorted(cap.procs.items(), key=lambda kv: (kv[1] != "up", kv[1])):
        if p in cap.cpu[0] and p in cap.cpu[1]:  # a restarted service is left out
            cpu.append(f"{name} {100.0 * (cap.cpu[1][p] - cap.cpu[0][p]) / tck / cap.wall_s:.1f}")
    got = sum(cap.window[0] <= r < cap.window[1] for log in cap.logs.values() for r, _ in log)
    cpu.append(f"bench subscriber {100.0 * cap.own_cpu_s / cap.wall_s:.1f} (receiving "
               f"{got / cap.wall_s:.0f} msg/s, doing nothing else)")  # fmt: skip
    (b0, t0), (b1, t1) = cap.machine
    busy = 100.0 * (os.cpu_count() or 1) * (b1 - b0) / max(t1 - t0, 1)
    h0, h1 = cap.health
    delta = {k: h1.get(k, 0) - h0.get(k, 0) for k in sorted(set(h0) | set(h1))}
    fusion = ", ".join(f"{k} {v}" for k, v in delta.items())
    lines = [
        f"--- {setup}, self-calibrating, {cap.endpoint}",
        f"  the whole run from the first fused pose ({w1 - w0:.1f} s):",
        f"  latency raw IMU    -> bench: {_stats_ms([r - m.t for r, m in raw])}",
        f"  latency calibrated -> bench: {_stats_ms([r - m.t for r, m in imu])}",
        f"  latency fused      -> bench: {_stats_ms([r - m.t for r, m in fused if m.t <= w1])}",
        f"  fused minus calibrated arrival (the fusion's hop): {_stats_ms(hop)}",
        f"  raw IMU samples {len(raw_t)}: fused LOST {len(raw_t - fused_t)}"
        f" (no fused pose with their t); duplicate fused {len(fused) - len(fused_t)}",
        f"  samples seen on any key {len(seen_t)}, missing at the bench: raw {len(seen_t - raw_t)},"
        f" calibrated {len(seen_t - imu_t)}, fused {len(seen_t - fused_t)};"
        f" on no key (seq gaps) {unseen}",
        f"  CPU, % of one core ({cap.wall_s:.1f} s window after {WARMUP_S:g} s): "
        f"{', '.join(cpu)}; whole machine busy {busy:.0f} % of {100 * (os.cpu_count() or 1)} %",
        f"  fusion health, deltas over the window (+-1 s): {fusion or 'no reports'}",
        f"  shutdown: up {cap.stopped}; "
        + (f"LEFT RUNNING, killed: {', '.join(cap.left)}" if cap.left else "no child left running"),
    ]
    text = logfile.read_text(errors="replace").strip().splitlines()
    lines.append(f"  output of up and services: {len(text)} lines" + (":" if text else ""))
    lines += [f"    | {t}" for t in text[-25:]]
    return "\n".join(lines)


def _bench_setup(setup: Setup, seconds: float) -> str:
    """One setup: port, ``up``, window, report; the temp dir is kept on failure."""
    tmp = Path(tempfile.mkdtemp(prefix="chairodom-bench-"))
    logfile = tmp / "up.log"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    cmd = [sys.executable, "-m", "chairodom", "up", "--source", "sim", "--sim-route", "long",
           "--sim-seed", "1", "--imu-rate", repr(setup.imu_hz),
           "--wheel-rate", repr(setup.wheel_hz), "--laps", "0", "--listen", endpoint,
           *(["--fifo"] if setup.fifo else [])]  # fmt: skip
    text = _report(setup, _measure(cmd, endpoint, seconds, logfile), logfile)
    shutil.rmtree(tmp, ignore_errors=True)
    return text


def bench_latency(
    rates_hz: tuple[float, ...] = (100.0, 1000.0), seconds: float = 20.0, hardware: bool = True
) -> str:
    """The report for each rate in turn (the IMU and the encoders both at it, each sample
    on its own: harder than any chair), then, with ``hardware``, for the chair's own 1 kHz
    setup (:data:`CHAIR_1KHZ`), under a header naming the machine and versions."""
    model = next(
        (ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
         if ln.startswith("model name")), platform.machine(),
    )  # fmt: skip
    head = (
        f"chairodom bench latency: {os.cpu_count()} CPUs ({model}), "
        f"Python {platform.python_version()}, "
        f"eclipse-zenoh {importlib.metadata.version('eclipse-zenoh')}, {seconds:g} s per setup"
    )
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as every bus process: callbacks must not wait 5 ms for the GIL
    try:
        setups = [Setup(r, r) for r in rates_hz] + ([CHAIR_1KHZ] if hardware else [])
        return "\n".join([head, _timer_jitter(), *(_bench_setup(x, seconds) for x in setups)])
    finally:
        sys.setswitchinterval(switch)
