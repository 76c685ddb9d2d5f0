# How fast one ESCON follows its command (its first-order lag), learned from the hall edges:
# the lag decides where a leg turns, and near a turn the edges carry no direction (the
# estimator signs them by the model: motor/estimator.py). A model that turns 20 ms late puts
# the turn 0.3 · v · 20 ms away from the truth; at 72 mm/s that is most of a half pitch, and an
# edge counted the wrong way is a pulse lost for good.
#
# Three shadow models run beside the estimator's, with the lag learned so far, a shorter and a
# longer one (LAG · 13/16, · 1, · 19/16), on the same command and the same learned speeds. At
# every edge whose direction is sure, each shadow's travel since the last edge is compared
# with the boundaries crossed (squared, as the estimator's `off`); over 16 such edges, if a
# shorter or longer shadow missed clearly less than the middle one, the lag moves to its lag;
# if the middle one was best, the lag moves 1/16 towards the better of the others (a pattern
# search: a few windows to find a lag twice board.json's, then fine steps). A shadow with
# the true lag and the true speeds reproduces the motion, so the lag settles where it is (the
# hall's duty adds the same error to every shadow). In steady motion all shadows miss alike:
# nothing is decided. Edges in a turn are not scored: their direction is what is in doubt;
# nor are edges of a direction whose speed is not learned yet (a speed far off would pass
# for a lag).
#
# Ints only, no allocation per tick (motor.units; products stay below 2**30).
from time import ticks_diff
from micropython import const

from motor.units import SPEED_US_PER_MP

_SHORT = const(13)  # the shadows' lags, in 1/16 of the estimator's
_LONG = const(19)
_WINDOW = const(16)  # scored edges per decision
_STEP = const(16)  # a fine step: 1/this of the lag
_OFF_MAX = const(1500)  # a shadow's miss is capped here (milli-pulses): squares stay small
_CLEAR = const(7)  # a decision needs one shadow's misses below 7/8 of the other's ...
_SIGNIFICANT = const(2000)  # ... and this far below (steady motion: both miss alike)


def alpha(a1, dt_ms):
    """1 - exp(-dt / lag) in 2**-15 from a1 = 1 - exp(-1 ms / lag) (2**-15): (1 - a1)**dt by
    squaring, 15-bit ints (< 2**30)."""
    b = 32768 - a1
    r = 32768
    k = dt_ms
    while k:
        if k & 1:
            r = r * b >> 15
        b = b * b >> 15
        k >>= 1
    return 32768 - r


def a1_of(lag16):
    """1 - exp(-1 ms / lag) in 2**-15 for a lag in 1/16 ms, by its Padé approximant
    2 / (2 lag + 1): within 1e-5 of it for lags of 10 ms and more."""
    return 1048576 // (2 * lag16 + 16)


def _better(a, b):
    """Misses a clearly below misses b."""
    return a * 8 < b * _CLEAR and a + _SIGNIFICANT < b


class _Shadow:
    def __init__(self):
        self.a1 = 0
        self.v4 = 0  # modelled speed, 1/4 speed units (motor/estimator.py)
        self.moved = 0  # modelled travel since the last edge, milli-pulses
        self.misses = 0  # sum of squared misses over the window
        self._dt = 0
        self._alpha = 0

    def tick(self, target4, dt_ms):
        if dt_ms != self._dt:
            self._dt = dt_ms
            self._alpha = alpha(self.a1, dt_ms)
        v0 = self.v4
        v1 = v0 + (((target4 - v0) * self._alpha + 16384) >> 15)
        self.v4 = v1
        self.moved += (v0 + v1) * dt_ms * 125 // SPEED_US_PER_MP

    def edge(self, crossed_mp, since_us, score):
        after = self.v4 * (since_us >> 2) // SPEED_US_PER_MP  # travel since the edge
        if score:
            off = self.moved - after - crossed_mp
            off = _OFF_MAX if off > _OFF_MAX else (-_OFF_MAX if off < -_OFF_MAX else off)
            self.misses += off * off >> 4
        self.moved = after


