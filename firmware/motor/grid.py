# Where a leg's hall edges are: the boundaries of its half pitches (FACTS F). The hall level
# is a function of the position, high on one part of each 1.27 mm pitch and low on the rest,
# so both edges sit at fixed positions: boundary 2k starts the k-th high half, boundary
# 2k + 1 its low half, a pitch (2 · HALF_MP) apart, the high half `high_mp` long (the hall's
# duty, learned). The grid hangs on one boundary (or the middle of one half) at a position
# the estimator gives it: the end stop's half at homing, the first edge out of it once seen;
# a learned duty moves the other boundaries, not that one.
#
# Ints only, no allocation (motor.units; milli-pulses from the retracted end stop).
from micropython import const

HALF_MP = const(500)  # one edge: half a pitch
_DUTY_MIN_MP = const(350)  # a learned high half stays within 35 … 65 % of a pitch
_DUTY_MAX_MP = const(650)
_DUTY_WEIGHT = const(16)  # duty samples are averaged in with this weight
_PLACE_MIN_MP = const(50)  # the end stop's half reaches this far above it at least ...
_PLACE_MAX_MP = const(650)  # ... and at most (a half is 40 … 60 % of a pitch)


def stop_half(d):
    """The end stop's half pitch reaches d milli-pulses above it, within what a half can be."""
    return _PLACE_MIN_MP if d < _PLACE_MIN_MP else (_PLACE_MAX_MP if d > _PLACE_MAX_MP else d)


class HallGrid:
    """The boundaries of one leg's half pitches."""

    def __init__(self):
        self.origin_mp = 0  # where boundary 0 is
        self.high_mp = HALF_MP  # the high half's length (the hall's duty), learned
        self.duty_samples = 0
        self._anchor_j = 0  # the grid hangs on boundary _anchor_j at _anchor_mp (or, with
        self._anchor_mp = 0  # _anchor_mid, on the middle of half _anchor_j)
        self._anchor_mid = True

    def offset(self, j):
        """Boundary j from boundary 0 (the start of a high half), milli-pulses."""
        return (j >> 1) * (2 * HALF_MP) + (self.high_mp if j & 1 else 0)

    def boundary(self, j):
        return self.origin_mp + self.offset(j)

    def nearest(self, x):
        """The boundary nearest to x."""
        r = x - self.origin_mp
        p = r // (2 * HALF_MP)
        r -= p * 2 * HALF_MP
        h = self.high_mp
        if r < h >> 1:
            return 2 * p
        if r < (h + 2 * HALF_MP) >> 1:
            return 2 * p + 1
        return 2 * p + 2

    def hang(self, j, x, mid):
        """Hang the grid on boundary j at x (mid: on the middle of half j at x)."""
        self._anchor_j = j
        self._anchor_mp = x
        self._anchor_mid = mid
        o = self.offset(j)
        if mid:
            o = (o + self.offset(j + 1)) >> 1
        self.origin_mp = x - o

    def place_again(self, d):
        """The boundary the grid hangs on is d above the end stop (within what a half can
        be) instead: returns how far everything moved."""
        d = stop_half(d)
        shift = d - self._anchor_mp
        self.hang(self._anchor_j, d, False)
        return shift

    def learn_duty(self, sample):
        """A duty sample (the high half's share of a pitch, milli-pulses), averaged in at
        1/16; the anchor stays where it is."""
        sample = _DUTY_MIN_MP if sample < _DUTY_MIN_MP else sample
        sample = _DUTY_MAX_MP if sample > _DUTY_MAX_MP else sample
        e = sample - self.high_mp
        self.high_mp += e // _DUTY_WEIGHT if e >= 0 else -((-e) // _DUTY_WEIGHT)
        self.duty_samples += 1
        self.hang(self._anchor_j, self._anchor_mp, self._anchor_mid)
