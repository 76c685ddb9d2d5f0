"""How still the platform stays: the whole emulated platform, figures printed, not asserted.

    .venv/bin/python bench/compensation.py [--seconds 20] [--quick] [--wifi boat] [--seed 1]
    .venv/bin/python bench/compensation.py --wifi-rows bad --seed 3 --seconds 10   those only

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
    latency         end to end 0, 20 and 100 ms, fixed (two WiFi hops, IMU -> host -> motor
                    board, each held half of it)
the IMU the BNO055 model with its own fusion of its sensors 0.5 m above the boat's centre
of rotation (--ideal-imu: its fused orientation the truth plus noise, as before;
--lever-arm), and, this project's defaults on both seas over each WiFi profile
(host_emulator/wifi.py, docs/WIFI_PROFILES.md: lab, boat, bad; every board a station of its
own, seed 1) with "realistic" actuators around 72.1 mm/s and the controller's own attitude
(the board in AMG: the chip's fusion would hide the link's effect), and over `--wifi` (boat
by default) actuators that differ from board.json and from each other
(host_emulator.actuator.spread, seed 1): "realistic" around 72.1 mm/s (board.json 72.1), the
same around the full-load 57.5 mm/s, and datasheet actuators (72.1, ideal) with the firmware
at its defaults (board.json without v_max_mm_s: 112). `holds` counts the gaps the controller
held the legs still through in the measured window (board gaps ridden through + IMU gaps;
"!" if the run aborted), `ratio*` is the ratio outside them (each hold from its start to the
end of the ramp after it). `cnt err` is the largest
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
import json
import math
import pathlib
import sys
import time
from concurrent.futures import ProcessPoolExecutor

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from host_emulator import wifi  # noqa: E402
from host_emulator.platform import figures  # noqa: E402
from tools.rig.controller import DEFAULTS  # noqa: E402
from host_emulator.bno055 import LEVER_ARM_M  # noqa: E402  (after the path)
from host_emulator.run import add_imu_arguments  # noqa: E402

CONFIGS = {
    "thesis-like": {
        "controller": {"predict": False, "feed_forward": False, "gains": None},
        "motor_gains": {"position_hz": 10, "position": {"p": 5.0}},
    },
    "this project": {"controller": {}, "motor_gains": None},
}
SEAS = ("sine", "irregular")
# the attitude sources' rows: these seas (the pontoon's and a boat's: swell, underway with a
# 90° turn at 6°/s, its speed on stewart/speed), realistic actuators at 72.1 mm/s, 20 ms
ATTITUDE_SEAS = ("sine", "irregular", "swell", "underway")
ATTITUDES = ("chip", "own")
V_MAX = (72.1, 112.0)
LATENCY_MS = (0, 20, 100)
SEED = 1


def _use_seed(seed):
    """The seed of the seas, the actuators' spread, the link and the build (--seed), in this
    process and in the pool's."""
    global SEED
    SEED = seed


def link_of(link):
    """Platform keyword arguments of a run's link: a fixed end-to-end latency in ms (two
    hops of half of it) or a WiFi profile's name."""
    if isinstance(link, str):
        return {"wifi": link}
    return {"hop_ms": link / 2}


def link_text(link):
    return link if isinstance(link, str) else "%g ms" % link


def outside_holds(rows, holds, cfg):
    """The ratio over the ground-truth rows outside the holds (from each hold's start to the
    end of the ramp after it): how well the platform compensates while it does."""
    ramp = cfg.get("resume_ramp_s", DEFAULTS["resume_ramp_s"])
    spans = [(end - held, end + ramp) for end, held in holds if isinstance(held, (int, float))]
    kept = [r for r in rows if not any(a <= r["t"] <= b for a, b in spans)]
    return figures(kept)["ratio"] if kept else float("nan")


