"""Bosch BNO055 at register level (FACTS A), fed by a motion source (host_emulator.sea).

    chip = BNO055(sea.SineSea(), placement="P1")
    board.i2c_bus(scl, sda).attach(0x28, chip)

The chip reads the time itself (`clock.now_us()`); nothing has to step it. Everything it
does is a function of the time and of what the master wrote.

Frames
- The boat's body frame (sea.py): x forward, y left, z up (REP-103); the world: z up, x =
  magnetic north by default (`north_yaw_deg`: the world yaw of magnetic north).
- `placement` ("P0"…"P7", FACTS A2) is how the chip sits on the boat, defined by the remap
  that corrects it: with placement Pn, writing Pn's AXIS_MAP_CONFIG/SIGN makes every output
  come out in the boat's body frame. Formally, let A(cfg, sign) be the remap matrix
  (output = A·chip; row i picks chip axis `cfg` field i, sign bit negates it; DS p.24).
  The chip's own axes are chip = A_Pnᵀ·body, and the outputs are A_reg·chip, i.e.
  A_reg·A_Pnᵀ·body (= body when A_reg = A_Pn). P1 is the chip default (identity, 0x24/0x00).
- Offsets and biases are in the chip's own (sensor) frame, before the remap.
- Fusion outputs: the orientation of the output frame, W = Rz(−north)·R·(A_reg·A_Pnᵀ)ᵀ
  (absolute modes COMPASS, NDOF_FMC_OFF, NDOF) or Rz(−ψ0)·… with ψ0 the yaw when the
  fusion started (relative modes IMU, M4G: heading 0 at start). QUA = W as (w,x,y,z), w ≥ 0.
  An improper remap (det −1) has no quaternion: the fusion then uses the map with its z row
  negated (the real chip's behaviour there is unknown).
- EUL (BNO055's own convention, DS Table 3-13, ranges as reported on hardware): from the
  ZYX angles of W (ψ, θ about y, φ about x): heading = −ψ mod 360° (clockwise, compass),
  EUL_Roll (0x1C) = θ (±90°), EUL_Pitch (0x1E) = φ (±180°) with UNIT_SEL bit7 = 0
  (Windows), −φ with bit7 = 1 (Android; the DS reset value 0x80 has it set). Signs are not
  verified on hardware: use the quaternion.
- With A = A_reg·A_Pnᵀ (bias and offset terms in the chip frame, before A_reg):
  ACC = A·Rᵀ·(acc_world + g·z) + bias − offset (the specific force);
  LIA = A·Rᵀ·acc_world; GRV = A·Rᵀ·g·z (so ACC ≈ LIA + GRV); GYR = A·ω_body + bias − offset;
  MAG = A·Rᵀ·B_world + hard iron − offset, B_world = `field_ut` (51 µT: the thesis' mag
  radius 816/16) dipping `inclination_deg` below north.

Timing (FACTS A5)
- No ACK for `boot_ms` after creation or `power_glitch()`, for `reset_ms` after
  SYS_TRIGGER.RST_SYS or `reset()`. After boot: CONFIG, SYS_STATUS 0, ST_RESULT 0x0F.
- OPR_MODE: the new mode takes effect 7 ms (from CONFIG) or 19 ms (to CONFIG) after the
  write (DS Table 3-6; operating → operating: 7 ms); until then the old mode's outputs.
  Any access but a read of OPR_MODE during the switch counts in `too_fast` (and a write is
  then judged against the old mode: offsets written 5 ms after asking for CONFIG are
  ignored).
- Data registers are sampled at `odr_hz` (100 Hz, the fusion rate) on a grid from the
  mode's start; a sample read twice reads the same.

Writes (DS 3.3.1): config registers (UNIT_SEL, PWR_MODE, TEMP_SOURCE, AXIS_MAP_*, SIC, the
offsets 0x55–0x6A, page-1 config but INT_MSK/INT_EN) change only in CONFIG; elsewhere the
write is ignored and counted per byte (`ignored_writes`). Read-only registers: `ro_writes`.
An invalid AXIS_MAP_CONFIG (two axes on one, or 0b11) keeps the old value (`remap_rejected`).
RST_SYS: by default the write of SYS_TRIGGER raises OSError(ENODEV) (the chip resets before
its ACK, FACTS A5; `reset_write_raises=False`: it succeeds), then NACK for `reset_ms`, then
power-on defaults. CLK_SEL (bit7, CONFIG only): SYS_CLK_STATUS bit0 busy for `clk_busy_ms`.

Calibration (fusion modes only; a documented, deterministic stand-in for Bosch's)
- gyro (IMU, NDOF_FMC_OFF, NDOF): `gyro_step_s` of progress per level, at full rate while
  |ω| < `gyro_still_dps`, at `gyro_moving_rate` × otherwise.
- accel (every fusion mode): a "station" is `acc_dwell_s` with |ω| < `acc_still_dps` at a
  gravity direction at least `acc_station_deg` from every earlier station; levels 1/2/3 at
  `acc_stations` stations (sea.Stations.FACES gives six).
- mag (COMPASS, M4G, NDOF_FMC_OFF at half rate, NDOF): `mag_step_deg` of accumulated
  rotation ∫|ω|dt per level (the sea's rolling counts).
- sys = the lowest level of the sensors the mode fuses.
- Entering a fusion mode from CONFIG after offsets were written: a sensor whose offsets
  cancel its bias within `*_tol` starts at `preset_level` (default 2); one whose offsets do
  not starts at 0; a preset sensor reaches 3 after `preset_confirm_s` of fusion (the chip
  has taken the restored profile; a boat cannot show six faces). Outputs are biased by
  (bias − offsets) until that sensor reaches 3, when its offset registers take the learned
  values (the bias, + `learn_error`; radii 1000 and |B|·16); CONFIG then reads them back.
  Levels survive CONFIG, not a reset. All of `CALIBRATION` can be overridden with
  `calibration={...}`.
- Offset LSBs: accel 1 LSB = 0.01 m/s² (UNIT_SEL bit0 = 0) or 1 mg, gyro 1/16 dps or 1/900
  rad/s (bit1), mag 1/16 µT. The default biases are the thesis' averaged offsets (SPEC §4),
  so writing those offsets gives unbiased data.

Other outputs: TEMP signed int8, 1 LSB = 1 °C or 2 °F (BOSCH TEMP_DIV_FAHRENHEIT 0.5);
ranges clamp rather than wrap (accel ±4 g and gyro ±2000 dps in fusion modes, else page-1
ACC_Config/GYR_Config0; int16 saturates). Noise: gaussian, `noise` × NOISE_SIGMA (override
per quantity with `noise_sigma`), seeded per sample from `seed`: repeatable.

Fault injection: `nack(n)`, `stretch(us, n)`, `stretch_us` (every transfer), `reset()`,
`power_glitch()`, `fail(sys_err)`, `st_result` (POST bits, 0x0F = all passed).
Records: `writes` [Write(t_us, reg, data, page)], `reads` (when `log_reads`), `sample_us`
(the time of the sample last read), `calibration()` → (sys, gyr, acc, mag), `mode` (the
mode in effect as of the last access), counters `too_fast`, `ignored_writes`, `ro_writes`,
`remap_rejected`, `nacked`, `stretched`, `resets`, `boots`, `transfers`.
"""

