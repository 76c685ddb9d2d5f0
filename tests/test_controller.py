"""tools/rig/controller/: the control law (unit) and the sequencing against the emulated boards
(lockstep: three motor boards and the IMU board on the virtual clock)."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host_emulator import sea as S
from host_emulator.lockstep import Lockstep
from support import closing
from tools.rig import controller as C
from tools.geometry import kinematics as K
from tools.geometry import limiter as L

D = math.pi / 180
V_MAX_P = L.V_MAX / K.PULSE_M  # pulses/s


def law(**cfg):
    """The law with no ramp-in and, unless asked, a fixed reference (no heading follower)."""
    cfg.setdefault("ramp_s", 0.0)
    cfg.setdefault("heading_tau_s", None)
    return C.ControlLaw(cfg)


def run_sea(lw, sea, seconds, dt=0.01, t0=0.0):
    out = []
    for k in range(int(round(seconds / dt))):
        t = t0 + k * dt
        s = sea.state(t)
        out.append((t, s, lw.step(s.q, s.omega_body, stamp=t)))
    return out


def feed_forward_error(out, dt):
    """(worst |central difference of set_point - set_point_dot|, peak |set_point_dot|) over a
    run_sea() output sampled every dt."""
    worst = 0.0
    for k in range(1, len(out) - 1):
        for i in range(6):
            fd = (out[k + 1][2].set_point[i] - out[k - 1][2].set_point[i]) / (2 * dt)
            worst = max(worst, abs(fd - out[k][2].set_point_dot[i]))
    peak = max(abs(v) for _, _, c in out for v in c.set_point_dot)
    return worst, peak


def settle(lw, s):
    """Start the limiter on the pose the boat asks for at state s (no catch-up from home)."""
    lw.start()
    lw.limiter.prev = lw.target(s.q, s.omega_body)[0]


# -- the control law -------------------------------------------------------------------------
def test_reference_first_and_level():
    tilted = K.quat_from_rpy(2 * D, -1 * D, 30 * D)
    # "first" (SPEC §7): the first attitude is level: home
    lw = law(reference="first", predict=False)
    c = lw.step(tilted, (0, 0, 0), stamp=0.0)
    assert c.set_point == pytest.approx(K.pulses(K.leg_lengths(K.HOME)), abs=1e-9)
    # "level": only its heading is the reference; roll and pitch are compensated
    lw = law(reference="level", predict=False, v_max=10.0)  # no rate limit on a first step
    c = lw.step(tilted, (0, 0, 0), stamp=0.0)
    assert c.rpy == pytest.approx((2 * D, -1 * D, 0.0), abs=1e-12)
    assert c.pose[3:] == pytest.approx((-2 * D, 1 * D, 0.0), abs=1e-9)
    # later attitudes are relative to the reference; re-referencing takes the next one
    lw = law(reference="first", predict=False)
    lw.step(tilted, (0, 0, 0), stamp=0.0)
    turned = K.quat_mul(tilted, K.quat_from_rpy(1 * D, 0, 0))
    assert lw.step(turned, (0, 0, 0), stamp=0.01).rpy == pytest.approx((1 * D, 0, 0), abs=1e-9)
    lw.rereference()
    assert lw.step(turned, (0, 0, 0), stamp=0.02).rpy == pytest.approx((0, 0, 0), abs=1e-12)


def test_platform_is_level_in_the_world():
    lw = law(predict=False, v_max=10.0)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    q = K.quat_from_rpy(3 * D, -2 * D, 4 * D)
    c = lw.step(q, (0, 0, 0), stamp=0.0)
    world = K.mat_mul(K.quat_to_matrix(q), K.rot_xyz(*c.pose[3:]))
    assert world == pytest.approx((1, 0, 0, 0, 1, 0, 0, 0, 1), abs=1e-9)
    # about the platform origin (default): the platform origin stays at home in the base
    assert c.pose[:3] == pytest.approx((0, 0, K.HOME_Z), abs=1e-12)
    c = law(predict=False, centre="base", v_max=10.0)
    c.q_ref = (1.0, 0.0, 0.0, 0.0)
    pose = c.step(q, (0, 0, 0), stamp=0.0).pose
    rb = K.quat_to_matrix(q)
    assert K.mat_vec(rb, pose[:3]) == pytest.approx((0, 0, K.HOME_Z), abs=1e-9)


@pytest.mark.parametrize(
    "rpy,want",
    [
        ((8, 0, 0), (5, 0, 0)),
        ((0, -7, 0), (0, -5, 0)),
        ((0, 0, 25), (0, 0, 10)),
        ((-9, 6, -12), (-5, 5, -10)),
    ],
)
def test_clamp(rpy, want):
    lw = law(predict=False, v_max=10.0)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    c = lw.step(K.quat_from_rpy(*(x * D for x in rpy)), (0.1, -0.1, 0.1), stamp=0.0)
    assert c.rpy == pytest.approx(tuple(x * D for x in want), abs=1e-9)
    # a clamped axis does not move: its feed-forward rate is 0
    _, rate, _ = lw.target(K.quat_from_rpy(*(x * D for x in rpy)), (0.1, -0.1, 0.1))
    for k in range(3):
        if want[k] != rpy[k]:
            assert rate[3 + k] == 0.0


@settings(deadline=None)  # 2000 quaternion products: slow on a loaded machine
@given(
    st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    st.tuples(*[st.floats(-3 * D, 3 * D)] * 3),
    st.floats(0.0, 0.1),
)
def test_prediction_is_exact_for_a_constant_rate(w, rpy0, lead):
    q0 = K.quat_from_rpy(*rpy0)
    q_at = lambda t: C.predict(q0, w, t)  # noqa: E731 — the motion at a constant body rate
    a = law(predict=True, lead_s=lead, predict_accel=False)
    b = law(predict=False)
    a.q_ref = b.q_ref = (1.0, 0.0, 0.0, 0.0)
    t = 0.03
    ca = a.step(q_at(t), w, stamp=t)
    cb = b.step(q_at(t + lead), w, stamp=t)
    assert ca.rpy == pytest.approx(cb.rpy, abs=1e-9)
    # the attitude itself: integrating the body rate numerically
    q = q0
    n = 2000
    for _ in range(n):
        dq = (1.0, 0.5 * w[0] * lead / n, 0.5 * w[1] * lead / n, 0.5 * w[2] * lead / n)
        q = K.quat_normalize(K.quat_mul(q, dq))
    assert C.predict(q0, w, lead) == pytest.approx(q, abs=1e-6)


def test_prediction_with_angular_acceleration_tracks_a_sine_sea():
    sea = S.SineSea(heave_acc=0.0)
    lead = 0.05
    errs = {}
    for accel in (False, True):
        lw = law(predict=True, lead_s=lead, predict_accel=accel, alpha_tau_s=0.0)
        lw.q_ref = (1.0, 0.0, 0.0, 0.0)
        e = []
        for t, _s, c in run_sea(lw, sea, 2.0):
            truth = L.relative_attitude(lw.q_ref, sea.state(t + lead).q)
            e.append(max(abs(c.rpy[k] - truth[k]) for k in range(3)))
        errs[accel] = max(e[5:])
    assert errs[True] < 0.25 * errs[False]
    assert errs[True] < 0.02 * D


def test_a_silent_imu_is_predicted_on_and_a_late_sample_further():
    """law.bridge(ahead) predicts the last sample `ahead` s further than the lead; a sample
    that came `ahead` s late is predicted as far (step's ahead): for a constant body rate
    both are the attitude at the time the set point is for (test above)."""
    w, lead, ahead = (0.3, -0.2, 0.1), 0.03, 0.12
    q0 = K.quat_from_rpy(1 * D, -1 * D, 0.0)
    q_at = lambda t: C.predict(q0, w, t)  # noqa: E731
    a = law(predict=True, lead_s=lead, predict_accel=False)
    b = law(predict=False)
    late = law(predict=True, lead_s=lead, predict_accel=False)
    for lw in (a, b, late):
        lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    assert a.bridge(ahead, 0.01) is None  # nothing to predict on yet
    a.step(q_at(0.0), w, stamp=0.0)
    bridged = a.bridge(ahead, 0.01)
    truth = b.step(q_at(lead + ahead), w, stamp=0.0)
    assert bridged.rpy == pytest.approx(truth.rpy, abs=1e-9)
    assert late.step(q_at(0.0), w, stamp=0.0, ahead=ahead).rpy == pytest.approx(truth.rpy, abs=1e-9)


def test_platform_rate_is_minus_the_boat_rate():
    """ω_p (base frame) = -ω_b: the pose's angle rates mapped to ω are -ω_b."""
    lw = law(predict=False)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    q = K.quat_from_rpy(2 * D, -3 * D, 4 * D)
    w = (0.2, -0.1, 0.05)
    off, rate, _ = lw.target(q, w)
    pose = L.from_offset(off)
    assert K.euler_rates_to_omega(pose, rate[3:]) == pytest.approx((-0.2, 0.1, -0.05), abs=1e-12)
    assert rate[:3] == pytest.approx((0, 0, 0), abs=1e-12)  # about the platform origin


@pytest.mark.parametrize(
    "centre,predict", [("platform", False), ("platform", True), ("base", False), ("base", True)]
)
def test_feed_forward_matches_finite_differences(centre, predict):
    """set_point_dot = J·[ṫ; ω_p] against central differences of the set points along a
    smooth sea (noise-free, unclamped, unlimited)."""
    sea = S.SineSea(roll_deg=1.5, pitch_deg=1.5, omega=3.0, heave_acc=0.0)
    lw = law(predict=predict, lead_s=0.05, centre=centre, alpha_tau_s=0.0)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    settle(lw, sea.state(0.05 if predict else 0.0))  # where the first command points
    dt = 0.001
    out = run_sea(lw, sea, 1.0, dt=dt)
    # (the angular acceleration estimate starts at 0: a small jump the limiter takes in a
    # few samples of 1 ms)
    out = out[50:]
    assert all(c.s == 1.0 and c.u == 1.0 for _, _, c in out)
    worst, peak = feed_forward_error(out, dt)
    assert peak > 5.0
    # with prediction the set points move at the rate of the predicted attitude, ω + α·T
    # to first order (the jerk term ½·j·T² is left out: ~1 % here)
    assert worst < (0.02 if predict else 0.002) * peak


attitudes = st.tuples(
    st.floats(-15 * D, 15 * D), st.floats(-15 * D, 15 * D), st.floats(-30 * D, 30 * D)
)
rates = st.tuples(*[st.floats(-2.0, 2.0)] * 3)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(attitudes, rates), min_size=2, max_size=8),
    st.sampled_from(["platform", "base"]),
    st.booleans(),
    st.booleans(),
)
def test_set_points_stay_in_range_and_speed(seq, centre, predict, heave):
    lw = law(centre=centre, predict=predict, heave=heave, reference="first")
    lw.start(K.lengths_from_pulses([100.0] * 6))
    follower = [100.0] * 6  # legs following the set points at full speed
    slack = L.STEP_SLACK_M / K.PULSE_M
    for k, (rpy, w) in enumerate(seq):
        c = lw.step(K.quat_from_rpy(*rpy), w, (0.0, 0.0, 3.0), stamp=0.01 * k)
        lo = K.SOFT_MIN + L.MARGIN_PULSES - 1e-9
        hi = K.SOFT_MAX - L.MARGIN_PULSES + 1e-9
        assert all(lo <= x <= hi for x in c.set_point)
        assert all(abs(v) <= V_MAX_P * (1 + 1e-9) for v in c.set_point_dot)
        step = V_MAX_P * 0.01
        for i, x in enumerate(c.set_point):  # never more than the slack ahead of them
            assert abs(x - follower[i]) <= step + slack + 1e-6
            follower[i] += max(-step, min(step, x - follower[i]))
        assert min(c.headroom) >= -1e-6


