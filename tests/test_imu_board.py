"""The IMU board's firmware against the register-level BNO055 model, in lockstep.

The driver (firmware/imu/bno055.py) and the node (firmware/imu/node.py) run unmodified on the
emulated I2C bus; the model (host_emulator/bno055/) is the chip, moved by the emulated sea.
"""

import json
import math

import pytest

from host_emulator import bno055 as chipmodel
from host_emulator import sea
from host_emulator.lockstep import Lockstep
from support import IDEAL_IMU, closing, recorder

DEG = math.pi / 180


class ImuRig:
    def __init__(self, motion=None, imu=None, config=None, **chip):
        self.ls = Lockstep()
        self.messages = []
        self.ls.host.subscribe("stewart/#", recorder(self.messages, lambda: self.ls.now_ms))
        sections = {"imu": dict(imu or {})}
        cfg = config if config is not None else self.ls.imu_config(**sections)
        self.board = self.ls.add_imu_board(cfg, motion, **chip)
        self.node = self.board.node
        self.chip = self.board.chip

    def run(self, ms, until=None):
        return self.ls.run(ms, until)

    def start(self):
        assert self.run(3000, lambda: self.board.state == "RUN"), self.node.fault
        return self

    def on(self, topic, since=0):
        return [b for t, tp, b in self.messages if tp == topic and t >= since]

    def errors(self, since=0):
        return [b["error"] for b in self.on("stewart/node/imu/error", since)]

    def send(self, **cmd):
        self.ls.host.publish("stewart/node/imu/cmd", json.dumps(cmd))

    def close(self):
        self.ls.close()


@pytest.fixture
def rig():
    yield from closing(ImuRig)


# -- start-up ------------------------------------------------------------------------------------
def test_start_up_register_sequence(rig):
    r = rig().start()
    w = r.chip.writes
    regs = [x.reg for x in w]
    assert regs == [0x3D, 0x3F, 0x07, 0x3E, 0x3B, 0x41, 0x42, 0x55, 0x3D]
    assert w[0].data == b"\x00" and w[-1].data == b"\x0c"  # CONFIG first, NDOF last
    assert w[1].data == b"\x20"  # RST_SYS
    offsets = w[7].data
    assert len(offsets) == 22
    want = [-22, -13, -29, -1820, 230, 70, -2, -2, 1, 1000, 816]  # SPEC §4: acc, mag, gyr, radii
    assert [
        int.from_bytes(offsets[i : i + 2], "little", signed=True) for i in range(0, 22, 2)
    ] == want
    # the datasheet's waits were kept: nothing written or read during a mode switch, and no
    # configuration write was ignored for being outside CONFIG
    assert r.chip.too_fast == 0 and r.chip.ignored_writes == 0 and r.chip.ro_writes == 0
    # the offsets were written after the reset's boot time, in CONFIG
    assert w[7].t_us - w[1].t_us >= 650_000
    assert r.node.status()["offsets"] == "config"


def test_boot_waits_for_the_chip(rig):
    r = rig(boot_ms=900)  # a slow cold boot: NACK for 0.9 s
    assert r.run(3000, lambda: r.board.state == "RUN")
    assert r.chip.nacked > 0 and r.errors() == []  # waited, not failed


def test_absent_chip_is_a_clear_fault_and_retried(rig):
    r = rig()
    for bus in r.board.hw.i2c_buses.values():
        bus.detach(0x28)
    r.run(2500)
    assert r.board.state in ("FAULT", "START")
    errs = r.errors()
    assert errs and errs[0].startswith("no answer at I2C address 0x28 within 1000 ms")
    assert r.on("stewart/imu") == []


