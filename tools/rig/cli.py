"""`stewart`: the one command for the rig and its bench (pyproject.toml's console script).

    stewart stop                          every board to standstill: keep it one keystroke away
    stewart ports                         serial ports, with their /dev/serial/by-id names
    stewart flash PORT|NODE IMAGE.bin     MicroPython onto a board (esptool; v1.22+ checked)
    stewart site check|board-json|mosquitto SITE ...
    stewart deploy [NODE ...]             the firmware and board.json onto the boards
    stewart update [NODE ...]             the firmware over the broker, signed, with rollback
    stewart monitor [NODE ...]            the boards' serial consoles
    stewart cmd NODE|all home|idle|drive|stop|tune|reset|calibrate
    stewart jog LEG PULSES                one leg, from a homed board in IDLE
    stewart calibrate imu                 CALIB_STAT live until 3/3/3/3, then store the offsets
    stewart calibrate platform|level|yaw  the platform as built (docs/CALIBRATION.md)
    stewart run                           the platform controller
    stewart record|replay|plot            recordings of the rig's topics
    stewart demo                          the whole platform emulated, compensating a sea

Commands that talk to the rig take the site file from --site or $STEWART_SITE
(`export STEWART_SITE=site/thesis-rig.json` once, then `stewart stop` is all it takes).
"""

import argparse
import importlib
import json
import os
import sys

from tools.rig import version

SITE_ENV = "STEWART_SITE"
# Commands whose module parses its own arguments: (module, help); the module's main(argv).
DELEGATED = {
    "run": (
        ("tools.rig.controller.cli", "tools.rig.controller"),
        "the platform controller: wait for the boards, home, park, compensate",
    ),
    "deploy": (("tools.rig.deploy",), "put the firmware and board.json on the boards"),
    "update": (("tools.rig.update",), "update the boards' firmware over the broker"),
    "monitor": (("tools.rig.monitor",), "watch the boards' serial consoles"),
    "record": (("tools.rig.recording.record",), "record the rig's topics to a file"),
    "replay": (("tools.rig.recording.replay",), "play a recording back onto a broker"),
    "plot": (("tools.rig.recording.plot",), "plot a recording"),
    "demo": (("tools.dev.demo",), "the whole platform in the emulator (developer set)"),
}
# The tools.rig modules each command this module parses needs. They are loaded when the command
# runs (_rig_module, the one place that imports lazily), not at start-up: `stewart --help` and
# `stewart stop` must not wait for what other commands use (paho, jsonschema, pyserial,
# mpy_cross), and a command whose module or dependency is missing from an installation fails
# alone. DELEGATED's modules are loaded the same way (_delegate).
COMMAND_MODULES = {
    "stop": ("site", "bringup"),
    "cmd": ("site", "bringup"),
    "jog": ("site", "bringup"),
    "calibrate": ("site", "bringup"),
    "ports": ("serial_ports",),
    "flash": ("site", "flash", "serial_ports"),
    "site": ("site", "mosquitto"),
}
# The errors that end a command with its message instead of a traceback: (module, class).
COMMAND_ERRORS = (
    ("tools.rig.site", "SiteError"),
    ("tools.rig.image", "ImageError"),
    ("tools.rig.bringup", "BringupError"),
    ("tools.rig.flash", "FlashError"),
)
EXIT_USAGE = 2
# Top-level modules of the developer set (requirements-dev.txt) that a command may need.
DEVELOPER_MODULES = ("amqtt", "numpy", "matplotlib", "pytest", "hypothesis")


def version_text():
    return (
        "stewart %s (commit %s; firmware images carry the same version, boards report it "
        "in their status)" % (version.describe(), version.commit())
    )


def _rig_module(name):
    return importlib.import_module("tools.rig." + name)


def _say(text):
    print("stewart: %s" % text, file=sys.stderr, flush=True)


def _delegate(name, argv):
    modules, _ = DELEGATED[name]
    mod, missing = None, None
    for m in modules:
        try:
            mod = importlib.import_module(m)
            break
        except ModuleNotFoundError as e:
            if e.name and not (m == e.name or m.startswith(e.name + ".")):
                missing = e.name  # the module is there, one of its dependencies is not
                break
    if mod is None or not hasattr(mod, "main"):
        if missing:
            _say(_missing(name, missing))
        else:
            _say("%s is not part of this installation (no module %s)" % (name, modules[0]))
        return 1
    saved = sys.argv[0]
    sys.argv[0] = "stewart " + name  # argparse's prog: the help names `stewart NAME`
    try:
        rc = mod.main(argv)
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] not in DEVELOPER_MODULES:
            raise
        _say(_missing(name, e.name))
        return 1
    finally:
        sys.argv[0] = saved
    return rc or 0


