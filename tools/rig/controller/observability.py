"""What calibrate platform's stations can tell apart (docs/CALIBRATION.md): the fit's model,
g_k = Nᵀ·R_kᵀ·u (N = E·M_t, one rotation), takes the top plate's own tilt E and the top IMU's
tilt on it M_t for one. The plate's yaw rotates M_t with it while E, made by the legs, turns
by about half as much, so the stations' yaws could separate them if E's pose dependence were
known. It is not: each leg's offset tilts the plate a little differently at each pose. This
module fits that physics to the stations' poses: the design's platform with six leg offsets
δ (m), P_k(δ) = FK(lengths(counts_k) + δ), the top IMU's mounting M_t and the base's
vertical u, g_k = M_tᵀ·P_k(δ)ᵀ·u; its Fisher information at the fit's noise, with the
build's spread as what is known of δ beforehand, gives the standard deviation of each
parameter (tilt_sd): what the stations can tell apart, and what they cannot.

    sd = separation_sd(poses, noise_rad)   # {"top_imu_on_plate_deg": [r, p], ...}
"""

import math

import numpy as np

from tools.geometry import kinematics as K

DEG = math.pi / 180.0
LEG_PRIOR_M = 0.0015 / math.sqrt(3.0)  # a leg's offset: uniform ± 1.5 mm (host_emulator.build)
STEP_RAD = 1e-6
STEP_M = 1e-5


def exp_rot(v):
    """Rotation matrix (row-major 9-tuple) of the rotation vector v (rad)."""
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if a < 1e-15:
        return (1.0, -v[2], v[1], v[2], 1.0, -v[0], -v[1], v[0], 1.0)
    s = math.sin(0.5 * a) / a
    return K.quat_to_matrix((math.cos(0.5 * a), v[0] * s, v[1] * s, v[2] * s))


def _verticals(theta, poses):
    """The top IMU's vertical (x, y) at each pose for θ = (M_t's rotation vector, u's tilt
    about x and y, six leg offsets in m)."""
    mt = K.transpose(exp_rot(theta[0:3]))
    u = K.mat_vec(exp_rot((theta[3], theta[4], 0.0)), (0.0, 0.0, 1.0))
    out = []
    for pose in poses:
        lengths = [v + theta[5 + i] for i, v in enumerate(K.leg_lengths(pose))]
        real, _ = K.forward(lengths, pose)
        g = K.mat_vec(mt, K.mat_vec(K.transpose(K.rot_xyz(real[3], real[4], real[5])), u))
        out.extend(g[:2])
    return np.array(out)


def separation_sd(poses, noise_rad, leg_prior_m=LEG_PRIOR_M):
    """Standard deviations of the physics' parameters from the stations' poses (the design's
    poses for their counts), each vertical's component measured to `noise_rad`, the legs'
    offsets known beforehand to `leg_prior_m`: the top IMU's tilt on the plate (°), its yaw
    (°), the base's vertical (°), the six legs' offsets (mm)."""
    theta = np.zeros(11)
    r0 = _verticals(theta, poses)
    jac = np.zeros((len(r0), len(theta)))
    for j in range(len(theta)):
        h = STEP_RAD if j < 5 else STEP_M
        t = theta.copy()
        t[j] += h
        jac[:, j] = (_verticals(t, poses) - r0) / h
    noise = max(noise_rad, 1e-6)
    info = jac.T @ jac / noise**2 + np.diag([0.0] * 5 + [1.0 / leg_prior_m**2] * 6)
    sd = np.sqrt(np.diag(np.linalg.inv(info)))
    return {
        "top_imu_on_plate_deg": [round(float(v) / DEG, 3) for v in sd[0:2]],
        "top_imu_yaw_deg": round(float(sd[2]) / DEG, 3),
        "base_vertical_deg": [round(float(v) / DEG, 3) for v in sd[3:5]],
        "leg_offsets_mm": [round(float(v) * 1000, 2) for v in sd[5:]],
        "leg_prior_mm": round(leg_prior_m * 1000, 2),
        "noise_deg": round(noise / DEG, 4),
    }
