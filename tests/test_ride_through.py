"""The controller's ride-through of a gap in the motor boards' streams (SPEC §9.3 rule 7;
tools/rig/controller/holds.py), against the emulated boards in lockstep."""

import json

import pytest

from host_emulator import wifi as W
from host_emulator.wifi_bus import WifiBus
from support import closing
from test_controller import Platform
from tools.rig import controller as C


@pytest.fixture
def platform():
    yield from closing(Platform)


def _cut_off(p, board):
    """`board`'s WiFi gone both ways, TCP's way: what it sends and what is sent to it waits,
    in order, and arrives when the link is back; returns heal()."""
    name = board.node.name
    session = p.ls.bus.clients()[name]
    up, down = [], []
    p.ls.bus.on_publish = lambda msg: msg.sender == name and not up.append(msg)
    session._offer = down.append

    def heal():
        p.ls.bus.on_publish = None
        del session._offer
        for msg in up:
            p.ls.bus.deliver(msg)
        for msg in down:
            session._offer(msg)

    return heal


def _gap(p, ms, during=None):
    """motor3 cut off for `ms`; during(t_ms) is called every ms meanwhile."""
    heal = _cut_off(p, p.motors[2])
    t0 = p.ls.now_ms
    while p.ls.now_ms - t0 < ms and not p.ctl.done:
        p.run(1)
        if during is not None:
            during(p.ls.now_ms - t0)
    heal()
    return t0


def _air_lost(p, station, ms):
    """In DRIVE past the ramp, `station`'s air lost both ways for `ms` (TCP over the WiFi
    model, host_emulator/wifi.py, with no episodes of its own) until the controller ended a
    hold; the WifiBus."""
    link = WifiBus(p.ls.bus, W.profile({"base_ms": 2.0}), seed=1)
    p.ls.hooks.append(link.pump)
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    start_us = p.ls.clock.now_us() + 5000
    link._channel(station)._episodes = [(start_us, start_us + ms * 1000, W.LOSS)]
    assert p.run(3000, lambda: p.ctl.last_hold is not None), p.ctl.reason
    return link


def test_a_one_second_board_gap_is_ridden_through(platform):
    """A WiFi gap of 1 s on one motor board: every leg is held still (the others stopped by
    the controller, the cut-off board by its own link timeout), then every board is driven
    again and compensation resumes with a ramp from where the legs stand; the status, the
    error topic and the hold's summary say what was held and for how long."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    t0 = _gap(p, 1000)
    assert p.ctl.state == "DRIVE", p.ctl.reason
    assert all(b.node.halted == "stop" for b in p.motors[:2])
    assert p.motors[2].node.halted == "link_timeout"  # its own rule: nothing came for it
    held = p.statuses[-1]["hold"]
    assert held["boards"] == ["motor3"] and held["why"] == "motor3 silent"
    assert p.run(1500, lambda: p.ctl.gap is None), p.ctl.reason
    assert p.ctl.state == "DRIVE" and p.ctl.board_gaps == 1
    assert p.ctl.last_hold["ended"] == "resumed" and 1.0 <= p.ctl.last_hold["held_s"] <= 1.6
    resumed = p.ls.now_ms
    p.run(2000)
    assert p.ctl.state == "DRIVE", p.ctl.reason
    assert all(b.state == "DRIVE" and b.node.halted is None for b in p.motors)
    late = p.on("stewart/setpoints", resumed + 1000)
    assert len(late) > 90 and all(any(v != 0.0 for v in m["set_point_dot"]) for m in late)
    true = [a.position_pulses for b in p.motors for a in b.actuators]
    assert max(abs(a - b) for a, b in zip(late[-1]["set_point"], true)) < 3.0
    events = p.on("stewart/controller/error", t0)
    assert [e["about"] for e in events] == ["hold", "hold"]
    assert "motor3" in events[0]["error"] and events[1]["hold"]["held_s"] >= 1.0
    st = json.loads(p.ls.bus.retained()["stewart/controller/status"])
    assert st["board_gaps"] == 1 and st["last_hold"]["boards"] == ["motor3"]


def test_a_three_second_board_gap_aborts(platform):
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)
    t0 = _gap(p, 3000)
    assert p.ctl.state == "ABORTED" and "motor3" in p.ctl.reason
    assert "ride-through" in p.ctl.reason
    ride_ms = C.DEFAULTS["ride_through_s"] * 1000
    aborted = [m for m in p.on("stewart/controller/error", t0) if m["about"] == "abort"]
    assert aborted and aborted[0]["hold"]["ended"] == "aborted"
    assert ride_ms <= aborted[0]["hold"]["held_s"] * 1000 <= ride_ms + 20


def test_a_board_in_error_during_a_gap_aborts(platform):
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)

    def fail_motor1(t_ms):
        if t_ms == 400 and p.motors[0].state != "ERROR":
            p.motors[0].node._fail("stall", "test: a fault while the others are held")

    _gap(p, 1000, fail_motor1)
    assert p.ctl.state == "ABORTED" and "motor1 in ERROR" in p.ctl.reason


def test_a_board_that_rebooted_aborts(platform):
    """A board whose uptime went back rebooted: its count is gone, whatever it says."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(1500)
    st = json.loads(p.ls.bus.retained()["stewart/node/motor2/status"])
    p.ls.host.publish("stewart/node/motor2/status", dict(st, uptime_ms=5), retain=True)
    assert p.ctl.state == "ABORTED" and "motor2 rebooted" in p.ctl.reason


