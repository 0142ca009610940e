"""``chairodom up``: the whole pipeline as separate OS processes, supervised.

Starts a router (unless ``--connect`` names one), the fusion, optionally the
recorder, then, once those are alive on the bus, the IMU and encoder
services; when both have loaded their data (their liveliness tokens are up)
it sends them one start time on ``control/start``. A finite run (a replay, or a simulated
chair driving a fixed number of laps) ends when the sources are done and the
fusion has drained, and fails if any of them dies; a live one runs until
Ctrl-C/SIGTERM, and a service that dies is restarted (a few times, with
back-off). On the way out
every child gets SIGTERM, then SIGKILL if it does not go within 5 s.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from chairodom.bus import DEFAULT_ENDPOINT, BusOptions, StopFlag, open_session
from chairodom.common.errors import ChairodomError
from chairodom.common.messages import StartSignal, encode
from chairodom.services.fusion.service import imu_service_name
from chairodom.sources import parse_source

__all__ = ["UpOptions", "UpResult", "run_up"]

log = logging.getLogger("chairodom.up")
MAX_RESTARTS = 5


@dataclass(frozen=True)
class UpOptions:
    source: str = "sim"
    connect: tuple[str, ...] = ()  # an existing router: do not start one
    listen: str = DEFAULT_ENDPOINT  # where our router listens
    chair: str = "chair0"
    speed: float = 1.0
    calibration: Path | None = None
    record: Path | None = None
    laps: int | None = 1  # simulated laps; None: forever
    sim_route: str = "seed-rectangle"
    sim_seed: int = 1
    imu_rate_hz: float = 100.0
    wheel_rate_hz: float = 50.0
    startup_s: float = 0.5  # from the start signal to the first sample
    verbose: bool = False
    secure: Path | None = None  # a `chairodom secure init` directory: TLS, users, ACL
    state: Path | None = None  # the fusion's checkpoint: a restarted fusion resumes from it
    extra_args: dict[str, list[str]] = field(default_factory=dict)  # per service, for tests

    def bus_keys(self):  # type: ignore[no-untyped-def]
        from chairodom.bus import Keys

        return Keys(self.chair)


@dataclass(frozen=True)
class UpResult:
    code: int  # exit status
    start_at: float | None  # the sources' shared start (wall clock), once known


@dataclass
class _Child:
    name: str
    args: list[str]
    proc: subprocess.Popen[bytes]
    restarts: int = 0
    finished: bool = False  # exited 0 at the end of a finite run


class _Supervisor:
    def __init__(self, verbose: bool) -> None:
        self.children: dict[str, _Child] = {}
        self.verbose = verbose

    def start(self, name: str, args: list[str]) -> None:
        cmd = [sys.executable, "-m", "chairodom", *args]
        if self.verbose:
            cmd.insert(3, "--verbose")
        old = self.children.get(name)
        proc = subprocess.Popen(cmd)
        self.children[name] = _Child(name, args, proc, old.restarts + 1 if old else 0)
        log.info("started %s (pid %d)", name, proc.pid)

    def stop(self, names: list[str], timeout_s: float = 5.0) -> None:
        for n in names:
            c = self.children.get(n)
            if c and c.proc.poll() is None:
                c.proc.terminate()
        deadline = time.monotonic() + timeout_s
        for n in names:
            c = self.children.get(n)
            if c is None:
                continue
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s: killed", n, timeout_s)
                c.proc.kill()
                c.proc.wait()


def _wait_alive(bus: BusOptions, services: list[str], stop: StopFlag, timeout_s: float) -> None:
    """Block until each service's liveliness token is on the bus."""
    keys = bus.keys
    with open_session(bus) as session:
        deadline = time.monotonic() + timeout_s
        while not stop:
            alive = {
                str(r.ok.key_expr).rsplit("/", 1)[-1]
                for r in session.liveliness().get(keys.health("*"), timeout=1.0)
                if r.ok
            }
            if all(s in alive for s in services):
                return
            if time.monotonic() > deadline:
                raise ChairodomError(
                    f"services not up after {timeout_s:.0f} s: {sorted(set(services) - alive)}"
                )
            stop.wait(0.2)


def _send_start(bus: BusOptions, at: float) -> None:
    with open_session(bus) as session:
        session.put(bus.keys.start(), encode(StartSignal(t=at)))


