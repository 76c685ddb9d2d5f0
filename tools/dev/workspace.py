"""Workspace analysis of the Stewart platform (SPEC §5/§6), vectorised with numpy.

    .venv/bin/python -m tools.dev.workspace [--step 0.02] [--thesis-grid] [--plot out.png]

Prints a report: (1) the thesis' grid workspace (x -1.5…1.5, y -1.5…0, z 0…4; a point is
inside when all six legs are within limits; default step 2 cm, --thesis-grid uses the
thesis' 1 cm / 0.5 cm / 1 cm, 36 M points, a few seconds), (2) the heave (z) range at the
centre vs yaw, checking the thesis' claim that at 45° yaw the platform can still heave
43 cm, (3) the requirement box (heave ±10 cm, roll ±5°, pitch ±5°, yaw ±10°): corners and
a grid, the smallest leg headroom, the margin of each axis with the others at their box
limits, (4) the leg speeds the thesis' ship motion demands, with and without heave, against
the 72.1 mm/s (datasheet) and 112 mm/s (measured) actuators.

Coordinates are SPEC §5's: z is the platform origin's height above the base origin. The
thesis' workspace_calculation.m put both joint circles at the origins' heights (no 0.105 /
0.106 m offsets), so its z is the joint planes' separation = our z - 0.211 m.

Findings (code limits 0.88…1.33 m unless said; the report prints them all):
  * home: all legs 1.0239 m = 113.3 pulses; at yaw 0 the centre heaves z 1.050…1.514
    (46.4 cm: -15.0/+31.4 cm from home). The thesis grid (36 M points) takes ~0.3 s.
  * yaw 45°: heave range at the centre 40.4 cm (code), 41.2 cm (physical 0.877…1.334),
    40.4 cm (soft range): the thesis' "still 43 cm at 45° yaw" does not hold (43 cm is
    reached at about 22° yaw; the longest column of the 45° grid slice is 40 cm too).
  * the requirement box as a platform pose box about home is inside the soft range (min
    headroom 17.9 mm at heave -10 cm, roll -5°, pitch +5°, yaw -10°; heave reaches
    -11.9/+28.1 cm with the other axes at their limits). As boat motion compensated about
    the base origin (the thesis' ROS node, platform origin fixed in the world) the platform
    also translates up to 11 cm and the corner (roll +5°, pitch +5°, yaw +10°, heave +10 cm)
    is 11 mm outside; about the platform origin (attitude only) all of it is inside (20 mm).
  * speeds (sea roll 2°·sin 6t, pitch 2°·sin(6t + 1.1), 12°/s peak): about the base origin
    the legs need 105 mm/s (over the 72.1 mm/s datasheet, within the 112 mm/s measured),
    about the platform origin 48.5 mm/s (within both; the thesis' "within spec" matches
    this one). Heave 10 cm at 0.4 m/s² (ω = 2 rad/s, 0.2 m/s) needs 0.23–0.30 m/s of leg
    speed: over both actuators; heave alone within 72.1 mm/s is 3.7 cm at ω = 2 rad/s. The
    thesis' "almost 100 mm/s with 0.4 m/s of heave" cannot be: 0.4 m/s of heave alone needs
    ~0.39 m/s of leg speed (each leg is 15° off vertical).
"""

import argparse
import itertools
import math
import sys
import time

import numpy as np
from matplotlib.figure import Figure  # no pyplot: no global backend, nothing to close

from tools.geometry import kinematics as K

DEG = math.pi / 180.0
B = np.array(K.B)  # (6, 3)
P = np.array(K.P)
LIMITS = {
    "code": (K.L_MIN_CODE, K.L_MAX_CODE),
    "physical": (K.L_MIN_PHYSICAL, K.L_MAX_PHYSICAL),
    "soft": (K.L_ZERO + K.SOFT_MIN * K.PULSE_M, K.L_ZERO + K.SOFT_MAX * K.PULSE_M),
}
BOX = {"z": 0.10, "phi": 5 * DEG, "theta": 5 * DEG, "psi": 10 * DEG}  # SPEC §6
AXES = ("x", "y", "z", "phi", "theta", "psi")


