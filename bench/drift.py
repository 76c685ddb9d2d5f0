"""An hour at sea: does the boards' count drift? The whole platform, figures printed, not asserted.

    .venv/bin/python bench/drift.py [--minutes 60] [--every 5] [--ideal] [--wifi boat|lab|bad|fixed]
                                    [--build designed|drawn]

The whole emulated platform in lockstep (host_emulator/platform.py: three motor boards and
the IMU board running their firmware, the platform controller, ground truth by forward
kinematics of the actuator models) compensating the irregular sea (seeded JONSWAP sum,
host_emulator/sea.py) for `--minutes` of simulated time after boot, homing, parking and 2 s
of settling: this project's defaults, board.json 72.1 mm/s (the datasheet), the links a WiFi
profile (`--wifi`, boat by default: host_emulator/wifi.py, docs/WIFI_PROFILES.md; `fixed`: two
10 ms hops, 20 ms end to end, as before the profiles), seed 1; the configuration a rig runs
at sea (bench/compensation.py's rows): the IMU board in AMG, the controller's own attitude
with the IMU's lever arm, the platform as designed (`--build drawn`: as built with the seed's
build errors, uncalibrated: bench/calibration.py's "as built" case). The actuators differ from
board.json and from each other (host_emulator.actuator.REALISTIC, seed 1); `--ideal`: six
identical actuators as board.json says (72.1 mm/s, 30 ms lag), for comparison. `--minutes 2
--every 1` is the quick check.

Every `--every` minutes it prints, for the segment just ended: the gaps the controller held
the legs still through (board gaps ridden through + IMU gaps; the run must not abort on a gap
under 2 s), the compensation ratio
1 - rms(platform tilt)/rms(boat tilt) and the platform's rms tilt; the largest |position
estimate - true position| of any leg, sampled every second of the segment (pulses); and per leg
at the segment's end that error (the board's position estimate, `position_mp`: the count
before rounding to the nearest pulse), the edges that contradicted the model (cumulative,
`edge_faults`), the learned ESCON lag and the learned speeds at full command out/in; the
emulated lags and speeds head their tables.

At the end the controller stops the legs ({"cmd": "stop"} to every motor board), and
{"cmd": "home"} to every motor board re-homes them: each board reports the count it found at
the retracted end stop (`drift_pulses` in its status; firmware/motor/node.py `drift_mp`): the
drift the hall accumulated over the hour. The true position there is 0 (the end stop); where in
its half pitch the stop lies the hall cannot say, so the figure carries a few tenths of a pulse
of its own (the position error just before, from the emulator's truth, is printed beside it). A
board in ERROR (e.g. "hall": more than edge_fault_limit contradicting edges since homing) is
sent {"cmd": "reset"} first. Then the wall time and the emulator's speed (virtual s per wall s).
"""

import argparse
import contextlib
import io
import json
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from host_emulator import wifi  # noqa: E402
from host_emulator.bno055 import LEVER_ARM_M  # noqa: E402
from host_emulator.platform import Platform  # noqa: E402
from host_emulator.run import make_sea  # noqa: E402
from tools.rig.controller import PlatformController  # noqa: E402

SEED = 1
BOARD_MM_S = 72.1  # board.json's motion.v_max_mm_s: the datasheet (SPEC §2)
HOP_MS = 10  # per WiFi hop: 20 ms end to end (IMU -> host -> motor board)
SETTLE_S = 2.0
SAMPLE_MS = 1000  # the position error's sampling within a segment
REHOME_S = 120  # the re-home's time limit (homing from the far end at 0.3 of full speed)
LEGS = range(6)


def leg_channels(p):
    """(board, actuator, channel) for legs 1..6 in order."""
    return [(b, a, ch) for b in p.motor_boards for a, ch in zip(b.actuators, b.node.channels)]


def position_errors(p):
    """Per leg: the board's position estimate minus the true position (pulses)."""
    return [ch.position_mp / 1000 - a.position_pulses for _, a, ch in leg_channels(p)]