class LagLearner:
    """The lag of one ESCON, in 1/16 ms (`lag16`), learned from `lag16` (board.json's lag_ms
    or what was learned before) within lo16 … hi16."""

    def __init__(self, lag16, lo16, hi16):
        self.lo16 = lo16
        self.hi16 = hi16
        self.short = _Shadow()
        self.mid = _Shadow()
        self.long = _Shadow()
        self.decisions = 0  # decisions taken since boot (0: the lag is board.json's)
        self._scored = 0
        self._fresh = True  # no edge yet since the travel was last known
        self.set(lag16)

    def set(self, lag16):
        lag16 = self.lo16 if lag16 < self.lo16 else (self.hi16 if lag16 > self.hi16 else lag16)
        self.lag16 = lag16
        self.short.a1 = a1_of(lag16 * _SHORT >> 4)
        self.mid.a1 = a1_of(lag16)
        self.long.a1 = a1_of(lag16 * _LONG >> 4)
        self.short._dt = self.mid._dt = self.long._dt = 0  # alpha anew
        self._new_window()

    def _new_window(self):
        self._scored = 0
        self.short.misses = self.mid.misses = self.long.misses = 0

    def tick(self, target4, dt_ms):
        """A control tick of dt_ms in which the modelled speed's target was target4 (1/4
        speed units)."""
        self.short.tick(target4, dt_ms)
        self.mid.tick(target4, dt_ms)
        self.long.tick(target4, dt_ms)

    def edge(self, crossed_mp, since_us, sure):
        """Edges in this tick crossed `crossed_mp` (signed, milli-pulses, since the last
        edge), the last since_us ago; sure: their direction is certain. Returns the new lag
        (1/16 ms) when it moved, else 0."""
        s = self.short
        m = self.mid
        g = self.long
        score = sure and not self._fresh
        self._fresh = False
        s.edge(crossed_mp, since_us, score)
        m.edge(crossed_mp, since_us, score)
        g.edge(crossed_mp, since_us, score)
        if not score:
            return 0
        self._scored += 1
        if self._scored < _WINDOW:
            return 0
        lag16 = self.lag16
        if _better(s.misses, m.misses) and s.misses <= g.misses:
            lag16 = lag16 * _SHORT >> 4
        elif _better(g.misses, m.misses):
            lag16 = lag16 * _LONG >> 4
        elif _better(s.misses, g.misses):
            lag16 -= lag16 // _STEP
        elif _better(g.misses, s.misses):
            lag16 += lag16 // _STEP
        else:
            self._new_window()
            return 0
        self.decisions += 1
        self.set(lag16)
        return self.lag16

    def forget(self):
        """A correction or a re-zero: the travel to the next edge is unknown (where the leg
        is inside its half pitch): that edge is not scored."""
        self.short.moved = self.mid.moved = self.long.moved = 0
        self._fresh = True


_PROBE_SETTLE_US = const(300000)  # the lag's transient is over (5 lags of 60 ms)
_PROBE_SPAN = const(8)  # edges (four whole pitches) timed for the steady speed
_PROBE_QUIET_US = const(500000)  # no edge this long: the leg stopped (an end stop): no probe
_PROBE_AGREE = const(200)  # the two spans' times agree within 1/200 (a jitter-free speed)
_PROBE_MAX = const(400)  # edges: beyond this the products below could leave the small ints


