"""MPU-9250 / -9255 / -6500 / -6050 on I2C: configure, read by burst or FIFO, recover from faults.

Datasheets (InvenSense; addresses and fields in :mod:`chairodom.hw.mpu9250_regs`):
RM-MPU-9250A-00 rev 1.4 sections 3 (map, reset values), 4.4 (SMPLRT_DIV), 4.5 (CONFIG, DLPF
table), 4.6-4.8 (GYRO_CONFIG, ACCEL_CONFIG, ACCEL_CONFIG2), 4.23 (temperature), 4.36-4.37
(FIFO_COUNT, FIFO_R_W: overflow drops the oldest bytes); PS-MPU-9250A-01 rev 1.0 tables 1-2
(sensitivities), 3.4.2 (temperature sensor, start-up time), 4.15 (gyro clock +-1 %), 4.17
(512-byte FIFO); RM-MPU-6500A-00 rev 2.1 and PS-MPU-6500A-01 rev 1.3 (the 6500, configured as
the 9250: same registers, scales and FIFO; WHO_AM_I 0x70); RM-MPU-6000A-00 rev 4.2 sections 3
and 4.18 (6050 reset value, temperature). The 9250's AK8963 magnetometer is never used, so the
6500, which has none, needs nothing of its own.

Scaling, with S the datasheet's sensitivity for the configured full scale::

    a = g raw / S_a          S_a = 16384, 8192, 4096, 2048 LSB/g      (+-2, 4, 8, 16 g)
    w = (pi/180) raw / S_w   S_w = 131, 65.5, 32.8, 16.4 LSB/(deg/s)  (+-250 ... 2000 deg/s)
    T = raw / S_T + T_0      9250/9255/6500: S_T = 333.87 LSB/degC, T_0 = 21; 6050: 340, 36.53
    ODR = 1 kHz / (1 + SMPLRT_DIV)   (DLPF_CFG 1..6)

Time stamps are on the run clock, ``t = wall_0 + (m - m_0)``, ``m`` the host's monotonic
clock. Burst mode stamps the middle of the transfer. FIFO mode stamps frame k jitter-free,
``t_k = t_a + (k - k_a) T``, anchored as if the newest frame were sampled at the read; the
anchor moves (``reanchors``) when the prediction runs ahead of the host clock, or behind it on
several polls in a row (one late poll is host latency, not drift). ``T`` starts at 1/ODR and
is re-learnt at each re-anchor over >= 200 frames: the part's clock is only good to +-1 %.
The DLPF group delay (RM 4.5) is not subtracted; the fusion's latency calibration absorbs it.

Faults (an ``OSError``; a frame no working sensor produces: every word equal, every axis
saturated, or unchanged for ``stuck_s``; WHO_AM_I changing) are retried ``retries`` times,
then the part is re-initialised, each event counted in ``counts``. Only ``max_reinits``
re-inits in a row without a good sample raise :class:`HardwareError`.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

from chairodom.common.errors import ConfigError, HardwareError
from chairodom.common.messages import RawImu
from chairodom.hw import mpu9250_regs as regs

__all__ = ["COUNTS", "Mpu9250", "Mpu9250Config", "Mpu9250Source", "Reading", "open_mpu9250"]

Vec3 = tuple[float, float, float]
Out = TypeVar("Out")
COUNTS = ("i2c_errors", "bad_frames", "whoami_changes", "reinits")
COUNTS += ("fifo_overflows", "fifo_lost", "reanchors", "late")
FRAME = 12  # FIFO frame: accel x y z, gyro x y z (big-endian int16)
_SATURATED = frozenset((32767, -32767, -32768))
_MIN_BASELINE = 200  # frames before the FIFO period is learnt (error <= 1/200)
_LATE_POLLS = 5  # polls in a row behind the prediction before re-anchoring
_BLOCK = 32 // FRAME * FRAME  # FIFO bytes per read_i2c_block_data (smbus2 reads <= 32)
_RATE = regs.INTERNAL_RATE_HZ
_KNOWN = [f"{who:#04x} ({part.name})" for who, part in regs.PARTS.items()]
_EXPECTED = ", ".join(_KNOWN[:-1]) + " or " + _KNOWN[-1]  # every part the table accepts


@dataclass(frozen=True)
class Mpu9250Config:
    """How to reach and configure the part; values are checked against the register tables."""

    bus: int = 1  # /dev/i2c-N
    address: int = 0x68  # 0x68 (AD0 low) or 0x69
    rate_hz: float = 100.0  # ODR, 1 kHz / (1 + SMPLRT_DIV)
    dlpf_hz: int = 41  # gyro DLPF bandwidth: 184, 92, 41, 20, 10 or 5 (keep below rate_hz / 2)
    gyro_fs_dps: int = 500
    accel_fs_g: int = 4
    use_fifo: bool = False
    gravity_m_s2: float = 9.80665
    retries: int = 3  # failed attempts in a row before a re-init
    max_reinits: int = 5  # re-inits in a row without a good sample before HardwareError
    reanchor_samples: float = 3.0  # FIFO: host and frame clocks may part by this much
    stuck_s: float = 0.5  # identical frames for this long: a stuck bus or sensor
    check_s: float = 1.0  # WHO_AM_I re-read period

    def __post_init__(self) -> None:
        if self.address not in (0x68, 0x69):
            raise ConfigError(f"address {self.address:#04x}: the MPU answers at 0x68 or 0x69")
        for name, table in (
            ("dlpf_hz", regs.DLPF_CFG),
            ("gyro_fs_dps", regs.GYRO_FS_SEL),
            ("accel_fs_g", regs.ACCEL_FS_SEL),
        ):
            if getattr(self, name) not in table:
                raise ConfigError(f"{name} {getattr(self, name)!r}: one of {list(table)}")
        rate = self.rate_hz
        if not (math.isfinite(rate) and _RATE / 256 <= rate <= _RATE):
            raise ConfigError(f"rate_hz {rate!r}: 3.90625 to 1000 Hz (1 kHz / (1 + SMPLRT_DIV))")
        if abs(_RATE / (self.smplrt_div + 1) - rate) > 1e-9 * rate:
            near = sorted({_RATE / math.floor(_RATE / rate), _RATE / math.ceil(_RATE / rate)})
            raise ConfigError(f"rate_hz {rate:g} is not 1 kHz / (1 + N): nearest {near} Hz")
        if self.gravity_m_s2 <= 0 or self.retries < 0 or self.max_reinits < 1:
            raise ConfigError("need gravity_m_s2 > 0, retries >= 0 and max_reinits >= 1")

    @property
    def smplrt_div(self) -> int:
        return round(_RATE / self.rate_hz) - 1


class Reading(NamedTuple):
    """One scaled sample, sensor axes."""

    t: float  # s, run clock
    acc_m_s2: Vec3  # specific force
    gyro_rad_s: Vec3
    temp_c: float | None


class _BadDataError(Exception):
    """Data no working sensor produces; counted where found."""


class Mpu9250:
    """The part on ``bus``: anything with smbus2's byte and block methods (``i2c_rdwr`` used
    for FIFO reads when present). ``clock`` is monotonic; ``wall`` gives the run clock."""

    def __init__(
        self,
        bus: Any,
        cfg: Mpu9250Config,
        clock: Callable[[], float] = time.monotonic,
        *,
        wall: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus, self.cfg, self.clock, self.sleep = bus, cfg, clock, sleep
        self.part: regs.Part | None = None
        self.counts = dict.fromkeys(COUNTS, 0)
        self.period_s = 1.0 / cfg.rate_hz  # FIFO frame period in use (learnt)
        self._acc_k = cfg.gravity_m_s2 / regs.ACCEL_LSB_PER_G[cfg.accel_fs_g]
        self._gyro_k = math.radians(1.0) / regs.GYRO_LSB_PER_DPS[cfg.gyro_fs_dps]
        self._where = f"MPU at {cfg.address:#04x} on /dev/i2c-{cfg.bus}"
        self._mono0, self._wall0 = clock(), wall()
        self._bad_reinits, self._fault, self._k, self._last_t = 0, "", 0, -math.inf
        self._resync()

    # --- configuration ---------------------------------------------------------------------

    def open(self) -> None:
        """Identify, reset, configure and read back; HardwareError if absent or not ours."""
        for _ in range(self.cfg.retries + 1):
            try:
                return self._init()
            except OSError as err:
                self.counts["i2c_errors"] += 1
                self._fault = str(err)
        raise HardwareError(f"{self._where}: no answer ({self._fault})")

    def config_writes(self, part: regs.Part) -> list[tuple[int, int, int]]:
        """``(register, value, mask checked on read-back)`` for this configuration and part."""
        c, dlpf, fs = self.cfg, regs.DLPF_CFG[self.cfg.dlpf_hz], regs.FS_SHIFT
        writes = [
            (regs.PWR_MGMT_1, regs.CLKSEL_PLL, 0x7F),  # awake, PLL clock
            (regs.SMPLRT_DIV, c.smplrt_div, 0xFF),
            (regs.CONFIG, dlpf, 0x7F),  # FIFO_MODE 0: overflow drops the oldest
            (regs.GYRO_CONFIG, regs.GYRO_FS_SEL[c.gyro_fs_dps] << fs, 0x1B),  # FCHOICE_B 0
            (regs.ACCEL_CONFIG, regs.ACCEL_FS_SEL[c.accel_fs_g] << fs, 0x18),
        ]
        if part.has_accel_config2:
            writes.append((regs.ACCEL_CONFIG2, dlpf, 0x0F))  # ACCEL_FCHOICE_B 0, A_DLPF_CFG
        if c.use_fifo:
            writes.append((regs.INT_ENABLE, regs.FIFO_OFLOW, 0xFF))  # some parts flag only so
        return writes

    def _init(self) -> None:
        a, bus = self.cfg.address, self.bus
        who = bus.read_byte_data(a, regs.WHO_AM_I)
        part = regs.PARTS.get(who)
        if part is None:
            raise HardwareError(f"{self._where}: WHO_AM_I reads {who:#04x}, expected {_EXPECTED}")
        bus.write_byte_data(a, regs.PWR_MGMT_1, regs.H_RESET)
        self.sleep(regs.RESET_WAIT_S)
        for _ in range(10):  # then the bit should have cleared itself
            try:
                if not bus.read_byte_data(a, regs.PWR_MGMT_1) & regs.H_RESET:
                    break
            except OSError:
                pass  # still resetting
            self.sleep(0.01)
        else:
            raise HardwareError(f"{self._where}: H_RESET did not clear")
        writes = self.config_writes(part)
        for reg, value, _ in writes:
            bus.write_byte_data(a, reg, value)
        self.sleep(regs.START_WAIT_S)  # let the gyros start before the FIFO fills
        if self.cfg.use_fifo:
            self._fifo_start()
            writes += [
                (regs.FIFO_EN, regs.FIFO_ACCEL | regs.FIFO_GYRO, 0xFF),
                (regs.USER_CTRL, regs.USER_FIFO_EN, 0x40),
            ]
        for reg, value, mask in writes:
            got = bus.read_byte_data(a, reg)
            if (got ^ value) & mask:
                raise HardwareError(
                    f"{self._where}: register {reg:#04x} reads {got:#04x} "
                    f"after writing {value:#04x}"
                )
        self.part, self._temp_k, self._temp_0 = part, part.temp_lsb_per_c, part.temp_offset_c
        self._resync()

    def _fifo_start(self) -> None:
        """Channels off, reset, channels on (a reset while filling can corrupt the FIFO)."""
        a = self.cfg.address
        self.bus.write_byte_data(a, regs.FIFO_EN, 0)
        self.bus.write_byte_data(a, regs.USER_CTRL, regs.FIFO_RST)
        self.bus.write_byte_data(a, regs.FIFO_EN, regs.FIFO_ACCEL | regs.FIFO_GYRO)
        self.bus.write_byte_data(a, regs.USER_CTRL, regs.USER_FIFO_EN)
        self.bus.read_byte_data(a, regs.INT_STATUS)  # clears a stale overflow flag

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
        """One sample by a single 14-byte burst, so every axis is from one sampling instant."""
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
            except _BadDataError as err:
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
                self._init()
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
            who = self.bus.read_byte_data(self.cfg.address, regs.WHO_AM_I)
            if who != self.part.whoami:
                self.counts["whoami_changes"] += 1
                raise _BadDataError(f"WHO_AM_I changed to {who:#04x}")
            self._next_check = now + self.cfg.check_s

    def _bad(self, words: tuple[int, ...], mono: float) -> str:
        """Why ``words`` (accel and gyro) cannot come from a working sensor, or ''."""
        if len(set(words)) == 1:
            return f"every word {words[0]}"
        if _SATURATED.issuperset(words):
            return "every axis saturated"
        if words != self._last_words:
            self._last_words, self._same_since = words, mono
        elif mono - self._same_since > self.cfg.stuck_s:
            return f"frame unchanged for {mono - self._same_since:.2f} s"
        return ""

    def _scale(self, t: float, w: tuple[int, ...], temp: int) -> Reading:
        """``w``: accel x y z, gyro x y z."""
        ka, kg = self._acc_k, self._gyro_k
        acc, gyro = (w[0] * ka, w[1] * ka, w[2] * ka), (w[3] * kg, w[4] * kg, w[5] * kg)
        return Reading(t, acc, gyro, temp / self._temp_k + self._temp_0)

    def _burst(self) -> Reading:
        m0 = self.clock()
        data = self.bus.read_i2c_block_data(self.cfg.address, regs.ACCEL_XOUT_H, regs.BURST_BYTES)
        m1 = self.clock()
        w = struct.unpack(">7h", bytes(data))
        why = self._bad(w[:3] + w[4:], m1)
        if why:
            self.counts["bad_frames"] += 1
            raise _BadDataError(why)
        return self._scale(self._wall0 + (m0 + m1) / 2 - self._mono0, w[:3] + w[4:], w[3])

    def _fifo(self) -> list[Reading]:
        a, size = self.cfg.address, self.part.fifo_bytes  # type: ignore[union-attr]
        if self._fifo_dirty:
            self._restart_fifo()
        status = self.bus.read_byte_data(a, regs.INT_STATUS)
        hi, lo = self.bus.read_i2c_block_data(a, regs.FIFO_COUNTH, 2)
        m, count = self.clock(), (hi << 8) | lo
        if count > size:
            self.counts["bad_frames"] += 1
            raise _BadDataError(f"FIFO count {count} > {size}")
        if status & regs.FIFO_OFLOW or count > size // FRAME * FRAME:  # full: a frame was cut
            self.counts["fifo_overflows"] += 1
            self._restart_fifo()
            return []
        n = count // FRAME
        if n == 0:
            if m - self._last_data > max(self.cfg.stuck_s, 20 * self.period_s):
                self.counts["bad_frames"] += 1
                raise _BadDataError(f"FIFO empty for {m - self._last_data:.2f} s")
            return []
        data = self._read_fifo_bytes(n * FRAME)
        temp = struct.unpack(">h", bytes(self.bus.read_i2c_block_data(a, regs.TEMP_OUT_H, 2)))
        self._last_data, out, why = m, [], ""
        for t, w in zip(
            self._stamp(n, self._wall0 + m - self._mono0),
            struct.iter_unpack(">6h", data),
            strict=True,
        ):
            why = self._bad(w, m)
            if why:
                self.counts["bad_frames"] += 1  # dropped; its index still counts
            else:
                out.append(self._scale(t, w, temp[0]))
        if not out:
            raise _BadDataError(why)
        return out

    def _read_fifo_bytes(self, nbytes: int) -> bytes:
        a = self.cfg.address
        if callable(getattr(self.bus, "i2c_rdwr", None)):  # one transfer of any length
            from smbus2 import i2c_msg

            rd = i2c_msg.read(a, nbytes)
            self.bus.i2c_rdwr(i2c_msg.write(a, [regs.FIFO_R_W]), rd)
            return bytes(rd)
        return b"".join(
            bytes(self.bus.read_i2c_block_data(a, regs.FIFO_R_W, min(_BLOCK, nbytes - i)))
            for i in range(0, nbytes, _BLOCK)
        )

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
        k0, T, t_a = self._k - self._k_a, self.period_s, self._t_a
        times = [t_a + (k0 + i) * T for i in range(n)]  # type: ignore[operator]
        self._k += n
        self._last_t = times[-1]
        return times

    def _anchor(self, t_first: float) -> None:
        """Frame ``k`` at ``t_first``; when that steps back, only half a period per poll."""
        t_a = max(t_first, self._last_t + 0.5 * self.period_s)
        self._t_a, self._k_a, self._late = t_a, self._k, 0
        if self._t_ref is None:
            self._t_ref, self._k_ref = self._t_a, self._k


class Mpu9250Source:
    """``RawImu`` at the configured rate, so the IMU service can ``for raw in source: emit(raw)``.

    ``stopped(timeout)`` waits up to ``timeout`` s and says whether to stop (``StopFlag.wait``;
    default: sleep, never stop). Burst mode reads on a schedule of the device clock and, after a
    stall, restarts it (``late``) rather than re-reading the registers in a rush. FIFO mode
    polls when a quarter of the FIFO has filled, at most every 20 ms. A HardwareError ends it.
    """

    def __init__(
        self, dev: Mpu9250, imu: str = "0", stopped: Callable[[float], bool] | None = None
    ) -> None:
        self.dev, self.imu, self.seq = dev, imu, 0
        self.stopped = stopped or (lambda timeout: dev.sleep(max(timeout, 0.0)) or False)
        self.counts = dev.counts

    def __iter__(self) -> Iterator[RawImu]:
        if self.dev.part is None:
            self.dev.open()
        return self._fifo() if self.dev.cfg.use_fifo else self._burst()

    def __enter__(self) -> Mpu9250Source:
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
        frames = self.dev.part.fifo_bytes // FRAME  # type: ignore[union-attr]
        poll_s = min(0.02, 0.25 * frames / self.dev.cfg.rate_hz)
        while not self.stopped(poll_s):
            for r in self.dev.read_fifo():
                yield self._raw(r)


def open_mpu9250(
    cfg: Mpu9250Config, imu: str = "0", stopped: Callable[[float], bool] | None = None
) -> Mpu9250Source:
    """Open ``/dev/i2c-{cfg.bus}`` and the part on it; every failure is a one-line HardwareError."""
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
    dev = Mpu9250(bus, cfg)
    try:
        dev.open()
    except HardwareError:
        bus.close()
        raise
    return Mpu9250Source(dev, imu, stopped)