def test_without_the_ride_through_a_silent_board_aborts(platform):
    p = platform({"ride_through_s": 0})
    assert p.until_state("DRIVE")
    p.run(1500)
    p.ls.boards.remove(p.motors[2])
    t0 = p.ls.now_ms
    assert p.run(1000, lambda: p.ctl.done)
    assert "motor3 silent" in p.ctl.reason
    assert p.ls.now_ms - t0 <= C.DEFAULTS["heartbeat_s"] * 1000 + 50


def test_a_spike_on_a_boards_uplink_costs_no_hold(platform):
    """A WiFi spike (docs/WIFI_PROFILES.md: 50-200 ms, the air busy, and a frame's latency)
    holds what motor3 sends for 220 ms, then lets it through in order: its stream silent for
    220 ms and up to a state period, inside heartbeat_s. Nothing is held, nobody stopped:
    the set points went on."""
    p = platform()
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    name = p.motors[2].node.name
    late = []
    p.ls.bus.on_publish = lambda msg: msg.sender == name and not late.append(msg)
    t0 = p.ls.now_ms
    p.run(220)
    p.ls.bus.on_publish = None
    for msg in late:
        p.ls.bus.deliver(msg)
    p.run(500)
    assert p.ctl.status()["worst_silence_ms"]["motor3"] > 200  # the old bound was passed
    assert p.ctl.state == "DRIVE" and p.ctl.board_gaps == 0 and p.ctl.gap is None
    assert not [m for m in p.on("stewart/controller/error", t0) if m["about"] == "hold"]
    assert all(b.node.halted is None for b in p.motors)
    during = p.on("stewart/setpoints", t0)
    assert len(during) > 60 and all(any(v != 0.0 for v in m["set_point_dot"]) for m in during)


def test_a_450_ms_wifi_gap_on_one_board_is_repaired_by_fast_retransmit_and_held_briefly(
    platform,
):
    """A 450 ms two-way loss on motor3's air, over TCP as the WiFi model has it (lwIP's
    4380-byte window and coarse timer on the uplink, host_emulator/wifi.py): with its
    downlink stale the board's state stream goes quiet (motor/node.py), so its window keeps
    room for the segments that earn the duplicate ACKs once the air is back, the loss is
    resent by fast retransmit instead of lwIP's timer (1.0-1.5 s); the held set points keep
    its downlink carrying data, so the broker's side is resent the same way instead of by
    Linux's timer; every leg is held for little more than the gap."""
    p = platform()
    link = _air_lost(p, "motor3", 450)
    up, down = link._up["motor3"], link._down["motor3"]
    assert up.losses == 1 and up.fast == 1  # the old stream filled the window: the timer
    assert down.losses == 1 and down.fast == 1  # the held set points earned the dup ACKs
    assert p.ctl.last_hold["ended"] == "resumed" and p.ctl.last_hold["boards"] == ["motor3"]
    assert p.ctl.last_hold["held_s"] < 0.6  # lwIP's timer: 1.1 s; Linux's alone: 0.65 s
    p.run(1000)
    assert p.ctl.state == "DRIVE" and all(b.node.halted is None for b in p.motors)