def test_offsets_read_back_mismatch_is_detected(rig):
    class Corrupting(chipmodel.BNO055):
        def write(self, memaddr, data):
            if memaddr == 0x55:  # one offset byte does not take its value
                data = bytes([data[0] ^ 0x01]) + bytes(data[1:])
            return super().write(memaddr, data)

    ls = Lockstep()
    try:
        from imu import board as imu_board
        from host_emulator import board as emulated

        cfg = ls.imu_config()
        hw = ls.world.add_board(emulated.EmulatedBoard("imu"))
        chip = Corrupting(sea.Still())
        hw.i2c_bus(22, 21).attach(0x28, chip)
        errors = []
        ls.host.subscribe("stewart/node/imu/error", lambda t, p: errors.append(json.loads(p)))
        with hw.active():
            node = imu_board.build(cfg)
        from host_emulator.lockstep import ImuBoard

        ls.boards.append(ImuBoard(hw, node, chip, cfg))
        ls.run(1500)
        assert errors and "calibration offsets read back as" in errors[0]["error"]
        assert node.fault.startswith("calibration offsets read back as")
    finally:
        ls.close()


def test_a_bug_in_configure_is_not_an_i2c_fault(rig):
    """Only the bus's OSError and the chip's BNO055Error are faults to retry: a programming
    error ends the loop (common/loop.py logs it as fatal) instead of being retried forever."""
    r = rig()
    for bus in r.board.hw.i2c_buses.values():
        bus.detach(0x28)  # the first configure fails on the bus: FAULT, a retry after 400 ms

    def broken(*args):
        raise TypeError("a bug")
        yield  # a generator, as configure() is

    r.node.chip.configure = broken  # the retry runs into a bug
    with pytest.raises(TypeError, match="a bug"):
        r.run(5000)
    assert r.node.i2c_faults == 1 and not [e for e in r.errors() if "a bug" in e]


def test_rejected_axis_map_is_detected(rig):
    r = rig(imu={"placement": [0x00, 0x00]})  # x, y and z all on x: the chip keeps 0x24
    r.run(1500)
    assert r.chip.remap_rejected == 1
    assert r.errors()[0].startswith("AXIS_MAP_CONFIG rejected 0x00 (reads 0x24)")
    assert r.on("stewart/imu") == []


# -- outputs ----------------------------------------------------------------------------------
def _last_imu(r):
    return r.on("stewart/imu")[-1]


def test_raw_stream_with_every_sample_in_a_fusion_mode(rig):
    """NDOF: stewart/imu/raw beside stewart/imu, sample for sample: no orientation (ROS:
    covariance[0] = -1), the fused rate the chip reports, its accelerometer with gravity."""
    r = rig(sea.SineSea(), noise=0.0).start()
    r.run(300)
    imu, raw = r.on("stewart/imu"), r.on("stewart/imu/raw")
    assert len(raw) == len(imu) > 20
    last, fused = raw[-1], imu[-1]
    assert last["header"]["seq"] == fused["header"]["seq"]
    assert last["orientation_covariance"][0] == -1
    assert last["angular_velocity"] == fused["angular_velocity"]
    f = last["linear_acceleration"]
    assert math.sqrt(f["x"] ** 2 + f["y"] ** 2 + f["z"] ** 2) == pytest.approx(sea.G, abs=0.7)


