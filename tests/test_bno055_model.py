"""The BNO055 model at register level, through machine.I2C as the firmware uses it."""

import array
import errno
import math
import struct

import pytest

from host_emulator import board, clock, machine, mptime, runtime, sea
from host_emulator import bno055 as B
from support import IDEAL_IMU

SCL, SDA = 22, 21
ADDR = B.ADDRESS
DEG = math.pi / 180
THESIS_OFFSETS = struct.pack(
    "<11h",
    *B.THESIS_ACC_OFFSETS,
    *B.THESIS_MAG_OFFSETS,
    *B.THESIS_GYR_OFFSETS,
    B.THESIS_ACC_RADIUS,
    B.THESIS_MAG_RADIUS,
)


class Rig:
    def __init__(self, motion=None, i2c_cls="hw", freq=400000, timeout=50000, **chip):
        self.clock = clock.VirtualClock()
        self.world = runtime.install(self.clock)
        self.hw = board.EmulatedBoard("imu")
        self.chip = B.BNO055(motion, **chip)
        self.hw.i2c_bus(SCL, SDA).attach(ADDR, self.chip)
        with self.hw.active():
            if i2c_cls == "hw":
                self.i2c = machine.I2C(0, scl=SCL, sda=SDA, freq=freq, timeout=timeout)
            else:
                self.i2c = machine.SoftI2C(SCL, SDA, freq=freq, timeout=timeout)

    @property
    def now_us(self):
        return self.clock.now_us()

    def t(self):
        return self.now_us / 1e6

    def wait_ms(self, ms):
        mptime.sleep_ms(ms)

    def rd(self, reg, n=1):
        return self.i2c.readfrom_mem(ADDR, reg, n)

    def u8(self, reg):
        return self.rd(reg)[0]

    def vec(self, reg, n=3):
        return struct.unpack("<%dh" % n, self.rd(reg, 2 * n))

    def wr(self, reg, *data):
        self.i2c.writeto_mem(ADDR, reg, bytes(data))

    def mode(self, m):
        """Switch as a correct driver does: write, then wait the switch time."""
        self.wr(B.OPR_MODE, m)
        self.wait_ms(19 if m == B.CONFIG else 7)

    def state(self):
        return self.chip.motion.state(self.t())


@pytest.fixture
def rig():
    """Rig(...) factory; the emulator as it was comes back afterwards."""
    before = runtime.snapshot()
    yield Rig
    runtime.restore(before)


IDEAL = IDEAL_IMU  # the fused outputs the truth, the accelerometer at the centre of rotation


def _errno(exc):
    return exc.value.args[0]


# -- identity, boot, defaults ------------------------------------------------------------------
def test_ids_and_auto_increment(rig):
    r = rig(booted=True)
    ids = r.rd(B.CHIP_ID, 8)
    assert ids == bytes([0xA0, 0xFB, 0x32, 0x0F, 0x11, 0x03, 0x15, 0x00])
    assert [r.u8(a) for a in range(8)] == list(ids)


def test_boot_nack_then_power_on_defaults(rig):
    r = rig(sea.SineSea())
    with pytest.raises(OSError) as e:
        r.rd(B.CHIP_ID)
    assert _errno(e) == errno.ENODEV and e.value.errno == errno.ENODEV
    assert r.i2c.scan() == []
    r.wait_ms(390)
    with pytest.raises(OSError):
        r.rd(B.CHIP_ID)
    r.wait_ms(10)
    assert r.u8(B.CHIP_ID) == 0xA0
    assert r.i2c.scan() == [ADDR]
    assert r.u8(B.OPR_MODE) == B.CONFIG and r.u8(B.SYS_STATUS) == 0
    assert r.u8(B.ST_RESULT) == 0x0F and r.u8(B.SYS_ERR) == 0
    assert r.u8(B.UNIT_SEL) == 0x80 and r.u8(B.PAGE_ID) == 0
    assert r.rd(B.AXIS_MAP_CONFIG, 2) == b"\x24\x00"
    assert r.rd(B.ACC_OFFSET, 22) == bytes(22) and r.u8(B.CALIB_STAT) == 0
    assert r.chip.nacked >= 2


