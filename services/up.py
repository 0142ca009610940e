"""``chairodom up``: the whole pipeline as separate OS processes, supervised.

Starts a router (unless ``--connect`` names one), the fusion, optionally the
recorder, then, once those are alive on the bus, the IMU and encoder
services; when both have loaded their data (their liveliness tokens are up)
it sends them one start time on ``control/start``. A finite run (a replay, or a simulated
chair driving a fixed number of laps) ends when the sources are done and the
fusion has drained, and fails if a source or the recorder dies (what they
published is gone); a live one runs until Ctrl-C/SIGTERM, and a service that
dies is restarted (a few times, with back-off). The fusion is restarted in a
finite run too: it resumes from its checkpoint (a file of the run's own unless
``--state`` names one) and the sources' histories, so nothing is lost. Exit 2,
a clear error of the data (no calibration, a source cut short), is final.
On the way out every child gets SIGTERM, then SIGKILL if it does not go within
5 s; the router goes last.

Each child's stderr comes through a pipe and is copied on to ours line by line,
unchanged; its last lines are kept, so that whenever a child fails (it exits while
the services come up, it never comes up, it dies in a finite run, it is given up
on) the one line that says so names it, its exit status and what it last said.
"""

from __future__ import annotations

import logging
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import IO

from chairodom.common.errors import ChairodomError, ConfigError
from chairodom.common.messages import StageHealth, StartSignal, encode, imu_service_name
from chairodom.services.bus import DEFAULT_ENDPOINT, BusOptions, StopFlag, open_session
from chairodom.services.sources import parse_source

__all__ = ["UpOptions", "UpResult", "run_up"]

log = logging.getLogger("chairodom.services.up")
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
    imu_fifo: bool = False  # the simulated IMUs deliver in FIFO bursts (``imu --fifo``)
    startup_s: float = 0.5  # from the start signal to the first sample
    verbose: bool = False
    secure: Path | None = None  # a `chairodom secure init` directory: TLS, users, ACL
    state: Path | None = None  # the fusion's checkpoint: a restarted fusion resumes from it
    extra_args: dict[str, list[str]] = field(default_factory=dict)  # per service, for tests
    # How long to wait for the services' liveliness tokens (None: 30 s for the fusion and
    # recorder, then 60 s for the sources, which load their data first); for tests.
    alive_timeout_s: float | None = None

    def bus_keys(self):
        from chairodom.common.keys import Keys

        return Keys(self.chair)


@dataclass(frozen=True)
class UpResult:
    code: int  # exit status
    start_at: float | None  # the sources' shared start (wall clock), once known


# A log record at WARNING or above: "%(asctime)s %(name)s %(levelname)s %(message)s" of
# our processes, and Zenoh's own "<RFC 3339 time> WARN ThreadId(..) target: message".
_RECORD = re.compile(
    r"^\d{4}-\d\d-\d\d[ T]\d\d:\d\d:\d\d(?:[.,]\d+)?(?:Z|[+-]\d\d:?\d\d)?\s+"
    r"((?:\S+\s+)?(?:WARNING|WARN|ERROR|CRITICAL)\b.*)$"
)
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
# The CLI's last word ("chairodom: error: ..."), or argparse's of a subcommand's options.
_ERROR = re.compile(r"^chairodom(?: [\w-]+)?: error:\s*")
_LONGEST = 1000  # characters of a line kept for a message


class _Tail:
    """What a child last said on stderr: its last few non-empty lines, and the last of
    them that says what went wrong (see :meth:`reason`)."""

    def __init__(self, keep: int = 10) -> None:
        self.lines: deque[str] = deque(maxlen=keep)
        self.error: str | None = None  # the last "chairodom: error: ..." (the CLI's last word)
        self.warning: str | None = None  # the last log record at WARNING+, or uncaught exception
        self._traceback = False
        self._lock = threading.Lock()

    def add(self, raw: bytes) -> None:
        text = _ANSI.sub("", raw.decode("utf-8", "replace")).rstrip()
        line = text.strip()
        if not line:
            return
        if len(line) > _LONGEST:
            line = line[: _LONGEST - 3] + "..."
        with self._lock:
            self.lines.append(line)
            if m := _ERROR.match(line):
                self.error = line[m.end() :]
            elif m := _RECORD.match(line):
                self.warning = m.group(1)  # without the time stamp
            elif line.startswith("Traceback (most recent call last):"):
                self._traceback = True
            elif self._traceback and not text[:1].isspace():
                self.warning, self._traceback = line, False  # "ValueError: ..."

    def reason(self) -> str | None:
        """The last "chairodom: error:" line (prefix stripped), else the last log record at
        WARNING or above (or an uncaught exception), else the last line; None: silence."""
        with self._lock:
            return self.error or self.warning or (self.lines[-1] if self.lines else None)