class StartProbe:
    """The lag measured from a start from rest at one constant command (homing's retract,
    parking's first stretch), independent of the speed the board believes: the first edge
    comes at t1 after the command (t0), the leg is then at some boundary; a whole number of
    pitches later, once the lag's transient is over, the edges K1 … K2 give the steady speed v.
    For a first-order lag L the travel from t1 to tK1 is v · (tK1 - t1 - L · (e^(-t1/L) -
    e^(-tK1/L))) (t from t0); it is (K1 - 1) half pitches (whole pitches: the hall's duty
    cancels), so L · (e^(-t1/L) - e^(-tK1/L)) = tK1 - t1 - (K1 - 1) · h / v, which grows with
    L: bisection. Ints only; done once per start, at an edge."""

    def __init__(self):
        self.phase = 0  # 0 idle, 1 the first edge, 2 settling, 3 and 4 timing the speed
        self._cmd = 0
        self._t0 = 0
        self._t1 = 0
        self._k1 = 0
        self._tk1 = 0
        self._k2 = 0
        self._tk2 = 0
        self._t3 = 0
        self._edges = 0
        self._last_us = 0

    def tick(self, command, was_command, at_rest, since_us, n, last_us):
        """A control tick: `command` was held since the tick before, at since_us (`was_command`
        before that); n edges came, the last at last_us. Returns the lag in 1/16 ms when
        measured, else 0."""
        if self.phase == 0:
            if command and not was_command and at_rest:
                self.phase = 1
                self._cmd = command
                self._t0 = self._last_us = since_us
                self._edges = 0
            return 0
        if command != self._cmd:
            self.phase = 0
            return 0
        if not n:
            if ticks_diff(since_us, self._last_us) > _PROBE_QUIET_US:
                self.phase = 0
            return 0
        self._last_us = last_us
        e = self._edges + n
        self._edges = e
        if e > _PROBE_MAX:
            self.phase = 0
        elif self.phase == 1:
            if n == 1:  # its time is the last edge's
                self._t1 = last_us
                self._t3 = 0
                self.phase = 2
            else:
                self.phase = 0
        elif self.phase == 2:
            if e == 3 and n == 1:
                self._t3 = last_us  # a second anchor, a pitch later
            if ticks_diff(last_us, self._t0) >= _PROBE_SETTLE_US and not (e - 1) & 1:
                self._k1 = e
                self._tk1 = last_us
                self.phase = 3
        elif self.phase == 3:
            if e - self._k1 >= _PROBE_SPAN and not (e - self._k1) & 1:
                self._k2 = e
                self._tk2 = last_us
                self.phase = 4
        elif e - self._k2 >= e - self._k1 - (e - self._k2) and not (e - self._k2) & 1:
            # two spans K1 … K2 … K3 of equal edges: their times agree unless an edge's
            # handler ran late (a soft IRQ waits out a blocking call): then start over later
            t1 = ticks_diff(self._tk2, self._tk1)
            t2 = ticks_diff(last_us, self._tk2)
            d = t1 - t2 if t1 > t2 else t2 - t1
            if d * _PROBE_AGREE <= t1:
                self.phase = 0
                return self._solve(self._k2, self._tk2)
            self._k1 = self._k2
            self._tk1 = self._tk2
            self._k2 = e
            self._tk2 = last_us
        return 0

    def _solve(self, k2, tk2):
        """The lag from the first edge and, where it was timed, from the third (an edge's
        handler can only run late, and a late anchor makes the lag look shorter: the longer
        of the two)."""
        lag16 = self._anchored(1, self._t1, k2, tk2)
        if self._t3:
            lag3 = self._anchored(3, self._t3, k2, tk2)
            if lag3 > lag16:
                lag16 = lag3
        return lag16

    def _anchored(self, j, tj, k2, tk2):
        # times in 0.1 ms; the travel from edge j to K1 at the steady speed, in 0.1 ms
        t = ticks_diff(tk2, self._tk1) // 100
        span = ticks_diff(self._tk1, tj) // 100
        if t <= 0 or span <= 0 or span > 30000:
            return 0
        d = span - (self._k1 - j) * t // (k2 - self._k1)  # L · (e^(-tj/L) - e^(-tK1/L))
        t1 = (ticks_diff(tj, self._t0) + 500) // 1000  # ms
        tk1 = (ticks_diff(self._tk1, self._t0) + 500) // 1000
        lo = 16  # 1/16 ms
        hi = 4800
        if d <= _transient(lo, t1, tk1):
            return lo
        if d >= _transient(hi, t1, tk1):
            return hi
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if _transient(mid, t1, tk1) < d:
                lo = mid
            else:
                hi = mid
        return hi


def _transient(lag16, t1_ms, tk1_ms):
    """L · (e^(-t1/L) - e^(-tK1/L)) in 0.1 ms, for a lag of lag16 / 16 ms."""
    a1 = a1_of(lag16)
    e = alpha(a1, tk1_ms) - alpha(a1, t1_ms)  # (e^(-t1/L) - e^(-tK1/L)) · 2**15
    return (lag16 * 10 >> 4) * e >> 15
