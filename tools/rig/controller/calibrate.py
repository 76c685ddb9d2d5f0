"""The platform's calibrations (docs/CALIBRATION.md): `calibrate platform` (both IMUs, the
boat still) and `calibrate level` (a spirit level, no top IMU needed). Each is a procedure
the controller runs in DRIVE instead of the compensation (PlatformController.procedure):
command(ctl, now) gives the pose to command (through the limiter) or None when it is done;
result() then gives a calibration_file.Calibration and the fit's report.

Both average, at rest, each IMU's specific force (its raw stream, stewart/imu/raw and
<top>/raw: gravity's reaction, the vertical up in the chip's frame) and the six legs' counts;
the chips' fused orientations are not used (their fusion wanders by a tenth of a degree over
a minute, and their headings are their magnetometers'). A residual accelerometer offset is
one with the mounting: what is found is the effective mounting.

PlatformCalibration. The controller visits STATIONS (platform poses, XYZ angles about home:
tilts both ways about both axes, yaws, mixed), moving MOVE_S between them (smoothstep, its
rate fed forward), settling SETTLE_S, then averaging AVERAGE_S. With the boat still the base
IMU's vertical is g_b = M_bᵀ·u and the top IMU's g_k = Nᵀ·R_kᵀ·u (u = Bᵀ·ẑ the vertical in
the base's frame, B the boat, M_b and M_t the mountings, R_k the design's rotation for the
counts, E the build's error there, about constant within the ±5° the legs reach, N = E·M_t).
Least squares (Gauss-Newton, numeric Jacobian; N's rotation vector and u's tilt, 5 unknowns,
3 residuals per station) gives N whole and u; g_b then gives M_b's tilt. What it levels: the
top IMU (C·N·ẑ = ẑ), or, told the top IMU's mounting on the plate by a level calibration
(`top_on_plate`), the plate (C·N·M_tᵀ·ẑ = ẑ). Not observable: M_b's yaw (the base does not
turn while the boat is still); E apart from M_t, and the leg offsets and joints one by one
(observability.py: the stations' Fisher information, reported); heights and positions (no
IMU sees them); M_b apart from the plate's own tilt, to better than a tenth of a degree
(only their sum matters: it levels what is levelled). The controller then takes M_b out of
every base sample and tilts every commanded pose by C.

LevelCalibration. The operator jogs the platform (jog(droll, dpitch)) until a spirit level on
the top plate reads level, then confirm(); the controller averages AVERAGE_S and stores the
base IMU's mounting tilt M_b that makes that pose level: M_bᵀ·(R_k·ẑ) = g_b, the smallest
such rotation (its yaw is not observable: 0). With a top IMU it also stores that IMU's
mounting on the (level) plate: M_t with M_tᵀ·ẑ = g_t (its yaw: not observable).
"""

import math

from tools.geometry import kinematics as K
from tools.rig.controller.calibration_file import Calibration
from tools.rig.controller.observability import exp_rot, separation_sd

DEG = math.pi / 180.0
# platform poses (phi, theta, psi; degrees about home): within the ±5°/±10° the legs reach
STATIONS_DEG = (
    (0.0, 0.0, 0.0),
    (4.0, 0.0, 0.0),
    (-4.0, 0.0, 0.0),
    (0.0, 4.0, 0.0),
    (0.0, -4.0, 0.0),
    (3.0, 0.0, 8.0),
    (0.0, 3.0, -8.0),
    (-3.0, 0.0, -8.0),
    (0.0, -3.0, 8.0),
    (2.5, 2.5, 0.0),
    (-2.5, -2.5, 0.0),
    (0.0, 0.0, 8.0),
    (0.0, 0.0, -8.0),
    (0.0, 0.0, 0.0),
)
MOVE_S = 1.2  # between stations (8° in 1.2 s: at most 10°/s, within the legs' speed)
SETTLE_S = 0.8  # the legs stand, the IMUs' fusion follows
AVERAGE_S = 2.0
ITERATIONS = 10
PARAMETERS = 5  # N's rotation vector, the base's vertical's tilt
UP = (0.0, 0.0, 1.0)


