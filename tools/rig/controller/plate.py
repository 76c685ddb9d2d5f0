"""The top plate, as the controller sees it (docs/CALIBRATION.md): the top IMU's residual
and the slow trim, the calibration in use, and a calibration procedure run in DRIVE instead
of the compensation. Functions of the PlatformController (sequencer.py), as holds.py's."""

from tools.geometry import kinematics as K
from tools.rig.controller.correction import BaseMounting, PlateCorrection
from tools.rig.controller.residual import Residual
from tools.rig.controller.states import State
from tools.rig.controller.trim import Trim

__all__ = ["BaseMounting", "attach_top_imu", "on_top_imu", "procedure_step", "use_calibration"]


def attach_top_imu(ctl, c):
    """With a top plate's IMU board (config `top_imu`: optional, not watched), the residual
    it measures and the trim; None without one."""
    ctl.residual = None
    if c["top_imu"]:
        ctl.residual = Residual(
            c["top_imu"],
            c["top_imu"],
            c["residual_tau_s"],
            c["top_imu_silent_s"],
            1.0 / c["residual_hz"],
        )
    ctl.trim = None
    if ctl.residual is not None and c["trim"]:
        ctl.trim = Trim(
            c["trim_tau_s"], c["trim_rate_deg_s"], c["trim_limit_deg"], c["trim_disagree_deg"]
        )


def use_calibration(ctl, cal, note=None):
    """Use a calibration_file.Calibration from now on (None: the design; `note`: why)."""
    ctl.calibration = cal
    if cal is None:
        ctl.calibration_note = note or "design (no calibration)"
        ctl.base_mounting = BaseMounting()
        ctl.law.correction = PlateCorrection()
        if ctl.residual is not None:
            ctl.residual.set_mountings(ctl.base_mounting.m, K.rot_zyx(0.0, 0.0, 0.0))
    else:
        ctl.calibration_note = cal.describe()
        ctl.base_mounting = BaseMounting(cal.base_imu)
        ctl.law.correction = PlateCorrection(cal.plate)
        if ctl.residual is not None:  # the top IMU's mounting on the plate, if known
            top = cal.top_imu if cal.levels == "plate" and cal.top_imu else (0.0, 0.0, 0.0)
            ctl.residual.set_mountings(ctl.base_mounting.m, K.rot_zyx(*top))
    ctl.log("controller: geometry: %s" % ctl.calibration_note)


def procedure_step(ctl, stamp, now):
    """A calibration's pose (calibrate.py) through the limiter; its result when done."""
    t = stamp if stamp is not None else now
    prev, ctl._procedure_t = ctl._procedure_t, t
    dt = t - prev if prev is not None and 0 < t - prev <= 0.2 else ctl.cfg["nominal_dt"]
    got = ctl.procedure.command(ctl, t)
    if got is None:
        try:
            ctl.procedure_result = ctl.procedure.result(ctl.cfg.get("rig", ""))
        except ValueError as e:
            return ctl.abort(str(e))
        return ctl.stop("calibrate %s done" % ctl.procedure.name)
    cmd = ctl.law.pose_command(got[0], got[1], dt)
    ctl.last_cmd = cmd
    dot = cmd.set_point_dot if ctl.cfg["feed_forward"] else None
    ctl._send_setpoints(cmd.set_point, dot, t, now)


def on_top_imu(ctl, body, now):
    """A top IMU sample: the residual measured, the trim moved on, the residual published."""
    r_base = None if ctl.last_q is None else K.quat_to_matrix(ctl.last_q)
    pose = ctl.last_cmd.pose if ctl.last_cmd is not None and ctl.state == State.DRIVE else None
    ctl.residual.on_sample(body, now, r_base, pose)
    if ctl.trim is not None and pose is not None and ctl.procedure is None:
        ctl.law.correction.set_trim(*ctl.trim.update(ctl.residual, now))
    if ctl.residual.due(now):
        d = ctl.residual.report(now)
        d["stamp"] = (body.get("header") or {}).get("stamp")
        ctl.publish(ctl.prefix + "/controller/residual", d)