def rot_xyz(phi, theta, psi):
    """R = Rx·Ry·Rz for arrays of angles: shape (..., 3, 3)."""
    phi, theta, psi = np.broadcast_arrays(
        np.asarray(phi, float), np.asarray(theta, float), np.asarray(psi, float)
    )
    cf, sf, ct, st, cp, sp = (
        np.cos(phi),
        np.sin(phi),
        np.cos(theta),
        np.sin(theta),
        np.cos(psi),
        np.sin(psi),
    )
    r = np.empty(phi.shape + (3, 3))
    r[..., 0, 0] = ct * cp
    r[..., 0, 1] = -ct * sp
    r[..., 0, 2] = st
    r[..., 1, 0] = cf * sp + cp * sf * st
    r[..., 1, 1] = cf * cp - sf * st * sp
    r[..., 1, 2] = -ct * sf
    r[..., 2, 0] = sf * sp - cf * cp * st
    r[..., 2, 1] = cp * sf + cf * st * sp
    r[..., 2, 2] = cf * ct
    return r


def leg_lengths(poses):
    """Leg lengths (..., 6) of poses (..., 6) = (x, y, z, phi, theta, psi)."""
    poses = np.asarray(poses, float)
    r = rot_xyz(poses[..., 3], poses[..., 4], poses[..., 5])
    rp = np.einsum("...ij,kj->...ki", r, P)  # (..., 6, 3)
    v = poses[..., None, :3] + rp - B
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _fixed_rotation_offsets(phi=0.0, theta=0.0, psi=0.0):
    """R·p_i - b_i for one orientation: (6, 3); leg vector = t + this."""
    return rot_xyz(phi, theta, psi) @ P.T - B.T  # (3, 6)


def grid_workspace(xs, ys, zs, phi=0.0, theta=0.0, psi=0.0, limits=LIMITS["code"], strict=True):
    """Boolean array (len(zs), len(ys), len(xs)): platform origin at (x, y, z) with the given
    orientation has every leg within limits (strict inequalities, as the thesis' script).
    Computed one z slice at a time with squared lengths (no sqrt)."""
    xs = np.asarray(xs, float)
    ys = np.asarray(ys, float)
    zs = np.asarray(zs, float)
    d = _fixed_rotation_offsets(phi, theta, psi)  # (3, 6)
    lo2, hi2 = limits[0] ** 2, limits[1] ** 2
    # (x + dx)^2 + (y + dy)^2 per leg: (6, ny, nx), reused for every z
    h2 = (xs[None, None, :] + d[0][:, None, None]) ** 2 + (
        ys[None, :, None] + d[1][:, None, None]
    ) ** 2
    hmin = h2.min(axis=0)
    hmax = h2.max(axis=0)
    out = np.zeros((len(zs), len(ys), len(xs)), bool)
    for k, z in enumerate(zs):
        vz2 = (z + d[2]) ** 2  # (6,)
        if strict:
            if np.all(d[2] == d[2][0]):  # level: one z term for all legs (fast path)
                out[k] = (hmin + vz2[0] > lo2) & (hmax + vz2[0] < hi2)
            else:
                l2 = h2 + vz2[:, None, None]
                out[k] = np.all((l2 > lo2) & (l2 < hi2), axis=0)
        else:
            l2 = h2 + vz2[:, None, None]
            out[k] = np.all((l2 >= lo2) & (l2 <= hi2), axis=0)
    return out


def thesis_grid(step=None):
    """The thesis' axes (x -1.5…1.5 by 0.01, y -1.5…0 by 0.005, z 0…4 by 0.01), or all
    three by `step` (m)."""
    if step is None:
        return (
            np.linspace(-1.5, 1.5, 301),
            np.linspace(-1.5, 0.0, 301),
            np.linspace(0.0, 4.0, 401),
        )

    def n(a, b):
        return int(round((b - a) / step)) + 1

    return (
        np.linspace(-1.5, 1.5, n(-1.5, 1.5)),
        np.linspace(-1.5, 0.0, n(-1.5, 0.0)),
        np.linspace(0.0, 4.0, n(0.0, 4.0)),
    )


def heave_range(psi=0.0, x=0.0, y=0.0, phi=0.0, theta=0.0, limits=LIMITS["code"]):
    """(z_min, z_max) of the platform origin at (x, y) with the given orientation: exact, per
    leg l^2 = h_i^2 + (z + dz_i)^2; None if no z works."""
    d = _fixed_rotation_offsets(phi, theta, psi)
    h2 = (x + d[0]) ** 2 + (y + d[1]) ** 2
    lo2, hi2 = limits[0] ** 2, limits[1] ** 2
    if np.any(h2 >= hi2):
        return None
    # the upper branch (z + dz > 0): z + dz_i in [sqrt(max(lo2 - h2, 0)), sqrt(hi2 - h2)]
    zmin = np.max(np.sqrt(np.maximum(lo2 - h2, 0.0)) - d[2])
    zmax = np.min(np.sqrt(hi2 - h2) - d[2])
    return (float(zmin), float(zmax)) if zmax >= zmin else None


