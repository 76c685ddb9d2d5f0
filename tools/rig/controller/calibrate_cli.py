"""`stewart calibrate platform`, `stewart calibrate level` and `stewart calibrate yaw`
(docs/CALIBRATION.md): the controller over paho with a calibration procedure (calibrate.py)
in place of the compensation, or (yaw) compensating at sea with the base IMU's mounting yaw
estimated (mount_yaw.py); the result written beside the site (site/<rig>.calibration.json).

    stewart calibrate platform --site site/thesis-rig.json     # the boat still, a top IMU
    stewart calibrate level --site site/thesis-rig.json        # a spirit level on the plate
    stewart calibrate yaw --site site/thesis-rig.json          # at sea, a top IMU in AMG

calibrate level reads the operator's jogs from the terminal, one per line: `r+0.05` (roll
by +0.05°), `p-0.1` (pitch), `ok` (the spirit level reads level: average and store), `q`
(give up, nothing stored).
"""

import math
import re
import sys
import threading

from tools.rig import site as site_mod
from tools.rig.controller import calibration_file
from tools.rig.controller.calibrate import LevelCalibration, PlatformCalibration
from tools.rig.controller.cli import ConfigError, build_parser, config_from_args
from tools.rig.controller.link import run_with_paho
from tools.rig.controller.sequencer import PlatformController
from tools.rig.controller.states import State
from tools.rig.controller.status import format_status

JOG = re.compile(r"^\s*([rp])\s*([+-]\s*\d+(?:\.\d*)?)\s*$")
YAW_SECONDS = 180.0  # calibrate yaw: at sea this long (the estimate's time constant is 30 s)
JOG_HELP = "jog: r+0.05 / p-0.1 (degrees), ok when the spirit level reads level, q to give up"


def parse_jog(line):
    """(droll, dpitch) rad, "ok", "quit" or None (not understood) from an operator's line."""
    text = line.strip().lower()
    if text in ("ok", "y", "yes"):
        return "ok"
    if text in ("q", "quit"):
        return "quit"
    m = JOG.match(text)
    if not m:
        return None
    d = math.radians(float(m.group(2).replace(" ", "")))
    return (d, 0.0) if m.group(1) == "r" else (0.0, d)


def _operator(procedure, ctl_box, lines, out):
    """Feeds the operator's lines to a LevelCalibration (a reader thread)."""
    out(JOG_HELP)
    for line in lines:
        got = parse_jog(line)
        if got is None:
            out("not understood: %r (%s)" % (line.strip(), JOG_HELP))
        elif got == "quit":
            if ctl_box:
                ctl_box[0].stop("calibrate level: given up by the operator")
            return
        elif got == "ok":
            procedure.confirm()
            out("confirmed: averaging %.0f s" % procedure.average_s)
            return
        else:
            procedure.jog(*got)
            out(
                "platform at roll %+.3f° pitch %+.3f°"
                % tuple(math.degrees(v) for v in (procedure.roll, procedure.pitch))
            )


def run(what, site_path, out=print, lines=None):
    """Calibrate (`what`: "platform" or "level") the rig of `site_path`; returns the exit
    code (0: stored)."""
    args = build_parser().parse_args(["--site", site_path, "--quiet"])
    try:
        cfg, (host, port), user, password = config_from_args(args)
        rig = site_mod.load(site_path).rig
    except (ConfigError, site_mod.SiteError) as e:
        out("calibrate %s: %s" % (what, e))
        return 2
    if what == "platform" and not cfg.get("top_imu"):
        out(
            'calibrate platform needs a top IMU (a board with "mount": "top" in %s); '
            "without one: stewart calibrate level" % site_path
        )
        return 2
    cfg.update(rig=rig, trim=False)
    procedure = LevelCalibration()
    if what == "platform":
        procedure = PlatformCalibration(top_on_plate=_top_on_plate(site_path, rig, out))
    box = []

    def on_status(d):
        if d["state"] in ("STOPPED", "ABORTED"):
            out(format_status(d))

    def make(publish, now):
        ctl = PlatformController(publish, now, cfg, on_status=on_status, log=out)
        ctl.procedure = procedure
        box.append(ctl)
        return ctl

    if what == "level":
        threading.Thread(
            target=_operator, args=(procedure, box, lines or sys.stdin, out), daemon=True
        ).start()
    else:
        out(
            "calibrate platform: %d poses, about %.0f s, the boat still"
            % (len(procedure.stations), procedure.duration_s)
        )
    code = run_with_paho(make, host, port, user, password, prefix=cfg["prefix"])
    ctl = box[0] if box else None
    if code != 0 or ctl is None or ctl.procedure_result is None:
        out("calibrate %s: nothing stored (%s)" % (what, ctl.reason if ctl else "no controller"))
        return 1
    cal, report = ctl.procedure_result
    path = calibration_file.save(cal, calibration_file.path_beside(site_path))
    for line in describe(cal, report):
        out(line)
    out("calibration written to %s: `stewart run` uses it from now on" % path)
    return 0


