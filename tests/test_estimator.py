"""Legs that know where they are on real actuators (motor/estimator.py): a seeded sweep of the
emulated actuators' spread (host_emulator.actuator.WIDE: 55–150 mm/s, retracting at 0.6–1.0 of
that, lag 20–60 ms, hall duty 40–60 %, any hall phase), the board told board.json's 72.1 mm/s.
Lockstep, deterministic."""

import contextlib
import io
import json
import math

import pytest

from host_emulator import runtime
from host_emulator.actuator import WIDE, spread
from host_emulator.lockstep import Lockstep
from support import Rig


def _rig(seed, **kw):
    cfg = {
        "node": "motor1",
        "kind": "motor",
        "legs": [1, 2],
        "mqtt": {"host": "lockstep.bus", "port": 1883},
        "motion": {"v_max_mm_s": 72.1},
    }
    cfg.update(kw.pop("config", {}))
    return Rig(
        cfg, positions_mm=(60.0 + 7 * seed, 20.0 + 3 * seed), params=spread(seed, 2, WIDE), **kw
    )


@pytest.mark.parametrize("seed", range(1, 9))
def test_counts_and_learned_speeds_across_the_spread(seed):
    rig = _rig(seed)
    try:
        rig.home()
        assert rig.park()
        for c, x in zip(rig.counts(), rig.true_pulses()):
            assert abs(c - x) <= 1.0  # after parking
        legs = rig.status()["legs"]
        for a, ch, leg in zip(rig.board.actuators, rig.node.channels, ("1", "2")):
            assert ch.est.v_out / 10 == pytest.approx(a.v_max_mm_s, rel=0.05)
            assert ch.est.v_in / 10 == pytest.approx(a.v_max_mm_s * a.retract_ratio, rel=0.05)
            # the lag, measured from homing's start from rest (motor/lag.py StartProbe)
            assert ch.est.lag_measured / 16 == pytest.approx(a.lag_s * 1000, rel=0.1)
            # and the hall's duty, from the halves' times at speed
            assert ch.est.grid.high_mp / 1000 == pytest.approx(a.hall_duty, abs=0.03)
            assert set(legs[leg]) == {
                "v_out_mm_s",
                "v_in_mm_s",
                "lag_ms",
                "hall_duty",
                "drift_pulses",
                "edge_faults",
            }
            assert legs[leg]["lag_ms"] == pytest.approx(a.lag_s * 1000, rel=0.15)
            assert legs[leg]["drift_pulses"] is None and legs[leg]["edge_faults"] == 0
        rig.send("drive")
        worst = 0.0
        for k in range(600):  # 0.5 Hz, ±10 pulses around 150, with its speed
            t = k * 0.01
            sp = 150 + 10 * math.sin(math.pi * t)
            v = 10 * math.pi * math.cos(math.pi * t)
            rig.setpoints({1: sp, 2: sp}, dot={1: v, 2: v})
            rig.run(10)
            if k > 100:
                for c, x in zip(rig.node.channels, rig.true_pulses()):
                    worst = max(worst, abs(c.position_mp / 1000 - x))
        assert worst <= 1.5
        assert rig.state == "DRIVE"
    finally:
        rig.close()


def test_a_load_step_mid_run_stays_counted():
    rig = _rig(3)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        a = rig.board.actuators[0]
        for target in (250, 120, 250, 120):
            if target == 250 and a.retract_ratio != 0.6:
                a.v_max_mm_s *= 0.8  # the leg is loaded: 20 % slower out, more in
                a.retract_ratio = 0.6
                a._sv_key = None
            for _ in range(300):
                rig.setpoints({1: target, 2: target})
                rig.run(10)
            for c, x in zip(rig.counts(), rig.true_pulses()):
                assert abs(c - x) <= 1.0
        assert rig.node.channels[0].est.v_in / 10 == pytest.approx(
            a.v_max_mm_s * a.retract_ratio, rel=0.05
        )
    finally:
        rig.close()


