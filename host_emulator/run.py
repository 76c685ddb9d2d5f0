"""Run a board's firmware in the emulator, in real time, one board per process.

    python -m host_emulator.run --kind motor --flash DIR [actuator options]
    python -m host_emulator.run --kind imu --flash DIR [--sea NAME] [--ideal-imu]
                                [--lever-arm X,Y,Z]

The board's image (main.py, board.json, common/, <kind>/) is laid out in a flash directory
(tools/rig/image.py, as `deploy` puts it on a real board); the process changes into it and runs
main.py unmodified against the emulated machine, network and umqtt modules, a real broker
and the hardware models: a motor board's two actuators, or an IMU board's BNO055 on the
emulated sea (its own fusion, 0.5 m above the boat's centre of rotation unless told).
machine.reset() and a watchdog bite reboot the board: pins go back to inputs (drives off),
the firmware's modules are forgotten and main.py runs again.
"""

import argparse
import atexit
import importlib
import importlib.abc
import importlib.machinery
import json
import os
import pathlib
import runpy
import sys
import time as _host_time

from host_emulator import board as emulated
from host_emulator import clock, flashfs, network, probes, runtime, sea, underway
from host_emulator.actuator import motor_board_actuators
from host_emulator import shared_legs
from host_emulator.bno055 import BNO055, LEVER_ARM_M
from host_emulator.build import Build
from host_emulator.mounted import Mounted, TopPlate


# the seas by name (--sea): the pontoon's (sine: the thesis profile, irregular, still), the
# swell of the thesis' requirement and the boat underway (sea.py, underway.py)
SEAS = {
    "sine": lambda seed: sea.SineSea(),
    "irregular": lambda seed: sea.IrregularSea(seed=seed),
    "still": lambda seed: sea.Still(),
    "swell": lambda seed: sea.swell(seed),
    "underway": lambda seed: underway.underway(),
}


def make_sea(name="sine", seed=1):
    if name not in SEAS:
        raise ValueError("unknown sea %r (%s)" % (name, ", ".join(SEAS)))
    return SEAS[name](seed)


def parse_vector(text):
    """ "x,y,z" -> (x, y, z) floats (a lever arm, m)."""
    v = tuple(float(x) for x in text.split(","))
    if len(v) != 3:
        raise argparse.ArgumentTypeError("three numbers, x,y,z: %r" % text)
    return v


def add_imu_arguments(ap, prefix=""):
    """--ideal-imu and --lever-arm (the BNO055 model's fusion and mounting point), as the
    emulator's entry points share them; `prefix` starts their help."""
    ap.add_argument(
        "--ideal-imu",
        action="store_true",
        help=prefix + "the BNO055 model's fused orientation is the truth plus noise (the "
        "comparison case) instead of its own fusion of its sensors",
    )
    ap.add_argument(
        "--lever-arm",
        type=parse_vector,
        default=LEVER_ARM_M,
        metavar="X,Y,Z",
        help=prefix + "the IMU from the boat's centre of rotation, boat frame (x forward, z up), m",
    )


def forget_firmware_modules():
    for name in list(sys.modules):
        if name.split(".")[0] in ("common", "motor", "imu", "main"):
            del sys.modules[name]


def board_pins(flash, kind, board_json):
    """The wiring: board.json's pins over the firmware's defaults (as the firmware sees it)."""
    sys.path.insert(0, str(flash))
    try:  # the firmware's own module, imported from the flash as the board does
        pins = dict(importlib.import_module(kind + ".defaults").PINS)
    finally:
        sys.path.remove(str(flash))
        forget_firmware_modules()
    pins.update(board_json.get("pins", {}))
    return pins


