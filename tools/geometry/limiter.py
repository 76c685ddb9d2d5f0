"""The platform controller's attitude handling (SPEC §7) and pose limiter, in plain math.

Runs under CPython (`tools.geometry.limiter`) and MicroPython (`limiter`, with kinematics.py
beside it).

Compensation (compensating_pose). The first IMU attitude q_ref is the reference ("level");
the boat's rotation since then is q_rel = q_ref^-1 ⊗ q_now (expressed in the reference frame),
converted to ZYX roll/pitch/yaw (eq. 5.7), each clamped (±5°, ±5°, ±10°), rebuilt as
Rb = Rz(yaw)·Ry(pitch)·Rx(roll). The thesis rotates the base by Rb about the base origin
(plus the boat's heave h along the reference vertical), keeps the platform fixed in the world
at 1.2 m and takes leg length = |world platform joint - moved base joint|:
    |t_h + p_i - (Rb·b_i + h)| = |Rb^T·(t_h - h) + Rb^T·p_i - b_i|     (rotations keep lengths)
i.e. exactly the inverse kinematics of the platform pose in the base frame
    R = Rb^T = Rx(-roll)·Ry(-pitch)·Rz(-yaw)   -> XYZ angles (-roll, -pitch, -yaw), exact
    t = Rb^T·(0, 0, 1.2 - h)
Rotation centre: the base origin by default (as the thesis); `centre_z` moves it up the
base's axis (HOME_Z: about the platform origin, attitude-only compensation; the platform then
moves with the boat but needs far less leg speed, see tools/dev/workspace.py).
Differences from the thesis' code, on purpose: its limits were 0.0523599 rad = 3° (roll, pitch)
and 0.0872665 rad = 5° (yaw) although its comments say 5° and 10° (SPEC: 5/5/10); and it put
the platform at world (0, 0, 1.2) with the reference attitude, so a tilted start shifted the
platform sideways — here the reference attitude is the base's level and the platform starts
exactly at home.

Limiter (limit_pose / PoseLimiter). Given the desired pose offset from HOME
d = (x, y, z, phi, theta, psi) (m, rad; XYZ angles), its rate, the previous commanded offset
and the tick dt, it commands
    1. q_s = HOME + s·d with the largest s in [0, 1] (bisection) such that every leg is
       within [l_min, l_max] and its feed-forward speed J·(s·rate) within [-v_in, v_out];
    2. q = q_prev + u·(q_s - q_prev) with the largest u in [0, 1] such that no leg's set
       point gets more than `slack` ahead of a leg that follows the set points at full speed
       (v_out·dt out or v_in·dt in per tick; with slack 0: no leg moves more than that in a
       tick), and every leg stays within range.
The speed budget v_max is one speed for both directions, a pair (v_out, v_in), extending and
retracting, for every leg, or six such pairs, one per leg (leg_budgets): each leg's own
learned speeds each way (a loaded leg retracts slower than it extends).
One factor for all legs at each stage: the pose is scaled toward home (then rate-limited
along a straight line in pose space), never clipped leg by leg. s = 1 and u = 1 whenever the
desired motion is feasible. The bisection assumes the constraints are monotone along the
ray (they are, near home, for this geometry); the result is checked and s/u only ever shrink.

The lift (PoseLimiter, lift_rate). The compensation asks for a rotation: the platform's
height is free, and every leg lengthens as it rises. Legs that retract slower than they
extend (loaded) run out of speed first while they retract; a slow rise at those moments
(d(leg)/dz·rate_z added to every leg) moves the demand toward extension, where they have
speed to spare, and the platform sinks back in between. PoseLimiter adds such a heave, the
lift, of at most LIFT_LIMIT: its rate keeps every leg within LIFT_SHARE of its budget (else
within the budget) where one rate can, and heads back to 0 within LIFT_BACK_S where the
budget leaves room. It moves the platform's height by a few mm and leaves its attitude alone.
"""

import math

try:
    from . import kinematics as K
except ImportError:  # MicroPython: kinematics.py on sys.path
    import kinematics as K

DEG = math.pi / 180.0
ATTITUDE_LIMITS = (5.0 * DEG, 5.0 * DEG, 10.0 * DEG)  # roll, pitch, yaw (SPEC §6/§7)
HEAVE_LIMIT = 0.10  # m
MARGIN_PULSES = 2.0  # kept from the soft range's ends
L_MIN = K.L_ZERO + (K.SOFT_MIN + MARGIN_PULSES) * K.PULSE_M
L_MAX = K.L_ZERO + (K.SOFT_MAX - MARGIN_PULSES) * K.PULSE_M
V_MAX = K.V_DATASHEET  # m/s (56.8 pulses/s)
# the set points may run this far ahead of legs moving at full speed toward them (stage 2):
# their sample-to-sample noise passes (about 10 mm/s rms of leg speed in the emulated platform,
# the BNO055's quantisation and noise through the prediction), a jump is spread at full speed
STEP_SLACK_M = 0.5 * K.PULSE_M
# the lift (PoseLimiter): a heave of at most LIFT_LIMIT that keeps the legs' speeds within
# LIFT_SHARE of their budgets where one rate can, back to 0 within LIFT_BACK_S where it can
LIFT_SHARE = 0.9
LIFT_LIMIT = 0.02  # m
LIFT_BACK_S = 0.5