def build(ideal, link=wifi.DEFAULT, as_built="designed"):
    # the attitude a rig compensates: the IMU board in AMG, the controller's own estimate
    # with the IMU's lever arm (docs/ATTITUDE.md)
    cfg = {"v_max": BOARD_MM_S / 1000.0, "attitude": "own", "lever_arm": LEVER_ARM_M}
    links = {"hop_ms": HOP_MS} if link == "fixed" else {"wifi": link}
    with contextlib.redirect_stdout(io.StringIO()):  # the boards' consoles
        return Platform(
            make_sea("irregular", SEED),
            lambda pub, now: PlatformController(pub, now, cfg),
            v_max_mm_s=BOARD_MM_S,
            seed=SEED,
            **links,
            actuators="ideal" if ideal else "realistic",
            nominal_mm_s=BOARD_MM_S,
            imu_mode="AMG",
            build=as_built,
        )


def segment(p, seconds):
    """Compensate for `seconds`; the segment's figures (a dict)."""
    p.truth.rows = []  # the report is over this segment only
    holds0 = p.controller.board_gaps + p.controller.imu_gaps
    p.latency.ms = []
    worst = 0.0
    end_us = p.ls.clock.now_us() + int(seconds * 1e6)
    while p.ls.clock.now_us() < end_us:
        p.ls.run(min(SAMPLE_MS, (end_us - p.ls.clock.now_us()) / 1000))
        worst = max([worst] + [abs(e) for e in position_errors(p)])
    r = p.report()
    r["worst_error"] = worst
    r["errors"] = position_errors(p)
    legs = leg_channels(p)
    r["edge_faults"] = [ch.est.edge_faults for _, _, ch in legs]
    r["lag_ms"] = [ch.est.lag16 / 16 for _, _, ch in legs]
    r["speeds"] = [(ch.est.v_out / 10, ch.est.v_in / 10) for _, _, ch in legs]
    r["board_states"] = [b.state for b in p.motor_boards]
    r["holds"] = p.controller.board_gaps + p.controller.imu_gaps - holds0
    return r


def rehome(p):
    """Stop the legs and re-home them; per leg (drift at the end stop, pulses; the position
    error just before homing), and whether every board came back homed and parked."""
    p.controller.stop("drift bench: re-home")
    p.ls.run(500)  # the stop crosses a hop; the legs run down with their lag
    before = position_errors(p)
    faulted = ["%s: %s" % (b.node.name, b.node.fault) for b in p.motor_boards if b.state == "ERROR"]
    for b in p.motor_boards:
        topic = "stewart/node/%s/cmd" % b.node.name
        if b.state == "ERROR":  # home is refused in ERROR: reset first (SPEC §3)
            p.ls.host.publish(topic, json.dumps({"cmd": "reset"}))
            p.ls.run(100)
        p.ls.host.publish(topic, json.dumps({"cmd": "home"}))
    p.ls.run(200)  # the command crosses a hop; homing begins (state START)
    ok = p.ls.run(
        REHOME_S * 1000,
        lambda: all(b.state == "IDLE" and b.node.homed for b in p.motor_boards),
    )
    drift = [None if d is None else d / 1000 for b in p.motor_boards for d in b.node.drift_mp]
    return drift, before, ok, faulted