def test_ramp_from_park():
    lw = C.ControlLaw({"ramp_s": 1.0, "predict": False})
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    lw.start(K.lengths_from_pulses([100.0] * 6))
    out = run_sea(lw, S.Still(), 1.5)
    assert out[0][2].set_point == pytest.approx([100.0] * 6, abs=1e-6)
    home = K.pulses(K.leg_lengths(K.HOME))
    assert out[-1][2].set_point == pytest.approx(home, abs=1e-6)
    assert all(c.u == 1.0 for _, _, c in out)  # smooth: never rate-limited


def test_heave_off_by_default():
    sea = S.SineSea(heave_acc=0.4, heave_omega=2.0)
    a, b = law(predict=False), law(predict=False)
    a.q_ref = b.q_ref = (1.0, 0.0, 0.0, 0.0)
    for k in range(100):
        s = sea.state(0.01 * k)
        acc = S.mat_vec(S.transpose(s.matrix()), s.acc_world)
        ca = a.step(s.q, s.omega_body, acc, 0.01 * k)
        cb = b.step(s.q, s.omega_body, (0.0, 0.0, 0.0), 0.01 * k)
        assert ca.set_point == cb.set_point and ca.heave == 0.0


def test_heave_follows_when_the_budget_allows():
    """A still boat heaving ±1.2 cm at 5 rad/s (6 cm/s: the legs can): the commanded heave
    follows the true one."""
    sea = S.SineSea(
        roll_deg=0,
        pitch_deg=0,
        yaw_amp_deg=0,
        heave_acc=0.3,
        heave_omega=5.0,
        heave_phase=math.pi / 2,
    )  # at rest at t = 0
    lw = law(predict=False, heave=True)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    err, amp = [], []
    for k in range(3000):  # the start-up transient decays
        t = 0.01 * k
        s = sea.state(t)
        c = lw.step(s.q, s.omega_body, s.acc_world, t)
        if t > 20:
            err.append(c.heave - s.heave)
            amp.append(s.heave)
    rms = lambda x: math.sqrt(sum(v * v for v in x) / len(x))  # noqa: E731
    assert rms(err) < 0.15 * rms(amp)