import collections
import math
import random

from host_emulator import clock as _clock
from host_emulator import sea
from host_emulator.i2c import I2CDevice, nack_error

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
PAGE1_DEFAULTS = {ACC_CONFIG: 0x0D, MAG_CONFIG: 0x0B, GYR_CONFIG0: 0x38, GYR_CONFIG1: 0x00,
                  0x11: 0x14, 0x12: 0x03, 0x13: 0x0F, 0x14: 0xC0, 0x15: 0x0A, 0x16: 0x0B,
                  0x18: 0x01, 0x19: 0x19, 0x1A: 0x01, 0x1B: 0x19, 0x1C: 0x01, 0x1D: 0x19,
                  0x1E: 0x04, 0x1F: 0x0A}

# -- values ------------------------------------------------------------------------------------
CHIP_ID_VALUE, ACC_ID_VALUE, MAG_ID_VALUE, GYR_ID_VALUE = 0xA0, 0xFB, 0x32, 0x0F
SW_REV_VALUE, BL_REV_VALUE = 0x0311, 0x15  # firmware 3.11 as shipped on most boards
ST_ALL_PASSED = 0x0F
UNIT_SEL_DEFAULT = 0x80  # DS Table 4-2 (FACTS "could not confirm" 4): bits 0–4 zero anyway
AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT = 0x24, 0x00

