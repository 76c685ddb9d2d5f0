"""The platform as built and its calibration: figures printed, not asserted
(docs/CALIBRATION.md).

    .venv/bin/python bench/calibration.py [--seeds 1 2 3 4 5] [--seconds 20] [--quick]

For each seed, in the lockstep emulator (host_emulator/platform.py, realistic actuators,
20 ms end to end), the platform built with that seed's errors (host_emulator/build.py):
  1. `calibrate platform` on a still boat at the dock (1° roll, -0.5° pitch, heading 30°),
     with the top IMU: the time it takes, its fit, what it recovered against what was drawn;
  2. `calibrate level`: an operator with a spirit level on the top plate (it reads the plate's
     tilt in the plate's frame to RESOLUTION_DEG) jogs the platform level and confirms;
  3. on each sea (sine, irregular), `seconds` of compensation measured after the start:
     as designed (no build errors), as built uncalibrated, after calibrate platform, after
     calibrate level, with the trim only (a top IMU, no calibration; the trim given
     TRIM_WARMUP_S to settle first), and after calibrate level with the trim (which then
     refers to the plate: the level calibration found the top IMU's tilt on it): the
     compensation ratio and the platform's mean tilt from level (ground truth), and the top
     IMU's own (what is mounted with it);
  4. the cases with a top IMU again with the base IMU's mounting yaw estimated at sea
     ("<case> + yaw": tools/rig/controller/mount_yaw.py, the top IMU board in AMG for its raw
     rates, the estimate given TRIM_WARMUP_S to settle first), the yaw it reached against
     the drawn one in the notes.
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

from host_emulator.bno055 import LEVER_ARM_M  # noqa: E402

DEG = math.pi / 180
DOCK = (1.0, -0.5, 30.0)  # the boat at the dock: roll, pitch, heading (°)
RESOLUTION_DEG = 0.01  # the spirit level (about 0.2 mm/m)
ACCEPT_DEG = 0.03  # the operator accepts this: the legs stand at whole pulses (~0.135° each)
MAX_JOGS = 20  # ... and after this many jogs takes what it has
TRIM_WARMUP_S = 120.0  # the trim's time constant is 30 s
SEAS = ("sine", "irregular")
LATENCY_MS = 20
CASES = (
    "as designed",
    "as built",
    "calibrate platform",
    "calibrate level",
    "level, platform",
    "trim only",
    "level + trim",
)
YAW = " + yaw"  # the case with the mounting yaw's estimate (mount_yaw.py)
YAW_CASES = ("calibrate level", "level, platform", "trim only", "level + trim")
CASES += tuple(c + YAW for c in YAW_CASES)
CALIBRATED = {  # case -> the calibration it runs with
    "calibrate platform": "platform",
    "calibrate level": "level",
    "level, platform": "level, platform",
    "level + trim": "level",
}


def _platform(build, seed, motion, make, top, imu_mode="NDOF", top_mode="NDOF"):
    from host_emulator.platform import Platform

    with contextlib.redirect_stdout(io.StringIO()):
        return Platform(
            motion,
            make,
            seed=seed,
            build=build,
            top_imu=top,
            hop_ms=LATENCY_MS / 2,
            imu_mode=imu_mode,
            top_imu_mode=top_mode,
        )


def _controller(holder, cfg, calibration=None, procedure=None):
    from tools.rig.controller import PlatformController

    def make(pub, now):
        ctl = PlatformController(pub, now, cfg, log=lambda s: None)
        ctl.procedure = procedure
        if calibration is not None:
            ctl.use_calibration(calibration)
        holder.append(ctl)
        return ctl

    return make


class SpiritLevel:
    """The operator of calibrate level: reads the top plate's tilt in its own frame (ground
    truth, to RESOLUTION_DEG) once a second and jogs the platform against it; confirms when
    it reads within ACCEPT_DEG (or after MAX_JOGS jogs)."""

    def __init__(self, p, procedure):
        from host_emulator.mounted import PlatformPose

        self.p, self.procedure = p, procedure
        self.pose = PlatformPose(p.build, [a for b in p.motor_boards for a in b.actuators])
        self.next_s = 6.0  # after the ramp in
        self.jogs = 0
        self.last_read = None

    def __call__(self, now_us):
        from tools.geometry import kinematics as K
        from tools.rig.controller.calibrate import level_tilt

        t = now_us / 1e6
        if self.procedure.confirmed_at is not None or t < self.next_s or self.procedure.t0 is None:
            return
        self.next_s = t + 1.0
        pose = self.pose(t)
        boat = self.p.sea.state(t).matrix()
        boat9 = boat[0] + boat[1] + boat[2]
        plate = K.mat_mul(boat9, K.rot_xyz(pose[3], pose[4], pose[5]))
        roll, pitch = level_tilt(K.mat_vec(K.transpose(plate), (0.0, 0.0, 1.0)))
        q = RESOLUTION_DEG * DEG
        read = (round(roll / q) * q, round(pitch / q) * q)
        self.last_read = read
        if math.hypot(*read) <= ACCEPT_DEG * DEG or self.jogs >= MAX_JOGS:
            self.procedure.confirm()
        else:  # tilt against what it reads
            self.jogs += 1
            self.procedure.jog(-read[0], -read[1])

    def next_us(self):
        return int(self.next_s * 1e6)


def calibrate(seed, method, top_on_plate=None):
    """(Calibration, report, virtual seconds the procedure took) for the seed's build;
    top_on_plate: the top IMU's mounting on the plate calibrate platform is told (a level
    calibration's)."""
    from host_emulator import sea
    from host_emulator.build import Build
    from tools.rig.controller.calibrate import LevelCalibration, PlatformCalibration

    build = Build.draw(seed)
    holder = []
    proc = LevelCalibration()
    if method == "platform":
        proc = PlatformCalibration(top_on_plate=top_on_plate)
    top = True  # level: with a top IMU it also finds that IMU's tilt on the plate
    cfg = {"top_imu": "imu2", "trim": False}
    p = _platform(build, seed, sea.Still(*DOCK), _controller(holder, cfg, procedure=proc), top)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            operator = SpiritLevel(p, proc) if method == "level" else None
            if operator is not None:
                p.ls.hooks.append(operator)
            p.start()
            t0 = p.ls.clock.now_us()
            p.ls.run(300_000, lambda: holder[0].done)
            took = (p.ls.clock.now_us() - t0) / 1e6
    finally:
        p.close()
    ctl = holder[0]
    if ctl.procedure_result is None:  # reported, and its rows left out
        return None, {"error": "%s: %s" % (ctl.state, ctl.reason)}, took
    cal, report = ctl.procedure_result
    if operator is not None:
        report["jogs"] = operator.jogs
        report["last_read_deg"] = [round(math.degrees(v), 3) for v in operator.last_read]
    return cal, report, took


