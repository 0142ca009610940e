"""A register-level fake of the MPU-9250 / -9255 / -6500 / -6050 on I2C, for the driver's tests.

It keeps the 128-register file and behaves as the register maps say where the driver relies
on it (RM-MPU-9250A-00 rev 1.4, RM-MPU-6500A-00 rev 2.1, RM-MPU-6000A-00 rev 4.2): WHO_AM_I per
part (0x71, 0x73, 0x70, 0x68); H_RESET restores the reset values (PWR_MGMT_1 0x01 on the
9250/9255/6500; 0x40, asleep, on the 6050) and the part NACKs for ``reset_busy_s``; SMPLRT_DIV,
DLPF_CFG, FCHOICE_B and the full scales change what it produces; the sensor registers hold the
latest sample of a programmable true motion (specific force in m/s^2, rate in rad/s,
temperature), quantised by the configured full scales, with optional datasheet-sized noise;
the FIFO fills at the ODR when USER_CTRL.FIFO_EN and FIFO_EN say so, in register order, drops
its oldest bytes past 512 (6050: 1024) bytes (9250/6500 with CONFIG.FIFO_MODE: the newest ones)
and sets INT_STATUS.FIFO_OFLOW_INT (cleared by reading); reading FIFO_COUNTH latches the count
(13 bits on the 9250/6500). Block reads auto-increment the address, except at FIFO_R_W, which
keeps popping bytes. The 6500 is the 9250 without the AK8963, which the fake never modelled.

Time comes from an injectable clock (:class:`VirtualClock` by default): samples ``j >= 1`` of
a configuration exist at ``t_config + j / ODR``, ODR scaled by ``clock_scale`` (the part's own
clock error). Not modelled: DLPF filtering and delay, self-test, the auxiliary I2C master, DMP,
the INT pin.

Faults: :meth:`fail_next` (OSError on the next N transactions), :meth:`zero_frames`,
:meth:`stick` (every read returns one frame, writes are lost), :meth:`set_whoami`.
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
import random
import struct
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from chairodom.hw import mpu9250_regs as regs

__all__ = ["PART_WHOAMI", "FakeMpu9250", "VirtualClock", "as_signal"]

Signal = Callable[[float], Sequence[float]]
PART_WHOAMI = {"MPU-9250": 0x71, "MPU-9255": 0x73, "MPU-6500": 0x70, "MPU-6050": 0x68}
GYRO_LSB = tuple(regs.GYRO_LSB_PER_DPS.values())  # by GYRO_FS_SEL
ACCEL_LSB = tuple(regs.ACCEL_LSB_PER_G.values())  # by ACCEL_FS_SEL
GYRO_NOISE_DPS = 0.1  # PS-MPU-9250A-01 table 1 (PS-MPU-6500A-01 p. 7): RMS noise, DLPF 92 Hz
ACCEL_NOISE_G = 0.008  # table 2: 8 mg-rms
_READ_ONLY = {*range(regs.INT_STATUS, 0x61), regs.FIFO_COUNTH, regs.FIFO_COUNTH + 1, regs.WHO_AM_I}
_DATA = range(regs.ACCEL_XOUT_H, regs.GYRO_XOUT_H + 6)
_GYRO_FIFO_BITS = (0x40, 0x20, 0x10)


class VirtualClock:
    """Monotonic time that moves only when told to: ``clock()``, ``clock.sleep(dt)``."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 0.0)


def as_signal(x: Any) -> Signal:
    """A function of time from a callable, a constant vector or ``(t_s, values[n, 3])``."""
    if callable(x):
        return x
    if isinstance(x, tuple) and len(x) == 2 and np.ndim(x[1]) == 2:
        ts, vs = np.asarray(x[0], float), np.asarray(x[1], float)
        return lambda t: [float(np.interp(t, ts, vs[:, i])) for i in range(vs.shape[1])]
    const = [float(v) for v in x]
    return lambda t: const