def test_heave_uses_only_the_budget_tilt_leaves():
    """Tilt at 12°/s about the base origin takes most of the speed: heave gets the rest,
    never pushing a leg past the budget (or past what tilt alone needs)."""
    sea = S.SineSea(heave_acc=0.4, yaw_amp_deg=0)
    cfg = dict(predict=False, centre="platform", heave=True, heave_budget=0.9)
    lw, tilt_only = law(**cfg), law(**dict(cfg, heave=False))
    lw.q_ref = tilt_only.q_ref = (1.0, 0.0, 0.0, 0.0)
    settle(lw, sea.state(0.0))
    settle(tilt_only, sea.state(0.0))
    budget = 0.9 * V_MAX_P
    used = 0.0
    for k in range(600):
        t = 0.01 * k
        s = sea.state(t)
        acc = S.mat_vec(S.transpose(s.matrix()), s.acc_world)
        c = lw.step(s.q, s.omega_body, acc, t)
        ct = tilt_only.step(s.q, s.omega_body, (0.0, 0.0, 0.0), t)
        for v, vt in zip(c.set_point_dot, ct.set_point_dot):
            assert abs(v) <= max(budget, abs(vt)) + 0.3  # tilt's need at the old heave
        used = max(used, abs(c.heave))
    assert used > 0.001  # it does compensate some heave


