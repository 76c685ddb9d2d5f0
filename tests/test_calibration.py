"""Calibrating the platform as built (tools/rig/controller/calibrate.py, calibration_file.py,
correction.py, trim.py; docs/CALIBRATION.md): the calibration finds the seeded build errors,
the controller uses its file or refuses a bad one, the trim levels and freezes."""

import contextlib
import io
import json
import math
import pathlib

import pytest

from host_emulator import sea
from host_emulator.build import Build
from host_emulator.platform import Platform
from tools.geometry import kinematics as K
from tools.rig.controller import PlatformController
from tools.rig.controller import calibration_file as CF
from tools.rig.controller.calibrate import LevelCalibration, PlatformCalibration
from tools.rig.controller.calibrate import level_tilt as calibrate_level_tilt
from tools.rig.controller.calibrate_cli import parse_jog
from tools.rig.controller.residual import Residual
from tools.rig.controller.trim import Trim

REPO = pathlib.Path(__file__).resolve().parents[1]
DEG = math.pi / 180
DOCK = sea.Still(1.0, -0.5, 30.0)  # the boat still, not level
QUICK = {"move_s": 1.0, "settle_s": 0.6, "average_s": 1.0}


def _run(
    build, procedure=None, calibration=None, motion=DOCK, seconds=3.0, top=True, imu="ideal", **cfg
):
    held = []

    def make(pub, now):
        ctl = PlatformController(pub, now, dict({"top_imu": "imu2"} if top else {}, **cfg))
        ctl.log = lambda s: None
        ctl.procedure = procedure
        if calibration is not None:
            ctl.use_calibration(calibration)
        held.append(ctl)
        return ctl

    with contextlib.redirect_stdout(io.StringIO()):
        # the IMUs' fused orientation the truth plus noise ("ideal"), unless told: the
        # calibrations average the raw specific force, the trim low-passes it
        p = Platform(motion, make, seed=1, build=build, top_imu=top, imu=imu)
        try:
            p.start()
            if procedure is not None:
                assert p.ls.run(120_000, lambda: held[0].done)
            else:
                p.measure(seconds, settle_s=2.0)
        finally:
            p.close()
    return p, held[0]


def _top_through_plate(build):
    """N = E·M_top at home: the top IMU as the calibration sees it (the build's truth)."""
    x_mm = [(v - K.L_ZERO) * 1000 for v in K.leg_lengths(K.HOME)]
    real, _ = build.forward(build.lengths(x_mm), K.HOME)
    e = K.mat_mul(K.transpose(K.rot_xyz(*K.HOME[3:])), K.rot_xyz(*real[3:]))
    return K.mat_mul(e, build.mounting_matrix("top"))


def test_calibrate_platform_recovers_the_seeded_errors():
    b = Build.draw(1)
    _, ctl = _run(b, PlatformCalibration(**QUICK))
    assert ctl.state == "STOPPED" and ctl.reason == "calibrate platform done"
    cal, report = ctl.procedure_result
    # the base IMU's tilt on the base (its yaw: not observable with the boat still), to the
    # pose-dependent part of the build's error the fit does not model (docs/CALIBRATION.md):
    # 0.025° / 0.203° here with the legs on their set points (0.042° / 0.188° when they stood
    # up to 0.1 pulse short of them)
    assert cal.base_imu[0] == pytest.approx(b.base_imu[0], abs=0.25 * DEG)
    assert cal.base_imu[1] == pytest.approx(b.base_imu[1], abs=0.25 * DEG)
    assert cal.base_imu[2] == 0.0 and any("yaw" in w for w in report["not_observable"])
    # the top IMU as seen through the plate: its z axis (what the controller levels)
    n_true, n_found = _top_through_plate(b), K.rot_zyx(*cal.top_imu)
    tilt_error = math.acos(min(1.0, sum(n_true[k] * n_found[k] for k in (2, 5, 8))))
    assert tilt_error < 0.15 * DEG, tilt_error / DEG  # 0.136° on the merged IMU model
    assert report["residual_rms_deg"] < 0.1 and report["stations"] == 14