def test_outputs_read_zero_in_config(rig):
    r = rig(sea.SineSea(), booted=True)
    r.wait_ms(100)
    assert r.rd(B.ACC_DATA, B.TEMP + 1 - B.ACC_DATA) == bytes(B.TEMP + 1 - B.ACC_DATA)
    r.mode(B.NDOF)
    assert r.rd(B.ACC_DATA, 6) != bytes(6) and r.u8(B.TEMP) != 0


# -- modes and their timing --------------------------------------------------------------------
def test_mode_switch_takes_effect_after_its_time_and_counts_early_access(rig):
    r = rig(sea.SineSea(), booted=True, noise=0, **IDEAL)
    r.wr(B.OPR_MODE, B.NDOF)
    assert r.u8(B.OPR_MODE) == B.CONFIG  # polling OPR_MODE is allowed
    assert r.chip.too_fast == 0
    r.wait_ms(3)
    assert r.rd(B.QUA_DATA, 8) == bytes(8)  # still CONFIG: zeros
    assert r.chip.too_fast == 1
    r.wait_ms(4)
    assert r.u8(B.OPR_MODE) == B.NDOF and r.u8(B.SYS_STATUS) == B.SYS_FUSION
    assert r.vec(B.QUA_DATA, 4)[0] > 16000
    n = r.chip.too_fast
    # to CONFIG takes 19 ms: offsets written at 5 ms are judged against NDOF: ignored
    r.wr(B.OPR_MODE, B.CONFIG)
    r.wait_ms(5)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    assert r.chip.too_fast == n + 1 and r.chip.ignored_writes == 22  # per byte
    r.wait_ms(14)
    assert r.u8(B.OPR_MODE) == B.CONFIG and r.u8(B.SYS_STATUS) == B.SYS_IDLE
    assert r.rd(B.ACC_OFFSET, 22) == bytes(22)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    assert r.rd(B.ACC_OFFSET, 22) == THESIS_OFFSETS
    assert r.chip.too_fast == n + 1


def test_config_registers_change_only_in_config(rig):
    r = rig(booted=True)
    r.mode(B.NDOF)
    before = r.chip.ignored_writes
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.wr(B.UNIT_SEL, 0x01)
    r.wr(B.AXIS_MAP_CONFIG, 0x21)
    r.wr(B.PAGE_ID, 1)
    r.wr(B.ACC_CONFIG, 0x0C)
    r.wr(B.PAGE_ID, 0)
    assert r.chip.ignored_writes == before + 22 + 1 + 1 + 1
    r.mode(B.CONFIG)
    assert r.rd(B.ACC_OFFSET, 22) == bytes(22)
    assert r.u8(B.UNIT_SEL) == 0x80 and r.u8(B.AXIS_MAP_CONFIG) == 0x24
    r.wr(B.PAGE_ID, 1)
    assert r.u8(B.ACC_CONFIG) == 0x0D
    # read-only registers keep their value
    r.wr(B.PAGE_ID, 0)
    r.wr(B.CHIP_ID, 0x55)
    assert r.u8(B.CHIP_ID) == 0xA0 and r.chip.ro_writes == 1


def test_page_one_reads_its_own_registers(rig):
    r = rig(sea.SineSea(), booted=True)
    r.wr(B.PAGE_ID, 1)
    assert r.u8(B.PAGE_ID) == 1
    assert r.rd(B.ACC_CONFIG, 4) == bytes([0x0D, 0x0B, 0x38, 0x00])
    r.wr(B.ACC_CONFIG, 0x0E)  # CONFIG: accepted
    assert r.u8(B.ACC_CONFIG) == 0x0E
    r.wr(B.PAGE_ID, 0)
    r.mode(B.NDOF)
    r.wr(B.PAGE_ID, 1)
    assert r.rd(B.ACC_CONFIG, 6) == bytes([0x0E, 0x0B, 0x38, 0x00, 0, 0])  # not ACC_DATA