def attach_models(
    world,
    hw,
    kind,
    flash,
    board_json,
    v_max=112.0,
    lag_ms=30.0,
    start_mm=(0.0, 0.0),
    bounce=0,
    sea="sine",
    seed=1,
    actuators=None,
    fusion="chip",
    lever_arm_m=LEVER_ARM_M,
    build=None,
    legs_file=None,
):
    """The hardware a board of `kind` is wired to, on the pins its firmware will use: a motor
    board's two actuators (v_max, lag_ms for both, or `actuators`: a keyword dict each,
    host_emulator.actuator.spread), or an IMU board's BNO055 moved by the sea (its fusion
    "chip" or "ideal", its lever arm from the boat's centre of rotation), mounted as
    `build` says (host_emulator.build.Build; None: as designed). legs_file: the platform's
    shared actuator extensions (host_emulator.shared_legs): a motor board writes its legs
    there; an IMU board reading it sits on the top plate (its pose: the build's forward
    kinematics of them). Returns the models."""
    build = build or Build.designed()
    pins = board_pins(flash, kind, board_json)
    if kind == "motor":
        models = motor_board_actuators(
            hw, pins, start_mm, v_max_mm_s=v_max, lag_ms=lag_ms, bounce=bounce, params=actuators
        )
        for a in models:
            world.add_device(a)
        if legs_file:
            legs = board_json.get("legs", (1, 2))
            shared = shared_legs.SharedLegs(legs_file)
            world.add_device(shared_legs.LegsWriter(shared, legs, models))
        return models
    boat = make_sea(sea, seed)
    if legs_file:
        pose = shared_legs.LegsPose(build, shared_legs.SharedLegs(legs_file))
        motion = TopPlate(boat, pose, build.top_imu)
    else:
        motion = Mounted(boat, build.base_imu)
    chip = BNO055(  # a top IMU: noise and a fusion of its own
        motion, seed=seed + (1000 if legs_file else 0), fusion=fusion, lever_arm_m=lever_arm_m
    )
    hw.i2c_bus(pins["scl"], pins["sda"]).attach(pins["address"], chip)
    return [chip]


def boot(flash, hw, max_boots=None, on_node=None):
    """Run main.py from `flash` until it ends; reboot on machine.reset() / watchdog.
    on_node(node): called with the node main.py builds (the board module's build() is
    wrapped for it), e.g. to attach probes."""
    os.chdir(flash)
    boots = 0
    while True:
        boots += 1
        path = list(sys.path)  # the loader puts the image it boots first (firmware/loader.py)
        sys.path.insert(0, str(flash))
        hook = _BuildHook(on_node) if on_node is not None else None
        if hook is not None:
            sys.meta_path.insert(0, hook)
        try:
            with hw.active():
                runpy.run_path("main.py", run_name="__main__")
            return 0
        except (emulated.BoardReset, flashfs.PowerCut) as e:
            print("emulator: %s reset (%s), rebooting" % (hw.name, e), flush=True)
            hw.hard_reset()
            if max_boots is not None and boots >= max_boots:
                return 1
        finally:
            sys.path[:] = path
            if hook is not None:
                sys.meta_path.remove(hook)
            forget_firmware_modules()


class _BuildHook(importlib.abc.MetaPathFinder):
    """Wraps build() of the board module the firmware imports, from whichever image the
    loader put first on sys.path, so that on_node(node) sees the node it builds."""

    def __init__(self, on_node):
        self.on_node = on_node
        self.name = json.loads(pathlib.Path("board.json").read_text()).get("kind", "motor")
        self.name += ".board"

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        run_module = spec.loader.exec_module
        on_node = self.on_node

        def exec_module(module):
            run_module(module)
            build = module.build

            def build_and_tell(raw):
                node = build(raw)
                on_node(node)
                return node

            module.build = build_and_tell

        spec.loader.exec_module = exec_module
        return spec


def _cutting(cutter, then=None):
    """on_node: the node's updater writes the flash through `cutter` (every boot; the cut
    happens once)."""

    def on_node(node):
        node.updater.fs = cutter.wrap(node.updater.fs)
        if then is not None:
            then(node)

    return on_node


