"""tools/rig/controller/: its watch on the boards in DRIVE (SPEC §9.3: heartbeats, holds)
and the legs' speed budget from what the boards learned, against the emulated boards in
lockstep (test_controller.Platform)."""

import json

import pytest

from support import closing
from test_controller import Platform
from tools.rig import controller as C
from tools.geometry import kinematics as K
from tools.geometry import limiter as L


@pytest.fixture
def platform():
    yield from closing(Platform)


# -- the watch on the boards (SPEC §9.3: heartbeats in DRIVE) ----------------------------------
def _leg_states_from(p, legs):
    return [
        t
        for t, tp, _ in p.messages
        if tp in ["stewart/M%d/P_Controller_State" % leg for leg in legs]
    ]


@pytest.mark.parametrize("fault", ["power loss", "wifi partition"])
def test_a_board_that_goes_silent_stops_every_board_within_the_bound(platform, fault):
    """No last will (power lost: the broker keeps the session until the keepalive runs out,
    15 s; a WiFi partition: 1.5 s late): the P_Controller_State stream is the heartbeat. The
    other boards are stopped within heartbeat_s; a board still silent after the ride-through
    bound aborts the run."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(1500)
    gone = p.motors[2]  # motor3, legs 5 and 6
    if fault == "power loss":
        p.ls.boards.remove(gone)
    else:  # nothing it sends reaches the broker
        p.ls.bus.on_publish = lambda msg: msg.sender == "motor3"
    assert p.run(1000, lambda: p.ctl.gap is not None)
    assert p.ctl.state == "DRIVE" and p.ctl.holding and "motor3" in p.ctl.gap.causes
    last = max(_leg_states_from(p, (5, 6)))
    bound_ms = C.DEFAULTS["heartbeat_s"] * 1000
    assert bound_ms <= 250  # + the legs' run-down (~200 ms): still within 500 ms
    stopped = {}  # the other boards: when their legs were stopped (halted "stop")
    p.run(
        int(bound_ms) + 50,
        lambda: (
            [
                stopped.setdefault(b.node.name, p.ls.now_ms)
                for b in p.motors[:2]
                if b.node.halted == "stop"
            ]
            and len(stopped) == 2
        ),
    )
    assert len(stopped) == 2, stopped
    assert max(stopped.values()) - last <= bound_ms + 5  # + a poll and a tick
    assert p.run(3000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and "motor3" in p.ctl.reason and "silent" in p.ctl.reason
    ride_ms = C.DEFAULTS["ride_through_s"] * 1000
    assert abs(p.ls.now_ms - last - ride_ms) <= 15


def test_a_healthy_platform_stays_well_inside_the_bounds(platform):
    """The longest silences in DRIVE (reported in the status) leave the bounds a margin."""
    p = platform({"duration_s": 5.0})
    assert p.run(20000, lambda: p.ctl.done)
    assert p.ctl.state == "STOPPED", p.ctl.reason
    worst = p.statuses[-1]["worst_silence_ms"]
    assert set(worst) == {"motor1", "motor2", "motor3", "imu", "controller"}
    assert max(worst.values()) < 0.5 * C.DEFAULTS["heartbeat_s"] * 1000, worst
    assert p.ctl.imu_gaps == 0


def test_a_bno055_reset_is_held_and_resumed(platform):
    """The chip resets in DRIVE (1.1-1.35 s until it streams again, past the old 1.0 s limit):
    every board is stopped (the legs still at once), then driven again and ramped in."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    p.imu.chip.reset()
    t0 = p.ls.now_ms
    assert p.run(3000, lambda: p.ctl.gap is not None)
    assert "imu" in p.ctl.gap.causes and p.ctl.imu_gaps == 1
    p.run(100)
    assert all(b.node.halted == "stop" for b in p.motors)  # held: stopped
    held = p.on("stewart/setpoints", p.ls.now_ms - 50)  # nothing to compensate with: the
    assert held and all(  # legs' positions held, at zero speed
        m["set_point"] == held[0]["set_point"] and not any(m["set_point_dot"]) for m in held
    )
    assert p.run(3000, lambda: p.ctl.gap is None)
    back = p.ls.now_ms
    assert 1000 <= back - t0 <= 1600 and p.ctl.state == "DRIVE" and p.ctl.board_gaps == 0
    p.run(2000)
    assert p.ctl.state == "DRIVE" and all(
        b.node.halted is None and b.state == "DRIVE" for b in p.motors
    )
    late = p.on("stewart/setpoints", p.ls.now_ms - 1000)
    assert len(late) > 90 and all(any(v != 0.0 for v in m["set_point_dot"]) for m in late)
    assert not [m for m in p.messages if m[1].endswith("/error") and m[0] >= t0 and "motor" in m[1]]


