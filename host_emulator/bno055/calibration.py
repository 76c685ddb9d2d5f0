"""The BNO055's calibration: levels, stations, offsets learned and restored.

Calibration (fusion modes only; a documented, deterministic stand-in for Bosch's)
- gyro (IMU, NDOF_FMC_OFF, NDOF): `gyro_step_s` of progress per level, at full rate while
  |ω| < `gyro_still_dps`, at `gyro_moving_rate` × otherwise.
- accel (every fusion mode): a "station" is `acc_dwell_s` with |ω| < `acc_still_dps` at a
  gravity direction at least `acc_station_deg` from every earlier station; levels 1/2/3 at
  `acc_stations` stations (sea.Stations.FACES gives six).
- mag (COMPASS, M4G, NDOF_FMC_OFF at half rate, NDOF): `mag_step_deg` of accumulated
  rotation ∫|ω|dt per level (the sea's rolling counts).
- sys = the lowest level of the sensors the mode fuses.
- Entering a fusion mode from CONFIG after offsets were written: a sensor whose offsets
  cancel its bias within `*_tol` starts at `preset_level` (default 2); one whose offsets do
  not starts at 0; a preset sensor reaches 3 after `preset_confirm_s` of fusion (the chip
  has taken the restored profile; a boat cannot show six faces). Outputs are biased by
  (bias − offsets) until that sensor reaches 3, when its offset registers take the learned
  values (the bias, + `learn_error`; radii 1000 and |B|·16); CONFIG then reads them back.
  Levels survive CONFIG, not a reset. All of `CALIBRATION` can be overridden with
  `calibration={...}`.
- Offset LSBs: accel 1 LSB = 0.01 m/s² (UNIT_SEL bit0 = 0) or 1 mg, gyro 1/16 dps or 1/900
  rad/s (bit1), mag 1/16 µT. The default biases are the thesis' averaged offsets (SPEC §4),
  so writing those offsets gives unbiased data.
"""

import math

from host_emulator import clock as _clock
from host_emulator import sea
from host_emulator.bno055.registers import (
    ACC_LSB_PER_MS2,
    ACC_OFFSET,
    ACC_RADIUS,
    CAL_GYRO,
    CAL_MAG,
    FUSION,
    GYR_LSB_PER_DPS,
    GYR_LSB_PER_RPS,
    GYR_OFFSET,
    MAG_LSB_PER_UT,
    MAG_OFFSET,
    MAG_RADIUS,
    NDOF_FMC_OFF,
    SYS_SENSORS,
    THESIS_ACC_RADIUS,
    UNIT_SEL,
    pack_i16,
    unpack_i16,
)


CALIBRATION = {
    "gyro_step_s": 0.5,
    "gyro_still_dps": 1.0,
    "gyro_moving_rate": 0.25,
    "acc_still_dps": 3.0,
    "acc_dwell_s": 0.5,
    "acc_station_deg": 30.0,
    "acc_stations": (2, 4, 6),
    "mag_step_deg": 30.0,
    "preset_level": 2,
    "preset_confirm_s": 1.0,
    "gyro_tol_dps": 0.2,
    "acc_tol_ms2": 0.05,
    "mag_tol_ut": 2.0,
}


def norm(v):
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def angle_deg(u, v):
    c = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (norm(u) * norm(v))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