class EventLog:
    """JSON lines to a file, flushed every second: probes and traces of a real-time run."""

    def __init__(self, path):
        self._f = open(path, "w")
        self._flushed = 0.0
        atexit.register(self._f.flush)

    def __call__(self, *event):
        self._f.write(json.dumps(event) + "\n")
        now = _host_time.monotonic()
        if now - self._flushed > 1.0:
            self._f.flush()
            self._flushed = now


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="motor", choices=["motor", "imu"])
    ap.add_argument(
        "--flash",
        required=True,
        help="the board's flash: its image (main.py, board.json, common/, <kind>/) "
        "as deploy lays it out (tools.rig.image.build)",
    )
    ap.add_argument("--v-max", type=float, default=112.0, help="actuator speed at 90 %% duty, mm/s")
    ap.add_argument("--lag-ms", type=float, default=30.0, help="actuator speed lag")
    ap.add_argument("--start-mm", default="0,0", help="actuator positions at power-up, mm")
    ap.add_argument("--bounce", type=int, default=0, help="hall contact bounces per edge")
    ap.add_argument(
        "--actuators",
        type=json.loads,
        metavar="JSON",
        help="motor board: each actuator's own parameters, a list of two objects "
        "of host_emulator.actuator.Actuator keywords (v_max_mm_s, "
        "retract_ratio, lag_ms, hall_duty, hall_phase); over --v-max/--lag-ms",
    )
    ap.add_argument(
        "--sea",
        default="sine",
        choices=list(SEAS),
        help="IMU board: the boat's motion",
    )
    ap.add_argument(
        "--seed", type=int, default=1, help="IMU board: the irregular sea's and the chip's seed"
    )
    add_imu_arguments(ap, "IMU board: ")
    ap.add_argument(
        "--build",
        type=json.loads,
        metavar="JSON",
        help="the platform as built (host_emulator.build.Build.as_dict): the IMU's mounting, "
        "a top IMU's geometry; default: as designed",
    )
    ap.add_argument(
        "--legs-file",
        help="the platform's shared actuator extensions (host_emulator.shared_legs): a motor "
        "board writes its legs' there; an IMU board given it sits on the top plate",
    )
    ap.add_argument(
        "--epoch-ns",
        type=int,
        help="emulator time 0 as a time.monotonic_ns() reading, shared by the "
        "processes of one platform (and the sea's time)",
    )
    ap.add_argument(
        "--dtim-period",
        type=int,
        default=network.environment.dtim_period,
        help="the emulated AP's DTIM period, in beacons of 102.4 ms (docs/WIFI.md)",
    )
    ap.add_argument(
        "--ignore-pm",
        action="store_true",
        help="the board ignores the firmware's WLAN.config(pm=...): modem sleep stays on, "
        "as with a firmware that never turns it off (docs/WIFI.md)",
    )
    ap.add_argument("--probe", help="write IMU-sample / PWM-update events here (JSON lines)")
    ap.add_argument("--trace", help="motor board: write the actuator positions here every 10 ms")
    ap.add_argument(
        "--power-cut-at",
        metavar="STEP",
        help="cut the power at this flash step of an update (a number, or the start of the "
        "step's text, e.g. 'rename trial.json.tmp'), once; then boot again "
        "(host_emulator/flashfs.py CuttingFiles)",
    )
    args = ap.parse_args(argv)

    flash = pathlib.Path(args.flash)
    board_json = json.loads((flash / "board.json").read_text())

    network.environment.dtim_period = args.dtim_period
    network.environment.ignore_pm = args.ignore_pm
    real = clock.RealClock(args.epoch_ns)
    world = runtime.install(real)
    hw = world.add_board(emulated.EmulatedBoard(board_json["node"]))
    models = attach_models(
        world,
        hw,
        args.kind,
        flash,
        board_json,
        v_max=args.v_max,
        lag_ms=args.lag_ms,
        start_mm=[float(x) for x in args.start_mm.split(",")],
        bounce=args.bounce,
        sea=args.sea,
        seed=args.seed,
        actuators=args.actuators,
        fusion="ideal" if args.ideal_imu else "chip",
        lever_arm_m=args.lever_arm,
        build=Build.from_dict(args.build) if args.build else None,
        legs_file=args.legs_file,
    )
    on_node = None
    if args.probe:
        probe = probes.probe_imu if args.kind == "imu" else probes.probe_motor
        log = EventLog(args.probe)

        def on_node(node):
            probe(node, real, log)

    if args.power_cut_at:
        at = int(args.power_cut_at) if args.power_cut_at.isdigit() else args.power_cut_at
        on_node = _cutting(flashfs.CuttingFiles(at), on_node)
    if args.trace and args.kind == "motor":
        trace = EventLog(args.trace)
        world.add_device(probes.ActuatorTrace(models, 10, lambda t, xs: trace(t, xs)))
    sys.stdout.reconfigure(line_buffering=True)
    try:
        return boot(flash, hw, on_node=on_node)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
