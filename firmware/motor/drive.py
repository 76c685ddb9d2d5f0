# Set value of one Maxon ESCON 50/5 in speed mode (SPEC §3): PWM duty 10 % = standstill …
# 90 % = full speed, DIR low = extend, DIR high = retract. The thesis wrote BIAS + y with y up
# to 100 (110 % duty); here the duty cannot leave 10 … 90 % while the drive is on.
from micropython import const

from motor.units import FULL

DUTY_STANDSTILL = const(6554)  # the first duty >= 10 % of 65535
DUTY_SPAN = const(52427)  # DUTY_STANDSTILL + DUTY_SPAN = 58981, the last duty <= 90 %
EXTEND = const(0)
RETRACT = const(1)


def duty_u16(command):
    """PWM duty for a command in 0.01 % of full speed (its sign is DIR's business)."""
    a = -command if command < 0 else command
    if a > FULL:
        a = FULL
    return DUTY_STANDSTILL + DUTY_SPAN * a // FULL


class Drive:
    def __init__(self, pwm, dir_pin):
        self._pwm = pwm
        self._dir = dir_pin
        self.off()

    def command(self, command):
        """Run at `command` (0.01 % of full speed, negative = retract); 0 = standstill."""
        self._dir.value(RETRACT if command < 0 else EXTEND)
        self._pwm.duty_u16(duty_u16(command))

    def off(self):
        """PWM off (duty 0): with the enable pin low, the ESCON is disabled."""
        self._pwm.duty_u16(0)


def command_of_duty(percent):
    """The command (0.01 % of full speed, 0 … FULL) whose duty_u16 is `percent` % duty:
    the inverse of duty_u16 (10 % standstill … 90 % full speed)."""
    u16 = int(percent * 65535 / 100 + 0.5)
    c = (u16 - DUTY_STANDSTILL) * FULL // DUTY_SPAN
    return 0 if c < 0 else (FULL if c > FULL else c)