def test_an_imu_spike_is_bridged_by_the_prediction(platform):
    """A WiFi spike on the IMU's station (50-200 ms: its samples wait, then come at once):
    inside imu_hold_s nothing is held; the set points go on, predicted on from the last
    sample (before: none went out, and each board's target stood after 50 ms), and the
    backlog's samples, predicted by how late they came, do not take the legs back."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    late = []
    p.ls.bus.on_publish = lambda msg: msg.sender == "imu" and not late.append(msg)
    t0 = p.ls.now_ms
    p.run(150)
    p.ls.bus.on_publish = None
    t1 = p.ls.now_ms
    for msg in late:
        p.ls.bus.deliver(msg)
    p.run(300)
    assert p.ctl.state == "DRIVE" and p.ctl.gap is None and p.ctl.imu_gaps == 0
    sent = [(t, json.loads(m)) for t, tp, m in p.messages if tp == "stewart/setpoints"]
    bridged = [m for t, m in sent if t0 + C.DEFAULTS["imu_late_s"] * 1000 + 10 <= t < t1]
    assert len(bridged) >= 8
    assert len({tuple(m["set_point"]) for m in bridged}) == len(bridged)  # moving on
    # the backlog: its set points stay within a tick's travel of the last bridged one's
    first = [m for t, m in sent if t >= t1][0]["set_point"]
    assert max(abs(a - b) for a, b in zip(first, bridged[-1]["set_point"])) < 1.0


def test_a_controller_held_itself_does_not_blame_the_boards(platform):
    """A busy host holds the controller's loop for 250 ms (inside the boards' 300 ms link
    timeout): what the boards sent meanwhile is let in first; no board is taken for silent
    (a board that is silent still is)."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(1500)
    p.backlog = []
    p.ls.run(250)  # the controller neither polls nor receives for 250 ms
    backlog, p.backlog = p.backlog, None
    p.ctl.poll()  # its loop may run before its network thread hands over the backlog
    for topic, payload in backlog:
        p.ctl.on_message(topic, payload)
    p.run(500)
    assert p.ctl.state == "DRIVE", p.ctl.reason
    assert p.ctl.status()["worst_silence_ms"]["controller"] >= 250
    p.ls.boards.remove(p.motors[0])
    assert p.run(500, lambda: p.ctl.gap is not None) and "motor1" in p.ctl.gap.causes


def test_a_controller_always_slow_still_judges(platform):
    """A host whose loop polls only every 60 ms still stops every board for a silent one."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(1500)
    p.ls.boards.remove(p.motors[0])
    t0 = p.ls.now_ms
    while p.ctl.gap is None and p.ls.now_ms - t0 < 1000:
        p.ls.run(60)
        p.ctl.poll()
    assert p.ctl.gap is not None and "motor1" in p.ctl.gap.causes
    assert p.ls.now_ms - t0 <= C.DEFAULTS["heartbeat_s"] * 1000 + 2 * 60


def test_the_imu_silent_past_the_hold_aborts(platform):
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)
    p.ls.boards.remove(p.imu)
    t0 = p.ls.now_ms
    assert p.run(5000, lambda: p.ctl.done)
    assert p.ctl.state == "ABORTED" and "no IMU data" in p.ctl.reason
    assert abs((p.ls.now_ms - t0) - C.DEFAULTS["imu_abort_s"] * 1000) <= 15


# -- the legs' speed budget from what the boards learned (issue 9 item 5) ------------------------
def _legs(*speeds):
    """A status "legs" field: {leg: (v_out, v_in) mm/s} -> the boards' report."""
    return {
        str(leg): {"v_out_mm_s": v[0], "v_in_mm_s": v[1], "drift_pulses": None, "edge_faults": 0}
        for leg, v in speeds
    }


def _flat(pairs):
    return [v for pair in pairs for v in pair]


def _per_leg(*pairs):
    """legs 1..6 (v_out, v_in) m/s from {leg: (v_out, v_in)} (mm/s), 0.112 for the others."""
    d = dict(pairs)
    return tuple(tuple(v / 1000 for v in d.get(leg, (112.0, 112.0))) for leg in range(1, 7))


