"""The BNO055: its construction, power-on state and resets; the behaviour is in the mixins
(access, calibration, outputs).

Options beyond the register map: `fusion` "chip" (the default: fusion.py, fed by the model's
own sensors, its parameters `fusion_params` over fusion.draw(seed)) or "ideal" (the truth plus
noise, as before: for comparison); `lever_arm_m` (x, y, z): where the chip sits from the
boat's centre of rotation (body frame, m; default 0.5 m up): the accelerometer reads the
specific force there.

Records: `writes` [Write(t_us, reg, data, page)], `reads` (when `log_reads`), `sample_us`
(the time of the sample last read), `calibration()` → (sys, gyr, acc, mag), `mode` (the
mode in effect as of the last access), counters `too_fast`, `ignored_writes`, `ro_writes`,
`remap_rejected`, `nacked`, `stretched`, `resets`, `boots`, `transfers`.
"""

import math

from host_emulator import clock as _clock
from host_emulator import sea
from host_emulator.bno055.access import Access
from host_emulator.bno055.calibration import CALIBRATION, Calibration
from host_emulator.bno055.fusion import BiasWander, draw
from host_emulator.bno055.outputs import NOISE_SIGMA, Outputs
from host_emulator.i2c import I2CDevice
from host_emulator.bno055.registers import (
    ACC_ID,
    ACC_ID_VALUE,
    ACC_LSB_PER_MS2,
    AXIS_MAP_CONFIG,
    AXIS_MAP_CONFIG_DEFAULT,
    AXIS_MAP_SIGN,
    AXIS_MAP_SIGN_DEFAULT,
    BL_REV,
    BL_REV_VALUE,
    CHIP_ID,
    CHIP_ID_VALUE,
    CONFIG,
    GYR_ID,
    GYR_ID_VALUE,
    GYR_LSB_PER_DPS,
    MAG_ID,
    MAG_ID_VALUE,
    MAG_LSB_PER_UT,
    NDOF,
    PAGE1_DEFAULTS,
    PLACEMENTS,
    QUA_LSB,
    SIC_MATRIX,
    ST_ALL_PASSED,
    SW_REV_LSB,
    SW_REV_MSB,
    SW_REV_VALUE,
    THESIS_ACC_OFFSETS,
    THESIS_GYR_OFFSETS,
    THESIS_MAG_OFFSETS,
    THESIS_MAG_RADIUS,
    UNIQUE_ID,
    UNIT_SEL,
    UNIT_SEL_DEFAULT,
    pack_i16,
    remap_matrix,
)


LEVER_ARM_M = (0.0, 0.0, 0.5)  # the chip from the boat's centre of rotation, body frame, m


class BNO055(Access, Calibration, Outputs, I2CDevice):
    def __init__(
        self,
        motion=None,
        *,
        placement="P1",
        boot_ms=400,
        reset_ms=650,
        reset_write_raises=True,
        clk_busy_ms=20,
        odr_hz=100,
        gyro_bias_dps=tuple(v / GYR_LSB_PER_DPS for v in THESIS_GYR_OFFSETS),
        acc_bias_ms2=tuple(v / ACC_LSB_PER_MS2 for v in THESIS_ACC_OFFSETS),
        mag_hard_iron_ut=tuple(v / MAG_LSB_PER_UT for v in THESIS_MAG_OFFSETS),
        field_ut=THESIS_MAG_RADIUS / MAG_LSB_PER_UT,
        inclination_deg=67.0,
        north_yaw_deg=0.0,
        noise=1.0,
        noise_sigma=None,
        seed=0,
        temp_c=23.0,
        stretch_us=0,
        calibration=None,
        learn_error=None,
        booted=False,
        log_reads=False,
        fusion="chip",
        fusion_params=None,
        lever_arm_m=LEVER_ARM_M,
    ):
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
        self.north = math.radians(north_yaw_deg)
        b_north = (field_ut * math.cos(inc), 0.0, -field_ut * math.sin(inc))
        self.b_world = sea.mat_vec(sea.matrix_from_euler(0.0, 0.0, self.north), b_north)
        if fusion not in ("chip", "ideal"):
            raise ValueError("fusion must be 'chip' or 'ideal'")
        self.fusion_model = fusion
        self.fusion_params = draw(seed, **(fusion_params or {}))
        self.wander = BiasWander(self.fusion_params, seed) if fusion == "chip" else None
        self.lever_arm = tuple(float(v) for v in lever_arm_m)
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
        p0[CHIP_ID], p0[ACC_ID], p0[MAG_ID], p0[GYR_ID] = (
            CHIP_ID_VALUE,
            ACC_ID_VALUE,
            MAG_ID_VALUE,
            GYR_ID_VALUE,
        )
        p0[SW_REV_LSB], p0[SW_REV_MSB] = SW_REV_VALUE & 0xFF, SW_REV_VALUE >> 8
        p0[BL_REV] = BL_REV_VALUE
        p0[UNIT_SEL] = UNIT_SEL_DEFAULT
        p0[AXIS_MAP_CONFIG], p0[AXIS_MAP_SIGN] = AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT
        p0[SIC_MATRIX : SIC_MATRIX + 18] = pack_i16([QUA_LSB, 0, 0, 0, QUA_LSB, 0, 0, 0, QUA_LSB])
        for reg, v in PAGE1_DEFAULTS.items():
            self.p1[reg] = v
        self.p1[UNIQUE_ID : UNIQUE_ID + 16] = bytes(
            (self.seed * 37 + 11 * i) & 0xFF for i in range(16)
        )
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
        self._raw_cache = None
        self._fusion = None  # the chip's fusion of the mode running (fusion.py)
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

    @property
    def ready(self):
        return _clock.now_us() >= self._ready_us

    @property
    def booting(self):
        return not self.ready
