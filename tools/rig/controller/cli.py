"""The controller's command line: arguments -> configuration, and main().

    .venv/bin/python -m tools.rig.controller --broker HOST:PORT [--seconds 60] [--no-predict] ...
    .venv/bin/python -m tools.rig.controller --help

Exit codes: 0 after a clean stop (--seconds of DRIVE), 1 on abort (the reason is printed),
130 on Ctrl-C (after sending stop).
"""

import argparse
import json
import logging
import os
import sys

from tools.rig import site as site_mod
from tools.rig.controller import calibration_file
from tools.rig.controller.config import DEFAULTS, boards_from
from tools.rig.controller.link import run_with_paho
from tools.rig.controller.sequencer import PlatformController
from tools.rig.controller.states import State
from tools.rig.controller.status import format_status
from tools.rig.recording.tap import RunRecording, add_live_arguments, rotation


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
        raise argparse.ArgumentTypeError("milliseconds or auto") from None
    if not 0 <= x <= 300:
        raise argparse.ArgumentTypeError("0 … 300 ms")
    return x / 1000.0


PASSWORD_ENV = "STEWART_MQTT_PASSWORD"  # the broker password, when not from a site's secrets


class ConfigError(Exception):
    """The command line, the site or its secrets do not give a runnable configuration: one
    line that says what to do (exit code 2)."""