def test_a_450_ms_wifi_gap_on_the_imu_is_repaired_by_fast_retransmit_and_held_briefly(
    platform,
):
    """A 450 ms two-way loss on the IMU board's air: its samples' PINGREQs go unanswered, it
    goes quiet (imu/node.py: no samples, a PINGREQ every quiet_probe_ms), so its window keeps
    room for the PINGREQs that earn the duplicate ACKs once the air is back; the loss is
    resent by fast retransmit instead of lwIP's timer (1.0-1.5 s: 1.43 s held with the
    stream at full rate), their PINGRESPs bring the full rate back, and the legs are held
    for little more than the gap."""
    p = platform()
    link = _air_lost(p, "imu", 450)
    up = link._up["imu"]
    assert up.losses == 1 and up.fast == 1
    assert p.ctl.last_hold["ended"] == "resumed" and p.ctl.last_hold["boards"] == ["imu"]
    assert p.ctl.last_hold["held_s"] < 0.7
    assert p.imu.node.quieted > 30  # the samples of the gap, not sent
    p.run(1000)
    assert p.ctl.state == "DRIVE" and p.ctl.imu_gaps == 1
    st = p.imu.node.status()
    assert st["quieted"] == p.imu.node.quieted
    fresh = p.on("stewart/imu", p.ls.now_ms - 500)
    assert len(fresh) >= 48  # the full rate again


def test_after_a_broker_restart_the_rearm_holds_every_leg_where_it_stands(platform):
    """The broker gone for 0.5 s: every board loses its link and stops its legs (link_lost),
    and what it sent meanwhile is lost. Back, each board's stream is quiet until the first
    set point reaches it (one leg's P_Controller_State at a time, motor/node.py): its first
    message makes it fresh while its other leg's last report is from before the gap. The
    drive then goes out with the legs' reported positions as the held set point: each leg
    reported since the hold began, or the board drives that leg back to where it was
    before it stopped (up to a pulse here, at full command) while the controller says it
    holds. Over the lab profile's median hop (1.5 ms, docs/WIFI_PROFILES.md) each board's
    first message after the restart comes before the first set point reaches it."""
    p = platform()
    link = WifiBus(p.ls.bus, W.profile({"base_ms": W.PROFILES["lab"]["base_ms"]}), seed=1)
    p.ls.hooks.append(link.pump)
    assert p.until_state("DRIVE")
    p.run(2500)  # past the ramp
    ls = p.ls
    ls.broker_gone()
    p.run(500)
    ls.broker_back((("stewart/#", p._on),))  # the controller reconnects and resubscribes
    back = ls.now_ms
    legs = [a for b in p.motors for a in b.actuators]
    moving = []  # (ms, leg, mm/s) while the drive is out and the controller still holds
    rearming = []
    off = []  # pulses between each leg's held set point and where it stands
    first_drive = []

    def watch():
        g = p.ctl.gap
        if g is not None and g.drive_at is not None:
            if not rearming:  # the set point held from the drive on, against the truth
                off.extend(abs(h - a.position_pulses) for h, a in zip(g.held, legs))
                first_drive.append((p.ls.now_ms, list(g.held)))
            rearming.append(p.ls.now_ms)
            moving.extend(
                (p.ls.now_ms, k + 1, round(a.v, 1))
                for k, a in enumerate(legs)
                if abs(a.v) >= 1.0  # still: under 1 mm/s (bench/faults.py)
            )
        return p.ctl.holding is False and rearming

    assert p.run(2000, watch), p.ctl.reason
    assert p.ctl.state == "DRIVE" and p.ctl.last_hold["ended"] == "resumed"
    assert all(b.node.halted is None for b in p.motors)
    assert max(off) < 0.3, off  # the hold band is 0.2 pulse (motor/channel.py)
    # a board handles the newest set point a poll read after that poll's commands
    # (common/link.py): the one before the drive is the held one, not an older one
    out = [(tp, json.loads(pl)) for t, tp, pl in p.messages if back <= t <= first_drive[0][0]]
    drive = next(
        k for k, (tp, m) in enumerate(out) if tp.endswith("/cmd") and m == {"cmd": "drive"}
    )
    before = [m for tp, m in out[:drive] if tp == "stewart/setpoints"][-1]
    assert before["set_point"] == pytest.approx(first_drive[0][1], abs=1e-3)
    assert not moving, moving[:3]