def vertical_extent(mask, zs):
    """Over a workspace mask (nz, ny, nx): the longest contiguous z run (m) at a single
    (x, y) column, and the span of the whole slice (max z - min z over all inside points)."""
    if not mask.any():
        return 0.0, 0.0
    dz = float(zs[1] - zs[0]) if len(zs) > 1 else 0.0
    run = np.zeros(mask.shape[1:], np.int32)
    best = np.zeros(mask.shape[1:], np.int32)
    for k in range(mask.shape[0]):
        run = (run + 1) * mask[k]
        np.maximum(best, run, out=best)
    ks = np.nonzero(mask.any(axis=(1, 2)))[0]
    return float((best.max() - 1) * dz), float(zs[ks[-1]] - zs[ks[0]])


# -- the requirement box -------------------------------------------------------------------
def _box_points(box, n):
    """Offsets (m, rad) from HOME: the 2^k corners and an n^k grid of the box."""
    names = [a for a in AXES if box.get(a)]
    corners = np.array(list(itertools.product(*[(-box[a], box[a]) for a in names])))
    grids = np.array(list(itertools.product(*[np.linspace(-box[a], box[a], n) for a in names])))

    def full(arr):
        out = np.zeros((len(arr), 6))
        for j, a in enumerate(names):
            out[:, AXES.index(a)] = arr[:, j]
        return out

    return names, full(corners), full(grids)


def headroom(lengths, limits):
    """Distance (m) of each leg to its nearer limit (negative outside): (..., 6)."""
    return np.minimum(lengths - limits[0], limits[1] - lengths)


def box_check(box=BOX, limits=LIMITS["soft"], n=7, n_random=20000, seed=1):
    """The requirement box about HOME: min leg headroom over its corners, an n^k grid and
    random points; per axis and direction the margin: how far the axis can go (bisection,
    up to 4× its box limit) with the other axes at every combination of their box limits.
    Returns a dict (m, rad)."""
    names, corners, grid = _box_points(box, n)
    rng = np.random.default_rng(seed)
    rand = np.zeros((n_random, 6))
    for a in names:
        rand[:, AXES.index(a)] = rng.uniform(-box[a], box[a], n_random)
    home = np.array(K.HOME)
    res = {"axes": names, "limits": limits}
    worst = None
    for label, pts in (("corners", corners), ("grid", grid), ("random", rand)):
        hr = headroom(leg_lengths(home + pts), limits)
        m = hr.min(axis=1)
        k = int(np.argmin(m))
        res[label] = float(m[k])
        if worst is None or m[k] < worst[0]:
            worst = (float(m[k]), pts[k].copy())
    res["min_headroom"] = worst[0]
    res["worst_offset"] = worst[1]
    res["inside"] = worst[0] >= 0
    margins = {}
    for a in names:
        others = [b for b in names if b != a]
        combos = np.array(list(itertools.product(*[(-box[b], 0.0, box[b]) for b in others])))
        for sign in (-1, 1):

            def ok(v):
                pts = np.zeros((len(combos), 6))
                for j, b in enumerate(others):
                    pts[:, AXES.index(b)] = combos[:, j]
                pts[:, AXES.index(a)] = sign * v
                return bool(np.all(headroom(leg_lengths(home + pts), limits) >= 0))

            lo, hi = 0.0, 4.0 * box[a]
            if not ok(lo):
                margins[(a, sign)] = 0.0
                continue
            if ok(hi):
                margins[(a, sign)] = hi
                continue
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if ok(mid):
                    lo = mid
                else:
                    hi = mid
            margins[(a, sign)] = lo
    res["reach"] = margins  # how far each axis goes (>= its box limit = margin left)
    return res


def compensation_box_check(centre_z=0.0, n=11, limits=LIMITS["soft"], box=BOX):
    """The box as boat motion instead: boat roll/pitch/yaw/heave over an n^4 grid (corners
    included), each mapped to its compensating platform pose (rotation about (0, 0,
    centre_z)); returns (min leg headroom (m), the boat motion (roll, pitch, yaw rad, heave
    m) where it is smallest, the largest sideways platform offset (m))."""
    axes = [np.linspace(-box[a], box[a], n) for a in ("phi", "theta", "psi", "z")]
    c = np.array(list(itertools.product(*axes)))
    poses = compensating_poses(c[:, 0], c[:, 1], c[:, 2], c[:, 3], centre_z)
    hr = headroom(leg_lengths(poses), limits).min(axis=1)
    k = int(np.argmin(hr))
    return float(hr[k]), c[k], float(np.abs(poses[:, :2]).max())