def _clamp(x, lim):
    return -lim if x < -lim else (lim if x > lim else x)


def relative_attitude(q_ref, q_now):
    """(roll, pitch, yaw) (rad, ZYX) of the boat's rotation since the reference,
    q_ref^-1 ⊗ q_now; quaternions (w, x, y, z)."""
    q = K.quat_mul(K.quat_conj(K.quat_normalize(q_ref)), K.quat_normalize(q_now))
    return K.zyx_from_matrix(K.quat_to_matrix(q))


def clamp_attitude(rpy, limits=ATTITUDE_LIMITS):
    return (_clamp(rpy[0], limits[0]), _clamp(rpy[1], limits[1]), _clamp(rpy[2], limits[2]))


def compensating_pose(
    q_ref, q_now, heave=0.0, limits=ATTITUDE_LIMITS, heave_limit=HEAVE_LIMIT, centre_z=0.0
):
    """Platform pose in the base frame that holds it level at home height in the world.

    q_ref, q_now: the boat's (IMU's) attitude, quaternions (w, x, y, z); heave: the boat's
    vertical displacement (m, up +) since the reference, clamped to ±heave_limit (0 turns
    heave compensation off). centre_z: height (m, base frame, on the base's axis) of the
    point the boat is taken to rotate about: 0.0 = the base origin (the thesis' ROS node;
    the platform origin is then held fixed in the world too, which costs leg speed: it
    translates 1.2 m × the tilt), HOME_Z = the platform origin (attitude only: the platform
    stays level but moves with the boat). Returns (pose, leg lengths): pose (x, y, z, phi,
    theta, psi) with R = Rx(phi)·Ry(theta)·Rz(psi) = Rb^T and
    t = c + Rb^T·((0, 0, 1.2 - h) - c), c = (0, 0, centre_z) (see the module docstring)."""
    roll, pitch, yaw = clamp_attitude(relative_attitude(q_ref, q_now), limits)
    pose = compensating_pose_rpy(roll, pitch, yaw, _clamp(heave, heave_limit), centre_z)
    return pose, K.leg_lengths(pose)


def compensating_pose_rpy(roll, pitch, yaw, heave=0.0, centre_z=0.0):
    """compensating_pose from the boat's (already clamped) ZYX attitude and heave."""
    rt = K.transpose(K.rot_zyx(roll, pitch, yaw))
    t = K.mat_vec(rt, (0.0, 0.0, K.HOME_Z - heave - centre_z))
    return (t[0], t[1], t[2] + centre_z, -roll, -pitch, -yaw)


def thesis_leg_lengths(rpy, heave=0.0, centre_z=0.0):
    """The thesis' way (SPEC §7): rotate the base joints about the base origin (or the
    point (0, 0, centre_z)) by Rz·Ry·Rx(rpy), lift by heave, platform joints fixed in the
    world at home; distances."""
    rb = K.rot_zyx(rpy[0], rpy[1], rpy[2])
    out = []
    for i in range(6):
        bi = K.B[i]
        b = K.mat_vec(rb, (bi[0], bi[1], bi[2] - centre_z))
        b = (b[0], b[1], b[2] + centre_z)
        p = K.P[i]
        dx = p[0] - b[0]
        dy = p[1] - b[1]
        dz = p[2] + K.HOME_Z - b[2] - heave
        out.append(math.sqrt(dx * dx + dy * dy + dz * dz))
    return out


def to_offset(pose):
    return tuple(pose[k] - K.HOME[k] for k in range(6))


def from_offset(offset, s=1.0):
    return tuple(K.HOME[k] + s * offset[k] for k in range(6))


def headroom(lengths, l_min=L_MIN, l_max=L_MAX):
    """Per leg: distance (m) to the nearer length limit (negative = outside)."""
    return [min(l - l_min, l_max - l) for l in lengths]


