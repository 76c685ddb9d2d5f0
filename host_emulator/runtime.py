"""Puts the emulated MicroPython runtime in place in this process, and takes it away again.

`install()` registers the stand-ins `machine`, `network`, `micropython` and `umqtt.simple` in
sys.modules (so the firmware's `import machine` finds them, as the board's frozen modules),
adds MicroPython's tick and sleep functions (host_emulator.mptime) to CPython's `time`, which
the firmware imports as `time` (CPython's own `time` functions stay as they are for the host
code around it), and makes a fresh world (host_emulator.world) on the given clock current.
`uninstall()` puts back what was there before the first install (tests/conftest.py does so
after each test).

This is the emulator's top: nothing in host_emulator imports it but the entry points (run,
lockstep, the serial board).
"""

import contextlib
import sys
import time as _host_time

from host_emulator import clock as _clock
from host_emulator import machine, micropython, mptime, network, umqtt
from host_emulator import world as _world
from host_emulator.umqtt import simple

MODULES = {
    "machine": machine,
    "micropython": micropython,
    "network": network,
    "umqtt": umqtt,
    "umqtt.simple": simple,
}
_MISSING = object()
_before = None  # the state before the first install()


def snapshot():
    """What install() changes, as it is now (restore() puts it back)."""
    return (
        {name: sys.modules.get(name, _MISSING) for name in MODULES},
        {name: getattr(_host_time, name, _MISSING) for name in mptime.NAMES},
        _clock.get(),
        _world.current(),
        mptime.ticks_offset_ms(),
    )


def restore(state):
    modules, time_functions, clock, world, ticks_offset_ms = state
    for name, module in modules.items():
        if module is _MISSING:
            sys.modules.pop(name, None)
        else:
            sys.modules[name] = module
    for name, function in time_functions.items():
        if function is not _MISSING:
            setattr(_host_time, name, function)
        elif hasattr(_host_time, name):
            delattr(_host_time, name)
    _clock.use(clock)
    _world.use(world)
    mptime.set_ticks_offset_ms(ticks_offset_ms)


def install(clock=None, step_us=500, ticks_offset_ms=0):
    """Make this process an emulated MicroPython runtime; returns the (new, current) world."""
    global _before
    if _before is None:
        _before = snapshot()
    _clock.use(clock if clock is not None else _clock.VirtualClock())
    world = _world.World(step_us)
    _world.use(world)
    mptime.set_ticks_offset_ms(ticks_offset_ms)
    sys.modules.update(MODULES)
    for name in mptime.NAMES:
        setattr(_host_time, name, getattr(mptime, name))
    return world


@contextlib.contextmanager
def installed(clock=None, step_us=500, ticks_offset_ms=0):
    """install() for the `with` block (a test module importing the firmware), undone after."""
    before = snapshot()
    try:
        yield install(clock, step_us, ticks_offset_ms)
    finally:
        restore(before)


def uninstall():
    """Undo install(): sys.modules, CPython's time, the clock and the world as before it."""
    global _before
    if _before is not None:
        restore(_before)
        _before = None