# -- leg speeds of the thesis' ship motion ------------------------------------------------
def compensating_poses(roll, pitch, yaw, heave, centre_z=0.0):
    """Platform poses (n, 6) in the base frame for boat attitudes (ZYX) and heave (arrays):
    R = Rx(-roll)Ry(-pitch)Rz(-yaw), t = c + R·((0, 0, 1.2 - heave) - c), c = (0, 0,
    centre_z) the rotation centre (tools/limiter.compensating_pose)."""
    roll, pitch, yaw, heave = np.broadcast_arrays(
        *(np.asarray(v, float) for v in (roll, pitch, yaw, heave))
    )
    r = rot_xyz(-roll, -pitch, -yaw)
    zero = np.zeros_like(heave)
    t = r @ np.stack([zero, zero, K.HOME_Z - heave - centre_z], axis=-1)[..., None]
    t = t[..., 0] + np.array([0.0, 0.0, centre_z])
    return np.concatenate([t, np.stack([-roll, -pitch, -yaw], axis=-1)], axis=-1)


def sea_leg_speeds(
    amp_deg=2.0,
    omega=6.0,
    phase=1.1,
    heave_amp=0.0,
    heave_omega=None,
    seconds=None,
    dt=1e-3,
    centre_z=0.0,
):
    """Max |leg speed| (m/s) and max |leg excursion| from home (m) under roll = amp·sin(ωt),
    pitch = amp·sin(ωt + phase), heave = heave_amp·sin(ω_h t), rotating about (0, 0,
    centre_z); over a few periods."""
    heave_omega = omega if heave_omega is None else heave_omega
    if seconds is None:
        seconds = 4 * 2 * math.pi / min(omega, heave_omega)
    t = np.arange(0.0, seconds, dt)
    a = amp_deg * DEG
    poses = compensating_poses(
        a * np.sin(omega * t),
        a * np.sin(omega * t + phase),
        0.0,
        heave_amp * np.sin(heave_omega * t),
        centre_z,
    )
    ls = leg_lengths(poses)
    v = np.gradient(ls, dt, axis=0)
    home = leg_lengths(np.array(K.HOME))
    return float(np.abs(v).max()), float(np.abs(ls - home).max())


def max_heave_amplitude(v_leg, omega, amp_deg=2.0, rot_omega=6.0, centre_z=0.0):
    """Largest heave amplitude (m) at angular frequency omega whose leg speeds (with the
    roll/pitch sea on top, amp_deg at rot_omega; 0 = none) stay within v_leg (bisection)."""
    lo, hi = 0.0, 0.5

    def f(a):
        return sea_leg_speeds(
            amp_deg, rot_omega, heave_amp=a, heave_omega=omega, centre_z=centre_z
        )[0]

    if f(0.0) > v_leg:
        return 0.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if f(mid) <= v_leg:
            lo = mid
        else:
            hi = mid
    return lo


