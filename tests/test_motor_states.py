"""The motor board's state machine (SPEC §3) and the safety rules of SPEC §9.3, in lockstep."""

import math
import random

import pytest

from support import Rig
from tools.rig.site import firmware_sections


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def refused(rig, since):
    return [e for e in rig.errors(since) if "refused" in e["error"]]


def test_boots_in_start_not_homed_drives_disabled(rig):
    s = rig.status()
    assert s["state"] == "START" and s["homed"] is False and s["online"] is True
    assert rig.board.hw.gpios[19].level() == 0


@pytest.mark.parametrize("cmd", ["idle", "drive", "tune", "reset"])
def test_refused_before_homing(rig, cmd):
    t = rig.ls.now_ms
    rig.send(cmd)
    assert rig.state == "START"
    assert len(refused(rig, t)) == 1 and cmd in refused(rig, t)[0]["error"]


def test_home_idle_drive_stop_and_back(rig):
    rig.home()
    assert rig.status()["homed"] is True
    assert rig.park()
    t = rig.ls.now_ms
    rig.send("drive")
    assert rig.state == "DRIVE"
    rig.send("idle")
    assert rig.state == "IDLE"
    rig.send("drive")
    rig.send("stop")
    assert rig.state == "DRIVE" and rig.status()["halted"] == "stop"
    rig.send("drive")  # motion resumes only on a new drive
    assert rig.status()["halted"] is None
    rig.send("home")  # re-homing is allowed from DRIVE
    assert rig.state == "START"
    assert refused(rig, t) == []


def test_unknown_and_malformed_commands_are_errors(rig):
    t = rig.ls.now_ms
    rig.publish("stewart/cmd", b"{not json")
    rig.publish("stewart/cmd", {"cmd": "fly"})
    rig.publish("stewart/cmd", [1, 2])
    rig.run(20)
    errs = [e["error"] for e in rig.errors(t)]
    assert any("not JSON" in e for e in errs)
    assert rig.node.errors_suppressed + len(errs) == 3
    assert rig.state == "START"


def test_node_topic_addresses_one_board(rig):
    rig.send("home", node="motor2")
    assert rig.state == "START" and not rig.node.homing
    rig.send("home", node="motor1")
    assert rig.node.homing


@pytest.mark.parametrize("seed", range(4))
def test_homing_from_random_start_positions(seed):
    rnd = random.Random(seed)
    start = (rnd.uniform(0, 440), rnd.uniform(0, 440))
    rig = Rig(positions_mm=start, v_max_mm_s=112.0)
    try:
        rig.home(timeout_ms=60000)
        for a in rig.board.actuators:
            assert a.x == pytest.approx(0.0, abs=0.01)  # at the retracted end stop
        assert rig.park()
        for c, x in zip(rig.counts(), rig.true_pulses()):
            assert c == 100 and abs(x - 100) < 1.5
    finally:
        rig.close()


def test_drive_tracks_a_streamed_sine_with_feed_forward(rig):
    rig.home()
    rig.park()
    rig.send("drive")
    worst = 0.0
    for k in range(600):
        t = k * 0.01
        sp = 150 + 30 * math.sin(1.5 * t)  # up to 45 pulses/s = 57 mm/s
        v = 45 * math.cos(1.5 * t)
        rig.setpoints({1: sp, 2: 300 - sp}, dot={1: v, 2: -v})
        rig.run(10)
        if k > 100:
            x1, x2 = rig.true_pulses()
            worst = max(worst, abs(x1 - sp), abs(x2 - (300 - sp)))
    assert worst < 2.0  # mostly the actuator's 30 ms lag at speed
    assert rig.state == "DRIVE" and rig.status()["halted"] is None


# -- SPEC §9.3 ----------------------------------------------------------------------------------
def driving(rig):
    rig.home()
    rig.park()
    rig.send("drive")
    stream(rig, {1: 120, 2: 130}, 1500)
    return rig