# -- reset -------------------------------------------------------------------------------------
def test_rst_sys_resets_to_power_on_state(rig):
    r = rig(sea.SineSea(), booted=True)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.wr(B.AXIS_MAP_CONFIG, 0x21)
    r.mode(B.NDOF)
    with pytest.raises(OSError) as e:
        r.wr(B.SYS_TRIGGER, B.TRIG_RST_SYS)
    assert _errno(e) == errno.ENODEV
    r.wait_ms(640)
    with pytest.raises(OSError):
        r.u8(B.CHIP_ID)
    r.wait_ms(11)
    assert r.u8(B.OPR_MODE) == B.CONFIG and r.u8(B.CALIB_STAT) == 0
    assert r.rd(B.ACC_OFFSET, 22) == bytes(22)
    assert r.rd(B.AXIS_MAP_CONFIG, 2) == b"\x24\x00"
    assert r.chip.resets == 1


def test_rst_sys_write_can_succeed(rig):
    r = rig(booted=True, reset_write_raises=False)
    r.wr(B.SYS_TRIGGER, B.TRIG_RST_SYS)
    with pytest.raises(OSError):
        r.u8(B.CHIP_ID)


def test_power_glitch_loses_the_configuration(rig):
    r = rig(sea.SineSea(), booted=True)
    r.mode(B.NDOF)
    r.wait_ms(50)
    r.chip.power_glitch()
    with pytest.raises(OSError) as e:
        r.rd(B.QUA_DATA, 8)
    assert _errno(e) == errno.ENODEV
    r.wait_ms(400)
    assert r.u8(B.OPR_MODE) == B.CONFIG  # the firmware's cue to reconfigure
    assert r.chip.boots == 2


def test_external_clock_busy_then_ready(rig):
    r = rig(booted=True)
    r.wr(B.SYS_TRIGGER, B.TRIG_CLK_SEL)
    assert r.u8(B.SYS_CLK_STATUS) & 1
    r.wait_ms(20)
    assert r.u8(B.SYS_CLK_STATUS) == 0 and r.u8(B.SYS_TRIGGER) == B.TRIG_CLK_SEL


# -- axis remap and placement ------------------------------------------------------------------
def test_invalid_axis_map_is_rejected(rig):
    r = rig(booted=True)
    for bad in (0x25, 0x27, 0x3F, 0x14):  # x, y both Y; x = 11; all 11; y, z both Y
        r.wr(B.AXIS_MAP_CONFIG, bad)
        assert r.u8(B.AXIS_MAP_CONFIG) == 0x24
    assert r.chip.remap_rejected == 4
    r.wr(B.AXIS_MAP_CONFIG, 0x21)
    assert r.u8(B.AXIS_MAP_CONFIG) == 0x21


def _close(a, b, tol):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


