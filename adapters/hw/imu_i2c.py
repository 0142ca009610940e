"""What every I2C IMU driver shares: fault handling, frame checks, FIFO time stamps, the source.

A part family (:mod:`chairodom.adapters.hw.mpu9250`, :mod:`chairodom.adapters.hw.icm20948`,
:mod:`chairodom.adapters.hw.icm42688`) subclasses :class:`I2cImu` and supplies its register map:
identification, reset and configuration with every register read back, the burst read, the
FIFO's count, overflow flag and frame decoding, and the scales. This module keeps the rest:

Time stamps are on the run clock, ``t = wall_0 + (m - m_0)``, ``m`` the host's monotonic
clock. Burst mode stamps the middle of the transfer. FIFO mode stamps frame k jitter-free,
``t_k = t_a + (k - k_a) T``, anchored as if the newest frame were sampled at the read; the
anchor moves (``reanchors``) when the prediction runs ahead of the host clock, or behind it on
several polls in a row (one late poll is host latency, not drift). ``T`` starts at 1/ODR and
is re-learnt at each re-anchor over >= 200 frames: the parts' clocks are only good to a few
per cent (MPU-9250 +-1 %, PS-MPU-9250A-01 4.15; the ICM-20948's PLL differs from part to part,
DS-000189 4.14, which the driver does not read back from TIMEBASE_CORRECTION_PLL).
The low-pass filters' group delay is not subtracted; the fusion's latency calibration absorbs it.

Faults (an ``OSError``; a frame no working sensor produces: every word equal, every axis
saturated, or unchanged for ``stuck_s``; WHO_AM_I changing) are retried ``retries`` times,
then the part is re-initialised, each event counted in ``counts``. Only ``max_reinits``
re-inits in a row without a good sample raise :class:`HardwareError`.

:func:`open_i2c_imu` finds the part by its WHO_AM_I (0x75 for the MPU family and the
ICM-42688-P; 0x00 in user bank 0 for the ICM-20948) and opens the matching driver.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, TypeVar, cast

from chairodom.common.errors import ConfigError, HardwareError
from chairodom.common.messages import RawImu

__all__ = [
    "COUNTS",
    "I2cImu",
    "ImuConfig",
    "ImuSource",
    "Part",
    "Reading",
    "detect",
    "fifo_poll_s",
    "open_i2c_imu",
    "pick_dlpf",
]

Vec3 = tuple[float, float, float]
Out = TypeVar("Out")
COUNTS: tuple[str, ...] = ("i2c_errors", "bad_frames", "whoami_changes", "reinits")
COUNTS += ("fifo_overflows", "fifo_lost", "reanchors", "late")
SATURATED = frozenset((32767, -32767, -32768))
_MIN_BASELINE = 200  # frames before the FIFO period is learnt (error <= 1/200)
_LATE_POLLS = 5  # polls in a row behind the prediction before re-anchoring
log = logging.getLogger("chairodom.adapters.hw")


@dataclass(frozen=True)
class ImuConfig:
    """How to reach and configure an I2C IMU, whichever part it is. What a part can do
    (rates, filters, full scales) is checked by its driver once the part is known."""

    bus: int = 1  # /dev/i2c-N
    address: int = 0x68  # 0x68 (AD0 low) or 0x69
    rate_hz: float = 100.0  # output data rate
    dlpf_hz: float | None = None  # low-pass bandwidth; None: the widest below rate_hz / 2
    gyro_fs_dps: float = 500
    accel_fs_g: float = 4
    use_fifo: bool = False
    gravity_m_s2: float = 9.80665
    retries: int = 3  # failed attempts in a row before a re-init
    max_reinits: int = 5  # re-inits in a row without a good sample before HardwareError
    reanchor_samples: float = 3.0  # FIFO: host and frame clocks may part by this much
    stuck_s: float = 0.5  # identical frames for this long: a stuck bus or sensor
    check_s: float = 1.0  # WHO_AM_I re-read period

    def __post_init__(self) -> None:
        if self.address not in (0x68, 0x69):
            raise ConfigError(
                f"address {self.address:#04x}: the MPU and ICM parts answer at 0x68 or 0x69"
            )
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"rate_hz {self.rate_hz!r}: a positive rate")
        if self.gravity_m_s2 <= 0 or self.retries < 0 or self.max_reinits < 1:
            raise ConfigError("need gravity_m_s2 > 0, retries >= 0 and max_reinits >= 1")


def fifo_poll_s(rate_hz: float, frames: int) -> float:
    """How often the FIFO is read (s): when a quarter of its ``frames`` has filled, at
    most every 20 ms (10.5 ms for an MPU-9250's 42 frames at 1 kHz)."""
    return min(0.02, 0.25 * frames / rate_hz)


def divider_rate(name: str, base_hz: float, max_div: int, rate: float, base: str) -> int:
    """``N`` with ``rate == base_hz / (1 + N)``, ``0 <= N <= max_div``; else ConfigError."""
    lo, hi = base_hz / (max_div + 1), base_hz
    if not (math.isfinite(rate) and lo * (1 - 1e-9) <= rate <= hi * (1 + 1e-9)):
        raise ConfigError(f"{name}: rate_hz {rate!r}: {lo:g} to {hi:g} Hz ({base} / (1 + N))")
    div = round(base_hz / rate) - 1
    if abs(base_hz / (div + 1) - rate) > 1e-9 * rate:
        near = sorted({base_hz / math.floor(base_hz / rate), base_hz / math.ceil(base_hz / rate)})
        raise ConfigError(f"{name}: rate_hz {rate:g} is not {base} / (1 + N): nearest {near} Hz")
    return div


def pick_dlpf(name: str, bandwidths: dict[int, float], rate: float, wanted: float | None) -> int:
    """The code of the filter bandwidth ``wanted`` (within 0.5 Hz), or with ``None`` the widest
    one below half the rate (the narrowest when none is)."""
    if wanted is None:
        below = {c: bw for c, bw in bandwidths.items() if bw < rate / 2}
        pool = below or {min(bandwidths, key=bandwidths.__getitem__): min(bandwidths.values())}
        return max(pool, key=pool.__getitem__)
    for code, bw in bandwidths.items():
        if abs(bw - wanted) <= 0.5:
            return code
    offered = sorted({round(bw, 1) for bw in bandwidths.values()}, reverse=True)
    raise ConfigError(f"{name}: dlpf_hz {wanted:g} at {rate:g} Hz: one of {offered}")


def check_fs(name: str, field: str, value: float, table: dict) -> None:
    if value not in table:
        raise ConfigError(f"{name}: {field} {value:g}: one of {[_num(v) for v in table]}")


def _num(v: float) -> float | int:
    return int(v) if float(v).is_integer() else v


class Reading(NamedTuple):
    """One scaled sample, sensor axes."""

    t: float  # s, run clock
    acc_m_s2: Vec3  # specific force
    gyro_rad_s: Vec3
    temp_c: float | None


class BadDataError(Exception):
    """Data no working sensor produces; counted where found."""


@dataclass(frozen=True)
class Part:
    """One part of a family: its name, WHO_AM_I and FIFO size (bytes)."""

    name: str
    whoami: int
    fifo_bytes: int


@dataclass(frozen=True)
class Frame:
    """A decoded FIFO frame: accel x y z, gyro x y z in counts, or why it is unusable."""

    words: tuple[int, ...]
    temp_c: float | None = None
    bad: str = ""


class I2cImu:
    """One part on ``bus``: anything with smbus2's byte and block methods (``i2c_rdwr`` used
    for FIFO reads when present). ``clock`` is monotonic; ``wall`` gives the run clock.

    A family sets ``family`` (for messages), ``PARTS`` (WHO_AM_I -> part) and implements
    :meth:`_init`, :meth:`_read_whoami`, :meth:`_burst_words`, :meth:`_fifo_start`,
    :meth:`_fifo_status`, :meth:`_fifo_read` and :meth:`_fifo_decode`."""

    family: ClassVar[str] = "IMU"
    PARTS: ClassVar[dict[int, Any]] = {}
    WHOAMI_REG: ClassVar[int] = 0x75  # where detect() finds WHO_AM_I (bank 0)
    frame_bytes: ClassVar[int] = 12  # FIFO bytes per frame

    def __init__(
        self,
        bus: Any,
        cfg: ImuConfig,
        clock: Callable[[], float] = time.monotonic,
        *,
        wall: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus, self.cfg, self.clock, self.sleep = bus, cfg, clock, sleep
        self.part: Any = None
        self.counts = dict.fromkeys(COUNTS, 0)
        self.period_s = 1.0 / cfg.rate_hz  # FIFO frame period in use (learnt)
        self._acc_k = self._gyro_k = 0.0
        self._where = f"{self.family} at {cfg.address:#04x} on /dev/i2c-{cfg.bus}"
        self._mono0, self._wall0 = clock(), wall()
        self._bad_reinits, self._fault, self._k, self._last_t = 0, "", 0, -math.inf
        self.check_config(cfg)
        self._resync()

    # --- what a family supplies -----------------------------------------------------------------

    def check_config(self, cfg: ImuConfig) -> None:
        """ConfigError if the family cannot do ``cfg`` (rate, filter, full scales)."""

    @property
    def fifo_bytes(self) -> int:
        return int(self.part.fifo_bytes)

    def _init(self) -> None:
        """Identify, reset, configure, start the FIFO if used, read every register back;
        set ``part`` and the scales. OSError or HardwareError on failure."""
        raise NotImplementedError

    def _read_whoami(self) -> int:
        raise NotImplementedError

    def _burst_words(self) -> tuple[tuple[int, ...], float | None]:
        """Accel x y z and gyro x y z (counts) of one sampling instant, and the temperature."""
        raise NotImplementedError

    def _fifo_start(self) -> None:
        raise NotImplementedError

    def _fifo_status(self) -> tuple[bool, int]:
        """(overflowed, bytes in the FIFO), overflow flag read before the count."""
        raise NotImplementedError

    def _fifo_read(self, nbytes: int) -> bytes:
        raise NotImplementedError

    def _fifo_decode(self, data: bytes) -> list[Frame]:
        raise NotImplementedError

    # --- shared helpers for families --------------------------------------------------------------

    def _set_scales(self, lsb_per_g: float, lsb_per_dps: float) -> None:
        self._acc_k = self.cfg.gravity_m_s2 / lsb_per_g
        self._gyro_k = math.radians(1.0) / lsb_per_dps

    def _readback(self, writes: Sequence[tuple[Any, int, int]], read: Callable[[Any], int]) -> None:
        """HardwareError unless every ``(register, value, mask)`` reads back as written."""
        for reg, value, mask in writes:
            got = read(reg)
            if (got ^ value) & mask:
                name = f"{reg[1]:#04x} (bank {reg[0]})" if isinstance(reg, tuple) else f"{reg:#04x}"
                raise HardwareError(
                    f"{self._where}: register {name} reads {got:#04x} after writing {value:#04x}"
                )

    def _identify(self, who: int) -> Any:
        """The part of ``PARTS`` whose WHO_AM_I is ``who``; else HardwareError naming them."""
        part = self.PARTS.get(who)
        if part is None:
            raise HardwareError(
                f"{self._where}: WHO_AM_I reads {who:#04x}, expected {_listed(self.PARTS)}"
            )
        return part

    def _reset(self, reg: int, bit: int, wait_s: float, what: str) -> None:
        """Set the self-clearing reset ``bit`` of ``reg``; sleep ``wait_s``, then up to 100 ms
        more until it reads clear (the part NACKs while resetting)."""
        bus, a = self.bus, self.cfg.address
        bus.write_byte_data(a, reg, bit)
        self.sleep(wait_s)
        for _ in range(10):
            try:
                if not bus.read_byte_data(a, reg) & bit:
                    return
            except OSError:
                pass  # still resetting
            self.sleep(0.01)
        raise HardwareError(f"{self._where}: {what} did not clear")

    def _block_read(self, reg: int, nbytes: int, block: int) -> bytes:
        """``nbytes`` from a FIFO data register: one I2C_RDWR transfer where the adapter has
        it, else smbus block reads of at most ``block`` bytes (whole frames)."""
        a = self.cfg.address
        if callable(getattr(self.bus, "i2c_rdwr", None)):
            from smbus2 import i2c_msg

            rd = i2c_msg.read(a, nbytes)
            self.bus.i2c_rdwr(i2c_msg.write(a, [reg]), rd)
            return bytes(rd)
        return b"".join(
            bytes(self.bus.read_i2c_block_data(a, reg, min(block, nbytes - i)))
            for i in range(0, nbytes, block)
        )

    # --- configuration ------------------------------------------------------------------------

    def open(self) -> None:
        """Identify, reset, configure and read back; HardwareError if absent or not ours."""
        for _ in range(self.cfg.retries + 1):
            try:
                return self._init_part()
            except OSError as err:
                self.counts["i2c_errors"] += 1
                self._fault = str(err)
        raise HardwareError(f"{self._where}: no answer ({self._fault})")

    def _init_part(self) -> None:
        self._init()
        self._resync()

    def _resync(self) -> None:
        """Forget what assumed an unbroken stream of frames."""
        now = self.clock()
        self._t_a: float | None = None
        self._t_ref: float | None = None
        self._k_a = self._k_ref = self._late = 0
        self._last_words: tuple[int, ...] = ()
        self._same_since = self._last_data = now
        self._next_check = now + self.cfg.check_s
        self._fifo_dirty = False

    # --- reading -----------------------------------------------------------------------------

    def read(self) -> Reading:
        """One sample by a single burst, so every axis is from one sampling instant."""
        return self._guarded(self._burst)

    def read_fifo(self) -> list[Reading]:
        """Every whole frame in the FIFO, stamped ``t_a + (k - k_a) T``; [] after an overflow."""
        return self._guarded(self._fifo)

    def _guarded(self, op: Callable[[], Out]) -> Out:
        failures = 0
        while True:
            try:
                self._check_whoami()
                out = op()
                self._bad_reinits = 0
                return out
            except OSError as err:
                self.counts["i2c_errors"] += 1
                self._fault = str(err)
            except BadDataError as err:
                self._fault = str(err)
            self._fifo_dirty = self.cfg.use_fifo  # a transfer may have been cut short
            failures += 1
            if failures > self.cfg.retries:
                self._recover()
                failures = 0

    def _recover(self) -> None:
        while self._bad_reinits < self.cfg.max_reinits:
            self._bad_reinits += 1
            self.counts["reinits"] += 1
            try:
                self._init_part()
            except (OSError, HardwareError) as err:
                self._fault = str(err)
            else:
                return self._count_lost() if self.cfg.use_fifo else None
        n = self.cfg.max_reinits
        raise HardwareError(f"{self._where}: no good sample after {n} re-inits ({self._fault})")

    def _check_whoami(self) -> None:
        if self.part is None:
            raise HardwareError(f"{self._where}: not open")
        now = self.clock()
        if now >= self._next_check:
            who = self._read_whoami()
            if who != self.part.whoami:
                self.counts["whoami_changes"] += 1
                raise BadDataError(f"WHO_AM_I changed to {who:#04x}")
            self._next_check = now + self.cfg.check_s

    def _bad(self, words: tuple[int, ...], mono: float) -> str:
        """Why ``words`` (accel and gyro) cannot come from a working sensor, or ''."""
        if len(set(words)) == 1:
            return f"every word {words[0]}"
        if SATURATED.issuperset(words):
            return "every axis saturated"
        if words != self._last_words:
            self._last_words, self._same_since = words, mono
        elif mono - self._same_since > self.cfg.stuck_s:
            return f"frame unchanged for {mono - self._same_since:.2f} s"
        return ""

    def _scale(self, t: float, w: tuple[int, ...], temp_c: float | None) -> Reading:
        """``w``: accel x y z, gyro x y z."""
        ka, kg = self._acc_k, self._gyro_k
        acc, gyro = (w[0] * ka, w[1] * ka, w[2] * ka), (w[3] * kg, w[4] * kg, w[5] * kg)
        return Reading(t, acc, gyro, temp_c)

    def _burst(self) -> Reading:
        m0 = self.clock()
        w, temp_c = self._burst_words()
        m1 = self.clock()
        why = self._bad(w, m1)
        if why:
            self.counts["bad_frames"] += 1
            raise BadDataError(why)
        return self._scale(self._wall0 + (m0 + m1) / 2 - self._mono0, w, temp_c)

    def _fifo(self) -> list[Reading]:
        size, fb = self.fifo_bytes, self.frame_bytes
        if self._fifo_dirty:
            self._restart_fifo()
        overflowed, count = self._fifo_status()
        m = self.clock()
        if count > size:
            self.counts["bad_frames"] += 1
            raise BadDataError(f"FIFO count {count} > {size}")
        if overflowed or count > size // fb * fb:  # full: a frame was cut or dropped
            self.counts["fifo_overflows"] += 1
            self._restart_fifo()
            return []
        n = count // fb
        if n == 0:
            if m - self._last_data > max(self.cfg.stuck_s, 20 * self.period_s):
                self.counts["bad_frames"] += 1
                raise BadDataError(f"FIFO empty for {m - self._last_data:.2f} s")
            return []
        frames = self._fifo_decode(self._fifo_read(n * fb))
        self._last_data, out, why = m, [], ""
        for t, f in zip(self._stamp(n, self._wall0 + m - self._mono0), frames, strict=True):
            why = f.bad or self._bad(f.words, m)
            if why:
                self.counts["bad_frames"] += 1  # dropped; its index still counts
            else:
                out.append(self._scale(t, f.words, f.temp_c))
        if not out:
            raise BadDataError(why)
        return out

    def _restart_fifo(self) -> None:
        """Discard the FIFO (misaligned after an overflow or a broken transfer)."""
        self._count_lost()
        self._fifo_start()
        self._resync()

    def _count_lost(self) -> None:
        """Frames due since the last one handed out are gone with the FIFO."""
        if math.isfinite(self._last_t):
            lost = (self._wall0 + self.clock() - self._mono0 - self._last_t) / self.period_s
            self.counts["fifo_lost"] += max(round(lost), 0)

    def _stamp(self, n: int, t_read: float) -> list[float]:
        T = self.period_s
        t_first = t_read - (n - 1) * T  # as if the newest frame were sampled now
        if self._t_a is None:
            self._anchor(t_first)
        else:
            drift = t_first - (self._t_a + (self._k - self._k_a) * T)
            limit = self.cfg.reanchor_samples * T
            self._late = self._late + 1 if drift > limit else 0
            if drift < -limit or self._late >= _LATE_POLLS:
                self.counts["reanchors"] += 1
                frames = self._k - self._k_ref
                if frames >= _MIN_BASELINE and self._t_ref is not None:
                    T0 = 1.0 / self.cfg.rate_hz
                    self.period_s = min(max((t_first - self._t_ref) / frames, 0.95 * T0), 1.05 * T0)
                self._anchor(t_first)
        k0, T, t_a = self._k - self._k_a, self.period_s, cast(float, self._t_a)  # set by _anchor
        times = [t_a + (k0 + i) * T for i in range(n)]
        self._k += n
        self._last_t = times[-1]
        return times

    def _anchor(self, t_first: float) -> None:
        """Frame ``k`` at ``t_first``; when that steps back, only half a period per poll."""
        t_a = max(t_first, self._last_t + 0.5 * self.period_s)
        self._t_a, self._k_a, self._late = t_a, self._k, 0
        if self._t_ref is None:
            self._t_ref, self._k_ref = self._t_a, self._k


class ImuSource:
    """``RawImu`` at the configured rate, so the IMU service can ``for raw in source: emit(raw)``.

    ``stopped(timeout)`` waits up to ``timeout`` s and says whether to stop (``StopFlag.wait``;
    default: sleep, never stop). Burst mode reads on a schedule of the device clock and, after a
    stall, restarts it (``late``) rather than re-reading the registers in a rush. FIFO mode
    polls when a quarter of the FIFO has filled, at most every 20 ms. A HardwareError ends it.
    """

    def __init__(
        self, dev: I2cImu, imu: str = "0", stopped: Callable[[float], bool] | None = None
    ) -> None:
        self.dev, self.imu, self.seq = dev, imu, 0
        self.stopped = stopped or (lambda timeout: dev.sleep(max(timeout, 0.0)) or False)
        self.counts = dev.counts

    @property
    def found(self) -> str:
        """What is on the bus, for the log: ``ICM-20948 (WHO_AM_I 0xea) at 0x68 on /dev/i2c-1``."""
        p, c = self.dev.part, self.dev.cfg
        name = f"{p.name} (WHO_AM_I {p.whoami:#04x})" if p is not None else "nothing yet"
        return f"{name} at {c.address:#04x} on /dev/i2c-{c.bus}"

    def __iter__(self) -> Iterator[RawImu]:
        if self.dev.part is None:
            self.dev.open()
        return self._fifo() if self.dev.cfg.use_fifo else self._burst()

    def __enter__(self) -> ImuSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if callable(close := getattr(self.dev.bus, "close", None)):
            close()

    def _raw(self, r: Reading) -> RawImu:
        self.seq += 1
        return RawImu(
            t=r.t,
            imu=self.imu,
            seq=self.seq - 1,
            acc_m_s2=r.acc_m_s2,
            gyro_rad_s=r.gyro_rad_s,
            temp_c=r.temp_c,
        )

    def _burst(self) -> Iterator[RawImu]:
        clock, period = self.dev.clock, 1.0 / self.dev.cfg.rate_hz
        due = clock()
        while not self.stopped(max(due - clock(), 0.0)):
            yield self._raw(self.dev.read())
            due += period
            if clock() - due > 5 * period:
                self.counts["late"] += 1
                due = clock()

    def _fifo(self) -> Iterator[RawImu]:
        poll_s = fifo_poll_s(self.dev.cfg.rate_hz, self.dev.fifo_bytes // self.dev.frame_bytes)
        while not self.stopped(poll_s):
            for r in self.dev.read_fifo():
                yield self._raw(r)


def _families() -> list[type[I2cImu]]:
    from chairodom.adapters.hw.icm20948 import Icm20948
    from chairodom.adapters.hw.icm42688 import Icm42688
    from chairodom.adapters.hw.mpu9250 import Mpu9250

    return [Mpu9250, Icm42688, Icm20948]


def _listed(parts: dict[int, Any]) -> str:
    """``0x71 (MPU-9250), 0x73 (MPU-9255) or 0x70 (MPU-6500)``; one part: ``0xea (ICM-20948)``."""
    known = [f"{who:#04x} ({p.name})" for who, p in parts.items()]
    return known[0] if len(known) == 1 else ", ".join(known[:-1]) + " or " + known[-1]


def accepted_parts() -> str:
    """Every part :func:`detect` knows, as ``0x71 (MPU-9250), ... or 0xea (ICM-20948)``."""
    return _listed({who: p for fam in _families() for who, p in fam.PARTS.items()})


# (bank select written first, WHO_AM_I register): what detect() tries, in order
_PROBES = (
    (None, 0x75),  # MPU family; ICM-42688-P in bank 0, where it resets
    ((0x7F, 0x00), 0x00),  # ICM-20948: REG_BANK_SEL to user bank 0
    ((0x76, 0x00), 0x75),  # ICM-42688-P left in another bank: REG_BANK_SEL to bank 0
)


def detect(bus: Any, cfg: ImuConfig) -> type[I2cImu]:
    """The driver for the part at ``cfg.address``, by its WHO_AM_I: register 0x75 for the MPU
    family and the ICM-42688-P; if that names none, register 0x00 after selecting user bank 0
    (REG_BANK_SEL 0x7F) for the ICM-20948; then 0x75 again after REG_BANK_SEL 0x76 = 0 for an
    ICM-42688-P left in another bank. A bank register is written only when the reads before
    named no known part. HardwareError otherwise, listing what was read and what is known."""
    where = f"I2C IMU at {cfg.address:#04x} on /dev/i2c-{cfg.bus}"
    fault = ""
    for _ in range(cfg.retries + 1):
        read: list[str] = []
        try:
            for select, reg in _PROBES:
                if select is not None:
                    bus.write_byte_data(cfg.address, *select)
                who = bus.read_byte_data(cfg.address, reg)
                for fam in _families():
                    if reg == fam.WHOAMI_REG and who in fam.PARTS:
                        return fam
                after = f", after {select[0]:#04x} = 0" if select is not None else ""
                read.append(f"{who:#04x} (register {reg:#04x}{after})")
        except OSError as err:
            fault = str(err)
            continue
        raise HardwareError(
            f"{where}: WHO_AM_I reads {', '.join(read)}, expected {accepted_parts()}"
        )
    raise HardwareError(f"{where}: no answer ({fault})")


def open_i2c_imu(
    cfg: ImuConfig,
    imu: str = "0",
    stopped: Callable[[float], bool] | None = None,
    announce: Callable[[str], None] | None = None,
) -> ImuSource:
    """Open ``/dev/i2c-{cfg.bus}``, find the part on it and open its driver; every failure is a
    one-line HardwareError (a rate or range the part cannot do: ConfigError). ``announce`` gets
    ``found ICM-20948 (WHO_AM_I 0xea) at 0x68 on /dev/i2c-1`` (also logged)."""
    import smbus2

    path = f"/dev/i2c-{cfg.bus}"
    try:
        bus = smbus2.SMBus(cfg.bus)
    except FileNotFoundError as err:
        raise HardwareError(
            f"{path}: no such device: is I2C enabled (raspi-config) "
            "and is the user in the i2c group?"
        ) from err
    except PermissionError as err:
        raise HardwareError(
            f"{path}: permission denied: add the user to the i2c group "
            "(sudo adduser $USER i2c) and log in again"
        ) from err
    except OSError as err:
        raise HardwareError(f"{path}: {err.strerror or err}") from err
    try:
        dev = detect(bus, cfg)(bus, cfg)
        dev.open()
    except Exception:
        bus.close()
        raise
    src = ImuSource(dev, imu, stopped)
    log.info("found %s", src.found)
    if announce is not None:
        announce(f"found {src.found}")
    return src