def test_rehome_reports_the_drift_and_the_flash_keeps_the_speeds(tmp_path):
    rig = _rig(2)
    try:
        rig.home()
        assert rig.park()
        rig.home()
        drift = rig.status()["legs"]["1"]["drift_pulses"]
        assert drift is not None and abs(drift) <= 1.0
        path = rig.node.motion["learned_file"]
        stored = json.load(open(path))["legs"]
        ch = rig.node.channels[0]
        assert stored["1"]["v_out_mm_s"] == pytest.approx(ch.est.v_out / 10, rel=0.03)
        assert stored["1"]["lag_ms"] == pytest.approx(ch.est.lag16 / 16, rel=0.03)
    finally:
        rig.close()
    # a reboot starts from it; a corrupt file is ignored with a message
    path = str(tmp_path / "learned.json")
    with open(path, "w") as f:
        json.dump({"legs": stored}, f)
    cfg = {"motion": {"v_max_mm_s": 72.1, "learned_file": path}}
    rig = _rig(2, config=cfg)
    try:
        assert rig.node.channels[0].est.v_out / 10 == pytest.approx(
            stored["1"]["v_out_mm_s"], abs=0.1
        )
        assert rig.node.channels[0].est.lag16 / 16 == pytest.approx(stored["1"]["lag_ms"], abs=0.1)
    finally:
        rig.close()
    with open(path, "w") as f:
        f.write('{"legs": {"1": {"v_out_mm_s": -3, "v_in_mm_s": 70}}}')
    rig = _rig(2, config=cfg)
    try:
        assert rig.node.channels[0].est.v_out == 721  # board.json's
    finally:
        rig.close()


def test_a_leg_commanded_to_the_edge_at_full_speed_stays_inside():
    rig = _rig(5)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        worst = 0.0
        for _ in range(400):
            rig.setpoints({1: 354, 2: 354}, dot={1: 100.0, 2: 100.0})
            rig.run(10)
            worst = max(worst, *rig.true_pulses())
        assert worst <= 354.0
    finally:
        rig.close()


def test_tune_reports_the_duty_it_stepped_at():
    rig = Rig()
    try:
        rig.home()
        assert rig.park()
        rig.send("tune", duty=75)
        assert rig.run(3000, lambda: rig.state == "IDLE")
        r = rig.on("stewart/M1/tune")[-1]
        assert r["duty"] == 75
    finally:
        rig.close()


def test_ten_minutes_of_sea_motion_without_drift():
    # one board's legs following a two-component sea for ten simulated minutes (set points at
    # 50 Hz, the board sleeping between ticks as main.py): the count stays with the truth and
    # no edge contradicts the model
    ls = Lockstep(step_us=5000, sleep=True)
    try:
        cfg = ls.board_config(motion={"v_max_mm_s": 72.1})
        with contextlib.redirect_stdout(io.StringIO()):
            b = ls.add_motor_board(cfg, positions_mm=(40.0, 25.0), params=spread(4, 2, WIDE))

            def cmd(name):
                ls.host.publish("stewart/cmd", json.dumps({"cmd": name}))
                ls.run(20)

            ls.run(1000)
            cmd("home")
            assert ls.run(60000, lambda: b.state == "IDLE")
            ls.run(5000)
            cmd("drive")
            worst = 0.0
            for k in range(30000):
                t = k * 0.02
                sp = 150 + 25 * math.sin(0.9 * t) + 8 * math.sin(2.7 * t + 1)
                v = 22.5 * math.cos(0.9 * t) + 21.6 * math.cos(2.7 * t + 1)
                ls.host.publish(
                    "stewart/setpoints",
                    json.dumps(
                        {
                            "stamp": t,
                            "set_point": [sp, 300 - sp, 100, 100, 100, 100],
                            "set_point_dot": [v, -v, 0, 0, 0, 0],
                        }
                    ),
                )
                ls.run(20)
                if k % 50 == 0:
                    for ch, a in zip(b.node.channels, b.actuators):
                        worst = max(worst, abs(ch.position_mp / 1000 - a.position_pulses))
        assert worst <= 1.5
        assert [ch.est.edge_faults for ch in b.node.channels] == [0, 0]
        assert b.state == "DRIVE"
    finally:
        ls.close()


def test_a_dead_hall_signal_stops_the_leg_long_before_the_end_stop():
    # the hall stops giving edges while the leg runs out at full speed: the learned speed's
    # travel without an edge faults the board (drives off) within a few mm, far from 457 mm
    rig = _rig(2)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        a = rig.board.actuators[0]
        a._hall = rig.board.hw.gpio(23)  # the sensor's wire is cut: no more edges on pin 21
        x0 = a.x
        for _ in range(200):
            rig.setpoints({1: 340, 2: 100}, dot={1: 0.0, 2: 0.0})
            rig.run(10)
        assert rig.state == "ERROR" and rig.status()["fault"] == "stall"
        assert a.x - x0 < 15.0 and a.x < 440.0
        assert abs(a.v) < 0.5
    finally:
        rig.close()