class Limited:
    """What limit_pose commands. offset/pose: the commanded pose offset from HOME and the
    pose; lengths (m) and set_point (pulses) of the legs; set_point_dot (pulses/s) and
    leg_speed (m/s): the legs' feed-forward speed; s: the scale of stage 1, u: the share of
    the step taken in stage 2 (both 1 when nothing was limited); headroom (m, per leg, from
    [l_min, l_max]); limited: s < 1 or u < 1; follower (m, per leg): legs that follow the
    set points at full speed (stage 2); lift (m): the lift in the pose (PoseLimiter)."""

    def __init__(self, offset, lengths, leg_speed, s, u, l_min, l_max, follower):
        self.offset = offset
        self.pose = from_offset(offset)
        self.lengths = lengths
        self.set_point = K.pulses(lengths)
        self.leg_speed = leg_speed
        self.set_point_dot = [v / K.PULSE_M for v in leg_speed]
        self.s = s
        self.u = u
        self.headroom = headroom(lengths, l_min, l_max)
        self.limited = s < 1.0 or u < 1.0
        self.follower = follower
        self.lift = 0.0

    def __repr__(self):
        return "Limited(s=%.4f, u=%.4f, set_point=%s)" % (
            self.s,
            self.u,
            ["%.2f" % v for v in self.set_point],
        )


def leg_budgets(v_max):
    """(v_out per leg, v_in per leg) (m/s, six each) of a speed budget: one speed, a pair
    (extending, retracting) for every leg, or six such pairs (legs 1..6)."""
    if isinstance(v_max, (tuple, list)):
        if len(v_max) == 6:
            return tuple(float(v[0]) for v in v_max), tuple(float(v[1]) for v in v_max)
        return (float(v_max[0]),) * 6, (float(v_max[1]),) * 6
    return (float(v_max),) * 6, (float(v_max),) * 6


def speed_budget(v_max):
    """(v_out, v_in) (m/s) of a speed budget (see leg_budgets): the slowest leg's each way."""
    v_out, v_in = leg_budgets(v_max)
    return min(v_out), min(v_in)


def _in_range(lengths, l_min, l_max):
    for l in lengths:
        if l < l_min or l > l_max:
            return False
    return True


_HOME_OK = {}  # (l_min, l_max) -> is home inside


def _largest(feasible, iterations, at_zero):
    """(x, feasible(x)) for the largest x in [0, 1] found by bisection where feasible(x) is
    not None; at_zero: the result for 0 (taken to be feasible)."""
    lo, hi, best = 0.0, 1.0, at_zero
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        r = feasible(mid)
        if r is None:
            hi = mid
        else:
            lo, best = mid, r
    return lo, best


def limit_pose(
    offset,
    rate,
    prev_offset,
    dt,
    l_min=L_MIN,
    l_max=L_MAX,
    v_max=V_MAX,
    iterations=24,
    prev_lengths=None,
    follower=None,
    slack=0.0,
    at_full=None,
):
    """Limit a desired pose offset (see the module docstring); returns a Limited.

    offset, prev_offset: (x, y, z, phi, theta, psi) from HOME (m, rad); rate: its time
    derivative (m/s, rad/s; None = unknown, no feed-forward check); dt: the tick (s);
    l_min/l_max: leg length range (m; default the soft range less 2 pulses each end);
    v_max: leg speed limit (m/s; see leg_budgets()).
    prev_offset must itself be within range (a previous output of this function, or HOME's
    offset (0,)*6 at start); prev_lengths: its leg lengths, if known (saves an inverse
    kinematics); follower: the lengths of legs following the set points at full speed (the
    previous result's `follower`; None: prev_lengths), and slack (m): how far ahead of them a
    set point may get; at_full: (leg lengths, leg speeds J·rate) of the desired pose itself,
    if known (saves its kinematics)."""
    ok_home = _HOME_OK.get((l_min, l_max))
    if ok_home is None:
        ok_home = _HOME_OK[(l_min, l_max)] = _in_range(K.leg_lengths(K.HOME), l_min, l_max)
    if not ok_home:
        raise ValueError("home is outside the leg length range")
    v_out, v_in = leg_budgets(v_max)

    def feasible(ls, sp):
        if not _in_range(ls, l_min, l_max):
            return None
        if sp is not None:
            for i in range(6):
                if sp[i] > v_out[i] or -sp[i] > v_in[i]:
                    return None
        return ls, sp

    def stage1(s):
        q = from_offset(offset, s)
        if rate is None:
            return feasible(K.leg_lengths(q), None)
        ls, rows = K.lengths_and_jacobian_euler(q)
        return feasible(ls, K.mat_vec6(rows, [s * v for v in rate]))

    s = 1.0
    r = stage1(1.0) if at_full is None else feasible(*at_full)
    if r is None:
        s, r = _largest(stage1, iterations, stage1(0.0))
    target = tuple(s * v for v in offset)
    lengths, speeds = r

    if prev_lengths is None:
        prev_lengths = K.leg_lengths(from_offset(prev_offset))
    if follower is None:
        follower = prev_lengths
    out_step = [v * dt for v in v_out]  # a leg at full speed, this tick
    in_step = [v * dt for v in v_in]

    def too_far(ls):
        for i in range(6):
            d = ls[i] - follower[i]
            if d > out_step[i] + slack or -d > in_step[i] + slack:
                return True
        return False

    def stage2(u):
        o = tuple(prev_offset[k] + u * (target[k] - prev_offset[k]) for k in range(6))
        ls = K.leg_lengths(from_offset(o))
        if not _in_range(ls, l_min, l_max) or too_far(ls):
            return None
        return o, ls

    u = 1.0
    limited = too_far(lengths)  # u = 1 is the target itself, whose lengths stage 1 has
    if limited:
        u, (target, lengths) = _largest(stage2, iterations, (tuple(prev_offset), prev_lengths))
    moved = [  # the legs at full speed toward the set points
        max(-in_step[i], min(out_step[i], lengths[i] - follower[i])) for i in range(6)
    ]
    if limited:  # feed-forward: the following legs' speed (within the budget)
        speeds = [m / dt for m in moved] if dt > 0 else [0.0] * 6
    elif speeds is None:
        speeds = [0.0] * 6
    follower = [follower[i] + moved[i] for i in range(6)]
    return Limited(target, lengths, speeds, s, u, l_min, l_max, follower)


