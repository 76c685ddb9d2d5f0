# Where one leg is and how fast its actuator really runs, from the hall edges (FACTS F):
# the hall level is a function of the position, high on one part of each 1.27 mm pitch and low
# on the other, so both edges sit at fixed positions, half a pitch apart (the hall's duty
# moves the falling edge inside the pitch a little: 40–60 %).
#
#   half       the index of the half pitch the leg is in: level high <=> half even. Every
#              accepted edge moves it by one, signed by the direction of motion; the settled
#              level checks its parity (an odd number of edges lost or invented shows).
#   position   dead-reckoned inside that half from a model of the actuator's speed, and set
#              to the boundary at each edge: never outside the half the edges say (the model
#              never overrules the hall). Milli-pulses from the retracted end stop.
#   grid       the boundaries (motor/grid.py): hung on the first edge out of the end stop
#              after homing (where the model puts it), each pitch a high half of the learned
#              duty, then a low one.
#   model      the ESCON's speed: a first-order lag of the command times the learned speed at
#              full command for that direction (v_out, v_in); the lag measured at each start
#              from rest and learned while moving (motor/lag.py), board.json's lag_ms before.
#   learning   over every two whole pitches moved in one direction with the command's sign
#              settled for 3 lags: speed at full command = distance / ∫ lagged command dt
#              (the duty of the hall cancels over whole pitches). Starts from board.json's
#              v_max_mm_s; the first sample replaces it, later ones are averaged in (1/8).
#              The duty: the high half's time over the pitch's, at speed.
#
# Edges carry no direction. The DIR pin gives the wrong sign while the actuator still coasts
# after a reversal (FACTS F), so edges are signed by the modelled speed; where it is close to
# zero (turning), by the dead-reckoned position: the edge is the nearer of the two boundaries
# of the half. Ints only, no allocation per tick; every product stays below 2**30 (small ints
# on the ESP32: a larger one would allocate).
from time import ticks_add, ticks_diff
from micropython import const

from motor.grid import HALF_MP, HallGrid, stop_half
from motor.hall import EDGE_MASK
from motor.lag import LagLearner, StartProbe, a1_of, alpha
from motor.units import FULL, MILLI, PULSE_SPEED_US, SPEED_US_PER_MP, speed_from_mm_s

_SPEED_TIMEOUT_US = const(500000)  # no edge for 500 ms: speed is 0 (thesis Counter_conf.h)
_MAX_DT_MS = const(200)  # a tick later than this is integrated as this long
_SPEED_NUM = const(63500000)  # speed at full command = edges · this / (∫ command dt, ms)
_LEARN_EDGES = const(4)  # a speed sample spans two whole pitches at least ...
_LEARN_MAX_EDGES = const(16)  # ... and at most eight (_SPEED_NUM · 16 < 2**30)
_LEARN_MIN = const(2000)  # learn at 20 % of full command or more (off the standstill band)
_LEARN_SETTLE = const(3)  # the command's sign held for 3 lags: the lag's start is over
_LEARN_WEIGHT = const(8)  # later samples are averaged in with this weight
_LAG_AFTER = const(4)  # speed samples of a direction before its edges teach the lag
_SPEED_MIN = const(50)  # learned speed at full command stays within 5 … 300 mm/s
_SPEED_MAX = const(3000)
_LAG16_MIN = const(160)  # lag within 10 … 150 ms (1/16 ms)
_LAG16_MAX = const(2400)
_CONTRADICTION_MP = const(1500)  # an edge this far from where the model has the leg
_DUTY_PITCH_MAX_US = const(1000000)  # (t · 1000 stays below 2**30)


