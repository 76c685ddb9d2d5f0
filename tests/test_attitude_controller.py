"""The controller's attitude sources (tools/rig/controller/sources.py, docs/ATTITUDE.md): the
chip's fusion (stewart/imu) or the project's own estimate (stewart/imu/raw), the estimate
published beside either on stewart/controller/attitude, stewart/speed taken in."""

import json
import math

import pytest

from host_emulator import sea as S
from support import closing
from test_controller import Platform
from tools.rig import controller as C
from tools.rig.controller.sources import AttitudeSources

DEG = math.pi / 180


@pytest.fixture
def platform():
    yield from closing(Platform)


def _up(q):
    """R(q)ᵀ·ẑ: the world's up in the body frame of q = (w, x, y, z)."""
    return (
        2 * (q[1] * q[3] - q[0] * q[2]),
        2 * (q[2] * q[3] + q[0] * q[1]),
        1 - 2 * (q[1] ** 2 + q[2] ** 2),
    )


def _tilt_error_deg(q, truth):
    """The angle between the verticals of q and the truth's attitude (body frame)."""
    a, b = _up(q), _up(truth)
    return math.degrees(math.acos(min(1.0, sum(x * y for x, y in zip(a, b)))))


def test_own_attitude_drives_from_the_raw_stream(platform):
    """`attitude: own`, the IMU board in AMG (no stewart/imu at all): one set point per raw
    sample, stamped with it; the estimate on stewart/controller/attitude is within 0.1° of
    the sea's attitude at the sample's time (the chip 0.5 m above the centre of rotation:
    the site's lever arm; the chip's gyro bias wanders by 0.2 °/s: learned within the 7 s
    from the board's start to the measurement)."""
    motion = S.SineSea()
    p = platform(
        {"duration_s": 8.0, "attitude": "own", "lever_arm": (0.0, 0.0, 0.5), "attitude_every": 1},
        motion=motion,
        imu={"mode": "AMG"},
    )
    assert p.until_state("DRIVE", 20000), p.ctl.reason
    p.run(4000)
    errors = []
    while not p.ctl.done:  # the bus has no latency: the last estimate is of the last read
        p.run(10)
        q = p.on("stewart/controller/attitude")[-1]["quaternion"]
        truth = motion.state(p.imu.chip.sample_us / 1e6).q
        errors.append(_tilt_error_deg((q["w"], q["x"], q["y"], q["z"]), truth))
    assert p.ctl.state == "STOPPED", p.ctl.reason
    assert len(errors) > 100 and max(errors) < 0.1
    assert p.on("stewart/imu") == []
    drive_ms = int(p.ctl.since * 1000) - 8000
    raw = p.on("stewart/imu/raw", drive_ms + 1000)
    sps = p.on("stewart/setpoints", drive_ms + 1000)
    assert len(raw) >= 250 and abs(len(sps) - len(raw)) <= 2
    assert [m["stamp"] for m in sps[:3]] == [m["header"]["stamp"] for m in raw[:3]]
    st = p.statuses[-1]["attitude"]
    assert st["source"] == "own" and st["own_deg"] is not None and st["chip_deg"] is None


def test_the_estimate_is_published_beside_the_chips_fusion(platform):
    """`attitude: chip` (the default): stewart/imu drives; the estimate from the raw stream
    (NDOF's rates, as the chip reports them) is published beside it, with every 5th sample
    (attitude_every), stamped with it."""
    p = platform({"duration_s": 2.0})
    p.run(20000, lambda: p.ctl.done)
    assert p.ctl.state == "STOPPED", p.ctl.reason
    imu, raw = p.on("stewart/imu"), p.on("stewart/imu/raw")
    est = p.on("stewart/controller/attitude")
    assert len(raw) == len(imu) > 300 and abs(len(est) - len(raw) / 5) <= 1
    stamps = {m["header"]["stamp"] for m in raw}
    assert all(m["header"]["stamp"] in stamps for m in est)
    st = p.statuses[-1]["attitude"]
    assert st["source"] == "chip" and st["chip_deg"] and st["own_deg"]