CONFIG, ACCONLY, MAGONLY, GYRONLY, ACCMAG, ACCGYRO, MAGGYRO, AMG = range(8)
IMU, COMPASS, M4G, NDOF_FMC_OFF, NDOF = 0x08, 0x09, 0x0A, 0x0B, 0x0C
MODE_SENSORS = {CONFIG: "", ACCONLY: "a", MAGONLY: "m", GYRONLY: "g", ACCMAG: "am",
                ACCGYRO: "ag", MAGGYRO: "mg", AMG: "amg", IMU: "ag", COMPASS: "am", M4G: "am",
                NDOF_FMC_OFF: "amg", NDOF: "amg"}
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
PLACEMENTS = {"P0": (0x21, 0x04), "P1": (0x24, 0x00), "P2": (0x24, 0x06),
              "P3": (0x21, 0x02), "P4": (0x24, 0x03), "P5": (0x21, 0x01),
              "P6": (0x21, 0x07), "P7": (0x24, 0x05)}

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

NOISE_SIGMA = {"acc": 0.012,  # m/s²: 150 µg/√Hz over ~62 Hz
               "gyr": 0.1,  # dps: 0.014 dps/√Hz over ~47 Hz
               "mag": 0.3,  # µT
               "ori": 0.02}  # degrees, per axis, on the fused orientation

CALIBRATION = {"gyro_step_s": 0.5, "gyro_still_dps": 1.0, "gyro_moving_rate": 0.25,
               "acc_still_dps": 3.0, "acc_dwell_s": 0.5, "acc_station_deg": 30.0,
               "acc_stations": (2, 4, 6), "mag_step_deg": 30.0, "preset_level": 2,
               "preset_confirm_s": 1.0,
               "gyro_tol_dps": 0.2, "acc_tol_ms2": 0.05, "mag_tol_ut": 2.0}

Write = collections.namedtuple("Write", "t_us reg data page")
Read = collections.namedtuple("Read", "t_us reg n page")


def remap_matrix(config, sign):
    """A with output = A·chip (DS p.24), or None for an invalid AXIS_MAP_CONFIG."""
    axes = [(config >> (2 * i)) & 3 for i in range(3)]  # x bits 1:0, y 3:2, z 5:4
    if 3 in axes or len(set(axes)) != 3:
        return None
    neg = [(sign >> 2) & 1, (sign >> 1) & 1, sign & 1]  # bit2 x, bit1 y, bit0 z
    return tuple(tuple((-1.0 if neg[i] else 1.0) if j == axes[i] else 0.0 for j in range(3))
                 for i in range(3))


def _det(m):
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _norm(v):
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _angle_deg(u, v):
    c = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (_norm(u) * _norm(v))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _i16(x):
    v = int(round(x))
    return -32768 if v < -32768 else 32767 if v > 32767 else v


def _pack16(vals):
    out = bytearray()
    for v in vals:
        v = _i16(v) & 0xFFFF
        out += bytes((v & 0xFF, v >> 8))
    return out


def _unpack16(b, off):
    v = b[off] | (b[off + 1] << 8)
    return v - 0x10000 if v & 0x8000 else v