def _unit(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


def _move(start, goal, t, move_s):
    """(offset, rate) t s into a smoothstep move from `start` to `goal` (6-vectors)."""
    x = min(max(t / move_s, 0.0), 1.0)
    f, df = x * x * (3 - 2 * x), 6 * x * (1 - x) / move_s
    return (
        tuple(start[i] + f * (goal[i] - start[i]) for i in range(6)),
        tuple(df * (goal[i] - start[i]) for i in range(6)),
    )


def log_rot(r):
    """The rotation vector (rad) of a rotation matrix (row-major 9-tuple; angle < π)."""
    c = max(-1.0, min(1.0, 0.5 * (r[0] + r[4] + r[8] - 1.0)))
    a = math.acos(c)
    v = (r[7] - r[5], r[2] - r[6], r[3] - r[1])
    k = 0.5 if a < 1e-9 else 0.5 * a / math.sin(a)
    return (k * v[0], k * v[1], k * v[2])


def level_tilt(v):
    """(roll, pitch) of C = Rz·Ry·Rx(roll, pitch, 0) with C·v = ẑ (v a unit vector)."""
    return math.atan2(v[1], v[2]), -math.asin(max(-1.0, min(1.0, v[0])))


def tilt_between(u, v):
    """The smallest rotation taking unit vector u to v (row-major 9-tuple)."""
    c = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    s = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    if s < 1e-15:
        return exp_rot((0.0, 0.0, 0.0))
    a = math.atan2(s, d)
    return exp_rot((c[0] / s * a, c[1] / s * a, c[2] / s * a))


def _rpy(r):
    return K.zyx_from_matrix(r)


class _Average:
    """Sums of the two IMUs' specific forces and the legs' counts over a station's averaging
    window: at rest the specific force is gravity's reaction, the vertical (up) in the
    chip's frame, whatever its fusion makes of it."""

    def __init__(self):
        self.n = self.n_top = 0
        self.base = [0.0] * 3
        self.top = [0.0] * 3
        self.counts = [0.0] * 6

    def add(self, f_base, f_top, counts):
        self.n += 1
        for k in range(3):
            self.base[k] += f_base[k]
        if f_top is not None:
            self.n_top += 1
            for k in range(3):
                self.top[k] += f_top[k]
        for i in range(6):
            self.counts[i] += counts[i]

    def verticals(self):
        """The vertical (unit, up) in the base IMU's and the top IMU's frame (None: no
        samples)."""
        return _unit(self.base), _unit(self.top) if self.n_top else None

    def pose(self):
        """The design's pose for the mean counts (forward kinematics)."""
        pose, (_, _, ok) = K.forward(K.lengths_from_pulses([c / self.n for c in self.counts]))
        return pose if ok else None


def base_force(ctl):
    """The base IMU's latest specific force (stewart/imu/raw), or None (none yet, or the IMU
    silent)."""
    f = ctl.attitude.force
    t = ctl.last_imu_t
    if f is None or t is None or ctl.now() - t > ctl.cfg["top_imu_silent_s"]:
        return None
    return f


def counts_of(ctl):
    """The six legs' latest process values (pulses), or None."""
    out = []
    for leg in range(1, 7):
        st = ctl.p_state.get(leg)
        pv = st[1].get("process_value") if st is not None else None
        if not isinstance(pv, (int, float)):
            return None
        out.append(float(pv))
    return out


class PlatformCalibration:
    """calibrate platform (see the module docstring)."""

    name = "platform"

    def __init__(
        self,
        stations_deg=STATIONS_DEG,
        move_s=MOVE_S,
        settle_s=SETTLE_S,
        average_s=AVERAGE_S,
        top_on_plate=None,
    ):
        # the top IMU's mounting on the plate (ZYX rad), if a level calibration found it: the
        # plate's own tilt is then N·M_tᵀ, and the correction levels the plate
        self.top_on_plate = None if top_on_plate is None else tuple(top_on_plate)
        self.stations = [(0.0, 0.0, 0.0) + tuple(a * DEG for a in s) for s in stations_deg]
        self.move_s, self.settle_s, self.average_s = move_s, settle_s, average_s
        self.period = move_s + settle_s + average_s
        self.averages = [_Average() for _ in self.stations]
        self.t0 = None
        self.done = False
        self.duration_s = self.period * len(self.stations)

    def _at(self, t):
        """(station index, phase, time in phase) at t since the start."""
        k = int(t // self.period)
        x = t - k * self.period
        if x < self.move_s:
            return k, "move", x
        if x < self.move_s + self.settle_s:
            return k, "settle", x - self.move_s
        return k, "average", x - self.move_s - self.settle_s

    def command(self, ctl, now):
        """The pose offset and its rate now (None when done); averages what came in."""
        if self.t0 is None:
            self.t0, self.start = now, ctl.law.limiter.prev  # from where the legs are parked
        k, phase, x = self._at(now - self.t0)
        if k >= len(self.stations):
            self.done = True
            return None
        goal = self.stations[k]
        if phase == "move":
            return _move(self.stations[k - 1] if k else self.start, goal, x, self.move_s)
        if phase == "average":
            self._sample(ctl, k)
        return goal, (0.0,) * 6

    def _sample(self, ctl, k):
        counts, base = counts_of(ctl), base_force(ctl)
        if base is None or counts is None:
            return
        res = ctl.residual
        if res is None or not res.force_fresh(ctl.now()):
            return
        self.averages[k].add(base, res.force, counts)

    # -- the fit ---------------------------------------------------------------------------
    def observations(self):
        """(g_b, [(R_k, g_k)]): the vertical in the base IMU's frame (mean over the stations)
        and, per station with data, the design's rotation for the counts and the vertical in
        the top IMU's frame."""
        obs, gb, n = [], [0.0, 0.0, 0.0], 0
        self.poses = []
        for a in self.averages:
            if a.n == 0:
                continue
            pose = a.pose()
            if pose is None:
                continue
            vb, vt = a.verticals()
            for i, v in enumerate(vb):
                gb[i] += v
            n += 1
            self.poses.append(pose)
            obs.append((K.rot_xyz(pose[3], pose[4], pose[5]), vt))
        return _unit(gb) if n else None, obs

    @staticmethod
    def residuals(x, obs):
        """g_k - Nᵀ·R_kᵀ·u per station (x: N's rotation vector, u's tilt (about x, y))."""
        nt = K.transpose(exp_rot(x[:3]))
        u = K.mat_vec(exp_rot((x[3], x[4], 0.0)), UP)
        out = []
        for rk, gk in obs:
            m = K.mat_vec(nt, K.mat_vec(K.transpose(rk), u))
            out.extend((gk[0] - m[0], gk[1] - m[1], gk[2] - m[2]))
        return out

    def fit(self, obs):
        """(x, residuals, JᵀJ) of the least squares (Gauss-Newton, numeric Jacobian)."""
        n = PARAMETERS
        x = [0.0] * n
        h = 1e-7
        jtj = None
        for _ in range(ITERATIONS):
            r = self.residuals(x, obs)
            jac = []
            for j in range(n):
                xp = list(x)
                xp[j] += h
                rp = self.residuals(xp, obs)
                jac.append([(rp[i] - r[i]) / h for i in range(len(r))])  # column j
            jtj = [[sum(a * b for a, b in zip(jac[i], jac[j])) for j in range(n)] for i in range(n)]
            jtr = [sum(a * b for a, b in zip(jac[i], r)) for i in range(n)]
            dx = K.solve(jtj, [-v for v in jtr])
            x = [x[i] + dx[i] for i in range(n)]
            if max(abs(v) for v in dx) < 1e-12:
                break
        return x, self.residuals(x, obs), jtj

    def result(self, rig=""):
        """(Calibration, report dict); ValueError if too few stations had data."""
        gb, obs = self.observations()
        if len(obs) < 4:
            raise ValueError(
                "calibrate platform: only %d of %d stations averaged (is the top IMU "
                "streaming?)" % (len(obs), len(self.stations))
            )
        x, r, jtj = self.fit(obs)
        n, m = PARAMETERS, len(r)
        ssr = sum(v * v for v in r)
        sigma2 = ssr / max(m - 2 * len(obs) // 3 - n, 1)  # a unit vector: 2 of its 3 count
        try:
            cov = [K.solve(jtj, [1.0 if i == j else 0.0 for i in range(n)]) for j in range(n)]
            sd = [math.sqrt(max(cov[j][j] * sigma2, 0.0)) / DEG for j in range(n)]
        except ValueError:
            sd = [float("inf")] * n
        eig = K.sym_eigenvalues(jtj)
        big = eig[-1]
        weak = [name for name, e in zip(("N", "N", "N", "u", "u"), eig) if e < 1e-6 * big]
        top = exp_rot(x[:3])
        u = K.mat_vec(exp_rot((x[3], x[4], 0.0)), UP)
        mb = tilt_between(gb, u)  # M_b·g_b = u: its tilt (its yaw: unobservable, 0)
        br, bp, _ = _rpy(mb)
        if self.top_on_plate is None:  # level the top IMU: C·N·ẑ = ẑ
            plate = level_tilt(K.mat_vec(top, UP))
            cal = Calibration((br, bp, 0.0), plate, _rpy(top), "platform", rig)
        else:  # level the plate: its z axis is N·(M_tᵀ·ẑ)
            w = K.mat_vec(K.transpose(K.rot_zyx(*self.top_on_plate)), UP)
            plate = level_tilt(_unit(K.mat_vec(top, w)))
            cal = Calibration((br, bp, 0.0), plate, self.top_on_plate, "platform", rig)
            cal.levels = "plate"
        noise = math.sqrt(ssr / max(m - len(obs), 1))  # per component (2 of each 3 count)
        apart = separation_sd(self.poses, noise)
        report = {
            "stations": len(obs),
            "samples": sum(a.n for a in self.averages),
            "residual_rms_deg": round(math.asin(min(1.0, math.sqrt(ssr / m))) / DEG, 5),
            "sd_deg": {
                "top_through_plate_rotvec": [round(v, 5) for v in sd[:3]],
                "base_vertical": [round(v, 5) for v in sd[3:]],
            },
            "condition": round(math.sqrt(big / eig[0]), 1) if eig[0] > 0 else None,
            "weak": weak,
            "observable": [
                "base IMU mounting (roll, pitch), with the plate's own tilt (sd %.2f° apart)"
                % max(apart["base_vertical_deg"]),
                "top IMU through the top plate (roll, pitch, yaw)",
            ]
            + (
                ["levels the plate (the top IMU's mounting on it told)"]
                if self.top_on_plate
                else []
            ),
            "not_observable": [
                "base IMU mounting yaw (the base does not turn while the boat is still)",
                "the top IMU's tilt on the plate apart from the plate's own: sd %.2f° "
                "(calibrate level separates them)" % max(apart["top_imu_on_plate_deg"]),
                "the leg offsets one by one: sd %.2f mm, no better than the build's spread "
                "(only their tilt of the plate, one with the base IMU's)"
                % max(apart["leg_offsets_mm"]),
                "the joint errors, heights and positions",
            ],
            "separation_sd": apart,
            "top_through_plate_deg": [round(v / DEG, 5) for v in _rpy(top)],
            "levels": cal.levels,
        }
        cal.fit = report
        return cal, report


class LevelCalibration:
    """calibrate level (see the module docstring): jog(), confirm(), then it averages."""

    name = "level"
    JOG_LIMIT = 5.0 * DEG

    def __init__(self, average_s=AVERAGE_S, start=(0.0, 0.0), move_s=MOVE_S):
        self.average_s = average_s
        self.move_s = move_s
        self.roll, self.pitch = start
        self.t0 = None
        self.confirmed_at = None
        self.average = _Average()
        self.done = False

    def jog(self, droll, dpitch):
        """Tilt the platform by (droll, dpitch) rad (before confirm())."""
        if self.confirmed_at is None:
            lim = self.JOG_LIMIT
            self.roll = min(max(self.roll + droll, -lim), lim)
            self.pitch = min(max(self.pitch + dpitch, -lim), lim)

    def confirm(self):
        self.confirmed_at = -1.0  # from the next command on

    def command(self, ctl, now):
        if self.t0 is None:
            self.t0, self.start = now, ctl.law.limiter.prev
        goal = (0.0, 0.0, 0.0, self.roll, self.pitch, 0.0)
        if now - self.t0 < self.move_s:  # from where the legs are parked
            return _move(self.start, goal, now - self.t0, self.move_s)
        if self.confirmed_at is not None:
            if self.confirmed_at < 0:
                self.confirmed_at = now
            elif now - self.confirmed_at >= self.average_s:
                self.done = True
                return None
            counts, base = counts_of(ctl), base_force(ctl)
            if base is not None and counts is not None:
                res = ctl.residual
                top = res.force if res is not None and res.force_fresh(now) else None
                self.average.add(base, top, counts)
        return goal, (0.0,) * 6

    def result(self, rig=""):
        a = self.average
        pose = a.pose() if a.n else None
        if pose is None:
            raise ValueError("calibrate level: nothing averaged (no IMU data or leg states)")
        rk = K.rot_xyz(pose[3], pose[4], pose[5])
        zb, zt = a.verticals()  # the vertical in each IMU's frame
        # M_bᵀ·(R_k·ẑ) = zb: M_b the smallest rotation taking zb to R_k·ẑ
        mb = tilt_between(zb, K.mat_vec(rk, (0.0, 0.0, 1.0)))
        top = None
        if zt is not None:  # the plate is level: its z axis, in the top IMU's frame, is zt
            top = level_tilt(zt) + (0.0,)  # M_t with M_tᵀ·ẑ = zt (its yaw: not observable)
        r, p, _ = _rpy(mb)
        cal = Calibration((r, p, 0.0), (0.0, 0.0), top, "level", rig)
        report = {
            "samples": a.n,
            "pose_deg": [round(v / DEG, 4) for v in pose[3:]],
            "observable": ["base IMU mounting (roll, pitch)"]
            + (["top IMU mounting on the plate (roll, pitch)"] if top else []),
            "not_observable": ["base IMU mounting yaw", "the leg offsets and joints one by one"],
        }
        cal.fit = report
        return cal, report
