"""The project's own attitude estimate from the IMU board's raw gyroscope and accelerometer
(docs/ATTITUDE.md).

Gyro-dominant: x-io Technologies' Fusion AHRS (`imufusion`, the revised Madgwick filter: the
gyroscope integrated, the tilt pulled toward the accelerometer's vertical with gain K, i.e.
a time constant 1/K s; start-up ramp; acceleration rejection) does the integration and the
correction. Around it, what a boat needs and Fusion does not have:
  - gyro bias on the move: Fusion's own offset correction only learns while the sensor is
    still, which a boat never is; here the bias is the integral (gain `bias_gain`, 1/s²) of
    the same accelerometer residual Fusion corrects with (Mahony's PI filter), subtracted
    before the gyro enters Fusion;
  - the lever arm: an IMU at r (body frame, m, from the boat's centre of rotation) feels
    α×r + ω×(ω×r) on top of the boat's own acceleration (0.6 m/s² at 0.5 m on the thesis
    sea: the apparent vertical swings by 3.7°); α from a smoothing differentiator of the
    gyro centred LAG samples back, so that sample's accelerometer is the one compensated
    and then turned into Fusion's frame (_compensated); taken off before Fusion sees it;
  - the turn: a boat turning at ψ' with velocity v (the horizontal frame of its heading,
    from a speed topic, SPEC §9.2 stewart/speed) accelerates by ψ'·ẑ×v (6 °/s at 2 m/s:
    0.21 m/s², a 1.2° lean) plus the change of v; taken off too. Without a fresh speed, the
    correction's gain drops to `turn_gain` while the heading rate (low-passed) exceeds
    `turn_rate_deg_s`, and the bias is not learned: the lean builds up over 1/turn_gain s
    instead of 1/gain.
After a gap in the samples (longer than `gap_s`), Fusion re-enters its start-up ramp from
the last attitude (heading and bias kept): the tilt re-converges within its 3 s.

Units: gyro rad/s, accelerometer m/s² (specific force, gravity included: +g up at rest),
quaternions (w, x, y, z) body -> world (z up), as on the wire.
"""

import collections
import math

import imufusion
import numpy as np

G = 9.80665  # m/s² per g: Fusion takes the accelerometer in g
DEG = math.pi / 180.0
LAG = 2  # samples: the accelerometer compensated is this old (see _compensated)

