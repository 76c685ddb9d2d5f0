"""The platform controller (SPEC §7, issue #4): IMU attitude -> leg set points for six legs.

    .venv/bin/python -m tools.rig.controller --broker HOST:PORT [--seconds 60] [--no-predict] ...
    .venv/bin/python -m tools.rig.controller --help

Sequencing (one state machine for the whole platform):
    WAIT_BOARDS  every motor board and the IMU board online (retained status), no motor
                 board in ERROR, and the IMU streaming
    GAINS        (only if gains are configured) P/V_Controller_Setting to every leg, until
                 the boards' P/V_Controller_State show them
    HOMING       {"cmd": "home"} to each motor board; until each went through START and is
                 IDLE and homed
    PARKING      until all six process_value are within park ± park_tol (100 ± 3)
    DRIVE        {"cmd": "drive"} to each motor board; then one stewart/setpoints per
                 stewart/imu message: {"stamp", "set_point": [6 pulses], "set_point_dot"}
    STOPPED      a clean stop (duration reached, stop()): {"cmd": "stop"} to every motor board
    ABORTED      any board ERROR or offline (its last will), a motor board leaving DRIVE, a
                 step timeout, no IMU data: {"cmd": "stop"} to every motor board; `reason`
                 says why.
IMU gap in DRIVE: the motor boards stop on their own after 500 ms without a set point
(link_timeout), which would end the run. So after `imu_hold_s` (0.2 s) without an IMU sample
the controller re-sends its last set point (set_point_dot 0: the legs hold still) every
`hold_every_s`; after `imu_abort_s` (1 s) it aborts ("no IMU data"). A short WiFi hiccup of
the IMU board is bridged, a dead IMU is not driven blind.

Control law, at each IMU sample (class ControlLaw; frames and signs):
  - IMU quaternion q (w, x, y, z): boat body -> world (the BNO055 NDOF output, gravity
    referenced); angular_velocity ω_b: rad/s in the body frame. The IMU is taken to be
    mounted aligned with the base (body frame = base frame).
  - Reference q_ref (`reference`):
      "level" (default): q_ref = the first sample's heading only, Rz(yaw0). Roll and pitch
          are then absolute (against gravity, as the BNO055 measures them) and the platform
          is held level in the world even when the first sample was taken on a tilted boat.
      "first": the first sample seen (SPEC §7, the thesis): correct only if the boat is
          level then; any tilt at that instant stays on the platform for the whole run.
      "drive": like "first", re-taken at the first sample of DRIVE.
    "level" is the default because the goal (SPEC §1) is a sensor head still in the world,
    and a tilt at reference time would otherwise be an error as large as the sea itself.
  - Prediction (`predict`, default on): q_p = q ⊗ exp(½·(ω_b·T + ½·α·T²)), T = `lead_s`,
    the time from the IMU's sample to the PWM update it causes; α the body angular
    acceleration (gyro differences, low-passed over `alpha_tau_s`; `predict_accel`, default
    on); exact for a constant body rate. The feed-forward then uses the predicted rate
    ω_b + α·T: with the current rate instead, set_point_dot disagrees with the predicted set
    points' own rate by α·T, and the boards' tracking error doubled in the emulator.
    `lead_s = "auto"` (default): the mean over the motor boards of each one's shortest
    round trip host -> board -> host (set points echoed in P_Controller_State: host ->
    board + the wait for the board's control tick + board -> host ≈ IMU -> host -> board
    + the tick wait) + `lead_extra_s` (0); INITIAL_LEAD_S until every board has one. The
    ESCON's 30 ms speed lag is not in it: the motor boards compensate it themselves
    (motor/channel.py: the command leads by lag · d(set_point_dot)/dt). In the emulated
    platform with 20 ms end to end, auto gives 23–26 ms (the measured IMU -> PWM latency
    is 26.5 ms p50), and a lead 5 ms too long costs about 0.03 of compensation ratio.
  - Boat rotation since the reference q_rel = q_ref⁻¹ ⊗ q_p -> ZYX roll/pitch/yaw, clamped
    to ±5°, ±5°, ±10° (tools.geometry.limiter), heave h (below), then
    tools.geometry.limiter.compensating_pose_rpy: platform R = Rb^T, XYZ angles (-roll, -pitch, -yaw),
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
  - Limits (tools.geometry.limiter.PoseLimiter): every command is scaled toward home by one factor s
    (legs within the soft range less 2 pulses, feed-forward speeds ≤ v_max), then rate
    limited by one factor u (no leg moves more than v_max·dt in a sample); never clipped leg
    by leg. The status reports s, u and the smallest headroom (pulses) with its leg.
  - DRIVE starts with a ramp (`ramp_s`, 2 s, smoothstep) from the pose the legs are parked
    at (forward kinematics of the measured process values) to the compensating pose.
  - Heave (`heave`, default off): the world-vertical acceleration (R_q · linear_acceleration)
    through a damped double integrator (a 2nd-order high-pass of the displacement, corner
    `heave_corner` rad/s, ζ 0.7) estimates the displacement; the commanded heave follows it
    with a rate r limited per leg so that |tilt speed_i + r·∂l_i/∂h| ≤ heave_budget·v_max
    (never more than the tilt alone needs): heave only uses the speed budget tilt leaves.

Core use (no threads, no I/O; the CLI and the tests wrap it):
    ctl = PlatformController(publish, now, config)   # publish(topic, payload_str, retain)
    ... ctl.on_message(topic, payload_bytes) for everything under <prefix>/#
    ... ctl.poll() periodically (every few ms): timeouts, IMU hold, status
    ctl.state, ctl.reason, ctl.done, ctl.exit_code, ctl.status(), ctl.stop(), ctl.abort(why)
Status: a dict every `status_s` (and on every state change) to on_status(d) and, retained,
on <prefix>/controller/status; format_status(d) is the one-line text the CLI prints.

CLI exit codes: 0 after a clean stop (--seconds of DRIVE), 1 on abort (the reason is
printed), 130 on Ctrl-C (after sending stop).
"""

