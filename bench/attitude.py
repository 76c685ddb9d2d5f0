"""How well the attitude the platform compensates knows the boat's: its error against the truth,
figures printed, not asserted.

    .venv/bin/python bench/attitude.py [--seconds 60] [--seeds 1,2,3] [--quick]

Per sea, lever arm and chip seed, the BNO055 model driven directly (no bus, no board:
host_emulator/bno055/stream.py configures it as the IMU board does, the thesis' offsets and
the estimator's mode, then reads a sample every 10 ms) on
    sea        pontoon sine (the thesis profile: roll 2°·sin(6t), pitch 2°·sin(6t + 1.1)),
               pontoon irregular (seeded JONSWAP, the same 12°/s peak rate), swell (periods
               3–8 s, ±5°), underway (the sine sea at 2 m/s, turning 90° at 6°/s from 5 s
               and back 30 s later: host_emulator/underway.py)
    lever arm  the IMU 0, 0.5 and 1 m above the boat's centre of rotation
    seed       the chip's fusion parameters, a seeded spread (host_emulator/bno055/fusion.py,
               docs/FACTS.md A7); the seas' own seed is fixed (1)
the error of each attitude estimate against the sea's truth at the sample's time, after the
first `--settle` seconds (the filters' start): roll and pitch together (rms and peak, degrees)
and yaw (rms and peak, degrees; relative modes: against the yaw at the start).

Estimates (ESTIMATORS, name -> Estimator): "chip", the chip's own fusion (its quaternion,
QUA, in NDOF); "own", the project's estimate (tools/rig/controller/attitude.py, as the
controller runs it with `attitude: own`) from the chip in AMG (rates no fusion holds at
zero, FACTS A8), the thesis' offsets taken off as the IMU board does (AMG's data are
uncompensated, DS 3.6), the lever arm and, underway, the boat's speed. Another estimate is
a function estimate(samples, lever_arm_m, speed) -> [(roll, pitch, yaw), ...] (rad, one per
sample; samples: host_emulator.bno055.stream.Sample, what the IMU board reads of the chip;
lever_arm_m: the site's; speed: the boat's speed through the water at t, speed(t) -> m/s,
as a speed topic would give it, or None on a pontoon) with the operating mode it needs the
chip in: `ESTIMATORS["name"] = Estimator(f, mode=...)`, or
`--estimator name=package.module:function[@MODE]`.
"""

import argparse
import importlib
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from host_emulator import sea as S  # noqa: E402  (after the path)
from host_emulator.bno055 import BNO055, NDOF, registers  # noqa: E402
from host_emulator.bno055.stream import direct_clock, read_stream  # noqa: E402
from host_emulator.run import make_sea  # noqa: E402

SEAS = ("sine", "irregular", "swell", "underway")
LEVER_ARMS_M = (0.0, 0.5, 1.0)
SEEDS = (1, 2, 3)
SEA_SEED = 1


class Estimator:
    """An attitude estimate: estimate(samples, lever_arm_m, speed) -> [(roll, pitch, yaw)]
    (rad, one per sample), from the chip in `mode` (an OPR_MODE value)."""

    def __init__(self, estimate, mode=NDOF):
        self.estimate = estimate
        self.mode = mode


def chip_attitude(samples, lever_arm_m=None, speed=None):
    """The chip's own fusion: its quaternion as it reports it."""
    return [S.euler_from_quat(s.q) for s in samples]


def own_attitude(samples, lever_arm_m=None, speed=None):
    """The project's estimate (AttitudeEstimator with its defaults, the site's lever arm),
    fed what the IMU board publishes on stewart/imu/raw: the samples less the offsets the
    board takes off in AMG (the thesis' offsets, placement P1), and the speed a GNSS bridge
    would publish on stewart/speed (10 Hz)."""
    from tools.rig.controller.attitude import AttitudeEstimator

    acc_off = [v / registers.ACC_LSB_PER_MS2 for v in registers.THESIS_ACC_OFFSETS]
    gyr_off = [math.radians(v / registers.GYR_LSB_PER_DPS) for v in registers.THESIS_GYR_OFFSETS]
    est = AttitudeEstimator({"lever_arm": lever_arm_m or (0.0, 0.0, 0.0)})
    out = []
    next_speed = None
    for s in samples:
        if speed is not None and (next_speed is None or s.t >= next_speed):
            est.set_speed(s.t, speed(s.t))
            next_speed = s.t + SPEED_PERIOD_S
        q = est.update(
            tuple(s.gyr[i] - gyr_off[i] for i in range(3)),
            tuple(s.acc[i] - acc_off[i] for i in range(3)),
            s.t,
        )
        out.append(S.euler_from_quat(q))
    return out