def _missing(command, module):
    top = (module or "").split(".")[0]
    return "%s needs the Python package %r, which is not installed%s" % (
        command,
        top,
        " (it is in the developer set: pip install -r requirements-dev.txt, or "
        "scripts/setup.sh --dev in a checkout)"
        if top in DEVELOPER_MODULES
        else "",
    )


# --- the commands this module parses --------------------------------------------------------


def _load_site(args):
    sitemod = _rig_module("site")
    path = args.site or os.environ.get(SITE_ENV)
    if not path:
        raise sitemod.SiteError("no site file: give --site site/<rig>.json or set %s" % SITE_ENV)
    return sitemod.load(path, getattr(args, "secrets", None))


def _link(args):
    return _rig_module("bringup").RigLink(_load_site(args)).connect(timeout=args.connect_timeout)


def cmd_stop(args):
    bringup = _rig_module("bringup")
    with _link(args) as link:
        missing = bringup.stop(link, timeout=args.timeout)
    if missing:
        _say(
            "no standstill confirmed by %s: use the E-STOP (the drives' power) if a leg "
            "still moves" % ", ".join(missing)
        )
        return 1
    return 0


def cmd_cmd(args):
    bringup = _rig_module("bringup")
    extra = {}
    if args.duty is not None:
        extra["duty"] = args.duty
    if args.force:
        extra["force"] = True
    if args.defaults:
        extra["defaults"] = True
    with _link(args) as link:
        return bringup.command(link, args.node, args.command, extra, timeout=args.timeout)


def cmd_jog(args):
    bringup = _rig_module("bringup")
    hold = args.hold
    if hold is None and not sys.stdin.isatty():
        hold = 0.0
    with _link(args) as link:
        return bringup.jog(link, args.leg, args.pulses, hold=hold, timeout=args.timeout)


def cmd_calibrate(args):
    if args.what in ("platform", "level", "yaw"):  # docs/CALIBRATION.md
        site = args.site or os.environ.get(SITE_ENV)
        if not site:
            print("calibrate %s: --site SITE (or $%s)" % (args.what, SITE_ENV), file=sys.stderr)
            return 2
        calibrate_cli = importlib.import_module("tools.rig.controller.calibrate_cli")
        if args.what == "yaw":
            return calibrate_cli.run_yaw(site, args.seconds)
        return calibrate_cli.run(args.what, site)
    bringup = _rig_module("bringup")
    with _link(args) as link:
        return bringup.calibrate_imu(link, node=args.node, force=args.force, timeout=args.timeout)


def cmd_ports(args):
    serial_ports = _rig_module("serial_ports")
    print(serial_ports.describe_ports())
    return 0


def cmd_flash(args):
    flash, serial_ports = _rig_module("flash"), _rig_module("serial_ports")
    port = args.target
    if not port.startswith("/") and "://" not in port:
        port = _load_site(args).board(args.target).port
    text = flash.check_image(args.image)
    print("flash: %s: MicroPython %s -> %s (%s)" % (args.image, text, port, args.chip))
    cmds = flash.esptool_commands(
        port, args.image, chip=args.chip, erase=not args.no_erase, baud=args.baud
    )
    if args.dry_run:
        for c in cmds:
            print("  %s -m esptool %s" % (os.path.basename(sys.executable), " ".join(c)))
        return 0
    problem = serial_ports.diagnose(port)
    if problem:
        raise flash.FlashError(problem)
    flash.run(cmds)
    print(
        "flash: done; next: stewart deploy %s"
        % (args.target if port != args.target else "--port " + port)
    )
    return 0


