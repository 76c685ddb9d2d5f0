"""The BNO055's outputs: the data registers sampled from the motion source.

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
- With A = A_reg·A_Pnᵀ (bias and offset terms in the chip frame, before A_reg):
  ACC = A·Rᵀ·(acc_world + g·z) + bias − offset (the specific force);
  LIA = A·Rᵀ·acc_world; GRV = A·Rᵀ·g·z (so ACC ≈ LIA + GRV); GYR = A·ω_body + bias − offset;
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

    _frames_cache = None  # (remap matrix, chip_from_body, A·C, (A'·C)ᵀ): see _frames

    def _frames(self):
        """(A·C, (A'·C)ᵀ): the body → output frame of the sensors (A the axis remap, C chip
        from body) and the transpose of the fusion's (A' = A with z flipped for a left-handed
        map). They change only with the configuration: computed once per remap."""
        a = self._remap()
        cb = self._chip_from_body
        f = self._frames_cache
        if f is None or f[0] is not a or f[1] is not cb:
            af = (a[0], a[1], tuple(-x for x in a[2])) if _det(a) < 0 else a
            f = self._frames_cache = (a, cb, sea.mat_mul(a, cb), sea.transpose(sea.mat_mul(af, cb)))
        return f[2], f[3]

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

    def _sample(self, ts):
        # one sample per 10 ms, read per IMU message: written out (no closures, no lists per
        # vector), one pack; the noise draws keep their order (acc, mag, gyr, ori, lia):
        # repeatable per seed
        s = self.motion.state(ts / 1e6)
        rng = random.Random(self.seed * 1_000_003 + ts)
        nz = self.noise
        gauss = rng.gauss
        mode = self.mode
        sens = MODE_SENSORS[mode]
        fusion = mode in FUSION
        unit = self.p0[UNIT_SEL]
        mat_vec = sea.mat_vec
        rt = sea.transpose(s.matrix())
        cb = self._chip_from_body
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self._remap()
        sigma = self.sigma
        offsets = self._offsets_now()
        vals = [0] * ((TEMP - ACC_DATA) // 2)  # the int16 registers ACC_DATA … GRV_DATA

        acc_k = (1000 / sea.G) * ACC_LSB_PER_MG if unit & 1 else ACC_LSB_PER_MS2
        if fusion:
            acc_range = FUSION_ACC_RANGE_G * sea.G
            gyr_range = FUSION_GYR_RANGE_DPS
        else:
            acc_range = ACC_RANGE_G[self.p1[ACC_CONFIG] & 3] * sea.G
            gyr_range = GYR_RANGE_DPS[min(self.p1[GYR_CONFIG0] & 7, 4)]

        if "a" in sens:
            aw = s.acc_world
            x, y, z = mat_vec(cb, mat_vec(rt, (aw[0], aw[1], aw[2] + sea.G)))
            x, y, z = _measured(
                x, y, z, self.acc_bias, offsets[0], nz and sigma["acc"], nz, gauss, acc_range
            )
            vals[0] = (a00 * x + a01 * y + a02 * z) * acc_k
            vals[1] = (a10 * x + a11 * y + a12 * z) * acc_k
            vals[2] = (a20 * x + a21 * y + a22 * z) * acc_k
        if "m" in sens:
            x, y, z = mat_vec(cb, mat_vec(rt, self.b_world))
            x, y, z = _measured(
                x, y, z, self.hard_iron, offsets[1], nz and sigma["mag"], nz, gauss, None
            )
            vals[3] = (a00 * x + a01 * y + a02 * z) * MAG_LSB_PER_UT
            vals[4] = (a10 * x + a11 * y + a12 * z) * MAG_LSB_PER_UT
            vals[5] = (a20 * x + a21 * y + a22 * z) * MAG_LSB_PER_UT
        if "g" in sens:
            x, y, z = s.omega_body
            x, y, z = mat_vec(cb, (math.degrees(x), math.degrees(y), math.degrees(z)))
            x, y, z = _measured(
                x, y, z, self.gyro_bias, offsets[2], nz and sigma["gyr"], nz, gauss, gyr_range
            )
            gk = GYR_LSB_PER_RPS * math.pi / 180 if unit & 2 else GYR_LSB_PER_DPS
            vals[6] = (a00 * x + a01 * y + a02 * z) * gk
            vals[7] = (a10 * x + a11 * y + a12 * z) * gk
            vals[8] = (a20 * x + a21 * y + a22 * z) * gk
        if fusion:
            wm = self._fusion_matrix(s, self.north if mode in ABSOLUTE else self._yaw_ref)
            so = sigma["ori"] * nz
            if so:
                e0 = math.radians(gauss(0.0, so))
                e1 = math.radians(gauss(0.0, so))
                e2 = math.radians(gauss(0.0, so))
                wm = sea.mat_mul(wm, sea.matrix_from_euler(e0, e1, e2))
            w, qx, qy, qz = sea.quat_from_matrix(wm)
            vals[12] = w * QUA_LSB
            vals[13] = qx * QUA_LSB
            vals[14] = qy * QUA_LSB
            vals[15] = qz * QUA_LSB
            phi = math.atan2(wm[2][1], wm[2][2])
            theta = math.asin(max(-1.0, min(1.0, -wm[2][0])))
            psi = math.atan2(wm[1][0], wm[0][0])
            heading = (-psi) % (2 * math.pi)
            pitch = -phi if unit & 0x80 else phi
            ek = EUL_LSB_PER_RAD if unit & 4 else EUL_LSB_PER_DEG * 180 / math.pi
            vals[9] = heading * ek
            vals[10] = theta * ek
            vals[11] = pitch * ek
            c_out = self._frames()[0]  # A·C
            x, y, z = mat_vec(c_out, mat_vec(rt, s.acc_world))
            sa = sigma["acc"]
            if nz and sa:
                x = x + gauss(0.0, sa * nz)
                y = y + gauss(0.0, sa * nz)
                z = z + gauss(0.0, sa * nz)
            vals[16] = x * acc_k
            vals[17] = y * acc_k
            vals[18] = z * acc_k
            x, y, z = mat_vec(c_out, mat_vec(rt, (0.0, 0.0, sea.G)))
            vals[19] = x * acc_k
            vals[20] = y * acc_k
            vals[21] = z * acc_k
        tc = self.temp_c * 9 / 5 + 32 if unit & 0x10 else self.temp_c
        tv = int(round(tc / 2 if unit & 0x10 else tc))  # BOSCH: 1 LSB = 1 °C or 2 °F
        out = pack_i16(vals)
        out.append(max(-128, min(127, tv)) & 0xFF)
        return bytes(out)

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
