# Bosch BNO055 over I2C: start-up, calibration offsets, axis remap, fusion outputs.
# Register map, scales and timing: docs/FACTS.md A (datasheet BST-BNO055-DS000, Bosch
# BNO055_driver, Adafruit and Hinch's drivers). The chip has no EEPROM: the offsets are
# written at every start, in CONFIG mode, before the fusion mode (thesis uC_IMU_Node.ino).
#
# Nothing here sleeps: configure() and read_offsets() are generators that yield the
# milliseconds to wait before their next step, so the node's loop keeps serving its link
# while the chip resets or switches modes (run_steps() runs one to the end with sleep_ms).
# read() fills preallocated buffers and decodes into a preallocated array: no allocation.
from array import array
from time import sleep_ms

from micropython import const

ADDRESS = const(0x28)  # COM3 low; the Adafruit board's default (FACTS A6)
CHIP_ID = const(0xA0)

# Page 0 registers (FACTS A1)
_CHIP_ID = const(0x00)
_PAGE_ID = const(0x07)
_ACC_DATA = const(0x08)  # first register of the burst: ACC MAG GYR EUL QUA LIA GRV ... OPR_MODE
_OPR_MODE = const(0x3D)
_PWR_MODE = const(0x3E)
_SYS_TRIGGER = const(0x3F)
_UNIT_SEL = const(0x3B)
_AXIS_MAP_CONFIG = const(0x41)
_AXIS_MAP_SIGN = const(0x42)
_OFFSETS = const(0x55)  # ACC x y z, MAG x y z, GYR x y z, ACC radius, MAG radius (FACTS A4)
OFFSET_BYTES = const(22)

# OPR_MODE values (DS Table 3-5, FACTS A2). AMG: the three sensors, no fusion: the only
# mode whose gyro rates are not held at zero under slow motion (FACTS A8), uncompensated
# (DS 3.6: the node takes the offsets off itself)
CONFIG = const(0x00)
AMG = const(0x07)
IMU = const(0x08)
COMPASS = const(0x09)
M4G = const(0x0A)
NDOF_FMC_OFF = const(0x0B)
NDOF = const(0x0C)
MODES = {
    "AMG": AMG,
    "IMU": IMU,
    "COMPASS": COMPASS,
    "M4G": M4G,
    "NDOF_FMC_OFF": NDOF_FMC_OFF,
    "NDOF": NDOF,
}

_PWR_NORMAL = const(0x00)
_RST_SYS = const(0x20)  # SYS_TRIGGER bit 5
_UNITS = const(0x00)  # UNIT_SEL: m/s², dps, degrees, °C, Windows orientation (FACTS A3)

# Waits in ms (DS p.21 Table 3-6: CONFIG -> any 7 ms, any -> CONFIG 19 ms; reset: 650 ms
# typical in Adafruit's and Hinch's drivers, FACTS A5), each with a margin.
TO_CONFIG_MS = const(20)
FROM_CONFIG_MS = const(10)
RESET_MS = const(650)
POLL_MS = const(10)  # while waiting for the chip to answer

# AXIS_MAP_CONFIG, AXIS_MAP_SIGN for the placements P0..P7 (DS p.25; FACTS A2); P1 is the
# chip's default.
PLACEMENTS = (
    (0x21, 0x04),
    (0x24, 0x00),
    (0x24, 0x06),
    (0x21, 0x02),
    (0x24, 0x03),
    (0x21, 0x01),
    (0x21, 0x07),
    (0x24, 0x05),
)

# The burst from ACC_DATA (0x08) to OPR_MODE (0x3D): byte offsets of what read() uses
_BURST = const(_OPR_MODE - _ACC_DATA + 1)  # 54 bytes
_B_MAG = const(0x0E - _ACC_DATA)
_B_QUA = const(0x20 - _ACC_DATA)
_B_CALIB = const(0x35 - _ACC_DATA)
_B_SYS_STATUS = const(0x39 - _ACC_DATA)
_B_SYS_ERR = const(0x3A - _ACC_DATA)
_B_OPR_MODE = const(_OPR_MODE - _ACC_DATA)