class BNO055(I2CDevice):
    def __init__(self, motion=None, *, placement="P1", boot_ms=400, reset_ms=650,
                 reset_write_raises=True, clk_busy_ms=20, odr_hz=100,
                 gyro_bias_dps=tuple(v / GYR_LSB_PER_DPS for v in THESIS_GYR_OFFSETS),
                 acc_bias_ms2=tuple(v / ACC_LSB_PER_MS2 for v in THESIS_ACC_OFFSETS),
                 mag_hard_iron_ut=tuple(v / MAG_LSB_PER_UT for v in THESIS_MAG_OFFSETS),
                 field_ut=THESIS_MAG_RADIUS / MAG_LSB_PER_UT, inclination_deg=67.0,
                 north_yaw_deg=0.0, noise=1.0, noise_sigma=None, seed=0, temp_c=23.0,
                 stretch_us=0, calibration=None, learn_error=None, booted=False,
                 log_reads=False):
        if placement not in PLACEMENTS:
            raise ValueError("placement must be one of P0..P7")
        self.motion = motion if motion is not None else sea.Still()
        self.placement = placement
        a_p = remap_matrix(*PLACEMENTS[placement])
        self._chip_from_body = sea.transpose(a_p)  # chip = A_Pnᵀ·body
        self._remap_cache = (None, None)
        self.boot_us = int(boot_ms * 1000)
        self.reset_us = int(reset_ms * 1000)
        self.reset_write_raises = reset_write_raises
        self.clk_busy_us = int(clk_busy_ms * 1000)
        self.period_us = 1_000_000 // odr_hz
        self.gyro_bias = tuple(gyro_bias_dps)
        self.acc_bias = tuple(acc_bias_ms2)
        self.hard_iron = tuple(mag_hard_iron_ut)
        inc = math.radians(inclination_deg)
        self.field_ut = field_ut
        self.b_world = (field_ut * math.cos(inc), 0.0, -field_ut * math.sin(inc))
        self.north = math.radians(north_yaw_deg)
        self.noise = noise
        self.sigma = dict(NOISE_SIGMA, **(noise_sigma or {}))
        self.seed = seed
        self.temp_c = temp_c
        self.stretch_us = stretch_us  # clock stretching on every transfer
        self.cal_params = dict(CALIBRATION, **(calibration or {}))
        self.learn_error = learn_error or {}  # {"gyr"|"acc"|"mag": (x, y, z)} phys units
        self.log_reads = log_reads
        # records and counters
        self.writes = []
        self.reads = []
        self.too_fast = 0
        self.ignored_writes = 0
        self.ro_writes = 0
        self.remap_rejected = 0
        self.nacked = 0
        self.stretched = 0
        self.resets = 0
        self.boots = 0
        self.transfers = 0
        # faults
        self._nack_next = 0
        self._stretch_next = []  # [µs, …] for the next transfers
        self._sys_err = 0
        self.st_result = ST_ALL_PASSED  # clear bits to fail a self-test (kept over resets)
        t = _clock.now_us()
        self._power_on(t, 0 if booted else self.boot_us)

    # -- power ---------------------------------------------------------------------------------
    def _power_on(self, t, boot_us):
        self.boots += 1
        self._ready_us = t + boot_us
        self.page = 0
        self.p0 = bytearray(128)
        self.p1 = bytearray(128)
        p0 = self.p0
        p0[CHIP_ID], p0[ACC_ID], p0[MAG_ID], p0[GYR_ID] = (CHIP_ID_VALUE, ACC_ID_VALUE,
                                                            MAG_ID_VALUE, GYR_ID_VALUE)
        p0[SW_REV_LSB], p0[SW_REV_MSB] = SW_REV_VALUE & 0xFF, SW_REV_VALUE >> 8
        p0[BL_REV] = BL_REV_VALUE
        p0[UNIT_SEL] = UNIT_SEL_DEFAULT
        p0[AXIS_MAP_CONFIG], p0[AXIS_MAP_SIGN] = AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT
        p0[SIC_MATRIX:SIC_MATRIX + 18] = _pack16([QUA_LSB, 0, 0, 0, QUA_LSB, 0, 0, 0, QUA_LSB])
        for reg, v in PAGE1_DEFAULTS.items():
            self.p1[reg] = v
        self.p1[UNIQUE_ID:UNIQUE_ID + 16] = bytes((self.seed * 37 + 11 * i) & 0xFF
                                                  for i in range(16))
        self.mode = CONFIG
        self._mode_t0 = self._ready_us
        self._pending = None  # (mode, t_effective)
        self._switch_until = 0
        self._ptr = 0
        self._clk_busy_until = 0
        self._self_test_until = 0
        self._sys_err = 0
        self._ext_clock = False
        self._offsets_written = False
        self._yaw_ref = 0.0
        self._cache = None
        self._cfg_ver = 0
        self.sample_us = None  # time of the sample the data registers last showed
        # calibration
        self._t_cal = self._ready_us
        self._gyro_prog = 0.0
        self._stations = []
        self._preset_stations = 0  # stations credited by good offsets
        self._confirm = {}  # sensor -> time (µs) its restored calibration reaches 3
        self._last_fusion = NDOF
        self._cand = None
        self._cand_s = 0.0
        self._mag_rot = 0.0
        self._learned = set()

    def reset(self):
        """nRESET / RST_SYS now: NACK for reset_ms, then power-on defaults."""
        self.resets += 1
        self._power_on(_clock.now_us(), self.reset_us)

    def power_glitch(self):
        """Supply dip: a cold boot (NACK for boot_ms), configuration and calibration lost."""
        self.resets += 1
        self._power_on(_clock.now_us(), self.boot_us)

    def nack(self, transfers=1):
        """NACK the address of the next `transfers` transfers (OSError ENODEV)."""
        self._nack_next += transfers

    def stretch(self, us, transfers=1):
        """Stretch the clock by `us` µs on the next `transfers` transfers."""
        self._stretch_next.extend([us] * transfers)

    def fail(self, sys_err=1):
        """SYS_STATUS 1 (system error) with SYS_ERR `sys_err`; 0 clears it."""
        self._sys_err = sys_err

    @property
    def ready(self):
        return _clock.now_us() >= self._ready_us

    @property
    def booting(self):
        return not self.ready

    # -- the bus -------------------------------------------------------------------------------
    def ack(self):
        self.transfers += 1
        t = _clock.now_us()
        if t < self._ready_us or self._nack_next:
            if self._nack_next and t >= self._ready_us:
                self._nack_next -= 1
            self.nacked += 1
            raise nack_error()
        s = self._stretch_next.pop(0) if self._stretch_next else self.stretch_us
        if s:
            self.stretched += 1
        return s

    def read(self, memaddr, n):
        t = _clock.now_us()
        self._sync(t)
        reg = self._ptr if memaddr is None else memaddr & 0xFF
        if self.log_reads:
            self.reads.append(Read(t, reg, n, self.page))
        if t < self._switch_until and not (self.page == 0 and reg == OPR_MODE and n == 1):
            self.too_fast += 1
        if self.page == 0:
            if reg < TEMP + 1 and reg + n > ACC_DATA:
                self._fill_data(t)
            self._fill_status(t)
            src = self.p0
        else:
            self.p1[PAGE_ID] = 1
            src = self.p1
        out = bytes(src[a] if a < 128 else 0 for a in range(reg, reg + n))
        self._ptr = (reg + n) & 0xFF
        return out

    def write(self, memaddr, data):
        t = _clock.now_us()
        self._sync(t)
        data = bytes(data)
        if memaddr is None:
            if not data:
                return
            memaddr, data = data[0], data[1:]
        reg = memaddr & 0xFF
        self._ptr = reg
        if not data:
            return
        page = self.page
        self.writes.append(Write(t, reg, data, page))
        if t < self._switch_until:
            self.too_fast += 1
        for i, v in enumerate(data):
            self._write_byte(page, (reg + i) & 0xFF, v, t)
        self._ptr = (reg + len(data)) & 0xFF

    # -- registers -----------------------------------------------------------------------------
    def _config_only(self):
        if self.mode == CONFIG:
            return True
        self.ignored_writes += 1
        return False

    def _write_byte(self, page, reg, v, t):
        if reg == PAGE_ID:
            if v in (0, 1):
                self.page = v
            else:
                self.ro_writes += 1
            return
        if page == 1:
            if reg in (INT_MSK, INT_EN):
                self.p1[reg] = v
            elif reg in PAGE1_CONFIG:
                if self._config_only():
                    self.p1[reg] = v
                    self._cfg_ver += 1
            else:
                self.ro_writes += 1
            return
        if reg == OPR_MODE:
            self._request_mode(v & 0x0F, t)
        elif reg == SYS_TRIGGER:
            self._trigger(v, t)
        elif reg in (UNIT_SEL, PWR_MODE, TEMP_SOURCE, AXIS_MAP_SIGN) or (
                SIC_MATRIX <= reg < OFFSETS_END):
            if self._config_only():
                self.p0[reg] = v
                self._cfg_ver += 1
                if ACC_OFFSET <= reg < OFFSETS_END:
                    self._offsets_written = True
        elif reg == AXIS_MAP_CONFIG:
            if self._config_only():
                if remap_matrix(v, 0) is None:
                    self.remap_rejected += 1
                else:
                    self.p0[reg] = v & 0x3F
                    self._cfg_ver += 1
        else:
            self.ro_writes += 1

    def _trigger(self, v, t):
        if v & TRIG_RST_SYS:
            self.resets += 1
            self._power_on(t, self.reset_us)
            if self.reset_write_raises:
                raise nack_error()
            return
        if v & TRIG_RST_INT:
            self.p0[INT_STA] = 0
        ext = bool(v & TRIG_CLK_SEL)
        if self.mode != CONFIG:  # clock source and self-test: CONFIG only (DS 3.3.1)
            if ext != self._ext_clock or v & TRIG_SELF_TEST:
                self.ignored_writes += 1
            return
        if v & TRIG_SELF_TEST:
            self._self_test_until = t + SELF_TEST_US
        if ext != self._ext_clock:
            self._ext_clock = ext
            self._clk_busy_until = t + self.clk_busy_us

    def _request_mode(self, m, t):
        if m > NDOF:
            self.ro_writes += 1
            return
        cur = self.mode
        if m == cur and self._pending is None:
            return
        delay = SWITCH_TO_CONFIG_US if m == CONFIG else SWITCH_FROM_CONFIG_US
        self._pending = (m, t + delay)
        self._switch_until = t + delay

    def _fill_status(self, t):
        p0 = self.p0
        p0[PAGE_ID] = self.page
        p0[OPR_MODE] = self.mode
        p0[CALIB_STAT] = self.calib_stat()
        p0[ST_RESULT] = self.st_result
        p0[SYS_CLK_STATUS] = 1 if t < self._clk_busy_until else 0
        p0[SYS_TRIGGER] = TRIG_CLK_SEL if self._ext_clock else 0
        p0[SYS_ERR] = self._sys_err
        if self._sys_err:
            p0[SYS_STATUS] = SYS_ERROR
        elif t < self._self_test_until:
            p0[SYS_STATUS] = SYS_SELF_TEST
        elif self.mode == CONFIG:
            p0[SYS_STATUS] = SYS_IDLE
        else:
            p0[SYS_STATUS] = SYS_FUSION if self.mode in FUSION else SYS_NO_FUSION

    # -- time ----------------------------------------------------------------------------------
    def _sync(self, t):
        if self._pending is not None and self._pending[1] <= t:
            m, te = self._pending
            self._advance_cal(te)
            self._pending = None
            self._enter(m, te)
        self._advance_cal(t)

    def _enter(self, m, t):
        prev = self.mode
        self.mode = m
        self._mode_t0 = t
        self._t_cal = t
        self._cache = None
        if m in FUSION:
            if prev == CONFIG and self._offsets_written:
                self._judge_offsets(t)
            self._offsets_written = False
            if m not in ABSOLUTE:
                w = self._fusion_matrix(self.motion.state(t / 1e6), 0.0)
                self._yaw_ref = math.atan2(w[1][0], w[0][0])

    # -- calibration ---------------------------------------------------------------------------
    def _levels(self):
        c = self.cal_params
        g = min(3, int(self._gyro_prog / c["gyro_step_s"] + 1e-9))
        n = len(self._stations) + self._preset_stations
        a = sum(1 for k in c["acc_stations"] if n >= k)
        m = min(3, int(self._mag_rot / c["mag_step_deg"] + 1e-9))
        return g, a, m

    def calibration(self):
        """(sys, gyro, accel, mag), 0–3 each, as CALIB_STAT reads now."""
        self._sync(_clock.now_us())
        s = self.calib_stat()
        return s >> 6, (s >> 4) & 3, (s >> 2) & 3, s & 3

    def calib_stat(self):
        g, a, m = self._levels()
        mode = self.mode if self.mode in FUSION else self._last_fusion
        lv = {"g": g, "a": a, "m": m}
        sys_level = min(lv[k] for k in SYS_SENSORS[mode])
        return (sys_level << 6) | (g << 4) | (a << 2) | m

    def _advance_cal(self, t):
        if self.mode not in FUSION:
            self._t_cal = max(self._t_cal, t)
            return
        self._last_fusion = self.mode
        step = self.period_us
        c = self.cal_params
        dt = step / 1e6
        while self._t_cal + step <= t:
            if self._learned >= {"gyr", "acc", "mag"}:
                self._t_cal = t
                break
            s = self.motion.state(self._t_cal / 1e6)
            self._t_cal += step
            w = math.degrees(_norm(s.omega_body))
            if self.mode in CAL_GYRO:
                self._gyro_prog += dt if w < c["gyro_still_dps"] else dt * c["gyro_moving_rate"]
            if self.mode in CAL_MAG:
                self._mag_rot += w * dt * (0.5 if self.mode == NDOF_FMC_OFF else 1.0)
            if w < c["acc_still_dps"]:
                gdir = sea.mat_vec(sea.transpose(s.matrix()), (0.0, 0.0, 1.0))
                if self._cand is None or _angle_deg(gdir, self._cand) > c["acc_station_deg"] / 2:
                    self._cand, self._cand_s = gdir, 0.0
                else:
                    self._cand_s += dt
                    if self._cand_s >= c["acc_dwell_s"] and all(
                            _angle_deg(self._cand, st) >= c["acc_station_deg"]
                            for st in self._stations):
                        self._stations.append(self._cand)
            else:
                self._cand = None
            for name, due in list(self._confirm.items()):
                if self._t_cal >= due:
                    del self._confirm[name]
                    self._full(name)
            self._learn()

    def _full(self, name):
        c = self.cal_params
        if name == "gyr":
            self._gyro_prog = max(self._gyro_prog, 3 * c["gyro_step_s"])
        elif name == "acc":
            self._preset_stations = max(self._preset_stations, c["acc_stations"][2])
        else:
            self._mag_rot = max(self._mag_rot, 3 * c["mag_step_deg"])

    def _learn(self):
        g, a, m = self._levels()
        for name, level in (("gyr", g), ("acc", a), ("mag", m)):
            if level == 3 and name not in self._learned:
                self._learned.add(name)
                self._store_offsets(name, self._true_bias(name))

    def _true_bias(self, name):
        b = {"gyr": self.gyro_bias, "acc": self.acc_bias, "mag": self.hard_iron}[name]
        e = self.learn_error.get(name, (0.0, 0.0, 0.0))
        return tuple(x + y for x, y in zip(b, e))

    def _offset_lsb(self, name):
        """Physical units per offset LSB for the current UNIT_SEL."""
        u = self.p0[UNIT_SEL]
        if name == "acc":
            return sea.G / 1000 if u & 1 else 1 / ACC_LSB_PER_MS2  # m/s² per LSB
        if name == "gyr":
            return math.degrees(1 / GYR_LSB_PER_RPS) if u & 2 else 1 / GYR_LSB_PER_DPS
        return 1 / MAG_LSB_PER_UT

    _OFFSET_REG = {"acc": ACC_OFFSET, "mag": MAG_OFFSET, "gyr": GYR_OFFSET}

    def offsets(self, name):
        """The offsets the chip applies now, physical units (m/s², dps, µT)."""
        r = self._OFFSET_REG[name]
        k = self._offset_lsb(name)
        return tuple(_unpack16(self.p0, r + 2 * i) * k for i in range(3))

    def _store_offsets(self, name, phys):
        r = self._OFFSET_REG[name]
        k = self._offset_lsb(name)
        self.p0[r:r + 6] = _pack16([x / k for x in phys])
        if name == "acc":
            self.p0[ACC_RADIUS:ACC_RADIUS + 2] = _pack16([THESIS_ACC_RADIUS])
        if name == "mag":
            self.p0[MAG_RADIUS:MAG_RADIUS + 2] = _pack16([self.field_ut * MAG_LSB_PER_UT])
        self._cfg_ver += 1

    def _judge_offsets(self, t):
        c = self.cal_params
        tol = {"gyr": c["gyro_tol_dps"], "acc": c["acc_tol_ms2"], "mag": c["mag_tol_ut"]}
        for name in ("gyr", "acc", "mag"):
            err = _norm([o - b for o, b in zip(self.offsets(name), self._true_bias(name))])
            good = err <= tol[name]
            lv = c["preset_level"] if good else 0
            if name == "gyr":
                self._gyro_prog = lv * c["gyro_step_s"] if good else 0.0
            elif name == "acc":
                self._stations = []
                self._preset_stations = c["acc_stations"][lv - 1] if lv else 0
            else:
                self._mag_rot = lv * c["mag_step_deg"] if good else 0.0
            self._learned.discard(name)
            if good:
                self._confirm[name] = t + int(c["preset_confirm_s"] * 1e6)
            else:
                self._confirm.pop(name, None)
        self._learn()

    # -- outputs -------------------------------------------------------------------------------
    def _remap(self):
        key = (self.p0[AXIS_MAP_CONFIG], self.p0[AXIS_MAP_SIGN])
        if self._remap_cache[0] != key:
            m = remap_matrix(*key)
            assert m is not None  # AXIS_MAP_CONFIG only ever holds valid maps
            self._remap_cache = (key, m)
        return self._remap_cache[1]

    def _out_from_body(self):
        return sea.mat_mul(self._remap(), self._chip_from_body)

    def _fusion_matrix(self, s, ref):
        """W: the output frame's orientation, its yaw measured from `ref` (world yaw)."""
        a = self._remap()
        if _det(a) < 0:
            a = (a[0], a[1], tuple(-x for x in a[2]))
        c = sea.mat_mul(a, self._chip_from_body)
        w = sea.mat_mul(s.matrix(), sea.transpose(c))
        return sea.mat_mul(_rot_z(-ref), w)

    def _fill_data(self, t):
        p0 = self.p0
        if self.mode == CONFIG:
            p0[ACC_DATA:TEMP + 1] = bytes(TEMP + 1 - ACC_DATA)
            return
        k = (t - self._mode_t0) // self.period_us
        ts = self._mode_t0 + k * self.period_us
        self.sample_us = ts
        key = (ts, self.mode, self._cfg_ver)
        if self._cache == key:
            return
        self._cache = key
        p0[ACC_DATA:TEMP + 1] = self._sample(ts)

    def _sample(self, ts):
        s = self.motion.state(ts / 1e6)
        rng = random.Random(self.seed * 1_000_003 + ts)
        nz = self.noise

        def noisy(v, sigma):
            if not nz or not sigma:
                return v
            return tuple(x + rng.gauss(0.0, sigma * nz) for x in v)

        sens = MODE_SENSORS[self.mode]
        fusion = self.mode in FUSION
        unit = self.p0[UNIT_SEL]
        rt = sea.transpose(s.matrix())
        cb = self._chip_from_body
        a_reg = self._remap()
        out = bytearray(TEMP + 1 - ACC_DATA)

        def put(reg, vals):
            out[reg - ACC_DATA:reg - ACC_DATA + 2 * len(vals)] = _pack16(vals)

        acc_k = (1000 / sea.G) * ACC_LSB_PER_MG if unit & 1 else ACC_LSB_PER_MS2
        if fusion:
            acc_range = FUSION_ACC_RANGE_G * sea.G
            gyr_range = FUSION_GYR_RANGE_DPS
        else:
            acc_range = ACC_RANGE_G[self.p1[ACC_CONFIG] & 3] * sea.G
            gyr_range = GYR_RANGE_DPS[min(self.p1[GYR_CONFIG0] & 7, 4)]
        if "a" in sens:
            f = sea.mat_vec(cb, s.specific_force_body())
            f = tuple(x + b - o for x, b, o in zip(f, self.acc_bias, self.offsets("acc")))
            f = tuple(max(-acc_range, min(acc_range, x)) for x in noisy(f, self.sigma["acc"]))
            put(ACC_DATA, [x * acc_k for x in sea.mat_vec(a_reg, f)])
        if "m" in sens:
            b = sea.mat_vec(cb, sea.mat_vec(rt, self.b_world))
            b = tuple(x + h - o for x, h, o in zip(b, self.hard_iron, self.offsets("mag")))
            b = tuple(max(-r, min(r, x)) for x, r in zip(noisy(b, self.sigma["mag"]),
                                                         MAG_RANGE_UT))
            put(MAG_DATA, [x * MAG_LSB_PER_UT for x in sea.mat_vec(a_reg, b)])
        if "g" in sens:
            w = sea.mat_vec(cb, tuple(math.degrees(x) for x in s.omega_body))
            w = tuple(x + b - o for x, b, o in zip(w, self.gyro_bias, self.offsets("gyr")))
            w = tuple(max(-gyr_range, min(gyr_range, x)) for x in noisy(w, self.sigma["gyr"]))
            gk = GYR_LSB_PER_RPS * math.pi / 180 if unit & 2 else GYR_LSB_PER_DPS
            put(GYR_DATA, [x * gk for x in sea.mat_vec(a_reg, w)])
        if fusion:
            wm = self._fusion_matrix(s, self.north if self.mode in ABSOLUTE else self._yaw_ref)
            so = self.sigma["ori"] * nz
            if so:
                e = [math.radians(rng.gauss(0.0, so)) for _ in range(3)]
                wm = sea.mat_mul(wm, sea.matrix_from_euler(*e))
            q = sea.quat_from_matrix(wm)
            put(QUA_DATA, [c * QUA_LSB for c in q])
            phi = math.atan2(wm[2][1], wm[2][2])
            theta = math.asin(max(-1.0, min(1.0, -wm[2][0])))
            psi = math.atan2(wm[1][0], wm[0][0])
            heading = (-psi) % (2 * math.pi)
            pitch = -phi if unit & 0x80 else phi
            ek = EUL_LSB_PER_RAD if unit & 4 else EUL_LSB_PER_DEG * 180 / math.pi
            put(EUL_DATA, [heading * ek, theta * ek, pitch * ek])
            c_out = sea.mat_mul(a_reg, cb)
            lia = noisy(sea.mat_vec(c_out, sea.mat_vec(rt, s.acc_world)), self.sigma["acc"])
            grv = sea.mat_vec(c_out, sea.mat_vec(rt, (0.0, 0.0, sea.G)))
            put(LIA_DATA, [x * acc_k for x in lia])
            put(GRV_DATA, [x * acc_k for x in grv])
        tc = self.temp_c * 9 / 5 + 32 if unit & 0x10 else self.temp_c
        tv = int(round(tc / 2 if unit & 0x10 else tc))  # BOSCH: 1 LSB = 1 °C or 2 °F
        out[TEMP - ACC_DATA] = max(-128, min(127, tv)) & 0xFF
        return bytes(out)
