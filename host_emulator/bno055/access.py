"""Access to the BNO055: the bus (ACK, clock stretching), register writes, their timing, faults.

Timing (FACTS A5)
- No ACK for `boot_ms` after creation or `power_glitch()`, for `reset_ms` after
  SYS_TRIGGER.RST_SYS or `reset()`. After boot: CONFIG, SYS_STATUS 0, ST_RESULT 0x0F.
- OPR_MODE: the new mode takes effect 7 ms (from CONFIG) or 19 ms (to CONFIG) after the
  write (DS Table 3-6; operating → operating: 7 ms); until then the old mode's outputs.
  Any access but a read of OPR_MODE during the switch counts in `too_fast` (and a write is
  then judged against the old mode: offsets written 5 ms after asking for CONFIG are
  ignored).
- Data registers are sampled at `odr_hz` (100 Hz, the fusion rate) on a grid from the
  mode's start; a sample read twice reads the same.

Writes (DS 3.3.1): config registers (UNIT_SEL, PWR_MODE, TEMP_SOURCE, AXIS_MAP_*, SIC, the
offsets 0x55–0x6A, page-1 config but INT_MSK/INT_EN) change only in CONFIG; elsewhere the
write is ignored and counted per byte (`ignored_writes`). Read-only registers: `ro_writes`.
An invalid AXIS_MAP_CONFIG (two axes on one, or 0b11) keeps the old value (`remap_rejected`).
RST_SYS: by default the write of SYS_TRIGGER raises OSError(ENODEV) (the chip resets before
its ACK, FACTS A5; `reset_write_raises=False`: it succeeds), then NACK for `reset_ms`, then
power-on defaults. CLK_SEL (bit7, CONFIG only): SYS_CLK_STATUS bit0 busy for `clk_busy_ms`.

Fault injection: `nack(n)`, `stretch(us, n)`, `stretch_us` (every transfer), `reset()`,
`power_glitch()`, `fail(sys_err)`, `st_result` (POST bits, 0x0F = all passed).
"""

import math

from host_emulator import clock as _clock
from host_emulator.i2c import nack_error
from host_emulator.bno055.fusion import Fusion
from host_emulator.bno055.registers import (
    ABSOLUTE,
    ACC_DATA,
    ACC_OFFSET,
    AXIS_MAP_CONFIG,
    AXIS_MAP_SIGN,
    CALIB_STAT,
    CONFIG,
    FUSION,
    INT_EN,
    INT_MSK,
    INT_STA,
    NDOF,
    OFFSETS_END,
    OPR_MODE,
    PAGE1_CONFIG,
    PAGE_ID,
    PWR_MODE,
    Read,
    SELF_TEST_US,
    SIC_MATRIX,
    ST_RESULT,
    SWITCH_FROM_CONFIG_US,
    SWITCH_TO_CONFIG_US,
    SYS_CLK_STATUS,
    SYS_ERR,
    SYS_ERROR,
    SYS_FUSION,
    SYS_IDLE,
    SYS_NO_FUSION,
    SYS_SELF_TEST,
    SYS_STATUS,
    SYS_TRIGGER,
    TEMP,
    TEMP_SOURCE,
    TRIG_CLK_SEL,
    TRIG_RST_INT,
    TRIG_RST_SYS,
    TRIG_SELF_TEST,
    UNIT_SEL,
    Write,
    remap_matrix,
)


