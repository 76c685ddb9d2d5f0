"""50-pulse step of one motor board in the lockstep emulator (figures printed, not asserted).

    .venv/bin/python bench/motor_step.py

For this firmware's defaults and for a thesis-like configuration (10 Hz position loop,
P only), side by side, with the emulated actuators at 72.1 mm/s (datasheet) and 112 mm/s
(measured on the prototype); the board is configured with the speed of its actuators. The
host streams the new set point at 50 Hz, as a controller would. Reported: time from the step
until the position stays within 1 pulse of the target, overshoot past the target (pulses,
from the hall count and from the true actuator position), and the wall-clock speed of the
lockstep emulator (simulated seconds per wall second).
"""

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


def step_response(v_max, overrides, p=None):
    cfg = {"node": "motor1", "kind": "motor", "legs": [1, 2],
           "mqtt": {"host": "lockstep.bus", "port": 1883},
           "motion": {"v_max_mm_s": v_max}}
    for k, v in overrides.items():
        cfg[k] = v
    if p is not None:
        cfg.setdefault("gains", {}).setdefault("position", {})["p"] = p
    rig = Rig(cfg, positions_mm=(20.0, 20.0), v_max_mm_s=v_max)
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
                trace.append((rig.ls.now_ms - t0, rig.counts()[0],
                              rig.board.actuators[0].position_pulses))
        settled = None
        for t, c, _ in trace:
            if abs(c - target) <= 1:
                if settled is None:
                    settled = t
            else:
                settled = None
        over = max(c for _, c, _ in trace) - target
        over_true = max(x for _, _, x in trace) - target
        return settled, over, over_true
    finally:
        rig.close()


def emulator_speed(seconds=20.0):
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
    print("50-pulse step, set point streamed at 50 Hz (lockstep emulator)")
    print("%-24s %10s %14s %14s %16s" % ("configuration", "v_max mm/s", "within 1 p, s",
                                          "overshoot, p", "true overshoot, p"))
    for v_max in (72.1, 112.0):
        for name, overrides in CONFIGS.items():
            settled, over, over_true = step_response(v_max, overrides)
            print("%-24s %10.1f %14s %14d %16.2f" % (
                name, v_max, "%.3f" % (settled / 1000) if settled is not None else "never",
                over, over_true))
    print("lockstep emulator, one motor board: %.0f simulated s per wall s"
          % emulator_speed())


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--scan":
        for v_max in (72.1, 112.0):
            for p in (6, 8, 10, 12, 14, 16, 20):
                print(v_max, p, step_response(v_max, {}, p))
            for p in (2, 3, 4, 5, 6, 8):
                print("thesis", v_max, p, step_response(v_max, CONFIGS["thesis-like (10 Hz P)"], p))
    else:
        main()