@pytest.mark.parametrize("placement", sorted(B.PLACEMENTS))
def test_placement_with_its_remap_gives_the_body_frame(rig, placement):
    src = sea.SineSea(
        roll_deg=15, pitch_deg=-25, omega=1.5, yaw_deg=30, heave_acc=2.0, heave_omega=1.0
    )
    r = rig(src, booted=True, noise=0, **IDEAL, placement=placement)
    cfg, sign = B.PLACEMENTS[placement]
    r.wr(B.AXIS_MAP_CONFIG, cfg)
    r.wr(B.AXIS_MAP_SIGN, sign)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.mode(B.NDOF)
    for _ in range(5):
        r.wait_ms(137)
        raw = r.rd(B.ACC_DATA, B.GRV_DATA - B.ACC_DATA)  # one burst: one sample
        acc, mag, gyr, eul, qua, lia = (
            struct.unpack_from("<%dh" % n, raw, o - B.ACC_DATA)
            for o, n in (
                (B.ACC_DATA, 3),
                (B.MAG_DATA, 3),
                (B.GYR_DATA, 3),
                (B.EUL_DATA, 3),
                (B.QUA_DATA, 4),
                (B.LIA_DATA, 3),
            )
        )
        s = src.state(r.chip.sample_us / 1e6)
        rt = sea.transpose(s.matrix())
        assert _close([v / 100 for v in acc], s.specific_force_body(), 0.006)
        assert _close([v / 16 for v in gyr], [math.degrees(x) for x in s.omega_body], 0.032)
        assert _close([v / 16384 for v in qua], s.q, 2e-4)
        assert _close([v / 100 for v in lia], sea.mat_vec(rt, s.acc_world), 0.006)
        assert _close([v / 16 for v in mag], sea.mat_vec(rt, r.chip.b_world), 0.032)


def test_a_rotated_chip_without_its_remap_is_not_in_the_body_frame(rig):
    r = rig(sea.Still(roll_deg=20), booted=True, noise=0, placement="P0")
    r.mode(B.NDOF)
    f = sea.Still(roll_deg=20).state(0).specific_force_body()
    acc = [v / 100 for v in r.vec(B.ACC_DATA)]
    assert not _close(acc, f, 0.5)
    # P0: chip x = body y, chip y = −body x (chip = A_P0ᵀ·body), biased by the default biases
    assert _close(acc, (f[1] - 0.22, -f[0] - 0.13, f[2] - 0.29), 0.011)


# -- scales and units --------------------------------------------------------------------------
def test_units_selected_by_unit_sel(rig):
    src = sea.Still(roll_deg=10, pitch_deg=-20, yaw_deg=-40)
    r = rig(
        src, booted=True, noise=0, **IDEAL, gyro_bias_dps=(1.5, -2.0, 3.0), acc_bias_ms2=(0, 0, 0)
    )
    s = src.state(0)
    r.mode(B.NDOF)
    acc = r.vec(B.ACC_DATA)
    assert _close([v / 100 for v in acc], s.specific_force_body(), 0.006)
    assert r.vec(B.GYR_DATA) == (24, -32, 48)  # 16 LSB/dps
    h, roll, pitch = r.vec(B.EUL_DATA)  # UNIT_SEL 0x80: Android orientation, pitch = −roll
    assert h == 40 * 16 and roll == -20 * 16 and pitch == -10 * 16
    grv = [v / 100 for v in r.vec(B.GRV_DATA)]
    assert _close(grv, s.specific_force_body(), 0.006)
    assert r.vec(B.LIA_DATA) == (0, 0, 0)
    r.mode(B.CONFIG)
    r.wr(B.UNIT_SEL, 0x07)  # mg, rad/s, rad, Windows orientation
    r.mode(B.NDOF)
    mg = r.vec(B.ACC_DATA)
    assert _close(mg, [x / sea.G * 1000 for x in s.specific_force_body()], 0.6)
    g = r.vec(B.GYR_DATA)
    assert _close(g, [x * DEG * 900 for x in (1.5, -2.0, 3.0)], 0.6)
    h, roll, pitch = r.vec(B.EUL_DATA)
    assert _close((h, roll, pitch), (40 * DEG * 900, -20 * DEG * 900, 10 * DEG * 900), 0.6)
    r.mode(B.CONFIG)
    r.wr(B.UNIT_SEL, 0x80)
    r.mode(B.NDOF)
    assert r.vec(B.EUL_DATA)[2] == -10 * 16 and r.vec(B.GYR_DATA) == (24, -32, 48)


def test_temperature_is_signed(rig):
    r = rig(booted=True, temp_c=-5)
    r.mode(B.NDOF)
    assert struct.unpack("b", r.rd(B.TEMP))[0] == -5


