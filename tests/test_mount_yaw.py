"""The base IMU's mounting yaw estimated at sea (tools/rig/controller/mount_yaw.py,
docs/CALIBRATION.md): recovered from a sea's rates, frozen when it cannot tell, bounded and
slew-limited, applied by the controller to the base's attitude the law uses."""

import contextlib
import io
import math

from host_emulator import sea
from host_emulator.bno055 import LEVER_ARM_M
from host_emulator.build import Build
from host_emulator.platform import Platform
from tools.rig.controller import PlatformController
from tools.rig.controller.calibration_file import Calibration
from tools.rig.controller.mount_yaw import MountYaw

DEG = math.pi / 180
DT = 0.01  # both IMUs at 100 Hz


def _rot_z(a, v):
    c, s = math.cos(a), math.sin(a)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def _boat_rate(t, circle=False):
    """The boat's rate (rad/s, the base's frame): the thesis sea's roll and pitch (2° at
    6 rad/s, 1.1 rad apart) and a swell (1° at 1.3 rad/s) beside it; `circle`: a pure circle."""
    if circle:
        return (12 * DEG * math.cos(6 * t), -12 * DEG * math.sin(6 * t), 0.0)
    return (
        12 * DEG * math.cos(6 * t) + 1.3 * DEG * math.cos(1.3 * t),
        12 * DEG * math.cos(6 * t + 1.1) + 1.3 * DEG * math.sin(1.3 * t + 0.4),
        0.5 * DEG * math.cos(0.1 * t),
    )


def _sea(est, yaw, seconds, lag_s=0.02, scale=1.0, circle=False, trace=None):
    """`seconds` of a sea through an estimator: the base IMU mounted `yaw` (rad) off, the law
    compensating what it measures with the yaw in use, the legs `lag_s` behind."""
    delay = int(round(lag_s / DT))
    past = []  # ω_b the law commanded, newest last
    for k in range(int(seconds / DT)):
        t = k * DT
        boat = tuple(scale * v for v in _boat_rate(t, circle))
        gyro = _rot_z(-yaw, boat)  # Mᵀ·ω_boat, M = Rz(yaw)
        est.on_base(gyro, t)
        past.append(_rot_z(est.yaw, gyro))
        legs = past[-1 - delay] if len(past) > delay else (0.0, 0.0, 0.0)
        est.update(tuple(boat[i] - legs[i] for i in range(3)), t + 0.004)  # the plate
        if trace is not None:
            trace.append((t, est.yaw))


def test_the_estimate_recovers_a_seeded_yaw_within_a_tenth_of_a_degree_in_three_minutes():
    est = MountYaw()
    _sea(est, 2.9 * DEG, 180.0)
    assert est.frozen is None
    assert abs(est.yaw - 2.9 * DEG) < 0.1 * DEG
    assert abs(est.lag - 0.02) < 0.005  # the legs' lag told apart from the yaw


def test_it_never_moves_faster_than_its_rate_and_stays_within_its_bound():
    est, trace = MountYaw(rate_deg_s=0.1, limit_deg=5.0), []
    _sea(est, 4.0 * DEG, 120.0, trace=trace)
    steps = [abs(b[1] - a[1]) / (b[0] - a[0]) for a, b in zip(trace, trace[1:])]
    assert max(steps) <= 0.1 * DEG * 1.0001
    assert abs(est.yaw - 4.0 * DEG) < 0.2 * DEG
    far = MountYaw(limit_deg=5.0)
    _sea(far, 8.0 * DEG, 60.0)  # beyond any build: something is wrong
    assert far.yaw == 0.0 and far.frozen.startswith("the fit +8.0")


def test_it_freezes_when_the_sea_cannot_tell_a_yaw_from_a_lag():
    est = MountYaw()
    _sea(est, 2.0 * DEG, 60.0, circle=True)  # a pure circle: a lag is a turn of its rates
    assert est.frozen.startswith("the fit ill-conditioned") and est.yaw == 0.0


def test_it_freezes_on_a_calm_sea():
    est = MountYaw(min_rate_deg_s=1.0)
    _sea(est, 2.0 * DEG, 60.0, scale=0.05)  # 0.6°/s rms
    assert est.frozen.startswith("the sea too calm") and est.yaw == 0.0


def test_it_freezes_and_keeps_its_value_while_an_imu_is_silent():
    est = MountYaw()
    _sea(est, 2.0 * DEG, 60.0)
    moved = est.yaw
    assert moved > 0.5 * DEG and est.frozen is None
    assert est.report(fresh=False)["frozen"] == "top IMU silent"
    assert est.update((0.1, 0.0, 0.0), 61.0) == moved  # the base silent for 1 s
    assert est.frozen == "base IMU silent"


