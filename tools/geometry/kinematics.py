"""Kinematics of the 6-6 Stewart platform (SPEC §5), in plain math.

Runs unchanged under CPython and MicroPython (only `math`; no numpy, dataclasses, typing or
f-strings): the host's platform controller and the emulator's physics import it as
`tools.geometry.kinematics`, the MicroPython VM as `kinematics` (tests map tools/ to /lib).

Frames and units
  base frame B0: origin at the centre of the base, z up; metres, radians.
  pose q = (x, y, z, phi, theta, psi): the platform origin P0 in B0 and its orientation
      R = Rx(phi)·Ry(theta)·Rz(psi)            (thesis eq. 3.7/3.8, "XYZ")
  HOME = (0, 0, 1.2, 0, 0, 0): level, platform origin 1.2 m above the base origin.
  leg i (1..6, index i-1 here) joins base joint b_i to platform joint p_i (SPEC §5 table):
      b_i = (0.408 cos a_i, 0.408 sin a_i, +0.105), a = +7, -7, 247, 233, 127, 113 deg
      p_i = (0.210 cos c_i, 0.210 sin c_i, -0.106), c = +42, -42, 282, 198, 162, 78 deg
  set point (pulses) = (leg length - 0.88 m) / 0.00127 m; soft range 0 .. 354 pulses.

Attitude conventions: the IMU's quaternion -> Euler (thesis eq. 5.7) is ZYX, i.e. the boat's
rotation is Rz(yaw)·Ry(pitch)·Rx(roll), while the platform pose uses XYZ. They meet exactly
in the compensation: the platform's rotation relative to the base is the transpose of the
boat's, (Rz(y)Ry(p)Rx(r))^T = Rx(-r)·Ry(-p)·Rz(-y), so the XYZ pose angles are simply
(phi, theta, psi) = (-roll, -pitch, -yaw) (tools/geometry/limiter.py, compensating_pose).

Main functions
  rot_xyz(phi, theta, psi) -> R (flat row-major 9-tuple; rot_zyx for roll/pitch/yaw)
  leg_vectors(q) -> six [lx, ly, lz] (l_i = t + R p_i - b_i);  leg_lengths(q) -> six m
  pulses(lengths) / lengths_from_pulses(p)
  jacobian(q) -> 6 rows [e_i, (R p_i x e_i)]: leg speeds = J·[t_dot; omega] (leg_speeds)
  euler_rates_to_omega(q, rates): omega (base frame) from (phi, theta, psi) rates
  leg_forces(q, wrench) -> g = (J^T)^-1 tau (solve: Gaussian elimination, partial pivoting)
  forward(lengths, guess) -> (pose, (iterations, residual m, converged)): Newton from guess
  singular_values(J), manipulability(J) (= |det J|), condition(J)
"""

import math

# -- geometry (SPEC §5) --------------------------------------------------------------------
R_BASE = 0.408
R_PLATFORM = 0.210
Z_BASE = 0.105  # base joints above the base origin
Z_PLATFORM = -0.106  # platform joints below the platform origin
HOME_Z = 1.2
BASE_DEG = (7.0, -7.0, 247.0, 233.0, 127.0, 113.0)
PLATFORM_DEG = (42.0, -42.0, 282.0, 198.0, 162.0, 78.0)
HOME = (0.0, 0.0, HOME_Z, 0.0, 0.0, 0.0)

L_MIN_PHYSICAL = 0.877  # m, datasheet stroke limits of the leg
L_MAX_PHYSICAL = 1.334
L_MIN_CODE = 0.88  # m, the limits the thesis' code used
L_MAX_CODE = 1.33
PULSE_M = 0.00127  # m per hall pulse
L_ZERO = 0.88  # leg length at 0 pulses
SOFT_MIN = 0  # pulses (SPEC §9.3)
SOFT_MAX = 354
V_DATASHEET = 0.0721  # m/s, no-load speed (datasheet)
V_MEASURED = 0.112  # m/s, measured on the prototype

