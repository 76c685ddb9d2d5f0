"""The platform as built (host_emulator/build.py), the IMU boards where they are mounted
(host_emulator/mounted.py), the top IMU's own topics and the residual the controller measures
with it (tools/rig/controller/residual.py)."""

import contextlib
import io
import json
import math

import pytest

from host_emulator import sea
from host_emulator.build import SPREAD, Build
from host_emulator.lockstep import Lockstep
from host_emulator.mounted import Mounted, TopPlate
from host_emulator.platform import Platform
from support import closing, recorder
from tools.geometry import kinematics as K
from tools.rig.controller import PlatformController

DEG = math.pi / 180


# -- the build ------------------------------------------------------------------------------
def test_drawn_build_is_seeded_and_within_its_spread():
    a, b, c = Build.draw(1), Build.draw(1), Build.draw(2)
    assert a.as_dict() == b.as_dict() and a.as_dict() != c.as_dict()
    j = SPREAD["joint_mm"] / 1000
    assert all(abs(v) <= j for e in a.base_joint_m + a.top_joint_m for v in e)
    assert all(abs(v) <= SPREAD["leg_mm"] / 1000 for v in a.leg_m)
    assert max(abs(v) for v in a.leg_m) > 0.2e-3  # drawn, not zero
    for m in (a.base_imu, a.top_imu):
        assert (
            abs(m[0]) <= SPREAD["imu_tilt_deg"] * DEG and abs(m[1]) <= SPREAD["imu_tilt_deg"] * DEG
        )
        assert abs(m[2]) <= SPREAD["imu_yaw_deg"] * DEG
    assert Build.designed().is_designed and not a.is_designed


def test_the_truth_differs_from_the_controllers_model_when_built_with_errors():
    built = Build.draw(1)
    pose = (0.0, 0.0, 1.2, 2 * DEG, -1 * DEG, 0.0)
    x_mm = [(v - K.L_ZERO) * 1000 for v in K.leg_lengths(pose)]  # what the design commands
    designed, (_, _, ok) = Build.designed().forward(Build.designed().lengths(x_mm), pose)
    assert ok and max(abs(designed[k] - pose[k]) for k in range(6)) < 1e-9
    real, (_, _, ok) = built.forward(built.lengths(x_mm), pose)
    assert ok
    tilt = math.acos(K.mat_mul(K.transpose(K.rot_xyz(*pose[3:])), K.rot_xyz(*real[3:]))[8])
    assert tilt > 0.03 * DEG  # the same counts stand the platform elsewhere
    assert built.leg_lengths(real) == pytest.approx(built.lengths(x_mm), abs=1e-9)


def test_a_mounted_imu_reads_its_mounting_on_a_still_base():
    s = Mounted(sea.Still(), (1.0 * DEG, -0.5 * DEG, 3.0 * DEG)).state(0.0)
    assert (s.roll / DEG, s.pitch / DEG, s.yaw / DEG) == pytest.approx((1.0, -0.5, 3.0), abs=1e-9)
    moving = sea.SineSea()
    m = Mounted(moving, (0.0, 0.0, 90 * DEG)).state(0.7)
    w = moving.state(0.7).omega_body
    assert m.omega_body == pytest.approx((w[1], -w[0], w[2]), abs=1e-12)  # Mᵀ·ω


def test_a_top_plate_imu_moves_with_the_pose():
    pose = [(0.0, 0.0, 1.2, 1.5 * DEG, 0.0, 0.0)]
    top = TopPlate(sea.Still(), lambda t: pose[0])
    s = top.state(0.0)
    assert s.roll / DEG == pytest.approx(1.5, abs=1e-9)
    pose[0] = (0.0, 0.0, 1.2, 1.6 * DEG, 0.0, 0.0)
    assert top.state(0.1).omega_body[0] == pytest.approx(1.0 * DEG, rel=1e-3)  # 0.1° in 0.1 s


# -- the top IMU's own topics ---------------------------------------------------------------
@pytest.fixture
def lockstep():
    yield from closing(Lockstep)


def test_a_second_imu_board_publishes_on_its_own_topics(lockstep):
    ls = lockstep()
    got = []
    ls.host.subscribe("stewart/#", recorder(got, lambda: ls.now_ms))
    ls.add_imu_board(ls.imu_config(), sea.Still())
    ls.add_imu_board(
        ls.imu_config(node="imu2", imu={"topic": "imu2", "mag_topic": "imu2/mag"}), sea.Still()
    )
    ls.run(3000)
    topics = {tp for _, tp, _ in got}
    assert {"stewart/imu", "stewart/mag", "stewart/imu2", "stewart/imu2/mag"} <= topics
    assert "stewart/imu2/calibration" in topics and "stewart/imu/calibration" in topics