def build_parser():
    ap = argparse.ArgumentParser(
        prog="stewart run",
        description="The platform controller: homes and parks the six legs, then holds the\n"
        "platform level against the boat's motion measured by the IMU board.",
        epilog="Examples:\n  stewart run --broker 127.0.0.1:1883 "
        "--seconds 60\n  stewart run --site "
        "site/thesis-rig.json --lead-ms auto\n\nThe broker password: the site's "
        "secrets file (--site), or $%s.\nExit code: 0 clean stop after --seconds, "
        "1 abort (reason printed), 2 bad configuration, 130 Ctrl-C (stop sent)." % PASSWORD_ENV,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--site",
        help="a site file (tools/rig/site.py): broker, boards, the "
        "controller's user and its password (from the site's secrets file)",
    )
    ap.add_argument(
        "--broker",
        type=parse_broker,
        metavar="HOST:PORT",
        help="the MQTT broker (default: the site's)",
    )
    ap.add_argument(
        "--user",
        help="broker user (default: the site's controller user; "
        "its password from the secrets file or $%s)" % PASSWORD_ENV,
    )
    ap.add_argument("--prefix", help="topic prefix (default: the site's, else stewart)")
    ap.add_argument(
        "--boards",
        nargs="+",
        metavar="NODE:LEGS",
        help="motor boards (default: the site's, else motor1:1,2 motor2:3,4 motor3:5,6)",
    )
    ap.add_argument("--imu", help="the IMU board's node (default: the site's, else imu)")
    ap.add_argument(
        "--attitude",
        choices=["auto", "chip", "own"],
        help="the attitude compensated: chip (stewart/imu, the BNO055's fusion), own "
        "(stewart/imu/raw through the project's estimate; the IMU board in AMG mode) or "
        "auto: own when the IMU board runs AMG, else chip (default: the site's, else auto)",
    )
    ap.add_argument(
        "--lever-arm",
        type=parse_vector,
        metavar="X,Y,Z",
        help="the IMU from the boat's centre of rotation, body frame, m, for the own "
        "estimate (default: the site's boat.imu_lever_arm_m, else 0,0,0)",
    )
    ap.add_argument(
        "--no-calibration",
        action="store_true",
        help="use the design's geometry, not the site's calibration file (docs/CALIBRATION.md)",
    )
    ap.add_argument("--no-predict", action="store_true", help="no attitude prediction")
    ap.add_argument(
        "--no-predict-accel",
        action="store_true",
        help="predict at a constant rate (no angular acceleration term)",
    )
    ap.add_argument("--no-feed-forward", action="store_true", help="no set_point_dot")
    ap.add_argument("--heave", action="store_true", help="heave compensation (default off)")
    ap.add_argument(
        "--no-lift",
        action="store_true",
        help="no lift (the limiter's few mm of heave for legs short of retract speed)",
    )
    ap.add_argument(
        "--lead-ms",
        type=parse_lead,
        default="auto",
        metavar="MS|auto",
        help="prediction lead in ms, or auto: the measured round trip + 5 ms (default auto)",
    )
    ap.add_argument(
        "--centre",
        choices=["platform", "base"],
        default="platform",
        help="rotation centre: the platform origin (attitude only; default) or "
        "the base origin (the thesis; ~105 mm/s of leg speed on its sea)",
    )
    ap.add_argument(
        "--reference",
        choices=["level", "first", "drive"],
        default="level",
        help="level (default): gravity-level; first: the first attitude "
        "(SPEC §7); drive: the first attitude in DRIVE",
    )
    ap.add_argument(
        "--heading-tau",
        type=float,
        default=DEFAULTS["heading_tau_s"],
        metavar="S",
        help="time constant of the yaw reference following the "
        "boat's heading, s; 0: a fixed heading (default %g)" % DEFAULTS["heading_tau_s"],
    )
    ap.add_argument(
        "--v-max",
        type=float,
        metavar="MM_S",
        help="caps the legs' speed budget, mm/s (default: no cap; the budget is "
        "the boards' learned speeds, else the site's motion.v_max_mm_s)",
    )
    ap.add_argument(
        "--gains",
        type=json.loads,
        metavar="JSON",
        help="gains sent to every leg before homing (default: position p 60); "
        'e.g. \'{"position": {"p": 40}}\', or {} for the boards\' own',
    )
    ap.add_argument(
        "--seconds",
        type=float,
        help="stop cleanly after this long in DRIVE (default: run until stopped)",
    )
    ap.add_argument(
        "--wait",
        type=float,
        default=DEFAULTS["wait_s"],
        metavar="S",
        help="how long to wait for the boards (online, IMU streaming), s "
        "(default %g)" % DEFAULTS["wait_s"],
    )
    ap.add_argument(
        "--home-timeout",
        type=float,
        default=DEFAULTS["home_s"],
        metavar="S",
        help="how long homing may take, s (default %g)" % DEFAULTS["home_s"],
    )
    ap.add_argument(
        "--ride-through",
        type=float,
        default=DEFAULTS["ride_through_s"],
        metavar="S",
        help="a motor board silent (a WiFi gap) holds every leg still and the run resumes "
        "when it is back; silent longer than this aborts, s; 0: abort at once "
        "(default %g)" % DEFAULTS["ride_through_s"],
    )
    ap.add_argument("--quiet", action="store_true", help="no status line per second")
    add_live_arguments(ap)  # --record FILE, --foxglove [HOST:PORT]
    return ap