def one_run(args):
    """One configuration in lockstep; returns its row (a dict). link: the end-to-end fixed
    latency (ms) or a WiFi profile (link_of). v_max: board.json's (None: the firmware's
    default); actuators: "ideal" (all at nominal) or "realistic" (around it)."""
    config, sea_name, v_max, link, seconds = args[:5]
    actuators, nominal = args[5:7] if len(args) > 5 else ("ideal", v_max)
    imu = args[7] if len(args) > 7 else {}  # Platform's imu, lever_arm_m
    attitude = args[8] if len(args) > 8 else "chip"  # the controller's attitude source
    from host_emulator.platform import Platform
    from host_emulator.run import make_sea
    from tools.rig.controller import PlatformController

    c = CONFIGS[config]
    cfg = dict(c["controller"], v_max=(v_max or nominal) / 1000.0)
    board_imu = {}
    if attitude == "own":  # the board in AMG, the controller's estimate with the lever arm
        cfg.update(attitude="own", lever_arm=imu.get("lever_arm_m", LEVER_ARM_M))
        board_imu["imu_mode"] = "AMG"
    with contextlib.redirect_stdout(io.StringIO()):  # the boards' consoles
        t0 = time.perf_counter()
        p = Platform(
            make_sea(sea_name, SEED),
            lambda pub, now: PlatformController(pub, now, cfg),
            v_max_mm_s=v_max,
            seed=SEED,
            **link_of(link),
            motor_gains=c["motor_gains"],
            actuators=actuators,
            nominal_mm_s=nominal,
            **imu,
            **board_imu,
            build="designed",  # the control as designed; the build's errors: the rows below
        )
    holds = []  # (end s, held s) of each hold the controller reported
    p.ls.host.subscribe(
        "stewart/controller/error",
        lambda topic, payload: holds.append(
            (p.ls.clock.now_us() / 1e6, (json.loads(payload).get("hold") or {}).get("held_s"))
        ),
    )
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            v0 = p.ls.clock.now_us()
            t1 = time.perf_counter()
            holds0 = p.controller.board_gaps + p.controller.imu_gaps
            p.measure(seconds)
            t2 = time.perf_counter()
            ctl = p.controller
            n_holds = ctl.board_gaps + ctl.imu_gaps - holds0 + (1 if ctl.holding else 0)
            if ctl.holding:  # one still going at the end: from its start on
                since = ctl.gap.since
                now = p.ls.clock.now_us() / 1e6
                holds.append((now + 1e9, now + 1e9 - since))
            wall = t2 - t0
            virtual = p.ls.clock.now_us() / 1e6
            drive_virtual = (p.ls.clock.now_us() - v0) / 1e6
        r = p.report()
        r["learned"] = p.learned()
        r["ratio_outside_holds"] = outside_holds(p.truth.rows, holds, cfg)
    finally:
        p.close()
    r.update(actuators="%s %.1f" % (actuators, nominal), board_v_max=v_max)
    r["count_error"] = max(abs(x[4]) for x in r["learned"])
    r.update(
        config=config,
        attitude=attitude,
        sea=sea_name,
        v_max=nominal,
        link=link,
        holds=n_holds,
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
        told = (None,)
        if level[0] is not None and level[0].top_imu:
            told = CAL.calibrate(SEED, "platform", level[0].top_imu)
        by = {"platform": platform[0], "level": level[0], "level, platform": told[0]}
        cals = {case: by[method] for case, method in CAL.CALIBRATED.items()}
        runs = [
            (SEED, s, c, cals.get(CAL.split_case(c)[0]), seconds, None)
            for s in SEAS
            for c in CAL.CASES
        ]
        CAL.print_table(list(pool.map(CAL.compensate, runs)))


def realtime_row(seconds, imu):
    from tools.dev import brokers
    from tools.dev.demo import run_realtime

    if brokers.find_mosquitto() is None:
        return None
    broker = brokers.start_mosquitto()
    try:
        return run_realtime(
            broker.host,
            broker.port,
            seconds,
            sea="sine",
            seed=SEED,
            ideal_imu=imu.get("imu") == "ideal",
            lever_arm_m=imu.get("lever_arm_m", LEVER_ARM_M),
        )
    finally:
        broker.stop()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured compensation per run")
    ap.add_argument("--quick", action="store_true", help="72.1 mm/s and 20 ms only")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    ap.add_argument(
        "--wifi",
        default=wifi.DEFAULT,
        choices=wifi.NAMES,
        help="the WiFi profile of the spread runs (default %s)" % wifi.DEFAULT,
    )
    ap.add_argument("--no-realtime", action="store_true", help="skip the Mosquitto run")
    ap.add_argument("--seed", type=int, default=SEED, help="seas, spreads, links (default 1)")
    ap.add_argument(
        "--wifi-rows",
        nargs="*",
        choices=wifi.NAMES,
        help="only the rows over these WiFi profiles (none named: all of them)",
    )
    add_imu_arguments(ap)
    args = ap.parse_args(argv)
    _use_seed(args.seed)
    imu = {"imu": "ideal" if args.ideal_imu else "chip", "lever_arm_m": args.lever_arm}
    v_maxes = (72.1,) if args.quick else V_MAX
    latencies = (20,) if args.quick else LATENCY_MS
    runs = [
        (c, s, v, lat, args.seconds, "ideal", v, imu)
        for v in v_maxes
        for lat in latencies
        for s in SEAS
        for c in CONFIGS
    ]
    profile_runs = [
        ("this project", s, 72.1, profile, args.seconds, "realistic", 72.1, imu, "own")
        for profile in args.wifi_rows or wifi.NAMES
        for s in SEAS
    ]
    runs += profile_runs
    runs += [
        ("this project", s, board, args.wifi, args.seconds, act, nominal, imu)
        for board, act, nominal in (
            (72.1, "realistic", 57.5),
            (None, "ideal", 72.1),
        )
        for s in SEAS
    ]
    runs += [
        ("this project", s, 72.1, 20, args.seconds, "realistic", 72.1, imu, att)
        for s in ATTITUDE_SEAS
        for att in ATTITUDES
        if s not in SEAS or att == "own"  # the chip on the pontoon seas: the rows above
    ]
    only = args.wifi_rows is not None
    if only:
        runs = profile_runs
    print(
        "# .venv/bin/python bench/compensation.py%s"
        % (" " + " ".join(argv or sys.argv[1:]) if (argv or sys.argv[1:]) else "")
    )
    print(
        "# lockstep emulator, %g s measured per run after 2 s of settling, seed %d; IMU: %s, "
        "at %s m from the boat's centre of rotation"
        % (
            args.seconds,
            SEED,
            "the truth plus noise (--ideal-imu)"
            if args.ideal_imu
            else "the BNO055 model's own fusion (seeded spread)",
            ",".join("%g" % v for v in args.lever_arm),
        )
    )
    print()
    head = (
        "%-12s %-4s %-9s %-15s %6s %7s | %9s %9s | %9s %9s | %6s | %7s | %7s %7s | %7s | %5s "
        "| %6s | %6s"
        % (
            "config",
            "att",
            "sea",
            "actuators",
            "board",
            "link",
            "boat rms",
            "boat pk",
            "plat rms",
            "plat pk",
            "ratio",
            "leg v",
            "lat p50",
            "lat p99",
            "cnt err",
            "holds",
            "ratio*",
            "speed",
        )
    )
    print(head)
    print("-" * len(head))
    with ProcessPoolExecutor(args.jobs, initializer=_use_seed, initargs=(SEED,)) as pool:
        rows = list(pool.map(one_run, runs))
    for r in rows:
        print(
            "%-12s %-4s %-9s %-15s %6s %7s | %8.3f° %8.3f° | %8.3f° %8.3f° | %6.3f | %7.1f | "
            "%7.1f %7.1f | %7.2f | %5s | %6.3f | %5.1f×"
            % (
                r["config"],
                r["attitude"],
                r["sea"],
                r["actuators"],
                "%.1f" % r["board_v_max"] if r["board_v_max"] else "dflt",
                link_text(r["link"]),
                r["boat_tilt_rms_deg"],
                r["boat_tilt_peak_deg"],
                r["platform_tilt_rms_deg"],
                r["platform_tilt_peak_deg"],
                r["ratio"],
                r["peak_leg_speed_mm_s"],
                r["latency_p50_ms"],
                r["latency_p99_ms"],
                r["count_error"],
                "%d%s" % (r["holds"], "" if r["controller_state"] == "DRIVE" else "!"),
                r["ratio_outside_holds"],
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
        "link: end to end, fixed (ms) or a WiFi profile (docs/WIFI_PROFILES.md); holds: "
        "gaps held still in the window (! aborted); ratio*: outside the holds and their ramps"
    )
    print(
        "att: the attitude the controller compensates: chip (stewart/imu, the BNO055's "
        "fusion, NDOF), own (the project's estimate from stewart/imu/raw, the board in AMG)"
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
    if only:
        return 0
    solo = one_run(("this project", "sine", 72.1, 20, args.seconds, "ideal", 72.1, imu))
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
    r = realtime_row(args.seconds, imu)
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