DEFAULTS = {
    # Fusion's gain K (the accelerometer's time constant 1/K s) and the bias integral's
    # (1/s²; PI with ζ = K / (2·√bias_gain) = 0.7). With the lever arm taken off, what the
    # accelerometer leaves at the wave frequency is small, and the bias loop has to follow
    # the BNO055 model's wandering bias (up to 0.3 °/s over minutes: a ramp leaves a tilt
    # error of ramp / bias_gain). Tilt error rms on the chip model in AMG (0.5 m lever arm,
    # chip seeds 0/1/2, the sine sea, 20-60 s): K 0.5 ζ 1: 0.166/0.029/0.021°; K 1 ζ 0.7:
    # 0.026/0.015/0.015°; K 1.5 ζ 0.7: 0.019/0.016/0.017°; K 2: 0.021/0.019/0.021°; K 3:
    # 0.037/0.035/0.037°.
    "gain": 1.5,
    "bias_gain": 1.15,
    "bias_limit_deg_s": 2.0,  # the bias estimate is clamped to this (a residual after the
    # calibration's offsets; the emulated chip's wanders by up to 0.3 °/s, FACTS A7)
    "rejection_deg": 10.0,  # Fusion's acceleration rejection: a residual beyond this is ignored
    "rejection_timeout_s": 5.0,  # ... for at most this long
    "lever_arm": (0.0, 0.0, 0.0),  # m, body frame: the IMU from the boat's centre of rotation
    "turn_gain": 0.01,  # Fusion's gain while turning with no speed known (100 s)
    "turn_rate_deg_s": 1.5,  # |heading rate| (low-passed) that counts as turning
    "turn_tau_s": 1.0,  # s: that low-pass
    # s: entering a turn with no speed known, the bias goes back to what it was this long
    # before (the lean of the turn's first second, before the low-pass saw it, is no bias)
    "turn_rewind_s": 3.0,
    "speed_timeout_s": 2.0,  # s: a speed older than this is not used
    "gap_s": 0.1,  # s: samples further apart than this restart the tilt (start-up ramp)
    "nominal_dt": 0.01,  # s: the sample period when stamps are missing or doubtful
}


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _body_from_world(q, v):
    """Rᵀ·v for the body -> world rotation of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z)) * v[0] + 2 * (x * y + w * z) * v[1] + 2 * (x * z - w * y) * v[2],
        2 * (x * y - w * z) * v[0] + (1 - 2 * (x * x + z * z)) * v[1] + 2 * (y * z + w * x) * v[2],
        2 * (x * z + w * y) * v[0] + 2 * (y * z - w * x) * v[1] + (1 - 2 * (x * x + y * y)) * v[2],
    )


def _world_from_body(q, v):
    """R·v for the body -> world rotation of q = (w, x, y, z)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z)) * v[0] + 2 * (x * y - w * z) * v[1] + 2 * (x * z + w * y) * v[2],
        2 * (x * y + w * z) * v[0] + (1 - 2 * (x * x + z * z)) * v[1] + 2 * (y * z - w * x) * v[2],
        2 * (x * z - w * y) * v[0] + 2 * (y * z + w * x) * v[1] + (1 - 2 * (x * x + y * y)) * v[2],
    )


def heading_of(q):
    """The yaw (rad) of q: the world direction of its body x, projected on the horizontal."""
    w, x, y, z = q
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


