"""The controller's command line: arguments -> configuration, and main().

    .venv/bin/python -m tools.rig.controller --broker HOST:PORT [--seconds 60] [--no-predict] ...
    .venv/bin/python -m tools.rig.controller --help

Exit codes: 0 after a clean stop (--seconds of DRIVE), 1 on abort (the reason is printed),
130 on Ctrl-C (after sending stop).
"""

import argparse
import json
import logging
import sys

from tools.geometry import limiter as L
from tools.rig import site as site_mod
from tools.rig.controller.config import DEFAULTS, boards_from
from tools.rig.controller.link import run_with_paho
from tools.rig.controller.sequencer import PlatformController
from tools.rig.controller.states import State
from tools.rig.controller.status import format_status


def parse_broker(text):
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise argparse.ArgumentTypeError("expected HOST:PORT, e.g. 127.0.0.1:1883")
    return host, int(port)


def parse_lead(text):
    if text == "auto":
        return "auto"
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("milliseconds or auto")
    if not 0 <= x <= 300:
        raise argparse.ArgumentTypeError("0 … 300 ms")
    return x / 1000.0


class _HelpFormatter(argparse.RawDescriptionHelpFormatter,
                     argparse.ArgumentDefaultsHelpFormatter):
    pass


def build_parser():
    ap = argparse.ArgumentParser(
        prog="python -m tools.rig.controller",
        description="The platform controller: homes and parks the six legs, then holds the "
                    "platform level against the boat's motion measured by the IMU board.",
        epilog="Examples:\n  .venv/bin/python -m tools.rig.controller --broker 127.0.0.1:1883 "
               "--seconds 60\n  .venv/bin/python -m tools.rig.controller --site "
               "site/thesis-rig.json --lead-ms auto\n\nExit code: 0 clean stop after "
               "--seconds, 1 abort (reason printed), 130 Ctrl-C (stop sent).",
        formatter_class=_HelpFormatter)
    ap.add_argument("--broker", type=parse_broker, metavar="HOST:PORT")
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--prefix", default=None, help="topic prefix (default stewart)")
    ap.add_argument("--boards", nargs="+", metavar="NODE:LEGS",
                    help="motor boards (default motor1:1,2 motor2:3,4 motor3:5,6)")
    ap.add_argument("--imu", default=None, help="the IMU board's node (default imu)")
    ap.add_argument("--no-predict", action="store_true", help="no attitude prediction")
    ap.add_argument("--no-predict-accel", action="store_true",
                    help="predict at a constant rate (no angular acceleration term)")
    ap.add_argument("--no-feed-forward", action="store_true", help="no set_point_dot")
    ap.add_argument("--heave", action="store_true", help="heave compensation (off: default)")
    ap.add_argument("--lead-ms", type=parse_lead, default="auto", metavar="MS|auto",
                    help="prediction lead, ms, or auto (the measured round trip)")
    ap.add_argument("--centre", choices=["platform", "base"], default="platform",
                    help="rotation centre: platform origin (attitude only) or base origin "
                         "(thesis; needs ~105 mm/s of leg speed on the thesis sea)")
    ap.add_argument("--reference", choices=["level", "first", "drive"], default="level",
                    help="level: gravity-level with the first heading; first: the first "
                         "attitude (SPEC §7); drive: the first attitude in DRIVE")
    ap.add_argument("--v-max", type=float, default=L.V_MAX * 1000, metavar="MM_S",
                    help="leg speed limit, mm/s")
    ap.add_argument("--gains", type=json.loads, metavar="JSON",
                    help='gains sent to every leg before homing (default: position p 60); '
                         'e.g. \'{"position": {"p": 40}}\', or {} for the boards\' own')
    ap.add_argument("--seconds", type=float, help="stop cleanly after this long in DRIVE")
    ap.add_argument("--wait", type=float, default=DEFAULTS["wait_s"],
                    help="how long to wait for the boards (online, IMU streaming), s")
    ap.add_argument("--home-timeout", type=float, default=DEFAULTS["home_s"],
                    help="how long homing may take, s")
    ap.add_argument("--site", help="a site file (tools/rig/site.py): broker, boards, user")
    ap.add_argument("--quiet", action="store_true", help="no status line per second")
    return ap


def config_from_args(args):
    """(controller config, broker (host, port), user, password) from the parsed arguments."""
    cfg = {"predict": not args.no_predict, "feed_forward": not args.no_feed_forward,
           "predict_accel": not args.no_predict_accel, "wait_s": args.wait,
           "home_s": args.home_timeout,
           "heave": args.heave, "lead_s": args.lead_ms, "centre": args.centre,
           "reference": args.reference, "v_max": args.v_max / 1000.0,
           "duration_s": args.seconds}
    if args.gains is not None:
        cfg["gains"] = args.gains or None  # {} or null: the boards' own gains
    broker, user, password = args.broker, args.user, args.password
    if args.site:
        s = site_mod.load(args.site)
        if broker is None:
            broker = (s.broker["host"], s.broker["port"])
        cfg["prefix"] = s.broker.get("prefix", "stewart")
        cfg["boards"] = [(b.node, b.legs) for b in s.boards if b.kind == "motor"]
        imus = [b.node for b in s.boards if b.kind == "imu"]
        if imus:
            cfg["imu"] = imus[0]
        if user is None:
            user = s.controller_user
            if password is None:
                try:
                    password = s.mqtt_password(user)
                except ValueError:
                    password = None
    if args.prefix:
        cfg["prefix"] = args.prefix
    if args.boards:
        cfg["boards"] = boards_from(args.boards)
    if args.imu:
        cfg["imu"] = args.imu
    if broker is None:
        raise SystemExit("controller: --broker HOST:PORT (or --site) is needed")
    return cfg, broker, user, password


def main(argv=None):
    args = build_parser().parse_args(argv)
    cfg, (host, port), user, password = config_from_args(args)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)

    def on_status(d):
        if not args.quiet or d["state"] in (State.STOPPED, State.ABORTED):
            print("controller | " + format_status(d), flush=True)

    def make(publish, now):
        return PlatformController(publish, now, cfg, on_status=on_status,
                                  log=lambda s: print(s, flush=True))

    return run_with_paho(make, host, port, user, password, prefix=cfg.get("prefix", "stewart"))

