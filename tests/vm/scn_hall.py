# Scenario (c): HallCounter.on_edge with an injected ticks_us fed scripted edge times: contact
# bounce (edges < 5 ms apart), an edge exactly at the debounce time, the 2**30 ticks wrap, an
# edge more than half a ticks period after the last, the EDGE_MASK wrap, and the handler run
# under micropython.heap_lock() (a no-op under CPython).
# Runs unchanged in the MicroPython VM and under CPython; prints one JSON line (ints only).
import vclock

import micropython

import fakehw
from motor.hall import EDGE_MASK, HallCounter

MASK = 0x3FFFFFFF  # ticks period 2**30, minus 1
HALF = 0x20000000
T0 = MASK - 29999  # 30 ms before the wrap

now = [T0]


def fake_ticks():
    return now[0]


# offsets from T0 in µs (wrapped to ticks below), each fed to on_edge
SCRIPT = [
    10000,  # accepted: 10 ms after construction
    11000,  # bounce 1 ms after: rejected
    14999,  # 4.999 ms after the accepted edge: rejected
    15000,  # exactly the debounce time: accepted
    15100,  # bounce: rejected
    35000,  # 20 ms later, across the 2**30 wrap (ticks 5000): accepted
    35001,  # bounce 1 µs after: rejected
    39999,  # rejected
    40000,  # accepted
    40000,  # same tick again (d = 0): rejected
    40000 + HALF + 1000,  # more than half a ticks period later (ticks_diff < 0): accepted
    40000 + HALF + 6000,  # accepted, 5 ms after
    40000 + HALF + 6500,  # rejected
]

h = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
rows = []  # per edge: ticks, edges, rejected, interval_us, last_us
for off in SCRIPT:
    now[0] = (T0 + off) & MASK
    h.on_edge(None)
    rows.append([now[0], h.edges, h.rejected, h.interval_us, h.last_us])

# registration on a pin: the bound handler made once, both edges
pin = fakehw.Pin(21, fakehw.Pin.IN, fakehw.Pin.PULL_UP)
h2 = HallCounter(pin, debounce_us=5000, ticks_us=fake_ticks)
registered = [pin.handler is h2._handler, pin.trigger]
now[0] = (now[0] + 7000) & MASK
pin.handler(pin)  # as the IRQ would call it
registered.append(h2.edges)

# the counters wrap at EDGE_MASK
h3 = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
h3.edges = EDGE_MASK
h3.rejected = EDGE_MASK
h3.on_edge(None)  # same tick as construction: rejected, the count wraps to 0
now[0] = (now[0] + 5000) & MASK
h3.on_edge(None)  # accepted, wraps to 0
masked = [h3.edges, h3.rejected]

# Under the heap lock, a fixed number of calls (no loop), inside a function: any allocation
# raises MemoryError, which is caught and the heap unlocked first thing.
h4 = HallCounter(None, debounce_us=5000, ticks_us=fake_ticks)
TIMES = (
    (now[0] + 6000) & MASK,
    (now[0] + 6500) & MASK,
    (now[0] + 12000) & MASK,
    (now[0] + 12001) & MASK,
    MASK,
    3000,
)


def under_lock():
    micropython.heap_lock()
    try:
        now[0] = TIMES[0]
        h4._handler(None)
        now[0] = TIMES[1]
        h4._handler(None)
        now[0] = TIMES[2]
        h4._handler(None)
        now[0] = TIMES[3]
        h4._handler(None)
        now[0] = TIMES[4]
        h4._handler(None)
        now[0] = TIMES[5]
        h4._handler(None)
    except MemoryError:
        micropython.heap_unlock()
        return True
    micropython.heap_unlock()
    return False


locked_alloc = under_lock()

vclock.emit(
    {
        "impl": vclock.IMPL,
        "t0": T0,
        "rows": rows,
        "registered": registered,
        "masked": masked,
        "locked_alloc": locked_alloc,
        "locked": [h4.edges, h4.rejected, h4.interval_us, h4.last_us],
    }
)