def parse_vector(text):
    """ "x,y,z" -> three floats."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise argparse.ArgumentTypeError("three numbers x,y,z (m), not %r" % text)
    return v


def configured_speed(site=None):
    """The speed (mm/s) the motor boards are configured with: the slowest of the site's
    motion.v_max_mm_s (per board), else the firmware's default (firmware/motor/defaults.py)."""
    default = site_mod.firmware_sections("motor")["motion"]["v_max_mm_s"]
    if site is None:
        return default
    speeds = []
    for b in site.boards:
        if b.kind == "motor":
            v = (b.sections.get("motion") or {}).get("v_max_mm_s", default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(
                    "%s: board %s: motion.v_max_mm_s must be a speed in mm/s, "
                    "not %r" % (site.path, b.node, v)
                )
            speeds.append(float(v))
    return min(speeds) if speeds else default


def config_from_args(args, environ=None):
    """(controller config, broker (host, port), user, password) from the parsed arguments;
    raises ConfigError. The password: $STEWART_MQTT_PASSWORD if set, else the site's secrets
    file (never the command line); args.password_from says which (for error messages)."""
    environ = os.environ if environ is None else environ
    cfg = {
        "predict": not args.no_predict,
        "feed_forward": not args.no_feed_forward,
        "predict_accel": not args.no_predict_accel,
        "wait_s": args.wait,
        "home_s": args.home_timeout,
        "heave": args.heave,
        "lift": not args.no_lift,
        "lead_s": args.lead_ms,
        "centre": args.centre,
        "reference": args.reference,
        "heading_tau_s": args.heading_tau or None,
        "v_cap": None if args.v_max is None else args.v_max / 1000.0,
        "duration_s": args.seconds,
        "ride_through_s": args.ride_through,
    }
    if args.v_max is not None and not args.v_max > 0:
        raise ConfigError("--v-max must be a speed in mm/s, not %g" % args.v_max)
    if args.gains is not None:
        cfg["gains"] = args.gains or None  # {} or null: the boards' own gains
    broker, user, password = args.broker, args.user, environ.get(PASSWORD_ENV) or None
    args.password_from = "$" + PASSWORD_ENV if password else None
    s = None
    if args.site:
        try:
            s = site_mod.load(args.site)
        except site_mod.SiteError as e:
            raise ConfigError(str(e)) from None
        if broker is None:
            broker = (s.broker["host"], s.broker["port"])
        cfg["prefix"] = s.broker.get("prefix", "stewart")
        cfg["rig"] = s.rig
        cfg["boards"] = [(b.node, b.legs) for b in s.boards if b.kind == "motor"]
        base, top = s.imu_board("base"), s.imu_board("top")
        if base is not None:
            cfg["imu"] = base.node
        if top is not None:
            cfg["top_imu"] = top.node
        user = user or s.controller_user
        if s.attitude:
            cfg["attitude"] = s.attitude
        cfg["lever_arm"] = s.imu_lever_arm_m  # boat.imu_lever_arm_m (SPEC §9.5)
        if password is None:
            try:
                password = s.mqtt_password(user)
            except site_mod.SiteError as e:
                raise ConfigError(
                    "%s (the broker password of user %s; or set $%s)" % (e, user, PASSWORD_ENV)
                ) from None
            args.password_from = str(s.secrets_path)
    elif user and password is None:
        raise ConfigError(
            "--user %s needs its password: set $%s, or use --site (its "
            "secrets file)" % (user, PASSWORD_ENV)
        )
    cfg["v_max"] = configured_speed(s) / 1000.0
    if args.prefix:
        cfg["prefix"] = args.prefix
    if args.boards:
        try:
            cfg["boards"] = boards_from(args.boards)
        except ValueError as e:
            raise ConfigError("--boards: %s" % e) from None
    if args.imu:
        cfg["imu"] = args.imu
    if args.attitude:
        cfg["attitude"] = args.attitude
    if args.lever_arm:
        cfg["lever_arm"] = args.lever_arm
    if broker is None:
        raise ConfigError("--broker HOST:PORT (or --site) is needed")
    return cfg, broker, user, password


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        cfg, (host, port), user, password = config_from_args(args)
    except ConfigError as e:
        print("controller: %s" % e, file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)

    def on_status(d):
        if not args.quiet or d["state"] in (State.STOPPED, State.ABORTED):
            print("controller | " + format_status(d), flush=True)

    cal, note = None, "design (no site: no calibration)"
    if args.site and not args.no_calibration:
        cal, note = calibration_file.load_or_design(
            calibration_file.path_beside(args.site), cfg.get("rig") or None
        )

    def make(publish, now):
        ctl = PlatformController(
            publish, now, cfg, on_status=on_status, log=lambda s: print(s, flush=True)
        )
        ctl.use_calibration(cal, note)
        return ctl

    auth = None
    if user:
        auth = "user %s, its password from %s" % (user, args.password_from)
    prefix = cfg.get("prefix", "stewart")
    recording = RunRecording(
        args.record, args.foxglove, prefix, run={"site": args.site or ""}, **rotation(args)
    )
    try:
        return run_with_paho(
            recording.wrap(make), host, port, user, password, prefix=prefix, auth=auth
        )
    finally:
        recording.close()