class Estimator:
    """Position and speed of one leg (motor.units) from its HallCounter `hall`.

    motion  the board's motion settings (v_max_mm_s, lag_ms: motor.defaults.MOTION)
    """

    def __init__(self, hall, motion):
        self.hall = hall
        v = speed_from_mm_s(motion["v_max_mm_s"])
        self.v_out = v  # learned speed at full command, extending (speed units)
        self.v_in = v  # ... retracting
        self.samples_out = 0  # speed samples taken in each direction since boot
        self.samples_in = 0
        self.debounce_us = hall.debounce_us
        self.lag = LagLearner(int(motion["lag_ms"] * 16 + 0.5), _LAG16_MIN, _LAG16_MAX)
        self._use_lag(self.lag.lag16)
        self.probe = StartProbe()
        self.lag_measured = 0  # the last lag StartProbe measured (1/16 ms; 0: none yet)
        self._was_command = 0  # the command of the tick before, and when that tick was
        self._was_us = 0
        self.position_mp = 0  # position estimate, milli-pulses (0 = retracted end)
        self.count = 0  # the same, to the nearest pulse
        self.half = 0
        self.grid = HallGrid()  # the boundaries of the half pitches (zero() hangs it)
        self._single_sign = 0  # the direction of the last edge, when it came alone and sure
        self.model = 0  # modelled actuator speed, speed units
        self._model4 = 0  # the same in 1/4 speed units: the lag's recursion rounds (a floor
        # would bias a slow model by up to 1/alpha units: 0.35 mm/s, drift while holding)
        self.speed = 0  # measured speed (hall), speed units, signed
        self.edge_faults = 0  # edges that contradicted the model, cumulative
        self.debounce_fixes = 0  # parity corrections an edge rejected as bounce explains
        self._rej_before_edge = hall.rejected  # hall.rejected before the last counted edge
        self._last_sign = 0  # the direction the last edges were counted in (0: unknown)
        self.faults_since_home = 0
        self.step_mp = 0  # the model's travel in the last tick (signed: the stall watch's)
        self._moved_mp = 0  # ... signed, from _edge_mp
        self._edge_mp = 0  # the position of the last edge (or of the zero, a correction)
        self._turning_ms = 0  # the modelled speed crossed zero: edges unsure this long
        self._pair_n = 0  # boundaries crossed (and modelled travel) at the last edge, mp
        self._pair_mp = 0
        self._pair_sign = 0
        self._target4 = 0  # the modelled speed's target (command · learned speed), 1/4 units
        self._seen = hall.edges
        self._seen_rejected = hall.rejected
        self._seen_late = hall.bursts  # (rejected edges looked at by _late_edges)
        self._sign = 1  # the modelled direction at the last tick
        self._cross_us = 0  # when the modelled speed last crossed zero
        self._speed_valid = False
        self._mismatch = False  # the settled level contradicted the count at the last tick
        self._u = 0  # lagged command (the learning's integrand), command units
        self._cmd_sign = 0
        self._steady_ms = 0  # how long the command's sign has been held (learning)
        self._anchored = False  # a learning span runs: from an edge, in direction _anchor_sign
        self._anchor_sign = 0
        self._span_edges = 0
        self._span_ums = 0  # ∫ lagged command dt over the span, command units · ms
        self.zero(False, 1)  # until homed, the power-up position counts as 0

    # -- the actuator's speed ----------------------------------------------------------------
    def set_lag(self, lag16):
        """The ESCON's lag in 1/16 ms (stored, or Tg measured by tune): learning goes on from
        it (motor/lag.py)."""
        self.lag.set(lag16)
        self._use_lag(self.lag.lag16)

    def _use_lag(self, lag16):
        self.lag16 = lag16
        self.lag_ms = (lag16 + 8) >> 4
        self._a1 = a1_of(lag16)
        self._alpha_dt = 0  # alpha anew

    def full_speed(self, direction):
        """Learned speed at full command (speed units) for direction > 0 (out) or < 0 (in)."""
        return self.v_out if direction > 0 else self.v_in

    def set_full_speed(self, out, inward):
        """Speeds at full command (speed units), e.g. stored on the flash or from tune."""
        if out is not None:
            self.v_out = (
                _SPEED_MIN if out < _SPEED_MIN else (_SPEED_MAX if out > _SPEED_MAX else out)
            )
        if inward is not None:
            self.v_in = (
                _SPEED_MIN
                if inward < _SPEED_MIN
                else (_SPEED_MAX if inward > _SPEED_MAX else inward)
            )

    def _learn(self, direction, sample):
        v = self.v_out if direction > 0 else self.v_in
        n = self.samples_out if direction > 0 else self.samples_in
        # the first sample may move board.json's speed by a factor of 2, later ones by 25 %
        hi = 2 * v if n == 0 else v + (v >> 2)
        lo = v // 2 if n == 0 else v - (v >> 2)
        sample = hi if sample > hi else (lo if sample < lo else sample)
        w = n + 1 if n + 1 < _LEARN_WEIGHT else _LEARN_WEIGHT
        d = sample - v
        v += d // w if d >= 0 else -((-d) // w)
        if direction > 0:
            self.samples_out = n + 1
        else:
            self.samples_in = n + 1
        self.set_full_speed(v if direction > 0 else None, v if direction < 0 else None)

    # -- each control tick -------------------------------------------------------------------
    def update(self, command, now_us, dt_ms):
        """Move the estimate on by a tick of dt_ms ending now_us, in which the ESCON was
        commanded `command` (0.01 % of full speed; 0 when disabled). Returns the number of
        new edges."""
        dt_ms = 1 if dt_ms < 1 else (_MAX_DT_MS if dt_ms > _MAX_DT_MS else dt_ms)
        if dt_ms != self._alpha_dt:  # (the tick's length hardly ever changes)
            self._alpha_dt = dt_ms
            self._alpha = alpha(self._a1, dt_ms)
        a = self._alpha
        # the learning's integrand and whether the command's sign has settled
        u0 = self._u
        u1 = u0 + (((command - u0) * a) >> 15)
        self._u = u1
        s = 1 if command >= _LEARN_MIN else (-1 if command <= -_LEARN_MIN else 0)
        if s == 0 or s != self._cmd_sign:
            self._steady_ms = 0
            self._anchored = False
        elif self._steady_ms < 100000:
            self._steady_ms += dt_ms
        self._cmd_sign = s
        # the modelled speed and the dead-reckoned position
        v0 = self.model
        crossed = self._model_speed(command, now_us, dt_ms, a)
        v1 = self.model
        self.lag.tick(self._target4, dt_ms)
        if crossed:
            self._turning_ms = self.lag16 >> 3  # two lags
        elif self._turning_ms > 0:
            self._turning_ms -= dt_ms
        step = (v0 + v1) * dt_ms * 500 // SPEED_US_PER_MP  # mean speed · dt
        x = self.position_mp + step
        self._moved_mp += step
        self.step_mp = step
        hall = self.hall
        edges = hall.edges
        n = (edges - self._seen) & EDGE_MASK
        um = (u0 + u1) // 2
        if n:
            self._seen = edges
            self._rej_before_edge = self._seen_rejected
            since_us = ticks_diff(now_us, hall.last_us)
            if since_us < 0:
                since_us = 0
            elif since_us > dt_ms * 1000:
                since_us = dt_ms * 1000
            at_edge = x - v1 * since_us // SPEED_US_PER_MP
            i = self.half
            sign = self._sure(command, v0, v1, crossed)
            sure = sign != 0
            r = (hall.bursts - self._seen_late) & EDGE_MASK
            self._seen_late = hall.bursts
            if sure and r:
                n += self._late_edges(i, sign, n, r, at_edge)
            if sure:
                k = sign * n
                j = i + k if sign > 0 else i + k + 1  # the boundary of the last edge
            else:
                # turning, or nearly standing: the boundary nearest to the dead-reckoned
                # position, among those n edges can reach. Both edges of a reversal are at
                # one boundary, close in time: they cancel, whatever the model's sign.
                j = self.grid.nearest(at_edge)
                if (j - i - n) & 1:
                    k = j - i - 1  # in: the last edge entered half j - 1 from above
                    sign = -1
                else:
                    k = j - i  # out: it entered half j from below
                    sign = 1
                if i + k < self._floor_half:
                    k += 2  # nothing is below the end stop: the edge went out
                    sign = 1
                if k > n:
                    k = n
                    sign = 1
                elif k < -n:
                    k = -n
                    sign = -1
                j = i + k if sign > 0 else i + k + 1
            moved = self._moved_mp - (x - at_edge)  # modelled, from the last edge to this
            if self._place_grid:
                self._place_grid = False
                if sure and sign > 0 and n == 1 and j == self._floor_half + 1:
                    # the first edge out of the end stop: the boundaries are where the model,
                    # lag measured, says this one is (where in its half the stop is, the
                    # hall cannot say): instead of the middle of the half
                    self.grid.hang(j, stop_half(moved), False)
                    self._placed_us = hall.last_us  # (placed again when the lag is measured)
            if sure and n == 1:
                if self._single_sign == sign:
                    self._learn_duty(i, v1)
                self._single_sign = sign
            else:
                self._single_sign = 0
            edge = self.grid.boundary(j)
            # the lag is learned once the speed of this direction is (a speed far off would
            # pass for a lag)
            learned = (self.samples_out if sign > 0 else self.samples_in) >= _LAG_AFTER
            lag16 = self.lag.edge(edge - self._edge_mp, since_us, sure and learned)
            if lag16:
                self._use_lag(lag16)
            off = moved - (edge - self._edge_mp)
            if off > _CONTRADICTION_MP or off < -_CONTRADICTION_MP:
                self._fault()  # more or fewer edges than the model can explain
            if sure:
                self._correct_model(sign, edge - self._edge_mp, moved)
            else:
                self._pair_n = 0
            self.half = i + k
            self._last_sign = sign
            x = edge + (x - at_edge)
            self._edge_mp = edge
            self._moved_mp = x - edge
            self._speed_valid = True
            # learning: a span from an edge to an edge, in one direction, command settled
            rest = um * (since_us // 100) // 10  # the tick after the last edge
            if self._anchored and sure and sign == self._anchor_sign:
                self._span_edges += n
                self._span_ums += um * dt_ms - rest
                e = self._span_edges
                if e > _LEARN_MAX_EDGES:
                    self._anchored = False
                elif e >= _LEARN_EDGES and not e & 1:
                    ums = self._span_ums if sign > 0 else -self._span_ums
                    if ums > 0:
                        self._learn(sign, e * _SPEED_NUM // ums)
                    self._anchored = False
                else:
                    self._span_ums += rest
            else:
                self._anchored = False
            if (
                not self._anchored
                and sure
                and s == sign
                and self._steady_ms >= _LEARN_SETTLE * self.lag_ms
            ):
                self._anchored = True
                self._anchor_sign = sign
                self._span_edges = 0
                self._span_ums = rest
        elif self._anchored:
            self._span_ums += um * dt_ms
            if self._span_ums > 100000000 or self._span_ums < -100000000:
                self._anchored = False
        lo = self.grid.boundary(self.half)
        if x < lo:
            x = lo
        else:
            hi = self.grid.boundary(self.half + 1)
            if x >= hi:
                x = hi - 1
        self.position_mp = x
        self._check_level(n, now_us)
        self.count = (self.position_mp + 500) // MILLI
        lag16 = self.probe.tick(
            command, self._was_command, -3 < v0 < 3, self._was_us, now_us, n, hall.last_us
        )
        if lag16:
            self.lag_measured = lag16
            self.set_lag(lag16)
            if self._placed_us and self.probe.from_t1 == self._placed_us:
                self._place_again(lag16)
        self._was_command = command
        self._was_us = now_us
        self._sense_speed(now_us)
        return n

    def _correct_model(self, sign, crossed, moved):
        """The measurement corrects the model: over the last whole pitch moved one way (the
        hall's duty cancels), the modelled travel against the boundaries crossed scales the
        modelled speed (an ESCON slower or faster to follow than lag_ms says turns later or
        sooner than modelled, and edges near a turn are signed by the model). crossed and
        moved are signed milli-pulses since the last edge; the first edge after a turn
        crossed the boundary it last crossed: crossed is 0 there, and nothing is scaled."""
        m = moved if sign > 0 else -moved
        c = crossed if sign > 0 else -crossed
        if sign == self._pair_sign and self._pair_n:
            t_c = c + self._pair_n
            t_mp = m + self._pair_mp
        else:
            t_c = c
            t_mp = m
        self._pair_sign = sign
        self._pair_n = c
        self._pair_mp = m
        if t_c <= 0 or t_c % (2 * HALF_MP) or t_c > _LEARN_MAX_EDGES * HALF_MP or t_mp <= 0:
            return
        f = t_c * 1024 // t_mp
        f = 512 if f < 512 else (2048 if f > 2048 else f)
        v = self._model4 * f >> 10
        lim = (self.v_out if sign > 0 else self.v_in) * 9 >> 1  # no faster than full speed
        v = lim if v > lim else (-lim if v < -lim else v)
        self._model4 = v
        self.model = (v + 2) >> 2

    # -- the hall's grid of boundaries (motor/grid.py) -----------------------------------------
    def _place_again(self, lag16):
        """The start that placed the grid measured the lag: where the first edge out of the
        end stop is, with that lag (the grid, the position and the last edge move alike)."""
        self._placed_us = 0
        shift = self.grid.place_again(self.probe.first_edge_travel(lag16, self.v_out))
        self.position_mp += shift
        self._edge_mp += shift

    def _learn_duty(self, i, v1):
        """The hall's duty from two halves crossed one after the other, each edge alone and
        sure, the same way, at speed (the hall's last interval is half i's, the one before
        the other half's): time in the high half over the pitch's. Speeding up and slowing
        down bias a sample by as much either way."""
        slow = (self.v_out if self.v_out < self.v_in else self.v_in) // 5
        if -slow < v1 < slow:
            return
        hall = self.hall
        w = hall.pitch_us
        d = hall.interval_us
        if not 0 < d < w < _DUTY_PITCH_MAX_US:
            return
        t_high = d if not i & 1 else w - d
        self.grid.learn_duty(t_high * (2 * HALF_MP) // w)

    def _late_edges(self, i, sign, n, r, at_edge):
        """How many of the r edges the hall's debounce rejected in this tick, handled right
        after the edge before (motor/hall.py `bursts`), were real: a soft IRQ waits out a
        blocking call or a collection (FACTS B1), so two edges can be handled, and
        timestamped, microseconds apart, and the second looks like contact bounce. Moving
        surely one way, the model says how many boundaries the leg crossed: as many of them
        count as that leaves unexplained."""
        j = self.grid.nearest(at_edge)
        expected = j - i if sign > 0 else i + 1 - j
        late = expected - n
        return 0 if late <= 0 else (r if late > r else late)

    def _sure(self, command, v0, v1, crossed):
        """The direction of this tick's edges where the model is certain of it (1 out, -1
        in), else 0: certain when the modelled speed is not near zero and did not cross it
        within two lags (a slower actuator than modelled turns later), or when it speeds up
        from standstill the way it is commanded (a leg at rest starts the way it is driven;
        one that has just stopped on a boundary may still go either way: _at_rest)."""
        if crossed or self._turning_ms > 0:
            return 0
        slow = (self.v_out if self.v_out < self.v_in else self.v_in) // 10
        if not (-slow < v0 < slow or -slow < v1 < slow):
            return 1 if v1 > 0 else -1
        if not self._at_rest():
            return 0
        if command > 0 and v1 > 0 and v1 >= v0:
            return 1
        if command < 0 and v1 < 0 and v1 <= v0:
            return -1
        return 0

    def _at_rest(self):
        """Whether the leg stood before this tick's last edge: no edge for two lags before it
        (or none yet, or it is the first out of the end stop). A leg that crossed a boundary
        moments ago and stops is turning on that boundary, not starting: its speed loop
        dithers, the actuator goes back and forth over it by micrometres, and the model, as
        near zero as the actuator's speed, cannot say which way (it touches zero where the
        actuator crosses it). The nearest boundary can: the last edge put the estimate there."""
        w = self.hall.interval_us
        return self._place_grid or w == 0 or w >= (self.lag16 >> 3) * 1000

    def _check_level(self, n, now_us):
        """The settled hall level must match the parity of the half: if it does not for two
        ticks in a row with no edge between (an edge whose handler is still queued would
        have run by then), an edge was lost or one too many counted: step to the
        neighbouring half on the side the estimate is on, and count it."""
        hall = self.hall
        rej = hall.rejected
        quiet = rej == self._seen_rejected and not n
        self._seen_rejected = rej
        if not quiet or ticks_diff(now_us, hall.last_us) < self.debounce_us:
            self._mismatch = False
            return
        level = hall.level()
        if level is None or (self.half & 1) == (0 if level else 1):
            self._mismatch = False
            return
        if not self._mismatch:
            self._mismatch = True
            return
        self._mismatch = False
        lo = self.grid.boundary(self.half)
        hi = self.grid.boundary(self.half + 1)
        # an edge rejected since the last one counted explains it: the leg came back over
        # that boundary (_edge_mp) within the debounce (a speed loop dithering on it): undo
        # that edge, and put the leg as far past the boundary as the model has moved it the
        # way back since, not at the boundary, where it was two ticks ago or more (leaving
        # the turn at full command it is a third of a pitch on by now, and the next edge,
        # still in the turn, is signed by the nearer boundary: from there, the wrong one).
        # Else step to the neighbouring half on the side the estimate is on, at its boundary.
        back = hall.rejected != self._rej_before_edge and self._last_sign != 0
        m = self._moved_mp if back else 0
        if (self._last_sign < 0) if back else (self.position_mp - lo >= (hi - lo) >> 1):
            self.half += 1
            edge = hi
            x = hi + (m if m > 0 else 0)
            top = self.grid.boundary(self.half + 1) - 1
            x = top if x > top else x
        else:
            self.half -= 1
            edge = lo
            x = lo - 1 + (m if m < 0 else 0)
            bottom = self.grid.boundary(self.half)
            x = bottom if x < bottom else x
        self.position_mp = x
        self._edge_mp = edge
        self._moved_mp = x - edge
        self._anchored = False
        self._single_sign = 0
        self.lag.forget()
        self._last_sign = 0
        if back:  # the hall was right, the debounce was not: not a contradiction
            self.debounce_fixes += 1
        else:
            self._fault()

    def _fault(self):
        self.edge_faults += 1
        self.faults_since_home += 1

    def _sense_speed(self, now_us):
        v = 0
        if self._speed_valid:
            since = ticks_diff(now_us, self.hall.last_us)
            if since < 0 or since >= _SPEED_TIMEOUT_US:
                self._speed_valid = False  # stays invalid until the next edge (no ticks wrap)
            else:
                w = self.hall.pitch_us  # a whole pitch: the hall's duty cancels
                if w <= 0:
                    w = 2 * self.hall.interval_us
                if w < since:
                    w = since  # no edge yet for longer than the last pitch: slower now
                if w > 0:
                    v = PULSE_SPEED_US // w
                    if self._sign < 0:
                        v = -v
        self.speed = v

    def _model_speed(self, command, now_us, dt_ms, a):
        # A first-order lag (exact discretisation) of the command held since the last tick,
        # times the learned speed of its direction. If the modelled speed crosses zero within
        # this tick, the time of the crossing is found in 1 ms steps. Returns whether it
        # crossed; ints only (while loop: `range` would allocate).
        target4 = command * (self.v_out if command > 0 else self.v_in) * 4 // FULL
        self._target4 = target4
        m0 = self._model4
        d = target4 - m0
        step = (d * a + 16384) >> 15
        if step == 0 and d != 0:
            # rounded to nothing, the lag would stand a few units off its target for good:
            # a leg standing still modelled creeping (0.1-0.2 mm/s), its dead-reckoned position
            # drifting through its half pitch until the next edge is signed wrong (a pulse)
            step = 1 if d > 0 else -1
        m1 = m0 + step
        self._model4 = m1
        v1 = (m1 + 2) >> 2
        self.model = v1
        crossed = (m0 > 0 and m1 <= 0) or (m0 < 0 and m1 >= 0)
        if crossed:
            v = m0
            k = 0
            while k < dt_ms:
                k += 1
                v += ((target4 - v) * self._a1 + 16384) >> 15
                if (m0 > 0 and v <= 0) or (m0 < 0 and v >= 0):
                    break
            self._cross_us = ticks_add(now_us, (k - dt_ms) * 1000)
        if v1 > 0:
            self._sign = 1
        elif v1 < 0:
            self._sign = -1
        return crossed

    # -- homing ------------------------------------------------------------------------------
    def zero(self, at_stop=True, level=None):
        """Against the retracted end stop: position 0, in a half whose parity the hall level
        there gives (high: even; None: unknown, taken as high). Where in that half the stop
        is, the hall cannot say: the estimate puts it in the middle (within a quarter pitch
        plus the duty's 10 %). at_stop: not the power-up guess: no edge can lead below it."""
        if level is None:
            level = self.hall.level()
        self.half = 0 if level is None or level else 1
        self._floor_half = self.half if at_stop else -(1 << 28)
        self._place_grid = at_stop
        self._placed_us = 0
        self.grid.hang(self.half, 0, True)
        self._single_sign = 0
        self.position_mp = 0
        self.count = 0
        self.model = 0
        self._model4 = 0
        self._u = 0
        self._edge_mp = 0
        self._moved_mp = 0
        self.step_mp = 0
        self._pair_n = 0  # (no whole pitch spans the zero)
        self._mismatch = False
        self._anchored = False
        self.lag.forget()
        self.faults_since_home = 0