import argparse
import collections
import copy
import json
import logging
import math
import sys

from tools.geometry import kinematics as K
from tools.geometry import limiter as L

DEG = math.pi / 180.0

WAIT_BOARDS = "WAIT_BOARDS"
GAINS = "GAINS"
HOMING = "HOMING"
PARKING = "PARKING"
DRIVE = "DRIVE"
STOPPED = "STOPPED"
ABORTED = "ABORTED"

DEFAULT_BOARDS = (("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6)))

INITIAL_LEAD_S = 0.03  # "auto" lead before the first round trip was measured

DEFAULTS = {
    "prefix": "stewart",
    "boards": DEFAULT_BOARDS,  # [(node, legs)], [{"node", "legs"}] or {node: legs}
    "imu": "imu",  # the IMU board's node name
    # control law
    "reference": "level",  # "level" | "first" | "drive" (see the module docstring)
    "centre": "platform",  # "platform" | "base"
    "predict": True,
    "lead_s": "auto",  # seconds, or "auto"
    "lead_extra_s": 0.0,  # auto: added to the measured round trip (s)
    "predict_accel": True,  # prediction also uses the angular acceleration (gyro differences)
    "alpha_tau_s": 0.01,  # its low-pass time constant (s)
    "feed_forward": True,
    "heave": False,
    "heave_corner": 0.3,  # rad/s: the heave estimate's high-pass corner (ζ 0.7)
    "heave_follow": 2.0,  # 1/s: how fast the commanded heave pulls to the estimate
    "heave_budget": 0.9,  # share of v_max the legs may use for tilt + heave
    "heave_limit": L.HEAVE_LIMIT,  # m
    "limits_deg": (5.0, 5.0, 10.0),  # roll, pitch, yaw
    "v_max": L.V_MAX,  # m/s, leg speed limit (datasheet 72.1 mm/s)
    "margin_pulses": L.MARGIN_PULSES,  # kept from both ends of the soft range
    "ramp_s": 2.0,
    "nominal_dt": 0.01,  # s, the IMU period when stamps are missing
    # sequencing
    # sent to every leg before homing (None: the boards' own): following a moving set point
    # with its speed fed forward wants a stiffer position loop than the boards' default,
    # tuned for steps (p 12/s: no overshoot); 60/s in the emulated platform (bench/compensation.py)
    "gains": {"position": {"p": 60.0}},
    "park": 100.0,
    "park_tol": 3.0,
    "wait_s": 30.0,  # step timeouts
    "gains_s": 5.0,
    "home_s": 90.0,
    "park_s": 30.0,
    "drive_s": 3.0,  # every motor board to report DRIVE after the drive command
    "imu_hold_s": 0.2,
    "imu_abort_s": 1.0,
    "hold_every_s": 0.05,
    "duration_s": None,  # stop cleanly after this long in DRIVE (None: run until stopped)
    "status_s": 1.0,
}


def boards_from(spec):
    """[(node, (legs))] from [(node, legs)], [{"node", "legs"}, ...], {node: legs} or
    ["motor1:1,2", ...]; every leg 1..6 exactly once."""
    if isinstance(spec, dict):
        items = list(spec.items())
    else:
        items = []
        for b in spec:
            if isinstance(b, str):
                node, _, legs = b.partition(":")
                items.append((node, [int(x) for x in legs.split(",") if x]))
            elif isinstance(b, dict):
                items.append((b["node"], b["legs"]))
            else:
                items.append((b[0], b[1]))
    out = [(str(n), tuple(int(x) for x in legs)) for n, legs in items]
    legs = sorted(x for _, ls in out for x in ls)
    if legs != [1, 2, 3, 4, 5, 6]:
        raise ValueError("the boards must drive legs 1..6 once each, got %s" % (out,))
    return out


# -- math helpers ------------------------------------------------------------------------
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
    (pulses) of the limiter, heave (m, commanded), lead (s)."""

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
        self.v_max = c["v_max"]
        # "auto": INITIAL_LEAD_S until a round trip has been measured
        self.lead = INITIAL_LEAD_S if c["lead_s"] == "auto" else float(c["lead_s"])
        self.q_ref = None
        self.limiter = L.PoseLimiter(self.l_min, self.l_max, self.v_max)
        self._ramp = None  # (start offset, t0) while ramping in
        self._last_stamp = None
        self._omega_prev = None
        self._alpha_est = (0.0, 0.0, 0.0)
        self.heave_reset()

    # -- reference and start ------------------------------------------------------------
    def reference_from(self, q):
        if self.cfg["reference"] == "level":
            return K.quat_from_rpy(0.0, 0.0, K.quat_to_rpy(q)[2])
        return q

    def rereference(self):
        """Take the next sample as the reference again."""
        self.q_ref = None

    def start(self, lengths=None, t=None):
        """Start commanding from the legs' lengths (m; None: home), ramping in over ramp_s
        from then on (t: the sample time of the start, None: the next sample)."""
        if lengths is None:
            start = (0.0,) * 6
        else:
            start = self.limiter.reset_from_lengths(lengths)
        self.limiter.prev = start
        self._ramp = (start, t) if self.cfg["ramp_s"] > 0 else None
        self._last_stamp = None
        self._omega_prev = None
        self._alpha_est = (0.0, 0.0, 0.0)
        self.heave_reset()

    # -- the pose the boat asks for ------------------------------------------------------
    def target(self, q, omega_body, heave=0.0, heave_rate=0.0):
        """(offset from HOME, its rate, clamped rpy) for attitude q (absolute, unit) turning
        at ω_b (body frame), heave (m) moving at heave_rate (m/s); no prediction, no limit."""
        rpy = L.relative_attitude(self.q_ref, q)
        rates = list(zyx_rates(rpy, omega_body))
        clamped = L.clamp_attitude(rpy, self.limits)
        for k in range(3):
            if clamped[k] != rpy[k]:
                rates[k] = 0.0
        pose = L.compensating_pose_rpy(clamped[0], clamped[1], clamped[2], heave,
                                       self.centre_z)
        ang = (-rates[0], -rates[1], -rates[2])
        w = K.euler_rates_to_omega(pose, ang)
        rp = K.rot_xyz(pose[3], pose[4], pose[5])
        rel = (pose[0], pose[1], pose[2] - self.centre_z)
        wx = cross(w, rel)
        t_dot = (wx[0] - rp[2] * heave_rate, wx[1] - rp[5] * heave_rate,
                 wx[2] - rp[8] * heave_rate)
        return L.to_offset(pose), (t_dot[0], t_dot[1], t_dot[2]) + ang, clamped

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
        budget = c["heave_budget"] * self.v_max
        for i, row in enumerate(K.jacobian(pose)):
            b = row[0] * down[0] + row[1] * down[1] + row[2] * down[2]
            if abs(b) < 1e-9:
                continue
            w = max(budget, abs(tilt[i]))
            x1, x2 = (-w - tilt[i]) / b, (w - tilt[i]) / b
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
        self._alpha_est = tuple(self._alpha_est[i] + k * ((omega_body[i] - prev[i]) / dt
                                                          - self._alpha_est[i])
                                for i in range(3))
        return self._alpha_est

    # -- one sample ------------------------------------------------------------------------
    def step(self, q, omega_body, acc_body=(0.0, 0.0, 0.0), stamp=None):
        """The command for one IMU sample: q (w, x, y, z), ω_b (rad/s, body), linear
        acceleration (m/s², body, gravity removed), stamp (s; the sample's time)."""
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
        h = hd = 0.0
        if c["heave"]:
            h, hd = self._heave(q, acc_body, omega_body, dt)
        alpha = self._alpha(omega_body, dt)
        lead = self.lead if c["predict"] else 0.0
        qp, wp = q, omega_body
        if lead:
            qp = predict(q, omega_body, lead, alpha)
            wp = tuple(omega_body[k] + alpha[k] * lead for k in range(3))
            if hd:
                h = max(-c["heave_limit"], min(c["heave_limit"], h + hd * lead))
        off, rate, rpy = self.target(qp, wp, h, hd)
        ramp = 1.0
        if self._ramp is not None:
            start, t0 = self._ramp
            if t0 is None and stamp is not None:
                t0 = stamp
                self._ramp = (start, t0)
            x = 0.0 if stamp is None or t0 is None else (stamp - t0) / c["ramp_s"]
            if x >= 1.0:
                self._ramp = None
            else:
                x = max(x, 0.0)
                ramp = x * x * (3 - 2 * x)
                sd = 6 * x * (1 - x) / c["ramp_s"]
                rate = tuple(ramp * rate[k] + sd * (off[k] - start[k]) for k in range(6))
                off = tuple(start[k] + ramp * (off[k] - start[k]) for k in range(6))
        lim = self.limiter.step(off, rate, dt)
        return Command(lim, rpy, h, lead, ramp)


# -- the controller ------------------------------------------------------------------------
def _parse(payload):
    """A JSON object, or None."""
    try:
        body = json.loads(payload)
    except (ValueError, TypeError, UnicodeDecodeError):
        return None
    return body if isinstance(body, dict) else None


class _State(tuple):
    """(arrival time, body): a controller state message, parsed on first access of [1]."""

    def __new__(cls, t, payload):
        self = tuple.__new__(cls, (t, payload))
        self._body = None
        return self

    def __getitem__(self, k):
        if k == 1:
            if self._body is None:
                self._body = _parse(tuple.__getitem__(self, 1)) or {}
            return self._body
        return tuple.__getitem__(self, k)


class _Board:
    def __init__(self, node, legs=(), kind="motor"):
        self.node = node
        self.legs = legs
        self.kind = kind
        self.status = None  # latest status dict
        self.seen_start = False  # went through START after our home command
        self.homed_at = None
        self.in_drive = False  # reported DRIVE since our drive command


class PlatformController:
    """The sequencing and the stream; transport-agnostic (see the module docstring)."""

    def __init__(self, publish, now, config=None, on_status=None, log=None):
        c = copy.deepcopy(DEFAULTS)
        c.update(config or {})
        self.cfg = c
        self._publish = publish
        self.now = now
        self.on_status = on_status
        self.log = log or logging.getLogger("controller").info
        self.prefix = c["prefix"]
        self.law = ControlLaw(c)
        self.motors = [_Board(n, legs) for n, legs in boards_from(c["boards"])]
        self.imu = _Board(c["imu"], kind="imu")
        self.boards = {b.node: b for b in self.motors + [self.imu]}
        self.leg_board = {leg: b for b in self.motors for leg in b.legs}
        self.p_state = {}  # leg -> (t, body)
        self.v_state = {}
        self.errors = collections.deque(maxlen=10)  # boards' error reports
        self.state = WAIT_BOARDS
        self.reason = None
        self.since = now()
        self.drive_t0 = None
        self.last_imu_t = None  # host time of the last IMU sample
        self.last_cmd = None
        self.last_sent = None  # (set_point, host time) of the last set point message
        self._last_hold = None
        self._counts = collections.Counter()
        self._rate_since = now()
        self._rates = {}
        self._status_at = None
        # round trip per motor board, through its first leg: (set point, host time) sent,
        # and the recent round trips. Each board's control tick has its own phase, so the
        # lead uses the mean over the boards of each one's shortest round trip.
        self._rtt_legs = {b.legs[0]: b.node for b in self.motors}
        self._sent = {leg: collections.deque(maxlen=64) for leg in self._rtt_legs}
        self._rtt = {leg: collections.deque(maxlen=50) for leg in self._rtt_legs}
        self.log("controller: waiting for %s and %s" % (
            ", ".join("%s (legs %s)" % (b.node, ",".join(map(str, b.legs)))
                      for b in self.motors), self.imu.node))

    # -- outputs ---------------------------------------------------------------------------
    def publish(self, topic, body, retain=False):
        self._publish(topic, body if isinstance(body, str) else json.dumps(body), retain)

    def command(self, board, cmd):
        self.publish("%s/node/%s/cmd" % (self.prefix, board.node), {"cmd": cmd})

    @property
    def done(self):
        return self.state in (STOPPED, ABORTED)

    @property
    def exit_code(self):
        return None if not self.done else (0 if self.state == STOPPED else 1)

    def _enter(self, state, reason=None):
        self.state = state
        self.since = self.now()
        if reason is not None:
            self.reason = reason
        self.log("controller: -> %s%s" % (state, (": " + reason) if reason else ""))
        self.report()

    def stop(self, reason="stopped"):
        """A clean stop: every motor board stands still."""
        if self.done:
            return
        for b in self.motors:
            self.command(b, "stop")
        self._enter(STOPPED, reason)

    def abort(self, reason):
        """Stop every motor board and end with `reason`."""
        if self.done:
            return
        for b in self.motors:
            self.command(b, "stop")
        self._enter(ABORTED, reason)

    # -- inputs ----------------------------------------------------------------------------
    def on_message(self, topic, payload):
        p = self.prefix + "/"
        if not topic.startswith(p):
            return
        sub = topic[len(p):]
        if sub in ("setpoints", "cmd") or sub.startswith("controller/"):
            return  # our own
        now = self.now()
        if sub.startswith("M") and "/" in sub:
            # Six legs × two loops at 50 Hz: kept as they came, parsed when read (_State)
            m, _, kind = sub.partition("/")
            try:
                leg = int(m[1:])
            except ValueError:
                return
            if kind == "P_Controller_State":
                st = self.p_state[leg] = _State(now, payload)
                if leg in self._rtt_legs and self.state == DRIVE:
                    self._round_trip(leg, st[1].get("set_point"), now)
            elif kind == "V_Controller_State":
                self.v_state[leg] = _State(now, payload)
            return
        if sub != "imu" and not sub.startswith("node/"):
            return  # stewart/mag, stewart/imu/..., the controller's own: not needed
        body = _parse(payload)
        if body is None:
            return
        if sub == "imu":
            self._counts["imu"] += 1
            self._on_imu(body, now)
        elif sub.startswith("node/"):
            parts = sub.split("/")
            b = self.boards.get(parts[1]) if len(parts) == 3 else None
            if b is None:
                return
            if parts[2] == "status":
                self._on_status(b, body)
            elif parts[2] == "error":
                self.errors.append((now, b.node, body.get("error")))
                self.log("controller: %s reports: %s" % (b.node, body.get("error")))

    def _on_status(self, b, st):
        b.status = st
        if b.kind == "motor" and self.state == HOMING and st.get("state") == "START":
            b.seen_start = True
        self._check_boards()

    def _round_trip(self, leg, sp, now):
        """The board echoes its target in P_Controller_State: the time since we sent that
        value (only if exactly one recent set point matches it)."""
        if not isinstance(sp, (int, float)):
            return
        sent = self._sent[leg]
        hits = [k for k, (x, _) in enumerate(sent) if abs(x - sp) < 0.0011]
        if len(hits) != 1:
            return
        k = hits[0]
        self._rtt[leg].append(now - sent[k][1])
        for _ in range(k + 1):
            sent.popleft()
        rtt = self.rtt()
        if self.cfg["lead_s"] == "auto" and rtt is not None:
            self.law.lead = min(0.3, rtt + self.cfg["lead_extra_s"])

    def rtt(self):
        """The mean over the motor boards of each one's shortest recent round trip (s), or
        None before every board has one."""
        mins = [min(r) for r in self._rtt.values() if r]
        if len(mins) < len(self._rtt):
            return None
        return sum(mins) / len(mins)

    # -- checks ----------------------------------------------------------------------------
    def _check_boards(self):
        """Abort on a board that is offline or in ERROR (or, in DRIVE, left it)."""
        if self.done or self.state == WAIT_BOARDS:
            return
        for b in self.motors + [self.imu]:
            st = b.status or {}
            if st.get("online") is False:
                return self.abort("%s went offline (its last will)" % b.node)
            if b.kind != "motor":
                continue
            if st.get("state") == "ERROR":
                return self.abort("%s in ERROR: %s" % (b.node, st.get("fault")))
            if self.state in (PARKING, DRIVE) and st.get("homed") is False:
                return self.abort("%s is not homed any more (rebooted?)" % b.node)
            if self.state == DRIVE:
                if st.get("state") == "DRIVE":
                    b.in_drive = True
                    if st.get("halted"):
                        return self.abort("%s stopped its legs in DRIVE: %s"
                                          % (b.node, st["halted"]))
                elif b.in_drive:
                    return self.abort("%s left DRIVE: state %s" % (b.node, st.get("state")))

    def _all_online(self):
        for b in self.motors + [self.imu]:
            if not (b.status or {}).get("online"):
                return False
        return True

    def _imu_fresh(self, now):
        return self.last_imu_t is not None and now - self.last_imu_t <= self.cfg["imu_hold_s"]

    def _parked(self, since):
        c = self.cfg
        for leg in range(1, 7):
            e = self.p_state.get(leg)
            if e is None or e[0] < since or abs(e[1].get("process_value", 1e9) - c["park"]) \
                    > c["park_tol"]:
                return False
        return True

    def _gains_applied(self):
        g = self.cfg["gains"] or {}
        for loop, states in (("position", self.p_state), ("velocity", self.v_state)):
            want = g.get(loop) or {}
            if not want:
                continue
            for leg in range(1, 7):
                e = states.get(leg)
                if e is None or e[0] < self.since:
                    return False
                for k, v in want.items():
                    if k == "set_point":
                        continue
                    have = e[1].get(k)
                    if isinstance(v, bool) or isinstance(have, bool):
                        if bool(have) != bool(v):
                            return False
                    elif not isinstance(have, (int, float)) or abs(have - v) > 1e-6 * max(
                            1.0, abs(v)):
                        return False
        return True

    # -- the sequence ----------------------------------------------------------------------
    def poll(self):
        """Advance the sequence: timeouts, IMU hold in DRIVE, the periodic status."""
        now = self.now()
        c = self.cfg
        st = self.state
        age = now - self.since
        if st == WAIT_BOARDS:
            bad = [b for b in self.motors if (b.status or {}).get("state") == "ERROR"]
            if bad:
                self.abort("%s in ERROR (fault %s) before start: send it reset" % (
                    bad[0].node, (bad[0].status or {}).get("fault")))
            elif self._all_online() and self._imu_fresh(now):
                if c["gains"]:
                    self._send_gains()
                    self._enter(GAINS)
                else:
                    self._home()
            elif age > c["wait_s"]:
                missing = [b.node for b in self.motors + [self.imu]
                           if not (b.status or {}).get("online")]
                self.abort("timeout waiting for the boards: %s" % (
                    ("%s not online" % ", ".join(missing)) if missing
                    else "no IMU data on %s/imu" % self.prefix))
        elif st == GAINS:
            if self._gains_applied():
                self._home()
            elif age > c["gains_s"]:
                self.abort("gains not confirmed by the boards' controller states within %g s"
                           % c["gains_s"])
        elif st == HOMING:
            done = True
            for b in self.motors:
                s = b.status or {}
                if b.seen_start and s.get("state") == "IDLE" and s.get("homed"):
                    if b.homed_at is None:
                        b.homed_at = now
                else:
                    done = False
            if done:
                self._enter(PARKING)
            elif age > c["home_s"]:
                late = [b.node for b in self.motors if b.homed_at is None]
                self.abort("homing timeout: %s not homed within %g s" % (", ".join(late),
                                                                        c["home_s"]))
        elif st == PARKING:
            if self._parked(self.since):
                self._drive(now)
            elif age > c["park_s"]:
                far = ["M%d %s" % (leg, "-" if self.p_state.get(leg) is None else "%.1f" % (
                    self.p_state[leg][1].get("process_value", float("nan"))))
                    for leg in range(1, 7)]
                self.abort("parking timeout: not all legs at %g ± %g pulses within %g s (%s)"
                           % (c["park"], c["park_tol"], c["park_s"], ", ".join(far)))
        elif st == DRIVE:
            self._drive_poll(now, age)
        if not self.done:
            self._check_boards()
        if self._status_at is None or now - self._status_at >= c["status_s"]:
            self.report()

    def _send_gains(self):
        g = self.cfg["gains"]
        for leg in range(1, 7):
            if g.get("position"):
                self.publish("%s/M%d/P_Controller_Setting" % (self.prefix, leg), g["position"])
            if g.get("velocity"):
                self.publish("%s/M%d/V_Controller_Setting" % (self.prefix, leg), g["velocity"])

    def _home(self):
        for b in self.motors:
            b.seen_start = False
            b.homed_at = None
        self._enter(HOMING)
        for b in self.motors:
            self.command(b, "home")

    def _drive(self, now):
        pv = [self.p_state[leg][1]["process_value"] for leg in range(1, 7)]
        if self.cfg["reference"] == "drive":
            self.law.rereference()
        self.law.start(K.lengths_from_pulses(pv))
        self.last_cmd = None
        self.last_sent = (pv, now)
        self._last_hold = None
        self.drive_t0 = now
        for b in self.motors:
            b.in_drive = False
        self._enter(DRIVE)
        for b in self.motors:
            self.command(b, "drive")

    def _drive_poll(self, now, age):
        c = self.cfg
        if c["duration_s"] is not None and age >= c["duration_s"]:
            return self.stop("done: %g s in DRIVE" % c["duration_s"])
        if age > c["drive_s"]:
            late = [b.node for b in self.motors if (b.status or {}).get("state") != "DRIVE"]
            if late:
                return self.abort("%s not in DRIVE %g s after the drive command"
                                  % (", ".join(late), c["drive_s"]))
        last = self.last_imu_t if self.last_imu_t is not None else self.since
        silent = now - max(last, self.since)
        if silent > c["imu_abort_s"]:
            return self.abort("no IMU data for %.2f s in DRIVE" % silent)
        if silent > c["imu_hold_s"] and self.last_sent is not None and (
                self._last_hold is None or now - self._last_hold >= c["hold_every_s"]):
            self._last_hold = now
            self._send_setpoints(self.last_sent[0], [0.0] * 6, now, now)
            self._counts["hold"] += 1

    def _on_imu(self, body, now):
        try:
            o = body["orientation"]
            q = K.quat_normalize(K.quat_from_msg(o))
            w = body.get("angular_velocity") or {}
            omega = (float(w.get("x", 0.0)), float(w.get("y", 0.0)), float(w.get("z", 0.0)))
            a = body.get("linear_acceleration") or {}
            acc = (float(a.get("x", 0.0)), float(a.get("y", 0.0)), float(a.get("z", 0.0)))
            stamp = (body.get("header") or {}).get("stamp")
            stamp = float(stamp) if isinstance(stamp, (int, float)) else None
        except (KeyError, TypeError, ValueError):
            self._counts["bad_imu"] += 1
            return
        if not all(math.isfinite(x) for x in q + omega + acc):
            self._counts["bad_imu"] += 1
            return
        self.last_imu_t = now
        self.last_q = q
        if self.state != DRIVE:
            if self.law.q_ref is None and self.cfg["reference"] != "drive":
                self.law.q_ref = self.law.reference_from(q)
            return
        cmd = self.law.step(q, omega, acc, stamp if stamp is not None else now)
        self.last_cmd = cmd
        dot = cmd.set_point_dot if self.cfg["feed_forward"] else None
        self._send_setpoints(cmd.set_point, dot, stamp if stamp is not None else now, now)
        self._counts["limited"] += 1 if cmd.limited.limited else 0

    def _send_setpoints(self, sp, dot, stamp, now):
        body = {"stamp": round(stamp, 4), "set_point": [round(x, 4) for x in sp]}
        if dot is not None:
            body["set_point_dot"] = [round(x, 3) for x in dot]
        self.publish(self.prefix + "/setpoints", body)
        self.last_sent = (list(sp), now)
        for leg, q in self._sent.items():
            q.append((body["set_point"][leg - 1], now))
        self._counts["setpoints"] += 1

    # -- status ----------------------------------------------------------------------------
    def status(self):
        now = self.now()
        span = now - self._rate_since
        if span >= 0.5:
            self._rates = {k: v / span for k, v in self._counts.items()}
            self._counts.clear()
            self._rate_since = now
        rtt = self.rtt()
        d = {"state": self.state, "reason": self.reason, "t": round(now, 3),
             "in_state_s": round(now - self.since, 3),
             "boards": {b.node: (b.status or {}).get("state") if (b.status or {}).get(
                 "online") else "offline" for b in self.motors + [self.imu]},
             "predict": self.cfg["predict"], "feed_forward": self.cfg["feed_forward"],
             "heave": self.cfg["heave"], "centre": self.cfg["centre"],
             "reference": self.cfg["reference"],
             "lead_ms": round(self.law.lead * 1000, 1) if self.cfg["predict"] else 0.0,
             "rtt_ms": None if rtt is None else round(rtt * 1000, 1),
             "imu_hz": round(self._rates.get("imu", 0.0), 1),
             "setpoints_hz": round(self._rates.get("setpoints", 0.0), 1),
             "hold_hz": round(self._rates.get("hold", 0.0), 1),
             "limited_hz": round(self._rates.get("limited", 0.0), 1)}
        q = getattr(self, "last_q", None)
        if q is not None:
            r, p, y = K.quat_to_rpy(q)
            d["boat_deg"] = {"roll": round(r / DEG, 3), "pitch": round(p / DEG, 3),
                             "yaw": round(y / DEG, 3)}
        cmd = self.last_cmd
        if cmd is not None and self.state in (DRIVE, STOPPED, ABORTED):
            pose = cmd.pose
            hr = cmd.headroom
            i = min(range(6), key=lambda k: hr[k])
            d["pose"] = {"x_mm": round(pose[0] * 1000, 2), "y_mm": round(pose[1] * 1000, 2),
                         "z_mm": round(pose[2] * 1000, 2), "phi_deg": round(pose[3] / DEG, 3),
                         "theta_deg": round(pose[4] / DEG, 3),
                         "psi_deg": round(pose[5] / DEG, 3)}
            d["headroom_pulses"] = [round(x, 1) for x in hr]
            d["headroom_min"] = round(hr[i], 1)
            d["headroom_leg"] = i + 1
            d["s"] = round(cmd.s, 4)
            d["u"] = round(cmd.u, 4)
            d["ramp"] = round(cmd.ramp, 3)
            d["heave_mm"] = round(cmd.heave * 1000, 2)
            d["set_point"] = [round(x, 2) for x in cmd.set_point]
        if self.errors:
            t, node, err = self.errors[-1]
            d["last_board_error"] = "%s: %s" % (node, err)
        return d

    def report(self):
        self._status_at = self.now()
        d = self.status()
        self.publish(self.prefix + "/controller/status", d, retain=True)
        if self.on_status is not None:
            self.on_status(d)
        return d


def format_status(d):
    """One line of a status dict."""
    out = ["%-11s %6.1fs" % (d["state"], d.get("in_state_s", 0.0))]
    if d.get("reason"):
        out.append(d["reason"])
    b = d.get("boat_deg")
    if b:
        out.append("boat r %+5.2f p %+5.2f y %+6.2f°" % (b["roll"], b["pitch"], b["yaw"]))
    p = d.get("pose")
    if p:
        out.append("cmd φ %+5.2f θ %+5.2f ψ %+6.2f° z %6.1f mm" % (
            p["phi_deg"], p["theta_deg"], p["psi_deg"], p["z_mm"]))
        out.append("headroom %.1f p (leg %d)" % (d["headroom_min"], d["headroom_leg"]))
        out.append("s %.3f u %.3f" % (d["s"], d["u"]))
    out.append("imu %.0f/s sp %.0f/s" % (d["imu_hz"], d["setpoints_hz"]))
    if d.get("hold_hz"):
        out.append("HOLD %.0f/s" % d["hold_hz"])
    if d.get("rtt_ms") is not None:
        out.append("rtt %.0f ms" % d["rtt_ms"])
    out.append("lead %.0f ms" % d["lead_ms"])
    if d["state"] not in (DRIVE,):
        out.append(" ".join("%s:%s" % kv for kv in d["boards"].items()))
    return " | ".join(out)


# -- the command line ------------------------------------------------------------------------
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
    from tools.rig.recording.record import add_live_arguments
    add_live_arguments(ap)  # --record FILE, --foxglove [HOST:PORT]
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
        from tools.rig import site as site_mod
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


class _Delay:
    """Messages held for a fixed time (an emulated WiFi hop), delivered by pump()."""

    def __init__(self, seconds, clock):
        self.seconds = seconds
        self.clock = clock
        self._held = collections.deque()  # (due, fn, args), due in order

    def __call__(self, fn, *args):
        if self.seconds <= 0:
            return fn(*args)
        self._held.append((self.clock() + self.seconds, fn, args))

    def pump(self):
        now = self.clock()
        while self._held and self._held[0][0] <= now:
            _, fn, args = self._held.popleft()
            fn(*args)

    def flush(self):
        while self._held:
            _, fn, args = self._held.popleft()
            fn(*args)


def run_with_paho(make_controller, host, port, user=None, password=None, prefix="stewart",
                  now=None, hop_ms=0.0, on_poll=None, stats=None, out=None):
    """Run a PlatformController over paho-mqtt until it is done; returns its exit code (0
    stopped, 1 aborted or no broker, 130 Ctrl-C after sending stop).

    make_controller(publish, now) -> the controller (publish(topic, payload, retain=False);
    now() -> s: `now`, default time.monotonic() since the start). hop_ms: every message the
    controller receives and every one it sends is held that long (an emulated WiFi hop each
    way; IMU -> host -> motor board is then two hops). on_poll(ctl): called after each poll
    (under the lock), may call ctl.abort(). stats: a dict, kept up to date with "received"
    and "sent" message counts. out(line): where the connection problems go (print)."""
    import socket
    import threading
    import time

    import paho.mqtt.client as mqtt

    out = out or (lambda line: print(line, flush=True))
    if now is None:
        t0 = time.monotonic()
        now = lambda: time.monotonic() - t0  # noqa: E731
    stats = {} if stats is None else stats
    stats.setdefault("received", 0)
    stats.setdefault("sent", 0)
    lock = threading.RLock()
    delay = _Delay(hop_ms / 1000.0, time.monotonic)
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                         client_id="controller-%d" % (time.time_ns() % 1000000),
                         protocol=mqtt.MQTTv311)
    if user:
        client.username_pw_set(user, password)
    client.will_set(prefix + "/controller/status",
                    json.dumps({"state": "OFFLINE", "reason": "controller connection lost"}),
                    retain=True)

    def send(topic, payload, retain):
        client.publish(topic, payload, qos=1 if "/cmd" in topic else 0, retain=retain)
        stats["sent"] += 1

    def publish(topic, payload, retain=False):
        delay(send, topic, payload, retain)

    ctl = make_controller(publish, now)
    connected = threading.Event()

    def on_socket_open(c, userdata, sock):
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass

    def on_connect(c, userdata, flags, reason_code, properties):
        if reason_code.is_failure:
            out("controller: broker refused the connection: %s" % reason_code)
            return
        c.subscribe(prefix + "/#", qos=0)
        connected.set()

    def on_message(c, userdata, msg):
        with lock:
            stats["received"] += 1
            delay(ctl.on_message, msg.topic, msg.payload)

    client.on_socket_open = on_socket_open
    client.on_connect = on_connect
    client.on_message = on_message
    try:
        client.connect(host, port, keepalive=10)
    except OSError as e:
        out("controller: cannot reach the broker at %s:%d: %s" % (host, port, e))
        return 1
    client.loop_start()
    try:
        if not connected.wait(10):
            out("controller: no connection to the broker at %s:%d" % (host, port))
            return 1
        pause = 0.001 if hop_ms > 0 else 0.005
        while True:
            with lock:
                delay.pump()
                ctl.poll()
                if on_poll is not None and not ctl.done:
                    on_poll(ctl)
                if ctl.done:
                    break
            time.sleep(pause)
        if ctl.state == ABORTED:
            out("controller: ABORTED: %s" % ctl.reason)
        return ctl.exit_code
    except KeyboardInterrupt:
        with lock:
            ctl.stop("Ctrl-C")
        return 130
    finally:
        with lock:
            delay.flush()  # the stop commands go out now
        time.sleep(0.2)  # let the stop commands and the last status go out
        client.disconnect()
        client.loop_stop()


def main(argv=None):
    args = build_parser().parse_args(argv)
    cfg, (host, port), user, password = config_from_args(args)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)

    def on_status(d):
        if not args.quiet or d["state"] in (STOPPED, ABORTED):
            print("controller | " + format_status(d), flush=True)

    def make(publish, now):
        return PlatformController(publish, now, cfg, on_status=on_status,
                                  log=lambda s: print(s, flush=True))

    from tools.rig.recording.record import RunRecording
    recording = RunRecording(args.record, args.foxglove, cfg.get("prefix", "stewart"),
                             run={"site": args.site or ""})
    try:
        return run_with_paho(recording.wrap(make), host, port, user, password,
                             prefix=cfg.get("prefix", "stewart"))
    finally:
        recording.close()


if __name__ == "__main__":
    sys.exit(main())