def test_the_speed_budget_is_each_legs_learned_speed_per_direction():
    ctl = C.PlatformController(lambda *a: None, lambda: 0.0, {"v_max": 0.112}, log=lambda s: None)
    assert ctl.law.v_max == ((0.112, 0.112),) * 6  # nothing learned yet: the configured speed

    def status(node, legs):
        ctl.on_message(
            "stewart/node/%s/status" % node,
            json.dumps({"online": True, "state": "IDLE", "legs": legs}),
        )

    status("motor3", [5, 6])  # today's boards: "legs" lists the leg numbers, no speeds
    assert ctl.law.v_max == ((0.112, 0.112),) * 6
    status("motor1", _legs((1, (70.0, 80.0)), (2, (75.0, 60.0))))
    assert _flat(ctl.law.v_max) == pytest.approx(
        _flat(_per_leg((1, (70.0, 80.0)), (2, (75.0, 60.0))))
    )
    status("motor2", _legs((3, (90.0, 55.0)), (4, ("fast", 50.0))))  # leg 4: not a number
    want = _per_leg((1, (70.0, 80.0)), (2, (75.0, 60.0)), (3, (90.0, 55.0)))
    assert _flat(ctl.law.v_max) == pytest.approx(_flat(want))
    assert ctl.law.limiter.v_max == ctl.law.v_max
    assert ctl.status()["speed_budget_mm_s"] == [70.0, 55.0]  # the slowest leg's each way
    assert ctl.status()["leg_speed_budget_mm_s"][2] == [90.0, 55.0]
    status("motor2", _legs((3, (90.0, 0.0)), (4, (72.0, float("nan")))))  # unusable: ignored
    assert _flat(ctl.law.v_max) == pytest.approx(
        _flat(_per_leg((1, (70.0, 80.0)), (2, (75.0, 60.0))))
    )
    # a cap (the command line's --v-max) still caps it
    capped = C.PlatformController(
        lambda *a: None, lambda: 0.0, {"v_max": 0.112, "v_cap": 0.065}, log=lambda s: None
    )
    capped.on_message(
        "stewart/node/motor1/status",
        json.dumps(
            {"online": True, "state": "IDLE", "legs": _legs((1, (70.0, 58.0)), (2, (75.0, 60.0)))}
        ),
    )
    assert _flat(capped.law.v_max) == pytest.approx(
        _flat(((0.065, 0.058), (0.065, 0.060)) + ((0.065,) * 2,) * 4)
    )


def test_drive_keeps_to_the_learned_speeds(platform):
    """motor2's leg 3 learned 40 mm/s out and 30 mm/s in (slower than the sea needs): its
    set points' feed-forward stays within them, and the set points never get more than the
    slack ahead of a leg following them at those speeds, per direction."""
    p = platform()
    b = p.motors[1]
    report = b.node.status
    b.node.status = lambda: dict(report(), legs=_legs((3, (40.0, 30.0)), (4, (72.1, 72.1))))
    assert p.until_state("DRIVE")
    p.run(4000)
    assert _flat(p.ctl.law.v_max[2:4]) == pytest.approx(_flat(((0.040, 0.030), (0.0721, 0.0721))))
    sps = p.on("stewart/setpoints", int(p.ctl.drive_t0 * 1000) + 100)
    v_out, v_in = 40.0 / 1000 / K.PULSE_M, 30.0 / 1000 / K.PULSE_M  # pulses/s
    dots = [m["set_point_dot"][2] for m in sps]
    assert all(-v_in * (1 + 1e-6) - 1e-3 <= v <= v_out * (1 + 1e-6) + 1e-3 for v in dots)
    assert min(dots) < -0.9 * v_in  # its budget is what limits (retracting: extending is
    # spared by the lift, which raises the platform while leg 3 retracts at its limit)
    slack = L.STEP_SLACK_M / K.PULSE_M
    follower = sps[0]["set_point"][2]  # leg 3 following its set points at full speed
    for a, c in zip(sps, sps[1:]):
        dt = c["stamp"] - a["stamp"]
        d = c["set_point"][2] - follower
        assert -v_in * dt - slack - 0.01 <= d <= v_out * dt + slack + 0.01
        follower += max(-v_in * dt, min(v_out * dt, d))
