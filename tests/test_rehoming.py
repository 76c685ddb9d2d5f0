"""Every way into a new homing run ends with the leg zeroed at its true end stop (SPEC §3,
§9.3 rules 3-4), and a leg holding its set point is never taken for a stalled one.

The matrix: each way into homing (power-on, `home` from IDLE, from DRIVE, `reset` after a
stall, after a hall fault, after a link timeout, after an aborted TUNE, after a watchdog
reboot, a second `home` while homing) x each starting position (near the bottom, mid-stroke,
near the top), on the emulator's realistic actuator spread: the legs end homed at the true
end stop and parked at 100 true. The state each of these relies on, and when it is reset, is
in docs/HOMING.md.
"""

import pytest

from host_emulator.actuator import spread
from host_emulator.lockstep import BUS_HOST, BUS_PORT
from support import Rig

PULSE_MM = 1.27
STARTS = {"bottom": 8, "mid": 175, "top": 330}  # pulses
V_BOARD = 72.1  # board.json's speed: the datasheet's (the emulated units differ from it)
AT_STOP_MM = 0.02  # homed: within this of the true end stop
PARKED_PULSES = 1.5  # parked: within this of 100 true (the estimate's error at a stop)
POSITION_P = 60  # the controller's position gain, 1/s (SPEC §7: GAINS)


def board_config():
    """motor1's board.json on the lockstep bus, with the datasheet speed."""
    return {
        "node": "motor1",
        "kind": "motor",
        "legs": [1, 2],
        "mqtt": {"host": BUS_HOST, "port": BUS_PORT},
        "motion": {"v_max_mm_s": V_BOARD},
    }


def rig_at_power_on(positions_mm, seed):
    """One motor board, booted with its legs at positions_mm: the realistic actuator spread
    drawn with `seed`, board.json with the datasheet speed."""
    return Rig(config=board_config(), positions_mm=positions_mm, params=spread(seed, 2))