def test_the_calibration_levels_the_top_imu_on_a_still_boat():
    b = Build.draw(1)
    _, ctl = _run(b, PlatformCalibration(**QUICK))
    cal, _ = ctl.procedure_result
    before, _ = _run(b, calibration=None, trim=False)
    after, c2 = _run(b, calibration=cal, trim=False)
    assert c2.status()["calibration"].startswith("platform calibration")
    mean = lambda p: sum(r["plat_tilt"] for r in p.truth.rows) / len(p.truth.rows)  # noqa: E731
    # the top IMU's own tilt on the plate stays (seed 1: 0.06°)
    assert mean(before) > 0.4 and mean(after) < 0.15


def test_calibrate_level_stores_the_base_imus_tilt():
    b = Build(base_imu=(0.6 * DEG, -0.4 * DEG, 2.0 * DEG), seed="level")
    level = LevelCalibration(average_s=1.0)
    # the operator jogged until a spirit level on the plate read level: on the dock's
    # Rz(30°)·Ry(-0.5°)·Rx(1°), the pose Rx(-1°)·Ry(0.5°)
    level.jog(-1.0 * DEG, 0.5 * DEG)
    level.confirm()
    _, ctl = _run(b, level, top=False)
    cal, report = ctl.procedure_result
    assert cal.method == "level" and cal.top_imu is None
    assert cal.base_imu[0] == pytest.approx(0.6 * DEG, abs=0.05 * DEG)
    assert cal.base_imu[1] == pytest.approx(-0.4 * DEG, abs=0.05 * DEG)
    assert "base IMU mounting yaw" in report["not_observable"]


def test_parse_jog():
    assert parse_jog("r+0.05") == (pytest.approx(0.05 * DEG), 0.0)
    assert parse_jog(" p -0.1 ") == (0.0, pytest.approx(-0.1 * DEG))
    assert parse_jog("OK") == "ok" and parse_jog("q") == "quit"
    assert parse_jog("x+1") is None and parse_jog("r+") is None


# -- the file -------------------------------------------------------------------------------
def _cal():
    return CF.Calibration((0.01, -0.02, 0.0), (0.001, 0.002), (0.0, 0.0, 0.05), "platform", "rig")


def test_a_calibration_file_round_trips(tmp_path):
    path = CF.save(_cal(), CF.path_beside(tmp_path / "rig.json"))
    assert path.name == "rig.calibration.json"
    got = CF.load(path, "rig")
    assert got.base_imu == pytest.approx((0.01, -0.02, 0.0), abs=1e-6)
    assert got.top_imu == pytest.approx((0.0, 0.0, 0.05), abs=1e-6)
    assert CF.load(tmp_path / "none.json") is None


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "is not valid JSON"),
        ('{"kind": "stewart-site"}', "is not a calibration file"),
        ("[1, 2]", "is not a calibration file"),
        (None, "is the calibration of rig 'other', not of 'rig'"),
        ("range", "base_imu_deg"),
        ("missing", "plate_deg"),
    ],
)
def test_a_corrupt_or_foreign_calibration_is_refused_and_the_design_used(
    tmp_path, content, message
):
    path = tmp_path / "rig.calibration.json"
    d = _cal().as_dict()
    if content is None:
        d["rig"] = "other"
        content = json.dumps(d)
    elif content == "range":
        d["base_imu_deg"] = [45.0, 0.0, 0.0]
        content = json.dumps(d)
    elif content == "missing":
        del d["plate_deg"]
        content = json.dumps(d)
    path.write_text(content)
    with pytest.raises(CF.CalibrationError, match=message):
        CF.load(path, "rig")
    cal, note = CF.load_or_design(path, "rig")
    assert cal is None and note.startswith("design: calibration refused: ") and message in note
    ctl = PlatformController(lambda *a: None, lambda: 0.0, {}, log=lambda s: None)
    ctl.use_calibration(cal, note)
    assert ctl.status()["calibration"] == note
    assert not ctl.law.correction.active and ctl.base_mounting.identity  # the design


# -- the trim -------------------------------------------------------------------------------
def _imu(roll_deg, pitch_deg):
    w, x, y, z = K.quat_from_rpy(roll_deg * DEG, pitch_deg * DEG, 0.0)
    return {"orientation": {"w": w, "x": x, "y": y, "z": z}}