class Access:
    """Transfers, register writes, mode switches and injected faults (a mixin of BNO055)."""

    # -- faults ----------------------------------------------------------------------------
    def nack(self, transfers=1):
        """NACK the address of the next `transfers` transfers (OSError ENODEV)."""
        self._nack_next += transfers

    def stretch(self, us, transfers=1):
        """Stretch the clock by `us` µs on the next `transfers` transfers."""
        self._stretch_next.extend([us] * transfers)

    def fail(self, sys_err=1):
        """SYS_STATUS 1 (system error) with SYS_ERR `sys_err`; 0 clears it."""
        self._sys_err = sys_err

    # -- the bus -------------------------------------------------------------------------------
    def ack(self):
        self.transfers += 1
        t = _clock.now_us()
        if t < self._ready_us or self._nack_next:
            if self._nack_next and t >= self._ready_us:
                self._nack_next -= 1
            self.nacked += 1
            raise nack_error()
        s = self._stretch_next.pop(0) if self._stretch_next else self.stretch_us
        if s:
            self.stretched += 1
        return s

    def read(self, memaddr, n):
        t = _clock.now_us()
        self._sync(t)
        reg = self._ptr if memaddr is None else memaddr & 0xFF
        if self.log_reads:
            self.reads.append(Read(t, reg, n, self.page))
        if t < self._switch_until and not (self.page == 0 and reg == OPR_MODE and n == 1):
            self.too_fast += 1
        if self.page == 0:
            if reg < TEMP + 1 and reg + n > ACC_DATA:
                self._fill_data(t)
            self._fill_status(t)
            src = self.p0
        else:
            self.p1[PAGE_ID] = 1
            src = self.p1
        if reg + n <= len(src):  # the usual burst: one slice
            out = bytes(src[reg : reg + n])
        else:  # past the register map: zeros
            out = bytes(src[a] if a < 128 else 0 for a in range(reg, reg + n))
        self._ptr = (reg + n) & 0xFF
        return out

    def write(self, memaddr, data):
        t = _clock.now_us()
        self._sync(t)
        data = bytes(data)
        if memaddr is None:
            if not data:
                return
            memaddr, data = data[0], data[1:]
        reg = memaddr & 0xFF
        self._ptr = reg
        if not data:
            return
        page = self.page
        self.writes.append(Write(t, reg, data, page))
        if t < self._switch_until:
            self.too_fast += 1
        for i, v in enumerate(data):
            self._write_byte(page, (reg + i) & 0xFF, v, t)
        self._ptr = (reg + len(data)) & 0xFF

    # -- registers -----------------------------------------------------------------------------
    def _config_only(self):
        if self.mode == CONFIG:
            return True
        self.ignored_writes += 1
        return False

    def _write_byte(self, page, reg, v, t):
        if reg == PAGE_ID:
            if v in (0, 1):
                self.page = v
            else:
                self.ro_writes += 1
            return
        if page == 1:
            if reg in (INT_MSK, INT_EN):
                self.p1[reg] = v
            elif reg in PAGE1_CONFIG:
                if self._config_only():
                    self.p1[reg] = v
                    self._cfg_ver += 1
            else:
                self.ro_writes += 1
            return
        if reg == OPR_MODE:
            self._request_mode(v & 0x0F, t)
        elif reg == SYS_TRIGGER:
            self._trigger(v, t)
        elif reg in (UNIT_SEL, PWR_MODE, TEMP_SOURCE, AXIS_MAP_SIGN) or (
            SIC_MATRIX <= reg < OFFSETS_END
        ):
            if self._config_only():
                self.p0[reg] = v
                self._cfg_ver += 1
                if ACC_OFFSET <= reg < OFFSETS_END:
                    self._offsets_written = True
        elif reg == AXIS_MAP_CONFIG:
            if self._config_only():
                if remap_matrix(v, 0) is None:
                    self.remap_rejected += 1
                else:
                    self.p0[reg] = v & 0x3F
                    self._cfg_ver += 1
        else:
            self.ro_writes += 1

    def _trigger(self, v, t):
        if v & TRIG_RST_SYS:
            self.resets += 1
            self._power_on(t, self.reset_us)
            if self.reset_write_raises:
                raise nack_error()
            return
        if v & TRIG_RST_INT:
            self.p0[INT_STA] = 0
        ext = bool(v & TRIG_CLK_SEL)
        if self.mode != CONFIG:  # clock source and self-test: CONFIG only (DS 3.3.1)
            if ext != self._ext_clock or v & TRIG_SELF_TEST:
                self.ignored_writes += 1
            return
        if v & TRIG_SELF_TEST:
            self._self_test_until = t + SELF_TEST_US
        if ext != self._ext_clock:
            self._ext_clock = ext
            self._clk_busy_until = t + self.clk_busy_us

    def _request_mode(self, m, t):
        if m > NDOF:
            self.ro_writes += 1
            return
        cur = self.mode
        if m == cur and self._pending is None:
            return
        delay = SWITCH_TO_CONFIG_US if m == CONFIG else SWITCH_FROM_CONFIG_US
        self._pending = (m, t + delay)
        self._switch_until = t + delay

    def _fill_status(self, t):
        p0 = self.p0
        p0[PAGE_ID] = self.page
        p0[OPR_MODE] = self.mode
        p0[CALIB_STAT] = self.calib_stat()
        p0[ST_RESULT] = self.st_result
        p0[SYS_CLK_STATUS] = 1 if t < self._clk_busy_until else 0
        p0[SYS_TRIGGER] = TRIG_CLK_SEL if self._ext_clock else 0
        p0[SYS_ERR] = self._sys_err
        if self._sys_err:
            p0[SYS_STATUS] = SYS_ERROR
        elif t < self._self_test_until:
            p0[SYS_STATUS] = SYS_SELF_TEST
        elif self.mode == CONFIG:
            p0[SYS_STATUS] = SYS_IDLE
        else:
            p0[SYS_STATUS] = SYS_FUSION if self.mode in FUSION else SYS_NO_FUSION

    # -- time ----------------------------------------------------------------------------------
    def _sync(self, t):
        if self._pending is not None and self._pending[1] <= t:
            m, te = self._pending
            self._advance_cal(te)
            self._pending = None
            self._enter(m, te)
        self._advance_cal(t)

    def _enter(self, m, t):
        prev = self.mode
        self.mode = m
        self._mode_t0 = t
        self._t_cal = t
        self._cache = None
        if m in FUSION:
            if prev == CONFIG and self._offsets_written:
                self._judge_offsets(t)
            self._offsets_written = False
            self._fusion = Fusion(self.fusion_params, m, t) if self.fusion_model == "chip" else None
            if m not in ABSOLUTE:
                w = self._fusion_matrix(self.motion.state(t / 1e6), 0.0)
                self._yaw_ref = math.atan2(w[1][0], w[0][0])