class AttitudeEstimator:
    """One update() per raw IMU sample; `q` is the estimate, `bias` the gyro bias (rad/s)."""

    def __init__(self, config=None):
        c = dict(DEFAULTS)
        c.update(config or {})
        self.cfg = c
        self.lever_arm = tuple(float(x) for x in c["lever_arm"])
        self._settings = {
            k: imufusion.AhrsSettings(
                sample_rate=1.0 / c["nominal_dt"],
                convention=imufusion.CONVENTION_NWU,
                gain=gain,
                gyroscope_range=2000.0,  # the BNO055's range in every mode the board uses
                acceleration_rejection=c["rejection_deg"],
                magnetic_rejection=0.0,
                rejection_timeout=c["rejection_timeout_s"],
            )
            for k, gain in (("straight", c["gain"]), ("turn", c["turn_gain"]))
        }
        self.ahrs = imufusion.Ahrs()
        self._regime = "straight"
        self.ahrs.set_settings(self._settings["straight"])
        self.bias = (0.0, 0.0, 0.0)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.samples = 0
        self.restarts = 0  # start-up ramps after a gap
        self.turning = False
        self.heading_rate = 0.0  # rad/s, low-passed
        self._speed = None  # (stamp, vx, vy): the boat's velocity in its heading's frame
        self._speed_dot = (0.0, 0.0)
        # the last 2·LAG + 1 samples: (gyro less bias, accelerometer, the estimate before it)
        self._history = []
        self._bias_past = collections.deque(
            maxlen=max(1, round(c["turn_rewind_s"] / c["nominal_dt"]))
        )
        self._last_stamp = None
        self._heading = 0.0  # rad: put back on Fusion's output during its start-up

    # -- inputs besides the IMU ---------------------------------------------------------------
    def set_speed(self, stamp, vx, vy=0.0):
        """The boat's velocity over ground (m/s) at `stamp` (s, the IMU's clock or the
        host's: only differences and ages count), in the horizontal frame of its heading:
        vx forward, vy to port (stewart/speed, SPEC §9.2)."""
        prev = self._speed
        if prev is not None and stamp > prev[0]:
            dt = stamp - prev[0]
            self._speed_dot = ((vx - prev[1]) / dt, (vy - prev[2]) / dt)
        self._speed = (stamp, vx, vy)

    def speed_known(self, stamp):
        s = self._speed
        if s is None or stamp is None:
            return False
        return abs(stamp - s[0]) <= self.cfg["speed_timeout_s"]

    # -- one sample -----------------------------------------------------------------------------
    def restart(self, q=None):
        """Fusion's start-up ramp from q (None: level, heading 0), the bias kept. Fusion
        without a magnetometer holds the heading at 0 while it starts up: the heading of q
        is put back on its output meanwhile, and into Fusion when the ramp ends."""
        self.ahrs.restart()
        self._heading = 0.0
        if q is not None:
            self.ahrs.set_quaternion(np.array(q, dtype=float))
            self._heading = heading_of(q)
        del self._history[:]
        self.restarts += 1

    def update(self, gyro, accel, stamp=None):
        """One raw sample: gyro (rad/s, body), accelerometer (m/s², body, specific force);
        stamp (s). Returns the estimate q (w, x, y, z)."""
        c = self.cfg
        dt = c["nominal_dt"]
        if stamp is not None and self._last_stamp is not None:
            d = stamp - self._last_stamp
            if d > c["gap_s"]:
                self.restart(self.q)
            elif d > 0:
                dt = d
        if stamp is not None:
            self._last_stamp = stamp
        b = self.bias
        w = (gyro[0] - b[0], gyro[1] - b[1], gyro[2] - b[2])
        prev = self._history[-1][0] if self._history else None
        f = self._compensated(w, accel, dt, stamp)
        t = self._turn(w, dt, stamp)
        f = (f[0] - t[0], f[1] - t[1], f[2] - t[2])
        self._steer(stamp)
        # the rate over the interval since the last sample: the mean of its two ends (the
        # sample's own rate alone puts the estimate dt/2 ahead: 0.06° at the thesis sea's 12°/s)
        m = w if prev is None else tuple(0.5 * (w[i] + prev[i]) for i in range(3))
        self.ahrs.set_sample_period(dt)
        self.ahrs.update_no_magnetometer(
            np.array((m[0] / DEG, m[1] / DEG, m[2] / DEG)),
            np.array((f[0] / G, f[1] / G, f[2] / G)),
        )
        q = self.ahrs.get_quaternion()
        q = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        if self._heading:
            c, s = math.cos(0.5 * self._heading), math.sin(0.5 * self._heading)
            q = (c * q[0] - s * q[3], c * q[1] - s * q[2], c * q[2] + s * q[1], c * q[3] + s * q[0])
            if not self.ahrs.get_flags().startup:
                self.ahrs.set_heading(math.degrees(heading_of(q)))
                self._heading = 0.0
        self.q = q
        self._learn_bias(f, dt)
        self.samples += 1
        return self.q

    def _compensated(self, w, accel, dt, stamp):
        """The accelerometer less the lever arm's and the turn's accelerations, in the body
        frame of now. The lever arm's α×r needs the angular acceleration, which only a
        derivative of the gyro gives: a smoothing differentiator centred LAG samples back
        ((−ω₋₄ − 2ω₋₃ + 2ω₋₁ + ω₀)/8dt: no lag at its centre, 0.4·σ/dt of noise), so the
        accelerometer of that sample is the one compensated, then turned into the body
        frame of now by the estimate's own rotation since (exact to the gyro's accuracy)."""
        hist = self._history
        hist.append((w, accel, self.q))  # self.q: the estimate as of the previous sample
        if len(hist) > 2 * LAG + 1:
            del hist[0]
        if len(hist) < 2 * LAG + 1:
            return accel
        r = self.lever_arm
        w4, w3, w1, w0 = hist[0][0], hist[1][0], hist[3][0], hist[4][0]
        alpha = tuple((w0[i] + 2 * w1[i] - 2 * w3[i] - w4[i]) / (8 * dt) for i in range(3))
        wc, fc, _ = hist[LAG]
        qc = hist[LAG + 1][2]  # the estimate at that sample's time (stored with the next)
        tangential = _cross(alpha, r)
        centripetal = _cross(wc, _cross(wc, r))
        f = (
            fc[0] - tangential[0] - centripetal[0],
            fc[1] - tangential[1] - centripetal[1],
            fc[2] - tangential[2] - centripetal[2],
        )
        # into the frame Fusion compares it in: its gravity is that of its attitude before
        # this sample's update (FusionAhrsUpdate: HalfGravity, then the integration)
        return _body_from_world(self.q, _world_from_body(qc, f))

    def _turn(self, w, dt, stamp):
        """The boat's own horizontal acceleration in the turn (body frame; zero without a
        fresh speed), and the low-passed heading rate."""
        q = self.q
        # the heading rate: the world-vertical component of the body rate (Rᵀ·ẑ = R's 3rd row)
        up = _body_from_world(q, (0.0, 0.0, 1.0))
        rate = up[0] * w[0] + up[1] * w[1] + up[2] * w[2]
        kt = dt / (self.cfg["turn_tau_s"] + dt)
        self.heading_rate += kt * (rate - self.heading_rate)
        if not self.speed_known(stamp):
            return (0.0, 0.0, 0.0)
        _, vx, vy = self._speed
        ax, ay = self._speed_dot
        # ψ'·ẑ×v + v' in the heading's frame, then into the world and the body
        h = heading_of(q)
        ch, sh = math.cos(h), math.sin(h)
        tx, ty = ax - rate * vy, ay + rate * vx
        return _body_from_world(q, (ch * tx - sh * ty, sh * tx + ch * ty, 0.0))

    def _steer(self, stamp):
        """The conservative gain while turning with no speed known."""
        turning = abs(self.heading_rate) > self.cfg["turn_rate_deg_s"] * DEG
        self.turning = turning
        regime = "turn" if turning and not self.speed_known(stamp) else "straight"
        if regime != self._regime:
            self._regime = regime
            self.ahrs.set_settings(self._settings[regime])
            if regime == "turn" and self._bias_past:
                self.bias = self._bias_past[0]

    def _learn_bias(self, f, dt):
        """The bias integral: the accelerometer residual Fusion corrects the gyro with, its
            sign such that a bias b settles at b (PI: the residual e ≈ -b/K). The bias starts at 0:
        the board's gyro offsets (calibration) are off already; this learns what is left."""
        if (
            self._regime == "turn"  # the lean would be learned as a bias
            or self.ahrs.get_flags().startup
            or self.ahrs.get_internal_states().accelerometer_ignored
        ):
            return
        n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if n < 1e-6:
            return
        g = self.ahrs.get_gravity()  # the world's up in the body frame (unit), NWU
        e = _cross((f[0] / n, f[1] / n, f[2] / n), (float(g[0]), float(g[1]), float(g[2])))
        self._bias_past.append(self.bias)
        k = self.cfg["bias_gain"] * dt
        lim = self.cfg["bias_limit_deg_s"] * DEG
        # x and y only: the body z bias is seen only through the boat's tilt (2° of sea:
        # 3.5 % of it), so learning it takes in noise; its yaw drift is the heading
        # follower's (law.py), the tilt does not depend on it
        b = self.bias
        self.bias = (
            max(-lim, min(lim, b[0] - k * e[0])),
            max(-lim, min(lim, b[1] - k * e[1])),
            b[2],
        )

    def tilt_deg(self, q_true):
        """The tilt error (degrees) of the estimate against q_true: the angle between their
        verticals in the body frame (heading errors do not count)."""
        a = _body_from_world(self.q, (0.0, 0.0, 1.0))
        b = _body_from_world(q_true, (0.0, 0.0, 1.0))
        d = max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1] + a[2] * b[2]))
        return math.degrees(math.acos(d))