def test_amg_publishes_rates_a_fusion_mode_holds_at_zero(rig):
    """AMG (FACTS A8): a slow roll (1° at 1 rad/s: 1 °/s, below the fusion's slow-motion
    threshold) shows in stewart/imu/raw's rates; no stewart/imu (no fusion); the data are
    uncompensated (DS 3.6), the node takes the offsets off: the accelerometer reads the
    specific force at the chip's mounting point within noise, not the thesis' 0.29 m/s² of
    accelerometer offset off."""
    motion = sea.SineSea(roll_deg=1.0, pitch_deg=0.5, omega=1.0, heave_acc=0.0)
    r = rig(motion, imu={"mode": "AMG"}, noise=0.0, fusion_params={"wander_dps": 0.02})
    r.start()
    r.run(3000)
    assert r.on("stewart/imu") == []
    raw = r.on("stewart/imu/raw")
    assert len(raw) > 250
    t = r.ls.clock.now_us() / 1e6
    s = motion.state(t - 0.005)
    last = raw[-1]
    tol = 0.02 * DEG + 1.1e-3  # 10 ms of change at 1°/s² of angular acceleration, 1 LSB
    for k, axis in enumerate("xyz"):
        assert last["angular_velocity"][axis] == pytest.approx(s.omega_body[k], abs=tol), axis
    assert max(abs(m["angular_velocity"]["x"]) for m in raw) > 0.8 * DEG
    f = s.specific_force_at(r.chip.lever_arm)
    for k, axis in enumerate("xyz"):
        assert last["linear_acceleration"][axis] == pytest.approx(f[k], abs=0.03), axis
    assert r.node.status()["mode"] == "AMG"


def test_scales_and_units_against_the_sea(rig):
    motion = sea.SineSea()
    r = rig(motion, noise=0.0, **IDEAL_IMU).start()
    r.run(500)
    t = r.ls.clock.now_us() / 1e6
    m = _last_imu(r)
    s = motion.state(t - 0.005)  # the last sample: at most one 10 ms period old
    w = m["orientation"]
    assert math.isclose(w["x"] ** 2 + w["y"] ** 2 + w["z"] ** 2 + w["w"] ** 2, 1, abs_tol=1e-3)
    av = m["angular_velocity"]
    tol = 0.012 * 12 * DEG + 1.1e-3 + 0.2 * DEG  # 10 ms of change at the sea's rates, 1 LSB
    for k, axis in enumerate("xyz"):
        assert av[axis] == pytest.approx(s.omega_body[k], abs=tol), axis
    # rad/s, not dps: the sea rolls at up to 12°/s = 0.21 rad/s
    assert max(abs(b["angular_velocity"]["x"]) for b in r.on("stewart/imu")) < 0.25
    la = m["linear_acceleration"]
    assert abs(la["z"]) <= 0.45  # heave ±0.4 m/s², gravity removed
    mag = r.on("stewart/mag")[-1]["magnetic_field"]
    b = math.sqrt(sum(v * v for v in mag.values()))
    assert b == pytest.approx(r.chip.field_ut * 1e-6, rel=0.02)  # tesla
    assert r.on("stewart/mag")[-1]["header"]["frame_id"] == "imu_bno055"


def _euler_spec(q):
    """SPEC §4 / thesis eq. 5.7 (standard ZYX), written out independently of the firmware."""
    w, x, y, z = q["w"], q["x"], q["y"], q["z"]
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll / DEG, pitch / DEG, yaw / DEG


@pytest.mark.parametrize(
    "angles", [(0, 0, 0), (10, 0, 0), (0, -5, 0), (0, 0, 30), (4, -3, 120), (-2, 2, -45)]
)
def test_quaternion_to_euler_known_angles(rig, angles):
    r = rig(sea.Still(*angles), noise=0.0, **IDEAL_IMU).start()
    r.run(200)
    got = _euler_spec(_last_imu(r)["orientation"])
    assert got == pytest.approx(angles, abs=0.02)  # 2**-14 resolution


def test_placement_remap(rig):
    # the chip sits rotated on the boat (P5); configured for it, the outputs are the boat's
    motion = sea.Still(6, -3, 20)
    r = rig(motion, imu={"placement": "P5"}, placement="P5", noise=0.0).start()
    r.run(200)
    assert _euler_spec(_last_imu(r)["orientation"]) == pytest.approx((6, -3, 20), abs=0.05)
    # configured for the default placement, they are not
    r2 = rig(motion, placement="P5", noise=0.0).start()
    r2.run(200)
    assert _euler_spec(_last_imu(r2)["orientation"]) != pytest.approx((6, -3, 20), abs=1)