def cmd_site(args):
    mosquitto, sitemod = _rig_module("mosquitto"), _rig_module("site")
    s = sitemod.load(args.site, args.secrets)
    if args.what == "check":
        for b in s.boards:
            extra = ", ".join(
                "%s: %s" % (k, ", ".join(sorted(v))) for k, v in b.sections.items() if v
            )
            print(
                "%-8s %-5s %-7s %s%s"
                % (
                    b.node,
                    b.kind,
                    "legs %s" % ",".join(map(str, b.legs)) if b.legs else "",
                    b.port,
                    "  (%s)" % extra if extra else "",
                )
            )
        print(
            "broker %s:%d prefix %s, controller user %s"
            % (s.broker["host"], s.broker["port"], s.prefix, s.controller_user)
        )
        if not s.secrets_path.exists():
            print(
                "secrets %s: missing (copy %s)"
                % (s.secrets_path, s.path.parent / sitemod.SECRETS_TEMPLATE)
            )
            return 1
        s.check_secrets()
        print("secrets %s: complete" % s.secrets_path)
    elif args.what == "board-json":
        bj = s.board_json(args.node)
        if not args.show_secrets:
            for sec in ("wifi", "mqtt"):
                if bj.get(sec, {}).get("password"):
                    bj[sec]["password"] = "***"
        print(json.dumps(bj, indent=2))
    else:
        conf = mosquitto.write(s, args.out, args.listener, args.conf_dir)
        print("wrote %s, %s, %s" % (conf.with_name("passwd"), conf.with_name("acl"), conf))
        if mosquitto.broker_group() is None:
            print(
                "(passwd and acl are yours alone, 0600: install them for the broker with "
                '`sudo install -m 640 -g mosquitto ...`, README "On real hardware" step 3)'
            )
    return 0


# --- the parser -----------------------------------------------------------------------------


def _site_args(p, secrets=True):
    p.add_argument("--site", help="site file, e.g. site/thesis-rig.json (default: $%s)" % SITE_ENV)
    if secrets:
        p.add_argument(
            "--secrets",
            help="secrets file (default: <site>.secrets.json next to "
            "the site file, or $STEWART_SECRETS)",
        )


def _broker_args(p, timeout):
    _site_args(p)
    p.add_argument(
        "--timeout",
        type=float,
        default=timeout,
        help="seconds to wait for the boards' answer (default %g)" % timeout,
    )
    p.add_argument("--connect-timeout", type=float, default=5.0, help=argparse.SUPPRESS)


