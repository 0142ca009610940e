"""MPU-9250 / -9255 / -6500 / -6050 on I2C: configure, read by burst or FIFO, recover from faults.

Datasheets (InvenSense; addresses and fields in :mod:`chairodom.adapters.hw.mpu9250_regs`):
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

The fault handling, frame checks, FIFO time stamps and the source are shared with the ICM
parts: :mod:`chairodom.adapters.hw.imu_i2c`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from chairodom.adapters.hw import mpu9250_regs as regs
from chairodom.adapters.hw.imu_i2c import (
    COUNTS,
    Frame,
    I2cImu,
    ImuConfig,
    ImuSource,
    Reading,
    open_i2c_imu,
    pick_dlpf,
)
from chairodom.common.errors import ConfigError

__all__ = ["COUNTS", "Mpu9250", "Mpu9250Config", "Mpu9250Source", "Reading", "open_mpu9250"]

FRAME = 12  # FIFO frame: accel x y z, gyro x y z (big-endian int16)
FIFO_FRAMES = regs.PARTS[0x71].fifo_bytes // FRAME  # whole frames in an MPU-9250's FIFO: 42
_BLOCK = 32 // FRAME * FRAME  # FIFO bytes per read_i2c_block_data (smbus2 reads <= 32)
_RATE = regs.INTERNAL_RATE_HZ


def _check(cfg: ImuConfig) -> None:
    """The MPU tables: ConfigError for what the MPU family cannot do."""
    if cfg.dlpf_hz is not None and cfg.dlpf_hz not in regs.DLPF_CFG:
        raise ConfigError(f"dlpf_hz {cfg.dlpf_hz:g}: one of {list(regs.DLPF_CFG)}")
    for name, table in (("gyro_fs_dps", regs.GYRO_FS_SEL), ("accel_fs_g", regs.ACCEL_FS_SEL)):
        if getattr(cfg, name) not in table:
            raise ConfigError(f"{name} {getattr(cfg, name):g}: one of {list(table)}")
    rate = cfg.rate_hz
    if not (math.isfinite(rate) and _RATE / 256 <= rate <= _RATE):
        raise ConfigError(f"rate_hz {rate!r}: 3.90625 to 1000 Hz (1 kHz / (1 + SMPLRT_DIV))")
    if abs(_RATE / (round(_RATE / rate)) - rate) > 1e-9 * rate:
        near = sorted({_RATE / math.floor(_RATE / rate), _RATE / math.ceil(_RATE / rate)})
        raise ConfigError(f"rate_hz {rate:g} is not 1 kHz / (1 + N): nearest {near} Hz")


@dataclass(frozen=True)
class Mpu9250Config(ImuConfig):
    """An :class:`ImuConfig` checked against the MPU tables when made (DLPF 41 Hz unless
    told): ``dlpf_hz`` 184, 92, 41, 20, 10 or 5 (keep below rate_hz / 2), ODR 1 kHz / (1 + N)."""

    dlpf_hz: float | None = 41

    def __post_init__(self) -> None:
        super().__post_init__()
        _check(self)

    @property
    def smplrt_div(self) -> int:
        return round(_RATE / self.rate_hz) - 1


class Mpu9250(I2cImu):
    """An MPU-9250, -9255, -6500 or -6050 on ``bus`` (see :class:`I2cImu`)."""

    family = "MPU"
    PARTS = regs.PARTS
    WHOAMI_REG = regs.WHO_AM_I
    frame_bytes = FRAME
    part: regs.Part | None

    def check_config(self, cfg: ImuConfig) -> None:
        _check(cfg)

    def config_writes(self, part: regs.Part) -> list[tuple[int, int, int]]:
        """``(register, value, mask checked on read-back)`` for this configuration and part."""
        c, fs = self.cfg, regs.FS_SHIFT
        dlpf = pick_dlpf("MPU", {v: k for k, v in regs.DLPF_CFG.items()}, c.rate_hz, c.dlpf_hz)
        writes = [
            (regs.PWR_MGMT_1, regs.CLKSEL_PLL, 0x7F),  # awake, PLL clock
            (regs.SMPLRT_DIV, round(_RATE / c.rate_hz) - 1, 0xFF),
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
        part = self._identify(bus.read_byte_data(a, regs.WHO_AM_I))
        self._reset(regs.PWR_MGMT_1, regs.H_RESET, regs.RESET_WAIT_S, "H_RESET")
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
        self._readback(writes, lambda reg: bus.read_byte_data(a, reg))
        self.part, self._temp_k, self._temp_0 = part, part.temp_lsb_per_c, part.temp_offset_c
        self._set_scales(
            regs.ACCEL_LSB_PER_G[self.cfg.accel_fs_g], regs.GYRO_LSB_PER_DPS[self.cfg.gyro_fs_dps]
        )

    def _read_whoami(self) -> int:
        return self.bus.read_byte_data(self.cfg.address, regs.WHO_AM_I)

    def _burst_words(self) -> tuple[tuple[int, ...], float | None]:
        data = self.bus.read_i2c_block_data(self.cfg.address, regs.ACCEL_XOUT_H, regs.BURST_BYTES)
        w = struct.unpack(">7h", bytes(data))
        return w[:3] + w[4:], w[3] / self._temp_k + self._temp_0

    def _fifo_start(self) -> None:
        """Channels off, reset, channels on (a reset while filling can corrupt the FIFO)."""
        a = self.cfg.address
        self.bus.write_byte_data(a, regs.FIFO_EN, 0)
        self.bus.write_byte_data(a, regs.USER_CTRL, regs.FIFO_RST)
        self.bus.write_byte_data(a, regs.FIFO_EN, regs.FIFO_ACCEL | regs.FIFO_GYRO)
        self.bus.write_byte_data(a, regs.USER_CTRL, regs.USER_FIFO_EN)
        self.bus.read_byte_data(a, regs.INT_STATUS)  # clears a stale overflow flag

    def _fifo_status(self) -> tuple[bool, int]:
        a = self.cfg.address
        status = self.bus.read_byte_data(a, regs.INT_STATUS)
        hi, lo = self.bus.read_i2c_block_data(a, regs.FIFO_COUNTH, 2)
        return bool(status & regs.FIFO_OFLOW), (hi << 8) | lo

    def _fifo_read(self, nbytes: int) -> bytes:
        return self._block_read(regs.FIFO_R_W, nbytes, _BLOCK)

    def _fifo_decode(self, data: bytes) -> list[Frame]:
        raw = self.bus.read_i2c_block_data(self.cfg.address, regs.TEMP_OUT_H, 2)
        temp_c = struct.unpack(">h", bytes(raw))[0] / self._temp_k + self._temp_0
        return [Frame(w, temp_c) for w in struct.iter_unpack(">6h", data)]


Mpu9250Source = ImuSource  # the source works for every part; the old name stays
open_mpu9250 = open_i2c_imu  # finds whichever supported part is at the address
