"""Duty mapping (SPEC §3): DIR = (u < 0), duty = 10 % + 80 %·|u|, never outside 10–90 %."""

from hypothesis import given, settings, strategies as st

from host_emulator import runtime

with runtime.installed():  # the firmware needs the emulated `micropython` at import
    from motor.drive import Drive, duty_u16
    from motor.units import FULL

from support import Rig


def test_edges():
    assert duty_u16(0) == 6554 and 6554 / 65535 >= 0.10  # standstill
    assert duty_u16(FULL) == 58981 and 58981 / 65535 <= 0.90  # full speed
    assert duty_u16(-FULL) == 58981
    assert duty_u16(FULL // 2) == 6554 + 52427 // 2  # 50 % of full speed: 50 % duty
    assert duty_u16(3 * FULL) == duty_u16(FULL)  # clamped, never 110 % (thesis bug)


class _Pwm:
    def __init__(self):
        self.u16 = None

    def duty_u16(self, v):
        self.u16 = v


class _Pin:
    def __init__(self):
        self.level = None

    def value(self, v):
        self.level = v


def test_dir_low_extends_high_retracts():
    pwm, pin = _Pwm(), _Pin()
    d = Drive(pwm, pin)
    assert pwm.u16 == 0  # a new drive is off
    d.command(2500)
    assert pin.level == 0 and pwm.u16 == duty_u16(2500)
    d.command(-2500)
    assert pin.level == 1 and pwm.u16 == duty_u16(2500)
    d.off()
    assert pwm.u16 == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-3 * FULL, 3 * FULL), min_size=1, max_size=40))
def test_never_outside_10_to_90_percent_while_enabled(commands):
    rig = Rig()
    try:
        rig.home(timeout_ms=20000)
        pwm = rig.board.hw.gpios[15].pwm
        enable = rig.board.hw.gpios[19]
        ch = rig.node.channels[0]
        for c in commands:
            ch.apply(c)
            rig.run(1)
            if enable.level():
                assert 6554 <= pwm.duty_u16() <= 58981
    finally:
        rig.close()


def test_disabled_is_enable_low_and_pwm_off():
    rig = Rig()
    try:
        assert rig.board.hw.gpios[19].level() == 0  # boots with drives disabled
        for pin in (15, 16):
            assert rig.board.hw.gpios[pin].pwm.duty_u16() == 0
        rig.send("home")
        assert rig.board.hw.gpios[19].level() == 1
    finally:
        rig.close()
