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
from array import array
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
_PROBE_SPAN = const(8)  # edges (four whole pitches) per span
_PROBE_QUIET_US = const(500000)  # no edge this long: the leg stopped (an end stop): no probe
_PROBE_AGREE = const(200)  # the two spans' rates agree within 1/200 (no late edge in them)
_PROBE_MAX = const(100)  # edges: beyond this the products below could leave the small ints
_PROBE_MIN = const(2000)  # |command| of at least 20 %: off the ESCON's standstill band
# the lags tried: 10 ms · 1.25**k, k = 0 … 11 (1/16 ms)
_CANDIDATES = (160, 200, 250, 312, 390, 488, 610, 763, 954, 1192, 1490, 1863)
_N = const(12)


class StartProbe:
    """The lag measured from a start from rest (homing's retract, the park move, the first
    move of a drive), independent of the speed the board believes and of how the command
    varies: beside the estimator, the command is lagged by each of twelve candidate lags
    (10 … 116 ms) and integrated, from the moment it leaves zero. The first edge comes at
    t1: the leg is then at a boundary, where in the half it started is unknown. Once the
    lag's transient is over (300 ms), edges K1 < K2 < K3 follow, K1 - 1 and the spans
    K2 - K1 = K3 - K2 whole pitches (the hall's duty cancels). The travel is the speed times
    the lagged command's integral, so for the true lag A / (K1 - 1) = B / (K2 - K1), A and B
    the integrals over t1 … tK1 and tK1 … tK2: the candidate where A / (K1 - 1) - B / (K2 -
    K1) changes sign, interpolated. Spans K1 … K2 and K2 … K3 must agree (a soft IRQ that ran
    late would stretch one of them); the third edge is a second anchor (a late handler makes
    the lag look shorter: the longer result counts). Ints only, nothing allocated per tick
    (the arrays are made once); the command must keep its sign and at least 20 %."""

    def __init__(self):
        self.phase = 0  # 0 idle, 1 the first edge, 2 settling, 3 K2, 4 K3
        self._a1 = array("i", [a1_of(c) for c in _CANDIDATES])
        self._alpha = array("i", [0] * _N)
        self._u = array("i", [0] * _N)  # the command lagged by each candidate
        self._i = array("i", [0] * _N)  # its integral since the start (command · ms / 16)
        self._u0 = array("i", [0] * _N)  # ... both at the tick's start
        self._i0 = array("i", [0] * _N)
        self._at1 = array("i", [0] * _N)  # ... at the first edge
        self._at3 = array("i", [0] * _N)  # ... at the third
        self._atk1 = array("i", [0] * _N)  # ... at K1
        self._atk2 = array("i", [0] * _N)  # ... at K2
        self._dt = 0
        self._c = 0
        self._t1 = 0
        self.from_t1 = 0
        self._sign = 0
        self._edges = 0
        self._has3 = False
        self._k1 = 0
        self._k2 = 0
        self._tk1 = 0
        self._tk2 = 0
        self._last_us = 0

    def tick(self, command, was_command, at_rest, since_us, now_us, n, last_us):
        """A control tick from since_us to now_us in which `command` was held (`was_command`
        before it); n edges came, the last at last_us. Returns the lag in 1/16 ms when
        measured, else 0."""
        if self.phase == 0:
            if not (command and not was_command and at_rest):
                return 0
            self.phase = 1
            self._sign = 1 if command > 0 else -1
            self._edges = 0
            self._last_us = since_us
            k = 0
            while k < _N:
                self._u[k] = 0
                self._i[k] = 0
                k += 1
        c = command if self._sign > 0 else -command
        if c < _PROBE_MIN:
            self.phase = 0
            return 0
        dt = (ticks_diff(now_us, since_us) + 500) // 1000
        if dt < 1 or dt > 200:
            self.phase = 0
            return 0
        self._c = c
        self._integrate(c, dt)
        if not n:
            if ticks_diff(now_us, self._last_us) > _PROBE_QUIET_US:
                self.phase = 0
            return 0
        self._last_us = last_us
        into = dt * 1000 - ticks_diff(now_us, last_us)  # µs into the tick: the edge
        into = 0 if into < 0 else into
        e = self._edges + n
        self._edges = e
        if e > _PROBE_MAX:
            self.phase = 0
        elif self.phase == 1:
            if n == 1:  # its time is the last edge's
                self._snap(self._at1, into)
                self._t1 = last_us
                self._has3 = False
                self.phase = 2
            else:
                self.phase = 0
        elif self.phase == 2:
            if e == 3 and n == 1:
                self._snap(self._at3, into)
                self._has3 = True
            if ticks_diff(last_us, self._t1) >= _PROBE_SETTLE_US and not (e - 1) & 1:
                self._k1 = e
                self._tk1 = last_us
                self._snap(self._atk1, into)
                self.phase = 3
        elif self.phase == 3:
            if e - self._k1 >= _PROBE_SPAN and not (e - self._k1) & 1:
                self._k2 = e
                self._tk2 = last_us
                self._snap(self._atk2, into)
                self.phase = 4
        elif e - self._k2 >= self._k2 - self._k1 and not (e - self._k2) & 1:
            t1 = ticks_diff(self._tk2, self._tk1) * (e - self._k2)
            t2 = ticks_diff(last_us, self._tk2) * (self._k2 - self._k1)
            d = t1 - t2 if t1 > t2 else t2 - t1
            if d * _PROBE_AGREE <= t1:  # (µs · edges: below 2**30 for spans < 10 s)
                self.phase = 0
                lag16 = self._solve(self._at1, 1)
                self.from_t1 = self._t1  # the measurement's first edge
                if self._has3:
                    lag3 = self._solve(self._at3, 3)
                    if lag3 > lag16:
                        lag16 = lag3
                return lag16
            # an edge of them came late: the spans move on
            self._k1 = self._k2
            self._tk1 = self._tk2
            self._k2 = e
            self._tk2 = last_us
            k = 0
            while k < _N:
                self._atk1[k] = self._atk2[k]
                k += 1
            self._snap(self._atk2, into)
        return 0

    def _integrate(self, c, dt):
        if dt != self._dt:
            self._dt = dt
            k = 0
            while k < _N:
                self._alpha[k] = alpha(self._a1[k], dt)
                k += 1
        u = self._u
        i = self._i
        a = self._alpha
        k = 0
        while k < _N:
            u0 = u[k]
            self._u0[k] = u0
            self._i0[k] = i[k]
            d = ((c - u0) * a[k] + 16384) >> 15  # the lag's exact solution for c held
            u[k] = u0 + d
            i[k] += (c * dt >> 4) - (d * _CANDIDATES[k] >> 8)  # c·dt - (c - u0)·L·alpha
            k += 1

    def _snap(self, at, into_us):
        """The integrals at an edge into_us after the tick's start: whole milliseconds by
        the lag's exact solution, the rest at the speed reached."""
        c = self._c
        m = into_us // 1000
        f = into_us - m * 1000
        k = 0
        while k < _N:
            d = ((c - self._u0[k]) * alpha(self._a1[k], m) + 16384) >> 15
            at[k] = (
                self._i0[k]
                + (c * m >> 4)
                - (d * _CANDIDATES[k] >> 8)
                + (self._u0[k] + d) * f // 16000
            )
            k += 1

    def _solve(self, anchor, j):
        """The lag (1/16 ms) from the integrals since edge j, or 0: f = A / (K1 - j) - B /
        (K2 - K1) falls with the lag; where it crosses zero, between two candidates."""
        n1 = self._k1 - j
        n2 = self._k2 - self._k1
        prev = 0
        k = 0
        while k < _N:
            f = (self._atk1[k] - anchor[k]) // n1 - (self._atk2[k] - self._atk1[k]) // n2
            if f <= 0:
                if k == 0:
                    return 0  # shorter than the shortest candidate: no measurement
                lo = _CANDIDATES[k - 1]
                return lo + (_CANDIDATES[k] - lo) * prev // (prev - f)
            prev = f
            k += 1
        return 0  # longer than the longest

    def first_edge_travel(self, lag16, speed):
        """How far the leg went from its start to the first edge (milli-pulses), for a lag
        (1/16 ms, within the candidates) at `speed` at full command (speed units): the
        lagged command's integral up to the first edge, interpolated between candidates."""
        k = 1
        while k < _N - 1 and _CANDIDATES[k] < lag16:
            k += 1
        lo = _CANDIDATES[k - 1]
        a = self._at1[k - 1]
        i = a + (self._at1[k] - a) * (lag16 - lo) // (_CANDIDATES[k] - lo)
        return (speed * i // 10000) * 16000 // SPEED_US_PER_MP  # command · ms / 16 -> mp