# -- report --------------------------------------------------------------------------------
def report(step=None, plot=None, out=sys.stdout):
    def w(s=""):
        print(s, file=out)

    home_l = K.leg_lengths(K.HOME)
    w("Stewart platform workspace (SPEC §5 geometry; z = platform origin above base origin)")
    w(
        "home: legs %.4f m = %.1f pulses (soft range %d…%d)"
        % (home_l[0], K.pulses(home_l)[0], K.SOFT_MIN, K.SOFT_MAX)
    )
    j = K.jacobian(K.HOME)
    sv = K.singular_values(j)
    w(
        "home Jacobian: singular values %s, manipulability %.5f, condition %.2f"
        % (" ".join("%.4f" % v for v in sv), K.manipulability(j), K.condition(j))
    )
    g = K.leg_forces(K.HOME, [0, 0, 10 * 9.81, 0, 0, 0])
    w("static leg force per 10 kg payload at home: %.2f N per leg" % g[0])

    # (1) grid
    xs, ys, zs = thesis_grid(step)
    t0 = time.perf_counter()
    masks = {}
    for psi_deg in (0.0, 45.0):
        masks[psi_deg] = grid_workspace(xs, ys, zs, psi=psi_deg * DEG)
    dt = time.perf_counter() - t0
    cell = (xs[1] - xs[0]) * (ys[1] - ys[0]) * (zs[1] - zs[0])
    w()
    w(
        "(1) grid workspace, code limits 0.88…1.33 m, grid %d×%d×%d = %.1f M points (%s), "
        "2 yaws in %.2f s"
        % (
            len(xs),
            len(ys),
            len(zs),
            len(xs) * len(ys) * len(zs) / 1e6,
            "thesis steps" if step is None else "step %.3f m" % step,
            dt,
        )
    )
    for psi_deg, m in masks.items():
        col, ext = vertical_extent(m, zs)
        w(
            "    yaw %4.0f°: half volume (y <= 0) %.3f m³; largest z span of one column %.3f m; "
            "z extent of the slice %.3f m" % (psi_deg, m.sum() * cell, col, ext)
        )

    # (2) heave range vs yaw
    w()
    w("(2) heave range at x = y = 0 (exact), by yaw:")
    w("    yaw    code 0.88…1.33         physical 0.877…1.334   soft 0…354 pulses")
    rows = []
    for psi_deg in (0, 10, 20, 30, 40, 45, 50, 60):
        cells = []
        for name in ("code", "physical", "soft"):
            hr = heave_range(psi_deg * DEG, limits=LIMITS[name])
            cells.append(hr)
        rows.append((psi_deg, cells))
        w(
            "    %3d°  " % psi_deg
            + "  ".join(
                ("%.3f…%.3f (%.1f cm)" % (c[0], c[1], 100 * (c[1] - c[0])))
                if c
                else "none".ljust(21)
                for c in cells
            )
        )
    c45 = heave_range(45 * DEG, limits=LIMITS["code"])
    w(
        "    thesis: 'even at 45° yaw the platform can still heave 43 cm' -> %.1f cm at the "
        "centre (code limits): %s"
        % (100 * (c45[1] - c45[0]), "holds" if c45[1] - c45[0] >= 0.43 else "does NOT hold")
    )

    # (3) requirement box
    w()
    box = box_check()
    w("(3) requirement box heave ±10 cm, roll ±5°, pitch ±5°, yaw ±10° (soft range 0…354):")
    w(
        "    min leg headroom: corners %.1f mm, 7^4 grid %.1f mm, 20000 random %.1f mm -> %s"
        % (
            1e3 * box["corners"],
            1e3 * box["grid"],
            1e3 * box["random"],
            "inside" if box["inside"] else "OUTSIDE",
        )
    )
    wo = box["worst_offset"]
    w(
        "    tightest pose: z %+.3f m, roll %+.1f°, pitch %+.1f°, yaw %+.1f°"
        % (wo[2], wo[3] / DEG, wo[4] / DEG, wo[5] / DEG)
    )
    w("    reach of each axis with the others at their limits (box limit in brackets):")
    for a in box["axes"]:
        unit, f = ("cm", 100.0) if a == "z" else ("°", 1 / DEG)
        lo = box["reach"][(a, -1)]
        hi = box["reach"][(a, 1)]
        cap = 4.0 * BOX[a]
        w(
            "      %-5s  %s-%.2f … %s+%.2f %s  (±%.1f)%s"
            % (
                a,
                "≥ " if lo >= cap else "",
                lo * f,
                "≥ " if hi >= cap else "",
                hi * f,
                unit,
                BOX[a] * f,
                "" if min(lo, hi) >= BOX[a] else "  SHORT",
            )
        )
    w("    the same box as boat motion (roll, pitch, yaw, heave; 11^4 grid), compensated:")
    for cz, cname in ((0.0, "base origin (thesis)"), (K.HOME_Z, "platform origin")):
        hr, at, side = compensation_box_check(cz)
        w(
            "      rotating about the %-20s min headroom %+.1f mm at roll %+.0f°, pitch %+.0f°, "
            "yaw %+.0f°, heave %+.2f m -> %s; platform moves up to %.1f cm sideways"
            % (
                cname,
                1e3 * hr,
                at[0] / DEG,
                at[1] / DEG,
                at[2] / DEG,
                at[3],
                "inside" if hr >= 0 else "OUTSIDE",
                100 * side,
            )
        )

    # (4) leg speeds
    w()
    w(
        "(4) leg speeds of the compensating motion (roll 2°·sin 6t, pitch 2°·sin(6t + 1.1), "
        "i.e. 12°/s peak); rotation about the base origin (the thesis' ROS node: the platform"
    )
    w("    origin held fixed in the world) or about the platform origin (attitude only):")
    cases = [
        ("rotation only", 0.0, 6.0),
        ("+ heave 10 cm at 0.4 m/s² (ω = 2 rad/s, 0.2 m/s)", 0.10, 2.0),
        ("+ heave 10 cm at 0.4 m/s (thesis sim, ω = 4 rad/s)", 0.10, 4.0),
        ("+ heave 10 cm at the wave frequency (ω = 6, 0.6 m/s)", 0.10, 6.0),
    ]
    speeds = {}
    for cz, cname in ((0.0, "base origin"), (K.HOME_Z, "platform origin")):
        w("  about the %s:" % cname)
        for label, ha, hw in cases:
            v, ex = sea_leg_speeds(heave_amp=ha, heave_omega=hw, centre_z=cz)
            speeds[(cname, label)] = v
            w(
                "    %-52s max %6.1f mm/s  (72.1: %s, 112: %s), max excursion %.1f mm"
                % (
                    label,
                    1e3 * v,
                    "ok" if v <= K.V_DATASHEET else "OVER",
                    "ok" if v <= K.V_MEASURED else "OVER",
                    1e3 * ex,
                )
            )
    w(
        "  largest heave amplitude within the leg speed (heave alone | with the rotation about "
        "the platform origin):"
    )
    for v_leg in (K.V_DATASHEET, K.V_MEASURED):
        w(
            "    %5.1f mm/s: ω = 2 rad/s: %.1f | %.1f cm; ω = 6 rad/s: %.1f | %.1f cm"
            % (
                1e3 * v_leg,
                100 * max_heave_amplitude(v_leg, 2.0, amp_deg=0.0),
                100 * max_heave_amplitude(v_leg, 2.0, centre_z=K.HOME_Z),
                100 * max_heave_amplitude(v_leg, 6.0, amp_deg=0.0),
                100 * max_heave_amplitude(v_leg, 6.0, centre_z=K.HOME_Z),
            )
        )

    if plot:
        _plot(plot, xs, ys, zs, masks, rows)
        w()
        w("plot written to %s" % plot)
    return {"box": box, "heave": rows, "masks": masks, "speeds": speeds}