# raw[] after read(): int16 LSB values, in this order
MAG = const(0)  # x y z: 16 LSB = 1 µT
GYR = const(3)  # x y z: 16 LSB = 1 dps
QUA = const(6)  # w x y z: 2**14 LSB = 1
LIA = const(10)  # x y z: 100 LSB = 1 m/s² (linear acceleration, gravity removed)
GRV = const(13)  # x y z: 100 LSB = 1 m/s²
ACC = const(16)  # x y z: 100 LSB = 1 m/s² (the specific force: gravity included)
_RAW = const(19)
_NORM2_LO = const(13589545)  # (2**14 / 4)**2 · 0.9**2: |q| >= 0.9
_NORM2_HI = const(20300431)  # (2**14 / 4)**2 · 1.1**2: |q| <= 1.1

# Scales to SI (FACTS A3). The gyro is read in dps and converted here: 16 LSB/dps, which the
# 900 LSB/(rad/s) of the rps setting does not match (the thesis sent dps as rad/s).
QUA_SCALE = 1 / 16384
GYR_TO_RAD_S = 3.141592653589793 / (180 * 16)
LIA_TO_M_S2 = 1 / 100  # LIA, GRV and ACC alike
MAG_TO_TESLA = 1e-6 / 16

_OFFSET_FIELDS = (("accel", 3), ("mag", 3), ("gyro", 3), ("accel_radius", 1), ("mag_radius", 1))


class BNO055Error(Exception):
    """The chip is absent, is not a BNO055, or did not take its configuration."""


def axis_map(placement):
    """(AXIS_MAP_CONFIG, AXIS_MAP_SIGN) for a placement 0..7 or "P0".."P7", or
    [config, sign] raw values."""
    if isinstance(placement, str) and len(placement) == 2 and placement[0] == "P":
        placement = ord(placement[1]) - 48  # "P5" -> 5 (a non-digit fails the range check)
    if isinstance(placement, int) and not isinstance(placement, bool):
        if not 0 <= placement <= 7:
            raise ValueError("placement must be 0..7 or P0..P7, not %r" % placement)
        return PLACEMENTS[placement]
    if (
        isinstance(placement, (list, tuple))
        and len(placement) == 2
        and all(isinstance(v, int) for v in placement)
        and 0 <= placement[0] <= 0x3F
        and 0 <= placement[1] <= 0x07
    ):
        return placement[0], placement[1]
    raise ValueError(
        "placement must be 0..7, P0..P7 or [AXIS_MAP_CONFIG, AXIS_MAP_SIGN], not %r" % (placement,)
    )


def output_offsets(offsets, placement):
    """The offsets dict's accel, mag and gyro vectors (chip LSB, the chip's own axes) in the
    output frame of `placement`'s axis map (DS p.24: output axis i = chip axis AXIS_MAP_CONFIG
    bits 2i+1:2i, negated by AXIS_MAP_SIGN bit 2-i): what a non-fusion mode's data, which the
    chip does not compensate (DS 3.6), have to lose. Three tuples of 3 ints."""
    cfg, sign = axis_map(placement)
    out = []
    for name in ("accel", "mag", "gyro"):
        v = offsets[name]
        out.append(
            tuple(
                -v[(cfg >> (2 * i)) & 3] if (sign >> (2 - i)) & 1 else v[(cfg >> (2 * i)) & 3]
                for i in range(3)
            )
        )
    return tuple(out)


def pack_offsets(offsets):
    """{"accel": [x, y, z], "mag": [...], "gyro": [...], "accel_radius": r, "mag_radius": r}
    (chip LSB units) -> the 22 bytes of 0x55..0x6A, little-endian (FACTS A4)."""
    out = bytearray(OFFSET_BYTES)
    i = 0
    for name, n in _OFFSET_FIELDS:
        v = offsets.get(name)
        vals = [v] if n == 1 else v
        if (
            not isinstance(vals, (list, tuple))
            or len(vals) != n
            or not all(
                isinstance(x, int) and not isinstance(x, bool) and -32768 <= x <= 32767
                for x in vals
            )
        ):
            raise ValueError(
                "offsets.%s must be %s" % (name, "an int16" if n == 1 else "%d int16 values" % n)
            )
        for x in vals:
            out[i] = x & 0xFF
            out[i + 1] = (x >> 8) & 0xFF
            i += 2
    return out