def compensate(args):
    """One measured run: (seed, sea, case, calibration or None, seconds) -> figures."""
    seed, sea_name, case, cal, seconds, settle_s = args
    from host_emulator.build import Build
    from host_emulator.run import make_sea

    base, yaw = split_case(case)
    build = Build.designed() if base == "as designed" else Build.draw(seed)
    trim = base in ("trim only", "level + trim")
    top = trim or yaw or base in ("calibrate platform", "level, platform")
    cfg = {"top_imu": "imu2", "trim": trim, "mount_yaw": yaw} if top else {}
    # compensating the attitude a rig compensates: the base IMU board in AMG, the controller's
    # own estimate with the lever arm (docs/ATTITUDE.md); the calibrations ran in NDOF
    cfg.update(attitude="own", lever_arm=LEVER_ARM_M)
    holder = []
    t0 = time.perf_counter()
    motion = make_sea(sea_name, seed)
    top_mode = "AMG" if yaw else "NDOF"  # the estimate needs its raw rates (FACTS A8)
    make = _controller(holder, cfg, cal)
    p = _platform(build, seed, motion, make, top, imu_mode="AMG", top_mode=top_mode)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            p.start()
            if settle_s is None:
                settle_s = TRIM_WARMUP_S if trim or yaw else 2.0
            p.measure(seconds, settle_s=settle_s)
        r = p.report()
        r.update(frame_figures(p.truth.rows, p.build.mounting_matrix("top")))
        ctl = holder[0] if holder else None
        if ctl is not None and ctl.trim is not None:
            r["trim"] = ctl.trim.report(ctl.residual, ctl.now())
        if ctl is not None and ctl.mount_yaw is not None and yaw:
            r["mount_yaw"] = ctl.mount_yaw.report(ctl.residual.force_fresh(ctl.now()))
            r["drawn_yaw_deg"] = math.degrees(build.base_imu[2])
    finally:
        p.close()
    r.update(seed=seed, sea=sea_name, case=case, wall_s=time.perf_counter() - t0)
    return r


