# Hall pulse counter of one actuator: both edges of the hall signal, half a 1.27 mm pitch
# apart (SPEC §2 gives one falling edge per pitch; counting rising edges too halves the step,
# see docs/MOTOR.md "Position").
#
# On the ESP32, Pin.irq handlers are soft (FACTS B1): they run from the scheduler queue,
# between bytecodes, and a full queue drops edges. The handler therefore does integer work
# only and allocates nothing: it debounces, timestamps and counts. Direction, position and
# speed are worked out by the control loop (motor.estimator), which reads the counter
# without disabling interrupts: it keeps its own copy of `edges` and takes the difference,
# and reads the settled level itself (level()): the handler runs late, so a level it read
# could already belong to the next edge.
from machine import Pin
from time import ticks_diff, ticks_us
from micropython import const

EDGE_MASK = const(0xFFFFFF)  # `edges` wraps here, well inside the small-int range
_LONG_AGO_US = const(0x1FFFFFFF)  # an interval beyond ticks_us' half period
_BURST_US = const(150)  # handlers this close ran from a queue, not at their edges
BOTH_EDGES = const(3)  # Pin.IRQ_RISING | Pin.IRQ_FALLING (1 | 2 on the ESP32 port)


class HallCounter:
    """Counts debounced edges of `pin`; `ticks_us` is injectable for tests."""

    def __init__(self, pin, debounce_us=2000, ticks_us=ticks_us):
        self.debounce_us = debounce_us
        self.ticks_us = ticks_us  # the clock of its edges (the control ticks' own)
        self._pin = pin
        self.edges = 0  # accepted edges, modulo EDGE_MASK + 1
        self.last_us = ticks_us()  # time of the last accepted edge
        self.interval_us = 0  # time between the last two accepted edges (0: none yet)
        self.pitch_us = 0  # time across the last three (a whole pitch; 0: not yet)
        self.rejected = 0  # edges ignored as contact bounce
        self.bursts = 0  # ... of them, those handled right after the one before (< 150 µs:
        # queued while the VM was blocked, not bounce: motor/estimator.py _late_edges)
        self._handler = self.on_edge  # bind once: creating a bound method allocates
        if pin is not None:
            pin.irq(handler=self._handler, trigger=Pin.IRQ_RISING | Pin.IRQ_FALLING)

    def on_edge(self, _pin):
        now = self.ticks_us()
        d = ticks_diff(now, self.last_us)
        if 0 <= d < self.debounce_us:  # d < 0: the last edge is older than ticks' half period
            self.rejected = (self.rejected + 1) & EDGE_MASK
            if d < _BURST_US:
                self.bursts = (self.bursts + 1) & EDGE_MASK
            return
        d = d if d >= 0 else _LONG_AGO_US  # after > 9 min: "very slow"
        w = self.interval_us
        self.pitch_us = d + w if 0 < w < _LONG_AGO_US and d < _LONG_AGO_US else 0
        self.interval_us = d
        self.last_us = now
        self.edges = (self.edges + 1) & EDGE_MASK

    def level(self):
        """The hall level now (1 high, 0 low), or None without a pin (tests)."""
        p = self._pin
        return None if p is None else p.value()