def build_parser():
    ap = argparse.ArgumentParser(
        prog="stewart",
        description="One command for the rig and its bench: bring-up, "
        "flash, deploy, monitor, the controller, recordings, the emulated demo.",
        epilog="`stewart COMMAND --help` for a command's options. " + __doc__.split("\n\n")[-1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--version", action="version", version=version_text())
    sub = ap.add_subparsers(dest="subcommand", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "stop",
        help="every board to standstill, confirmed (stewart/cmd)",
        description='Send {"cmd": "stop"} to every board at once and wait '
        "for each motor board to confirm standstill. Exit 1 if one does not: "
        "then use the E-STOP.",
    )
    _broker_args(p, 2.0)
    p.set_defaults(func=cmd_stop)

    p = sub.add_parser(
        "cmd",
        help="one command to one board or all",
        description="Send a command (SPEC §9.2) to a board and show its answer: "
        "its new status or why it refused.",
    )
    p.add_argument("node", help="a board of the site, or all")
    p.add_argument(
        "command",
        choices=sorted(set(("home", "idle", "drive", "stop", "tune", "reset", "calibrate"))),
    )
    p.add_argument("--duty", type=float, help="tune: the step's duty, %% (10-90)")
    p.add_argument("--force", action="store_true", help="calibrate: store without 3/3/3/3")
    p.add_argument(
        "--defaults",
        action="store_true",
        help="calibrate: remove the stored offsets (board.json's again)",
    )
    _broker_args(p, 3.0)
    p.set_defaults(func=cmd_cmd)

    p = sub.add_parser(
        "jog",
        help="move one leg by PULSES (from a homed board in IDLE)",
        description="Move one leg by PULSES (1.27 mm each; + extends) through "
        "its P_Controller_Setting set point: the board must be homed and in "
        "IDLE. It is held there until Enter (or --hold seconds), then its board "
        "goes back to IDLE (both legs park).",
    )
    p.add_argument("leg", type=int, choices=range(1, 7), metavar="LEG", help="1-6")
    p.add_argument("pulses", type=int, help="how far, in hall pulses (negative: retract)")
    p.add_argument(
        "--hold", type=float, help="seconds to hold before parking (default: until Enter)"
    )
    _broker_args(p, 30.0)
    p.set_defaults(func=cmd_jog)

    p = sub.add_parser(
        "calibrate",
        help="calibrate an IMU (live CALIB_STAT, then store) or the platform as built",
        description="imu: show the BNO055's CALIB_STAT live until sys, gyro, accel "
        "and mag are 3 each (gyro: still; accel: still on each of 6 faces; mag: "
        "figure-eights), then have the board store the offsets. platform: the boat still, "
        "the controller visits poses and fits both IMUs (needs a top IMU); level: jog the "
        "platform level against a spirit level and confirm. Both write "
        "site/<rig>.calibration.json (docs/CALIBRATION.md). yaw: at sea, compensate with "
        "the base IMU's mounting yaw estimated from both IMUs' rates (a top IMU in AMG), "
        "then store it in that file.",
    )
    p.add_argument("what", choices=["imu", "platform", "level", "yaw"])
    p.add_argument(
        "--seconds", type=float, default=180.0, help="yaw: compensating at sea this long"
    )
    p.add_argument("--node", help="the IMU board (default: the site's)")
    p.add_argument(
        "--force", action="store_true", help="store the offsets now, whatever CALIB_STAT says"
    )
    _broker_args(p, 600.0)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("ports", help="the serial ports, with their /dev/serial/by-id names")
    p.set_defaults(func=cmd_ports)

    p = sub.add_parser(
        "flash",
        help="flash MicroPython (esptool; v1.22 or later checked)",
        description=_rig_module("flash").__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("target", help="a serial port, or a board of the site")
    p.add_argument("image", help="the MicroPython image, e.g. ESP32_GENERIC-20241129-v1.24.1.bin")
    p.add_argument("--chip", default="esp32", help="esptool --chip (default esp32)")
    p.add_argument("--baud", type=int, default=460800, help="write speed (default 460800)")
    p.add_argument("--no-erase", action="store_true", help="skip erase-flash")
    p.add_argument("--dry-run", action="store_true", help="print the esptool commands only")
    _site_args(p, secrets=False)
    p.set_defaults(func=cmd_flash)

    p = sub.add_parser(
        "site", help="check a site file, print a board.json, write the broker's files"
    )
    ss = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    c = ss.add_parser("check", help="validate the site (and its secrets, if present)")
    c.add_argument("site")
    c.add_argument("--secrets", help="secrets file (default: <site>.secrets.json)")
    j = ss.add_parser("board-json", help="print a board's board.json (passwords masked)")
    j.add_argument("site")
    j.add_argument("node")
    j.add_argument("--secrets", help="secrets file (default: <site>.secrets.json)")
    j.add_argument("--show-secrets", action="store_true", help="do not mask the passwords")
    m = ss.add_parser("mosquitto", help="write the broker's passwd, acl and stewart.conf")
    m.add_argument("site")
    m.add_argument("--secrets", help="secrets file (default: <site>.secrets.json)")
    m.add_argument("--out", required=True, help="directory to write them into")
    m.add_argument("--conf-dir", help="where passwd and acl will be installed (default: --out)")
    m.add_argument(
        "--listener", help='listener line instead of the template\'s, e.g. "1883 192.168.1.10"'
    )
    p.set_defaults(func=cmd_site)

    for name, (_, text) in DELEGATED.items():
        sub.add_parser(name, help=text, add_help=False)
    return ap


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        return _delegate(argv[0], argv[1:])
    args = build_parser().parse_args(argv)
    for name in COMMAND_MODULES[args.subcommand]:
        _rig_module(name)
    # The errors of every module now loaded (site loads image, for one).
    errors = {cls: getattr(sys.modules[m], cls) for m, cls in COMMAND_ERRORS if m in sys.modules}
    try:
        return args.func(args)
    except tuple(errors.values()) as e:
        _say(str(e))
        return EXIT_USAGE if isinstance(e, errors.get("SiteError", ())) else 1


def run():
    """The console script."""
    exit_cleanly(main)


def exit_cleanly(main_function):
    """sys.exit(main_function()), with a clean end on a closed pipe (`| head`: no
    BrokenPipeError traceback) and on Ctrl-C (130)."""
    try:
        rc = main_function()
        sys.stdout.flush()
    except KeyboardInterrupt:
        rc = 130
    except BrokenPipeError:
        rc = 141  # as a shell reports SIGPIPE; nothing more can be said on that pipe
    if rc == 141 or _stdout_closed():
        devnull = os.open(os.devnull, os.O_WRONLY)  # the interpreter's last flush goes there
        os.dup2(devnull, sys.stdout.fileno())
    sys.exit(rc)


def _stdout_closed():
    try:
        sys.stdout.flush()
        return False
    except (BrokenPipeError, ValueError):
        return True


if __name__ == "__main__":
    run()
