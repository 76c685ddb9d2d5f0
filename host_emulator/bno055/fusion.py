"""The BNO055's own sensor fusion as the emulator models it: an attitude filter fed by the
model's own measured accelerometer, gyroscope and magnetometer (never by the truth), no kinder
than what users report of the chip (docs/IMU_MODEL.md; every range's source: docs/FACTS.md A7).

Per algorithm step (DS Table 3-14: 100 Hz in IMU, NDOF_FMC_OFF and NDOF, 50 Hz in M4G, 20 Hz
in COMPASS), on the chip-frame data after the written offsets:
- gyro integration (modes with the gyroscope), less the fusion's own bias estimate;
- the slow-motion threshold: while the rate (its norm) stays below `still_dps` for
  `still_hold_s`, the gyro is ignored and the fused rate reads zero (the output "frozen");
  if the accelerometer is still too (within `still_acc_ms2` of its running mean for a
  second), the fusion takes what the gyro reads for its bias (time constant `tau_bias_s`):
  a slow steady rotation is calibrated away;
- the accelerometer's tilt correction with time constant `tau_acc_s`: the estimate's vertical
  is pulled towards the measured specific force, so it leans under a sustained horizontal
  acceleration (by atan(a/g) in the long run);
- the magnetometer's heading correction (modes with the magnetometer), `tau_mag_s`, about the
  vertical only;
- what the corrections keep adding is taken for gyro bias (`tau_bias_track_s`: an integral
  term, so a constant bias leaves no lasting tilt);
- the outputs (orientation, fused rate, gravity) are those of `delay_ms` earlier.
No gyroscope (COMPASS, M4G): the attitude is the accelerometer's and magnetometer's, through
the same corrections. The filter starts at the mode's start from the first sample: tilt from
the accelerometer, heading from the magnetometer (else the chip's x axis).

The raw gyroscope's bias wanders (`BiasWander`, the same spread): the physics the registers
show in every mode; the fusion's estimate follows it only while it believes the chip still.

    params = draw(seed)                  # a seeded spread (SPREAD), or give them
    f = Fusion(params, mode, t0_us)
    f.advance(t_us, raw_at)              # raw_at(t_us) -> (acc m/s², mag µT, gyr rad/s)
    snap = f.output(t_us)                # Snapshot: q (chip -> world: x north, z up), ...
"""

import math
import random

from host_emulator import sea
from host_emulator.bno055.registers import COMPASS, IMU, M4G, MODE_SENSORS, NDOF, NDOF_FMC_OFF

ALGO_HZ = {IMU: 100, COMPASS: 20, M4G: 50, NDOF_FMC_OFF: 100, NDOF: 100}  # DS Table 3-14
ACC_STILL_S = 1.0  # the accelerometer counts as still after this long near its mean (FACTS A7)

# parameter: (low, high, "lin" | "log"), drawn per seed; sources and reasons: FACTS A7
SPREAD = {
    "still_dps": (2.0, 5.0, "lin"),
    "still_hold_s": (0.0, 5.0, "lin"),
    "tau_bias_s": (1.0, 10.0, "log"),
    "still_acc_ms2": (0.05, 0.5, "log"),
    "tau_bias_track_s": (20.0, 200.0, "log"),
    "tau_acc_s": (0.5, 8.0, "log"),
    "tau_mag_s": (2.0, 30.0, "log"),
    "delay_ms": (5.0, 40.0, "lin"),
    "wander_dps": (0.02, 0.3, "log"),
    "wander_period_s": (60.0, 600.0, "log"),
}


def draw(seed, **fixed):
    """One chip's fusion parameters: each drawn from SPREAD with random.Random(seed) (in the
    table's order: repeatable), then `fixed` over them."""
    rng = random.Random("bno055-fusion-%d" % seed)
    out = {}
    for name, (lo, hi, scale) in SPREAD.items():
        u = rng.random()
        out[name] = lo * (hi / lo) ** u if scale == "log" else lo + (hi - lo) * u
    unknown = set(fixed) - set(SPREAD)
    if unknown:
        raise ValueError("unknown fusion parameters: %s" % ", ".join(sorted(unknown)))
    out.update(fixed)
    return out