_OUT_LOCK = threading.Lock()  # one child's line at a time on our stderr


def _copy_stderr(pipe: IO[bytes], tail: _Tail) -> None:
    """Copy a child's stderr on to ours as it comes, line by line and unchanged, keeping
    its tail; drain the pipe to its end even if our stderr fails (never block the child)."""
    with pipe:
        for raw in iter(lambda: pipe.readline(65536), b""):
            try:
                with _OUT_LOCK:
                    out = getattr(sys.stderr, "buffer", None)
                    if out is not None:
                        sys.stderr.flush()
                        out.write(raw)
                        out.flush()
                    else:  # a text-only stand-in (a test's capture)
                        sys.stderr.write(raw.decode("utf-8", "replace"))
                        sys.stderr.flush()
            except (OSError, ValueError, AttributeError):  # closed, or no stderr at all
                pass
            tail.add(raw)


def _status(code: int, many: bool = False) -> str:
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"{'were' if many else 'was'} killed by {name}"
    return f"exited with {code}"


@dataclass
class _Child:
    name: str
    args: list[str]
    proc: subprocess.Popen[bytes]
    restarts: int = 0
    finished: bool = False  # exited 0 at the end of a finite run
    tail: _Tail = field(default_factory=_Tail)
    reader: threading.Thread | None = None

    def said(self, wait_s: float = 1.0) -> str:
        """What it last said that matters, once it has exited: its stderr read to the end."""
        if self.reader is not None and self.proc.poll() is not None:
            self.reader.join(wait_s)
        return self.tail.reason() or "nothing on stderr"

    def failed(self, when: str) -> str:
        """One line: its name, exit status, ``when`` and what it last said."""
        return f"{self.name} {_status(self.proc.returncode)}{when}: {self.said()}"


class _Supervisor:
    def __init__(self, verbose: bool) -> None:
        self.children: dict[str, _Child] = {}
        self.verbose = verbose
        self._readers: list[threading.Thread] = []

    def start(self, name: str, args: list[str]) -> None:
        cmd = [sys.executable, "-m", "chairodom", *args]
        if self.verbose:
            cmd.insert(3, "--verbose")
        old = self.children.get(name)
        proc = subprocess.Popen(cmd, stderr=subprocess.PIPE)
        child = _Child(name, args, proc, old.restarts + 1 if old else 0)
        assert proc.stderr is not None
        child.reader = threading.Thread(
            target=_copy_stderr, args=(proc.stderr, child.tail), name=f"stderr-{name}", daemon=True
        )
        child.reader.start()
        self._readers.append(child.reader)
        self.children[name] = child
        log.info("started %s (pid %d)", name, proc.pid)

    def exited(self) -> list[_Child]:
        return [c for c in self.children.values() if c.proc.poll() is not None]

    def check_running(self, grace_s: float = 0.5) -> None:
        """Raise if a child has exited while the services come up. Others that exit within
        ``grace_s`` (a bad dataset fails both sources) are named in the same line."""
        if not self.exited():
            return
        time.sleep(grace_s)
        groups: dict[tuple[int, str], list[str]] = {}
        for c in self.exited():
            groups.setdefault((c.proc.returncode, c.said()), []).append(c.name)
        parts = []
        for (code, said), names in groups.items():
            many = len(names) > 1
            who = ", ".join(names[:-1]) + " and " + names[-1] if many else names[0]
            parts.append(
                f"{who} {_status(code, many)} before {'they' if many else 'it'} came up: {said}"
            )
        raise ChairodomError("; ".join(parts))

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

    def drain(self, timeout_s: float = 2.0) -> None:
        """Wait until what the (stopped) children wrote is copied, so our last word is last."""
        deadline = time.monotonic() + timeout_s
        for t in self._readers:
            t.join(max(0.0, deadline - time.monotonic()))


