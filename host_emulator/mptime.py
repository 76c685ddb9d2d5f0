"""MicroPython's time functions (ticks_*, sleep_ms/us) on the emulator's clock and world.

host_emulator.runtime.install() adds them to CPython's `time`, which the firmware imports as
`time`; a sleep moves the current world on (host_emulator.world) and ends in BoardReset when
the board was reset meanwhile (machine.reset(), a watchdog bite).
"""

from host_emulator import board as _board
from host_emulator import clock as _clock
from host_emulator import world as _world

TICKS_PERIOD = 1 << 30  # ESP32: MICROPY_PY_TIME_TICKS_PERIOD (FACTS B1)
_MASK = TICKS_PERIOD - 1
_HALF = TICKS_PERIOD // 2
assert (_HALF, _MASK) == (0x20000000, 0x3FFFFFFF)  # ticks_diff's literals
NAMES = ("ticks_ms", "ticks_us", "ticks_cpu", "ticks_diff", "ticks_add", "sleep_ms", "sleep_us")

_ticks_offset_us = 0


def set_ticks_offset_ms(ms):
    """Start the ticks `ms` on (a test crosses the 2**30 wrap sooner)."""
    global _ticks_offset_us
    _ticks_offset_us = ms * 1000


def ticks_offset_ms():
    return _ticks_offset_us // 1000


def _check_reset():
    b = _board.active_or_none()
    if b is not None and b.reset_cause is not None:
        raise _board.BoardReset(b.reset_cause)


def ticks_us():
    return (_clock.now_us() + _ticks_offset_us) & _MASK


def ticks_ms():
    return ((_clock.now_us() + _ticks_offset_us) // 1000) & _MASK


ticks_cpu = ticks_us


def _int(x):
    if not isinstance(x, int) or isinstance(x, bool):
        raise TypeError("can't convert %s to int" % type(x).__name__)
    return x


def ticks_diff(ticks1, ticks2):
    # the firmware's most frequent call: plain ints take one test; _HALF and _MASK written
    # as literals (asserted above)
    if type(ticks1) is not int or type(ticks2) is not int:
        _int(ticks1), _int(ticks2)
    return ((ticks1 - ticks2 + 0x20000000) & 0x3FFFFFFF) - 0x20000000


def ticks_add(ticks, delta):
    if not -_HALF <= _int(delta) < _HALF:
        raise OverflowError("ticks interval overflow")
    return (_int(ticks) + delta) & _MASK


def sleep_us(us):
    us = _int(us)
    clock = _clock.get()
    world = _world.current()
    if us <= 0:
        _world.sync()
    elif not clock.realtime:
        world.advance_to(clock.now_us() + us)
    else:
        deadline = clock.now_us() + us
        while True:
            now = clock.now_us()
            world.advance_to(now)
            if now >= deadline:
                break
            clock.wall_wait_until(min(deadline, now + world.step_us))
    _check_reset()


def sleep_ms(ms):
    sleep_us(_int(ms) * 1000)