_DEG = math.pi / 180.0
_DOUBLE = (1.0 + 1e-12) != 1.0  # False on the ESP32 (single-precision floats)
# Newton's default tolerance on the leg lengths (m): far below a pulse (1.27 mm) either way.
FK_TOL = 1e-10 if _DOUBLE else 5e-6


def _joints(radius, degs, z):
    out = []
    for a in degs:
        out.append((radius * math.cos(a * _DEG), radius * math.sin(a * _DEG), z))
    return tuple(out)


B = _joints(R_BASE, BASE_DEG, Z_BASE)  # base joints b_i in B0
P = _joints(R_PLATFORM, PLATFORM_DEG, Z_PLATFORM)  # platform joints p_i in P0


# -- rotations -----------------------------------------------------------------------------
def rot_xyz(phi, theta, psi):
    """R = Rx(phi)·Ry(theta)·Rz(psi) (eq. 3.8) as a row-major 9-tuple."""
    cf = math.cos(phi)
    sf = math.sin(phi)
    ct = math.cos(theta)
    st = math.sin(theta)
    cp = math.cos(psi)
    sp = math.sin(psi)
    return (
        ct * cp,
        -ct * sp,
        st,
        cf * sp + cp * sf * st,
        cf * cp - sf * st * sp,
        -ct * sf,
        sf * sp - cf * cp * st,
        cp * sf + cf * st * sp,
        cf * ct,
    )


def rot_zyx(roll, pitch, yaw):
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) (the IMU's/tf's RPY convention), row-major 9-tuple."""
    cr = math.cos(roll)
    sr = math.sin(roll)
    cp = math.cos(pitch)
    sp = math.sin(pitch)
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def _asin(x):
    return math.asin(max(-1.0, min(1.0, x)))


def xyz_from_matrix(r):
    """(phi, theta, psi) with Rx(phi)·Ry(theta)·Rz(psi) = r (|theta| < 90 deg)."""
    return (math.atan2(-r[5], r[8]), _asin(r[2]), math.atan2(-r[1], r[0]))


def zyx_from_matrix(r):
    """(roll, pitch, yaw) with Rz(yaw)·Ry(pitch)·Rx(roll) = r (|pitch| < 90 deg)."""
    return (math.atan2(r[7], r[8]), _asin(-r[6]), math.atan2(r[3], r[0]))


def mat_mul(a, b):
    """3×3 product of row-major 9-tuples."""
    return (
        a[0] * b[0] + a[1] * b[3] + a[2] * b[6],
        a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
        a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
        a[3] * b[0] + a[4] * b[3] + a[5] * b[6],
        a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
        a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
        a[6] * b[0] + a[7] * b[3] + a[8] * b[6],
        a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
        a[6] * b[2] + a[7] * b[5] + a[8] * b[8],
    )


def transpose(r):
    return (r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8])


def mat_vec(r, v):
    return (
        r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
        r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
    )


# -- quaternions: (w, x, y, z) = (q0, q1, q2, q3) as in eq. 5.7 ---------------------------
def quat_from_msg(o):
    """(w, x, y, z) from a sensor_msgs/Imu orientation dict {x, y, z, w}."""
    return (float(o["w"]), float(o["x"]), float(o["y"]), float(o["z"]))


def quat_normalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0.0:
        raise ValueError("zero quaternion")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_mul(a, b):
    """Hamilton product a ⊗ b (rotate by b, then by a, both in the fixed frame)."""
    return (
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )


def quat_to_matrix(q):
    """Rotation matrix (row-major 9-tuple) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def quat_from_rpy(roll, pitch, yaw):
    """Unit quaternion (w, x, y, z) of Rz(yaw)·Ry(pitch)·Rx(roll) (tf2's setRPY)."""
    cr = math.cos(roll / 2)
    sr = math.sin(roll / 2)
    cp = math.cos(pitch / 2)
    sp = math.sin(pitch / 2)
    cy = math.cos(yaw / 2)
    sy = math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_rpy(q):
    """(roll, pitch, yaw) of a unit quaternion (w, x, y, z), ZYX (thesis eq. 5.7)."""
    q0, q1, q2, q3 = q
    return (
        math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2)),
        _asin(2 * (q0 * q2 - q3 * q1)),
        math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3)),
    )


