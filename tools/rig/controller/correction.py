"""What the controller corrects once it knows the build (docs/CALIBRATION.md): the base IMU's
mounting, taken out of every sample, and a constant tilt of the top plate added to every
commanded pose (the calibration's plus the slow trim's, trim.py).

- BaseMounting(rpy, turn, about): the IMU's frame is the base's times M = R(about, turn)·
  Rz·Ry·Rx(rpy), so R_base = R_imu·Mᵀ: q_base = q_imu ⊗ q_M⁻¹; its rates and accelerations,
  measured in its own frame, are M·ω and M·a in the base's (turn: the mounting's yaw found
  at sea, about the vertical the level calibration saw; mount_yaw.py).
- PlateCorrection: the commanded pose's rotation R becomes R·C, C = Rz·Ry·Rx(roll, pitch, 0)
  of the calibration's plate correction plus the trim's; the platform origin stays where the
  compensation puts it. The limiter then limits the corrected pose like any other: the
  correction never moves a leg faster or further than it allows.
"""

import math

from tools.geometry import kinematics as K


class BaseMounting:
    """M = R(about, turn)·Rz·Ry·Rx(rpy): `turn` a yaw (rad) about `about`, the vertical the
    calibration saw in the base's frame (a unit vector; the base's z without one): the
    mounting's yaw, which the still calibrations cannot see, turns it about the one
    direction they fixed (mount_yaw.py)."""

    def __init__(self, rpy=(0.0, 0.0, 0.0), turn=0.0, about=(0.0, 0.0, 1.0)):
        self.rpy = (rpy[0], rpy[1], rpy[2] + turn)
        self.identity = not any(self.rpy)
        s = math.sin(0.5 * turn)
        q_turn = (math.cos(0.5 * turn), s * about[0], s * about[1], s * about[2])
        q = K.quat_normalize(K.quat_mul(q_turn, K.quat_from_rpy(*rpy)))
        self.m = K.quat_to_matrix(q)
        self.q_inv = K.quat_conj(q)

    def sample(self, q, omega, acc):
        """(q, ω, a) of the base from the IMU's."""
        if self.identity:
            return q, omega, acc
        return (
            K.quat_normalize(K.quat_mul(q, self.q_inv)),
            K.mat_vec(self.m, omega),
            K.mat_vec(self.m, acc),
        )


class PlateCorrection:
    """The constant tilt (roll, pitch; rad) added to the commanded pose: calibration + trim."""

    def __init__(self, calibration=(0.0, 0.0)):
        self.calibration = tuple(calibration)
        self.trim = (0.0, 0.0)
        self._update()

    def set_trim(self, roll, pitch):
        self.trim = (roll, pitch)
        self._update()

    def _update(self):
        self.roll = self.calibration[0] + self.trim[0]
        self.pitch = self.calibration[1] + self.trim[1]
        self.active = self.roll != 0.0 or self.pitch != 0.0
        self.c = K.rot_zyx(self.roll, self.pitch, 0.0)

    def apply(self, pose):
        """The pose with its rotation R·C (unchanged when there is nothing to correct)."""
        if not self.active:
            return pose
        r = K.mat_mul(K.rot_xyz(pose[3], pose[4], pose[5]), self.c)
        return tuple(pose[:3]) + K.xyz_from_matrix(r)

    def degrees(self):
        return {
            "roll_deg": round(math.degrees(self.roll), 4),
            "pitch_deg": round(math.degrees(self.pitch), 4),
            "trim_roll_deg": round(math.degrees(self.trim[0]), 4),
            "trim_pitch_deg": round(math.degrees(self.trim[1]), 4),
        }