def _raw(stamp, gyro=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 9.80665)):
    return {
        "header": {"stamp": stamp},
        "angular_velocity": dict(zip("xyz", gyro)),
        "linear_acceleration": dict(zip("xyz", acc)),
    }


def test_sources_feed_only_the_chosen_one_and_refuse_bad_messages():
    cfg = dict(C.DEFAULTS, attitude="own", lever_arm=(0, 0, 0.5))
    own = AttitudeSources(cfg)
    chip_msg = {"orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
    assert own.on_message("imu", chip_msg) is None and own.chip_q == (1.0, 0.0, 0.0, 0.0)
    sample = own.on_message("imu/raw", _raw(1.0))
    assert sample is not None and sample.stamp == 1.0
    assert sample.acc == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)  # gravity taken off
    with pytest.raises(ValueError):
        own.on_message("imu/raw", _raw(1.01, gyro=(float("nan"), 0, 0)))
    with pytest.raises(ValueError):
        own.on_message("imu/raw", {"angular_velocity": 5})
    assert own.on_message("speed", {"twist": {"linear": {"x": 2.0, "y": 0.1}}}) is None
    assert own.speed == (2.0, 0.1) and own.estimator.speed_known(1.0)
    chip = AttitudeSources(dict(C.DEFAULTS, attitude="chip"))
    assert chip.on_message("imu/raw", _raw(1.0)) is None and chip.own_q is not None
    assert chip.on_message("imu", chip_msg).q == (1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="auto, chip or own"):
        AttitudeSources(dict(C.DEFAULTS, attitude="both"))


def test_a_board_mode_that_does_not_suit_the_source_is_named_once():
    own = AttitudeSources(dict(C.DEFAULTS, attitude="own"))
    assert own.mode_mismatch("AMG") is None and own.mode_mismatch(None) is None
    assert "set its imu.mode to AMG" in own.mode_mismatch("NDOF")
    assert own.mode_mismatch("NDOF") is None  # once
    chip = AttitudeSources(dict(C.DEFAULTS, attitude="chip"))
    assert chip.mode_mismatch("NDOF") is None
    assert "no stewart/imu" in chip.mode_mismatch("AMG")


def test_auto_follows_the_imu_boards_mode():
    # the default: the source the board's reported mode gives (raw rates only in AMG)
    auto = AttitudeSources(dict(C.DEFAULTS))
    assert auto.requested == "auto" and auto.source == "chip" and auto.topic == "imu"
    assert auto.on_imu_mode(None) is None
    assert "own" in auto.on_imu_mode("AMG")
    assert (auto.source, auto.topic) == ("own", "imu/raw")
    assert auto.on_imu_mode("AMG") is None  # said once
    assert auto.on_message("imu/raw", _raw(1.0)) is not None  # the raw stream drives now
    assert "chip" in auto.on_imu_mode("NDOF") and auto.source == "chip"
    assert auto.status()["requested"] == "auto"


def test_cli_and_site_choose_the_attitude(tmp_path):
    args = C.build_parser().parse_args(
        ["--broker", "h:1", "--attitude", "own", "--lever-arm", "0,0.1,0.5"]
    )
    cfg = C.config_from_args(args, environ={})[0]
    assert cfg["attitude"] == "own" and cfg["lever_arm"] == (0.0, 0.1, 0.5)
    with pytest.raises(SystemExit):
        C.build_parser().parse_args(["--lever-arm", "0,0"])
    site = json.loads(open("site/thesis-rig.json").read())
    site["controller"]["attitude"] = "own"
    site["boat"] = {"imu_lever_arm_m": [0, 0, 0.7]}
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(site))
    (tmp_path / "rig.secrets.json").write_text(
        json.dumps(
            {
                "wifi": {"password": "w"},
                "mqtt": {b["node"]: "x" for b in site["boards"]} | {"host": "h"},
            }
        )
    )
    cfg = C.config_from_args(C.build_parser().parse_args(["--site", str(path)]), environ={})[0]
    assert cfg["attitude"] == "own" and cfg["lever_arm"] == (0.0, 0.0, 0.7)
