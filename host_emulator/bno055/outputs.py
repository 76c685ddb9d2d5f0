"""The BNO055's outputs: the data registers sampled from the motion source.

The raw sensors are physics (ACC the specific force at the chip's `lever_arm_m`, GYR the
true rate + bias + its wander, MAG the field; + noise − offsets). The fused outputs (QUA,
EUL, LIA, GRV, and GYR in fusion modes) come from the chip's own fusion of those samples
(fusion.py; `fusion="chip"`, the default), or with `fusion="ideal"` from the truth plus
noise as follows (the comparison case).

Frames
- The boat's body frame (sea.py): x forward, y left, z up (REP-103); the world: z up, x =
  magnetic north by default (`north_yaw_deg`: the world yaw of magnetic north).
- `placement` ("P0"…"P7", FACTS A2) is how the chip sits on the boat, defined by the remap
  that corrects it: with placement Pn, writing Pn's AXIS_MAP_CONFIG/SIGN makes every output
  come out in the boat's body frame. Formally, let A(cfg, sign) be the remap matrix
  (output = A·chip; row i picks chip axis `cfg` field i, sign bit negates it; DS p.24).
  The chip's own axes are chip = A_Pnᵀ·body, and the outputs are A_reg·chip, i.e.
  A_reg·A_Pnᵀ·body (= body when A_reg = A_Pn). P1 is the chip default (identity, 0x24/0x00).
- Offsets and biases are in the chip's own (sensor) frame, before the remap.
- Fusion outputs: the orientation of the output frame, W = Rz(−north)·R·(A_reg·A_Pnᵀ)ᵀ
  (absolute modes COMPASS, NDOF_FMC_OFF, NDOF) or Rz(−ψ0)·… with ψ0 the yaw when the
  fusion started (relative modes IMU, M4G: heading 0 at start). QUA = W as (w,x,y,z), w ≥ 0.
  An improper remap (det −1) has no quaternion: the fusion then uses the map with its z row
  negated (the real chip's behaviour there is unknown).
- EUL (BNO055's own convention, DS Table 3-13, ranges as reported on hardware): from the
  ZYX angles of W (ψ, θ about y, φ about x): heading = −ψ mod 360° (clockwise, compass),
  EUL_Roll (0x1C) = θ (±90°), EUL_Pitch (0x1E) = φ (±180°) with UNIT_SEL bit7 = 0
  (Windows), −φ with bit7 = 1 (Android; the DS reset value 0x80 has it set). Signs are not
  verified on hardware: use the quaternion.
- With A = A_reg·A_Pnᵀ (bias and offset terms in the chip frame, before A_reg; the offsets
  only in fusion modes: non-fusion data are "uncompensated", DS 3.6):
  ACC = A·(Rᵀ·(acc_world + g·z) + α×r + ω×(ω×r)) + bias − offset (the specific force at
  the lever arm r); ideal: LIA = ACC's true part − GRV, GRV = A·Rᵀ·g·z (so ACC ≈ LIA +
  GRV); chip: GRV = g along the fusion's vertical, LIA = ACC − GRV; GYR = A·ω_body + bias −
  offset (chip, in fusion modes: the fused rate);
  MAG = A·Rᵀ·B_world + hard iron − offset, B_world = `field_ut` (51 µT: the thesis' mag
  radius 816/16) dipping `inclination_deg` below north.

Other outputs: TEMP signed int8, 1 LSB = 1 °C or 2 °F (BOSCH TEMP_DIV_FAHRENHEIT 0.5);
ranges clamp rather than wrap (accel ±4 g and gyro ±2000 dps in fusion modes, else page-1
ACC_Config/GYR_Config0; int16 saturates). Noise: gaussian, `noise` × NOISE_SIGMA (override
per quantity with `noise_sigma`), seeded per sample from `seed`: repeatable.
"""

import math
import random

from host_emulator import sea
from host_emulator.bno055.registers import (
    ABSOLUTE,
    ACC_CONFIG,
    ACC_DATA,
    ACC_OFFSET,
    ACC_LSB_PER_MG,
    ACC_LSB_PER_MS2,
    ACC_RANGE_G,
    AXIS_MAP_CONFIG,
    AXIS_MAP_SIGN,
    CONFIG,
    EUL_LSB_PER_DEG,
    EUL_LSB_PER_RAD,
    FUSION,
    FUSION_ACC_RANGE_G,
    FUSION_GYR_RANGE_DPS,
    GYR_CONFIG0,
    GYR_OFFSET,
    GYR_LSB_PER_DPS,
    GYR_LSB_PER_RPS,
    GYR_RANGE_DPS,
    MAG_LSB_PER_UT,
    MAG_RANGE_UT,
    MODE_SENSORS,
    QUA_LSB,
    TEMP,
    UNIT_SEL,
    pack_i16,
    remap_matrix,
)


