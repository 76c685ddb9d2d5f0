"""The emulator's one clock: virtual (deterministic, as fast as the host can go) or real time.

Everything in the emulator reads time through this module, in whole microseconds since the
emulator started (never wrapping; `time.ticks_*` wrap it to MicroPython's 2**30 period).

- `VirtualClock`: time moves only when the world is advanced (`advance_to`), so a run is
  repeatable to the microsecond and as fast as the host can compute.
- `RealClock`: time is the host's monotonic clock. While the world catches up with it
  (firing hall edges that happened in the meantime), `hold(t)` pins the reading to the
  event's time, so an interrupt handler reads the time of its own edge, as on the board.
"""

import time as _host_time


class VirtualClock:
    realtime = False

    def __init__(self, start_us=0):
        self._t = int(start_us)

    def now_us(self):
        return self._t

    def advance_to(self, t_us):
        if t_us < self._t:
            raise ValueError("virtual time cannot go back (%d < %d)" % (t_us, self._t))
        self._t = int(t_us)

    hold = advance_to  # (the same method: the world holds the clock at every step and edge)

    def release(self):
        pass

    def wall_wait_until(self, t_us):
        """Nothing to wait for: virtual time jumps."""


class RealClock:
    realtime = True

    def __init__(self, epoch_ns=None):
        """epoch_ns: time 0 as a time.monotonic_ns() reading (the default: now). Processes
        given the same epoch read the same emulator time (CLOCK_MONOTONIC is system-wide)."""
        self._t0 = _host_time.monotonic_ns() if epoch_ns is None else int(epoch_ns)
        self._held = None

    def _real_us(self):
        return (_host_time.monotonic_ns() - self._t0) // 1000

    def now_us(self):
        return self._real_us() if self._held is None else self._held

    def hold(self, t_us):
        self._held = int(t_us)

    def release(self):
        self._held = None

    def wall_wait_until(self, t_us):
        delay = t_us - self._real_us()
        if delay > 0:
            _host_time.sleep(delay / 1e6)


_clock = VirtualClock()


def get():
    return _clock


def use(clock):
    """Make `clock` the emulator's clock; returns it."""
    global _clock, now_us
    _clock = clock
    now_us = clock.now_us  # the current clock's own method: one call where it is read
    return clock


# now_us(): the current clock's reading, µs; the clock's own bound method (use() rebinds it),
# so a reading is one call
now_us = _clock.now_us