def unpack_offsets(buf):
    """The 22 offset bytes -> the dict pack_offsets() takes."""
    d = {}
    i = 0
    for name, n in _OFFSET_FIELDS:
        vals = []
        for _ in range(n):
            vals.append(_s16(buf, i))
            i += 2
        d[name] = vals[0] if n == 1 else vals
    return d


def format_offsets(d):
    """The offsets dict as one line, in a fixed order."""
    return "accel %s mag %s gyro %s radius accel %d mag %d" % (
        d["accel"],
        d["mag"],
        d["gyro"],
        d["accel_radius"],
        d["mag_radius"],
    )


def _s16(b, i):
    v = b[i] | (b[i + 1] << 8)
    return v - 0x10000 if v & 0x8000 else v


def run_steps(steps):
    """Run a configure()/read_offsets() generator to the end, sleeping between steps."""
    for ms in steps:
        sleep_ms(ms)


class BNO055:
    def __init__(self, i2c, address=ADDRESS, retries=2):
        self._i2c = i2c
        self.address = address
        self.retries = retries  # extra attempts of a failed read before it raises
        self.mode = NDOF
        self.retried = 0  # reads that succeeded only on a retry, since start
        self.raw = array("h", [0] * _RAW)
        self._burst = bytearray(_BURST)
        self._one = bytearray(1)
        self._offsets = bytearray(OFFSET_BYTES)
        self._check = bytearray(OFFSET_BYTES)

    # -- register access ----------------------------------------------------------------------
    def _read_u8(self, reg):
        self._i2c.readfrom_mem_into(self.address, reg, self._one)
        return self._one[0]

    def _write_u8(self, reg, value):
        self._one[0] = value
        self._i2c.writeto_mem(self.address, reg, self._one)

    # -- start-up -------------------------------------------------------------------------
    def configure(self, offsets=None, placement=1, mode=NDOF, boot_ms=1000):
        """Generator: reset, units, axis remap, offsets (checked by read-back), `mode`.

        Yields ms to wait; raises BNO055Error (absent chip, wrong chip, a register that did
        not take its value) or OSError (a transfer that failed)."""
        remap = axis_map(placement)
        packed = pack_offsets(offsets) if offsets is not None else None
        self.mode = mode
        yield from self._wait_for_chip(boot_ms)
        self._write_u8(_OPR_MODE, CONFIG)
        yield TO_CONFIG_MS
        try:
            self._write_u8(_SYS_TRIGGER, _RST_SYS)
        except OSError:  # the chip may reset before it ACKs (FACTS A5)
            pass
        yield RESET_MS
        yield from self._wait_for_chip(boot_ms)
        # After a reset the chip is in CONFIG, page 0: everything below is writable.
        self._write_u8(_PAGE_ID, 0)
        self._write_u8(_PWR_MODE, _PWR_NORMAL)
        self._write_u8(_UNIT_SEL, _UNITS)
        self._set_checked(_AXIS_MAP_CONFIG, remap[0], "AXIS_MAP_CONFIG")
        self._set_checked(_AXIS_MAP_SIGN, remap[1], "AXIS_MAP_SIGN")
        if packed is not None:
            self._i2c.writeto_mem(self.address, _OFFSETS, packed)
            self._i2c.readfrom_mem_into(self.address, _OFFSETS, self._check)
            if self._check != packed:
                raise BNO055Error(
                    "calibration offsets read back as %s, written %s"
                    % (unpack_offsets(self._check), unpack_offsets(packed))
                )
        self._write_u8(_OPR_MODE, mode)
        yield FROM_CONFIG_MS
        got = self._read_u8(_OPR_MODE) & 0x0F
        if got != mode:
            raise BNO055Error("OPR_MODE reads 0x%02x after writing 0x%02x" % (got, mode))

    def _wait_for_chip(self, boot_ms):
        waited = 0
        got = None
        while True:
            try:
                got = self._read_u8(_CHIP_ID)
            except OSError:  # no ACK while it boots
                got = None
            if got == CHIP_ID:
                return
            if waited >= boot_ms:
                if got is None:
                    raise BNO055Error(
                        "no answer at I2C address 0x%02x within %d ms" % (self.address, boot_ms)
                    )
                raise BNO055Error(
                    "chip id 0x%02x at 0x%02x: not a BNO055 (0x%02x)" % (got, self.address, CHIP_ID)
                )
            yield POLL_MS
            waited += POLL_MS

    def _set_checked(self, reg, value, name):
        self._write_u8(reg, value)
        got = self._read_u8(reg)
        if got != value:  # e.g. an axis map with two axes on one is rejected (DS p.24)
            raise BNO055Error("%s rejected 0x%02x (reads 0x%02x)" % (name, value, got))

    def read_offsets(self):
        """Generator: the chip's current calibration offsets (CONFIG mode, then back).
        Afterwards offsets() returns them."""
        self._write_u8(_OPR_MODE, CONFIG)
        yield TO_CONFIG_MS
        self._i2c.readfrom_mem_into(self.address, _OFFSETS, self._offsets)
        self._write_u8(_OPR_MODE, self.mode)
        yield FROM_CONFIG_MS

    def offsets(self):
        return unpack_offsets(self._offsets)

    # -- running ----------------------------------------------------------------------------
    def read(self):
        """One burst of every output into raw[]; retries a failed transfer `retries` times,
        then raises its OSError (ENODEV: no ACK, ETIMEDOUT: clock stretched too long)."""
        tries = 0
        while True:
            try:
                self._i2c.readfrom_mem_into(self.address, _ACC_DATA, self._burst)
                break
            except OSError:
                tries += 1
                if tries > self.retries:
                    raise
        if tries:
            self.retried += 1
        b = self._burst
        raw = self.raw
        k = 0
        while k < _RAW:  # ACC at 0; MAG GYR at 6..17; EUL skipped; QUA LIA GRV from 24
            if k < QUA:
                i = _B_MAG + 2 * k
            elif k < ACC:
                i = _B_QUA + 2 * (k - QUA)
            else:
                i = 2 * (k - ACC)
            v = b[i] | (b[i + 1] << 8)
            raw[k] = v - 0x10000 if v & 0x8000 else v
            k += 1

    def operating(self):
        """True when the last burst says the chip is still in the mode configured (a reset
        or brown-out puts it back in CONFIG, where every output reads zero)."""
        return self._burst[_B_OPR_MODE] & 0x0F == self.mode

    def opr_mode(self):
        return self._burst[_B_OPR_MODE]

    def fusion(self):
        """True in a fusion mode (QUA, LIA, GRV and the fused rates are the chip's fusion's;
        in AMG the data are the sensors' own, uncompensated: DS 3.6)."""
        return self.mode >= IMU

    def quaternion_ok(self):
        """The fused quaternion of the last burst has a norm near 1 (zero while fusion
        starts or in CONFIG). Squares of raw/4 keep the sum a small int on the ESP32."""
        raw = self.raw
        s = 0
        k = QUA
        while k < QUA + 4:
            v = raw[k] >> 2
            s += v * v
            k += 1
        return _NORM2_LO <= s <= _NORM2_HI

    def calibration(self):
        """CALIB_STAT of the last burst: sys, gyro, accel, mag, 0..3 each (FACTS A1)."""
        c = self._burst[_B_CALIB]
        return (c >> 6) & 3, (c >> 4) & 3, (c >> 2) & 3, c & 3

    def sys_status(self):
        """SYS_STATUS of the last burst: 1 system error, 5 fusion running (FACTS A1)."""
        return self._burst[_B_SYS_STATUS]

    def sys_err(self):
        return self._burst[_B_SYS_ERR]