# -- inverse kinematics --------------------------------------------------------------------
def leg_vectors(q):
    """Six leg vectors l_i = t + R·p_i - b_i (base frame, m), as [lx, ly, lz] lists."""
    r = rot_xyz(q[3], q[4], q[5])
    x, y, z = q[0], q[1], q[2]
    out = []
    for i in range(6):
        px, py, pz = P[i]
        bx, by, bz = B[i]
        out.append(
            [
                x + r[0] * px + r[1] * py + r[2] * pz - bx,
                y + r[3] * px + r[4] * py + r[5] * pz - by,
                z + r[6] * px + r[7] * py + r[8] * pz - bz,
            ]
        )
    return out


def leg_lengths(q, joints=None):
    """Six leg lengths ||t + R·p_i - b_i|| (m) for the pose q (joints: (b, p), six base and
    six platform joints of another build; None: the design's B, P)."""
    b_j, p_j = (B, P) if joints is None else joints
    r = rot_xyz(q[3], q[4], q[5])
    x, y, z = q[0], q[1], q[2]
    out = []
    for i in range(6):
        px, py, pz = p_j[i]
        bx, by, bz = b_j[i]
        lx = x + r[0] * px + r[1] * py + r[2] * pz - bx
        ly = y + r[3] * px + r[4] * py + r[5] * pz - by
        lz = z + r[6] * px + r[7] * py + r[8] * pz - bz
        out.append(math.sqrt(lx * lx + ly * ly + lz * lz))
    return out


def pulses(lengths):
    """Set points (pulses, float) of leg lengths (m): (l - 0.88) / 0.00127."""
    return [(l - L_ZERO) / PULSE_M for l in lengths]


def lengths_from_pulses(p):
    return [L_ZERO + n * PULSE_M for n in p]


def in_soft_range(lengths, margin=0.0):
    """True if every set point is within SOFT_MIN + margin .. SOFT_MAX - margin pulses."""
    for s in pulses(lengths):
        if not (SOFT_MIN + margin <= s <= SOFT_MAX - margin):
            return False
    return True


# -- Jacobian, speeds, forces --------------------------------------------------------------
def _rows(q, euler, joints=None):
    """(lengths, rows). rows[i] = [e_i, c_i] with c_i = R p_i × e_i (the inverse Jacobian of
    eq. 3.14); with euler=True the rotational part is w.r.t. (phi, theta, psi) instead of
    omega: c_i·E, E's columns x, Rx(phi)·y, Rx(phi)Ry(theta)·z (omega = E·angle rates).
    joints: (b, p) of another build (None: the design's)."""
    b_j, p_j = (B, P) if joints is None else joints
    phi = q[3]
    theta = q[4]
    r = rot_xyz(phi, theta, q[5])
    x, y, z = q[0], q[1], q[2]
    if euler:
        cf = math.cos(phi)
        sf = math.sin(phi)
        e2x = r[2]  # third column of R = Rx(phi)Ry(theta)·z
        e2y = r[5]
        e2z = r[8]
    lengths = []
    rows = []
    for i in range(6):
        px, py, pz = p_j[i]
        bx, by, bz = b_j[i]
        rx = r[0] * px + r[1] * py + r[2] * pz
        ry = r[3] * px + r[4] * py + r[5] * pz
        rz = r[6] * px + r[7] * py + r[8] * pz
        lx = x + rx - bx
        ly = y + ry - by
        lz = z + rz - bz
        n = math.sqrt(lx * lx + ly * ly + lz * lz)
        ex = lx / n
        ey = ly / n
        ez = lz / n
        cx = ry * ez - rz * ey
        cy = rz * ex - rx * ez
        cz = rx * ey - ry * ex
        lengths.append(n)
        if euler:
            rows.append([ex, ey, ez, cx, cf * cy + sf * cz, e2x * cx + e2y * cy + e2z * cz])
        else:
            rows.append([ex, ey, ez, cx, cy, cz])
    return lengths, rows


