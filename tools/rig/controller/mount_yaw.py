"""The base IMU's mounting yaw, estimated at sea (docs/CALIBRATION.md, "The base IMU's yaw").

With the boat still nothing observes the yaw of the base IMU board on the base (both
calibrations see gravity only); at sea it is observable from rates. A mounting yaw error δ
turns sin δ of the boat's roll rate into pitch rate and back: the law then tilts the platform
about axes δ off the boat's, and ~sin δ of the sea stays on the plate.

In the base's frame (the legs' geometry):
  - the boat's rate ω_boat = Rz(y)·w, w = Ry·Rx(the mounting's calibrated tilt)·g_b, g_b the
    base IMU's gyro in its own frame, y the unknown mounting yaw;
  - the plate's rate r = R_pose·M_t·g_t (g_t the top IMU's gyro, M_t its mounting on the
    plate as calibrated, R_pose the commanded pose's rotation) = ω_boat + ω_rel, ω_rel the
    platform's own rate against the base;
  - the compensation commands ω_rel = −ω_b (ω_b = Rz(ŷ)·w, the rate the law uses with the yaw
    ŷ in use), the legs following it τ late: ω_rel ≈ −ω_b + τ·α_b (α_b = dω_b/dt).
So s = r + ω_b ≈ Rz(y)·w + τ·α_b: in the horizontal plane, linear least squares in
(a, b, c) = (k·cos y, k·sin y, τ) (k ≈ 1, the legs' gain) on s_h = a·w_h + b·ẑ×w_h + c·α_h,
y = atan2(b, a): a two-dimensional Wahba problem with the legs' lag as a nuisance. Without
the lag term a sea whose tilt turns round (the sine sea: roll and pitch 1.1 rad apart) makes
a lag look like a yaw (ω·τ: 7° at 6 rad/s and 20 ms); with it the fit separates the two as
long as the sea is not a pure circle (the normal matrix says: `max_cond`). The plate's rate
itself enters only through r, the residual (a few % of the boat's with the compensation
working): the top IMU's own mounting yaw, unknown, matters to second order only.

The sums decay with `window_s` (20 s); the yaw in use moves toward the fit with time
constant `tau_s` (30 s), at most `rate_deg_s` (0.1°/s), never more than `limit_deg` (5°) from
the calibration's yaw (the controller turns the base IMU's mounting by it about the vertical
the level calibration saw: plate.py, correction.py): slow beside the waves, the axes of the
compensation turn by at most 0.1°/s, and the limiter limits every pose as before. It
freezes (keeps its value, says why) while not driving, while either IMU is silent, while
the sea is too calm to tell (`min_rate_deg_s` rms), while the fit is ill-conditioned
(`max_cond`), disagrees with the rates (`max_misfit`: the rms of what the fit leaves over
the rms of s) or puts the yaw beyond its bound.
"""

import math

import numpy as np

DEG = math.pi / 180.0