def stream(rig, legs, ms):
    for _ in range(ms // 10):
        rig.setpoints(legs)
        rig.run(10)


@pytest.mark.parametrize("bad", [355, -1, 1e9, "NaN", "Infinity", "120", None, True])
def test_out_of_range_or_non_finite_set_point_is_refused_and_last_target_kept(rig, bad):
    driving(rig)
    t = rig.ls.now_ms
    body = '{"stamp": 1.0, "set_point": [%s, 130, 100, 100, 100, 100]}' % (
        "null" if bad is None else "true" if bad is True else '"120"' if bad == "120" else bad
    )
    for _ in range(50):  # keep the link alive with bad set points only
        rig.publish("stewart/setpoints", body)
        rig.run(10)
    assert rig.errors(t), "no error reported"
    assert "set_point" in rig.errors(t)[0]["error"]
    assert rig.node.channels[0].target_mp == 120_000
    assert rig.counts() == [120, 130]
    assert rig.state == "DRIVE"


def test_state_reports_the_set_point_as_commanded_while_the_target_moves_on(rig):
    # between set points the loop's target moves on with set_point_dot; P_Controller_State
    # still reports the set point the host sent (the host's round trip matches on it)
    driving(rig)
    rig.setpoints({1: 150.0, 2: 130.0}, dot={1: 20.0, 2: 0.0}, stamp=1.0)
    t = rig.ls.now_ms
    rig.run(45)
    ch = rig.node.channels[0]
    assert ch.target_mp > 150_000  # moved on: 20 pulses/s for up to 50 ms
    # from the next ms: a state published in the same ms may precede the set point
    states = [m for m in rig.on("stewart/M1/P_Controller_State", t + 1) if m["state"] == "DRIVE"]
    assert states and all(m["set_point"] == 150.0 for m in states)
    assert states[-1]["error"] == pytest.approx(150.0 - states[-1]["process_value"], abs=2e-3)


def test_link_timeout_stops_both_legs_until_a_new_drive(rig):
    driving(rig)
    rig.setpoints({1: 250, 2: 250})
    rig.run(100)  # moving out fast, then the set points stop coming
    assert rig.run(700, lambda: rig.status()["halted"] == "link_timeout")
    rig.run(300)
    assert all(ch.command == 0 for ch in rig.node.channels)
    assert all(abs(a.v) < 0.1 for a in rig.board.actuators)
    assert any("no valid set point" in e["error"] for e in rig.errors())
    held = rig.counts()
    rig.setpoints({1: 150, 2: 150})  # set points alone do not restart motion
    rig.run(500)
    assert rig.counts() == held
    rig.send("drive")
    for _ in range(200):
        rig.setpoints({1: 150, 2: 150})
        rig.run(10)
    assert rig.counts() == [150, 150]


def test_lost_broker_stops_the_legs(rig):
    driving(rig)
    rig.setpoints({1: 250, 2: 250})
    rig.run(50)
    rig.ls.bus.clients()[rig.name].drop()  # the broker loses the board's connection
    rig.run(100)
    assert rig.node.halted in ("link_lost", "link_timeout")
    rig.run(300)
    assert all(ch.command == 0 for ch in rig.node.channels)


def test_stall_is_a_fault_error_disables_drives_and_only_reset_leaves(rig):
    driving(rig)
    rig.board.actuators[1].jammed = True
    stream(rig, {1: 200, 2: 200}, 1000)
    assert rig.state == "ERROR"
    assert rig.status()["fault"] == "stall"
    assert rig.board.hw.gpios[19].level() == 0
    assert all(rig.board.hw.gpios[p].pwm.duty_u16() == 0 for p in (15, 16))
    t = rig.ls.now_ms
    for cmd in ("home", "idle", "drive", "tune"):
        rig.send(cmd)
        assert rig.state == "ERROR"
    assert len(refused(rig, t)) == 4
    rig.board.actuators[1].jammed = False
    rig.send("reset")
    assert rig.state == "START" and rig.status()["homed"] is False
    rig.home()
    assert rig.state == "IDLE"


def test_reset_outside_error_is_refused(rig):
    rig.home()
    t = rig.ls.now_ms
    rig.send("reset")
    assert rig.state == "IDLE" and refused(rig, t)


def test_gains_at_run_time_and_bad_settings(rig):
    rig.publish("stewart/M1/P_Controller_Setting", {"p": 8.0})
    rig.publish("stewart/M2/V_Controller_Setting", {"p": 100.0, "antiwindup": False})
    rig.run(20)
    assert rig.node.channels[0].gains["position"]["p"] == 8.0
    assert rig.node.channels[1].gains["velocity"]["antiwindup"] is False
    t = rig.ls.now_ms
    rig.publish("stewart/M1/P_Controller_Setting", {"p": -1})
    rig.run(300)
    rig.publish("stewart/M1/V_Controller_Setting", {"set_point": 10})
    rig.run(300)
    rig.publish("stewart/M1/P_Controller_Setting", {"antiwindup": 1})
    rig.run(300)
    assert len(rig.errors(t)) == 3
    assert rig.node.channels[0].gains["position"]["p"] == 8.0
    state = rig.on("stewart/M1/P_Controller_State", t)[-1]
    assert state["p"] == 8.0 and state["header"]["frame_id"] == "M1"


def test_state_messages_at_50_hz_each(rig):
    t = rig.ls.now_ms
    rig.run(1000)
    for topic in ("stewart/M1/P_Controller_State", "stewart/M2/V_Controller_State"):
        assert len(rig.on(topic, t + 1)) == 50


def test_a_stale_downlink_in_drive_quiets_the_state_stream_until_the_next_set_point(rig):
    """In DRIVE with no set point or command for more than a state period (a WiFi gap, the
    controller holding), the board publishes one channel's P_Controller_State at a time, the
    channels in turn, at quiet_state_hz and no V_Controller_State, so that a gap does
    not fill lwIP's window (motor/node.py); the next set point brings the full rate back at
    once, and it stays while the set points flow."""
    motion = firmware_sections("motor")["motion"]
    driving(rig)
    p_topics = ("stewart/M1/P_Controller_State", "stewart/M2/P_Controller_State")
    v_topics = ("stewart/M1/V_Controller_State", "stewart/M2/V_Controller_State")
    t = rig.ls.now_ms
    rig.run(1000)  # nothing from the host: quiet from one state period on
    assert rig.status()["halted"] == "link_timeout"  # (the quiet stream outlives the halt)
    since = t + 1000 // motion["state_hz"] + 5
    assert all(rig.on(v, since) == [] for v in v_topics)
    each = 1000 // motion["quiet_state_hz"] * len(p_topics)  # ms between one channel's states
    for topic in p_topics:
        n = len(rig.on(topic, since))
        assert (1000 - (since - t)) // each <= n <= (1000 - (since - t)) // each + 1
    quiet = sorted(
        (m["header"]["seq"], m["header"]["frame_id"]) for p in p_topics for m in rig.on(p, since)
    )
    assert all(a[1] != b[1] for a, b in zip(quiet, quiet[1:]))  # in turn
    t = rig.ls.now_ms
    rig.setpoints({1: 150, 2: 150})
    rig.run(rig.node.channels[0].tick_ms + 2)
    assert all(len(rig.on(topic, t)) == 1 for topic in p_topics + v_topics)  # at the next tick
    for _ in range(20):
        rig.setpoints({1: 150, 2: 150})
        rig.run(10)
    for topic in p_topics + v_topics:
        assert len(rig.on(topic, t)) >= 200 * motion["state_hz"] // 1000


def test_outside_drive_the_state_stream_keeps_its_rate_without_set_points(rig):
    """IDLE has no set points: homing, parking and a tune are watched at state_hz."""
    rig.home()
    rig.park()
    t = rig.ls.now_ms
    rig.run(1000)
    hz = firmware_sections("motor")["motion"]["state_hz"]
    assert len(rig.on("stewart/M2/V_Controller_State", t + 1)) == hz


def test_tune_recovers_the_actuator_lag():
    for lag in (30.0, 60.0):
        rig = Rig(lag_ms=lag)
        try:
            rig.home()
            rig.park()
            rig.send("tune", duty=90)
            assert rig.state == "TUNE"
            assert rig.run(3000, lambda: rig.state == "IDLE")
            r = rig.on("stewart/M1/tune")[-1]
            assert r["Tg"] == pytest.approx(lag / 1000, rel=0.2)
            assert r["Tu"] < 0.02
            assert r["Ks"] == pytest.approx(0.112, rel=0.05)
            assert rig.park()
        finally:
            rig.close()


def test_a_stream_that_stops_mid_motion_leaves_the_legs_standing_not_pushed(rig):
    """A WiFi gap mid-motion: the set points stop while the legs move with feed-forward. The
    target moves on for the follow window (50 ms), then stands: nothing of the last set
    point's speed may still drive a leg. Pushed by a stale feed-forward against its own
    position loop, a leg stood pulses past its target at a command above stall_speed without
    a hall edge, and its board went to ERROR (stall) before its link timeout (bench/drift.py
    on the boat profile)."""
    driving(rig)
    t0 = rig.ls.now_ms
    dot = {1: 40.0, 2: -30.0}  # pulses/s: leg 1 out, leg 2 in
    for k in range(150):
        s = k * 0.01
        rig.setpoints({1: 120 + dot[1] * s, 2: 130 + dot[2] * s}, dot=dot, stamp=s)
        rig.run(10)
    # the last set point, moved on for the follow window
    stands = [120 + dot[1] * (1.49 + 0.05), 130 + dot[2] * (1.49 + 0.05)]
    # until just before the link timeout (firmware/motor/defaults.py)
    rig.run(firmware_sections("motor")["motion"]["link_timeout_ms"] - 20)
    assert rig.node.halted is None and rig.state == "DRIVE", rig.errors(t0)
    where = [a.position_pulses for a in rig.board.actuators]
    assert max(abs(a - b) for a, b in zip(where, stands)) < 1.0, (where, stands)
