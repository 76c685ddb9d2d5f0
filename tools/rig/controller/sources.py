"""Where the control law's attitude comes from (`attitude`, docs/ATTITUDE.md):
    "auto"  (the default) whichever the IMU board's mode gives: "own" when it reports AMG
            (raw rates: the estimate needs them), "chip" in a fusion mode;
    "chip"  stewart/imu: the BNO055's own fusion (its quaternion and fused rates), as before;
    "own"   stewart/imu/raw: this project's estimate (attitude.py) from the raw gyroscope and
            accelerometer (the IMU board in AMG mode: rates a fusion mode holds at zero under
            slow motion, FACTS A8), with the site's lever arm and stewart/speed.
Both run whichever drives the law: the estimate is published beside the chip's fusion (a
recording has both), and the status shows both.

Each message becomes a Sample for the law, or None (not the source that drives), or raises
ValueError (a malformed or non-finite message). stewart/speed (geometry_msgs/TwistStamped,
SPEC §9.2) feeds the estimate's turn compensation; its age is counted on the IMU's clock
(the last raw sample's stamp when it arrives), so the bridge's clock does not matter.
"""

import math

from tools.geometry import kinematics as K
from tools.rig.controller.attitude import AttitudeEstimator, heading_of

SOURCES = ("auto", "chip", "own")
TOPICS = ("imu", "imu/raw", "speed")  # under the prefix
G = 9.80665


class Sample:
    """What one IMU message gives the law: q (w, x, y, z) body -> world, ω_b (rad/s), the
    linear acceleration (m/s², body, gravity removed), stamp (s or None)."""

    __slots__ = ("q", "omega", "acc", "stamp")

    def __init__(self, q, omega, acc, stamp):
        self.q, self.omega, self.acc, self.stamp = q, omega, acc, stamp


def _xyz(d, key):
    v = d.get(key) or {}
    return (float(v.get("x", 0.0)), float(v.get("y", 0.0)), float(v.get("z", 0.0)))


def _stamp(body):
    s = (body.get("header") or {}).get("stamp")
    return float(s) if isinstance(s, (int, float)) and not isinstance(s, bool) else None


def _finite(*vectors):
    if not all(math.isfinite(x) for v in vectors for x in v):
        raise ValueError("not finite")


class AttitudeSources:
    def __init__(self, cfg):
        if cfg["attitude"] not in SOURCES:
            raise ValueError("attitude: auto, chip or own")
        self.requested = cfg["attitude"]
        self._use("chip" if self.requested == "auto" else self.requested)
        self._warned_mode = None
        est = dict(cfg.get("estimator") or {})
        est["lever_arm"] = tuple(float(x) for x in cfg["lever_arm"])
        self.estimator = AttitudeEstimator(est)
        self.chip_q = None  # the chip's last quaternion
        self.own_q = None  # the estimate's last
        self.raw_stamp = None
        self.force = None  # stewart/imu/raw's last specific force (m/s², the chip's frame)
        self.speed = None  # (vx, vy) last published

    def on_message(self, sub, body):
        """One stewart/imu, stewart/imu/raw or stewart/speed message (a dict): a Sample when
        it drives the law, else None; ValueError when malformed."""
        try:
            if sub == "imu":
                return self._chip(body)
            if sub == "imu/raw":
                return self._raw(body)
            return self._speed(body)
        except (KeyError, TypeError, AttributeError) as e:
            raise ValueError("malformed %s: %r" % (sub, e)) from None

    def _chip(self, body):
        q = K.quat_normalize(K.quat_from_msg(body["orientation"]))
        omega = _xyz(body, "angular_velocity")
        acc = _xyz(body, "linear_acceleration")
        _finite(q, omega, acc)
        self.chip_q = q
        return Sample(q, omega, acc, _stamp(body)) if self.source == "chip" else None

    def _raw(self, body):
        gyro = _xyz(body, "angular_velocity")
        f = _xyz(body, "linear_acceleration")
        _finite(gyro, f)
        stamp = _stamp(body)
        self.force = f  # the specific force (m/s², the chip's frame): calibrate.py's vertical
        est = self.estimator
        q = est.update(gyro, f, stamp)
        self.own_q = q
        self.raw_stamp = stamp
        if self.source != "own":
            return None
        b = est.bias
        omega = (gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2])
        r = K.quat_to_matrix(q)  # the linear acceleration: the specific force less gravity
        acc = (f[0] - G * r[6], f[1] - G * r[7], f[2] - G * r[8])
        return Sample(q, omega, acc, stamp)

    def _speed(self, body):
        v = _xyz(body.get("twist") or {}, "linear")
        _finite(v)
        self.speed = (v[0], v[1])
        if self.raw_stamp is not None:
            self.estimator.set_speed(self.raw_stamp, v[0], v[1])
        return None

    def _use(self, source):
        self.source = source
        self.topic = "imu" if source == "chip" else "imu/raw"  # below the prefix

    def on_imu_mode(self, mode):
        """The IMU board reported its mode: with "auto" the source follows it (a line to log
        when it changed), else a warning when the mode does not suit the source (once per
        mode); None when there is nothing to say."""
        if self.requested != "auto":
            return self.mode_mismatch(mode)
        if mode is None:
            return None
        source = "own" if mode == "AMG" else "chip"
        if source == self.source and self._warned_mode is not None:
            return None
        self._warned_mode = mode
        self._use(source)
        return "attitude auto: %s (the IMU board runs %s)" % (source, mode)

    def mode_mismatch(self, mode):
        """A warning (once per mode) when the IMU board's mode does not suit the source:
        own wants AMG (a fusion mode's rates are held at zero under slow motion, FACTS A8),
        chip a fusion mode (AMG publishes no stewart/imu); None when it does."""
        if mode is None or mode == self._warned_mode:
            return None
        fits = (mode == "AMG") == (self.source == "own")
        if fits:
            return None
        self._warned_mode = mode
        if self.source == "own":
            return (
                "attitude own, but the IMU board runs %s: its rates are the fusion's, held at "
                "zero under slow motion (FACTS A8); set its imu.mode to AMG" % mode
            )
        return "attitude chip, but the IMU board runs AMG: no stewart/imu (use --attitude own)"

    # -- what the controller publishes and reports ----------------------------------------------
    def estimate_message(self, seq):
        """stewart/controller/attitude: the estimate as geometry_msgs/QuaternionStamped (the
        raw sample's stamp), with the gyro bias (rad/s) and whether it counts as turning."""
        w, x, y, z = self.own_q
        b = self.estimator.bias
        return {
            "header": {"seq": seq, "stamp": self.raw_stamp, "frame_id": "world"},
            "quaternion": {"x": x, "y": y, "z": z, "w": w},
            "gyro_bias": {"x": b[0], "y": b[1], "z": b[2]},
            "turning": self.estimator.turning,
            "speed_known": self.estimator.speed_known(self.raw_stamp),
        }

    def status(self):
        def rpy(q):
            if q is None:
                return None
            r, p, _ = K.quat_to_rpy(q)
            return {
                "roll": round(math.degrees(r), 3),
                "pitch": round(math.degrees(p), 3),
                "heading": round(math.degrees(heading_of(q)), 2),
            }

        est = self.estimator
        return {
            "source": self.source,
            "requested": self.requested,
            "chip_deg": rpy(self.chip_q),
            "own_deg": rpy(self.own_q),
            "gyro_bias_deg_s": [round(math.degrees(v), 4) for v in est.bias],
            "turning": est.turning,
            "speed_m_s": None if self.speed is None else [round(v, 3) for v in self.speed],
            "restarts": est.restarts,
        }
