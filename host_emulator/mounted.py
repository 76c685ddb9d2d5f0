"""Where an IMU board sits: motion sources (host_emulator.sea's interface) for a BNO055 model
mounted on the boat's base or on the platform's top plate, with its mounting error.

    Mounted(sea, mounting)                    # on the base: R = R_boat · M
    TopPlate(sea, pose_at, mounting)          # on the top plate: R = R_boat · R_pose · M

M = Rz(yaw)·Ry(pitch)·Rx(roll) of the mounting (host_emulator.build: the sensor's frame in
its plate's). The angular velocity is the sensor's own, in its frame: Mᵀ·ω_boat on the base;
Mᵀ·(R_poseᵀ·ω_boat + ω_pose) on the top plate, ω_pose the platform's rate against the base
(its frame; from the pose's change since the previous state). The linear acceleration is the
boat's (the platform's own, a few mm/s², is left out).

pose_at(t_s) gives the platform's pose on the base (x, y, z, phi, theta, psi; XYZ angles) as
built at t_s: in lockstep the forward kinematics of the actuators' true extensions
(PlatformPose).
"""

from host_emulator import sea as S
from tools.geometry import kinematics as K


def _rows(m9):
    return ((m9[0], m9[1], m9[2]), (m9[3], m9[4], m9[5]), (m9[6], m9[7], m9[8]))


class SensorState(S.MotionState):
    """A MotionState of a sensor's frame: its attitude R (3×3 rows), its own angular
    velocity and acceleration (rad/s, rad/s², its frame: what a lever arm's acceleration
    α×r + ω×(ω×r) is made of), the boat's acceleration and heave."""

    __slots__ = ("_alpha",)

    def __init__(self, base, r, omega, alpha):
        roll, pitch, yaw = K.zyx_from_matrix(r[0] + r[1] + r[2])
        S.MotionState.__init__(
            self,
            base.t,
            roll,
            pitch,
            yaw,
            acc_world=base.acc_world,
            heave=base.heave,
            heave_rate=base.heave_rate,
        )
        self.omega_body = tuple(omega)
        self._alpha = tuple(alpha)
        self._matrix = r

    @property
    def alpha_body(self):
        return self._alpha


class Mounted(S.MotionSource):
    """A sensor on the boat's base, mounted with `mounting` (ZYX roll, pitch, yaw, rad)."""

    def __init__(self, source, mounting=(0.0, 0.0, 0.0)):
        self.source = source
        self.m = _rows(K.rot_zyx(*mounting))
        self.mt = S.transpose(self.m)

    def state(self, t_s):
        s = self.source.state(t_s)
        r = S.mat_mul(s.matrix(), self.m)
        mt = self.mt
        return SensorState(s, r, S.mat_vec(mt, s.omega_body), S.mat_vec(mt, s.alpha_body))


class TopPlate(S.MotionSource):
    """A sensor on the platform's top plate; see the module docstring."""

    def __init__(self, source, pose_at, mounting=(0.0, 0.0, 0.0)):
        self.source = source
        self.pose_at = pose_at
        self.m = _rows(K.rot_zyx(*mounting))
        self.mt = S.transpose(self.m)
        self._prev = None  # (t, R_pose rows)

    def _pose_rate(self, t, rp):
        """ω_pose (platform frame, rad/s) from R_prev ᵀ·R_now ≈ I + [ω·dt]×."""
        prev, self._prev = self._prev, (t, rp)
        if prev is None or t <= prev[0]:
            return (0.0, 0.0, 0.0)
        d = S.mat_mul(S.transpose(prev[1]), rp)
        dt = t - prev[0]
        return (
            0.5 * (d[2][1] - d[1][2]) / dt,
            0.5 * (d[0][2] - d[2][0]) / dt,
            0.5 * (d[1][0] - d[0][1]) / dt,
        )

    def state(self, t_s):
        s = self.source.state(t_s)
        pose = self.pose_at(t_s)
        rp = _rows(K.rot_xyz(pose[3], pose[4], pose[5]))
        w_rel = self._pose_rate(t_s, rp)
        w_boat = S.mat_vec(S.transpose(rp), s.omega_body)
        w = tuple(w_boat[k] + w_rel[k] for k in range(3))
        r = S.mat_mul(S.mat_mul(s.matrix(), rp), self.m)
        # (the platform's own angular acceleration against the base is left out, as its
        # linear one: it is small beside the boat's at the wave frequency)
        a_boat = S.mat_vec(S.transpose(rp), s.alpha_body)
        return SensorState(s, r, S.mat_vec(self.mt, w), S.mat_vec(self.mt, a_boat))


class PlatformPose:
    """pose_at(t) for TopPlate in lockstep: the as-built forward kinematics of the six
    actuators' extensions now (the chip samples the present), warm-started from the last."""

    def __init__(self, build, actuators):
        self.build = build
        self.actuators = actuators  # legs 1..6
        self._pose = K.HOME
        self._at = None

    def __call__(self, t_s):
        if self._at != t_s:
            lengths = self.build.lengths([a.x for a in self.actuators])
            pose, (_, _, ok) = self.build.forward(lengths, self._pose)
            if ok:
                self._pose = pose
            self._at = t_s
        return self._pose