def _platform_run(seconds, **cfg):
    """Seed 1's build (its base IMU 2.9° off in yaw) on the sine sea, the base IMU's tilt
    calibrated (as calibrate level finds it), both IMU boards in AMG, the controller's own
    attitude with the lever arm, 20 ms end to end (as bench/calibration.py)."""
    b = Build.draw(1)
    held = []
    base = {"top_imu": "imu2", "trim": False, "attitude": "own", "lever_arm": LEVER_ARM_M}

    def make(pub, now):
        ctl = PlatformController(pub, now, dict(base, **cfg))
        ctl.log = lambda s: None
        ctl.use_calibration(Calibration((b.base_imu[0], b.base_imu[1], 0.0), (0.0, 0.0)))
        held.append(ctl)
        return ctl

    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            sea.SineSea(),
            make,
            seed=1,
            build=b,
            top_imu=True,
            imu_mode="AMG",
            top_imu_mode="AMG",
            hop_ms=10,
        )
        try:
            p.start()
            p.measure(5.0, settle_s=seconds)
        finally:
            p.close()
    return b, p, held[0]


def test_the_controller_turns_the_base_imus_attitude_by_the_estimate_at_sea():
    b, p, ctl = _platform_run(60.0, mount_yaw_tau_s=10.0, mount_yaw_rate_deg_s=0.5)
    d = ctl.status()["mount_yaw"]
    assert d["frozen"] is None
    # the yaw that best aligns the compensation: the drawn 2.9° and about 1° the loop's own
    # (docs/CALIBRATION.md)
    assert 2.5 < d["yaw_deg"] < math.degrees(b.base_imu[2]) + 2.0
    assert abs(math.degrees(ctl.base_mounting.rpy[2]) - d["yaw_deg"]) < 1e-3
    assert p.report()["ratio"] > 0.95  # 0.92 without it (docs/CALIBRATION.md)
    assert (
        max(r["leg_speed"] for r in p.truth.rows)
        <= max(a["v_max_mm_s"] for a in p.actuator_params) + 0.5
    )


def test_calibrate_yaw_stores_the_estimate_and_the_file_stays_readable(tmp_path):
    from tools.rig.controller import calibration_file as cf
    from tools.rig.controller.calibrate_cli import store_yaw

    old = {  # a level calibration as written before: no yaw, no yaw_at_sea
        "kind": "stewart-calibration",
        "version": 1,
        "rig": "thesis-rig",
        "method": "level",
        "created": "2026-12-25T03:10:00Z",
        "base_imu_deg": [-0.406, 0.43, 0.0],
        "plate_deg": [0.0, 0.0],
        "top_imu_deg": [-0.048, 0.011, 0.0],
        "levels": "plate",
        "fit": {"jogs": 9},
    }
    path = tmp_path / "thesis-rig.calibration.json"
    path.write_text(__import__("json").dumps(old))
    cal = cf.load(path, "thesis-rig")
    lines = []
    frozen = {"frozen": "base IMU silent", "updates": 0, "yaw": 0.0}
    assert store_yaw(cal, frozen, path, 180.0, lines.append) == 1  # it never moved
    assert cf.load(path, "thesis-rig").base_imu[2] == 0.0
    got = {"yaw_deg": 4.07, "fit_deg": 4.06, "lag_ms": -1.8, "misfit": 0.07, "frozen": None}
    got.update(updates=9000, yaw=4.07 * DEG)
    assert store_yaw(cal, got, path, 180.0, lines.append) == 0
    new = cf.load(path, "thesis-rig")
    assert abs(new.base_imu[2] - 4.07 * DEG) < 1e-6
    assert new.base_imu[:2] == cal.base_imu[:2] and new.levels == "plate"
    assert new.top_imu == cal.top_imu and new.fit["jogs"] == 9
    assert new.fit["yaw_at_sea"]["fit_deg"] == 4.06 and new.fit["yaw_at_sea"]["seconds"] == 180
    held = []
    ctl = PlatformController(lambda *a: None, lambda: 0.0, {"top_imu": "imu2"})
    ctl.log = held.append
    ctl.use_calibration(new)  # the estimate starts from the stored yaw, bounded around it
    assert abs(ctl.mount_yaw.yaw0 - 4.07 * DEG) < 1e-6 and ctl.mount_yaw.yaw == ctl.mount_yaw.yaw0
    assert abs(ctl.base_mounting.rpy[2] - 4.07 * DEG) < 1e-6


def test_the_yaw_turns_the_mounting_about_the_vertical_the_level_calibration_saw():
    from tools.geometry import kinematics as K
    from tools.rig.controller.correction import BaseMounting

    cal = Calibration((-0.4 * DEG, 0.43 * DEG, 0.0), (0.0, 0.0), method="level")
    cal.fit = {"pose_deg": [1.1, -0.6, 0.2]}  # the level pose: the dock's tilt and the plate's
    u = cal.vertical()
    still = K.mat_vec(K.transpose(BaseMounting(cal.base_imu).m), u)  # what the IMU read
    turned = BaseMounting(cal.base_imu, 4.0 * DEG, u)
    again = K.mat_vec(K.transpose(turned.m), u)
    assert max(abs(a - b) for a, b in zip(still, again)) < 1e-12  # still what it read
    about_z = BaseMounting((cal.base_imu[0], cal.base_imu[1], 4.0 * DEG))
    moved = K.mat_vec(K.transpose(about_z.m), u)
    assert math.acos(min(1.0, sum(a * b for a, b in zip(still, moved)))) > 0.05 * DEG