def test_amg_takes_the_offsets_off_in_the_boats_frame(rig):
    """AMG on a chip that sits rotated (P5): the offsets, which the chip holds in its own
    axes, come off the remapped data through the same remap (bno055.output_offsets): the
    raw accelerometer reads the boat-frame specific force (the thesis offsets are 0.13 to
    0.29 m/s² on each axis: a wrong map shows), the gyro reads zero at rest."""
    motion = sea.Still(6, -3, 20)
    chip = {"placement": "P5", "noise": 0.0, "fusion_params": {"wander_dps": 1e-9}}
    r = rig(motion, imu={"placement": "P5", "mode": "AMG"}, **chip).start()
    r.run(200)
    last = r.on("stewart/imu/raw")[-1]
    f = motion.state(0.0).specific_force_at(r.chip.lever_arm)
    for k, axis in enumerate("xyz"):
        assert last["linear_acceleration"][axis] == pytest.approx(f[k], abs=0.011), axis
        assert abs(last["angular_velocity"][axis]) < 1.1e-3, axis  # 1 LSB


def test_100_hz_stamps_and_seq(rig):
    r = rig(sea.IrregularSea(seed=3)).start()
    t0 = r.ls.now_ms
    r.run(2000)
    msgs = r.on("stewart/imu", t0)
    assert 199 <= len(msgs) <= 201
    seq = [m["header"]["seq"] for m in msgs]
    assert seq == list(range(seq[0], seq[0] + len(seq)))
    stamps = [m["header"]["stamp"] for m in msgs]
    gaps = [round((b - a) * 1000) for a, b in zip(stamps, stamps[1:])]
    assert set(gaps) <= {9, 10, 11}
    cal = r.on("stewart/imu/calibration", t0)
    assert 2 <= len(cal) <= 3 and set(cal[0]) == {"sys", "gyro", "accel", "mag"}


# -- faults --------------------------------------------------------------------------------------
def test_nack_mid_run_faults_reports_and_recovers(rig):
    r = rig().start()
    r.run(300)
    r.chip.nack(3)  # one read and both retries
    t = r.ls.now_ms
    r.run(50)
    assert r.board.state in ("FAULT", "START")
    assert r.errors(t)[0].startswith("read failed: OSError 19 (ENODEV: no ACK)")
    status = r.on("stewart/node/imu/status", t)
    assert any(s["state"] == "FAULT" and s["fault"].startswith("read failed") for s in status)
    assert r.run(3000, lambda: r.board.state == "RUN")
    assert r.on("stewart/node/imu/status")[-1]["fault"] is None
    assert [w.reg for w in r.chip.writes].count(0x55) == 2  # offsets written again


def test_single_nack_is_retried_not_a_fault(rig):
    r = rig().start()
    r.chip.nack(1)
    r.run(100)
    assert r.board.state == "RUN" and r.node.chip.retried == 1 and r.errors() == []


def test_clock_stretch_timeout(rig):
    r = rig().start()
    r.chip.stretch(20_000, 3)  # beyond the ESP32's ~13 ms hardware limit, three times
    t = r.ls.now_ms
    r.run(100)
    errs = r.errors(t)
    assert errs and "ETIMEDOUT" in errs[0]
    assert r.run(3000, lambda: r.board.state == "RUN")


def test_chip_reset_mid_run_is_detected_and_reconfigured(rig):
    r = rig(sea.SineSea()).start()
    r.run(500)
    n = len(r.on("stewart/imu"))
    r.chip.reset()
    t = r.ls.now_ms
    r.run(3000)
    assert r.board.state == "RUN"
    assert len(r.errors(t)) >= 1
    assert [w.reg for w in r.chip.writes].count(0x55) == 2
    # nothing was published while the chip was down: every message is a fresh sample
    stamps = [m["header"]["stamp"] for m in r.on("stewart/imu")]
    assert len(stamps) > n and all(b > a for a, b in zip(stamps, stamps[1:]))


