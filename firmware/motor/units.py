# Integer units of the motor board's control path (no floats there: see common/pid.py).
#
#   position   pulses (hall edges, 1.27 mm each); targets in milli-pulses
#   speed      0.1 mm/s ("speed units"); 112 mm/s = 1120
#   command    0.01 % of full speed, -FULL … FULL; negative = retract
#
# Floats appear only where messages are read or written.
from micropython import const

FULL = const(10000)  # command for full speed
MILLI = const(1000)  # milli-pulses per pulse
PULSE_MM = 1.27  # stroke per hall pulse (SPEC §2)
PULSE_SPEED_US = const(12700000)  # one pulse in 0.1 mm, times 1e6 µs/s: speed = this / interval
SPEED_US_PER_MP = const(12700)  # milli-pulses = speed · µs / this


def speed_from_mm_s(mm_s):
    return int(mm_s * 10 + (0.5 if mm_s >= 0 else -0.5))


def speed_from_pulses_s(pulses_s):
    return speed_from_mm_s(pulses_s * PULSE_MM)


def speed_to_m_s(speed):
    return speed / 10000
