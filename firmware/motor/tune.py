# TUNE (SPEC §3): a speed step, its response recorded from the hall edges, and the dead time
# Tu, rise time Tg and gain Ks of Ziegler–Nichols' second method read off it.
#
# Recording happens in the control loop, into preallocated arrays: one (time, position) pair
# per tick in which the count moved. The analysis afterwards may allocate; it runs once.
#
# The hall sensor sees the step only as edge times, 1.27 mm apart. The average speed between
# two edges is exact, and is attributed to the middle of the interval. The ESCON in speed mode
# answers a step like a first-order lag with dead time, v(t) = V·(1 − exp(−(t − Tu)/Tg)), whose
# inflection tangent meets 0 at Tu and V at Tu + Tg. ln(1 − v/V) is a straight line in t over
# the rise; its least-squares fit gives Tg (−1/slope) and Tu (where it crosses 0). A tangent
# drawn through the steepest pair of samples instead would overestimate Tg severalfold,
# because the first-order response is steepest at its very start, between edges.
import math
from array import array
from time import ticks_diff


class StepResponse:
    def __init__(self, size=200):
        self.t_us = array("i", [0] * size)
        self.count = array("i", [0] * size)
        self.n = 0
        self._t0 = 0
        self._last = 0

    def start(self, now_us, count):
        self.n = 0
        self._t0 = now_us
        self._last = count

    def record(self, edge_us, count):
        """Called each tick; keeps the pair when the position moved and there is room."""
        if count != self._last and self.n < len(self.t_us):
            self.t_us[self.n] = ticks_diff(edge_us, self._t0)
            self.count[self.n] = count
            self.n += 1
            self._last = count

    def full(self):
        return self.n >= len(self.t_us)


def analyse(t_us, count, n, command, pulse_m=0.00127):
    """Step response -> {"Tu", "Tg" (s), "Ks" (m/s per unit command), "v_final" (m/s)}.

    `command` is the step height as a fraction of full speed (0 < command <= 1).
    Raises ValueError when the record cannot carry the fit.
    """
    tm = []
    v = []
    for k in range(1, n):
        dt = (t_us[k] - t_us[k - 1]) / 1e6
        if dt > 0:
            tm.append((t_us[k] + t_us[k - 1]) / 2e6)
            v.append((count[k] - count[k - 1]) * pulse_m / dt)
    if len(v) < 8:
        raise ValueError("too few hall edges (%d) for a step response" % len(v))
    tail = v[-(len(v) // 4) :]
    v_final = sum(tail) / len(tail)
    xs = []
    ys = []
    for k in range(len(v)):
        r = v[k] / v_final
        if r >= 0.9:
            break  # the rise ends here; the plateau's ripple would only add noise
        if r >= 0.1:
            xs.append(tm[k])
            ys.append(math.log(1 - r))
    if len(xs) < 2:
        raise ValueError("the rise is faster than the hall edges can resolve")
    mx = sum(xs) / len(xs)
    my = sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    sxy = sum((xs[k] - mx) * (ys[k] - my) for k in range(len(xs)))
    if sxx <= 0 or sxy >= 0:
        raise ValueError("no rise in the step response")
    slope = sxy / sxx
    tg = -1 / slope
    tu = mx - my / slope  # ln(1 - v/V) = 0 there
    return {"Tu": tu if tu > 0 else 0.0, "Tg": tg, "Ks": v_final / command, "v_final": v_final}
