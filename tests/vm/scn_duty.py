# Scenario (b): motor.drive.duty_u16 and Drive on fake PWM/Pin, commands -12000 … 12000.
# Runs unchanged in the MicroPython VM and under CPython; prints one JSON line (ints only).
import vclock

import fakehw
from motor import drive
from motor.drive import Drive, duty_u16

SPECIAL = [
    0,
    1,
    -1,
    2,
    -2,
    5,
    -5,
    9999,
    -9999,
    10000,
    -10000,
    10001,
    -10001,
    5000,
    -5000,
    12000,
    -12000,
]
COMMANDS = list(range(-12000, 12001, 250)) + SPECIAL

pwm = fakehw.PWM(fakehw.Pin(15), freq=5000, duty_u16=12345)
dir_pin = fakehw.Pin(2, fakehw.Pin.OUT, value=1)
d = Drive(pwm, dir_pin)
after_init = [pwm.duty, dir_pin.level]  # Drive() starts with the PWM off; DIR untouched

driven = []
for c in COMMANDS:
    d.command(c)
    driven.append([pwm.duty, dir_pin.level])
d.off()
after_off = [pwm.duty, dir_pin.level]  # off: duty 0, DIR as it was

vclock.emit(
    {
        "impl": vclock.IMPL,
        "constants": [drive.DUTY_STANDSTILL, drive.DUTY_SPAN, drive.EXTEND, drive.RETRACT],
        "commands": COMMANDS,
        "duty_u16": [duty_u16(c) for c in COMMANDS],
        "driven": driven,
        "after_init": after_init,
        "after_off": after_off,
        "pwm_writes": pwm.writes,
        "dir_writes": dir_pin.writes,
    }
)