def test_the_trim_freezes_on_a_silent_top_imu():
    res, trim = Residual("imu2", "imu2", silent_s=0.5), Trim(tau_s=2.0, rate_deg_s=1.0)
    base = K.quat_to_matrix(K.quat_from_rpy(0.0, 0.0, 0.0))
    t = 0.0
    for _ in range(300):  # 3 s of a plate 0.5° off in roll
        res.on_sample(_imu(0.5, 0.0), t, base, K.HOME)
        trim.update(res, t)
        t += 0.01
    moved = trim.roll
    assert moved < -0.3 * DEG and trim.frozen is None  # it works against the tilt
    assert trim.report(res, t + 1.0)["frozen"] == "top IMU imu2 silent"
    assert trim.update(res, t + 1.0) == (moved, trim.pitch)  # frozen: it keeps its value


def test_the_trim_freezes_when_the_top_imu_disagrees_with_the_model():
    res, trim = Residual("imu2", "imu2"), Trim(disagree_deg=3.0)
    base = K.quat_to_matrix(K.quat_from_rpy(0.0, 0.0, 0.0))
    for k in range(10):
        res.on_sample(_imu(5.0, 0.0), k * 0.01, base, K.HOME)  # the board has come loose
        trim.update(res, k * 0.01)
    assert trim.frozen.startswith("top IMU disagrees with the model by 5.00°")
    assert trim.roll == trim.pitch == 0.0


def test_the_trim_levels_the_top_imu_in_drive():
    b = Build.draw(1)
    p, ctl = _run(b, motion=sea.SineSea(), seconds=25.0, trim_tau_s=3.0, trim_rate_deg_s=0.5)
    d = ctl.status()
    assert d["trim"]["frozen"] is None and abs(d["trim"]["roll_deg"]) > 0.1
    assert d["residual"]["mean_tilt_deg"] < 0.05  # the top IMU level on average
    assert (
        max(r["leg_speed"] for r in p.truth.rows)
        <= max(a["v_max_mm_s"] for a in p.actuator_params) + 0.5
    )


def test_calibrate_platform_needs_a_top_imu(tmp_path):
    from tools.rig.controller import calibrate_cli

    raw = json.loads((REPO / "site" / "thesis-rig.json").read_text())
    raw["boards"] = [b for b in raw["boards"] if b.get("mount") != "top"]
    site = tmp_path / "rig.json"
    site.write_text(json.dumps(raw))
    users = [b["node"] for b in raw["boards"]] + ["host"]
    secrets = {"wifi": {"password": "w"}, "mqtt": {u: "pw" for u in users}}
    (tmp_path / "rig.secrets.json").write_text(json.dumps(secrets))
    said = []
    assert calibrate_cli.run("platform", str(site), out=said.append) == 2
    assert "calibrate platform needs a top IMU" in said[0] and "calibrate level" in said[0]


def test_the_demo_compares_the_residual_measured_with_the_truth():
    from tools.dev.platform_figures import format_figures, residual_figures

    rows = [{"t": 0.01 * k, "plat_tilt": 0.2} for k in range(100)]
    f = residual_figures([(0.1, 0.25), (0.5, 0.15), (2.0, 9.9)], rows)  # the last: no truth
    assert f["measured_samples"] == 2
    assert f["measured_tilt_mean_deg"] == pytest.approx(0.2)
    assert f["measured_error_rms_deg"] == pytest.approx(0.05)
    base = {k: 0.0 for k in ("seconds", "boat_tilt_rms_deg", "boat_tilt_peak_deg")}
    base.update({k: 0.0 for k in ("platform_tilt_rms_deg", "platform_tilt_peak_deg", "ratio")})
    base.update(peak_leg_speed_mm_s=0.0, latency_p50_ms=0.0, latency_p99_ms=0.0)
    base.update(latency_samples=0, **f)
    assert any("measured (top IMU)" in line for line in format_figures(base))


# -- what must be level: the plate or the top IMU's frame -------------------------------------
def _plate_static_deg(p):
    """The plate's static tilt (the tilt of its mean z axis), ground truth."""
    return _BENCH.frame_figures(p.truth.rows, None)["plate_static_deg"]


def _load_bench():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_calibration", REPO / "bench" / "calibration.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_BENCH = _load_bench()


def test_the_static_tilt_is_the_tilt_of_the_mean_not_the_mean_tilt():
    # a plate wobbling 1° each way about a static 0.1° off level in roll: it stands 0.1° off
    # on average, though its tilt's magnitude averages about 0.64°
    rows = []
    for k in range(1000):
        a = 2 * math.pi * k / 100
        roll, pitch = 0.1 + math.cos(a), math.sin(a)
        rows.append({"plat_roll": roll, "plat_pitch": pitch, "boat_tilt": 2.0})
    f = _BENCH.frame_figures(rows, K.rot_zyx(0.0, 0.5 * DEG, 0.0))
    assert f["plate_static_deg"] == pytest.approx(0.1, abs=0.002)
    assert f["plate_mean_abs_deg"] > 0.6
    assert f["top_static_deg"] == pytest.approx(math.hypot(0.1, 0.5), abs=0.005)


