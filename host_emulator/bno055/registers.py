"""The BNO055's register map and values (FACTS A1–A4; DS = Bosch BST-BNO055-DS000 datasheet),
the remap matrices of AXIS_MAP_CONFIG/SIGN, and the int16 packing of its data registers."""

import collections
import struct

ADDRESS = 0x28  # COM3 low (Adafruit default); 0x29 with COM3 high (FACTS A6)

# -- page 0 (FACTS A1) -------------------------------------------------------------------------
CHIP_ID, ACC_ID, MAG_ID, GYR_ID = 0x00, 0x01, 0x02, 0x03
SW_REV_LSB, SW_REV_MSB, BL_REV, PAGE_ID = 0x04, 0x05, 0x06, 0x07
ACC_DATA, MAG_DATA, GYR_DATA, EUL_DATA = 0x08, 0x0E, 0x14, 0x1A
QUA_DATA, LIA_DATA, GRV_DATA, TEMP = 0x20, 0x28, 0x2E, 0x34
CALIB_STAT, ST_RESULT, INT_STA, SYS_CLK_STATUS = 0x35, 0x36, 0x37, 0x38
SYS_STATUS, SYS_ERR, UNIT_SEL, OPR_MODE = 0x39, 0x3A, 0x3B, 0x3D
PWR_MODE, SYS_TRIGGER, TEMP_SOURCE = 0x3E, 0x3F, 0x40
AXIS_MAP_CONFIG, AXIS_MAP_SIGN = 0x41, 0x42
SIC_MATRIX = 0x43  # 9 × int16, 0x43–0x54
ACC_OFFSET, MAG_OFFSET, GYR_OFFSET = 0x55, 0x5B, 0x61
ACC_RADIUS, MAG_RADIUS = 0x67, 0x69
OFFSETS_END = 0x6B  # 22 bytes 0x55–0x6A (FACTS A4)

# -- page 1 (DS 4.2/4.3; defaults from the DS register map, not checked against FACTS) ---------
ACC_CONFIG, MAG_CONFIG, GYR_CONFIG0, GYR_CONFIG1 = 0x08, 0x09, 0x0A, 0x0B
INT_MSK, INT_EN = 0x0F, 0x10
UNIQUE_ID = 0x50  # 16 bytes
PAGE1_CONFIG = range(0x08, 0x20)
PAGE1_DEFAULTS = {
    ACC_CONFIG: 0x0D,
    MAG_CONFIG: 0x0B,
    GYR_CONFIG0: 0x38,
    GYR_CONFIG1: 0x00,
    0x11: 0x14,
    0x12: 0x03,
    0x13: 0x0F,
    0x14: 0xC0,
    0x15: 0x0A,
    0x16: 0x0B,
    0x18: 0x01,
    0x19: 0x19,
    0x1A: 0x01,
    0x1B: 0x19,
    0x1C: 0x01,
    0x1D: 0x19,
    0x1E: 0x04,
    0x1F: 0x0A,
}

# -- values ------------------------------------------------------------------------------------
CHIP_ID_VALUE, ACC_ID_VALUE, MAG_ID_VALUE, GYR_ID_VALUE = 0xA0, 0xFB, 0x32, 0x0F
SW_REV_VALUE, BL_REV_VALUE = 0x0311, 0x15  # firmware 3.11 as shipped on most boards
ST_ALL_PASSED = 0x0F
UNIT_SEL_DEFAULT = 0x80  # DS Table 4-2 (FACTS "could not confirm" 4): bits 0–4 zero anyway
AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT = 0x24, 0x00

CONFIG, ACCONLY, MAGONLY, GYRONLY, ACCMAG, ACCGYRO, MAGGYRO, AMG = range(8)
IMU, COMPASS, M4G, NDOF_FMC_OFF, NDOF = 0x08, 0x09, 0x0A, 0x0B, 0x0C
MODE_SENSORS = {
    CONFIG: "",
    ACCONLY: "a",
    MAGONLY: "m",
    GYRONLY: "g",
    ACCMAG: "am",
    ACCGYRO: "ag",
    MAGGYRO: "mg",
    AMG: "amg",
    IMU: "ag",
    COMPASS: "am",
    M4G: "am",
    NDOF_FMC_OFF: "amg",
    NDOF: "amg",
}
FUSION = frozenset((IMU, COMPASS, M4G, NDOF_FMC_OFF, NDOF))
ABSOLUTE = frozenset((COMPASS, NDOF_FMC_OFF, NDOF))
CAL_GYRO = frozenset((IMU, NDOF_FMC_OFF, NDOF))
CAL_MAG = frozenset((COMPASS, M4G, NDOF_FMC_OFF, NDOF))
SYS_SENSORS = {IMU: "ga", COMPASS: "am", M4G: "am", NDOF_FMC_OFF: "gam", NDOF: "gam"}