def test_system_error_is_a_fault(rig):
    r = rig().start()
    r.chip.fail(3)
    t = r.ls.now_ms
    r.run(50)
    assert r.errors(t)[0].startswith("the chip reports system error 3")
    r.chip.fail(0)
    assert r.run(3000, lambda: r.board.state == "RUN")


# -- calibration ---------------------------------------------------------------------------------
def test_calibrate_stores_offsets_used_at_next_boot(rig, tmp_path):
    # a chip with its own biases (not the thesis'): moved through the six faces, then rolling
    motion = sea.Stations(dwell_s=2.5, move_s=1.0)  # the first face outlasts the start-up
    biases = dict(
        gyro_bias_dps=(0.5, -0.25, 0.125),
        acc_bias_ms2=(0.1, -0.2, 0.05),
        mag_hard_iron_ut=(-40.0, 12.0, 3.0),
    )
    offsets_file = str(tmp_path / "calibration.json")
    r = rig(motion, imu={"offsets_file": offsets_file}, **biases).start()
    r.send(cmd="calibrate")
    r.run(50)
    assert r.errors()[-1].startswith("calibrate refused: not calibrated yet")
    assert r.run(30000, lambda: r.node.chip.calibration() == (3, 3, 3, 3)), (
        r.node.chip.calibration()
    )
    r.send(cmd="calibrate")
    assert r.run(500, lambda: r.on("stewart/imu/offsets"))
    msg = r.on("stewart/imu/offsets")[-1]
    assert msg["stored"] and msg["source"] == "stored"
    stored = json.loads(open(offsets_file).read())
    assert stored == msg["offsets"]
    assert stored["gyro"] == [8, -4, 2]  # the bias in 1/16 dps, as the chip learned it
    assert r.board.state == "RUN"
    # the next boot writes the stored offsets, not the thesis' averages
    r2 = rig(sea.Still(), imu={"offsets_file": offsets_file}, **biases).start()
    from imu.bno055 import unpack_offsets

    written = [w.data for w in r2.chip.writes if w.reg == 0x55]
    assert unpack_offsets(written[0]) == stored
    assert r2.node.status()["offsets"] == "stored"
    # and "defaults" goes back to them
    r2.send(cmd="calibrate", defaults=True)
    r2.run(50)
    import os

    assert not os.path.exists(offsets_file)
    assert r2.node.status()["offsets"] == "config"


def test_motor_commands(rig):
    r = rig().start()
    r.ls.host.publish("stewart/cmd", json.dumps({"cmd": "home"}))  # for the motor boards
    r.run(300)
    assert r.errors() == []
    r.send(cmd="home")
    r.run(50)
    assert r.errors() == ["unknown cmd 'home' (one of calibrate, reset)"]


def test_board_json_errors():
    from imu import board as imu_board

    base = {"node": "imu", "kind": "imu"}
    for bad, msg in (
        ({"imu": {"mode": "FAST"}}, "imu.mode 'FAST' is not a mode the board runs"),
        ({"imu": {"placement": 9}}, "placement must be"),
        ({"imu": {"rate_hz": 33}}, "rate_hz must divide 1000"),
        ({"imu": {"offsets": {"accel": [1, 2]}}}, "offsets.accel must be 3"),
        ({"imu": {"rates": 1}}, "unknown key 'rates'"),
        ({"kind": "motor"}, "is not an IMU board"),
    ):
        with pytest.raises(ValueError, match=msg):
            imu_board.settings(dict(base, **bad))


def test_waits_count_from_the_end_of_slow_transfers(rig):
    # every transfer is stretched 2.5 ms: a start-up step with several transfers takes longer
    # than the mode switch it then waits for; the wait must start after them, not before
    r = rig(stretch_us=2500)
    assert r.run(3000, lambda: r.board.state == "RUN"), r.errors()
    assert r.errors() == [] and r.chip.too_fast == 0