def _wait_alive(
    bus: BusOptions, sup: _Supervisor, services: list[str], stop: StopFlag, timeout_s: float
) -> None:
    """Block until each service's liveliness token is on the bus; fail at once if a child
    exits meanwhile, and after ``timeout_s`` naming the missing ones and their last lines."""
    keys = bus.keys
    deadline = time.monotonic() + timeout_s
    quick = replace(bus, connect_timeout_ms=1000)  # check the children while the router starts
    unreachable: ConfigError | None = None
    with ExitStack() as stack:
        session = None
        while not stop:
            sup.check_running()
            if session is None:
                try:
                    session = stack.enter_context(open_session(quick))
                except ConfigError as err:
                    unreachable = err
            alive: set[str] = set()
            if session is not None:
                alive = {
                    str(r.ok.key_expr).rsplit("/", 1)[-1]
                    for r in session.liveliness().get(keys.health("*"), timeout=1.0)
                    if r.ok
                }
                if all(s in alive for s in services):
                    return
            if time.monotonic() > deadline:
                sup.check_running(grace_s=0.0)
                missing = [s for s in services if s not in alive]
                why = f"; cannot reach the router: {unreachable}" if session is None else ""
                raise ChairodomError(
                    f"services not up after {timeout_s:.0f} s: "
                    + ", ".join(_running(sup, s) for s in missing)
                    + why
                )
            stop.wait(0.2)


def _running(sup: _Supervisor, name: str) -> str:
    c = sup.children.get(name)
    said = c.tail.reason() if c else None
    return f"{name} (running; last line: {said})" if said else f"{name} (running; no output)"


def _say_done(bus: BusOptions, service: str) -> None:
    """``done`` on ``service``'s health key, for a source seen to exit 0."""
    msg = StageHealth(t=time.time(), service=service, status="done", note="exited 0 (seen by up)")
    with open_session(bus) as session:
        session.put(bus.keys.health(service), encode(msg))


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
    scratch = ExitStack()
    if finite and o.state is None:  # a killed fusion resumes from it, as in a live run
        o = replace(o, state=Path(scratch.enter_context(TemporaryDirectory())) / "state.json")
    start_at = None
    failure: str | None = None  # why a run that had started failed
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
        wait_s = o.alive_timeout_s
        up_first = [n for n in order if n != "router"]
        _wait_alive(bus, sup, up_first, stop, timeout_s=wait_s or 30.0)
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
                    *(["--fifo"] if o.imu_fifo else []),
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
        _wait_alive(bus, sup, sources, stop, timeout_s=wait_s or 60.0)
        start_at = time.time() + o.startup_s
        _send_start(bus, start_at)
        code, failure = _supervise(sup, finite, stop, [*sources, "fusion"], bus)
        return UpResult(code, start_at)
    finally:
        # The router last: a service still connecting (zenoh.open does not see SIGTERM)
        # gets through and then sees its stop flag; without the router it would hang.
        sup.stop([n for n in reversed(order) if n != "router"])
        sup.stop(["router"])
        sup.drain()
        scratch.close()
        if failure:  # after the children's last words, so that it is the final line
            log.error("%s", failure)


def _imus_of(run_dir: Path | None) -> list[str]:
    """The IMU ids of a run directory: ``imu.csv`` is "0", ``imu-<id>.csv`` the others."""
    more = sorted(p.stem[len("imu-") :] for p in Path(run_dir or ".").glob("imu-*.csv"))
    return ["0", *(i for i in more if i and i != "0")]


def _supervise(
    sup: _Supervisor,
    finite: bool,
    stop: StopFlag,
    ends: list[str],
    bus: BusOptions | None = None,
) -> tuple[int, str | None]:
    """Watch the children until a finite run completes, a signal comes, or a child gives
    up: the exit status, and the line that says why it failed. A source (of ``ends``, all
    but the fusion) that exits 0 has ended: that is said for it on its health key (its
    own ``done`` can be lost with its link, behind a slow subscriber)."""
    while not stop.wait(0.2):
        for c in list(sup.children.values()):
            code = c.proc.poll()
            if code is None or c.finished:
                continue
            if code == 0 and finite and c.name in ends:
                c.finished = True
                log.info("%s finished", c.name)
                if bus is not None and c.name != "fusion":
                    _say_done(bus, c.name)
                continue
            if finite and (c.name != "fusion" or code == 2):
                # A source's messages are gone once published: a restart cannot redo them.
                return 1, c.failed(" during the run, which is incomplete")
            if c.restarts >= MAX_RESTARTS:
                return 1, c.failed(f", {c.restarts + 1} times: giving up")
            log.warning("%s", c.failed(": restarting"))
            time.sleep(min(2.0, 0.25 * 2**c.restarts))
            sup.start(c.name, c.args)
        if finite and all(sup.children[n].finished for n in ends):
            return 0, None
    return 0, None
