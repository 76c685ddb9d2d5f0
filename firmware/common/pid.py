# PID controller of thesis eq. 4.1, in integer arithmetic.
#
#   y_k = Kp·e_k + Ki·Ta·Σe_i + (Kd/Ta)·(e_k − e_{k−1})
#
# The gains are floats in the loop's own units and change rarely (set()); update() works on
# small ints only. So a control step allocates nothing on the heap (floats are boxed on the
# ESP32 port), and it gives bit-identical results on the ESP32, in the MicroPython VM and under
# CPython. Each gain is stored as an integer multiple of 2**-q, with q chosen so that the
# output range y_max·2**q stays below 2**27. The integral is clamped inside that range, and
# the P and D inputs are clamped so that their terms stay within ±2**28 (twice the range or
# more, where the output saturates anyway unless P and D cancel): the sum stays a small int
# (< 2**30) on a 32-bit port.
from micropython import const

_RANGE_BITS = const(27)
_TERM_MAX = const(0x10000000)  # 2**28


def _bits(n):
    b = 0
    while n:
        n >>= 1
        b += 1
    return b


class PID:
    """One loop of the cascade; `e` and `y` are ints in the loop's units.

    p, i, d   gains of eq. 4.1 (output units per input unit; i per second, d in seconds)
    ta_ms     sample time Ta
    y_max     output clamp ±y_max
    i_clamp   integral term clamp ±i_clamp (output units), applied when antiwindup is set;
              without it the integral is still bounded by ±y_max
    dead_band |e| <= dead_band counts as 0
    """

    def __init__(
        self, y_max, ta_ms=10, p=0.0, i=0.0, d=0.0, i_clamp=0.0, antiwindup=True, dead_band=0
    ):
        self.y_max = int(y_max)
        self._q = _RANGE_BITS - _bits(self.y_max)
        self.dead_band = int(dead_band)
        self.ta_ms = ta_ms
        self.p = self.i = self.d = self.i_clamp = 0.0
        self.antiwindup = True
        self.set(p=p, i=i, d=d, i_clamp=i_clamp, antiwindup=antiwindup)
        self.reset()

    def set(self, p=None, i=None, d=None, i_clamp=None, antiwindup=None, ta_ms=None):
        """Change any gain; None keeps it. Gains must be finite and >= 0 (checked by callers)."""
        if p is not None:
            self.p = float(p)
        if i is not None:
            self.i = float(i)
        if d is not None:
            self.d = float(d)
        if i_clamp is not None:
            self.i_clamp = float(i_clamp)
        if antiwindup is not None:
            self.antiwindup = bool(antiwindup)
        if ta_ms is not None:
            self.ta_ms = ta_ms
        one = 1 << self._q
        ta = self.ta_ms / 1000
        self._kp = int(self.p * one + 0.5)
        self._ki = int(self.i * ta * one + 0.5)
        self._kd = int(self.d / ta * one + 0.5)
        full = self.y_max << self._q
        lim = int(self.i_clamp * one + 0.5) if self.antiwindup else full
        self._i_lim = lim if lim < full else full
        # Input clamps that keep each product within ±2**28 (at least 1: a gain that large
        # still saturates the output, at the price of a big int).
        self._ep_max = max(1, _TERM_MAX // self._kp) if self._kp else 0
        self._ei_max = max(1, _TERM_MAX // self._ki) if self._ki else 0
        self._ed_max = max(1, _TERM_MAX // self._kd) if self._kd else 0

    def reset(self):
        """Forget the integral and the last error (bumpless restart from y = 0)."""
        self._acc = 0
        self._e_prev = 0
        self.e = 0
        self.y = 0

    def update(self, e):
        # each clamp to ±lim written out (two loops per leg and tick: no calls)
        if -self.dead_band <= e <= self.dead_band:
            e = 0
        lim = self._ei_max
        acc = self._acc + self._ki * (lim if e > lim else (-lim if e < -lim else e))
        lim = self._i_lim
        acc = lim if acc > lim else (-lim if acc < -lim else acc)
        self._acc = acc
        lim = self._ep_max
        s = self._kp * (lim if e > lim else (-lim if e < -lim else e)) + acc
        de = e - self._e_prev
        lim = self._ed_max
        s += self._kd * (lim if de > lim else (-lim if de < -lim else de))
        self._e_prev = e
        self.e = e
        q = self._q
        lim = self.y_max
        y = (s + (1 << (q - 1))) >> q
        y = lim if y > lim else (-lim if y < -lim else y)
        self.y = y
        return y

    def i_term(self):
        """The integral term, in output units, rounded (an int: no allocation)."""
        q = self._q
        return (self._acc + (1 << (q - 1))) >> q

    def integral(self):
        """The integral term, in output units (for telemetry)."""
        return self._acc / (1 << self._q)