def test_status_follows_a_learned_speed_change_at_most_once_a_second():
    rig = _rig(6)
    try:
        rig.home()
        assert rig.park()
        topic = "stewart/node/motor1/status"
        t = rig.ls.now_ms
        rig.node.channels[0].est.v_out = rig.node.channels[0].est.v_out * 105 // 100
        rig.run(1100)
        after = rig.on(topic, t)
        assert after, "no status after a 5 % change of a learned speed"
        assert after[-1]["legs"]["1"]["v_out_mm_s"] == rig.node.channels[0].est.v_out / 10
        t = rig.ls.now_ms
        rig.run(3000)  # nothing changed: at most the periodic one (status_ms, 5 s)
        assert len(rig.on(topic, t)) <= 1
    finally:
        rig.close()


def test_a_corrupt_learned_file_is_ignored_with_a_message(tmp_path, capsys):
    path = tmp_path / "learned.json"
    path.write_text("{not json")
    rig = _rig(1, config={"motion": {"v_max_mm_s": 72.1, "learned_file": str(path)}})
    try:
        assert [ch.est.v_out for ch in rig.node.channels] == [721, 721]
        assert "is not JSON: ignored" in capsys.readouterr().out
    finally:
        rig.close()


@pytest.mark.parametrize("late_edges", [True, False])
def test_edges_handled_late_by_a_paused_board_still_count(late_edges, monkeypatch):
    # a board paused 4 ms every 30 ms (a garbage collection, a blocking call: its soft IRQs
    # wait, FACTS B1) while its legs run at 150 mm/s: two edges are handled microseconds
    # apart and the debounce takes the second for bounce; the estimator counts it anyway
    # where the model says the leg crossed that boundary (without: the count falls behind)
    rig = Rig(positions_mm=(20.0, 20.0), params=[dict(WIDE_FAST), dict(WIDE_FAST)])
    try:
        if not late_edges:
            est = type(rig.node.channels[0].est)
            monkeypatch.setattr(est, "_late_edges", lambda self, *a: 0)
        rig.home()
        assert rig.park()
        rig.send("drive")
        world = rig.ls.world
        for target in (300, 60, 300):
            for _ in range(150):
                rig.setpoints({1: target, 2: target})
                rig.run(26)
                world.advance_to(rig.ls.clock.now_us() + 4000, blocked=rig.board.hw)
        assert rig.run(2000, lambda: True)
        rejected = sum(ch.hall.rejected for ch in rig.node.channels)
        worst = max(abs(c - x) for c, x in zip(rig.counts(), rig.true_pulses()))
        assert rejected > 0  # the pauses did make the debounce reject real edges
        if late_edges:
            assert worst <= 1.0
        else:
            assert worst > 1.0
    finally:
        rig.close()


WIDE_FAST = {"v_max_mm_s": 150.0, "retract_ratio": 1.0, "lag_ms": 30.0, "hall_duty": 0.5}


def test_a_return_edge_the_debounce_rejected_is_no_edge_fault():
    # a leg holding on a hall boundary, its speed loop dithering: the hall toggles there and
    # back within the debounce, the return edge is rejected as bounce; the settled level
    # puts the count right, and that is the debounce's doing, not a contradiction
    rig = Rig(positions_mm=(30.0, 50.0))
    try:
        rig.home()
        assert rig.park()
        est = rig.node.channels[0].est
        hall_pin = rig.board.actuators[0]._hall
        scheduler = rig.board.hw.scheduler
        before = est.edge_faults
        level = hall_pin.level()
        for k, to in enumerate((1 - level, level)):
            if k:
                rig.ls.world.advance_to(rig.ls.clock.now_us() + 500)
            hall_pin.drive(to)
            scheduler.run()
        assert rig.node.channels[0].hall.rejected >= 1
        rig.run(200)
        assert abs(rig.counts()[0] - rig.true_pulses()[0]) <= 0.5
        assert est.debounce_fixes == 1 and est.edge_faults == before
    finally:
        rig.close()


