"""Puts the emulated MicroPython runtime in place and keeps the world in step with time.

`install()` registers `machine`, `network`, `micropython` and `umqtt.simple` in sys.modules
and adds MicroPython's tick functions to CPython's `time` (which the firmware imports as
`time`); CPython's own `time` functions stay as they are for the host code around it.

The world (actuators, sensors) moves in steps of `step_us`; each step's pin edges fire at
their own time (the clock is held there while the IRQ handlers run), and the boards'
scheduler queues are drained as a VM between bytecodes would, except inside native blocking
calls (host_emulator.native), where the queue fills and overflows as on the board.
"""

import sys
import time as _host_time

from host_emulator import board as _board
from host_emulator import clock as _clock

TICKS_PERIOD = 1 << 30  # ESP32: MICROPY_PY_TIME_TICKS_PERIOD (FACTS B1)
_MASK = TICKS_PERIOD - 1
_HALF = TICKS_PERIOD // 2


class World:
    def __init__(self, step_us=500):
        self.step_us = step_us
        self.devices = []
        self.boards = []
        self.t_us = _clock.now_us()

    def add_device(self, device):
        self.devices.append(device)
        return device

    def add_board(self, b):
        self.boards.append(b)
        return b

    def advance_to(self, t_us, drain=True):
        clock = _clock.get()
        try:
            while self.t_us < t_us:
                t0 = self.t_us
                t1 = min(t0 + self.step_us, t_us)
                events = []
                for d in self.devices:
                    events.extend(d.step(t0, t1))
                if events:
                    events.sort(key=lambda e: e[0])
                    for te, gpio, level in events:
                        clock.hold(te)
                        gpio.drive(level)
                        if drain:
                            gpio.board.scheduler.run()
                clock.hold(t1)
                self.t_us = t1
                for b in self.boards:
                    b.check_watchdog(t1)
                    if drain:
                        b.scheduler.run()
        finally:
            clock.release()


world = World()
_native_depth = 0
_ticks_offset_us = 0


def install(clock=None, step_us=500, ticks_offset_ms=0):
    """Make this process an emulated MicroPython runtime; returns the world."""
    global world, _ticks_offset_us
    _clock.use(clock if clock is not None else _clock.VirtualClock())
    world = World(step_us)
    _ticks_offset_us = ticks_offset_ms * 1000
    from host_emulator import machine, micropython, network
    from host_emulator import umqtt
    from host_emulator.umqtt import simple
    sys.modules["machine"] = machine
    sys.modules["micropython"] = micropython
    sys.modules["network"] = network
    sys.modules["umqtt"] = umqtt
    sys.modules["umqtt.simple"] = simple
    for name in ("ticks_ms", "ticks_us", "ticks_cpu", "ticks_diff", "ticks_add", "sleep_ms",
                 "sleep_us"):
        setattr(_host_time, name, globals()[name])
    return world


def sync():
    """Bring the world up to now (real time moves on its own; virtual time is there)."""
    if _clock.get().realtime:
        world.advance_to(_clock.now_us(), drain=_native_depth == 0)


def begin_native():
    global _native_depth
    sync()
    _native_depth += 1


def end_native():
    global _native_depth
    if _clock.get().realtime:
        world.advance_to(_clock.now_us(), drain=False)
    _native_depth -= 1


def spend_us(us):
    """The time a native blocking call takes (an I2C transfer on the wire): the world moves on
    by `us` without draining the scheduler queue (soft IRQs wait, as in native code). Real
    time: waits only for spans of a millisecond or more (a timeout, a long clock stretch);
    shorter ones are lost in the host's own overhead."""
    if us <= 0:
        return
    clock = _clock.get()
    if clock.realtime:
        if us >= 1000:
            clock.wall_wait_until(clock.now_us() + us)
        world.advance_to(clock.now_us(), drain=False)
        return
    target = clock.now_us() + int(us)
    world.advance_to(target, drain=False)
    if clock.now_us() < target:  # a world that was not installed on this clock
        clock.advance_to(target)


def _check_reset():
    b = _board._current
    if b is not None and b.reset_cause is not None:
        raise _board.BoardReset(b.reset_cause)


# -- MicroPython's time functions --------------------------------------------------------------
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
    if type(ticks1) is not int or type(ticks2) is not int:  # fast path: plain ints
        _int(ticks1), _int(ticks2)
    return ((ticks1 - ticks2 + _HALF) & _MASK) - _HALF


def ticks_add(ticks, delta):
    if not -_HALF <= _int(delta) < _HALF:
        raise OverflowError("ticks interval overflow")
    return (_int(ticks) + delta) & _MASK


def sleep_us(us):
    us = _int(us)
    clock = _clock.get()
    if us <= 0:
        sync()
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