def fmt_legs(values, spec):
    return " ".join(spec % v for v in values)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated compensation")
    ap.add_argument("--every", type=float, default=5.0, help="minutes per printed segment")
    ap.add_argument("--ideal", action="store_true", help="identical actuators, as board.json says")
    ap.add_argument(
        "--wifi",
        default=wifi.DEFAULT,
        choices=list(wifi.NAMES) + ["fixed"],
        help="the links: a WiFi profile, or fixed 10 ms hops (default %s)" % wifi.DEFAULT,
    )
    ap.add_argument(
        "--build",
        default="designed",
        choices=("designed", "drawn"),
        help="the platform as designed (default) or as built, uncalibrated (drawn)",
    )
    args = ap.parse_args(argv)
    argv_text = " ".join(argv if argv is not None else sys.argv[1:])
    print("# .venv/bin/python bench/drift.py" + (" " + argv_text if argv_text else ""))
    print(
        "# lockstep emulator, whole platform, irregular sea, board.json %.1f mm/s, %s, seed %d, "
        "%s actuators, the platform %s; the IMU in AMG, the controller's own attitude"
        % (
            BOARD_MM_S,
            "%d ms end to end" % (2 * HOP_MS) if args.wifi == "fixed" else "WiFi " + args.wifi,
            SEED,
            "ideal" if args.ideal else "realistic",
            "as designed" if args.build == "designed" else "as built (uncalibrated)",
        )
    )
    t0 = time.perf_counter()
    p = build(args.ideal, args.wifi, args.build)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            p.ls.run(SETTLE_S * 1000)
        p.truth.recording = p.latency.recording = True
        legs = leg_channels(p)
        emulated_lag = [a.lag_s * 1000 for _, a, _ in legs]
        emulated_speed = [(a.v_max_mm_s, a.v_max_mm_s * a.retract_ratio) for _, a, _ in legs]
        print()
        head = "%6s | %5s | %6s %8s | %7s | %-47s | %s" % (
            "min",
            "holds",
            "ratio",
            "plat rms",
            "max err",
            "position error at the end, leg 1..6 (pulses)",
            "edge faults, cumulative",
        )
        print(head)
        print("-" * len(head))
        rows = []
        done = 0.0
        while done < args.minutes - 1e-9:
            step = min(args.every, args.minutes - done)
            with contextlib.redirect_stdout(io.StringIO()):
                r = segment(p, step * 60)
            done += step
            r["minute"] = done
            rows.append(r)
            print(
                "%6g | %5d | %6.3f %7.3f° | %7.2f | %-47s | %s%s"
                % (
                    done,
                    r["holds"],
                    r["ratio"],
                    r["platform_tilt_rms_deg"],
                    r["worst_error"],
                    fmt_legs(r["errors"], "%+7.2f"),
                    fmt_legs(r["edge_faults"], "%d"),
                    ""
                    if r["controller_state"] == "DRIVE" and r["fk_failures"] == 0
                    else "  ! controller %s, boards %s, FK failures %d"
                    % (r["controller_state"], r["board_states"], r["fk_failures"]),
                ),
                flush=True,
            )
        print()
        print("learned ESCON lag (ms), leg 1..6; emulated: %s" % fmt_legs(emulated_lag, "%5.1f"))
        for r in rows:
            print("%6g | %s" % (r["minute"], fmt_legs(r["lag_ms"], "%5.1f")))
        print()
        print(
            "learned speeds at full command out/in (mm/s), leg 1..6; emulated: %s"
            % "  ".join("%.1f/%.1f" % s for s in emulated_speed)
        )
        for r in rows:
            print("%6g | %s" % (r["minute"], "  ".join("%.1f/%.1f" % s for s in r["speeds"])))
        with contextlib.redirect_stdout(io.StringIO()):
            drift, before, ok, faulted = rehome(p)
        print()
        print(
            're-home after %g min (the controller stopped, then {"cmd": "home"} to every '
            "motor board)%s" % (done, "" if ok else ": NOT every board homed and parked")
        )
        if faulted:
            print("  in ERROR before (reset first): %s" % "; ".join(faulted))
        print("  position error at standstill before: %s" % fmt_legs(before, "%+7.2f"))
        print(
            "  drift_pulses (count at the end stop): %s"
            % " ".join("   None" if d is None else "%+7.2f" % d for d in drift)
        )
        print(
            "  edge faults after the re-home:        %s"
            % fmt_legs([ch.est.edge_faults for _, _, ch in legs], "%7d")
        )
        wall = time.perf_counter() - t0
        virtual = p.ls.clock.now_us() / 1e6
    finally:
        p.close()
    print()
    print(
        "wall %.0f s for %.0f virtual s (boot, homing, parking, %g min of compensation, "
        "re-home): %.1f× real time" % (wall, virtual, done, virtual / wall)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