def run_up(o: UpOptions) -> UpResult:
    spec = parse_source(o.source)
    if spec.kind == "bus":
        raise ChairodomError("chairodom up runs the sources itself: use sim or replay:DIR")
    stop = StopFlag()
    sup = _Supervisor(o.verbose)
    client = o.secure / "chair.json5" if o.secure else None
    # Secure: the chair's configuration names the router's TLS endpoint on this computer.
    endpoints = o.connect or (() if client else (o.listen,))
    bus = BusOptions(connect=endpoints, chair=o.chair, config=client)
    common = ["--chair", o.chair, *(["--config", str(client)] if client else [])]
    for ep in endpoints:
        common += ["--connect", ep]
    finite = spec.kind == "replay" or o.laps is not None
    fast = spec.kind == "replay" and o.speed == 0
    cal = ["--calibration", str(o.calibration)] if o.calibration else []
    x = o.extra_args
    order: list[str] = []
    start_at = None
    try:
        if not o.connect:
            where = ["--config", str(o.secure / "router.json5")] if o.secure else []
            where = where or ["--listen", o.listen]
            sup.start("router", ["router", *where, *x.get("router", [])])
            order.append("router")
        imus = _imus_of(spec.path) if spec.kind == "replay" else ["0"]
        fusion = ["fusion", *common, *cal, *(["--max-wait", "none"] if fast else [])]
        fusion += ["--state", str(o.state)] if o.state else []
        if len(imus) > 1:
            fusion += ["--imu", ",".join(imus)]
        sup.start("fusion", fusion + (["--exit-when-done"] if finite else []) + x.get("fusion", []))
        order.append("fusion")
        if o.record:
            sup.start("recorder", ["record", str(o.record), *common])
            order.append("recorder")
        _wait_alive(bus, [n for n in order if n != "router"], stop, timeout_s=30.0)
        src = ["--source", o.source, "--speed", repr(o.speed), "--start-at", "wait"]
        sim = ["--sim-route", o.sim_route, "--sim-seed", str(o.sim_seed)]
        laps = ["--laps", str(o.laps)] if o.laps is not None else []
        imu_names = [imu_service_name(i) for i in imus]
        sources = [*imu_names, "encoder"]
        for i, name in zip(imus, imu_names, strict=True):
            sup.start(
                name,
                [
                    "imu",
                    *common,
                    *src,
                    *(cal if i == "0" else []),
                    *sim,
                    *laps,
                    "--imu",
                    i,
                    "--sim-rate",
                    repr(o.imu_rate_hz),
                    *x.get("imu", []),
                ],
            )
        sup.start(
            "encoder",
            [
                "encoder",
                *common,
                *src,
                *sim,
                *laps,
                "--sim-rate",
                repr(o.wheel_rate_hz),
                *x.get("encoder", []),
            ],
        )
        order += sources
        # The sources have loaded their data once their tokens are up: start them together.
        _wait_alive(bus, sources, stop, timeout_s=60.0)
        start_at = time.time() + o.startup_s
        _send_start(bus, start_at)
        return UpResult(_supervise(sup, finite, stop, [*sources, "fusion"]), start_at)
    finally:
        sup.stop(list(reversed(order)))


def _imus_of(run_dir: Path | None) -> list[str]:
    """The IMU ids of a run directory: ``imu.csv`` is "0", ``imu-<id>.csv`` the others."""
    more = sorted(p.stem[len("imu-") :] for p in Path(run_dir or ".").glob("imu-*.csv"))
    return ["0", *(i for i in more if i and i != "0")]


def _supervise(sup: _Supervisor, finite: bool, stop: StopFlag, ends: list[str]) -> int:
    """Watch the children until a finite run completes, a signal comes, or a child gives up."""
    while not stop.wait(0.2):
        for c in list(sup.children.values()):
            code = c.proc.poll()
            if code is None or c.finished:
                continue
            if code == 0 and finite and c.name in ends:
                c.finished = True
                log.info("%s finished", c.name)
                continue
            if finite:
                # Messages of a finite run are gone once published: a restart cannot redo it.
                log.error("%s exited with %d: the run is incomplete", c.name, code)
                return 1
            if c.restarts >= MAX_RESTARTS:
                log.error("%s exited (%d) %d times: giving up", c.name, code, c.restarts + 1)
                return 1
            log.warning("%s exited with %d: restarting", c.name, code)
            time.sleep(min(2.0, 0.25 * 2**c.restarts))
            sup.start(c.name, c.args)
        if finite and all(sup.children[n].finished for n in ends):
            return 0
    return 0