def test_saturation_not_wrap(rig):
    r = rig(sea.SineSea(roll_deg=60, omega=40, pitch_deg=0), booted=True, noise=0)
    r.mode(B.AMG)
    worst = 0
    for _ in range(50):
        r.wait_ms(3)
        worst = max(worst, max(abs(v) for v in r.vec(B.GYR_DATA)))
    assert worst == 2000 * 16  # the gyro's range, clamped


def test_mag_field_and_offsets(rig):
    r = rig(sea.Still(roll_deg=5), booted=True, noise=0)
    r.mode(B.NDOF)
    raw = [v / 16 for v in r.vec(B.MAG_DATA)]
    assert math.dist(raw, [0, 0, 0]) > 100  # the thesis' hard iron
    r.mode(B.CONFIG)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.mode(B.NDOF)
    m = [v / 16 for v in r.vec(B.MAG_DATA)]
    assert math.dist(m, [0, 0, 0]) == pytest.approx(51.0, abs=0.1)


def test_quaternion_norm_on_an_irregular_sea(rig):
    r = rig(sea.IrregularSea(2), booted=True)
    r.mode(B.NDOF)
    for _ in range(100):
        r.wait_ms(10)
        q = r.vec(B.QUA_DATA, 4)
        assert math.sqrt(sum(c * c for c in q)) / 16384 == pytest.approx(1.0, abs=3e-4)


def test_relative_heading_in_imu_mode(rig):
    src = sea.Still(yaw_deg=30)
    r = rig(src, booted=True, noise=0, **IDEAL)
    r.mode(B.NDOF)
    assert r.vec(B.EUL_DATA)[0] == (360 - 30) * 16
    r.mode(B.CONFIG)
    r.mode(B.IMU)
    assert r.vec(B.EUL_DATA)[0] == 0
    assert r.rd(B.MAG_DATA, 6) == bytes(6)  # IMU mode: no magnetometer


# -- calibration -------------------------------------------------------------------------------
def _offsets(r):
    r.mode(B.CONFIG)
    return struct.unpack("<11h", r.rd(B.ACC_OFFSET, 22))


def test_calibration_rises_and_offsets_are_learned(rig):
    # six faces for the accelerometer, at rest for the gyro, rotation for the magnetometer
    r = rig(sea.Stations(dwell_s=1.0, move_s=1.0), booted=True)
    r.mode(B.NDOF)
    seen = []
    for _ in range(14):
        r.wait_ms(1000)
        seen.append(r.u8(B.CALIB_STAT))
    assert seen[-1] == 0xFF
    levels = [((s >> 4) & 3, (s >> 2) & 3, s & 3) for s in seen]
    assert levels == sorted(levels)  # never falls
    assert levels[0] == (2, 0, 0) and levels[2][0] == 3  # gyro: 1 s at rest, then moving
    assert r.chip.calibration() == (3, 3, 3, 3)
    assert _offsets(r) == struct.unpack("<11h", THESIS_OFFSETS)


def test_gyro_calibrates_at_rest_but_the_accel_not_on_a_boat(rig):
    r = rig(sea.Still(), booted=True)
    r.mode(B.NDOF)
    r.wait_ms(1400)
    assert r.chip.calibration()[1] == 2
    r.wait_ms(200)
    assert r.chip.calibration()[1] == 3
    r2 = rig(sea.SineSea(), booted=True)
    r2.mode(B.NDOF)
    r2.wait_ms(15000)
    sys_, g, a, m = r2.chip.calibration()
    assert (g, m) == (3, 3) and a == 0 and sys_ == 0


