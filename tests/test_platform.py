"""The whole platform in lockstep (host_emulator/platform.py): three motor boards, the IMU
board and the controller, closed loop against ground truth, on the realistic actuator spread
(host_emulator.actuator.spread) unless said otherwise. Loose floors only: they guard
against regressions; the figures themselves are bench/compensation.py's."""

import contextlib
import io

import pytest

from host_emulator import bus as message_bus
from host_emulator import sea
from host_emulator.platform import LinkModel, Platform, tilt_deg
from tools.rig.controller import PlatformController


def _platform(motion, config=None, **kw):
    # the controller and the legs under test: the IMU's fused orientation the truth (the
    # chip's own fusion: test_bno055_fusion.py, bench/attitude.py)
    kw.setdefault("imu", "ideal")
    kw.setdefault("build", "designed")  # these judge the control, not the build
    with contextlib.redirect_stdout(io.StringIO()):  # the boards' consoles
        return Platform(motion, lambda pub, now: PlatformController(pub, now, config or {}), **kw)


@pytest.fixture
def platforms():
    made = []
    yield made
    for p in made:
        p.close()


def test_closed_loop_compensates_the_sine_sea(platforms):
    p = _platform(sea.SineSea(), v_max_mm_s=72.1, hop_ms=10, seed=3)
    platforms.append(p)
    with contextlib.redirect_stdout(io.StringIO()):
        p.start()
        p.measure(5)
    r = p.report()
    assert r["controller_state"] == "DRIVE" and r["motor_states"] == ["DRIVE"] * 3
    assert r["fk_failures"] == 0
    assert r["boat_tilt_rms_deg"] == pytest.approx(2.0, abs=0.1)  # the sea: ±2°
    assert r["ratio"] > 0.9  # this run: 0.960
    assert r["peak_leg_speed_mm_s"] <= max(a["v_max_mm_s"] for a in p.actuator_params) + 0.5
    for out, inward, l_out, l_in, err in p.learned():  # what the boards learned
        assert abs(err) <= 1.0  # count - truth (the count is whole pulses)
        assert l_out == pytest.approx(out, rel=0.05) and l_in == pytest.approx(inward, rel=0.05)
    # two 10 ms hops, then the next 10 ms control tick of the board
    assert 20 <= r["latency_p50_ms"] <= 32 and r["latency_samples"] > 1000


def test_without_feed_forward_and_prediction_it_does_worse(platforms):
    ratios = []
    for cfg in ({}, {"predict": False, "feed_forward": False}):
        # ideal actuators: this compares the controller's options, not the legs
        p = _platform(sea.SineSea(), cfg, v_max_mm_s=72.1, hop_ms=10, seed=3, actuators="ideal")
        platforms.append(p)
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            p.measure(4)
        ratios.append(p.report()["ratio"])
    assert ratios[0] > ratios[1] + 0.2


def test_platform_level_when_the_boat_is_still(platforms):
    # the realistic spread: each leg's lag, duty and end stop placement measured (0.028° rms)
    p = _platform(sea.Still(3.0, -2.0, 20.0), v_max_mm_s=72.1, seed=5)
    platforms.append(p)
    with contextlib.redirect_stdout(io.StringIO()):
        p.start()
        p.measure(3, settle_s=3)
    r = p.report()
    assert r["boat_tilt_rms_deg"] == pytest.approx(3.6, abs=0.05)
    assert r["platform_tilt_rms_deg"] < 0.1  # a pulse on one leg is ~0.135°


def test_tilt_deg():
    assert tilt_deg((1, 0, 0, 0, 1, 0, 0, 0, 1)) == 0.0
    assert tilt_deg(((1, 0, 0), (0, 0, -1), (0, 1, 0))) == pytest.approx(90.0)


def test_link_model_holds_in_order_and_resends_lost_ones(vclock):
    bus = message_bus.Bus("t")
    got = []
    host = bus.host_client("host")
    host.subscribe("x/#", lambda t, p: got.append((vclock.now_us(), p)))
    board = bus.connect("board")
    link = LinkModel(bus, hop_ms=10, loss=0.5, rto_ms=200, seed=2)
    for k in range(20):
        link.pump(vclock.now_us())
        board.publish("x/y", str(k).encode())
        vclock.advance_to(vclock.now_us() + 1000)
    for _ in range(2000):
        vclock.advance_to(vclock.now_us() + 1000)
        link.pump(vclock.now_us())
    assert [int(p) for _, p in got] == list(range(20))  # TCP: in order, none missing
    assert link.lost > 0
    first_lost_delay = min(t for t, _ in got)
    assert first_lost_delay >= 10_000  # at least one hop
    assert max(t for t, _ in got) >= 200_000  # a resend took an RTO


def test_the_auto_lead_reaches_from_the_chips_sample_to_the_pwm_update(platforms):
    # the prediction's lead is the time from the sample to the PWM update it causes: the age
    # of the BNO055's outputs when the board reads them, then the read, two hops and the
    # board's tick. The round trip to the boards sees only the hops and the tick (the lead
    # was 5 ms short: 0.02-0.03 of compensation ratio, law.py)
    p = _platform(sea.SineSea(), v_max_mm_s=72.1, hop_ms=10, seed=3)
    platforms.append(p)
    board, clock, ages = p.imu_board, p.ls.clock, []
    read = board.node.sample

    def timed_read(now):
        t = clock.now_us()
        read(now)
        ages.append((t - board.chip.sample_us) / 1000)

    board.node.sample = timed_read
    with contextlib.redirect_stdout(io.StringIO()):
        p.start()
        p.measure(3)
    r = p.report()
    ages.sort()
    sample_to_pwm_ms = ages[len(ages) // 2] + r["latency_p50_ms"]
    assert p.controller.law.lead * 1000 == pytest.approx(sample_to_pwm_ms, abs=2.0)