def lift_rate(
    speeds, rises, lift, dt, v_max, share=LIFT_SHARE, limit=LIFT_LIMIT, back_s=LIFT_BACK_S
):
    """The rate (m/s, base z) for the lift at `lift` (m) that keeps every leg's speed
    speeds[i] + rises[i]·rate within `share` of its budget (else within the budget; else as
    near it as one rate gets them), heading back to 0 within back_s where the budget leaves
    room, never past ±limit. speeds: the legs' speeds without it (m/s), rises: d(leg)/dz."""
    v_out, v_in = leg_budgets(v_max)
    want = -lift / back_s
    floor, ceil = (-limit - lift) / dt, (limit - lift) / dt
    for k in (share, 1.0):
        lo, hi = floor, ceil
        for i in range(6):
            b, v = rises[i], speeds[i]
            lo = max(lo, (-k * v_in[i] - v) / b)
            hi = min(hi, (k * v_out[i] - v) / b)
        if lo <= hi:
            return min(max(want, lo), hi)
    return min(max(0.5 * (lo + hi), floor), ceil)


class PoseLimiter:
    """limit_pose with the previous commanded offset, the follower and the lift kept:
    step(offset, rate, dt). v_max (see leg_budgets) may be changed between steps; lift=False:
    no lift (nor without the pose's rate: it needs the legs' speeds). Setting `prev` (a new
    start) forgets the follower and the lift."""

    def __init__(
        self, l_min=L_MIN, l_max=L_MAX, v_max=V_MAX, start=None, slack=STEP_SLACK_M, lift=True
    ):
        self.l_min = l_min
        self.l_max = l_max
        self.v_max = v_max
        self.slack = slack
        self.use_lift = lift
        self._follower = None
        self.lift = 0.0
        self._prev_lengths = None  # of prev, once a step computed them
        self.prev = (0.0,) * 6 if start is None else tuple(start)

    @property
    def prev(self):
        """The previous commanded offset (setting it forgets its cached leg lengths)."""
        return self._prev

    @prev.setter
    def prev(self, offset):
        self._prev = tuple(offset)
        self._prev_lengths = None
        self._follower = None
        self.lift = 0.0

    def reset_from_lengths(self, lengths, guess=K.HOME):
        """Start from the pose the legs are at (forward kinematics)."""
        pose, info = K.forward(lengths, guess)
        if not info[2]:
            raise ValueError("forward kinematics did not converge: %r" % (info,))
        self.prev = to_offset(pose)
        return self.prev

    def step(self, offset, rate, dt):
        lift = self.lift
        at_full = None
        if self.use_lift and rate is not None and dt > 0:
            offset = (offset[0], offset[1], offset[2] + lift) + tuple(offset[3:])
            lengths, rows = K.lengths_and_jacobian_euler(from_offset(offset))
            speeds = K.mat_vec6(rows, rate)
            rises = [row[2] for row in rows]  # every leg lengthens as the platform rises
            lr = lift_rate(speeds, rises, lift, dt, self.v_max)
            rate = (rate[0], rate[1], rate[2] + lr) + tuple(rate[3:])
            at_full = (lengths, [speeds[i] + rises[i] * lr for i in range(6)])
            lift += lr * dt
        r = limit_pose(
            offset,
            rate,
            self._prev,
            dt,
            self.l_min,
            self.l_max,
            self.v_max,
            prev_lengths=self._prev_lengths,
            follower=self._follower,
            slack=self.slack,
            at_full=at_full,
        )
        self._prev = r.offset
        self._prev_lengths = r.lengths
        self._follower = r.follower
        self.lift = r.lift = lift
        return r
