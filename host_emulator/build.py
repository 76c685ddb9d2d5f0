"""The platform as built: the design (tools/geometry/kinematics.py, SPEC §5) plus the errors
of a real build, drawn from a seed. The emulator's ground truth uses it; the controller never
sees it (it knows the design and whatever its calibration found).

    b = Build.draw(seed=1)          # seeded build errors (SPREAD)
    b = Build.designed()            # exactly as designed (today's perfect build)
    b.lengths(x_mm)                 # the six legs' lengths (m) at the actuators' extensions
    b.forward(lengths, guess)       # the pose on the base (Newton, the as-built joints)
    b.base_imu, b.top_imu           # the IMU boards' mountings: ZYX (roll, pitch, yaw), rad
    b.describe()                    # lines for a person

What is drawn (uniform, independent, one generator per seed):
- every base joint b_i and platform joint p_i: each coordinate ± `joint_mm` (1 mm): a
  drilled hole, a bracket's weld;
- every leg's length at its retracted end stop (0 pulses; SPEC §5: 0.88 m by design):
  ± `leg_mm` (1.5 mm): the rod end screwed in by hand, the end stop's switch placement;
- each IMU board's mounting on its plate: roll and pitch ± `imu_tilt_deg` (1°: a board on
  standoffs, a bracket bent), yaw ± `imu_yaw_deg` (3°: a board screwed in by eye).
A mounting (roll, pitch, yaw) is the sensor's frame in the plate's: R_sensor = R_plate ·
Rz(yaw)·Ry(pitch)·Rx(roll).
"""

import math
import random

from tools.geometry import kinematics as K

SPREAD = {"joint_mm": 1.0, "leg_mm": 1.5, "imu_tilt_deg": 1.0, "imu_yaw_deg": 3.0}
DEG = math.pi / 180.0


def _moved(joints, errors_m):
    return tuple(tuple(j[k] + e[k] for k in range(3)) for j, e in zip(joints, errors_m))


class Build:
    """One platform as built; see the module docstring. Errors in metres and radians."""

    def __init__(
        self,
        base_joint_m=None,
        top_joint_m=None,
        leg_m=None,
        base_imu=(0.0, 0.0, 0.0),
        top_imu=(0.0, 0.0, 0.0),
        seed=None,
    ):
        zero3 = ((0.0, 0.0, 0.0),) * 6
        self.base_joint_m = tuple(tuple(e) for e in (base_joint_m or zero3))
        self.top_joint_m = tuple(tuple(e) for e in (top_joint_m or zero3))
        self.leg_m = tuple(leg_m or (0.0,) * 6)
        self.base_imu = tuple(base_imu)
        self.top_imu = tuple(top_imu)
        self.seed = seed
        self.joints = (_moved(K.B, self.base_joint_m), _moved(K.P, self.top_joint_m))
        self.l_zero = tuple(K.L_ZERO + e for e in self.leg_m)

    @classmethod
    def designed(cls):
        return cls()

    @classmethod
    def draw(cls, seed, spread=None):
        """Seeded build errors (SPREAD, or `spread` over it)."""
        s = dict(SPREAD, **(spread or {}))
        rng = random.Random("build-%s" % seed)  # its own stream: not the actuators' draws
        j = s["joint_mm"] / 1000.0

        def joint():
            return tuple(rng.uniform(-j, j) for _ in range(3))

        base = [joint() for _ in range(6)]
        top = [joint() for _ in range(6)]
        legs = [rng.uniform(-s["leg_mm"], s["leg_mm"]) / 1000.0 for _ in range(6)]

        def mounting():
            t, y = s["imu_tilt_deg"] * DEG, s["imu_yaw_deg"] * DEG
            return (rng.uniform(-t, t), rng.uniform(-t, t), rng.uniform(-y, y))

        return cls(base, top, legs, mounting(), mounting(), seed)

    @classmethod
    def choose(cls, build, seed):
        """A Build from an option: a Build, "designed", "drawn" (seeded by `seed`) or None
        (drawn)."""
        if isinstance(build, Build):
            return build
        if build == "designed":
            return cls.designed()
        if build in (None, "drawn"):
            return cls.draw(seed)
        raise ValueError("build: a Build, 'designed' or 'drawn', not %r" % (build,))

    @classmethod
    def from_dict(cls, d):
        """The Build of an as_dict() (mm and degrees)."""
        mm = 1000.0
        return cls(
            [[v / mm for v in e] for e in d["base_joint_mm"]],
            [[v / mm for v in e] for e in d["top_joint_mm"]],
            [v / mm for v in d["leg_mm"]],
            [v * DEG for v in d["base_imu_deg"]],
            [v * DEG for v in d["top_imu_deg"]],
            d.get("seed"),
        )

    @property
    def is_designed(self):
        flat = [v for e in self.base_joint_m + self.top_joint_m for v in e]
        return not any(flat + list(self.leg_m) + list(self.base_imu) + list(self.top_imu))

    # -- the physics -------------------------------------------------------------------------
    def lengths(self, x_mm):
        """The six legs' lengths (m) at the actuators' extensions from their end stops (mm)."""
        return [self.l_zero[i] + x_mm[i] / 1000.0 for i in range(6)]

    def forward(self, lengths, guess=K.HOME, tol=1e-9):
        """(pose, (iterations, residual, converged)) on the as-built joints."""
        return K.forward(lengths, guess, tol=tol, joints=self.joints)

    def leg_lengths(self, pose):
        return K.leg_lengths(pose, self.joints)

    def mounting_matrix(self, which):
        """The IMU mounting ("base" or "top") as a row-major 9-tuple."""
        r, p, y = self.base_imu if which == "base" else self.top_imu
        return K.rot_zyx(r, p, y)

    # -- for a person ------------------------------------------------------------------------
    def as_dict(self, digits=None):
        """mm and degrees (rounded to `digits`; None: exact, from_dict gives it back)."""
        mm = 1000.0

        def r(v):
            return v if digits is None else round(v, digits)

        return {
            "seed": self.seed,
            "base_joint_mm": [[r(v * mm) for v in e] for e in self.base_joint_m],
            "top_joint_mm": [[r(v * mm) for v in e] for e in self.top_joint_m],
            "leg_mm": [r(v * mm) for v in self.leg_m],
            "base_imu_deg": [r(v / DEG) for v in self.base_imu],
            "top_imu_deg": [r(v / DEG) for v in self.top_imu],
        }

    def describe(self):
        """Lines: the drawn errors."""
        if self.is_designed:
            return ["build: as designed (no build errors)"]
        d = self.as_dict(3)

        def worst(errs):
            return max(math.sqrt(sum(v * v for v in e)) for e in errs)

        return [
            "build: seeded build errors (seed %s)" % d["seed"],
            "build: leg lengths at the end stop %s mm" % " ".join("%+.2f" % v for v in d["leg_mm"]),
            "build: joints off by up to %.2f mm (base), %.2f mm (top)"
            % (worst(d["base_joint_mm"]), worst(d["top_joint_mm"])),
            "build: base IMU mounted roll %+.2f pitch %+.2f yaw %+.2f°" % tuple(d["base_imu_deg"]),
            "build: top IMU mounted roll %+.2f pitch %+.2f yaw %+.2f°" % tuple(d["top_imu_deg"]),
        ]