class MountYaw:
    def __init__(
        self,
        tau_s=30.0,
        window_s=20.0,
        rate_deg_s=0.1,
        limit_deg=5.0,
        min_rate_deg_s=1.0,
        max_cond=1e3,
        max_misfit=0.3,
        silent_s=0.5,
    ):
        self.tau_s = tau_s
        self.window_s = window_s
        self.rate = rate_deg_s * DEG
        self.limit = limit_deg * DEG
        self.min_rate = min_rate_deg_s * DEG
        self.max_cond = max_cond
        self.max_misfit = max_misfit
        self.silent_s = silent_s
        self.reset()

    def reset(self, tilt=None, yaw=0.0):
        """Start again from a calibration: its mounting tilt (Ry·Rx, 3×3 or row-major 9;
        None: square) and yaw (rad)."""
        self.tilt = np.eye(3) if tilt is None else np.asarray(tilt, dtype=float).reshape(3, 3)
        self.yaw0 = self.yaw = yaw
        self.fit = self.lag = self.misfit = None
        self.frozen = "not started"
        self.updates = 0
        self._base = None  # (t, w (base frame, yaw 0), ω_b, α_b) of the latest base sample
        self._prev = None  # the base sample before, (t, ω_b)
        self._t = None
        self._clear()

    def _clear(self):
        self._a = np.zeros((3, 3))  # Σ xxᵀ, Σ x·s, Σ|s|², Σ|w|², weight (s): decaying sums
        self._b = np.zeros(3)
        self._ss = self._ww = self._weight = 0.0

    def on_base(self, gyro, now):
        """A base IMU sample: its gyro (rad/s, its own frame)."""
        w = self.tilt @ np.asarray(gyro, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        wb = np.array((c * w[0] - s * w[1], s * w[0] + c * w[1], w[2]))
        alpha = np.zeros(3)
        prev = self._prev
        if prev is not None and 0.0 < now - prev[0] <= self.silent_s:
            alpha = (wb - prev[1]) / (now - prev[0])  # over two samples: half the noise
        if self._base is not None:
            self._prev = self._base[0], self._base[2]
        self._base = (now, w, wb, alpha)

    def hold(self, why):
        """Frozen (the value kept): `why`; the sums start again when it moves on."""
        self.frozen = why
        self._t = None
        self._clear()
        return self.yaw

    def update(self, plate_rate, now):
        """A top IMU sample: the plate's rate r (rad/s, the base's frame; see the module
        docstring); returns the yaw (rad) to use."""
        prev, self._t = self._t, now
        base = self._base
        if base is None or now - base[0] > self.silent_s:
            return self.hold("base IMU silent")
        if prev is None or not 0.0 < now - prev <= self.silent_s:
            self.frozen = "starting"
            self._clear()  # after a silence of the top IMU the sums start again
            return self.yaw
        dt = now - prev
        _, w, wb, alpha = base
        r = np.asarray(plate_rate, dtype=float)
        s = r[:2] + wb[:2]
        x = np.array(((w[0], -w[1], alpha[0]), (w[1], w[0], alpha[1])))
        keep = math.exp(-dt / self.window_s)
        self._a = keep * self._a + dt * (x.T @ x)
        self._b = keep * self._b + dt * (x.T @ s)
        self._ss = keep * self._ss + dt * float(s @ s)
        self._ww = keep * self._ww + dt * float(w[:2] @ w[:2])
        self._weight = keep * self._weight + dt
        self.frozen = self._verdict()
        if self.frozen is None:
            step = (self.fit - self.yaw) * dt / self.tau_s
            self.yaw += max(-self.rate * dt, min(self.rate * dt, step))
            self.yaw = max(self.yaw0 - self.limit, min(self.yaw0 + self.limit, self.yaw))
            self.updates += 1
        return self.yaw

    def _verdict(self):
        """None (the fit can be followed) or why not; sets fit, lag, misfit."""
        if self._weight < (1.0 - math.exp(-1.0)) * self.window_s:
            return "gathering (%.0f of %.0f s)" % (self._weight, self.window_s)
        rms = math.sqrt(self._ww / self._weight)
        if rms < self.min_rate:
            return "the sea too calm (%.2f°/s rms < %.2f°/s)" % (rms / DEG, self.min_rate / DEG)
        cond = np.linalg.cond(self._a)
        if not cond < self.max_cond:
            return "the fit ill-conditioned (%.0f > %.0f)" % (cond, self.max_cond)
        theta = np.linalg.solve(self._a, self._b)
        self.fit = math.atan2(theta[1], theta[0])
        self.lag = float(theta[2])
        self.misfit = math.sqrt(max(0.0, self._ss - float(theta @ self._b)) / self._ss)
        if self.misfit > self.max_misfit:
            return "the fit disagrees with the rates (misfit %.2f > %.2f)" % (
                self.misfit,
                self.max_misfit,
            )
        if abs(self.fit - self.yaw0) > self.limit:
            return "the fit %+.2f° beyond its bound (%+.2f ± %.1f°)" % (
                self.fit / DEG,
                self.yaw0 / DEG,
                self.limit / DEG,
            )
        return None

    def report(self, fresh):
        """The status (°): frozen (None or why; `fresh` False: the top IMU silent now), the
        yaw in use, its correction beyond the calibration's, the last fit, the legs' lag it
        found (ms), the misfit."""

        def deg(v):
            return None if v is None else round(v / DEG, 4)

        return {
            "frozen": self.frozen if fresh else "top IMU silent",
            "yaw_deg": deg(self.yaw),
            "correction_deg": deg(self.yaw - self.yaw0),
            "fit_deg": deg(self.fit),
            "lag_ms": None if self.lag is None else round(self.lag * 1000, 2),
            "misfit": None if self.misfit is None else round(self.misfit, 4),
        }