class BiasWander:
    """The gyro bias's slow wander, dps per chip axis: per axis two sines of seeded phase and
    periods around `wander_period_s`, together at most `wander_dps` (a function of time:
    the same at any read)."""

    def __init__(self, params, seed):
        rng = random.Random("bno055-wander-%d" % seed)
        amp = params["wander_dps"] / 2
        period = params["wander_period_s"]
        self.terms = [
            [
                (amp, 2 * math.pi / (period * rng.uniform(0.5, 1.5)), rng.uniform(0, 2 * math.pi))
                for _ in range(2)
            ]
            for _ in range(3)
        ]

    def at(self, t_s):
        return tuple(sum(a * math.sin(w * t_s + p) for a, w, p in axis) for axis in self.terms)


class Snapshot:
    """The fusion after one step: t_us, q (w, x, y, z; chip -> world, x magnetic north, z
    up), rate (the fused rate, chip frame, rad/s: zero while frozen), acc (the step's
    accelerometer sample, chip frame, m/s²: the linear acceleration is it less gravity),
    frozen."""

    __slots__ = ("t_us", "q", "rate", "acc", "frozen")

    def __init__(self, t_us, q, rate, acc, frozen):
        self.t_us, self.q, self.rate, self.acc, self.frozen = t_us, q, rate, acc, frozen


def _norm(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n) if n else None


def initial_quat(acc, mag):
    """The attitude a first sample gives: its vertical from the accelerometer, north from the
    magnetometer's horizontal part (None: the chip's x axis, else y, levelled)."""
    up = _norm(acc) or (0.0, 0.0, 1.0)
    for ref in (mag, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
        if ref is None:
            continue
        d = ref[0] * up[0] + ref[1] * up[1] + ref[2] * up[2]
        north = _norm((ref[0] - d * up[0], ref[1] - d * up[1], ref[2] - d * up[2]))
        if north is not None and abs(d) < 0.99 * math.sqrt(sum(c * c for c in ref)):
            break
    west = sea.cross(up, north)
    return sea.quat_from_matrix((north, west, up))  # rows: the world's axes in chip axes


def _rotate(q, w, dt):
    """q ⊗ exp(w·dt/2): q moved by the body-frame rate w (rad/s) over dt."""
    a = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) * dt
    if a == 0:
        return q
    s = math.sin(a / 2) / (a / dt)
    c = math.cos(a / 2)
    bx, by, bz = w[0] * s, w[1] * s, w[2] * s
    qw, qx, qy, qz = q
    r = (
        qw * c - qx * bx - qy * by - qz * bz,
        qw * bx + qx * c + qy * bz - qz * by,
        qw * by - qx * bz + qy * c + qz * bx,
        qw * bz + qx * by - qy * bx + qz * c,
    )
    n = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
    return (r[0] / n, r[1] / n, r[2] / n, r[3] / n)


