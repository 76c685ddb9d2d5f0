"""The control law (SPEC §7): one IMU sample -> limited leg set points for six legs.

At each IMU sample (ControlLaw.step; frames and signs):
  - IMU quaternion q (w, x, y, z): boat body -> world (the BNO055 NDOF output, gravity
    referenced); angular_velocity ω_b: rad/s in the body frame. The base's: the sequencer
    takes the IMU's mounting out first (correction.py, as calibrated; without a
    calibration the IMU is taken to be mounted aligned with the base).
  - Reference q_ref (`reference`):
      "level" (default): q_ref = the first sample's heading only, Rz(yaw0). Roll and pitch
          are then absolute (against gravity, as the BNO055 measures them) and the platform
          is held level in the world even when the first sample was taken on a tilted boat.
      "first": the first sample seen (SPEC §7, the thesis): correct only if the boat is
          level then; any tilt at that instant stays on the platform for the whole run.
      "drive": like "first", re-taken at the first sample of DRIVE.
    "level" is the default because the goal (SPEC §1) is a sensor head still in the world,
    and a tilt at reference time would otherwise be an error as large as the sea itself.
  - Heading (`heading_tau_s`, 2 s; None: the reference keeps its heading): real boats turn,
    and with a fixed heading the ±10° yaw clamp holds the platform at its limit after the
    first turn (and flips it by 20° where the heading crosses ±180°). So the reference
    follows the boat's heading, turned about the world's vertical by a type-2 loop
    (_follow_heading, ζ 0.7, τ): a steady turn is followed without lag, the yaw left to
    compensate is the boat's yaw high-passed at ~1/τ. τ is a trade: a turn at 6 °/s
    (reached in 3 s) peaks at 5.0° of yaw against the reference with τ = 2 s (7.9° with 3 s,
    3.5° with 1.5 s); a wave yaw at 6, 3, 2, 1 rad/s is left 12, 24, 36, 71 % uncompensated
    (rms). The heading is re-taken at every start() (DRIVE, resume after an IMU gap). The
    reference's own rate enters the feed-forward (ω_b less its rate about the vertical).
  - Prediction (`predict`, default on): q_p = q ⊗ exp(½·(ω_b·T + ½·α·T²)), T = `lead_s`,
    the time from the IMU's sample to the PWM update it causes; α the body angular
    acceleration (gyro differences, low-passed over `alpha_tau_s`; `predict_accel`, default
    on); exact for a constant body rate. The feed-forward then uses the predicted rate
    ω_b + α·T: with the current rate instead, set_point_dot disagrees with the predicted set
    points' own rate by α·T, and the boards' tracking error doubled in the emulator.
    A sample that comes late (a WiFi spike on the IMU's station, then the backlog at once) is
    predicted `ahead` s further (step's `ahead`: how much later than usual it came), and
    while the IMU is silent the last sample is predicted on (`bridge`): the set points keep
    going out from the prediction instead of the legs standing still at the last one.
    `lead_s = "auto"` (default): the mean over the motor boards of each one's shortest
    round trip host -> board -> host (set points echoed in P_Controller_State: host ->
    board + the wait for the board's control tick + board -> host ≈ IMU -> host -> board
    + the tick wait) + `lead_extra_s` (5 ms); INITIAL_LEAD_S until every board has one.
    The round trip does not see the IMU's part of the path: the BNO055 updates its outputs
    every 10 ms on its own clock, so the board reads data 0–10 ms old (5 ms on average, the
    chip's and the board's clocks drifting apart), and the burst read itself (about 1 ms):
    that is `lead_extra_s`. The ESCON's 30 ms speed lag is not in it: the motor boards
    compensate it themselves (motor/channel.py: the command leads by lag · d(set_point_dot)
    /dt). In the emulated platform with 20 ms end to end (bench/compensation.py, seed 1) the
    round trip is 24.2 ms, the IMU -> PWM latency 25.9 ms p50 and the data 3.5 ms old at the
    read; with the own estimate, leads of 20.2 / 24.2 / 28.2 / 30.2 / 32.2 / 35.2 ms give
    the irregular sea 0.948 / 0.969 / 0.977 / 0.972 / 0.964 / 0.948 of ratio and the sine
    0.949 / 0.974 / 0.990 / 0.984 / 0.973 / 0.954: a lead a few ms off costs 0.01–0.03.
  - Boat rotation since the reference q_rel = q_ref⁻¹ ⊗ q_p -> ZYX roll/pitch/yaw, clamped
    to ±5°, ±5°, ±10° (tools.geometry.limiter), heave h (below), then
    tools.geometry.limiter.compensating_pose_rpy: platform R = Rb^T, XYZ angles
    (-roll, -pitch, -yaw),
    t = c + Rb^T·((0, 0, 1.2 - h) - c), c = (0, 0, centre_z).
  - Rotation centre (`centre`): "platform" (default): c = the platform origin (HOME_Z): the
    platform only tilts against the boat and stays level; its origin stays at home in the
    base frame (it sways with the boat by 1.2 m × tilt). This needs 48.5 mm/s of leg speed
    on the thesis sea (2° at 6 rad/s, 12°/s) — within the 72.1 mm/s of the actuators.
    "base": c = the base origin (the thesis' ROS node): the platform origin is also held
    fixed in the world, which costs 105 mm/s on the same sea (tools/dev/workspace.py): more than
    the legs have, so the limiter would scale every pose back and the compensation suffers.
  - Feed-forward (`feed_forward`, default on): the platform's angular velocity in the base
    frame. R_rel = R_ref^T·R_q moves as dR_rel/dt = R_rel·[ω_b]×, so R_p = R_rel^T moves as
    dR_p/dt = -[ω_b]×·R_p: ω_p = -ω_b (base frame). With the clamp this is computed as the
    ZYX Euler rates of q_rel from ω_b (a clamped axis gets rate 0), negated as the pose's XYZ
    angle rates, mapped back to ω_p (kinematics.euler_rates_to_omega; = -ω_b when nothing
    is clamped); ṫ = ω_p × (t - c) - R_p·ẑ·ḣ; leg speeds = J(pose)·[ṫ; ω_p] (pulses/s) as
    `set_point_dot`. Off: no set_point_dot in the message (the board's feed-forward is 0).
  - Limits (tools.geometry.limiter.PoseLimiter): every command is scaled toward home by one
    factor s (legs within the soft range less 2 pulses, feed-forward speeds within each leg's
    speed budget), then rate limited by one factor u (no set point more than half a pulse
    ahead of a leg following them at its full speed); never clipped leg by leg. The limiter
    also lifts the platform by a few mm while legs that retract slower than they extend
    would run out of speed (`lift`, default on; the height is free, the attitude untouched).
    The status reports s, u, the lift and the smallest headroom (pulses) with its leg.
  - DRIVE starts with a ramp (`ramp_s`, 2 s, smoothstep) from the pose the legs are parked
    at (forward kinematics of the measured process values) to the compensating pose.
  - Heave (`heave`, default off): the world-vertical acceleration (R_q · linear_acceleration)
    through a damped double integrator (a 2nd-order high-pass of the displacement, corner
    `heave_corner` rad/s, ζ 0.7) estimates the displacement; the commanded heave follows it
    with a rate r limited per leg so that tilt speed_i + r·∂l_i/∂h stays within heave_budget
    × the speed budget in each direction
    (never more than the tilt alone needs): heave only uses the speed budget tilt leaves.
"""

