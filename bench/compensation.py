"""How still the platform stays: the whole emulated platform, figures printed, not asserted.

    .venv/bin/python bench/compensation.py [--seconds 20] [--quick]

Side by side in one run, in the lockstep emulator (host_emulator/platform.py: three motor
boards and the IMU board running their firmware, the platform controller, ground truth by
forward kinematics of the actuator models), for every combination of
    configuration   thesis-like: the boards' position loop at 10 Hz, P only (p 5/s), the
                    controller without prediction and without feed-forward;
                    this project: the defaults (100 Hz cascade, p 60/s sent at start-up,
                    prediction with the measured lead, set_point_dot feed-forward)
    sea             sine: roll 2°·sin(6t), pitch 2°·sin(6t + 1.1); irregular: seeded
                    JONSWAP sum of the same 12°/s peak rate (host_emulator/sea.py)
    actuators       identical ("ideal", as the board.json says): 72.1 mm/s (datasheet) and
                    112 mm/s (measured), 1.27 mm per hall pulse
    latency         end to end 0, 20 and 100 ms (two WiFi hops, IMU -> host -> motor board)
and, this project's defaults at 20 ms on both seas, actuators that differ from board.json and
from each other (host_emulator.actuator.spread, seed 1): "realistic" around 72.1 mm/s (board.json
72.1), the same around the full-load 57.5 mm/s, and datasheet actuators (72.1, ideal) with the
firmware at its defaults (board.json without v_max_mm_s: 112). `cnt err` is the largest
|count - true position| over the six legs at the end (pulses); the learned speeds against the
emulated ones are listed below the table.
it prints the rms and peak residual tilt of the platform in the world, the compensation ratio
1 − rms(platform tilt)/rms(boat tilt), the peak leg speed used, the latency p50/p99 from the
IMU's read of a sample to the PWM update it causes, and how fast the emulator ran.

Then the platform as built (bench/calibration.py, seed 1, realistic actuators, 20 ms, both seas):
as designed, as built uncalibrated, after `calibrate platform`, after `calibrate level`, with
the trim only: ratio and mean tilt.

Then, in real time over a real Mosquitto (four board processes, the controller over paho;
tools/dev/demo.py's run_realtime): this project's defaults on the sine sea with no added latency,
for the latency p50/p99 through a real broker.
"""

import argparse
import contextlib
import io
import math
import pathlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CONFIGS = {
    "thesis-like": {
        "controller": {"predict": False, "feed_forward": False, "gains": None},
        "motor_gains": {"position_hz": 10, "position": {"p": 5.0}},
    },
    "this project": {"controller": {}, "motor_gains": None},
}
SEAS = ("sine", "irregular")
V_MAX = (72.1, 112.0)
LATENCY_MS = (0, 20, 100)
SEED = 1


def one_run(args):
    """One configuration in lockstep; returns its row (a dict). v_max: board.json's (None:
    the firmware's default); actuators: "ideal" (all at nominal) or "realistic" (around it)."""
    config, sea_name, v_max, latency_ms, seconds = args[:5]
    actuators, nominal = args[5:] if len(args) > 5 else ("ideal", v_max)
    from host_emulator.platform import Platform
    from host_emulator.run import make_sea
    from tools.rig.controller import PlatformController

    c = CONFIGS[config]
    cfg = dict(c["controller"], v_max=(v_max or nominal) / 1000.0)
    with contextlib.redirect_stdout(io.StringIO()):  # the boards' consoles
        t0 = time.perf_counter()
        p = Platform(
            make_sea(sea_name, SEED),
            lambda pub, now: PlatformController(pub, now, cfg),
            v_max_mm_s=v_max,
            hop_ms=latency_ms / 2,
            seed=SEED,
            motor_gains=c["motor_gains"],
            actuators=actuators,
            nominal_mm_s=nominal,
            build="designed",  # the control as designed; the build's errors: the rows below
        )
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            v0 = p.ls.clock.now_us()
            t1 = time.perf_counter()
            p.measure(seconds)
            t2 = time.perf_counter()
            wall = t2 - t0
            virtual = p.ls.clock.now_us() / 1e6
            drive_virtual = (p.ls.clock.now_us() - v0) / 1e6
        r = p.report()
        r["learned"] = p.learned()
    finally:
        p.close()
    r.update(actuators="%s %.1f" % (actuators, nominal), board_v_max=v_max)
    r["count_error"] = max(abs(x[4]) for x in r["learned"])
    r.update(
        config=config,
        sea=sea_name,
        v_max=nominal,
        latency_ms=latency_ms,
        speed=virtual / wall,
        drive_speed=drive_virtual / (t2 - t1),
    )
    return r


def built_rows(seconds, jobs):
    """bench/calibration.py's cases for SEED on both seas, its table printed."""
    sys.path.insert(0, str(ROOT / "bench"))
    import calibration as CAL

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        platform, level = pool.map(CAL.calibrate_pair, [(SEED, "platform"), (SEED, "level")])
        cals = {
            "calibrate platform": platform[0],
            "calibrate level": level[0],
            "level + trim": level[0],
        }
        runs = [(SEED, s, c, cals.get(c), seconds) for s in SEAS for c in CAL.CASES]
        CAL.print_table(list(pool.map(CAL.compensate, runs)))


