"""The boat's motion: analytic motion sources for the IMU model and the platform benchmarks.

Frames and conventions (SPEC §4):
- World: z up (gravity is −g·z). x is whatever the yaw is measured from; the BNO055 model
  takes world x as magnetic north unless told otherwise (so the world is north-west-up).
- Body: the boat, x forward, y left, z up (ROS REP-103).
- Attitude: ZYX Euler angles, R = Rz(yaw)·Ry(pitch)·Rx(roll), body → world
  (v_world = R·v_body); `q` = (w, x, y, z) of the same rotation, w ≥ 0.
- `omega_body`: the body-frame angular velocity, exact from the Euler rates:
  ω = (φ' − ψ'·sinθ,  θ'·cosφ + ψ'·sinφ·cosθ,  −θ'·sinφ + ψ'·cosφ·cosθ).
- `acc_world`: the linear acceleration of the boat's centre of rotation in the world frame
  (heave on z; surge and centripetal acceleration when underway), m/s²; `heave`: the z
  displacement, m.
- `alpha_body`: the body-frame angular acceleration (the derivative of `omega_body`), from
  the Euler angles' second derivatives; `specific_force_at(r)`: what an ideal
  accelerometer at `r` (body frame, m from the centre of rotation: the lever arm) reads.

A boat underway (course and speed changes) is host_emulator/underway.py.

Every source has `state(t_s)` → MotionState; all derivatives are analytic, so a state is
exact at any t and sources are pure functions of time (deterministic for a given seed).

Sources: `Still` (a fixed attitude), `SineSea` (the thesis profile, SPEC §6: roll and pitch
±2° at ±12°/s, heave acceleration ±0.4 m/s², slow yaw), `IrregularSea` (a seeded
Pierson-Moskowitz/JONSWAP sum of sinusoids scaled to the same peaks; `swell()`: one with
periods of 3–8 s and ±5°, the thesis' requirement) and `Stations` (hold a list of
attitudes in turn with smooth moves between them: the "six faces" of a manual accelerometer
calibration).
"""

import math
import random

from tools.geometry import kinematics as K

G = 9.80665  # standard gravity, m/s²
DEG = math.pi / 180


# -- rotations ---------------------------------------------------------------------------------
def quat_from_euler(roll, pitch, yaw):
    """(w, x, y, z) of Rz(yaw)·Ry(pitch)·Rx(roll), w ≥ 0 (kinematics.quat_from_rpy)."""
    q = K.quat_from_rpy(roll, pitch, yaw)
    return q if q[0] >= 0 else tuple(-c for c in q)


euler_from_quat = K.quat_to_rpy  # (roll, pitch, yaw), ZYX: thesis eq. 5.7 (SPEC §4)


