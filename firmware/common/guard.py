# A dead man's switch for the control loop (SPEC §9.3: if the loop is held anyway, the drives
# are commanded to standstill within 50 ms), on a machine.Timer.
#
# ESP32 Timer callbacks are soft (FACTS B1): they run between bytecodes and inside sleeps,
# not while the VM is in a blocking native call. So the guard catches a loop held in Python
# code (a slow handler, a long garbage collection, a bug that loops); it cannot interrupt a
# blocking socket call, which is why the link makes none while the drives may move
# (common/link.py), and why before_block() pauses it after commanding standstill itself. The
# watchdog (machine.WDT) remains the last layer. A callback that itself comes late (more
# than two periods after the last) shows the VM was held, not the loop in Python code (a
# native call, a garbage collection; in the emulator also the host): that hold is over by
# then, so the guard measures the loop afresh from that moment instead of tripping.
from time import ticks_diff, ticks_ms

LIMIT_MS = 35  # a loop pass older than this is a held loop (a pass is <= 10 ms + its work)
PERIOD_MS = 10  # the timer's period: standstill within LIMIT_MS + PERIOD_MS of the last pass


class LoopGuard:
    """feed() on every pass of the loop; if none came for `limit_ms`, the timer calls
    `standstill()` once and `held_ms` says for how long the loop had been held then."""

    def __init__(self, timer, standstill, limit_ms=LIMIT_MS, period_ms=PERIOD_MS):
        self._standstill = standstill
        self.limit_ms = limit_ms
        self.period_ms = period_ms
        self._fed_ms = ticks_ms()
        self._checked_ms = self._fed_ms
        self._paused = False
        self.late = 0  # callbacks that came late (the VM was held): not trips
        self.held_ms = 0  # > 0: tripped, not yet taken by the loop
        self.trips = 0
        self._timer = timer
        timer.init(mode=timer.PERIODIC, period=period_ms, callback=self._check)

    def feed(self, now_ms):
        self._fed_ms = now_ms
        self._paused = False

    def pause(self):
        """Until the next feed(): the caller has put the drives to standstill itself and is
        about to block (the link's connect)."""
        self._paused = True

    def take(self):
        """How long the loop was held when the guard tripped (0: it did not); clears it."""
        held, self.held_ms = self.held_ms, 0
        return held

    def _check(self, timer):
        now = ticks_ms()
        late = ticks_diff(now, self._checked_ms) > 2 * self.period_ms
        self._checked_ms = now
        if late:
            self.late += 1
            self._fed_ms = now
            return
        if self._paused or self.held_ms:
            return
        held = ticks_diff(now, self._fed_ms)
        if held > self.limit_ms:
            self.held_ms = held
            self.trips += 1
            self._standstill()

    def stop(self):
        self._timer.deinit()