def test_boards_from():
    want = [("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6))]
    assert C.boards_from(["motor1:1,2", "motor2:3,4", "motor3:5,6"]) == want
    assert C.boards_from({"motor1": [1, 2], "motor2": [3, 4], "motor3": [5, 6]}) == want
    assert C.boards_from([{"node": n, "legs": list(ls)} for n, ls in want]) == want
    with pytest.raises(ValueError):
        C.boards_from(["motor1:1,2", "motor2:3,4"])


def test_cli_arguments():
    args = C.build_parser().parse_args(
        [
            "--broker",
            "h:1884",
            "--no-predict",
            "--heave",
            "--lead-ms",
            "70",
            "--centre",
            "base",
            "--seconds",
            "5",
            "--boards",
            "a:1,2,3",
            "b:4,5,6",
        ]
    )
    cfg, broker, user, pw = C.config_from_args(args)
    assert broker == ("h", 1884) and user is None
    assert cfg["predict"] is False and cfg["heave"] is True and cfg["lead_s"] == 0.07
    assert cfg["centre"] == "base" and cfg["duration_s"] == 5.0
    assert cfg["boards"] == [("a", (1, 2, 3)), ("b", (4, 5, 6))]
    assert C.build_parser().parse_args(["--lead-ms", "auto"]).lead_ms == "auto"
    assert cfg["ride_through_s"] == C.DEFAULTS["ride_through_s"]
    off = C.build_parser().parse_args(["--broker", "h:1", "--ride-through", "0"])
    assert C.config_from_args(off, {})[0]["ride_through_s"] == 0.0


# -- sequencing in lockstep ------------------------------------------------------------------
class Platform:
    """Three motor boards, the IMU board and the controller on the virtual clock."""

    def __init__(self, config=None, motion=None, positions_mm=(3.0, 5.0), imu=None, **actuator):
        self.ls = Lockstep()
        self.messages = []
        self.motors = [
            self.ls.add_motor_board(
                self.ls.board_config(node=n, legs=legs), positions_mm=positions_mm, **actuator
            )
            for n, legs in C.DEFAULT_BOARDS
        ]
        imu_cfg = self.ls.imu_config(imu=imu) if imu else None  # imu: board.json's "imu"
        self.imu = self.ls.add_imu_board(imu_cfg, motion=motion or S.SineSea())
        self.statuses = []
        self.backlog = None
        cfg = dict(config or {})
        self.ctl = C.PlatformController(
            self._publish,
            lambda: self.ls.now_ms / 1000.0,
            cfg,
            on_status=self.statuses.append,
            log=lambda s: None,
        )
        self.ls.host.subscribe("stewart/#", self._on)

    def _publish(self, topic, payload, retain=False):
        self.ls.host.publish(topic, payload, retain)

    def _on(self, topic, payload):
        self.messages.append((self.ls.now_ms, topic, payload))
        if self.backlog is not None:  # the controller is held: what arrives waits
            self.backlog.append((topic, payload))
            return
        self.ctl.on_message(topic, payload)

    def run(self, ms, until=None):
        end = self.ls.now_ms + ms
        while self.ls.now_ms < end:
            self.ls.run(1)
            self.ctl.poll()
            if until is not None and until():
                return True
        return False

    def until_state(self, state, ms=15000):
        return self.run(ms, lambda: self.ctl.state == state or self.ctl.done)

    def on(self, topic, since=0):
        return [json.loads(p) for t, tp, p in self.messages if tp == topic and t >= since]

    def close(self):
        self.ls.close()


@pytest.fixture
def platform():
    yield from closing(Platform)


def test_normal_start_streams_set_points_at_the_imu_rate(platform):
    p = platform({"duration_s": 3.0})
    seen = []
    p.run(15000, lambda: seen.append(p.ctl.state) or p.ctl.done)
    order = [s for k, s in enumerate(seen) if k == 0 or seen[k - 1] != s]
    assert order == ["WAIT_BOARDS", "GAINS", "HOMING", "PARKING", "DRIVE", "STOPPED"], p.ctl.reason
    assert p.ctl.exit_code == 0
    drive_ms = int(p.ctl.since * 1000) - 3000
    sps = p.on("stewart/setpoints", drive_ms + 1000)
    imus = p.on("stewart/imu", drive_ms + 1000)
    assert len(imus) >= 150 and abs(len(sps) - len(imus)) <= 2  # one per IMU sample
    assert all(len(m["set_point"]) == 6 and len(m["set_point_dot"]) == 6 for m in sps)
    assert [m["stamp"] for m in sps[:3]] == [m["header"]["stamp"] for m in imus[:3]]
    # the boards followed in DRIVE, with no refusals, and were stopped at the end
    assert not [m for m in p.messages if m[1].endswith("/error")]
    p.run(50)
    for b in p.motors:
        assert b.state == "DRIVE" and b.node.halted == "stop"
    # the legs tracked the stream (moving, within a few pulses of the set points)
    last = sps[-1]["set_point"]
    true = [a.position_pulses for b in p.motors for a in b.actuators]
    assert max(abs(a - b) for a, b in zip(last, true)) < 3.0
    assert max(m["set_point"][0] for m in sps) - min(m["set_point"][0] for m in sps) > 3.0
    st = json.loads(p.ls.bus.retained()["stewart/controller/status"])
    assert st["state"] == "STOPPED" and st["s"] == 1.0 and 1 <= st["headroom_leg"] <= 6
    assert any(s["state"] == "DRIVE" and s.get("setpoints_hz", 0) > 90 for s in p.statuses)


def test_gains_are_sent_and_confirmed(platform):
    p = platform({"gains": {"position": {"p": 20.0}, "velocity": {"i": 50.0}}})
    assert p.until_state("HOMING")
    for leg in range(1, 7):
        assert p.on("stewart/M%d/P_Controller_Setting" % leg) == [{"p": 20.0}]
    assert all(
        ch.gains["position"]["p"] == 20.0 and ch.gains["velocity"]["i"] == 50.0
        for b in p.motors
        for ch in b.node.channels
    )


def test_a_board_in_error_aborts_and_stops_all(platform):
    p = platform()
    assert p.until_state("DRIVE")
    p.run(1500)
    p.motors[1].actuators[0].jammed = True  # motor2's leg 3 stalls: the board goes to ERROR
    assert p.run(3000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and p.ctl.exit_code == 1
    assert "motor2" in p.ctl.reason and "ERROR" in p.ctl.reason and "stall" in p.ctl.reason
    p.run(50)
    assert p.motors[1].state == "ERROR"
    for b in (p.motors[0], p.motors[2]):
        assert b.node.halted == "stop"
    st = json.loads(p.ls.bus.retained()["stewart/controller/status"])
    assert st["state"] == "ABORTED" and "motor2" in st["reason"]


def test_a_board_that_vanishes_aborts(platform):
    p = platform()
    assert p.until_state("DRIVE")
    p.run(500)
    p.ls.bus.clients()["motor3"].drop()  # the broker loses it: its last will goes out
    assert p.ctl.state == "ABORTED" and "motor3" in p.ctl.reason and "offline" in p.ctl.reason
    p.run(50)
    for b in p.motors[:2]:
        assert b.node.halted == "stop"


def test_the_imu_going_silent_holds_then_aborts(platform):
    p = platform({"imu_abort_s": 0.8})
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    p.ls.boards.remove(p.imu)  # the IMU board stops (connected, silent)
    p.run(600)
    assert p.ctl.state == "DRIVE" and p.ctl.holding and "imu" in p.ctl.gap.causes
    assert all(b.node.halted == "stop" for b in p.motors)
    assert p.run(1000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and "no IMU data" in p.ctl.reason


def test_an_imu_hang_leaves_every_leg_still_at_once(platform):
    """The IMU silent past imu_hold_s: every board is stopped, every leg still within 160 ms
    of the hold (the drives' slew and the ESCON's lag; the old hold sent each leg's last
    reported position as its set point: the legs, moving at speed, ran past it and came
    back, still 193 ms after the hold here, 1.1-1.6 s on the emulated WiFi, bench/faults.py)."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)
    legs = [a for b in p.motors for a in b.actuators]
    p.ls.boards.remove(p.imu)
    assert p.run(1000, lambda: p.ctl.holding)
    t0 = p.ls.now_ms
    moving = []  # the last ms any leg moved at 1 mm/s or more
    p.run(1000, lambda: any(abs(a.v) >= 1.0 for a in legs) and moving.append(p.ls.now_ms))
    assert p.ctl.state == "DRIVE" and p.ctl.holding
    assert moving and max(moving) - t0 <= 160
    assert all(abs(a.v) < 1.0 for a in legs)


def test_homing_timeout(platform):
    p = platform({"home_s": 1.0}, positions_mm=(150.0, 200.0))  # ~6 s to retract
    assert p.run(10000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and "homing timeout" in p.ctl.reason
    assert "motor1" in p.ctl.reason
    p.run(50)
    assert all(b.state == "START" and not b.node.homing for b in p.motors)  # stopped


def test_board_in_error_before_start_is_refused(platform):
    p = platform()
    p.run(200)
    p.motors[0].node._fail("stall", "test")
    assert p.run(3000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and "motor1" in p.ctl.reason and "reset" in p.ctl.reason


# -- real boats turn: the yaw reference follows the heading (issue 9 item 6) -----------------
def test_feed_forward_matches_finite_differences_while_the_reference_turns():
    sea = S.SineSea(
        roll_deg=1.5,
        pitch_deg=1.5,
        omega=3.0,
        heave_acc=0.0,
        yaw_amp_deg=0.0,
        turn=S.Turn(0.0, 90.0, 6.0, ramp_s=0.5),
    )
    lw = law(predict=False, heading_tau_s=2.0, alpha_tau_s=0.0)
    lw.q_ref = (1.0, 0.0, 0.0, 0.0)
    settle(lw, sea.state(0.0))  # the heading is re-taken at the first sample: 0 at t = 0
    dt = 0.001
    out = run_sea(lw, sea, 3.0, dt=dt)[50:]
    assert all(c.s == 1.0 and c.u == 1.0 for _, _, c in out)
    worst, peak = feed_forward_error(out, dt)
    assert lw.heading_rate > 3 * D  # the reference turned with the boat
    assert worst < 0.002 * peak


def _turning_sea(turn=True, degrees=200.0, **kw):
    """The thesis sea on a boat heading 170° that turns `degrees` at 6 °/s from t = 5 s
    (through ±180°; 200°: also through ±180° from where it started)."""
    return S.SineSea(yaw_deg=170.0, turn=S.Turn(5.0, degrees, 6.0) if turn else None, **kw)


def test_a_turn_is_followed_and_the_yaw_oscillation_compensated():
    sea = _turning_sea(yaw_amp_deg=2.0, yaw_omega=3.0)  # a wave yaw of ±2° at 3 rad/s too
    lw = law(predict=False, heading_tau_s=C.DEFAULTS["heading_tau_s"], v_max=10.0)
    lw.start()
    limit = C.DEFAULTS["limits_deg"][2] * D
    out = run_sea(lw, sea, 60.0)
    yaw = [c.rpy[2] for _, _, c in out]
    assert max(abs(y) for y in yaw) < 0.8 * limit  # never at the yaw limit
    assert max(abs(b - a) for a, b in zip(yaw, yaw[1:])) < 0.2 * D  # no jump (±180° too)
    # after the turn: the heading is the boat's, and the wave yaw is compensated
    after = [(s, c) for t, s, c in out if t > 50.0]
    wave = [2.0 * D * math.sin(3.0 * s.t) for s, _ in after]
    err = [c.rpy[2] - w for (_, c), w in zip(after, wave)]
    rms = lambda x: math.sqrt(sum(v * v for v in x) / len(x))  # noqa: E731
    assert rms(err) < 0.3 * rms(wave)  # docs/CONTROLLER.md: 24 % at 3 rad/s with τ = 2 s
    # roll and pitch are compensated as on a boat that keeps its course
    straight = law(predict=False, heading_tau_s=C.DEFAULTS["heading_tau_s"], v_max=10.0)
    straight.start()
    ref = run_sea(straight, _turning_sea(False, yaw_amp_deg=2.0, yaw_omega=3.0), 60.0)
    assert max(abs(a[2].rpy[k] - b[2].rpy[k]) for a, b in zip(out, ref) for k in (0, 1)) < 1e-6


def test_the_platform_follows_a_turn_with_the_compensation_unchanged():
    """The whole platform in lockstep: the boat turns 180° at 6 °/s while the sea runs; the
    roll/pitch compensation ratio is what it is on a straight course, and the yaw command is
    never at its limit (with a fixed reference: at the limit from 10 s into the turn, a 20°
    jump where the heading crosses ±180°, ratio 0.926 against 0.973)."""
    import contextlib
    import io

    from host_emulator.platform import Platform

    figures = []
    for turn, seconds in ((False, 15), (True, 34)):  # the turn: 33 s
        cmds = []
        with contextlib.redirect_stdout(io.StringIO()):
            made = []
            p = Platform(
                _turning_sea(turn, 180.0, yaw_amp_deg=0.0),
                lambda pub, now: made.append(C.PlatformController(pub, now, {})) or made[0],
                v_max_mm_s=72.1,
                hop_ms=10,
                seed=3,
                actuators="ideal",
                imu="ideal",
                build="designed",
            )  # the heading, not the actuators' spread, the chip's own fusion nor the build
            try:
                p.ls.hooks.append(lambda now_us: cmds.append(made[0].last_cmd))
                p.start()
                p.measure(seconds)
                figures.append((p.report(), [c.rpy[2] for c in cmds if c is not None]))
            finally:
                p.close()
    (straight, _), (turning, yaw) = figures
    assert turning["controller_state"] == "DRIVE"
    assert turning["ratio"] > straight["ratio"] - 0.01 and turning["ratio"] > 0.9
    limit = C.DEFAULTS["limits_deg"][2] * D
    assert max(abs(y) for y in yaw) < 0.8 * limit
    assert max(abs(b - a) for a, b in zip(yaw, yaw[1:])) < 1 * D  # no jump at ±180°
