"""Hall counting: both edges, debounce, direction, speed; emulated soft-IRQ limits."""

import math

import pytest

from host_emulator import runtime

with runtime.installed():  # the firmware needs the emulated `micropython` at import
    from motor.hall import HallCounter

from support import Rig


class FakeTicks:
    def __init__(self, t=0):
        self.t = t

    def __call__(self):
        return self.t & (2**30 - 1)


def test_debounce_and_interval():
    ticks = FakeTicks(0)
    h = HallCounter(None, debounce_us=5000, ticks_us=ticks)
    for t in (10000, 10300, 14999, 21000, 21100, 40000):
        ticks.t = t
        h.on_edge(None)
    assert h.edges == 3  # 10000, 21000, 40000
    assert h.rejected == 3  # 0.3, 4.999 and 0.1 ms after an accepted edge
    assert h.interval_us == 19000 and h.last_us == 40000


def test_ticks_wraparound():
    ticks = FakeTicks(2**30 - 3000)
    h = HallCounter(None, debounce_us=5000, ticks_us=ticks)
    ticks.t = 2**30 - 3000 + 6000  # wraps past 2**30
    h.on_edge(None)
    ticks.t += 2000  # bounce across the wrap
    h.on_edge(None)
    assert h.edges == 1 and h.rejected == 1 and h.interval_us == 6000


def _track(rig, targets, dot, ms):
    worst = 0.0
    for _ in range(ms // 10):
        rig.setpoints(targets, dot)
        for _ in range(10):
            rig.run(1)
            for c, x in zip(rig.counts(), rig.true_pulses()):
                worst = max(worst, abs(c - x))
    return worst


@pytest.mark.parametrize("v_max,bounce", [(72.1, 0), (112.0, 3)])
def test_count_follows_true_position_with_bounce_and_reversals(v_max, bounce):
    cfg = {
        "node": "motor1",
        "kind": "motor",
        "legs": [1, 2],
        "mqtt": {"host": "lockstep.bus", "port": 1883},
        "motion": {"v_max_mm_s": v_max},
    }
    rig = Rig(cfg, v_max_mm_s=v_max, bounce=bounce)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        worst = 0.0
        # fast reversals: full-speed moves back and forth, then a sine near top speed
        for target in (300, 120, 280, 105, 200):
            worst = max(worst, _track(rig, {1: target, 2: 400 - target}, None, 4000))
        w = 0.8 * v_max / 1.27 / 60  # rad/s for a 60-pulse amplitude at 80 % of v_max
        for k in range(400):
            t = k * 0.01
            sp = 200 + 60 * math.sin(w * t)
            v = 60 * w * math.cos(w * t)
            worst = max(worst, _track(rig, {1: sp, 2: sp}, {1: v, 2: v}, 10))
        # Position-based hall edges (falling at k·p + p/2 going out, at k·p coming back) leave
        # the count within 1.5 pulses of the truth: one pitch plus the half-pitch hysteresis
        # after a reversal. On top, the loop folds the count once per 10 ms tick, in which the
        # leg moves up to v_max · 10 ms. A miscounted edge would add 2 and drift.
        assert worst < 1.5 + v_max / 1.27 * 0.010
        for target in (150, 151, 260):  # at rest, no drift after all of it
            _track(rig, {1: target, 2: target}, None, 3000)
            for c, x in zip(rig.counts(), rig.true_pulses()):
                assert c == target and abs(c - x) < 1.5
        assert rig.state == "DRIVE" and rig.errors() == []
        if bounce:
            assert rig.node.channels[0].hall.rejected > 0
    finally:
        rig.close()


def test_a_stalled_loop_loses_edges_like_the_board():
    rig = Rig()
    try:
        rig.home()
        assert rig.park()
        ch = rig.node.channels[0]
        sched = rig.board.hw.scheduler
        ch.apply(10000)  # full speed out; now the loop stalls for 200 ms (no scheduler runs)
        before = rig.board.actuators[0].falling_edges
        edges_before = ch.hall.edges
        rig.ls.world.advance_to(rig.ls.clock.now_us() + 200_000, drain=False)
        emitted = rig.board.actuators[0].falling_edges - before
        sched.run()
        assert emitted > 8
        assert ch.hall.edges - edges_before <= 8  # queue depth 8 on the ESP32 port
        assert sched.dropped >= emitted - 8
    finally:
        rig.close()


def test_a_late_control_tick_moves_the_position_on_by_all_of_its_time():
    # The loop held up now and then (GC, a slow WiFi call): every few ticks one comes 25–45 ms
    # late while the legs move. The position model must integrate the whole gap, or the next
    # edge is snapped to the wrong boundary and the count drifts for good.
    cfg = {
        "node": "motor1",
        "kind": "motor",
        "legs": [1, 2],
        "mqtt": {"host": "lockstep.bus", "port": 1883},
        "motion": {"v_max_mm_s": 72.1},
    }
    rig = Rig(cfg, v_max_mm_s=72.1)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        b = rig.board
        worst = 0.0
        for k, target in enumerate((300, 120, 280, 105, 250, 140)):
            for n in range(300):
                rig.setpoints({1: target, 2: 400 - target})
                if n % 7 == 3:  # the loop is held up: the world and the IRQs go on
                    rig.ls.boards.remove(b)
                    rig.run(25 + (n * 7 + k * 3) % 21)
                    rig.ls.boards.append(b)
                rig.run(10)
                for c, x in zip(rig.counts(), rig.true_pulses()):
                    worst = max(worst, abs(c - x))
        for c, x in zip(rig.counts(), rig.true_pulses()):
            assert abs(c - x) < 1.5  # at rest at the end: no pulse lost or gained
        assert worst < 1.5 + 72.1 / 1.27 * 0.046  # plus what the leg moves in the longest gap
        assert rig.errors() == []
    finally:
        rig.close()
