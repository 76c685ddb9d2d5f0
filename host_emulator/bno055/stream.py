"""The BNO055 model driven directly, without a bus or a board: configured as the IMU board
configures it (the thesis' offsets, the mode), then read at 100 Hz, its registers in SI units
in the output frame. For benches and tests of the model itself (bench/attitude.py).

    with direct_clock():
        chip = BNO055(sea.SineSea(), booted=True)
        samples = read_stream(chip, seconds=30)      # [Sample, ...]

A Sample holds what one 100 Hz burst gives: t (s, the sample's time), q (w, x, y, z; QUA),
gyr (rad/s), acc, lia, grv (m/s²), mag (µT), all as the chip reports them in its mode (zeros
for what the mode does not give).
"""

import contextlib
import math
import struct

from host_emulator import clock
from host_emulator.bno055.registers import (
    ACC_DATA,
    ACC_LSB_PER_MS2,
    ACC_OFFSET,
    CONFIG,
    GRV_DATA,
    GYR_DATA,
    GYR_LSB_PER_DPS,
    LIA_DATA,
    MAG_DATA,
    MAG_LSB_PER_UT,
    NDOF,
    OPR_MODE,
    QUA_DATA,
    QUA_LSB,
    SWITCH_FROM_CONFIG_US,
    SWITCH_TO_CONFIG_US,
    THESIS_ACC_OFFSETS,
    THESIS_ACC_RADIUS,
    THESIS_GYR_OFFSETS,
    THESIS_MAG_OFFSETS,
    THESIS_MAG_RADIUS,
)

PERIOD_US = 10_000  # the IMU board's 100 Hz
RAD_PER_DPS = math.pi / 180
THESIS_OFFSETS = struct.pack(
    "<11h",
    *THESIS_ACC_OFFSETS,
    *THESIS_MAG_OFFSETS,
    *THESIS_GYR_OFFSETS,
    THESIS_ACC_RADIUS,
    THESIS_MAG_RADIUS,
)


class Sample:
    __slots__ = ("t", "q", "gyr", "acc", "lia", "grv", "mag")

    def __init__(self, t, q, gyr, acc, lia, grv, mag):
        self.t, self.q, self.gyr, self.acc, self.lia, self.grv, self.mag = (
            t,
            q,
            gyr,
            acc,
            lia,
            grv,
            mag,
        )


@contextlib.contextmanager
def direct_clock(start_us=0):
    """A virtual clock of its own for the time this block runs (the chip reads the time)."""
    c = clock.VirtualClock(start_us)
    prev = clock.get()
    clock.use(c)
    try:
        yield c
    finally:
        clock.use(prev)


def configure(chip, mode=NDOF, offsets=THESIS_OFFSETS):
    """CONFIG, the offsets, then `mode`, waiting each switch's time (FACTS A5)."""
    c = clock.get()
    chip.write(OPR_MODE, bytes((CONFIG,)))
    c.advance_to(c.now_us() + SWITCH_TO_CONFIG_US)
    if offsets is not None:
        chip.write(ACC_OFFSET, offsets)
    chip.write(OPR_MODE, bytes((mode,)))
    c.advance_to(c.now_us() + SWITCH_FROM_CONFIG_US)


def read_sample(chip):
    """One burst (ACC_DATA … GRV_DATA) now, in SI units."""
    raw = chip.read(ACC_DATA, GRV_DATA + 6 - ACC_DATA)

    def vec(reg, n, k):
        return tuple(v / k for v in struct.unpack_from("<%dh" % n, raw, reg - ACC_DATA))

    return Sample(
        chip.sample_us / 1e6,
        vec(QUA_DATA, 4, QUA_LSB),
        tuple(v * RAD_PER_DPS for v in vec(GYR_DATA, 3, GYR_LSB_PER_DPS)),
        vec(ACC_DATA, 3, ACC_LSB_PER_MS2),
        vec(LIA_DATA, 3, ACC_LSB_PER_MS2),
        vec(GRV_DATA, 3, ACC_LSB_PER_MS2),
        vec(MAG_DATA, 3, MAG_LSB_PER_UT),
    )


def read_stream(chip, seconds, mode=NDOF, offsets=THESIS_OFFSETS, period_us=PERIOD_US):
    """Configure the chip (configure()), then read a sample every period_us for `seconds`."""
    configure(chip, mode, offsets)
    c = clock.get()
    out = []
    end = c.now_us() + int(seconds * 1e6)
    while c.now_us() < end:
        c.advance_to(c.now_us() + period_us)
        out.append(read_sample(chip))
    return out