def split_case(case):
    """(the case without the yaw estimate, whether it has it)."""
    if case.endswith(YAW):
        return case[: -len(YAW)], True
    return case, False


def _z_axis(roll_deg, pitch_deg, mounting=None):
    """The z axis, in the heading's frame, of a frame at ZYX (roll, pitch) (degrees) times
    `mounting` (row-major 9-tuple; None: the frame itself)."""
    from tools.geometry import kinematics as K

    r = K.rot_zyx(roll_deg * DEG, pitch_deg * DEG, 0.0)
    if mounting is not None:
        r = K.mat_mul(r, mounting)
    return (r[2], r[5], r[8])


def frame_figures(rows, top_mounting):
    """Per frame, the plate's and the top IMU's (the plate times its mounting): the ratio
    1 - rms(tilt)/rms(boat tilt) and the static tilt, the tilt of the mean z axis over the
    run (what the frame stands off level on average; °). The plate's ratio is
    platform.figures'."""
    out = {}
    boat = math.sqrt(sum(x["boat_tilt"] ** 2 for x in rows) / len(rows))
    for name, m in (("plate", None), ("top", top_mounting)):
        zs = [_z_axis(x["plat_roll"], x["plat_pitch"], m) for x in rows]
        tilts = [math.acos(min(1.0, z[2])) / DEG for z in zs]
        mean = [sum(z[k] for z in zs) / len(zs) for k in range(3)]
        out[name + "_ratio"] = 1 - math.sqrt(sum(t * t for t in tilts) / len(tilts)) / boat
        out[name + "_static_deg"] = math.atan2(math.hypot(mean[0], mean[1]), mean[2]) / DEG
        out[name + "_mean_abs_deg"] = sum(tilts) / len(tilts)
    return out


def recovered_lines(seed, build, cals, key=None):
    """Lines: the drawn errors, what each calibration of `cals` ({(key, method): (cal,
    report, took)}) found against them."""
    key = seed if key is None else key
    none = (None, {}, 0.0)
    cal_p, rep_p, took_p = cals.get((key, "platform"), none)
    cal_l, rep_l, took_l = cals.get((key, "level"), none)
    cal_t, rep_t, took_t = cals.get((key, "level, platform"), none)
    d = build.as_dict(3)
    head = "seed %d: drawn base IMU %+.3f %+.3f %+.3f°, top IMU %+.3f %+.3f %+.3f°, legs %s mm" % (
        seed,
        *d["base_imu_deg"],
        *d["top_imu_deg"],
        " ".join("%+.2f" % v for v in d["leg_mm"]),
    )
    lines = [head]
    for name, rep in (("platform", rep_p), ("level", rep_l), ("level, platform", rep_t)):
        if "error" in rep:
            lines.append("  calibrate %s FAILED: %s" % (name, rep["error"]))
    lines += _platform_lines(build, cal_p, rep_p, took_p)
    lines += _level_lines(build, cal_l, rep_l, took_l)
    if cal_t is not None:
        lines.append(
            "  calibrate platform told the top IMU's mounting (%.0f s, fit %.4f° rms): plate "
            "correction %+.3f %+.3f° (levels the plate)"
            % (took_t, rep_t["residual_rms_deg"], *[math.degrees(v) for v in cal_t.plate])
        )
    return lines


