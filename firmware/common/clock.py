# Pacing helpers on MicroPython's wrapping tick counters (never raw +, - or <: FACTS B1).
from time import ticks_add, ticks_diff


class Every:
    """True from due() once per period, on a fixed grid (no drift); skips missed periods."""

    def __init__(self, period_ms, now_ms):
        self.period_ms = period_ms
        self._next = now_ms

    def due(self, now_ms):
        if ticks_diff(now_ms, self._next) < 0:
            return False
        self._next = ticks_add(self._next, self.period_ms)
        if ticks_diff(now_ms, self._next) >= 0:
            self._next = ticks_add(now_ms, self.period_ms)
        return True

    def at(self, next_ms):
        """The next period is due at next_ms (the grid moves there)."""
        self._next = next_ms

    def wait_ms(self, now_ms):
        """Milliseconds until the next period is due (0 when it is due now)."""
        d = ticks_diff(self._next, now_ms)
        return d if d > 0 else 0


class Uptime:
    """Milliseconds since start, monotonic and not wrapping (ticks_ms wraps after 12.4 days)."""

    def __init__(self, now_ms):
        self._last = now_ms
        self.ms = 0

    def update(self, now_ms):
        self.ms += ticks_diff(now_ms, self._last)
        self._last = now_ms
        return self.ms