def matrix_from_quat(q):
    """3×3 rotation matrix (tuple of rows) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def matrix_from_euler(roll, pitch, yaw):
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def quat_from_matrix(m):
    """Unit quaternion (w ≥ 0) of a proper rotation matrix (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = (s / 4, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2 * math.sqrt(1 + m00 - m11 - m22)
        q = ((m21 - m12) / s, s / 4, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2 * math.sqrt(1 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, s / 4, (m12 + m21) / s)
    else:
        s = 2 * math.sqrt(1 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, s / 4)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)  # (sum()'s order: the same bits)
    return (w / n, x / n, y / n, z / n) if w / n >= 0 else (-w / n, -x / n, -y / n, -z / n)


def _row_times(r, b0, b1, b2):
    return (
        r[0] * b0[0] + r[1] * b1[0] + r[2] * b2[0],
        r[0] * b0[1] + r[1] * b1[1] + r[2] * b2[1],
        r[0] * b0[2] + r[1] * b1[2] + r[2] * b2[2],
    )


def mat_mul(a, b):
    # written out (no generator): the BNO055 model and the platform's physics call these
    # per sample
    (a0, a1, a2), (b0, b1, b2) = a, b
    return (_row_times(a0, b0, b1, b2), _row_times(a1, b0, b1, b2), _row_times(a2, b0, b1, b2))


def mat_vec(m, v):
    x, y, z = v
    return (
        m[0][0] * x + m[0][1] * y + m[0][2] * z,
        m[1][0] * x + m[1][1] * y + m[1][2] * z,
        m[2][0] * x + m[2][1] * y + m[2][2] * z,
    )


def transpose(m):
    (a, b, c), (d, e, f), (g, h, i) = m
    return ((a, d, g), (b, e, h), (c, f, i))


def omega_from_euler_rates(roll, pitch, droll, dpitch, dyaw):
    """Body-frame angular velocity of R = Rz(ψ)·Ry(θ)·Rx(φ) from the Euler rates (exact)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (droll - dyaw * sp, dpitch * cr + dyaw * sr * cp, -dpitch * sr + dyaw * cr * cp)


def alpha_from_euler(roll, pitch, droll, dpitch, dyaw, ddroll, ddpitch, ddyaw):
    """Body-frame angular acceleration: the time derivative of omega_from_euler_rates."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (
        ddroll - ddyaw * sp - dyaw * dpitch * cp,
        ddpitch * cr
        - dpitch * droll * sr
        + ddyaw * sr * cp
        + dyaw * (droll * cr * cp - dpitch * sr * sp),
        -ddpitch * sr
        - dpitch * droll * cr
        + ddyaw * cr * cp
        - dyaw * (droll * sr * cp + dpitch * cr * sp),
    )


def cross(a, b):
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


# -- the state ---------------------------------------------------------------------------------
class MotionState:
    """The boat at one instant (see the module docstring for frames and units)."""

    __slots__ = (
        "t",
        "roll",
        "pitch",
        "yaw",
        "droll",
        "dpitch",
        "dyaw",
        "_q",
        "omega_body",
        "acc_world",
        "heave",
        "heave_rate",
        "_matrix",
        "dd",
    )

    def __init__(
        self,
        t,
        roll,
        pitch,
        yaw,
        droll=0.0,
        dpitch=0.0,
        dyaw=0.0,
        acc_world=(0.0, 0.0, 0.0),
        heave=0.0,
        heave_rate=0.0,
        dd=(0.0, 0.0, 0.0),
    ):
        self.t = t
        self.roll, self.pitch, self.yaw = roll, pitch, yaw
        self.droll, self.dpitch, self.dyaw = droll, dpitch, dyaw
        self._q = None  # q: computed when asked for (the BNO055 model never is)
        self.omega_body = omega_from_euler_rates(roll, pitch, droll, dpitch, dyaw)
        self.acc_world = tuple(acc_world)
        self.heave = heave
        self.heave_rate = heave_rate
        self._matrix = None
        self.dd = dd  # the Euler angles' second derivatives (roll'', pitch'', yaw''), rad/s²

    @property
    def q(self):
        """(w, x, y, z) of the attitude, w ≥ 0 (computed once)."""
        q = self._q
        if q is None:
            q = self._q = quat_from_euler(self.roll, self.pitch, self.yaw)
        return q

    def matrix(self):
        """R, body → world (computed once: a state is an instant, never changed after)."""
        m = self._matrix
        if m is None:
            m = self._matrix = matrix_from_euler(self.roll, self.pitch, self.yaw)
        return m

    def tilt(self):
        """Angle between body z and world z, rad."""
        return math.acos(max(-1.0, min(1.0, math.cos(self.roll) * math.cos(self.pitch))))

    def specific_force_body(self, g=G):
        """What an ideal accelerometer on the boat reads: Rᵀ·(acc_world + g·z_up), m/s²."""
        a = self.acc_world
        return mat_vec(transpose(self.matrix()), (a[0], a[1], a[2] + g))

    @property
    def alpha_body(self):
        """The body-frame angular acceleration, rad/s²."""
        return alpha_from_euler(self.roll, self.pitch, self.droll, self.dpitch, self.dyaw, *self.dd)

    def specific_force_at(self, r, g=G):
        """What an ideal accelerometer at r (body frame, m from the centre of rotation: the
        lever arm) reads, body frame: Rᵀ·(acc_world + g·z_up) + α×r + ω×(ω×r)."""
        f = self.specific_force_body(g)
        if not (r[0] or r[1] or r[2]):
            return f
        w = self.omega_body
        t = cross(self.alpha_body, r)
        c = cross(w, cross(w, r))
        return (f[0] + t[0] + c[0], f[1] + t[1] + c[1], f[2] + t[2] + c[2])

    def __repr__(self):
        return "MotionState(t=%.3f, roll=%.3f°, pitch=%.3f°, yaw=%.3f°, heave=%.4f m)" % (
            self.t,
            self.roll / DEG,
            self.pitch / DEG,
            self.yaw / DEG,
            self.heave,
        )


class MotionSource:
    def state(self, t_s):
        raise NotImplementedError

    def tilt_deg(self, t_s):
        """Total tilt (body z against world z) at t, degrees."""
        return self.state(t_s).tilt() / DEG


# -- sources -----------------------------------------------------------------------------------
class Still(MotionSource):
    """A boat (or a bench) that does not move: a fixed attitude, degrees."""

    def __init__(self, roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0):
        self.roll, self.pitch, self.yaw = roll_deg * DEG, pitch_deg * DEG, yaw_deg * DEG

    def state(self, t_s):
        return MotionState(t_s, self.roll, self.pitch, self.yaw)


class _Sines:
    """Σ a_i·sin(w_i·t + p_i) with its first two derivatives."""

    __slots__ = ("terms",)

    def __init__(self, terms):
        self.terms = tuple(terms)  # (a, w, p)

    def scaled(self, k):
        return _Sines((a * k, w, p) for a, w, p in self.terms)

    def value(self, t):
        return sum(a * math.sin(w * t + p) for a, w, p in self.terms)

    def all(self, t):
        """(x, x', x'')."""
        x = dx = ddx = 0.0
        for a, w, p in self.terms:
            s, c = math.sin(w * t + p), math.cos(w * t + p)
            x += a * s
            dx += a * w * c
            ddx -= a * w * w * s
        return x, dx, ddx


class SineSea(MotionSource):
    """The thesis profile (SPEC §6) as pure sines.

    roll = roll_deg·sin(ωt), pitch = pitch_deg·sin(ωt + pitch_phase): peak rate = amplitude·ω
    (2° · 6 rad/s = 12°/s). Heave acceleration = heave_acc·sin(ω_h·t + heave_phase)
    (ω_h = ω unless given), displacement −heave_acc/ω_h²·sin(…). Yaw = yaw_deg +
    yaw_amp_deg·sin(yaw_omega·t) + yaw_rate_deg_s·t (a slow oscillation and/or drift)
    + turn (a Turn: the boat changes course; None: it keeps it).
    """

    def __init__(
        self,
        roll_deg=2.0,
        pitch_deg=2.0,
        omega=6.0,
        pitch_phase=1.1,
        heave_acc=0.4,
        heave_omega=None,
        heave_phase=0.4,
        yaw_deg=0.0,
        yaw_amp_deg=5.0,
        yaw_omega=0.1,
        yaw_rate_deg_s=0.0,
        turn=None,
    ):
        self.roll = _Sines([(roll_deg * DEG, omega, 0.0)])
        self.pitch = _Sines([(pitch_deg * DEG, omega, pitch_phase)])
        wh = omega if heave_omega is None else heave_omega
        self.heave = _Sines([(-heave_acc / (wh * wh), wh, heave_phase)]) if heave_acc else None
        self.yaw0 = yaw_deg * DEG
        self.yaw = _Sines([(yaw_amp_deg * DEG, yaw_omega, 0.0)])
        self.yaw_rate = yaw_rate_deg_s * DEG
        self.turn = turn

    def state(self, t_s):
        return _state(
            t_s, self.roll, self.pitch, self.yaw, self.yaw0, self.yaw_rate, self.heave, self.turn
        )


class Turn:
    """A change of course: from start_s the boat turns through `degrees` (sign: direction)
    at `rate_deg_s`, reaching that rate and coming back to none over `ramp_s` each (a
    trapezoid of yaw rate; a survey boat turns at 3-6 °/s)."""

    def __init__(self, start_s, degrees, rate_deg_s=6.0, ramp_s=3.0):
        self.start = start_s
        self.rate = math.copysign(abs(rate_deg_s) * DEG, degrees)
        self.ramp = ramp_s
        # the angle is rate·(duration - ramp): the two ramps together turn rate·ramp
        self.duration = abs(degrees) / abs(rate_deg_s) + ramp_s

    def at(self, t):
        """(yaw, yaw rate, yaw acceleration) the turn adds at t (rad, rad/s, rad/s²)."""
        u = t - self.start
        d, ramp, r = self.duration, self.ramp, self.rate
        if u <= 0:
            return 0.0, 0.0, 0.0
        if u >= d:
            return r * (d - ramp), 0.0, 0.0
        if u < ramp:
            return 0.5 * r * u * u / ramp, r * u / ramp, r / ramp
        if u <= d - ramp:
            return r * (u - 0.5 * ramp), r, 0.0
        v = d - u  # time left
        return r * (d - ramp) - 0.5 * r * v * v / ramp, r * v / ramp, -r / ramp


def _state(t, roll, pitch, yaw, yaw0, yaw_rate, heave, turn=None):
    r, dr, ddr = roll.all(t)
    p, dp, ddp = pitch.all(t)
    y, dy, ddy = yaw.all(t)
    if turn is not None:
        ty, tdy, tddy = turn.at(t)
        y, dy, ddy = y + ty, dy + tdy, ddy + tddy
    z = dz = ddz = 0.0
    if heave is not None:
        z, dz, ddz = heave.all(t)
    return MotionState(
        t,
        r,
        p,
        yaw0 + y + yaw_rate * t,
        dr,
        dp,
        dy + yaw_rate,
        (0.0, 0.0, ddz),
        z,
        dz,
        (ddr, ddp, ddy),
    )


def pm_spectrum(w, wp, gamma=1.0):
    """Pierson-Moskowitz shape with peak ωp, JONSWAP peak enhancement γ (γ = 1: PM)."""
    s = w**-5 * math.exp(-1.25 * (wp / w) ** 4)
    if gamma != 1.0:
        sigma = 0.07 if w <= wp else 0.09
        s *= gamma ** math.exp(-((w - wp) ** 2) / (2 * sigma * sigma * wp * wp))
    return s


class IrregularSea(MotionSource):
    """A seeded irregular sea: roll, pitch and heave each a sum of `n` sinusoids drawn from a
    JONSWAP spectrum (peak `omega_p` rad/s, enhancement `gamma`), random phases and jittered
    frequencies from `random.Random(seed)`.

    Scaling: over [0, horizon_s] (sampled every 10 ms) each channel is scaled by one factor so
    that its peak rate is `peak_rate_deg_s` or its peak angle `peak_angle_deg`, whichever is
    reached first (so neither is exceeded there; with the defaults the rate is the binding
    one and the angle peaks near 2°); heave acceleration peaks at `heave_acc`. Outside the
    horizon a sum of sines can peak somewhat higher. `peaks` holds the scaled peaks.
    Yaw: yaw_deg + a slow random oscillation of `yaw_amp_deg` (periods of tens of seconds) +
    yaw_rate_deg_s·t + turn (a Turn, or None).
    """

    SCALE_DT = 0.01

    def __init__(
        self,
        seed=0,
        n=20,
        omega_p=5.0,
        gamma=3.3,
        peak_angle_deg=2.0,
        peak_rate_deg_s=12.0,
        heave_acc=0.4,
        yaw_deg=0.0,
        yaw_amp_deg=5.0,
        yaw_rate_deg_s=0.0,
        horizon_s=120.0,
        w_range=(0.6, 2.5),
        turn=None,
    ):
        rng = random.Random(seed)
        self.seed = seed
        w_lo, w_hi = w_range[0] * omega_p, w_range[1] * omega_p
        dw = (w_hi - w_lo) / n

        def channel():
            terms = []
            for i in range(n):
                w = w_lo + (i + rng.random()) * dw
                a = math.sqrt(2 * pm_spectrum(w, omega_p, gamma) * dw)
                terms.append((a, w, rng.uniform(0, 2 * math.pi)))
            return _Sines(terms)

        steps = int(horizon_s / self.SCALE_DT) + 1
        ts = [k * self.SCALE_DT for k in range(steps)]
        self.peaks = {}

        def angle_channel(name):
            c = channel()
            vals = [c.all(t) for t in ts]
            pa = max(abs(v[0]) for v in vals)
            pr = max(abs(v[1]) for v in vals)
            k = min(peak_angle_deg * DEG / pa, peak_rate_deg_s * DEG / pr)
            self.peaks[name + "_deg"] = pa * k / DEG
            self.peaks[name + "_rate_deg_s"] = pr * k / DEG
            return c.scaled(k)

        self.roll = angle_channel("roll")
        self.pitch = angle_channel("pitch")
        self.heave = None
        if heave_acc:
            c = channel()
            # displacement terms: acceleration a·sin → displacement −a/w²·sin
            c = _Sines((-a / (w * w), w, p) for a, w, p in c.terms)
            pk = max(abs(c.all(t)[2]) for t in ts)
            self.heave = c.scaled(heave_acc / pk)
            self.peaks["heave_acc"] = heave_acc
        yaw_terms = [(1.0, rng.uniform(0.05, 0.2), rng.uniform(0, 2 * math.pi)) for _ in range(3)]
        ya = sum(a for a, _, _ in yaw_terms)
        self.yaw = _Sines((yaw_amp_deg * DEG * a / ya, w, p) for a, w, p in yaw_terms)
        self.yaw0 = yaw_deg * DEG
        self.yaw_rate = yaw_rate_deg_s * DEG
        self.turn = turn

    def state(self, t_s):
        return _state(
            t_s, self.roll, self.pitch, self.yaw, self.yaw0, self.yaw_rate, self.heave, self.turn
        )


def swell(seed=0, **kw):
    """A swell within the thesis' requirement (SPEC §6: ±5° at periods of 3–8 s): an
    IrregularSea narrow around a 6 s period, its components between 3 and 8 s, roll and
    pitch peaking at 5° (the angle binds: the rate stays near 5°/s), heave ±0.5 m/s²."""
    wp = 2 * math.pi / 6.0
    args = dict(
        omega_p=wp,
        w_range=(2 * math.pi / 8.0 / wp, 2 * math.pi / 3.0 / wp),
        peak_angle_deg=5.0,
        peak_rate_deg_s=12.0,
        heave_acc=0.5,
    )
    args.update(kw)
    return IrregularSea(seed=seed, **args)


def smoothstep(u):
    """(s, ds/du, d²s/du²) of 3u² − 2u³ on [0, 1]: starts and ends at rest."""
    return u * u * (3 - 2 * u), 6 * u * (1 - u), 6 - 12 * u


class Stations(MotionSource):
    """Hold each attitude of `attitudes_deg` [(roll, pitch, yaw), …] for `dwell_s`, moving to
    the next in `move_s` (smoothstep in each Euler angle: at rest at both ends), then stay
    at the last one. FACES: the six faces of a manual accelerometer calibration."""

    FACES = ((0, 0, 0), (180, 0, 0), (90, 0, 0), (-90, 0, 0), (0, 89, 0), (0, -89, 0))

    def __init__(self, attitudes_deg=FACES, dwell_s=1.5, move_s=1.0):
        self.att = [tuple(a * DEG for a in att) for att in attitudes_deg]
        self.dwell = dwell_s
        self.move = move_s

    def state(self, t_s):
        period = self.dwell + self.move
        k = int(max(t_s, 0.0) // period)
        if k >= len(self.att) - 1:
            return MotionState(t_s, *self.att[-1])
        u = max(t_s, 0.0) - k * period - self.dwell
        a, b = self.att[k], self.att[k + 1]
        if u <= 0:
            return MotionState(t_s, *a)
        s, ds, dds = smoothstep(u / self.move)
        ang = [x + (y - x) * s for x, y in zip(a, b)]
        rates = [(y - x) * ds / self.move for x, y in zip(a, b)]
        acc = tuple((y - x) * dds / self.move**2 for x, y in zip(a, b))
        return MotionState(t_s, *ang, *rates, dd=acc)
