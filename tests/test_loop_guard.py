"""The loop guard (common/guard.py) on the emulated soft machine.Timer, in lockstep: a loop
held in Python code gets its drives commanded to standstill within 50 ms and every leg still
within 200 ms; a loop held in a native blocking call cannot be rescued by a soft timer
(FACTS B1), which is why the link never blocks while the drives may move."""

import time

import pytest

from support import Rig
from test_motor_states import driving

MS = 1000
STILL_MM_S = 1.0  # under a hall pulse (1.27 mm) per second: the ESCON's lag has died out


@pytest.fixture
def guarded():
    rig = Rig()
    driving(rig)
    with rig.board.hw.active():
        from machine import Timer
        from common.loop import guard, tend

        calls = []
        node = rig.node
        standstill = node.standstill

        def timed_standstill():
            calls.append(rig.ls.clock.now_us())
            standstill()

        node.standstill = timed_standstill
        g = guard(node, Timer(0))
    rig.ls.hooks.append(lambda now_us: tend(node, g, time.ticks_ms()))  # each loop pass
    rig.guard, rig.standstill_calls = g, calls
    yield rig
    g.stop()
    rig.close()


def moving_out(rig, ms=200):
    for _ in range(ms // 10):
        rig.setpoints({1: 340, 2: 340})
        rig.run(10)
    assert all(abs(a.v) > 20 for a in rig.board.actuators)  # both legs running (mm/s)


def test_a_loop_held_in_python_code_is_stopped_within_50_ms(guarded):
    rig = guarded
    moving_out(rig)
    t0 = rig.ls.clock.now_us()
    rig.ls.world.advance_to(t0 + 50 * MS)  # the loop is held; soft callbacks still run
    assert len(rig.standstill_calls) == 1 and rig.standstill_calls[0] - t0 <= 50 * MS
    assert all(ch.command == 0 for ch in rig.node.channels)
    rig.ls.world.advance_to(t0 + 200 * MS)
    assert all(abs(a.v) < STILL_MM_S for a in rig.board.actuators)  # every leg still
    rig.run(20)  # the loop is back: it hears of it, halts and reports
    assert rig.node.halted == "loop_held"
    assert any(e["about"] == "loop" for e in rig.errors())
    rig.setpoints({1: 340, 2: 340})
    rig.run(100)
    assert all(ch.command == 0 for ch in rig.node.channels)  # until a new drive


def test_a_soft_timer_cannot_rescue_a_loop_held_in_a_native_call(guarded):
    rig = guarded
    moving_out(rig)
    t0 = rig.ls.clock.now_us()
    rig.ls.world.advance_to(t0 + 200 * MS, drain=False)  # e.g. a blocking socket read
    assert rig.standstill_calls == []
    assert any(ch.command != 0 for ch in rig.node.channels)


def test_a_loop_that_keeps_running_never_trips_it(guarded):
    rig = guarded
    moving_out(rig, 1000)
    assert rig.standstill_calls == [] and rig.guard.trips == 0


def test_the_link_pauses_it_before_its_one_blocking_call(guarded):
    rig = guarded
    rig.node.link.before_block()  # the link is about to connect: standstill, then pause
    assert all(ch.command == 0 for ch in rig.node.channels)
    t0 = rig.ls.clock.now_us()
    rig.ls.world.advance_to(t0 + 100 * MS)
    assert rig.standstill_calls == []


def test_a_late_timer_callback_does_not_trip_it(guarded):
    """The VM itself held (a native call, a collection, the host): when the callbacks come
    late, that hold is over; the guard measures the loop from there."""
    rig = guarded
    moving_out(rig)
    t0 = rig.ls.clock.now_us()
    rig.ls.world.advance_to(t0 + 80 * MS, drain=False)  # nothing ran, not even the timer
    rig.board.hw.scheduler.run()  # the VM is back: the queued callbacks run, late
    assert rig.standstill_calls == [] and rig.guard.late >= 1
    rig.run(100)
    assert rig.standstill_calls == [] and rig.node.halted is None
