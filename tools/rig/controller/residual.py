"""The residual, measured: the top plate's tilt as a second IMU board on it measures it.

With `top_imu` configured (its node name; it publishes sensor_msgs/Imu on <prefix>/<node>,
SPEC §9.2), every one of its samples gives
  - the top plate in the world: R_top = R_imu2 · M_topᵀ (M_top its mounting on the plate,
    from the calibration; identity without one): its tilt from level (the angle of its z axis
    from the vertical) and its ZYX roll and pitch;
  - the top plate against the base: R_rel = R_baseᵀ · R_top, R_base = R_imu · M_baseᵀ (the
    base IMU's latest sample, its mounting from the calibration): roll and pitch;
  - the model's disagreement: the angle between the top plate's z axis measured and the one
    the model expects, R_base · R_pose · ẑ (R_pose the commanded pose's rotation: what the
    controller believes the legs made); gravity's direction only, no heading (the two chips'
    headings are their magnetometers': not to be trusted against each other). The trim
    freezes beyond a bound;
  - the mean tilt: the top plate's roll and pitch through a first-order low-pass
    (`residual_tau_s`), its tilt.
Its raw stream (<topic>/raw) gives the specific force (on_raw): the vertical the
calibrations and the trim use. The controller publishes them on
<prefix>/controller/residual at `residual_hz` (the recordings' /residual/measured) and in
its status ("residual"). Without a top IMU, or with it
silent for more than `top_imu_silent_s`, the status says the residual is not measured, and
why.
"""

import math

from tools.geometry import kinematics as K

DEG = math.pi / 180.0
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _vector(v):
    """(x, y, z) floats of a geometry_msgs/Vector3 payload, or None."""
    try:
        v = (float(v["x"]), float(v["y"]), float(v["z"]))
    except (KeyError, TypeError, ValueError):
        return None
    return v if all(math.isfinite(x) for x in v) else None


def tilt_of(r):
    """Angle (rad) of the z axis of r (row-major 9-tuple) from the vertical."""
    return math.acos(max(-1.0, min(1.0, r[8])))


def angle_of_axes(a, b):
    """The angle (rad) between the z axes of rotations a and b (row-major 9-tuples)."""
    return math.acos(max(-1.0, min(1.0, a[2] * b[2] + a[5] * b[5] + a[8] * b[8])))


def imu_matrix(body):
    """R (row-major 9-tuple) of a sensor_msgs/Imu payload's orientation, or None."""
    try:
        q = K.quat_normalize(K.quat_from_msg(body["orientation"]))
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(x) for x in q):
        return None
    return K.quat_to_matrix(q)


class Residual:
    """The top IMU's measurement of the top plate (see the module docstring)."""

    def __init__(self, node, topic, tau_s=5.0, silent_s=0.5, every_s=0.1):
        self.node = node
        self.topic = topic  # below the prefix
        self.tau_s = tau_s
        self.silent_s = silent_s
        self.every_s = every_s
        self.base_mounting = IDENTITY  # M_base, M_top (row-major 9-tuples): calibration's
        self.top_mounting = IDENTITY
        self.samples = 0
        self.bad = 0
        self.last_t = None
        self.last_raw = None  # the top IMU's own R (no mounting taken out)
        self.top = None  # R_top (world)
        self.rel = None  # R_rel (base)
        self.disagreement = None  # rad
        self.mean = None  # (roll, pitch) rad, low-passed
        self._published = None
        self.force = None  # <topic>/raw's last specific force (m/s², its frame), and when
        self.force_t = None
        self.rate = None  # ... and its gyro (rad/s, its frame; mount_yaw.py)

    def set_mountings(self, base, top):
        self.base_mounting, self.top_mounting = tuple(base), tuple(top)

    def base_rotation(self, r_imu):
        """The base in the world from the base IMU's R."""
        return K.mat_mul(r_imu, K.transpose(self.base_mounting))

    def fresh(self, now):
        return self.last_t is not None and now - self.last_t <= self.silent_s

    def on_raw(self, body, now):
        """One <topic>/raw sample: its specific force (calibrate.py's vertical) and its gyro
        (mount_yaw.py's plate rate; None without one)."""
        if not isinstance(body, dict):
            body = {}
        f = _vector(body.get("linear_acceleration"))
        if f is None:
            self.bad += 1
            return
        self.force, self.force_t = f, now
        self.rate = _vector(body.get("angular_velocity"))

    def force_fresh(self, now):
        return self.force_t is not None and now - self.force_t <= self.silent_s

    def on_sample(self, body, now, r_base_imu, pose):
        """One top IMU sample; r_base_imu: the base IMU's latest R (None: none yet); pose: the
        commanded pose (None: not driving)."""
        r_imu = imu_matrix(body)
        if r_imu is None:
            self.bad += 1
            return
        dt = 0.0 if self.last_t is None else now - self.last_t
        self.last_raw = r_imu
        self.samples += 1
        self.last_t = now
        top = self.top = K.mat_mul(r_imu, K.transpose(self.top_mounting))
        roll, pitch, _ = K.zyx_from_matrix(top)
        if self.mean is None or dt <= 0 or dt > self.silent_s:
            self.mean = (roll, pitch)
        else:
            k = dt / (self.tau_s + dt)
            self.mean = (
                self.mean[0] + k * (roll - self.mean[0]),
                self.mean[1] + k * (pitch - self.mean[1]),
            )
        self.rel = None
        self.disagreement = None
        if r_base_imu is not None:
            base = self.base_rotation(r_base_imu)
            self.rel = K.mat_mul(K.transpose(base), top)
            if pose is not None:
                model = K.mat_mul(base, K.rot_xyz(pose[3], pose[4], pose[5]))
                self.disagreement = angle_of_axes(model, top)

    def mean_tilt(self):
        """The low-passed tilt (rad) of the top plate, or None."""
        if self.mean is None:
            return None
        return tilt_of(K.rot_zyx(self.mean[0], self.mean[1], 0.0))

    def report(self, now):
        """The measurement as a dict (degrees), or why there is none."""
        if not self.fresh(now):
            return {
                "measured": False,
                "why": "top IMU %s %s"
                % (self.node, "silent" if self.last_t is not None else "not heard yet"),
            }
        roll, pitch, _ = K.zyx_from_matrix(self.top)
        d = {
            "measured": True,
            "node": self.node,
            "tilt_deg": round(tilt_of(self.top) / DEG, 4),
            "roll_deg": round(roll / DEG, 4),
            "pitch_deg": round(pitch / DEG, 4),
            "mean_roll_deg": round(self.mean[0] / DEG, 4),
            "mean_pitch_deg": round(self.mean[1] / DEG, 4),
            "mean_tilt_deg": round(self.mean_tilt() / DEG, 4),
        }
        if self.rel is not None:
            rr, rp, _ = K.zyx_from_matrix(self.rel)
            d["rel_roll_deg"] = round(rr / DEG, 4)
            d["rel_pitch_deg"] = round(rp / DEG, 4)
        if self.disagreement is not None:
            d["model_disagreement_deg"] = round(self.disagreement / DEG, 4)
        return d

    def due(self, now):
        """True (and noted) when the next /residual message is due."""
        if not self.fresh(now):
            return False
        if self._published is not None and now - self._published < self.every_s:
            return False
        self._published = now
        return True


def not_measured():
    return {"measured": False, "why": "no top IMU (config top_imu)"}