SPEED_PERIOD_S = 0.1  # a GNSS receiver's 10 Hz
ESTIMATORS = {"chip": Estimator(chip_attitude), "own": Estimator(own_attitude, mode=registers.AMG)}


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def errors(samples, attitude, truth, settle_s, relative_yaw):
    """(roll/pitch rms, peak, yaw rms, peak), degrees, over the samples after settle_s."""
    t0 = samples[0].t
    yaw0 = None
    rp, yw = [], []
    for s, (r, p, y) in zip(samples, attitude):
        st = truth.state(s.t)
        if relative_yaw and yaw0 is None:
            yaw0 = _wrap(y - st.yaw)  # the estimate's heading at the start is its zero
        if s.t - t0 < settle_s:
            continue
        rp += [math.degrees(_wrap(r - st.roll)), math.degrees(_wrap(p - st.pitch))]
        yw.append(math.degrees(_wrap(y - st.yaw - (yaw0 or 0.0))))

    def rms(xs):
        return math.sqrt(sum(x * x for x in xs) / len(xs))

    return rms(rp), max(abs(x) for x in rp), rms(yw), max(abs(x) for x in yw)


def speed_of(motion):
    """speed(t) -> m/s for a boat underway (what a GNSS speed topic says), None else."""
    at = getattr(motion, "speed_at", None)
    return (lambda t: at(t)[0]) if at else None


def one_row(sea_name, lever, seed, seconds, settle_s, estimators):
    motion = make_sea(sea_name, SEA_SEED)
    arm = (0.0, 0.0, lever)
    row = {"sea": sea_name, "lever": lever, "seed": seed}
    streams = {}
    t0 = time.perf_counter()
    for name, est in estimators.items():
        if est.mode not in streams:
            with direct_clock():
                chip = BNO055(motion, booted=True, seed=seed, lever_arm_m=arm)
                streams[est.mode] = read_stream(chip, settle_s + seconds, mode=est.mode)
                row["params"] = chip.fusion_params
        samples = streams[est.mode]
        attitude = est.estimate(samples, lever_arm_m=arm, speed=speed_of(motion))
        relative = est.mode not in registers.ABSOLUTE
        row[name] = errors(samples, attitude, motion, settle_s, relative)
    row["wall_s"] = time.perf_counter() - t0
    return row


def parse_estimator(text):
    """NAME=package.module:function[@MODE] -> (NAME, Estimator)."""
    name, _, target = text.partition("=")
    target, _, mode = target.partition("@")
    module, _, func = target.partition(":")
    if not (name and module and func):
        raise argparse.ArgumentTypeError("NAME=package.module:function[@MODE]: %r" % text)
    f = getattr(importlib.import_module(module), func)
    return name, Estimator(f, getattr(registers, mode) if mode else NDOF)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured per row, s")
    ap.add_argument("--settle", type=float, default=10.0, help="not measured at the start, s")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="the chips' seeds")
    ap.add_argument("--quick", action="store_true", help="seed 1 only, 30 s")
    ap.add_argument(
        "--estimator",
        action="append",
        type=parse_estimator,
        default=[],
        metavar="NAME=MODULE:FUNCTION[@MODE]",
        help="another attitude estimate beside the chip's (see the module's docstring)",
    )
    args = ap.parse_args(argv)
    seeds = (1,) if args.quick else tuple(int(s) for s in args.seeds.split(","))
    seconds = 30.0 if args.quick else args.seconds
    estimators = dict(ESTIMATORS, **dict(args.estimator))
    print(
        "# .venv/bin/python bench/attitude.py%s"
        % (" " + " ".join(argv or sys.argv[1:]) if (argv or sys.argv[1:]) else "")
    )
    print(
        "# the BNO055 model driven directly, thesis offsets, a sample every 10 ms; %g s "
        "measured after %g s; seas' seed %d, chips' seeds %s"
        % (seconds, args.settle, SEA_SEED, ", ".join(map(str, seeds)))
    )
    print("# errors against the truth at the sample's time, degrees: rms / peak")
    print()
    head = "%-10s %6s %5s" % ("sea", "lever", "seed") + "".join(
        " | %-27s" % ("%s: roll/pitch    yaw" % n) for n in estimators
    )
    print(head)
    print("-" * len(head))
    rows = []
    for sea_name in SEAS:
        for lever in LEVER_ARMS_M:
            for seed in seeds:
                r = one_row(sea_name, lever, seed, seconds, args.settle, estimators)
                rows.append(r)
                print(
                    "%-10s %5.1fm %5d" % (sea_name, lever, seed)
                    + "".join(" | %5.3f/%5.3f  %6.2f/%6.2f" % r[n] for n in estimators),
                    flush=True,
                )
    print()
    print("the chips' fusion parameters (host_emulator/bno055/fusion.py SPREAD), per seed:")
    seen = set()
    for r in rows:
        if r["seed"] not in seen:
            seen.add(r["seed"])
            print(
                "  seed %d: %s"
                % (r["seed"], ", ".join("%s %.3g" % kv for kv in sorted(r["params"].items())))
            )
    wall = sum(r["wall_s"] for r in rows)
    print(
        "%d rows in %.1f s (%.0f× real time)"
        % (len(rows), wall, len(rows) * (seconds + args.settle) / wall)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