class Fusion:
    """The fusion of one mode's run, from t0_us (the mode's start)."""

    def __init__(self, params, mode, t0_us):
        self.p = params
        sensors = MODE_SENSORS[mode]
        self.use_gyro = "g" in sensors
        self.use_mag = "m" in sensors
        self.step_us = 1_000_000 // ALGO_HZ[mode]
        self.dt = self.step_us / 1e6
        self.delay_us = int(params["delay_ms"] * 1000)
        self.next_us = t0_us
        self.q = None
        self.ref = None  # relative modes: the output's heading at the first step (outputs.py)
        self.bias = (0.0, 0.0, 0.0)  # the fusion's own gyro bias estimate, rad/s
        self.still_s = 0.0  # how long the rate has been below the threshold
        self.frozen = False
        self._history = []  # Snapshots, oldest first, as far back as the delay needs
        self._keep = self.delay_us // self.step_us + 2
        self._still = math.radians(params["still_dps"])
        self._k_acc = 1.0 / params["tau_acc_s"]
        self._k_mag = 1.0 / params["tau_mag_s"]
        self._k_bias = self.dt / params["tau_bias_s"]
        self._k_track = self.dt / params["tau_bias_track_s"]
        self._acc_mean = None  # the accelerometer's running mean (still or not)
        self.acc_still_s = 0.0  # how long it has stayed near that mean

    def advance(self, t_us, raw_at):
        """Run every algorithm step up to t_us; raw_at(t) -> (acc, mag, gyr, ...), chip
        frame, m/s², µT, rad/s (as measured: what the data registers show, offsets applied;
        None for a sensor the mode does not use)."""
        while self.next_us <= t_us:
            t = self.next_us
            acc, mag, gyr = raw_at(t)[:3]
            self._step(t, acc, mag, gyr)
            self.next_us = t + self.step_us

    def output(self, t_us):
        """The Snapshot the outputs show at t_us: the last step at or before t_us − delay
        (the first step if none is that old); None before the first step."""
        h = self._history
        due = t_us - self.delay_us
        for snap in reversed(h):
            if snap.t_us <= due:
                return snap
        return h[0] if h else None

    def _step(self, t, acc, mag, gyr):
        mag = mag if self.use_mag else None
        rate = self._gyro(gyr, self._acc_still(acc)) if self.use_gyro else (0.0, 0.0, 0.0)
        if self.q is None:
            self.q = initial_quat(acc, mag)
        else:
            p = self._history[-1].rate  # the step covers (t − dt, t]: its mean rate
            mean = ((p[0] + rate[0]) / 2, (p[1] + rate[1]) / 2, (p[2] + rate[2]) / 2)
            self.q = _rotate(self.q, self._corrected(mean, acc, mag), self.dt)
        h = self._history
        h.append(Snapshot(t, self.q, rate, acc, self.frozen))
        if len(h) > self._keep:
            del h[0]

    def _acc_still(self, acc):
        """Whether the accelerometer has stayed within still_acc_ms2 of its running mean
        (time constant ACC_STILL_S) for ACC_STILL_S."""
        m = self._acc_mean
        if m is None:
            self._acc_mean = acc
            return False
        k = self.dt / ACC_STILL_S
        self._acc_mean = m = tuple(a + (b - a) * k for a, b in zip(m, acc))
        d = (acc[0] - m[0], acc[1] - m[1], acc[2] - m[2])
        if math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) < self.p["still_acc_ms2"]:
            self.acc_still_s += self.dt
        else:
            self.acc_still_s = 0.0
        return self.acc_still_s >= ACC_STILL_S

    def _gyro(self, gyr, acc_still):
        """The fused rate (rad/s): the gyro less the bias estimate, or zero while frozen;
        frozen with a still accelerometer, the fusion takes what the gyro reads for bias."""
        b = self.bias
        w = (gyr[0] - b[0], gyr[1] - b[1], gyr[2] - b[2])
        if math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]) < self._still:
            self.still_s += self.dt
        else:
            self.still_s = 0.0
        self.frozen = self.still_s > 0 and self.still_s >= self.p["still_hold_s"]
        if not self.frozen:
            return w
        if not acc_still:
            return (0.0, 0.0, 0.0)
        k = self._k_bias  # still, as the fusion believes: what the gyro reads is its bias
        self.bias = (
            b[0] + (gyr[0] - b[0]) * k,
            b[1] + (gyr[1] - b[1]) * k,
            b[2] + (gyr[2] - b[2]) * k,
        )
        return (0.0, 0.0, 0.0)

    def _corrected(self, rate, acc, mag):
        """rate + the accelerometer's and magnetometer's corrections (chip frame, rad/s)."""
        m = sea.matrix_from_quat(self.q)
        up = m[2]  # the world's vertical in chip axes
        cx = cy = cz = 0.0
        an = _norm(acc)
        if an is not None:
            e = sea.cross(an, up)  # turns the estimated vertical towards the measured one
            k = self._k_acc
            cx, cy, cz = k * e[0], k * e[1], k * e[2]
        if mag is not None:
            north_x = m[0][0] * mag[0] + m[0][1] * mag[1] + m[0][2] * mag[2]
            west_y = m[1][0] * mag[0] + m[1][1] * mag[1] + m[1][2] * mag[2]
            k = -self._k_mag * math.atan2(west_y, north_x)  # about the vertical only
            cx, cy, cz = cx + k * up[0], cy + k * up[1], cz + k * up[2]
        if self.use_gyro:  # what the corrections keep adding is taken for gyro bias
            k, b = self._k_track, self.bias
            self.bias = (b[0] - k * cx, b[1] - k * cy, b[2] - k * cz)
        return (rate[0] + cx, rate[1] + cy, rate[2] + cz)