def test_good_offsets_start_high_and_give_unbiased_data(rig):
    r = rig(sea.SineSea(), booted=True, noise=0, **IDEAL)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.mode(B.NDOF)
    assert r.chip.calibration() == (2, 2, 2, 2)
    r.wait_ms(1000)
    assert r.chip.calibration() == (3, 3, 3, 3)
    bad = struct.pack("<11h", 0, 0, 0, 0, 0, 0, 40, 40, 40, 1000, 816)
    r.mode(B.CONFIG)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, bad)
    r.mode(B.NDOF)
    assert r.chip.calibration() == (0, 0, 0, 0)
    r.wait_ms(53)
    ts = r.chip._mode_t0 / 1e6 + 0.05
    w = [math.degrees(x) for x in sea.SineSea().state(ts).omega_body]
    g = [v / 16 for v in r.vec(B.GYR_DATA)]
    bias = (-0.125, -0.125, 0.0625)  # the default gyro bias: thesis offsets / 16
    assert _close(g, [x + b - 2.5 for x, b in zip(w, bias)], 0.07)  # offset 40 LSB = 2.5 dps


# -- noise -------------------------------------------------------------------------------------
def test_noise_is_seeded_and_a_sample_reads_the_same_twice(rig):
    def run(seed):
        r = rig(sea.SineSea(), booted=True, seed=seed)
        r.mode(B.NDOF)
        out = []
        for _ in range(20):
            r.wait_ms(10)
            a = r.rd(B.ACC_DATA, 24)
            ta = r.chip.sample_us
            b = r.rd(B.ACC_DATA, 24)
            if r.chip.sample_us == ta:
                assert a == b  # the same 10 ms sample reads the same
            out.append(a)
        return out

    assert run(1) == run(1)
    assert run(1) != run(2)


# -- faults and the bus ------------------------------------------------------------------------
def test_injected_nacks(rig):
    r = rig(booted=True)
    r.chip.nack(2)
    for _ in range(2):
        with pytest.raises(OSError) as e:
            r.u8(B.CHIP_ID)
        assert _errno(e) == errno.ENODEV
    assert r.u8(B.CHIP_ID) == 0xA0


def test_clock_stretching_against_the_hardware_timeout_clamp(rig):
    r = rig(booted=True, timeout=50000)
    assert r.i2c.effective_timeout_us == machine.HW_I2C_MAX_TIMEOUT_US
    r.chip.stretch(10000)
    t0 = r.now_us
    assert r.u8(B.CHIP_ID) == 0xA0  # within 13 ms
    assert r.now_us - t0 >= 10000
    r.chip.stretch(20000)
    t0 = r.now_us
    with pytest.raises(OSError) as e:
        r.u8(B.CHIP_ID)
    assert _errno(e) == errno.ETIMEDOUT
    assert machine.HW_I2C_MAX_TIMEOUT_US <= r.now_us - t0 < 20000
    assert r.u8(B.CHIP_ID) == 0xA0


@pytest.mark.parametrize("timeout,ok", [(5000, False), (100_000, True)])
def test_soft_i2c_timeout_as_given(rig, timeout, ok):
    r = rig(booted=True, i2c_cls="soft", timeout=timeout)
    r.chip.stretch(20000)
    if ok:
        assert r.u8(B.CHIP_ID) == 0xA0
    else:
        with pytest.raises(OSError) as e:
            r.u8(B.CHIP_ID)
        assert _errno(e) == errno.ETIMEDOUT


@pytest.mark.parametrize("freq", [100_000, 400_000])
def test_transfer_time_advances_the_virtual_clock(rig, freq):
    r = rig(booted=True, freq=freq)
    bit_us = 1e6 / freq
    t0 = r.now_us
    r.rd(B.QUA_DATA, 8)  # addr, reg, addr again, 8 bytes: 11 × 9 bits + START/STOP
    assert r.now_us - t0 == pytest.approx((11 * 9 + 2) * bit_us, abs=1)
    t0 = r.now_us
    r.wr(B.OPR_MODE, B.CONFIG)  # addr, reg, 1 byte
    assert r.now_us - t0 == pytest.approx((3 * 9 + 2) * bit_us, abs=1)