NOISE_SIGMA = {
    "acc": 0.012,  # m/s²: 150 µg/√Hz over ~62 Hz
    "gyr": 0.1,  # dps: 0.014 dps/√Hz over ~47 Hz
    "mag": 0.3,  # µT
    "ori": 0.02,
}  # degrees, per axis, on the fused orientation


_NO_OFFSETS = ((0.0, 0.0, 0.0),) * 3


def _det(m):
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


class Outputs:
    """The data registers: samples of the motion in the output frame (a mixin of BNO055)."""

    def _remap(self):
        key = (self.p0[AXIS_MAP_CONFIG], self.p0[AXIS_MAP_SIGN])
        if self._remap_cache[0] != key:
            m = remap_matrix(*key)
            assert m is not None  # AXIS_MAP_CONFIG only ever holds valid maps
            self._remap_cache = (key, m)
        return self._remap_cache[1]

    _frames_cache = None  # (remap matrix, chip_from_body, A·C, (A'·C)ᵀ, A'ᵀ): see _frames
    _raw_cache = None  # ((ts, mode, config version), _raw_at's result)

    def _frames(self):
        """(A·C, (A'·C)ᵀ, A'ᵀ): the body → output frame of the sensors (A the axis remap, C
        chip from body), the transpose of the fusion's (A' = A with z flipped for a
        left-handed map) and A'ᵀ alone (the chip's own fusion, in the chip frame). They
        change only with the configuration: computed once per remap."""
        a = self._remap()
        cb = self._chip_from_body
        f = self._frames_cache
        if f is None or f[0] is not a or f[1] is not cb:
            af = (a[0], a[1], tuple(-x for x in a[2])) if _det(a) < 0 else a
            f = self._frames_cache = (
                a,
                cb,
                sea.mat_mul(a, cb),
                sea.transpose(sea.mat_mul(af, cb)),
                sea.transpose(af),
            )
        return f[2], f[3], f[4]

    def _fusion_matrix(self, s, ref):
        """W: the output frame's orientation, its yaw measured from `ref` (world yaw)."""
        w = sea.mat_mul(s.matrix(), self._frames()[1])
        return sea.mat_mul(_rot_z(-ref), w)

    def _fill_data(self, t):
        p0 = self.p0
        if self.mode == CONFIG:
            p0[ACC_DATA : TEMP + 1] = bytes(TEMP + 1 - ACC_DATA)
            return
        k = (t - self._mode_t0) // self.period_us
        ts = self._mode_t0 + k * self.period_us
        self.sample_us = ts
        key = (ts, self.mode, self._cfg_ver)
        if self._cache == key:
            return
        self._cache = key
        p0[ACC_DATA : TEMP + 1] = self._sample(ts)

    def _raw(self, s, ts, gauss):
        """The sensors' samples at ts (µs) from the motion state s, chip frame, as measured:
        (acc m/s², mag µT, gyr dps), each None when the mode has not that sensor. The noise
        draws keep their order (acc, mag, gyr): repeatable per seed."""
        sens = MODE_SENSORS[self.mode]
        cb = self._chip_from_body
        mat_vec = sea.mat_vec
        sigma = self.sigma
        nz = self.noise
        # the offsets compensate the data in fusion modes only: a non-fusion mode's are
        # "uncompensated" (DS 3.6, 3.6.5.1-3)
        offsets = self._offsets_now() if self.mode in FUSION else _NO_OFFSETS
        if self.mode in FUSION:
            acc_range = FUSION_ACC_RANGE_G * sea.G
            gyr_range = FUSION_GYR_RANGE_DPS
        else:
            acc_range = ACC_RANGE_G[self.p1[ACC_CONFIG] & 3] * sea.G
            gyr_range = GYR_RANGE_DPS[min(self.p1[GYR_CONFIG0] & 7, 4)]
        acc = mag = gyr = None
        if "a" in sens:
            x, y, z = mat_vec(cb, s.specific_force_at(self.lever_arm))
            acc = _measured(
                x, y, z, self.acc_bias, offsets[0], nz and sigma["acc"], nz, gauss, acc_range
            )
        if "m" in sens:
            x, y, z = mat_vec(cb, mat_vec(sea.transpose(s.matrix()), self.b_world))
            mag = _measured(
                x, y, z, self.hard_iron, offsets[1], nz and sigma["mag"], nz, gauss, None
            )
        if "g" in sens:
            x, y, z = s.omega_body
            x, y, z = mat_vec(cb, (math.degrees(x), math.degrees(y), math.degrees(z)))
            bias = self.gyro_bias
            if self.wander is not None:
                w = self.wander.at(ts / 1e6)
                bias = (bias[0] + w[0], bias[1] + w[1], bias[2] + w[2])
            gyr = _measured(x, y, z, bias, offsets[2], nz and sigma["gyr"], nz, gauss, gyr_range)
        return acc, mag, gyr

    def _raw_at(self, ts):
        """_raw at ts with its own seeded noise (the fusion's steps); the last one kept."""
        c = self._raw_cache
        key = (ts, self.mode, self._cfg_ver)
        if c is not None and c[0] == key:
            return c[1]
        s = self.motion.state(ts / 1e6)
        acc, mag, gyr = self._raw(s, ts, random.Random(self.seed * 1_000_003 + ts).gauss)
        r = (acc, mag, gyr and tuple(math.radians(v) for v in gyr), s, gyr)
        self._raw_cache = (key, r)
        return r

    def _sample(self, ts):
        # one sample per 10 ms, read per IMU message: one pack; the noise draws keep their
        # order (acc, mag, gyr, then the ideal fusion's ori, lia): repeatable per seed
        mode = self.mode
        fusion = mode in FUSION
        unit = self.p0[UNIT_SEL]
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self._remap()
        vals = [0] * ((TEMP - ACC_DATA) // 2)  # the int16 registers ACC_DATA … GRV_DATA
        acc_k = (1000 / sea.G) * ACC_LSB_PER_MG if unit & 1 else ACC_LSB_PER_MS2
        gk = GYR_LSB_PER_RPS * math.pi / 180 if unit & 2 else GYR_LSB_PER_DPS

        chip = fusion and self.fusion_model == "chip"
        if chip:
            self._fusion.advance(ts, self._raw_at)
            acc, mag, _, s, gyr = self._raw_at(ts)
            gauss = None
        else:
            s = self.motion.state(ts / 1e6)
            gauss = random.Random(self.seed * 1_000_003 + ts).gauss
            acc, mag, gyr = self._raw(s, ts, gauss)
        for i, v in ((0, acc), (3, mag)):
            if v is not None:
                x, y, z = v
                vals[i] = (a00 * x + a01 * y + a02 * z) * (acc_k if i == 0 else MAG_LSB_PER_UT)
                vals[i + 1] = (a10 * x + a11 * y + a12 * z) * (acc_k if i == 0 else MAG_LSB_PER_UT)
                vals[i + 2] = (a20 * x + a21 * y + a22 * z) * (acc_k if i == 0 else MAG_LSB_PER_UT)
        if fusion:
            if chip:
                wm, gyr, grv, lia = self._chip_fusion(ts)
            else:
                wm, grv, lia = self._ideal_fusion(s, gauss)
            vals[9:12] = _euler(wm, unit)
            w, qx, qy, qz = sea.quat_from_matrix(wm)
            vals[12:16] = (w * QUA_LSB, qx * QUA_LSB, qy * QUA_LSB, qz * QUA_LSB)
            vals[16:19] = (lia[0] * acc_k, lia[1] * acc_k, lia[2] * acc_k)
            vals[19:22] = (grv[0] * acc_k, grv[1] * acc_k, grv[2] * acc_k)
        if gyr is not None:
            x, y, z = gyr
            vals[6] = (a00 * x + a01 * y + a02 * z) * gk
            vals[7] = (a10 * x + a11 * y + a12 * z) * gk
            vals[8] = (a20 * x + a21 * y + a22 * z) * gk
        tc = self.temp_c * 9 / 5 + 32 if unit & 0x10 else self.temp_c
        tv = int(round(tc / 2 if unit & 0x10 else tc))  # BOSCH: 1 LSB = 1 °C or 2 °F
        out = pack_i16(vals)
        out.append(max(-128, min(127, tv)) & 0xFF)
        return bytes(out)

    def _ideal_fusion(self, s, gauss):
        """The truth plus noise: (W, GRV, LIA), the latter two in the output frame, m/s²."""
        nz = self.noise
        wm = self._fusion_matrix(s, self.north if self.mode in ABSOLUTE else self._yaw_ref)
        so = self.sigma["ori"] * nz
        if so:
            e0 = math.radians(gauss(0.0, so))
            e1 = math.radians(gauss(0.0, so))
            e2 = math.radians(gauss(0.0, so))
            wm = sea.mat_mul(wm, sea.matrix_from_euler(e0, e1, e2))
        c_out = self._frames()[0]  # A·C
        rt = sea.transpose(s.matrix())
        f = s.specific_force_at(self.lever_arm)
        gb = sea.mat_vec(rt, (0.0, 0.0, sea.G))
        x, y, z = sea.mat_vec(c_out, (f[0] - gb[0], f[1] - gb[1], f[2] - gb[2]))
        sa = self.sigma["acc"]
        if nz and sa:
            x = x + gauss(0.0, sa * nz)
            y = y + gauss(0.0, sa * nz)
            z = z + gauss(0.0, sa * nz)
        return wm, sea.mat_vec(c_out, gb), (x, y, z)

    def _chip_fusion(self, ts):
        """The chip's fusion (fusion.py) as of ts: (W, fused rate dps chip frame, GRV, LIA),
        the latter two in the output frame, m/s². Relative modes: heading 0 at the
        filter's first step."""
        f = self._fusion
        snap = f.output(ts)
        e = sea.matrix_from_quat(snap.q)  # chip -> world (x north)
        wm = sea.mat_mul(e, self._frames()[2])
        if self.mode not in ABSOLUTE:
            if f.ref is None:
                f.ref = math.atan2(wm[1][0], wm[0][0])
            wm = sea.mat_mul(_rot_z(-f.ref), wm)
        a = self._remap()
        up = e[2]
        g = sea.G
        grv = (up[0] * g, up[1] * g, up[2] * g)
        acc = snap.acc or grv
        lia = (acc[0] - grv[0], acc[1] - grv[1], acc[2] - grv[2])
        rate = tuple(math.degrees(v) for v in snap.rate)
        return wm, rate, sea.mat_vec(a, grv), sea.mat_vec(a, lia)

    _offsets_cache = (None, None)

    def _offsets_now(self):
        """(acc, mag, gyr) offsets (Calibration.offsets), recomputed when their registers or
        UNIT_SEL changed."""
        p0 = self.p0
        key = bytes(p0[ACC_OFFSET : GYR_OFFSET + 6]) + bytes((p0[UNIT_SEL],))
        c = self._offsets_cache
        if c[0] != key:
            c = self._offsets_cache = (key, tuple(self.offsets(n) for n in ("acc", "mag", "gyr")))
        return c[1]


def _euler(wm, unit):
    """EUL_DATA (heading, roll, pitch) in LSB of the output frame's orientation W."""
    phi = math.atan2(wm[2][1], wm[2][2])
    theta = math.asin(max(-1.0, min(1.0, -wm[2][0])))
    psi = math.atan2(wm[1][0], wm[0][0])
    heading = (-psi) % (2 * math.pi)
    pitch = -phi if unit & 0x80 else phi
    ek = EUL_LSB_PER_RAD if unit & 4 else EUL_LSB_PER_DEG * 180 / math.pi
    return heading * ek, theta * ek, pitch * ek


def _measured(x, y, z, bias, offsets, noisy, nz, gauss, r):
    """What a sensor reads of (x, y, z) (chip frame): + bias − offset, noise (sigma `noisy`,
    scaled by nz), clamped to ±r (a number, or None: MAG_RANGE_UT per axis)."""
    rx, ry, rz = MAG_RANGE_UT if r is None else (r, r, r)
    x = x + bias[0] - offsets[0]
    if noisy:
        x = x + gauss(0.0, noisy * nz)
    y = y + bias[1] - offsets[1]
    if noisy:
        y = y + gauss(0.0, noisy * nz)
    z = z + bias[2] - offsets[2]
    if noisy:
        z = z + gauss(0.0, noisy * nz)
    return (
        -rx if x < -rx else rx if x > rx else x,
        -ry if y < -ry else ry if y > ry else y,
        -rz if z < -rz else rz if z > rz else z,
    )
