"""The demo's command line (tools/dev/demo.py's `main`): its options and their help."""

import argparse

from host_emulator.run import SEAS, add_imu_arguments
from tools.dev.console import BUDGET_EVERY_S, BUDGET_STEP_MM_S
from tools.dev.hop import add_link_arguments
from tools.rig.controller import DEFAULTS, parse_broker, parse_lead
from tools.rig.helptext import RawDefaultsHelpFormatter
from tools.rig.recording.tap import parse_hostport


def lead_text(lead_s):
    """The controller's lead as text: "auto" or "50 ms" (None: the controller's default)."""
    if lead_s is None:
        lead_s = DEFAULTS["lead_s"]
    return "auto" if lead_s == "auto" else "%g ms" % (1000 * float(lead_s))


def build_parser(description):
    """The parser; description: the demo module's docstring past its first paragraph."""
    ap = argparse.ArgumentParser(
        prog="stewart demo",
        description=description,
        epilog="Examples:\n  ./demo\n  ./demo --seconds 60 --sea irregular --seed 3\n"
        "  ./demo --broker 127.0.0.1:1883     (e.g. a local mosquitto)\n"
        "  ./demo --hop-ms 20 --lead-ms 50    (WiFi-like links)\n"
        "  .venv/bin/python -m tools.dev.demo --seconds 5 --plot /tmp/run.png",
        formatter_class=RawDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--seconds", type=float, default=30.0, help="how long the platform compensates (DRIVE), s"
    )
    ap.add_argument(
        "--broker",
        type=parse_broker,
        metavar="HOST:PORT",
        help="use this MQTT broker instead of the embedded one (amqtt)",
    )
    ap.add_argument(
        "--sea",
        choices=list(SEAS),
        default="sine",
        help="the boat's motion: on a pontoon the thesis profile as a sine, an irregular "
        "sea or none; a swell of 3-8 s periods and 5 deg; or underway at 2 m/s, turning 90 "
        "deg at 6 deg/s and back every 30 s",
    )
    add_imu_arguments(ap)
    ap.add_argument(
        "--attitude",
        choices=("own", "chip"),
        default="own",
        help="the attitude compensated: own (the IMU board in AMG, the controller's estimate "
        "from its raw gyroscope and accelerometer, the lever arm taken off; default) or chip "
        "(NDOF: the BNO055's own fusion, as the thesis)",
    )
    ap.add_argument(
        "--seed",
        type=int,
        default=1,
        help="the irregular sea's and the swell's seed, the BNO055 model's, the "
        "actuators' start positions and the build errors",
    )
    ap.add_argument(
        "--v-max",
        type=float,
        default=72.1,
        metavar="MM_S",
        help="the boards' board.json speed at 90 %% duty (and the controller's "
        "limit), mm/s; the actuators differ from it and from each other "
        "(a seeded spread) unless --ideal",
    )
    ap.add_argument(
        "--ideal",
        action="store_true",
        help="identical actuators, all at --v-max (the comparison case)",
    )
    ap.add_argument(
        "--as-designed",
        action="store_true",
        help="build the platform exactly as designed (else: seeded build errors from --seed, "
        "host_emulator.build: joints, leg lengths at the end stop, the IMU's mounting)",
    )
    ap.add_argument(
        "--top-imu",
        action="store_true",
        help="a second IMU board (imu2) on the top plate: the controller measures the "
        "residual with it (docs/CALIBRATION.md)",
    )
    ap.add_argument(
        "--lead-ms",
        type=parse_lead,
        default=None,
        metavar="MS|auto",
        help="the controller's prediction lead, ms, or auto (the measured round "
        "trip); default: the controller's (%s)" % lead_text(None),
    )
    add_link_arguments(ap)  # --wifi PROFILE, --hop-ms MS
    ap.add_argument(
        "--settle",
        type=float,
        default=2.0,
        help="DRIVE time left out of the figures (the controller ramps in), s",
    )
    ap.add_argument(
        "--plot",
        default="demo-platform.png",
        metavar="PATH",
        help="where to write the PNG (boat and platform tilt against time)",
    )
    ap.add_argument(
        "--record",
        default="demo-platform.mcap",
        metavar="PATH",
        help="the run's MCAP recording (open it in Foxglove; '' for none)",
    )
    ap.add_argument(
        "--foxglove",
        nargs="?",
        const=("127.0.0.1", 8765),
        metavar="HOST:PORT",
        type=parse_hostport,
        help="serve the run live to Foxglove (default 127.0.0.1:8765) and compensate until Ctrl-C",
    )
    ap.add_argument(
        "--light-telemetry",
        action="store_true",
        help="motor boards' controller states at 20 Hz (not 50), stewart/mag "
        "every 10th sample: for a broker that cannot keep up",
    )
    ap.add_argument(
        "--verbose",
        action="store_true",
        help="every console line (else: the status each second, state changes, errors, and "
        "the legs' speed budget when a leg's moved by over %g mm/s, at most every %g s)"
        % (BUDGET_STEP_MM_S, BUDGET_EVERY_S),
    )
    return ap