class Calibration:
    """The chip's calibration state and offsets (a mixin of BNO055)."""

    def _levels(self):
        c = self.cal_params
        g = min(3, int(self._gyro_prog / c["gyro_step_s"] + 1e-9))
        n = len(self._stations) + self._preset_stations
        a = sum(1 for k in c["acc_stations"] if n >= k)
        m = min(3, int(self._mag_rot / c["mag_step_deg"] + 1e-9))
        return g, a, m

    def calibration(self):
        """(sys, gyro, accel, mag), 0–3 each, as CALIB_STAT reads now."""
        self._sync(_clock.now_us())
        s = self.calib_stat()
        return s >> 6, (s >> 4) & 3, (s >> 2) & 3, s & 3

    def calib_stat(self):
        g, a, m = self._levels()
        mode = self.mode if self.mode in FUSION else self._last_fusion
        lv = {"g": g, "a": a, "m": m}
        sys_level = min(lv[k] for k in SYS_SENSORS[mode])
        return (sys_level << 6) | (g << 4) | (a << 2) | m

    def _advance_cal(self, t):
        if self.mode not in FUSION:
            self._t_cal = max(self._t_cal, t)
            return
        self._last_fusion = self.mode
        step = self.period_us
        c = self.cal_params
        dt = step / 1e6
        while self._t_cal + step <= t:
            if self._learned >= {"gyr", "acc", "mag"}:
                self._t_cal = t
                break
            s = self.motion.state(self._t_cal / 1e6)
            self._t_cal += step
            w = math.degrees(norm(s.omega_body))
            if self.mode in CAL_GYRO:
                self._gyro_prog += dt if w < c["gyro_still_dps"] else dt * c["gyro_moving_rate"]
            if self.mode in CAL_MAG:
                self._mag_rot += w * dt * (0.5 if self.mode == NDOF_FMC_OFF else 1.0)
            if w < c["acc_still_dps"]:
                gdir = sea.mat_vec(sea.transpose(s.matrix()), (0.0, 0.0, 1.0))
                if self._cand is None or angle_deg(gdir, self._cand) > c["acc_station_deg"] / 2:
                    self._cand, self._cand_s = gdir, 0.0
                else:
                    self._cand_s += dt
                    if self._cand_s >= c["acc_dwell_s"] and all(
                        angle_deg(self._cand, st) >= c["acc_station_deg"] for st in self._stations
                    ):
                        self._stations.append(self._cand)
            else:
                self._cand = None
            for name, due in list(self._confirm.items()):
                if self._t_cal >= due:
                    del self._confirm[name]
                    self._full(name)
            self._learn()

    def _full(self, name):
        c = self.cal_params
        if name == "gyr":
            self._gyro_prog = max(self._gyro_prog, 3 * c["gyro_step_s"])
        elif name == "acc":
            self._preset_stations = max(self._preset_stations, c["acc_stations"][2])
        else:
            self._mag_rot = max(self._mag_rot, 3 * c["mag_step_deg"])

    def _learn(self):
        g, a, m = self._levels()
        for name, level in (("gyr", g), ("acc", a), ("mag", m)):
            if level == 3 and name not in self._learned:
                self._learned.add(name)
                self._store_offsets(name, self._true_bias(name))

    def _true_bias(self, name):
        b = {"gyr": self.gyro_bias, "acc": self.acc_bias, "mag": self.hard_iron}[name]
        e = self.learn_error.get(name, (0.0, 0.0, 0.0))
        return tuple(x + y for x, y in zip(b, e))

    def _offset_lsb(self, name):
        """Physical units per offset LSB for the current UNIT_SEL."""
        u = self.p0[UNIT_SEL]
        if name == "acc":
            return sea.G / 1000 if u & 1 else 1 / ACC_LSB_PER_MS2  # m/s² per LSB
        if name == "gyr":
            return math.degrees(1 / GYR_LSB_PER_RPS) if u & 2 else 1 / GYR_LSB_PER_DPS
        return 1 / MAG_LSB_PER_UT

    _OFFSET_REG = {"acc": ACC_OFFSET, "mag": MAG_OFFSET, "gyr": GYR_OFFSET}

    def offsets(self, name):
        """The offsets the chip applies now, physical units (m/s², dps, µT)."""
        r = self._OFFSET_REG[name]
        k = self._offset_lsb(name)
        return tuple(unpack_i16(self.p0, r + 2 * i) * k for i in range(3))

    def _store_offsets(self, name, phys):
        r = self._OFFSET_REG[name]
        k = self._offset_lsb(name)
        self.p0[r : r + 6] = pack_i16([x / k for x in phys])
        if name == "acc":
            self.p0[ACC_RADIUS : ACC_RADIUS + 2] = pack_i16([THESIS_ACC_RADIUS])
        if name == "mag":
            self.p0[MAG_RADIUS : MAG_RADIUS + 2] = pack_i16([self.field_ut * MAG_LSB_PER_UT])
        self._cfg_ver += 1

    def _judge_offsets(self, t):
        c = self.cal_params
        tol = {"gyr": c["gyro_tol_dps"], "acc": c["acc_tol_ms2"], "mag": c["mag_tol_ut"]}
        for name in ("gyr", "acc", "mag"):
            err = norm([o - b for o, b in zip(self.offsets(name), self._true_bias(name))])
            good = err <= tol[name]
            lv = c["preset_level"] if good else 0
            if name == "gyr":
                self._gyro_prog = lv * c["gyro_step_s"] if good else 0.0
            elif name == "acc":
                self._stations = []
                self._preset_stations = c["acc_stations"][lv - 1] if lv else 0
            else:
                self._mag_rot = lv * c["mag_step_deg"] if good else 0.0
            self._learned.discard(name)
            if good:
                self._confirm[name] = t + int(c["preset_confirm_s"] * 1e6)
            else:
                self._confirm.pop(name, None)
        self._learn()