class FakeMpu9250:
    """The part at ``address``, with the smbus2 methods the driver uses."""

    def __init__(
        self,
        part: str = "MPU-9250",
        *,
        address: int = 0x68,
        clock: Callable[[], float] | None = None,
        acc_m_s2: Any = (0.0, 0.0, 9.80665),
        gyro_rad_s: Any = (0.0, 0.0, 0.0),
        temp_c: float | Callable[[float], float] = 25.0,
        noise: bool = False,
        seed: int = 0,
        clock_scale: float = 1.0,
        rdwr: bool = True,
        gravity_m_s2: float = 9.80665,
        reset_busy_s: float = 0.005,
    ) -> None:
        self.part = regs.PARTS[PART_WHOAMI[part]]
        self.whoami, self.address = self.part.whoami, address
        self.clock = clock if clock is not None else VirtualClock()
        self.acc, self.gyro = as_signal(acc_m_s2), as_signal(gyro_rad_s)
        self.temp = temp_c if callable(temp_c) else (lambda t: float(temp_c))  # type: ignore[misc]
        self.noise, self._rng = noise, random.Random(seed)
        self.clock_scale, self.g, self.reset_busy_s = clock_scale, gravity_m_s2, reset_busy_s
        if not rdwr:
            self.i2c_rdwr = None  # an adapter without I2C_RDWR: the driver must use block reads
        self.transactions, self.samples, self.fifo_frames, self.closed = 0, 0, 0, False
        self.writes: list[tuple[float, int, int]] = []  # (time, register, value)
        self.block_reads: list[tuple[int, int]] = []  # (register, length)
        self.drop_writes: set[int] = set()  # registers whose writes are lost
        self._fail, self._fail_errno, self._zero = 0, errno.EREMOTEIO, 0
        self._stuck: bytes | None = None
        self._stuck_left: int | None = None
        self._reset()
        self._busy_until = -math.inf  # powered up long ago

    # --- fault injection --------------------------------------------------------------------

    def fail_next(self, n: int, err: int = errno.EREMOTEIO) -> None:
        """The next ``n`` transactions raise OSError (EREMOTEIO: the part did not ACK)."""
        self._fail, self._fail_errno = n, err

    def zero_frames(self, n: int) -> None:
        """The next ``n`` reads of sensor data or FIFO bytes return zeros (data still consumed)."""
        self._zero = n

    def stick(self, frame: bytes | None = None, transactions: int | None = None) -> None:
        """Every read returns ``frame`` (default: the current sensor registers), writes are lost;
        for ``transactions`` transactions, or until :meth:`unstick`."""
        self._stuck = (
            bytes(frame) if frame is not None else bytes(self.regs[_DATA.start : _DATA.stop])
        )
        self._stuck_left = transactions

    def unstick(self) -> None:
        self._stuck = None

    def set_whoami(self, value: int) -> None:
        """WHO_AM_I reads ``value`` from now on, resets included."""
        self.whoami = self.regs[regs.WHO_AM_I] = value

    # --- inspection -------------------------------------------------------------------------

    @property
    def odr_hz(self) -> float:
        """Output data rate of the current configuration, by the part's own clock."""
        dlpf, fchoice_b = self.regs[regs.CONFIG] & 0x07, self.regs[regs.GYRO_CONFIG] & 0x03
        base = 32000.0 if fchoice_b and self.part.has_accel_config2 else 8000.0
        base = 1000.0 if 1 <= dlpf <= 6 and base == 8000.0 else base
        return base / (1 + self.regs[regs.SMPLRT_DIV]) * self.clock_scale

    def raw_words(self) -> tuple[int, ...]:
        """ACCEL_XOUT .. GYRO_ZOUT as signed words, without the side effects of a bus read."""
        return struct.unpack_from(">7h", self.regs, regs.ACCEL_XOUT_H)

    @property
    def asleep(self) -> bool:
        return bool(self.regs[regs.PWR_MGMT_1] & regs.SLEEP)

    def close(self) -> None:
        self.closed = True

    # --- smbus2 methods ---------------------------------------------------------------------

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        if self._begin(i2c_addr):
            return self._stuck[0]  # type: ignore[index]
        self._tick()
        return self._read(register)

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        if not self._begin(i2c_addr):
            self._write(register, value)

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        if length > 32:
            raise ValueError("Desired block length over 32 bytes")  # as smbus2
        if self._begin(i2c_addr):
            return self._stuck_bytes(length)
        self.block_reads.append((register, length))
        return self._read_block(register, length)

    def i2c_rdwr(self, *msgs: Any) -> None:
        """Combined transfers: a write sets the register pointer (and writes what follows it);
        a read reads ``len`` bytes from the pointer, as :meth:`read_i2c_block_data`."""
        stuck = self._begin(msgs[0].addr)
        ptr = 0
        for msg in msgs:
            if msg.flags & 0x0001:  # I2C_M_RD
                n = msg.len
                data = self._stuck_bytes(n) if stuck else self._read_block(ptr, n)
                ctypes.memmove(msg.buf, bytes(data), n)
            elif not stuck:
                sent = bytes(msg)
                ptr = sent[0]
                for i, value in enumerate(sent[1:]):
                    self._write((ptr + i) & 0x7F, value)

    # --- the part ---------------------------------------------------------------------------

    def _begin(self, addr: int) -> bool:
        """Start a transaction; True if the bus is stuck."""
        if addr != self.address:
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
        self.transactions += 1
        if self._fail > 0:
            self._fail -= 1
            raise OSError(self._fail_errno, os.strerror(self._fail_errno))
        if self._stuck is not None:
            if self._stuck_left is None or self._stuck_left > 0:
                if self._stuck_left is not None:
                    self._stuck_left -= 1
                return True
            self._stuck = None
        if self.clock() < self._busy_until:
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))  # resetting
        return False

    def _stuck_bytes(self, n: int) -> list[int]:
        frame = self._stuck or b"\0"
        return [frame[i % len(frame)] for i in range(n)]

    def _reset(self) -> None:
        self.regs = bytearray(128)
        self.regs[regs.PWR_MGMT_1] = self.part.power_on_pwr_mgmt_1
        self.regs[regs.WHO_AM_I] = self.whoami
        self.fifo = bytearray()
        self._count_latch = self._last_fifo_byte = 0
        self._busy_until = self.clock() + self.reset_busy_s
        self._regrid()

    def _regrid(self) -> None:
        """A new configuration: its samples start one period from now."""
        self._t0, self._k = self.clock(), 0

    def _write(self, reg: int, value: int) -> None:
        self._tick()  # what was sampled under the old configuration stays
        self.writes.append((self.clock(), reg, value))
        if reg in self.drop_writes or reg in _READ_ONLY:
            return
        if reg == regs.PWR_MGMT_1 and value & regs.H_RESET:
            self._reset()
            return
        if reg == regs.USER_CTRL:
            if value & regs.FIFO_RST:
                self.fifo.clear()
            if value & 0x01:  # SIG_COND_RST
                self.regs[_DATA.start : _DATA.stop] = bytes(len(_DATA))
            value &= ~0x07  # the reset bits clear themselves
        self.regs[reg] = value & 0xFF
        if reg in (regs.PWR_MGMT_1, regs.SMPLRT_DIV, regs.CONFIG, regs.GYRO_CONFIG):
            self._regrid()

    def _read(self, reg: int) -> int:
        if reg == regs.FIFO_R_W:
            if self.fifo:
                self._last_fifo_byte = self.fifo.pop(0)
            return self._last_fifo_byte  # empty: the last byte again (RM-6000 4.31)
        if reg == regs.FIFO_COUNTH:
            self._count_latch = len(self.fifo)
            return (self._count_latch >> 8) & (0x1F if self.part.has_accel_config2 else 0xFF)
        if reg == regs.FIFO_COUNTH + 1:
            return self._count_latch & 0xFF
        value = self.regs[reg]
        if reg == regs.INT_STATUS:
            self.regs[reg] = 0  # cleared by reading
        return value

    def _read_block(self, reg: int, n: int) -> list[int]:
        self._tick()
        out, r = [], reg
        for _ in range(n):
            out.append(self._read(r))
            if r != regs.FIFO_R_W:
                r = (r + 1) & 0x7F
        if self._zero > 0 and (reg == regs.FIFO_R_W or reg in _DATA):
            self._zero -= 1
            return [0] * n
        return out

    @property
    def _fifo_on(self) -> bool:
        return bool(
            self.regs[regs.USER_CTRL] & regs.USER_FIFO_EN and self.regs[regs.FIFO_EN] & 0xF8
        )

    def _tick(self) -> None:
        """Produce every sample due by now (only those that can still matter)."""
        if self.asleep:
            return
        odr = self.odr_hz
        k = math.floor((self.clock() - self._t0) * odr + 1e-9)
        if k <= self._k:
            return
        keep = self.part.fifo_bytes // 6 + 2 if self._fifo_on else 1
        for j in range(max(self._k + 1, k - keep + 1), k + 1):
            self._sample(self._t0 + j / odr)
        self.samples += k - self._k
        self._k = k

    def _q(self, value: float, sigma: float) -> int:
        if self.noise and sigma:
            value += self._rng.gauss(0.0, sigma)
        return max(-32768, min(32767, round(value)))

    def _sample(self, t: float) -> None:
        la = ACCEL_LSB[(self.regs[regs.ACCEL_CONFIG] >> regs.FS_SHIFT) & 3]
        lg = GYRO_LSB[(self.regs[regs.GYRO_CONFIG] >> regs.FS_SHIFT) & 3]
        acc = [self._q(a / self.g * la, ACCEL_NOISE_G * la) for a in self.acc(t)]
        gyro = [self._q(math.degrees(w) * lg, GYRO_NOISE_DPS * lg) for w in self.gyro(t)]
        p = self.part
        temp = self._q((self.temp(t) - p.temp_offset_c) * p.temp_lsb_per_c, 0.0)
        struct.pack_into(">7h", self.regs, regs.ACCEL_XOUT_H, *acc, temp, *gyro)
        self.regs[regs.INT_STATUS] |= 0x01  # data ready
        if self._fifo_on:
            self._push(acc, temp, gyro)

    def _push(self, acc: list[int], temp: int, gyro: list[int]) -> None:
        enabled = self.regs[regs.FIFO_EN]
        frame = struct.pack(">3h", *acc) if enabled & regs.FIFO_ACCEL else b""
        frame += struct.pack(">h", temp) if enabled & regs.FIFO_TEMP else b""
        for bit, value in zip(_GYRO_FIFO_BITS, gyro, strict=True):
            frame += struct.pack(">h", value) if enabled & bit else b""
        self.fifo += frame
        self.fifo_frames += 1
        excess = len(self.fifo) - self.part.fifo_bytes
        if excess > 0:
            stop_when_full = self.regs[regs.CONFIG] & 0x40 and self.part.has_accel_config2
            del self.fifo[slice(self.part.fifo_bytes, None) if stop_when_full else slice(excess)]
            self.regs[regs.INT_STATUS] |= regs.FIFO_OFLOW