@pytest.mark.parametrize("topic", ["", "imu/#", "/imu2", "imu2/", "a+b"])
def test_a_bad_imu_topic_is_refused(topic):
    from imu import board as imu_board  # (the emulated machine module: conftest's runtime)

    with pytest.raises(ValueError, match="imu.topic"):
        imu_board.settings({"node": "imu2", "kind": "imu", "imu": {"topic": topic}})


# -- the residual, measured -----------------------------------------------------------------
def _run(build, top_imu, seconds=3.0, motion=None):
    held = []

    def make(pub, now):
        cfg = {"top_imu": "imu2"} if top_imu else {}
        sent = []

        def publish(topic, payload, retain=False):
            sent.append((topic, payload))
            pub(topic, payload, retain)

        held.append(PlatformController(publish, now, cfg, log=lambda s: None))
        held[0].sent = sent
        return held[0]

    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(motion or sea.Still(), make, seed=2, build=build, top_imu=top_imu)
        try:
            p.start()
            p.measure(seconds, settle_s=3)
        finally:
            p.close()
    return p, held[0]


def test_the_build_errors_tilt_the_platform_the_design_holds_level():
    designed, _ = _run("designed", False)
    built, _ = _run("drawn", False)
    mean = lambda p: sum(r["plat_tilt"] for r in p.truth.rows) / len(p.truth.rows)  # noqa: E731
    assert mean(designed) < 0.1
    assert mean(built) > 0.3  # mostly the base IMU's mounting (±1°)


def test_the_top_imu_measures_the_true_tilt_of_the_top_plate():
    # a top IMU mounted square: what it measures is the truth (within its noise)
    b = Build.draw(2)
    b = Build(b.base_joint_m, b.top_joint_m, b.leg_m, b.base_imu, (0.0, 0.0, 0.0), seed=2)
    p, ctl = _run(b, True)
    d = ctl.status()["residual"]
    assert d["measured"] and d["node"] == "imu2"
    true_tilt = p.truth.rows[-1]["plat_tilt"]  # the boat is still: so is the platform
    assert true_tilt > 0.3
    assert d["tilt_deg"] == pytest.approx(true_tilt, abs=0.05)
    msgs = [m for t, m in ctl.sent if t == "stewart/controller/residual"]
    assert msgs and json.loads(msgs[-1])["measured"]


def test_without_a_top_imu_the_residual_is_not_measured():
    _, ctl = _run("designed", False, seconds=0.5)
    d = ctl.status()["residual"]
    assert d == {"measured": False, "why": "no top IMU (config top_imu)"}


def test_recordings_carry_the_residual_measured():
    from tools.rig.recording import channels as C
    from tools.rig.recording.derived import Derived

    body = {"measured": True, "node": "imu2", "tilt_deg": 0.1, "stamp": 1.0}
    out = Derived(foxglove=False).on_message("controller/residual", body, 5)
    assert [(spec.topic, json.loads(data)) for spec, data, _ in out] == [
        ("/residual/measured", body)
    ]
    assert C.is_controller_output("controller/residual")
    assert C.mqtt_schema("imu2")[0] == "sensor_msgs/Imu"
    assert C.mqtt_schema("imu2/mag")[0] == "sensor_msgs/MagneticField"


def test_the_legs_are_shared_between_board_processes(tmp_path):
    from host_emulator import shared_legs

    path = str(tmp_path / "legs.bin")
    shared_legs.create(path)
    writer, reader = shared_legs.SharedLegs(path), shared_legs.SharedLegs(path)  # two maps
    writer.write((3, 4), (12.5, 40.0))
    assert reader.read() == [0.0, 0.0, 12.5, 40.0, 0.0, 0.0]
    b = Build.draw(3)
    x = [(v - K.L_ZERO) * 1000 for v in b.leg_lengths(K.HOME)]  # the legs at home, as built
    writer.write(range(1, 7), [v - e * 1000 for v, e in zip(x, b.leg_m)])
    pose = shared_legs.LegsPose(b, reader)(0.0)
    assert max(abs(pose[k] - K.HOME[k]) for k in range(6)) < 1e-6
    writer.close()
    reader.close()


def test_a_mounted_imu_feels_the_lever_arms_acceleration():
    # the base IMU's motion source (host_emulator/mounted.py) keeps the boat's angular
    # acceleration: a sensor 0.5 m up feels α×r + ω×(ω×r), as on the bare sea (square mount)
    boat = sea.SineSea()
    mounted = Mounted(boat, (0.0, 0.0, 0.0))
    r = (0.0, 0.0, 0.5)
    for t in (0.1, 0.37, 0.8, 1.3):
        want = boat.state(t).specific_force_at(r)
        got = mounted.state(t).specific_force_at(r)
        assert got == pytest.approx(want, abs=1e-9)
        assert abs(boat.state(t).alpha_body[0]) + abs(boat.state(t).alpha_body[1]) > 0.01