SWITCH_FROM_CONFIG_US = 7_000  # DS Table 3-6
SWITCH_TO_CONFIG_US = 19_000
SELF_TEST_US = 400_000  # SYS_TRIGGER bit0: SYS_STATUS 4 for this long (not in FACTS: a guess)

SYS_IDLE, SYS_ERROR, SYS_SELF_TEST, SYS_FUSION, SYS_NO_FUSION = 0, 1, 4, 5, 6
TRIG_SELF_TEST, TRIG_RST_SYS, TRIG_RST_INT, TRIG_CLK_SEL = 0x01, 0x20, 0x40, 0x80

# placements: (AXIS_MAP_CONFIG, AXIS_MAP_SIGN) of the remap that corrects them (FACTS A2)
PLACEMENTS = {
    "P0": (0x21, 0x04),
    "P1": (0x24, 0x00),
    "P2": (0x24, 0x06),
    "P3": (0x21, 0x02),
    "P4": (0x24, 0x03),
    "P5": (0x21, 0x01),
    "P6": (0x21, 0x07),
    "P7": (0x24, 0x05),
}

# scales (FACTS A3)
ACC_LSB_PER_MS2, ACC_LSB_PER_MG = 100, 1
GYR_LSB_PER_DPS, GYR_LSB_PER_RPS = 16, 900
EUL_LSB_PER_DEG, EUL_LSB_PER_RAD = 16, 900
MAG_LSB_PER_UT = 16
QUA_LSB = 1 << 14
ACC_RANGE_G = (2, 4, 8, 16)  # ACC_Config bits 1:0
GYR_RANGE_DPS = (2000, 1000, 500, 250, 125)  # GYR_Config0 bits 2:0
FUSION_ACC_RANGE_G, FUSION_GYR_RANGE_DPS = 4, 2000  # fusion modes set these themselves
MAG_RANGE_UT = (1300.0, 1300.0, 2500.0)

# the thesis' averaged offsets (SPEC §4), as the chip's default biases
THESIS_ACC_OFFSETS = (-22, -13, -29)  # 0.01 m/s² (m/s² units)
THESIS_GYR_OFFSETS = (-2, -2, 1)  # 1/16 dps
THESIS_MAG_OFFSETS = (-1820, 230, 70)  # 1/16 µT
THESIS_ACC_RADIUS, THESIS_MAG_RADIUS = 1000, 816

Write = collections.namedtuple("Write", "t_us reg data page")
Read = collections.namedtuple("Read", "t_us reg n page")


def remap_matrix(config, sign):
    """A with output = A·chip (DS p.24), or None for an invalid AXIS_MAP_CONFIG."""
    axes = [(config >> (2 * i)) & 3 for i in range(3)]  # x bits 1:0, y 3:2, z 5:4
    if 3 in axes or len(set(axes)) != 3:
        return None
    neg = [(sign >> 2) & 1, (sign >> 1) & 1, sign & 1]  # bit2 x, bit1 y, bit0 z
    return tuple(
        tuple((-1.0 if neg[i] else 1.0) if j == axes[i] else 0.0 for j in range(3))
        for i in range(3)
    )


def clamp_i16(x):
    v = int(round(x))
    return -32768 if v < -32768 else 32767 if v > 32767 else v


def pack_i16(vals):
    """Little-endian int16s (the chip's LSB-first data registers), each clamped."""
    # clamp_i16 written out (a sample packs eight vectors)
    return bytearray(
        struct.pack(
            "<%dh" % len(vals),
            *[-32768 if v < -32768 else 32767 if v > 32767 else v for v in map(round, vals)],
        )
    )


def unpack_i16(b, off):
    v = b[off] | (b[off + 1] << 8)
    return v - 0x10000 if v & 0x8000 else v
