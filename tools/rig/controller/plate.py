"""The top plate, as the controller sees it (docs/CALIBRATION.md): the top IMU's residual,
the slow trim and the base IMU's mounting yaw estimated at sea, the calibration in use, and
a calibration procedure run in DRIVE instead of the compensation. Functions of the
PlatformController (sequencer.py), as holds.py's."""

from tools.geometry import kinematics as K
from tools.rig.controller.attitude import AttitudeEstimator
from tools.rig.controller.correction import BaseMounting, PlateCorrection
from tools.rig.controller.mount_yaw import MountYaw
from tools.rig.controller.residual import Residual
from tools.rig.controller.states import State
from tools.rig.controller.trim import Trim

UP = (0.0, 0.0, 1.0)
__all__ = [
    "BaseMounting",
    "attach_top_imu",
    "on_base_imu",
    "on_top_imu",
    "on_top_raw",
    "procedure_step",
    "use_calibration",
]


def attach_top_imu(ctl, c):
    """With a top plate's IMU board (config `top_imu`: optional, not watched), the residual
    it measures, the trim and the mounting yaw's estimate; None without one."""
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
    # a top IMU board in AMG publishes no fused orientation (FACTS A8): the controller's own
    # estimate of its raw stream stands in for it (attitude.py, as for the base's)
    ctl.top_attitude = None if ctl.residual is None else AttitudeEstimator()
    ctl.top_fused_t = None  # when the top IMU's own fusion was last heard
    ctl.base_vertical = UP  # the vertical the calibration saw (use_calibration)
    ctl.mount_yaw = None
    if ctl.residual is not None and c["mount_yaw"]:
        ctl.mount_yaw = MountYaw(
            c["mount_yaw_tau_s"],
            c["mount_yaw_window_s"],
            c["mount_yaw_rate_deg_s"],
            c["mount_yaw_limit_deg"],
            silent_s=c["top_imu_silent_s"],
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
        r, p, y = cal.base_imu  # its yaw (calibrate yaw's) about the vertical it saw
        ctl.base_mounting = BaseMounting((r, p, 0.0), y, cal.vertical() or UP)
        ctl.law.correction = PlateCorrection(cal.plate)
        if ctl.residual is not None:  # the top IMU's mounting on the plate, if known
            top = cal.top_imu if cal.levels == "plate" and cal.top_imu else (0.0, 0.0, 0.0)
            ctl.residual.set_mountings(ctl.base_mounting.m, K.rot_zyx(*top))
    ctl.base_vertical = UP if cal is None else cal.vertical() or UP
    if ctl.mount_yaw is not None:  # from the calibration's yaw
        r, p, y = ctl.base_mounting.rpy
        ctl.mount_yaw.reset(K.rot_zyx(r, p, 0.0), y)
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


def on_top_imu(ctl, body, now, own=False):
    """A top IMU sample (own: the controller's estimate of its raw stream, not the chip's
    fusion): the residual measured, the trim moved on, the residual published."""
    if not own:
        ctl.top_fused_t = now
    r_base = None if ctl.last_q is None else K.quat_to_matrix(ctl.last_q)
    pose = ctl.last_cmd.pose if ctl.last_cmd is not None and ctl.state == State.DRIVE else None
    ctl.residual.on_sample(body, now, r_base, pose)
    if ctl.trim is not None and pose is not None and ctl.procedure is None:
        ctl.law.correction.set_trim(*ctl.trim.update(ctl.residual, now))
    if ctl.residual.due(now):
        d = ctl.residual.report(now)
        d["stamp"] = (body.get("header") or {}).get("stamp")
        ctl.publish(ctl.prefix + "/controller/residual", d)


def on_base_imu(ctl, gyro, now):
    """A base IMU sample's gyro (its own frame) for the mounting yaw's estimate."""
    if ctl.mount_yaw is not None:
        ctl.mount_yaw.on_base(gyro, now)


def on_top_raw(ctl, body, now):
    """A top IMU raw sample: its specific force (the trim's, the calibrations'); the
    controller's own attitude estimate of it, which stands in for the chip's fusion when
    that is silent (the board in AMG); its gyro: the plate's rate, from which the base IMU's
    mounting yaw moves on (mount_yaw.py) and is used from then on (the base's attitude the
    law uses, the residual's base)."""
    res, est = ctl.residual, ctl.mount_yaw
    res.on_raw(body, now)
    if res.rate is None or res.force_t != now:
        return
    top = ctl.top_attitude
    stamp = (body.get("header") or {}).get("stamp")
    q = top.update(res.rate, res.force, stamp if isinstance(stamp, (int, float)) else None)
    if ctl.top_fused_t is None or now - ctl.top_fused_t > res.silent_s:
        w, x, y, z = q
        on_top_imu(
            ctl,
            {"header": body.get("header"), "orientation": {"w": w, "x": x, "y": y, "z": z}},
            now,
            own=True,
        )
    if est is None:
        return
    if ctl.top_fused_t is not None and now - ctl.top_fused_t <= res.silent_s:
        est.hold("the top IMU runs a fusion mode: its rates held at zero under slow motion")
        return
    cmd = ctl.last_cmd
    if ctl.state != State.DRIVE or cmd is None or ctl.procedure is not None:
        est.hold("not driving")
        return
    if cmd.ramp < 1.0 or ctl.gap is not None:
        est.hold("ramping in" if cmd.ramp < 1.0 else "the streams in a gap")
        return
    pose = cmd.pose
    b = top.bias
    rate = (res.rate[0] - b[0], res.rate[1] - b[1], res.rate[2] - b[2])
    plate_rate = K.mat_vec(K.rot_xyz(pose[3], pose[4], pose[5]), K.mat_vec(res.top_mounting, rate))
    before = est.yaw
    yaw = est.update(plate_rate, now)
    if yaw != before:
        r, p, _ = ctl.base_mounting.rpy
        ctl.base_mounting = BaseMounting((r, p, 0.0), yaw, ctl.base_vertical)
        res.set_mountings(ctl.base_mounting.m, res.top_mounting)