def test_soft_irqs_wait_during_a_transfer(rig):
    r = rig(booted=True)
    r.world.add_board(r.hw)
    ran = []
    r.hw.scheduler.push(ran.append, 1)
    r.chip.stretch(5000)
    r.u8(B.CHIP_ID)
    assert ran == []  # a native call: the queue is not drained
    r.wait_ms(1)
    assert ran == [1]


def test_write_log_records_the_sequence(rig):
    r = rig(booted=True)
    r.wr(B.PAGE_ID, 0)
    r.i2c.writeto_mem(ADDR, B.ACC_OFFSET, THESIS_OFFSETS)
    r.mode(B.NDOF)
    assert [(w.reg, w.data) for w in r.chip.writes] == [
        (B.PAGE_ID, b"\x00"),
        (B.ACC_OFFSET, THESIS_OFFSETS),
        (B.OPR_MODE, b"\x0c"),
    ]
    assert all(w.page == 0 for w in r.chip.writes)
    ts = [w.t_us for w in r.chip.writes]
    assert ts == sorted(ts)


def test_machine_i2c_buffers_and_arguments(rig):
    r = rig(booted=True)
    i2c = r.i2c
    buf = bytearray(4)
    assert i2c.readfrom_mem_into(ADDR, B.CHIP_ID, buf) is None
    assert buf == bytearray([0xA0, 0xFB, 0x32, 0x0F])
    mv = memoryview(bytearray(6))
    i2c.readfrom_mem_into(ADDR, B.CHIP_ID, mv[2:4])
    assert bytes(mv) == b"\x00\x00\xa0\xfb\x00\x00"
    a = array.array("h", [0, 0])
    i2c.readfrom_mem_into(ADDR, B.CHIP_ID, a)
    assert a.tobytes() == bytes([0xA0, 0xFB, 0x32, 0x0F])
    for bad in (b"1234", 5, [0, 0], "ab"):
        with pytest.raises(TypeError):
            i2c.readfrom_mem_into(ADDR, B.CHIP_ID, bad)
    for bad in (5, [1], None):
        with pytest.raises(TypeError):
            i2c.writeto_mem(ADDR, B.OPR_MODE, bad)
    with pytest.raises(ValueError):
        i2c.readfrom_mem(ADDR, 0, 1, addrsize=12)
    with pytest.raises(TypeError):
        i2c.readfrom_mem(ADDR, 0.0, 1)
    with pytest.raises(OSError) as e:
        i2c.readfrom_mem(0x29, 0, 1)
    assert _errno(e) == errno.ENODEV
    # the register pointer: writeto sets it, readfrom reads on from it
    assert i2c.writeto(ADDR, bytes([B.CHIP_ID])) == 1
    assert i2c.readfrom(ADDR, 2) == b"\xa0\xfb"
    assert i2c.readfrom(ADDR, 1) == b"\x32"


def test_an_improper_remap_flips_vectors_and_keeps_a_unit_quaternion(rig):
    src = sea.Still(roll_deg=10, pitch_deg=5)
    r = rig(src, booted=True, noise=0, acc_bias_ms2=(0, 0, 0))
    r.wr(B.AXIS_MAP_SIGN, 0x01)  # z negated only: a left-handed output frame
    r.mode(B.NDOF)
    f = src.state(0).specific_force_body()
    assert _close([v / 100 for v in r.vec(B.ACC_DATA)], (f[0], f[1], -f[2]), 0.006)
    q = r.vec(B.QUA_DATA, 4)
    assert math.sqrt(sum(c * c for c in q)) / 16384 == pytest.approx(1.0, abs=2e-4)


def test_an_undefined_mode_value_is_ignored(rig):
    r = rig(booted=True)
    r.wr(B.OPR_MODE, 0x0D)
    r.wait_ms(20)
    assert r.u8(B.OPR_MODE) == B.CONFIG and r.chip.ro_writes == 1
