"""Run a board's firmware in the emulator, in real time, one board per process.

    python -m host_emulator.run --kind motor --flash DIR [actuator options]
    python -m host_emulator.run --kind imu --flash DIR [--sea sine|irregular|still]

The board's image (main.py, board.json, common/, <kind>/) is laid out in a flash directory
(tools/rig/image.py, as `deploy` puts it on a real board); the process changes into it and runs
main.py unmodified against the emulated machine, network and umqtt modules, a real broker
and the hardware models: a motor board's two actuators, or an IMU board's BNO055 on the
emulated sea. machine.reset() and a watchdog bite reboot the board: pins go back
to inputs (drives off), the firmware's modules are forgotten and main.py runs again.
"""

import argparse
import atexit
import importlib
import json
import os
import pathlib
import runpy
import sys
import time as _host_time

from host_emulator import board as emulated
from host_emulator import clock, probes, runtime, sea
from host_emulator.actuator import motor_board_actuators
from host_emulator.bno055 import BNO055
from host_emulator import shared_legs
from host_emulator.build import Build
from host_emulator.mounted import Mounted, TopPlate


def make_sea(name="sine", seed=1):
    if name == "irregular":
        return sea.IrregularSea(seed=seed)
    if name == "sine":
        return sea.SineSea()
    if name == "still":
        return sea.Still()
    raise ValueError("unknown sea %r (sine, irregular, still)" % name)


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
    build=None,
    legs_file=None,
):
    """The hardware a board of `kind` is wired to, on the pins its firmware will use: a motor
    board's two actuators (v_max, lag_ms for both, or `actuators`: a keyword dict each,
    host_emulator.actuator.spread), or an IMU board's BNO055 moved by the sea, mounted as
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
    chip = BNO055(motion, seed=1 if legs_file else 0)  # a top IMU: noise of its own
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
        sys.path.insert(0, str(flash))
        if on_node is not None:
            _wrap_build(on_node)
        try:
            with hw.active():
                runpy.run_path("main.py", run_name="__main__")
            return 0
        except emulated.BoardReset as e:
            print("emulator: %s reset (%s), rebooting" % (hw.name, e), flush=True)
            hw.hard_reset()
            if max_boots is not None and boots >= max_boots:
                return 1
        finally:
            sys.path.remove(str(flash))
            forget_firmware_modules()


def _wrap_build(on_node):
    kind = json.loads(pathlib.Path("board.json").read_text()).get("kind", "motor")
    # the firmware's board module, imported from the flash (on sys.path) into the installed
    # runtime, as main.py's `from <kind> import board` will find it
    module = importlib.import_module(kind + ".board")
    build = module.build

    def build_and_tell(raw):
        node = build(raw)
        on_node(node)
        return node

    module.build = build_and_tell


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
        choices=["sine", "irregular", "still"],
        help="IMU board: the boat's motion",
    )
    ap.add_argument("--seed", type=int, default=1, help="IMU board: the irregular sea's seed")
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
    ap.add_argument("--probe", help="write IMU-sample / PWM-update events here (JSON lines)")
    ap.add_argument("--trace", help="motor board: write the actuator positions here every 10 ms")
    args = ap.parse_args(argv)

    flash = pathlib.Path(args.flash)
    board_json = json.loads((flash / "board.json").read_text())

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
        build=Build.from_dict(args.build) if args.build else None,
        legs_file=args.legs_file,
    )
    on_node = None
    if args.probe:
        probe = probes.probe_imu if args.kind == "imu" else probes.probe_motor
        log = EventLog(args.probe)

        def on_node(node):
            probe(node, real, log)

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