import math

from tools.geometry import kinematics as K
from tools.geometry import limiter as L
from tools.rig.controller.config import DEFAULTS
from tools.rig.controller.correction import PlateCorrection

DEG = math.pi / 180.0
INITIAL_LEAD_S = 0.03  # "auto" lead before the first round trip was measured
HEADING_ZETA = 0.7  # the heading follower's damping: yaw through a Butterworth high-pass


def wrap(angle):
    """angle (rad) in (-π, π]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def yaw_quat(angle):
    """Rz(angle) as a quaternion (w, x, y, z)."""
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


def quat_exp(v):
    """exp of the pure quaternion (0, v): the rotation by the vector 2·v."""
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if a < 1e-12:
        return K.quat_normalize((1.0, v[0], v[1], v[2]))
    s = math.sin(a) / a
    return (math.cos(a), v[0] * s, v[1] * s, v[2] * s)


def predict(q, omega_body, lead, alpha=(0.0, 0.0, 0.0)):
    """q ⊗ exp(½·(ω_b·lead + ½·α·lead²)): the attitude after `lead` s turning at the body
    rate ω_b (rad/s) with the body angular acceleration α (rad/s²); exact for a constant
    ω_b (α = 0), to second order in lead otherwise."""
    v = tuple(0.5 * (omega_body[k] * lead + 0.5 * alpha[k] * lead * lead) for k in range(3))
    return K.quat_normalize(K.quat_mul(q, quat_exp(v)))


def zyx_rates(rpy, omega_body):
    """(roll, pitch, yaw) rates of R = Rz·Ry·Rx turning at ω_b (its own, body frame)."""
    sr, cr = math.sin(rpy[0]), math.cos(rpy[0])
    cp = math.cos(rpy[1])
    tp = math.tan(rpy[1])
    wx, wy, wz = omega_body
    a = sr * wy + cr * wz
    return (wx + tp * a, cr * wy - sr * wz, a / cp)


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class Command:
    """One output of the law: set_point / set_point_dot (pulses, pulses/s, legs 1..6), the
    boat's relative attitude rpy (rad, clamped), the commanded pose, s/u and headroom
    (pulses) of the limiter, heave (m, commanded), lift (m, the limiter's), lead (s)."""

    def __init__(self, limited, rpy, heave, lead, ramp):
        self.limited = limited
        self.set_point = limited.set_point
        self.set_point_dot = limited.set_point_dot
        self.pose = limited.pose
        self.s = limited.s
        self.u = limited.u
        self.headroom = [h / K.PULSE_M for h in limited.headroom]
        self.rpy = rpy
        self.heave = heave
        self.lift = limited.lift
        self.lead = lead
        self.ramp = ramp


class ControlLaw:
    """Attitude (and heave) -> limited leg set points; see the module docstring."""

    def __init__(self, config=None):
        c = dict(DEFAULTS)
        c.update(config or {})
        self.cfg = c
        if c["reference"] not in ("level", "first", "drive"):
            raise ValueError("reference: level, first or drive")
        if c["centre"] not in ("platform", "base"):
            raise ValueError("centre: platform or base")
        self.centre_z = K.HOME_Z if c["centre"] == "platform" else 0.0
        self.limits = tuple(x * DEG for x in c["limits_deg"])
        m = c["margin_pulses"]
        self.l_min = K.L_ZERO + (K.SOFT_MIN + m) * K.PULSE_M
        self.l_max = K.L_ZERO + (K.SOFT_MAX - m) * K.PULSE_M
        self.v_max = c["v_max"]  # the speed budget (tools.geometry.limiter.leg_budgets)
        # "auto": INITIAL_LEAD_S until a round trip has been measured
        self.lead = INITIAL_LEAD_S if c["lead_s"] == "auto" else float(c["lead_s"])
        self.q_ref = None
        # the heading follower: the reference turned by `heading` (rad) about the world's
        # vertical, moving at heading_rate (rad/s); `turn_rate` is the turn it has learned
        self.heading = self.heading_rate = self.turn_rate = 0.0
        self._heading_from_next = False  # start(): the next sample's heading is the reference
        self.limiter = L.PoseLimiter(self.l_min, self.l_max, self.v_max, lift=c["lift"])
        self.correction = PlateCorrection()  # the calibration's and the trim's (correction.py)
        self._ramp = None  # (start offset, t0, ramp_s) while ramping in
        self._last_stamp = None
        self._omega_prev = None
        self._alpha_est = (0.0, 0.0, 0.0)
        self._last = None  # the last sample's (q, ω_b, α, heave, heave rate): bridge()
        self.heave_reset()

    def set_speed_budget(self, v_max):
        """The legs' speed budget from now on: m/s, (extending, retracting) m/s, or six such
        pairs, legs 1..6."""
        self.v_max = v_max
        self.limiter.v_max = v_max

    # -- reference and start ------------------------------------------------------------
    def reference_from(self, q):
        if self.cfg["reference"] == "level":
            return K.quat_from_rpy(0.0, 0.0, K.quat_to_rpy(q)[2])
        return q

    def rereference(self):
        """Take the next sample as the reference again."""
        self.q_ref = None

    def reference(self, ahead=0.0):
        """The reference in use: q_ref turned about the world's vertical by the followed
        heading, `ahead` s on at its rate."""
        d = self.heading + self.heading_rate * ahead
        return self.q_ref if d == 0.0 else K.quat_mul(yaw_quat(d), self.q_ref)

    def _follow_heading(self, q, dt):
        """The heading follower (`heading_tau_s` τ, None: a fixed reference): a type-2 loop
        (damping ζ) on the yaw error e (the boat's heading against the reference's):
        turn_rate += dt·e/τ², heading_rate = turn_rate + 2ζ·e/τ, heading += dt·heading_rate.
        A steady turn is followed with no lag (turn_rate -> the turn's rate); the yaw left
        to compensate is the boat's yaw through s²/(s² + 2ζs/τ + 1/τ²): oscillations faster
        than ~1/τ are compensated, a slower change of heading is followed."""
        tau = self.cfg["heading_tau_s"]
        if not tau:
            return
        e = L.relative_attitude(self.reference(), q)[2]
        if self._heading_from_next:
            self._heading_from_next = False
            self.heading = wrap(self.heading + e)
            self.heading_rate = self.turn_rate = 0.0
            return
        self.turn_rate += dt * e / (tau * tau)
        self.heading_rate = self.turn_rate + 2.0 * HEADING_ZETA * e / tau
        self.heading = wrap(self.heading + dt * self.heading_rate)

    def start(self, lengths=None, t=None, ramp_s=None):
        """Start commanding from the legs' lengths (m; None: home), ramping in over ramp_s
        (default: the configured ramp_s) from then on (t: the sample time of the start,
        None: the next sample)."""
        if lengths is None:
            start = (0.0,) * 6
        else:
            start = self.limiter.reset_from_lengths(lengths)
        self.limiter.prev = start
        ramp_s = self.cfg["ramp_s"] if ramp_s is None else ramp_s
        self._ramp = (start, t, ramp_s) if ramp_s > 0 else None
        self._heading_from_next = True
        self._last_stamp = None
        self._omega_prev = None
        self._alpha_est = (0.0, 0.0, 0.0)
        self._last = None
        self.heave_reset()

    # -- the pose the boat asks for ------------------------------------------------------
    def target(self, q, omega_body, heave=0.0, heave_rate=0.0, ahead=0.0):
        """(offset from HOME, its rate, clamped rpy) for attitude q (absolute, unit) turning
        at ω_b (body frame), heave (m) moving at heave_rate (m/s), against the reference
        `ahead` s on; no prediction, no limit."""
        rpy = L.relative_attitude(self.reference(ahead), q)
        if self.heading_rate:
            # the reference turns too: the boat's rate against it is ω_b less the reference's
            # rate about the world's vertical, in the body frame (R_qᵀ·ẑ: R_q's third row)
            r = K.quat_to_matrix(q)
            d = self.heading_rate
            omega_body = (
                omega_body[0] - d * r[6],
                omega_body[1] - d * r[7],
                omega_body[2] - d * r[8],
            )
        rates = list(zyx_rates(rpy, omega_body))
        clamped = L.clamp_attitude(rpy, self.limits)
        for k in range(3):
            if clamped[k] != rpy[k]:
                rates[k] = 0.0
        pose = L.compensating_pose_rpy(clamped[0], clamped[1], clamped[2], heave, self.centre_z)
        pose = self.correction.apply(pose)
        ang = (-rates[0], -rates[1], -rates[2])
        w = K.euler_rates_to_omega(pose, ang)
        rp = K.rot_xyz(pose[3], pose[4], pose[5])
        rel = (pose[0], pose[1], pose[2] - self.centre_z)
        wx = cross(w, rel)
        t_dot = (wx[0] - rp[2] * heave_rate, wx[1] - rp[5] * heave_rate, wx[2] - rp[8] * heave_rate)
        return L.to_offset(pose), (t_dot[0], t_dot[1], t_dot[2]) + ang, clamped

    def pose_command(self, offset, rate, dt):
        """A pose (offset from HOME, its rate) commanded as it is, through the limiter: a
        calibration's (calibrate.py)."""
        return Command(self.limiter.step(offset, rate, dt), (0.0, 0.0, 0.0), 0.0, 0.0, 1.0)

    # -- heave -----------------------------------------------------------------------------
    def heave_reset(self):
        self.h_est = self.v_est = 0.0  # estimated displacement, rate
        self.h_cmd = 0.0

    def _heave(self, q, acc_body, omega_body, dt):
        """Update the estimate; returns the commanded (heave, heave rate)."""
        c = self.cfg
        r = K.quat_to_matrix(q)
        az = r[6] * acc_body[0] + r[7] * acc_body[1] + r[8] * acc_body[2]
        wc = c["heave_corner"]
        # leapfrog: h at the sample's time, v half a sample later; the rate at the sample
        # is the mean of the two half-sample rates around it
        self.h_est += dt * self.v_est
        v_old = self.v_est
        self.v_est += dt * (az - 1.4 * wc * self.v_est - wc * wc * self.h_est)
        want = 0.5 * (v_old + self.v_est) + c["heave_follow"] * (self.h_est - self.h_cmd)
        # the speed tilt needs at the current heave, and what heave adds per m/s
        off, rate, _ = self.target(q, omega_body, self.h_cmd, 0.0)
        pose = L.from_offset(off)
        tilt = K.pose_rate_leg_speeds(pose, rate)
        rp = K.rot_xyz(pose[3], pose[4], pose[5])
        down = (-rp[2], -rp[5], -rp[8])
        lo, hi = -1e9, 1e9
        v_out, v_in = L.leg_budgets(self.v_max)
        share = c["heave_budget"]
        for i, row in enumerate(K.jacobian(pose)):
            b = row[0] * down[0] + row[1] * down[1] + row[2] * down[2]
            if abs(b) < 1e-9:
                continue
            w_out, w_in = max(share * v_out[i], tilt[i]), max(share * v_in[i], -tilt[i])
            x1, x2 = (-w_in - tilt[i]) / b, (w_out - tilt[i]) / b
            lo, hi = max(lo, min(x1, x2)), min(hi, max(x1, x2))
        lim = c["heave_limit"]
        if dt > 0:
            lo = max(lo, (-lim - self.h_cmd) / dt)
            hi = min(hi, (lim - self.h_cmd) / dt)
        rate_cmd = min(max(want, lo), hi) if lo <= hi else 0.0
        self.h_cmd += rate_cmd * dt
        return self.h_cmd, rate_cmd

    def _alpha(self, omega_body, dt):
        """The body angular acceleration: differences of the gyro rates, low-passed with
        time constant alpha_tau_s (0 when `predict_accel` is off)."""
        prev = self._omega_prev
        self._omega_prev = omega_body
        if not self.cfg["predict_accel"] or prev is None or dt <= 0:
            return self._alpha_est
        tau = self.cfg["alpha_tau_s"]
        k = dt / (tau + dt)
        self._alpha_est = tuple(
            self._alpha_est[i] + k * ((omega_body[i] - prev[i]) / dt - self._alpha_est[i])
            for i in range(3)
        )
        return self._alpha_est

    # -- one sample ------------------------------------------------------------------------
    def step(self, q, omega_body, acc_body=(0.0, 0.0, 0.0), stamp=None, ahead=0.0):
        """The command for one IMU sample: q (w, x, y, z), ω_b (rad/s, body), linear
        acceleration (m/s², body, gravity removed), stamp (s; the sample's time); `ahead`
        (s): predicted this much further than the lead (the sample came that late)."""
        c = self.cfg
        q = K.quat_normalize(q)
        if self.q_ref is None:
            self.q_ref = self.reference_from(q)
        dt = c["nominal_dt"]
        if stamp is not None and self._last_stamp is not None:
            d = stamp - self._last_stamp
            if 0.0 < d <= 0.2:
                dt = d
        if stamp is not None:
            self._last_stamp = stamp
        self._follow_heading(q, dt)
        h = hd = 0.0
        if c["heave"]:
            h, hd = self._heave(q, acc_body, omega_body, dt)
        alpha = self._alpha(omega_body, dt)
        self._last = (q, omega_body, alpha, h, hd)
        return self._command(q, omega_body, alpha, h, hd, ahead, stamp, dt)

    def bridge(self, ahead, dt):
        """The command of the last sample predicted `ahead` s further than the lead (the IMU
        silent that long), `dt` s after the last command; None before a sample, while
        ramping in or without prediction."""
        if self._last is None or self._ramp is not None or not self.cfg["predict"]:
            return None
        q, omega_body, alpha, h, hd = self._last
        return self._command(q, omega_body, alpha, h, hd, ahead, None, dt)

    def _command(self, q, omega_body, alpha, h, hd, ahead, stamp, dt):
        c = self.cfg
        lead = (self.lead + ahead) if c["predict"] else 0.0
        qp, wp = q, omega_body
        if lead:
            qp = predict(q, omega_body, lead, alpha)
            wp = tuple(omega_body[k] + alpha[k] * lead for k in range(3))
            if hd:
                h = max(-c["heave_limit"], min(c["heave_limit"], h + hd * lead))
        off, rate, rpy = self.target(qp, wp, h, hd, lead)
        ramp = 1.0
        if self._ramp is not None:
            start, t0, ramp_s = self._ramp
            if t0 is None and stamp is not None:
                t0 = stamp
                self._ramp = (start, t0, ramp_s)
            x = 0.0 if stamp is None or t0 is None else (stamp - t0) / ramp_s
            if x >= 1.0:
                self._ramp = None
            else:
                x = max(x, 0.0)
                ramp = x * x * (3 - 2 * x)
                sd = 6 * x * (1 - x) / ramp_s
                rate = tuple(ramp * rate[k] + sd * (off[k] - start[k]) for k in range(6))
                off = tuple(start[k] + ramp * (off[k] - start[k]) for k in range(6))
        lim = self.limiter.step(off, rate, dt)
        return Command(lim, rpy, h, lead, ramp)