def _plot(path, xs, ys, zs, masks, rows):
    fig = Figure(figsize=(15, 4.8))
    axs = fig.subplots(1, 3)
    j = int(np.argmin(np.abs(ys)))  # the y = 0 plane (the thesis' cut, Fig. 3.3b)
    for ax, psi_deg in zip(axs[:2], (0.0, 45.0)):
        m = masks[psi_deg][:, j, :]
        ax.imshow(
            m,
            origin="lower",
            extent=(xs[0], xs[-1], zs[0], zs[-1]),
            aspect="equal",
            cmap="Blues",
            interpolation="nearest",
        )
        ax.axhline(K.HOME_Z, color="r", lw=0.8, ls="--", label="home z = 1.2 m")
        ax.set_title("workspace, y = 0 cut, yaw %g° (code limits)" % psi_deg)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z of platform origin (m)")
        ax.set_ylim(0.2, 1.8)
        ax.set_xlim(-1.5, 1.5)
        ax.legend(loc="lower right", fontsize=8)
    ax = axs[2]
    yaws = np.arange(0, 61, 1.0)
    for name, style in (("code", "-"), ("physical", "--"), ("soft", ":")):
        span = []
        for p in yaws:
            hr = heave_range(p * DEG, limits=LIMITS[name])
            span.append(100 * (hr[1] - hr[0]) if hr else 0.0)
        ax.plot(yaws, span, style, label=name)
    ax.axhline(43, color="r", lw=0.8, label="thesis: 43 cm at 45°")
    ax.axvline(45, color="gray", lw=0.5)
    ax.set_xlabel("yaw (°)")
    ax.set_ylabel("heave range at x = y = 0 (cm)")
    ax.set_title("heave range vs yaw")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.dev.workspace", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument(
        "--step",
        type=float,
        default=None,
        help="one grid step (m) for x, y, z; default the thesis' 0.01 / 0.005 / 0.01",
    )
    ap.add_argument(
        "--plot", metavar="PNG", help="write the workspace slices and heave range vs yaw"
    )
    a = ap.parse_args(argv)
    report(a.step, a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