def test_reset_clears_the_edge_faults_so_homing_can_start():
    rig = Rig()
    try:
        rig.home()
        assert rig.park()
        est = rig.node.channels[0].est
        est.faults_since_home = rig.node.motion["edge_fault_limit"] + 1  # a hall gone bad
        assert rig.run(500, lambda: rig.state == "ERROR")
        assert rig.node.fault == "hall"
        rig.send("reset")
        rig.home()
        assert rig.state == "IDLE" and rig.node.homed
        assert rig.status()["legs"]["1"]["drift_pulses"] is not None  # a re-home: measured
    finally:
        rig.close()


class _LevelPin:
    """The hall's input for an Estimator driven alone: its level, and the IRQ registered."""

    def __init__(self, level):
        self.level = level
        self.handler = None

    def irq(self, handler, trigger):
        self.handler = handler

    def value(self):
        return self.level


class _Ticks:
    def __init__(self, t):
        self.t = t

    def __call__(self):
        return self.t & (2**30 - 1)


def _lagged_travel(commands, v_mm_s, lag_ms, tick_ms, step_us):
    """An actuator as the board models one (a first-order lag of each tick's command times
    v_mm_s, from rest): its position (milli-pulses from the start) every step_us."""
    a = math.exp(-step_us / 1000 / lag_ms)
    x, v = 0.0, 0.0
    out = [x]
    for c in commands:
        target = c / 10000 * v_mm_s
        for _ in range(tick_ms * 1000 // step_us):
            v = target + (v - target) * a
            x += v * step_us / 1e6 / 1.27 * 1000
            out.append(x)
    return out


def test_a_leg_leaving_a_dither_on_a_boundary_at_full_command_keeps_its_count():
    # the slip of bench/drift.py (leg 5, minute 42): a leg creeping out turns on a hall boundary
    # (a -100 %, +100 % command pair: the speed loop on a position step). Out over the
    # boundary, back 10 ms later, out again 0.05 ms later: the debounce rejects that last edge,
    # and two ticks later the settled level undoes the back edge. By then the leg is a third
    # of a pitch past the boundary; if the estimate restarts at the boundary, the next edge,
    # still inside the turn (signed by the nearer boundary), is counted back, not out: a whole
    # pulse lost, quietly (the parity is right again). The board's model is exact here.
    with runtime.installed():
        from motor.estimator import HALF_MP, Estimator
        from motor.hall import HallCounter
    v_mm_s, lag_ms, tick_ms, step_us = 70.0, 57.5, 10, 10
    creep = 40
    commands = [1500] * creep + [-10000] + [10000] * 31
    travel = _lagged_travel(commands, v_mm_s, lag_ms, tick_ms, step_us)

    # the estimator's grid before homing: half 0 is [-HALF_MP / 2, HALF_MP / 2)
    def half_of(x):
        return math.floor((x + HALF_MP / 2) / HALF_MP)

    # start where the turn's lowest point lies 0.05 mp below a boundary
    per_tick = tick_ms * 1000 // step_us
    after = travel[creep * per_tick :]
    top = next(k for k in range(len(after) - 1) if after[k + 1] < after[k])
    low = after[next(k for k in range(top, len(after) - 1) if after[k + 1] > after[k])]
    start = math.ceil((low + HALF_MP / 2) / HALF_MP) * HALF_MP - HALF_MP / 2 - low - 0.05
    start -= HALF_MP * math.floor((start + HALF_MP / 2) / HALF_MP)  # inside half 0
    x = [start + d for d in travel]
    ticks = _Ticks(1000000)
    t0 = ticks.t
    pin = _LevelPin(1)  # half 0: high
    hall = HallCounter(pin, debounce_us=2000, ticks_us=ticks)
    est = Estimator(hall, {"v_max_mm_s": v_mm_s, "lag_ms": lag_ms})
    half = 0
    worst = 0.0
    for k, c in enumerate(commands):
        for s in range(k * per_tick + 1, (k + 1) * per_tick + 1):
            if half_of(x[s]) != half:
                half = half_of(x[s])
                pin.level = 1 if half % 2 == 0 else 0
                ticks.t = t0 + s * step_us
                hall.on_edge(pin)
        ticks.t = t0 + (k + 1) * per_tick * step_us
        est.update(c, ticks.t, tick_ms)
        if k > creep:
            worst = max(worst, abs(est.position_mp - x[(k + 1) * per_tick]))
    assert hall.rejected == 1 and est.debounce_fixes == 1  # the dither happened as described
    assert est.half == half
    assert worst < HALF_MP
    assert est.edge_faults == 0


def test_a_leg_stopping_on_a_boundary_counts_its_dither_there_and_back():
    # the slip of bench/drift.py (leg 1, minute 29): a leg retracting brakes to a stop on a
    # hall boundary. Its ESCON follows quicker than the board's lag says: the actuator turns
    # and goes back over the boundary by micrometres while the model only touches zero; the
    # command turns in again and the actuator crosses down once more. Near standstill those
    # edges were signed the way the command speeds the model up, as if the leg started from
    # rest: both back edges counted in, a pulse lost, quietly (the parity is right). A leg
    # that crossed a boundary moments ago is turning on it: the nearest boundary signs them.
    with runtime.installed():
        from motor.estimator import HALF_MP, Estimator
        from motor.hall import HallCounter
    v_mm_s, board_lag_ms, lag_ms, tick_ms, step_us = 70.0, 57.5, 40.0, 10, 10
    run_in = 40
    commands = [-3000] * run_in + [3000] * 3 + [-600] * 20
    travel = _lagged_travel(commands, v_mm_s, lag_ms, tick_ms, step_us)
    per_tick = tick_ms * 1000 // step_us
    # the turn's lowest point and the top of the way back; a boundary half way between them
    low = next(k for k in range(run_in * per_tick, len(travel)) if travel[k + 1] > travel[k])
    top = next(k for k in range(low, len(travel)) if travel[k + 1] < travel[k])
    assert 0 < travel[top] - travel[low] < 10  # milli-pulses: micrometres

    # the estimator's grid before homing: half 0 is [-HALF_MP / 2, HALF_MP / 2)
    def half_of(x):
        return math.floor((x + HALF_MP / 2) / HALF_MP)

    start = HALF_MP / 2 - (travel[low] + travel[top]) / 2
    start -= HALF_MP * half_of(start)  # inside half 0
    x = [start + d for d in travel]
    ticks = _Ticks(1000000)
    t0 = ticks.t
    pin = _LevelPin(1)  # half 0: high
    hall = HallCounter(pin, debounce_us=2000, ticks_us=ticks)
    est = Estimator(hall, {"v_max_mm_s": v_mm_s, "lag_ms": board_lag_ms})
    half = 0
    worst = 0.0
    model_top = -math.inf
    turn_edges = 0
    for k, c in enumerate(commands):
        for s in range(k * per_tick + 1, (k + 1) * per_tick + 1):
            if half_of(x[s]) != half:
                half = half_of(x[s])
                pin.level = 1 if half % 2 == 0 else 0
                ticks.t = t0 + s * step_us
                hall.on_edge(pin)
                turn_edges += k >= run_in
        ticks.t = t0 + (k + 1) * per_tick * step_us
        est.update(c, ticks.t, tick_ms)
        if k >= run_in:
            model_top = max(model_top, est.model)
            worst = max(worst, abs(est.position_mp - x[(k + 1) * per_tick]))
    # as described: there and back and there again over one boundary, each edge counted
    # (none debounced), the model never crossing zero
    assert turn_edges == 3 and hall.rejected == 0 and model_top < 0
    assert est.half == half
    assert worst < HALF_MP
    assert est.edge_faults == 0 and est.debounce_fixes == 0


@pytest.mark.parametrize("command", [3000, -3000])
def test_a_leg_standing_after_a_move_is_modelled_standing(command):
    # the slip of bench/calibration.py (seed 5, leg 6): after a move the lag's integer step
    # rounded to nothing a few units short of 0, so a leg standing still was modelled creeping
    # at 0.1 mm/s; in 3 s its estimate had drifted 0.2 mm through its half, and the next
    # edge, signed by the nearer boundary as a turn's are, was counted the wrong way: a pulse
    with runtime.installed():
        from motor.estimator import Estimator
        from motor.hall import HallCounter
    ticks = _Ticks(1000000)
    hall = HallCounter(_LevelPin(1), debounce_us=2000, ticks_us=ticks)
    est = Estimator(hall, {"v_max_mm_s": 70.0, "lag_ms": 57.5})
    at = []
    for c in [command] + [0] * 300:  # a 10 ms nudge, then 3 s of standstill
        ticks.t += 10000
        est.update(c, ticks.t, 10)
        at.append(est.position_mp)
    assert est.model == 0
    assert at[-1] == at[100]  # no dead-reckoned creep while it stands
