"""The slow trim (docs/CALIBRATION.md): in DRIVE with a top IMU, an outer loop that removes
the mean tilt the top IMU measures: what the calibration missed, the base deflecting under
a load, a mounting that moved.

At every top IMU sample (residual.py's measurement, its mounting taken out as calibrated):
the vertical in the top plate's frame, g = M_t·f (f: the top IMU's specific force from its
raw stream, low-passed over a sixth of `trim_tau_s`: at sea each sample is metres per s² off
gravity's, their mean is not; the chip's fused orientation lags and leans on a platform held
nearly still; without the raw stream g = R_topᵀ·ẑ, the fused orientation's), gives its tilt
(calibrate.level_tilt(g): the (roll, pitch) of the plate's own rotation, to first order); the
trim integrates it, less, with time constant `trim_tau_s`
(30 s: the waves' residual, a few seconds each way, averages out), at most
`trim_rate_deg_s` (0.05°/s) and `trim_limit_deg` (2°) in each axis, and adds it to the
commanded pose's plate correction (correction.py). The limiter limits the corrected pose as
any other: the trim never moves a leg faster or further than it allows.

It freezes (keeps its value, says why in the status) while the top IMU is silent or
disagrees with the model by more than `trim_disagree_deg` (3°: more than the build's errors
can explain; the measured plate's axis against the base IMU × the commanded pose).
"""

import math

from tools.geometry import kinematics as K
from tools.rig.controller.calibrate import level_tilt

DEG = math.pi / 180.0
UP = (0.0, 0.0, 1.0)
# the specific force's low-pass: this fraction of the trim's time constant (30 s: 5 s), short
# beside the loop's, long beside the waves' (a sample at sea is metres per s² off gravity's)
FORCE_TAU_SHARE = 1.0 / 6.0


class Trim:
    def __init__(self, tau_s=30.0, rate_deg_s=0.05, limit_deg=2.0, disagree_deg=3.0):
        self.tau_s = tau_s
        self.rate = rate_deg_s * DEG
        self.limit = limit_deg * DEG
        self.disagree = disagree_deg * DEG
        self.roll = self.pitch = 0.0
        self.frozen = "not started"
        self.updates = 0
        self._t = None
        self._force = None  # the top IMU's specific force, low-passed

    def update(self, residual, now):
        """One step on the top IMU's latest measurement; returns (roll, pitch) (rad)."""
        prev, self._t = self._t, now
        if not residual.fresh(now):
            self.frozen = "top IMU %s silent" % residual.node
            return self.roll, self.pitch
        d = residual.disagreement
        if d is not None and d > self.disagree:
            self.frozen = "top IMU disagrees with the model by %.2f° (> %.2f°)" % (
                d / DEG,
                self.disagree / DEG,
            )
            return self.roll, self.pitch
        self.frozen = None
        if prev is None or not 0.0 < now - prev <= residual.silent_s:
            return self.roll, self.pitch
        dt = now - prev
        tilt = level_tilt(self.vertical(residual, now, dt))
        step = self.rate * dt
        self.roll = self._next(self.roll, -tilt[0], dt, step)
        self.pitch = self._next(self.pitch, -tilt[1], dt, step)
        self.updates += 1
        return self.roll, self.pitch

    def vertical(self, residual, now, dt):
        """The vertical in the top plate's frame: the top IMU's specific force (its raw
        stream) low-passed (FORCE_TAU_SHARE), through its mounting: on average gravity's
        reaction alone, whatever the chip's fusion makes of a platform held nearly still;
        without the raw stream, the fused orientation's."""
        f, m = residual.force, self._force
        if not residual.force_fresh(now) or not any(f):
            self._force = None
            return K.mat_vec(K.transpose(residual.top), UP)
        if m is None:
            m = f
        else:
            k = dt / (self.tau_s * FORCE_TAU_SHARE + dt)
            m = (m[0] + k * (f[0] - m[0]), m[1] + k * (f[1] - m[1]), m[2] + k * (f[2] - m[2]))
        self._force = m
        n = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        return K.mat_vec(residual.top_mounting, (m[0] / n, m[1] / n, m[2] / n))

    def _next(self, value, error, dt, step):
        d = max(-step, min(step, error * dt / self.tau_s))
        return max(-self.limit, min(self.limit, value + d))

    def report(self, residual, now):
        """The status: frozen (None or why), the trim (°)."""
        frozen = self.frozen
        if not residual.fresh(now):
            frozen = self.frozen = "top IMU %s silent" % residual.node
        return {
            "frozen": frozen,
            "roll_deg": round(self.roll / DEG, 4),
            "pitch_deg": round(self.pitch / DEG, 4),
        }