def jacobian(q):
    """The 6×6 inverse Jacobian (eq. 3.14): row i = [e_i^T, (R p_i × e_i)^T], e_i the unit
    leg vector; leg speeds = J·[t_dot; omega], omega in the base frame (rad/s)."""
    return _rows(q, False)[1]


def jacobian_euler(q):
    """d(leg lengths)/d(x, y, z, phi, theta, psi) (6×6): what Newton's method uses."""
    return _rows(q, True)[1]


def lengths_and_jacobian_euler(q):
    """(leg_lengths(q), jacobian_euler(q)) in one pass."""
    return _rows(q, True)


def euler_rates_to_omega(q, rates):
    """Angular velocity (base frame, rad/s) of R = Rx·Ry·Rz moving at (phi, theta, psi)
    rates: omega = phi_dot·x + theta_dot·Rx(phi)·y + psi_dot·Rx(phi)Ry(theta)·z."""
    phi = q[3]
    theta = q[4]
    cf = math.cos(phi)
    sf = math.sin(phi)
    ct = math.cos(theta)
    st = math.sin(theta)
    a, b, c = rates[0], rates[1], rates[2]
    return (a + c * st, b * cf - c * sf * ct, b * sf + c * cf * ct)


def mat_vec6(m, v):
    """m·v for a 6-column matrix (list of rows) and a 6-vector."""
    a, b, c, d, e, f = v
    return [r[0] * a + r[1] * b + r[2] * c + r[3] * d + r[4] * e + r[5] * f for r in m]


def leg_speeds(q, t_dot, omega):
    """Leg speeds (m/s) l_dot = J·[t_dot; omega] (omega in the base frame)."""
    v = (t_dot[0], t_dot[1], t_dot[2], omega[0], omega[1], omega[2])
    return mat_vec6(jacobian(q), v)


def pose_rate_leg_speeds(q, q_dot):
    """Leg speeds (m/s) for a pose rate q_dot = (x, y, z, phi, theta, psi rates)."""
    return mat_vec6(jacobian_euler(q), q_dot)


def solve(a, b):
    """x with a·x = b (n×n, lists): Gaussian elimination with partial pivoting on a copy.
    Raises ValueError when a is singular to working precision."""
    n = len(b)
    m = [list(a[i]) + [b[i]] for i in range(n)]
    _eliminate(m, n)
    return _back(m, n)


def _eliminate(m, n):
    """Forward elimination in place on the augmented n×(n+1) matrix m; returns det(a)."""
    det = 1.0
    scale = 0.0
    for row in m:
        for v in row[:n]:
            if abs(v) > scale:
                scale = abs(v)
    tiny = scale * (1e-13 if _DOUBLE else 1e-6)
    for k in range(n):
        piv = k
        big = abs(m[k][k])
        for i in range(k + 1, n):
            a = abs(m[i][k])
            if a > big:
                big = a
                piv = i
        if big <= tiny:
            raise ValueError("singular matrix")
        if piv != k:
            m[k], m[piv] = m[piv], m[k]
            det = -det
        rk = m[k]
        d = rk[k]
        det *= d
        for i in range(k + 1, n):
            ri = m[i]
            f = ri[k] / d
            if f != 0.0:
                for j in range(k + 1, n + 1):
                    ri[j] -= f * rk[j]
    return det


def _back(m, n):
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        ri = m[i]
        s = ri[n]
        for j in range(i + 1, n):
            s -= ri[j] * x[j]
        x[i] = s / ri[i]
    return x


def det(a):
    """Determinant (n×n) by the same elimination (0.0 if singular to working precision)."""
    n = len(a)
    m = [list(row) + [0.0] for row in a]
    try:
        return _eliminate(m, n)
    except ValueError:
        return 0.0