def realtime_row(seconds):
    from tools.dev import brokers
    from tools.dev.demo import run_realtime

    if brokers.find_mosquitto() is None:
        return None
    broker = brokers.start_mosquitto()
    try:
        return run_realtime(broker.host, broker.port, seconds, sea="sine", seed=SEED)
    finally:
        broker.stop()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured compensation per run")
    ap.add_argument("--quick", action="store_true", help="72.1 mm/s and 20 ms only")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    ap.add_argument("--no-realtime", action="store_true", help="skip the Mosquitto run")
    args = ap.parse_args(argv)
    v_maxes = (72.1,) if args.quick else V_MAX
    latencies = (20,) if args.quick else LATENCY_MS
    runs = [
        (c, s, v, lat, args.seconds)
        for v in v_maxes
        for lat in latencies
        for s in SEAS
        for c in CONFIGS
    ]
    runs += [
        ("this project", s, board, 20, args.seconds, act, nominal)
        for board, act, nominal in (
            (72.1, "realistic", 72.1),
            (72.1, "realistic", 57.5),
            (None, "ideal", 72.1),
        )
        for s in SEAS
    ]
    print(
        "# .venv/bin/python bench/compensation.py%s"
        % (" " + " ".join(argv or sys.argv[1:]) if (argv or sys.argv[1:]) else "")
    )
    print(
        "# lockstep emulator, %g s measured per run after 2 s of settling, seed %d"
        % (args.seconds, SEED)
    )
    print()
    head = "%-12s %-9s %-15s %6s %7s | %9s %9s | %9s %9s | %6s | %7s | %7s %7s | %7s | %6s" % (
        "config",
        "sea",
        "actuators",
        "board",
        "lat ms",
        "boat rms",
        "boat pk",
        "plat rms",
        "plat pk",
        "ratio",
        "leg v",
        "lat p50",
        "lat p99",
        "cnt err",
        "speed",
    )
    print(head)
    print("-" * len(head))
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one_run, runs))
    for r in rows:
        print(
            "%-12s %-9s %-15s %6s %7d | %8.3f° %8.3f° | %8.3f° %8.3f° | %6.3f | %7.1f | "
            "%7.1f %7.1f | %7.2f | %5.1f×"
            % (
                r["config"],
                r["sea"],
                r["actuators"],
                "%.1f" % r["board_v_max"] if r["board_v_max"] else "dflt",
                r["latency_ms"],
                r["boat_tilt_rms_deg"],
                r["boat_tilt_peak_deg"],
                r["platform_tilt_rms_deg"],
                r["platform_tilt_peak_deg"],
                r["ratio"],
                r["peak_leg_speed_mm_s"],
                r["latency_p50_ms"],
                r["latency_p99_ms"],
                r["count_error"],
                r["speed"],
            )
        )
        if r["controller_state"] != "DRIVE" or r["fk_failures"]:
            print("   ! controller %s, FK failures %d" % (r["controller_state"], r["fk_failures"]))
    print()
    print(
        "ratio: 1 - rms(platform tilt)/rms(boat tilt); leg v: peak leg speed used, mm/s; "
        "lat: IMU sample read -> PWM update, ms;"
    )
    print(
        "speed: virtual s per wall s of the whole run (boot, homing, parking, compensation), "
        "%d runs on %d processes" % (len(rows), args.jobs)
    )
    print()
    print(
        "learned speeds at the end of each spread run (mm/s), leg: emulated out/in -> "
        "learned out/in"
    )
    for r in rows:
        if r["actuators"].startswith("realistic") or not r["board_v_max"]:
            print(
                "  %s, %s, board %s: %s"
                % (
                    r["actuators"],
                    r["sea"],
                    r["board_v_max"] or "default",
                    "; ".join(
                        "%d: %.1f/%.1f -> %.1f/%.1f" % (k + 1, a, b, c, d)
                        for k, (a, b, c, d, _) in enumerate(r["learned"])
                    ),
                )
            )
    speeds = [r["speed"] for r in rows]
    print(
        "lockstep emulator, whole platform, %d runs side by side: %.1f× real time (mean; "
        "min %.1f×)" % (args.jobs, sum(speeds) / len(speeds), min(speeds))
    )
    solo = one_run(("this project", "sine", 72.1, 20, args.seconds))
    print(
        "lockstep emulator, whole platform, one run alone (this project, sine, 72.1 mm/s, "
        "20 ms): %.1f× real time while compensating, %.1f× over the whole run"
        % (solo["drive_speed"], solo["speed"])
    )
    print()
    print(
        "# the platform as built (bench/calibration.py), seed %d, %g s per run"
        % (SEED, args.seconds)
    )
    built_rows(args.seconds, args.jobs)
    if args.no_realtime:
        return 0
    print()
    print(
        "# real time over Mosquitto: four board processes, the controller over paho, "
        "this project's defaults, sine sea, 72.1 mm/s, no added latency, %g s" % args.seconds
    )
    r = realtime_row(args.seconds)
    if r is None:
        print("mosquitto is not installed: skipped")
        return 0
    print(
        "ratio %.3f  platform tilt rms %.3f° peak %.3f°  boat rms %.3f°  latency p50 %.1f ms "
        "p99 %.1f ms (%d pairs)  messages %.0f/s"
        % (
            r["ratio"],
            r["platform_tilt_rms_deg"],
            r["platform_tilt_peak_deg"],
            r["boat_tilt_rms_deg"],
            r["latency_p50_ms"],
            r["latency_p99_ms"],
            r.get("latency_pairs", r.get("latency_samples", 0)),
            r.get("messages_per_s", math.nan),
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