def top_through_plate(build):
    """N = E·M_top at home, the truth calibrate platform fits: the plate's own rotation off
    the design's at home (the build's joints and legs) times the top IMU's mounting."""
    from tools.geometry import kinematics as K

    x_mm = [(v - K.L_ZERO) * 1000 for v in K.leg_lengths(K.HOME)]
    real, _ = build.forward(build.lengths(x_mm), K.HOME)
    e = K.mat_mul(K.transpose(K.rot_xyz(*K.HOME[3:])), K.rot_xyz(*real[3:]))
    return K.mat_mul(e, build.mounting_matrix("top"))


def _axis_angle_deg(a, b):
    """The angle (°) between the z axes of two rotations (row-major 9-tuples)."""
    c = a[2] * b[2] + a[5] * b[5] + a[8] * b[8]
    return math.degrees(math.acos(min(1.0, c)))


def _platform_lines(build, cal, rep, took):
    from tools.geometry import kinematics as K

    if cal is None:
        return []
    n_true, n_found = top_through_plate(build), K.rot_zyx(*cal.top_imu)
    sd = rep["separation_sd"]
    drawn = [math.degrees(v) for v in build.base_imu[:2]]
    found = [math.degrees(v) for v in cal.base_imu[:2]]
    return [
        "  calibrate platform (%.0f s, fit %.4f° rms): the top IMU through the plate (what it "
        "levels) %+.3f %+.3f %+.3f°, its z axis %.3f° from the truth's, its yaw %+.3f° off"
        % (
            took,
            rep["residual_rms_deg"],
            *[math.degrees(v) for v in cal.top_imu],
            _axis_angle_deg(n_true, n_found),
            math.degrees(K.zyx_from_matrix(n_found)[2] - K.zyx_from_matrix(n_true)[2]),
        ),
        "    not told apart: the base IMU %+.3f %+.3f° (drawn %+.3f %+.3f°; sd %.2f°), the top "
        "IMU on the plate (sd %.2f°), the leg offsets (sd %.2f mm against the build's %.2f)"
        % (
            *found,
            *drawn,
            max(sd["base_vertical_deg"]),
            max(sd["top_imu_on_plate_deg"]),
            max(sd["leg_offsets_mm"]),
            sd["leg_prior_mm"],
        ),
    ]


def _level_lines(build, cal, rep, took):
    from tools.geometry import kinematics as K

    if cal is None:
        return []
    d = [math.degrees(v) for v in build.base_imu[:2]]
    found = [math.degrees(v) for v in cal.base_imu[:2]]
    line = (
        "  calibrate level (%.0f s, %d jogs, the spirit level last read %+.2f %+.2f°): base IMU "
        "%+.3f %+.3f° (against the drawn: %+.3f %+.3f°, the plate's own tilt in it)"
        % (took, rep["jogs"], *rep["last_read_deg"], *found, found[0] - d[0], found[1] - d[1])
    )
    lines = [line]
    if cal.top_imu is not None:
        m_true, m_found = build.mounting_matrix("top"), K.rot_zyx(*cal.top_imu)
        lines.append(
            "    the top IMU on the plate %+.3f %+.3f° (drawn %+.3f %+.3f %+.3f°): the plate's "
            "z axis in its frame %.3f° from the drawn's"
            % (
                *[math.degrees(v) for v in cal.top_imu[:2]],
                *[math.degrees(v) for v in build.top_imu],
                _axis_angle_deg(K.transpose(m_true), K.transpose(m_found)),
            )
        )
    return lines


