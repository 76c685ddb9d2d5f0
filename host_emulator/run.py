"""Run a board's firmware in the emulator, in real time, one board per process.

    python -m host_emulator.run --kind motor --board board.json [--flash DIR] [actuator options]

The board's image (main.py, board.json, common/, motor/) is laid out in a flash directory
(tools/image.py, as `deploy` puts it on a real board); the process changes into it and runs
main.py unmodified against the emulated machine, network and umqtt modules, a real broker
and the actuator models. machine.reset() and a watchdog bite reboot the board: pins go back
to inputs (drives off), the firmware's modules are forgotten and main.py runs again.
"""

import argparse
import json
import os
import pathlib
import runpy
import sys
import tempfile

from host_emulator import board as emulated
from host_emulator import clock, runtime
from host_emulator.actuator import motor_board_actuators


def _forget_firmware_modules():
    for name in list(sys.modules):
        if name.split(".")[0] in ("common", "motor", "imu", "main"):
            del sys.modules[name]


def motor_pins(flash, board_json):
    """The wiring: board.json's pins over the firmware's defaults (as the firmware sees it)."""
    sys.path.insert(0, str(flash))
    try:
        from motor import defaults
        pins = dict(defaults.PINS)
    finally:
        sys.path.remove(str(flash))
        _forget_firmware_modules()
    pins.update(board_json.get("pins", {}))
    return pins


def boot(flash, hw, max_boots=None):
    """Run main.py from `flash` until it ends; reboot on machine.reset() / watchdog."""
    os.chdir(flash)
    boots = 0
    while True:
        boots += 1
        sys.path.insert(0, str(flash))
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
            _forget_firmware_modules()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="motor", choices=["motor"])
    ap.add_argument("--board", required=True, help="board.json to boot with")
    ap.add_argument("--flash", help="flash directory (default: a new temporary one)")
    ap.add_argument("--v-max", type=float, default=112.0, help="actuator speed at 90 %% duty, mm/s")
    ap.add_argument("--lag-ms", type=float, default=30.0, help="actuator speed lag")
    ap.add_argument("--start-mm", default="0,0", help="actuator positions at power-up, mm")
    ap.add_argument("--bounce", type=int, default=0, help="hall contact bounces per edge")
    args = ap.parse_args(argv)

    from tools import image
    board_json = json.loads(pathlib.Path(args.board).read_text())
    flash = pathlib.Path(args.flash or tempfile.mkdtemp(prefix="flash-%s-" % board_json["node"]))
    image.build(args.kind, board_json, flash)

    world = runtime.install(clock.RealClock())
    hw = world.add_board(emulated.EmulatedBoard(board_json["node"]))
    start = [float(x) for x in args.start_mm.split(",")]
    for a in motor_board_actuators(hw, motor_pins(flash, board_json), start, v_max_mm_s=args.v_max,
                                   lag_ms=args.lag_ms, bounce=args.bounce):
        world.add_device(a)
    sys.stdout.reconfigure(line_buffering=True)
    try:
        return boot(flash, hw)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