def drive_to(rig, pulses, ms=9000):
    """In DRIVE, stream a constant set point for both legs until they stand there."""
    for _ in range(ms // 10):
        rig.setpoints({1: pulses, 2: pulses})
        rig.run(10)
        if all(abs(c - pulses) <= 1 for c in rig.counts()) and all(
            abs(a.v) < 0.5 for a in rig.board.actuators
        ):
            break
    assert all(abs(x - pulses) < 2 for x in rig.true_pulses())


def homed_and_driving(rig, pulses):
    rig.home()
    assert rig.park()
    rig.send("drive")
    drive_to(rig, pulses)


def run_until_idle(rig, timeout_ms=60000):
    assert rig.run(timeout_ms, lambda: rig.state == "IDLE"), "homing did not finish"


def assert_homed_and_parked(rig):
    """At the end of homing (IDLE entered) both legs are at their true end stop, counted 0;
    then they park at 100 true."""
    for a in rig.board.actuators:
        assert a.x == pytest.approx(0.0, abs=AT_STOP_MM), "zeroed %.2f mm off the end stop" % a.x
    assert rig.status()["homed"] is True
    assert rig.park()
    for c, x in zip(rig.counts(), rig.true_pulses()):
        assert c == 100 and abs(x - 100) < PARKED_PULSES, (c, x)


# -- the ways into homing: each leaves the rig homing (or about to), the legs near `pulses` ---
def power_on(rig, pulses):
    rig.send("home")


def home_from_idle(rig, pulses):
    homed_and_driving(rig, pulses)
    rig.send("idle")  # on its way to park ...
    rig.run(100)
    rig.send("home")  # ... told to home instead


def home_from_drive(rig, pulses):
    homed_and_driving(rig, pulses)
    rig.send("home")


def reset_after_stall(rig, pulses):
    homed_and_driving(rig, pulses)
    a = rig.board.actuators[1]
    a.jammed = True  # leg 2 blocked mid-DRIVE, commanded away from where it stands
    away = pulses - 60 if pulses > 100 else pulses + 60
    for _ in range(100):
        rig.setpoints({1: pulses, 2: away})
        rig.run(10)
        if rig.state == "ERROR":
            break
    assert rig.state == "ERROR" and rig.status()["fault"] == "stall"
    a.jammed = False
    rig.send("reset")
    rig.send("home")


def reset_after_hall_fault(rig, pulses):
    homed_and_driving(rig, pulses)
    est = rig.node.channels[0].est
    limit = rig.node.motion["edge_fault_limit"]
    est.edge_faults += limit + 1  # as if that many edges had contradicted the model
    est.faults_since_home += limit + 1
    rig.run(20)
    assert rig.state == "ERROR" and rig.status()["fault"] == "hall"
    rig.send("reset")
    rig.send("home")


def home_after_link_timeout(rig, pulses):
    homed_and_driving(rig, pulses)
    rig.run(rig.node.motion["link_timeout_ms"] + 200)  # no more set points
    assert rig.status()["halted"] == "link_timeout"
    rig.send("home")


def home_after_aborted_tune(rig, pulses):
    park = rig.node.motion["park"]
    rig.node.motion["park"] = pulses  # tune starts parked: here at `pulses`
    rig.home()
    assert rig.park()
    rig.send("tune")
    rig.run(150)  # the speed step runs out ...
    rig.send("stop")  # ... and is aborted
    assert rig.state == "IDLE"
    rig.node.motion["park"] = park
    rig.send("home")


def home_after_watchdog_reboot(rig, pulses):
    homed_and_driving(rig, pulses)
    away = pulses - 40 if pulses > 100 else pulses + 40
    for _ in range(15):  # moving when the watchdog bites
        rig.setpoints({1: away, 2: away})
        rig.run(10)
    rig.reboot()
    assert rig.state == "START" and rig.status()["homed"] is False
    rig.send("home")


def second_home_while_homing(rig, pulses):
    homed_and_driving(rig, pulses)
    rig.send("home")
    rig.run(400)
    assert rig.node.homing
    rig.send("home")


ENTRIES = {
    "power-on": power_on,
    "home from IDLE": home_from_idle,
    "home from DRIVE": home_from_drive,
    "reset after a stall": reset_after_stall,
    "reset after a hall fault": reset_after_hall_fault,
    "home after a link timeout": home_after_link_timeout,
    "home after an aborted TUNE": home_after_aborted_tune,
    "home after a watchdog reboot": home_after_watchdog_reboot,
    "a second home while homing": second_home_while_homing,
}


@pytest.mark.parametrize("where", list(STARTS))
@pytest.mark.parametrize("entry", list(ENTRIES))
def test_every_way_into_homing_zeroes_at_the_true_end_stop(entry, where):
    pulses = STARTS[where]
    seed = sorted(ENTRIES).index(entry) * 3 + list(STARTS).index(where)
    start_mm = pulses * PULSE_MM if entry == "power-on" else 0.0
    rig = rig_at_power_on((start_mm, start_mm + 3.0), seed)
    try:
        ENTRIES[entry](rig, pulses)
        run_until_idle(rig)
        assert_homed_and_parked(rig)
    finally:
        rig.close()


def test_stall_in_drive_then_reset_and_home_homes_at_the_end_stop():
    # the case found on an emulator written from SPEC §9 alone: leg 2 blocked mid-DRIVE, the
    # board goes to ERROR; after reset and home the leg must retract to its real end stop,
    # not be zeroed where it stands by a stall watch left over from the jam
    rig = rig_at_power_on((30.0, 50.0), 7)
    try:
        reset_after_stall(rig, 150)
        rig.run(200)
        assert rig.state == "START" and rig.node.homing
        assert rig.board.actuators[1].x > 150.0  # still on its way down, not "homed" at once
        run_until_idle(rig)
        assert_homed_and_parked(rig)
    finally:
        rig.close()


def driving_with_the_controllers_gain(seed):
    rig = rig_at_power_on((30.0, 50.0), seed)
    for leg in (1, 2):  # the controller's position gain (SPEC §7), stiffer than the default
        rig.publish("stewart/M%d/P_Controller_Setting" % leg, {"p": POSITION_P})
    rig.home()
    assert rig.park()
    rig.send("drive")
    drive_to(rig, 150)
    return rig


def no_faults(rig):
    return [e for e in rig.errors() if e["about"] == "fault"] == []


def test_a_leg_holding_a_frozen_set_point_is_not_stalled():
    # the controller dies mid-motion (bench/faults.py "controller crash"): its last set point
    # carried a speed; the target moves on with it for 50 ms and stands. At each of 16
    # targets across a pitch the legs come to rest and halt at the link timeout, no ERROR
    rig = driving_with_the_controllers_gain(1)
    try:
        for k in range(16):
            x = 150 + k / 16
            for _ in range(30):
                rig.setpoints({1: x, 2: x}, dot={1: -8.0, 2: 8.0})
                rig.run(10)
            rig.run(rig.node.motion["link_timeout_ms"] + 100)  # silence
            assert rig.state == "DRIVE" and rig.status()["halted"] == "link_timeout", x
            rig.send("drive")
        assert no_faults(rig)
    finally:
        rig.close()


def test_a_leg_dithering_on_its_target_is_not_stalled():
    # set points keep coming, frozen on one target each, their speed saying it moves on: the
    # position loop's hold band pulls the leg back, the speed pushes it off (a limit cycle
    # within a half pitch, commanded both ways in turn). At 16 targets across a pitch: no
    # stall, no ERROR
    rig = driving_with_the_controllers_gain(2)
    try:
        for k in range(16):
            x = 150 + k / 16
            for _ in range(80):
                rig.setpoints({1: x, 2: x}, dot={1: -8.0, 2: 8.0})
                rig.run(10)
            assert rig.state == "DRIVE" and rig.status()["fault"] is None, x
        assert no_faults(rig)
    finally:
        rig.close()


@pytest.mark.parametrize("target", [120, 250])
def test_a_jammed_leg_is_still_caught_within_stall_ms(target):
    rig = rig_at_power_on((30.0, 50.0), 3)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        drive_to(rig, 180)
        rig.board.actuators[0].jammed = True
        t0 = rig.ls.now_ms
        for _ in range(100):
            rig.setpoints({1: target, 2: 180})
            rig.run(10)
            if rig.state == "ERROR":
                break
        assert rig.state == "ERROR" and rig.status()["fault"] == "stall"
        assert rig.ls.now_ms - t0 <= rig.node.motion["stall_ms"] + 30
    finally:
        rig.close()


def test_a_controller_crash_halts_every_board_at_its_link_timeout():
    # bench/faults.py's "controller crash" (lockstep, the sine sea, seed 1): the controller
    # stops mid-compensation. Every board halts at its own link timeout; none takes a leg
    # standing at its last set point for a stalled one (motor3's M6 did: ERROR at 447 ms)
    import contextlib
    import io

    from host_emulator.platform import Platform
    from host_emulator.sea import SineSea
    from tools.rig.controller import PlatformController

    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(SineSea(), lambda pub, now: PlatformController(pub, now), seed=1)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            p.ls.run(2000)
            assert p.controller.state == "DRIVE"
            p.controller.poll = lambda: None  # no more set points
            p.ls.host.subscribe("stewart/#", lambda topic, payload: None)
            p.ls.run(1500)
        for b in p.motor_boards:
            assert (b.state, b.node.halted, b.node.fault) == ("DRIVE", "link_timeout", None)
    finally:
        p.close()