def test_calibrate_level_finds_the_top_imus_mounting_on_the_plate_on_the_chip():
    # the chip's own fusion and a short dwell: the calibration averages the accelerometers
    b = Build(top_imu=(0.6 * DEG, -0.4 * DEG, 20.0 * DEG), seed="level")
    level = LevelCalibration(average_s=1.0)
    level.jog(-1.0 * DEG, 0.5 * DEG)  # the dock's Rx(1°)·Ry(-0.5°) undone: the plate level
    level.confirm()
    _, ctl = _run(b, level, imu="chip")
    cal, _ = ctl.procedure_result
    found = K.rot_zyx(*cal.top_imu)
    m = b.mounting_matrix("top")  # the plate's z axis in the top IMU's frame: row 3
    error = math.acos(min(1.0, sum(found[6 + k] * m[6 + k] for k in range(3))))
    assert error < 0.05 * DEG, error / DEG
    assert cal.levels == "plate"


def test_calibrate_platform_told_the_top_imus_mounting_levels_the_plate():
    b = Build.draw(2)  # the top IMU 0.5°, 0.77° off on the plate
    m = b.mounting_matrix("top")
    told = calibrate_level_tilt((m[6], m[7], m[8])) + (0.0,)  # as calibrate level stores it
    _, ctl = _run(b, PlatformCalibration(top_on_plate=told, **QUICK))
    cal, report = ctl.procedure_result
    assert cal.levels == "plate" and cal.top_imu == told
    _, alone = _run(b, PlatformCalibration(**QUICK))
    plate_cal, top_cal = cal, alone.procedure_result[0]
    assert top_cal.levels == "top_imu"
    on_plate, _ = _run(b, calibration=plate_cal, trim=False)
    on_top, _ = _run(b, calibration=top_cal, trim=False)
    assert _plate_static_deg(on_plate) < 0.05
    assert _plate_static_deg(on_top) > 0.5  # it levelled the top IMU, the plate 0.9° off


def test_calibrate_platform_says_what_it_cannot_tell_apart():
    _, ctl = _run(Build.draw(1), PlatformCalibration(**QUICK))
    _, report = ctl.procedure_result
    sd = report["separation_sd"]
    # the leg offsets' tilt at the yawed stations looks like the top IMU turning with the
    # plate: neither is told apart to the targets (0.05°, 0.2 mm)
    assert min(sd["top_imu_on_plate_deg"]) > 0.1
    assert min(sd["leg_offsets_mm"]) > 0.5 * sd["leg_prior_mm"]
    assert any("the top IMU's tilt on the plate" in w for w in report["not_observable"])


def test_the_trim_levels_what_the_accelerometer_says_not_the_fusion():
    res, trim = Residual("imu2", "imu2"), Trim(tau_s=2.0, rate_deg_s=1.0)
    base = K.quat_to_matrix(K.quat_from_rpy(0.0, 0.0, 0.0))
    g = 9.80665
    t = 0.0
    for _ in range(300):  # 3 s: the fusion says level, the accelerometer 0.5° of roll
        f = {"x": 0.0, "y": g * math.sin(0.5 * DEG), "z": g * math.cos(0.5 * DEG)}
        res.on_raw({"linear_acceleration": f}, t)
        res.on_sample(_imu(0.0, 0.0), t, base, K.HOME)
        trim.update(res, t)
        t += 0.01
    assert trim.roll < -0.2 * DEG and abs(trim.pitch) < 0.01 * DEG


def test_a_calibration_file_says_what_it_levels(tmp_path):
    cal = _cal()
    cal.levels = "plate"
    got = CF.load(CF.save(cal, tmp_path / "rig.calibration.json"), "rig")
    assert got.levels == "plate" and got.describe().endswith("levels the plate")
    d = _cal().as_dict()
    del d["levels"]  # a file from before `levels`: a platform calibration levelled the top IMU
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert CF.load(tmp_path / "old.json", "rig").levels == "top_imu"
