"""50-pulse step of one motor board in the lockstep emulator (figures printed, not asserted).

    .venv/bin/python bench/motor_step.py

For this firmware's defaults and for a thesis-like configuration (10 Hz position loop,
P only), side by side, with the emulated actuators at 72.1 mm/s (datasheet) and 112 mm/s
(measured on the prototype); the board is configured with the speed of its actuators. Then
mismatched actuators: board.json says one speed, the actuators run at another, retract
slower, lag differently, and their hall has its own duty and phase (host_emulator.actuator);
the board learns them. The host streams the new set point at 50 Hz, as a controller would.
Reported: time from the step until the position stays within 1 pulse of the target,
overshoot past the target (pulses, from the hall count and from the true actuator position),
the count error |count - true position| at the end (pulses), what the board learned, and the
wall-clock speed of the lockstep emulator (simulated seconds per wall second).
"""

import contextlib
import io
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from support import Rig  # noqa: E402

STEP = 50
CONFIGS = {
    "firmware defaults": {},
    "thesis-like (10 Hz P)": {"gains": {"position_hz": 10, "position": {"p": 5.0}}},
}


MISMATCHED = (  # board.json's v_max_mm_s (None: the firmware's 112), the actuator's own
    (
        72.1,
        {
            "v_max_mm_s": 57.5,
            "retract_ratio": 0.8,
            "lag_ms": 50.0,
            "hall_duty": 0.42,
            "hall_phase": 0.3,
        },
    ),
    (
        72.1,
        {
            "v_max_mm_s": 150.0,
            "retract_ratio": 0.7,
            "lag_ms": 25.0,
            "hall_duty": 0.58,
            "hall_phase": 0.8,
        },
    ),
    (
        None,
        {
            "v_max_mm_s": 72.1,
            "retract_ratio": 1.0,
            "lag_ms": 30.0,
            "hall_duty": 0.5,
            "hall_phase": 0.0,
        },
    ),
    (
        112.0,
        {
            "v_max_mm_s": 72.1,
            "retract_ratio": 0.85,
            "lag_ms": 60.0,
            "hall_duty": 0.45,
            "hall_phase": 0.55,
        },
    ),
)


def step_response(v_max, overrides, p=None, actuator=None):
    with contextlib.redirect_stdout(io.StringIO()):  # the board's console
        return _step_response(v_max, overrides, p, actuator)


def _step_response(v_max, overrides, p=None, actuator=None):
    cfg = {
        "node": "motor1",
        "kind": "motor",
        "legs": [1, 2],
        "mqtt": {"host": "lockstep.bus", "port": 1883},
        "motion": {},
    }
    if v_max is not None:
        cfg["motion"]["v_max_mm_s"] = v_max
    for k, v in overrides.items():
        cfg[k] = v
    if p is not None:
        cfg.setdefault("gains", {}).setdefault("position", {})["p"] = p
    params = [actuator, actuator] if actuator else [dict(v_max_mm_s=v_max)] * 2
    rig = Rig(cfg, positions_mm=(20.0, 20.0), params=params)
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        start = rig.counts()[0]
        target = start + STEP
        t0 = rig.ls.now_ms
        trace = []
        for _ in range(150):  # 3 s at 50 Hz
            rig.setpoints({1: target, 2: target})
            for _ in range(20):
                rig.run(1)
                trace.append(
                    (rig.ls.now_ms - t0, rig.counts()[0], rig.board.actuators[0].position_pulses)
                )
        settled = None
        for t, c, _ in trace:
            if abs(c - target) <= 1:
                if settled is None:
                    settled = t
            else:
                settled = None
        over = max(c for _, c, _ in trace) - target
        over_true = max(x for _, _, x in trace) - target
        err = abs(trace[-1][1] - trace[-1][2])
        est = rig.node.channels[0].est
        return settled, over, over_true, err, (est.v_out / 10, est.v_in / 10, est.lag_ms)
    finally:
        rig.close()


def emulator_speed(seconds=20.0):
    with contextlib.redirect_stdout(io.StringIO()):
        return _emulator_speed(seconds)


def _emulator_speed(seconds):
    rig = Rig(positions_mm=(40.0, 60.0))
    try:
        t = time.perf_counter()
        rig.home()
        rig.park()
        rig.send("drive")
        n = 0
        while rig.ls.now_ms < seconds * 1000:
            rig.setpoints({1: 150 + (n % 100), 2: 150 - (n % 100) / 2})
            rig.run(10)
            n += 1
        wall = time.perf_counter() - t
        return rig.ls.now_ms / 1000 / wall
    finally:
        rig.close()


def main():
    print("# .venv/bin/python bench/motor_step.py")
    print("50-pulse step, set point streamed at 50 Hz (lockstep emulator)")
    print(
        "%-24s %10s %14s %14s %16s %8s"
        % (
            "configuration",
            "v_max mm/s",
            "within 1 p, s",
            "overshoot, p",
            "true overshoot, p",
            "cnt err",
        )
    )
    for v_max in (72.1, 112.0):
        for name, overrides in CONFIGS.items():
            settled, over, over_true, err, _ = step_response(v_max, overrides)
            print(
                "%-24s %10.1f %14s %14d %16.2f %8.2f"
                % (
                    name,
                    v_max,
                    "%.3f" % (settled / 1000) if settled is not None else "never",
                    over,
                    over_true,
                    err,
                )
            )
    print()
    print("mismatched actuators, firmware defaults (board.json: v_max_mm_s only, or nothing)")
    print(
        "%-10s %-34s %14s %14s %16s %8s  %s"
        % (
            "board.json",
            "actuator: out, in mm/s, lag, duty",
            "within 1 p, s",
            "overshoot, p",
            "true overshoot, p",
            "cnt err",
            "learned: out, in mm/s, lag ms",
        )
    )
    for board, a in MISMATCHED:
        settled, over, over_true, err, learned = step_response(board, {}, actuator=a)
        print(
            "%-10s %-34s %14s %14d %16.2f %8.2f  %.1f, %.1f, %d"
            % (
                (
                    "%.1f" % board if board else "default",
                    "%.1f, %.1f, %.0f ms, %.0f %%"
                    % (
                        a["v_max_mm_s"],
                        a["v_max_mm_s"] * a["retract_ratio"],
                        a["lag_ms"],
                        100 * a["hall_duty"],
                    ),
                    "%.3f" % (settled / 1000) if settled is not None else "never",
                    over,
                    over_true,
                    err,
                )
                + learned
            )
        )
    print("lockstep emulator, one motor board: %.0f simulated s per wall s" % emulator_speed())


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scan":
        for v_max in (72.1, 112.0):
            for p in (6, 8, 10, 12, 14, 16, 20):
                print(v_max, p, step_response(v_max, {}, p))
            for p in (2, 3, 4, 5, 6, 8):
                print("thesis", v_max, p, step_response(v_max, CONFIGS["thesis-like (10 Hz P)"], p))
    else:
        main()
