# VM-only stand-in for MicroPython's `time` (tests/vm/vclock.py puts this folder first on
# sys.path): virtual ticks that move only by advance_us(), with the ESP32's 2**30 tick period.
# Same readings as host_emulator.runtime's ticks_* over a VirtualClock, so scenarios give the
# same results in both. Small ints only (no intermediate reaches 2**30), so calling any of these
# allocates nothing: they may run under micropython.heap_lock(), as the builtins can.

_MASK = 0x3FFFFFFF  # TICKS_PERIOD - 1; 2**30 itself is no small int on a 32-bit port
_HALF = 0x20000000

_us = 0  # ticks_us()
_ms = 0  # ticks_ms()
_frac = 0  # microseconds past the current millisecond


def start(offset_ms):
    """Set the ticks as host_emulator.runtime.install(ticks_offset_ms=offset_ms) does."""
    global _us, _ms, _frac
    _ms = offset_ms & _MASK
    _us = (offset_ms * 1000) & _MASK
    _frac = 0


def _add(t, d):
    # (t + d) & _MASK for 0 <= t <= _MASK and 0 <= d < _HALF, never past the small-int range
    return t - (_MASK - d) - 1 if t > _MASK - d else t + d


def advance_us(n):
    global _us, _ms, _frac
    while n > 0:
        d = n if n < _HALF else _HALF - 1
        n -= d
        _us = _add(_us, d)
        f = _frac + d
        _ms = _add(_ms, f // 1000)
        _frac = f % 1000


def ticks_us():
    return _us


def ticks_ms():
    return _ms


ticks_cpu = ticks_us


def ticks_diff(ticks1, ticks2):
    d = (ticks1 - ticks2) & _MASK
    return d - _MASK - 1 if d >= _HALF else d


def ticks_add(ticks, delta):
    if not -_HALF <= delta < _HALF:
        raise OverflowError("ticks interval overflow")
    if delta >= 0 and ticks > _MASK - delta:
        return ticks - (_MASK - delta) - 1
    return (ticks + delta) & _MASK


def sleep_us(us):
    if us > 0:
        advance_us(us)


def sleep_ms(ms):
    if ms > 0:
        advance_us(ms * 1000)