def run_yaw(site_path, seconds=YAW_SECONDS, out=print):
    """`stewart calibrate yaw`: compensate `seconds` at sea with the base IMU's mounting yaw
    estimated (mount_yaw.py), then store the yaw it reached in the site's calibration file
    (with_yaw: base_imu_deg's yaw, fit.yaw_at_sea); returns the exit code (0: stored)."""
    args = build_parser().parse_args(["--site", site_path, "--quiet"])
    try:
        cfg, (host, port), user, password = config_from_args(args)
        rig = site_mod.load(site_path).rig
    except (ConfigError, site_mod.SiteError) as e:
        out("calibrate yaw: %s" % e)
        return 2
    if not cfg.get("top_imu"):
        out('calibrate yaw needs a top IMU (a board with "mount": "top" in %s)' % site_path)
        return 2
    path = calibration_file.path_beside(site_path)
    cal, note = calibration_file.load_or_design(path, rig)
    if cal is None:
        out("calibrate yaw: %s: calibrate level or platform first (the base IMU's tilt)" % note)
        return 2
    cfg.update(rig=rig, mount_yaw=True)
    got = {}

    def on_poll(ctl):  # after `seconds` of DRIVE: what the estimate says, then stop
        t0 = ctl.drive_t0
        if got or ctl.state != State.DRIVE or t0 is None or ctl.now() - t0 < seconds:
            return
        est = ctl.mount_yaw
        got.update(est.report(ctl.residual.force_fresh(ctl.now())), updates=est.updates)
        got["yaw"] = est.yaw
        ctl.stop("calibrate yaw: %.0f s at sea" % seconds)

    def make(publish, now):
        ctl = PlatformController(publish, now, cfg, log=out)
        ctl.use_calibration(cal, note)
        return ctl

    out("calibrate yaw: compensating %.0f s at sea, from %s" % (seconds, note))
    run_with_paho(make, host, port, user, password, prefix=cfg["prefix"], on_poll=on_poll)
    return store_yaw(cal, got, path, seconds, out)


def store_yaw(cal, got, path, seconds, out=print):
    """Store the yaw calibrate yaw reached (`got`: the estimate's report, its `yaw` (rad)
    and `updates`) into `cal` at `path`; 1 (nothing stored) when it never followed a fit."""
    if not got or not got.get("updates"):
        why = got.get("frozen") if got else "the controller stopped before"
        out("calibrate yaw: nothing stored (the estimate never moved: %s)" % why)
        return 1
    at_sea = {k: got[k] for k in ("yaw_deg", "fit_deg", "lag_ms", "misfit", "frozen")}
    at_sea.update(seconds=seconds, created=calibration_file.utc_now())
    saved = calibration_file.save(calibration_file.with_yaw(cal, got["yaw"], at_sea), path)
    out(
        "base IMU mounting yaw %+.3f° (was %+.3f°; the fit %s, %s)"
        % (
            got["yaw_deg"],
            math.degrees(cal.base_imu[2]),
            "-" if got["fit_deg"] is None else "%+.3f°" % got["fit_deg"],
            "still moving: " + got["frozen"] if got["frozen"] else "following it",
        )
    )
    out("calibration written to %s: `stewart run` starts from it from now on" % saved)
    return 0


def _top_on_plate(site_path, rig, out):
    """The top IMU's mounting on the plate from the calibration in use (a level one found
    it), or None: calibrate platform then levels the plate, else the top IMU."""
    cal, _ = calibration_file.load_or_design(calibration_file.path_beside(site_path), rig)
    if cal is None or cal.levels != "plate" or cal.top_imu is None:
        out(
            "calibrate platform: the top IMU's mounting on the plate is not known: it levels "
            "the top IMU (calibrate level first, with the top IMU, to level the plate)"
        )
        return None
    out(
        "calibrate platform: the top IMU's mounting on the plate from %s: it levels the plate"
        % cal.describe()
    )
    return cal.top_imu


def describe(cal, report):
    """Lines for a person: what was found, how well, what could not be seen."""
    d = cal.as_dict()
    lines = [
        "base IMU mounting roll %+.3f pitch %+.3f yaw %+.3f°" % tuple(d["base_imu_deg"]),
        "plate correction roll %+.3f pitch %+.3f°" % tuple(d["plate_deg"]),
    ]
    if d["top_imu_deg"] is not None:
        lines.append(
            "top IMU %s roll %+.3f pitch %+.3f yaw %+.3f°"
            % (
                ("on the plate" if cal.levels == "plate" else "through the plate"),
                *d["top_imu_deg"],
            )
        )
    lines.append("levels the %s" % ("plate" if cal.levels == "plate" else "top IMU"))
    if "residual_rms_deg" in report:
        lines.append(
            "fit: %d stations, residual %.4f° rms, condition %s"
            % (report["stations"], report["residual_rms_deg"], report["condition"])
        )
    lines.append("observable: " + "; ".join(report["observable"]))
    lines.append("not observable: " + "; ".join(report["not_observable"]))
    return lines