def main(argv=None):
    from host_emulator.build import Build

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured compensation per run")
    ap.add_argument("--quick", action="store_true", help="seed 1, the sine sea, 10 s")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    ap.add_argument(
        "--settle",
        type=float,
        help="s of compensation before each measured run (default: TRIM_WARMUP_S with the "
        "trim or the yaw estimate, else 2): the same for all to compare cases on the same "
        "stretch of sea",
    )
    ap.add_argument(
        "--cases", nargs="+", choices=CASES, metavar="CASE", help="only these (default: all)"
    )
    args = ap.parse_args(argv)
    seeds, seas = (args.seeds, SEAS) if not args.quick else ([1], ("sine",))
    seconds = 10.0 if args.quick else args.seconds
    print(
        "# .venv/bin/python bench/calibration.py%s"
        % (" " + " ".join(argv or sys.argv[1:]) if (argv or sys.argv[1:]) else "")
    )
    print(
        "# lockstep emulator, realistic actuators, %d ms end to end, %g s measured per run"
        % (LATENCY_MS, seconds)
    )
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        pairs = [(s, m) for s in seeds for m in ("platform", "level")]
        cals = dict(zip(pairs, pool.map(calibrate_pair, pairs)))
        # calibrate platform told the top IMU's mounting on the plate by calibrate level
        told = [(s, "platform", cals[(s, "level")][0]) for s in seeds]
        told = [(s, m, c.top_imu) for s, m, c in told if c is not None and c.top_imu]
        for (s, _, _), got in zip(told, pool.map(calibrate_pair, told)):
            cals[(s, "level, platform")] = got
        for s in seeds:
            for line in recovered_lines(s, Build.draw(s), cals, s):
                print(line)
        runs = []
        for s in seeds:
            for sea_name in seas:
                for case in CASES:
                    if args.cases and case not in args.cases:
                        continue
                    cal, method = None, CALIBRATED.get(split_case(case)[0])
                    if method is not None:
                        cal = cals.get((s, method), (None,))[0]
                        if cal is None:
                            continue  # that calibration failed (reported above)
                    runs.append((s, sea_name, case, cal, seconds, args.settle))
        rows = list(pool.map(compensate, runs))
    print()
    print_table(rows)
    return 0


def calibrate_pair(a):
    """calibrate(seed, method[, top_on_plate]) of a tuple (ProcessPoolExecutor.map)."""
    return calibrate(*a)


def print_table(rows):
    head = "%-4s %-9s %-25s | %-16s | %-16s | %s" % ("", "", "", "plate", "top IMU's frame", "")
    cols = "%-4s %-9s %-25s | %6s %9s | %6s %9s | %s" % (
        "seed",
        "sea",
        "case",
        "ratio",
        "static",
        "ratio",
        "static",
        "notes",
    )
    print(head)
    print(cols)
    print("-" * len(cols))
    for r in rows:
        note = ""
        if r.get("trim"):
            t = r["trim"]
            note = "trim %+.3f %+.3f°%s" % (
                t["roll_deg"],
                t["pitch_deg"],
                ", frozen: %s" % t["frozen"] if t["frozen"] else "",
            )
        if r.get("mount_yaw"):
            y = r["mount_yaw"]
            note += "%syaw %+.2f° (drawn %+.2f°, fit %s)%s" % (
                "; " if note else "",
                y["yaw_deg"],
                r["drawn_yaw_deg"],
                "-" if y["fit_deg"] is None else "%+.2f°" % y["fit_deg"],
                ", frozen: %s" % y["frozen"] if y["frozen"] else "",
            )
        if r["controller_state"] != "DRIVE":
            note += " ! controller %s" % r["controller_state"]
        print(
            "%-4d %-9s %-25s | %6.3f %8.3f° | %6.3f %8.3f° | %s"
            % (
                r["seed"],
                r["sea"],
                r["case"],
                r["plate_ratio"],
                r["plate_static_deg"],
                r["top_ratio"],
                r["top_static_deg"],
                note,
            )
        )
    print()
    print(
        "ratio: 1 - rms(tilt)/rms(boat tilt); static: the tilt of the mean z axis over the run "
        "(what the frame stands off level on average), ground truth; plate: the top plate, "
        "the sensor head's mounting face; top IMU's frame: the plate times the top IMU "
        "board's mounting (docs/CALIBRATION.md: which one must be level)"
    )
    for case in CASES:
        got = [r for r in rows if r["case"] == case]
        if got:
            print(
                "  %-25s plate ratio %.3f .. %.3f, static %.3f .. %.3f°; top IMU's ratio "
                "%.3f .. %.3f, static %.3f .. %.3f°"
                % (
                    case,
                    *_span(got, "plate_ratio"),
                    *_span(got, "plate_static_deg"),
                    *_span(got, "top_ratio"),
                    *_span(got, "top_static_deg"),
                )
            )


def _span(rows, key):
    return min(r[key] for r in rows), max(r[key] for r in rows)


if __name__ == "__main__":
    sys.exit(main())