def leg_forces(q, wrench):
    """Leg forces g (N, > 0 = the leg pushes, compression) with J^T·g = tau (eq. 3.15/3.16).
    tau = (Fx, Fy, Fz, Mx, My, Mz): the wrench the legs must exert on the platform, about the
    platform origin, base axes (for a static payload of mass m: (0, 0, m·9.81, 0, 0, 0))."""
    j = jacobian(q)
    jt = [[j[r][c] for r in range(6)] for c in range(6)]
    return solve(jt, wrench)


# -- forward kinematics --------------------------------------------------------------------
def forward(lengths, guess=HOME, tol=None, max_iter=30, joints=None):
    """Pose (x, y, z, phi, theta, psi) with the given leg lengths, by Newton's method from
    `guess` (the last pose: the solution nearest to it is found; FK has up to 40); joints:
    (b, p) of another build (None: the design's).

    Returns (pose, (iterations, residual, converged)): iterations = Newton steps taken,
    residual = max |length error| (m) at the returned pose, converged = residual <= tol.
    Each step costs one pass over the legs (lengths and the analytic Jacobian together) and a
    6×6 solve; from a pose a few ms old it converges in 1–3 steps."""
    if tol is None:
        tol = FK_TOL
    q = list(guess)
    it = 0
    while True:
        ls, rows = _rows(q, True, joints)
        res = 0.0
        for i in range(6):
            d = lengths[i] - ls[i]
            rows[i].append(d)
            if abs(d) > res:
                res = abs(d)
        if res <= tol or it >= max_iter:
            break
        try:
            _eliminate(rows, 6)
        except ValueError:
            break
        dq = _back(rows, 6)
        # a step longer than 0.2 m or 0.2 rad is cut back (keeps a far guess from jumping
        # to another branch); near the solution the steps are tiny and Newton is undamped
        big = 0.0
        for v in dq:
            if abs(v) > big:
                big = abs(v)
        f = 0.2 / big if big > 0.2 else 1.0
        for k in range(6):
            q[k] += f * dq[k]
        it += 1
    return tuple(q), (it, res, res <= tol)


# -- singular values, manipulability, condition -------------------------------------------
def sym_eigenvalues(a, sweeps=50):
    """Eigenvalues (ascending) of a symmetric n×n matrix by cyclic Jacobi rotations."""
    n = len(a)
    m = [list(row) for row in a]
    eps = 1e-30 if _DOUBLE else 1e-14
    for _ in range(sweeps):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += m[i][j] * m[i][j]
        diag = 0.0
        for i in range(n):
            diag += m[i][i] * m[i][i]
        if off <= eps * diag or off == 0.0:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                apr = m[p][r]
                if apr == 0.0:
                    continue
                theta = (m[r][r] - m[p][p]) / (2.0 * apr)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p, r
                    mkp = m[k][p]
                    mkr = m[k][r]
                    m[k][p] = c * mkp - s * mkr
                    m[k][r] = s * mkp + c * mkr
                for k in range(n):  # rows p, r
                    mpk = m[p][k]
                    mrk = m[r][k]
                    m[p][k] = c * mpk - s * mrk
                    m[r][k] = s * mpk + c * mrk
    return sorted(m[i][i] for i in range(n))


def singular_values(j):
    """Singular values (descending) of j: square roots of the eigenvalues of j^T·j. The
    columns mix units (translation: 1, rotation: m), so these depend on the length unit."""
    n = len(j[0])
    jtj = [[sum(j[k][a] * j[k][b] for k in range(len(j))) for b in range(n)] for a in range(n)]
    return sorted((math.sqrt(max(v, 0.0)) for v in sym_eigenvalues(jtj)), reverse=True)


def manipulability(j):
    """Product of the singular values (= |det J| for the square inverse Jacobian)."""
    return abs(det(j))


def condition(j):
    """sigma_max / sigma_min (inf at a singularity)."""
    s = singular_values(j)
    return s[0] / s[-1] if s[-1] > 0.0 else float("inf")
