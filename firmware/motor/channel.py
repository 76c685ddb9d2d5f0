# One actuator: hall counter -> position and speed; position loop -> speed set point (+ feed-
# forward) -> speed PID -> command -> ESCON (thesis Fig. 5.10 cascade). The thesis had every
# piece twice (M1_/M2_); here a board holds two Channel objects.
import math
from time import ticks_add, ticks_diff
from micropython import const

from common.pid import PID
from motor.hall import EDGE_MASK
from motor.units import FULL, MILLI, PULSE_SPEED_US, SPEED_US_PER_MP, speed_from_mm_s

# From the gains' units (motor.defaults.GAINS) to the loops' integer units (motor.units):
# position: (pulses/s per pulse) -> (0.1 mm/s per milli-pulse); velocity: (% per m/s) ->
# (0.01 % per 0.1 mm/s). i_clamp is in the output unit: pulses/s -> 0.1 mm/s, % -> 0.01 %.
_GAIN_SCALE = {"position": (0.0127, 12.7), "velocity": (0.01, 100.0)}

_SPEED_TIMEOUT_US = const(500000)  # no edge for 500 ms: speed is 0 (thesis Counter_conf.h)
_HOLD_BAND_MP = const(200)  # |target - position| below this: on target, hold still
_HALF_MP = const(500)  # half a pitch: where the hall level changes
_FOLLOW_MS = const(50)  # a set point's target moves on with its speed for this long at most
_MAX_DT_MS = const(200)  # a tick later than this is integrated as this long


class Channel:
    """Control of one leg. All state is ints in motor.units; no allocation per tick.

    motor   the leg's number n (topics M<n>)
    hall    a HallCounter; drive: a Drive
    motion, gains   the board's settings (motor.defaults.MOTION, GAINS, merged)
    """

    def __init__(self, motor, hall, drive, motion, gains):
        self.motor = motor
        self.hall = hall
        self.drive = drive
        self.v_max = speed_from_mm_s(motion["v_max_mm_s"])  # speed units at full command
        self.lag_ms = motion["lag_ms"]
        self.soft_min = motion["soft_min"]
        self.soft_max = motion["soft_max"]
        self.stall_ms = motion["stall_ms"]
        self.stall_command = int(motion["stall_speed"] * FULL)
        self.tick_ms = 1000 // gains["velocity_hz"]
        self.position_every = gains["velocity_hz"] // gains["position_hz"]
        self.position_pid = PID(self.v_max, self.tick_ms * self.position_every,
                                dead_band=_HOLD_BAND_MP - 1)
        self.speed_pid = PID(FULL, self.tick_ms,
                             dead_band=speed_from_mm_s(gains["dead_band"] * 1000))
        self.gains = {"position": {}, "velocity": {}}  # as set, in the units of motor.defaults
        self.set_gains("position", gains["position"])
        self.set_gains("velocity", gains["velocity"])
        self.position_mp = 0  # position estimate, milli-pulses (0 = retracted end)
        self.count = 0  # the same, to the nearest pulse
        self._low_mp = 0  # the position estimate stays inside (low, high): the next
        self._high_mp = 0  # falling edge either way is there
        self.speed = 0  # measured speed, speed units, signed
        self.accel = 0  # its change, speed units per second
        self.target_mp = 0  # position target, milli-pulses (moves on between set points)
        self.set_point_mp = 0  # the set point as commanded (telemetry's set_point)
        self._model = 0  # modelled actuator speed, speed units
        self.zero()  # until homed, the power-up position counts as 0
        self.feed_forward = 0  # speed units, from set_point_dot
        self.lead = 0  # speed units: the ESCON lag's compensation, lag · d(set_point_dot)/dt
        self._ff_stamp = None  # the set point's stamp (ms), for that derivative
        self._follow_ms = 0  # how long the target may still move on with feed_forward
        self.speed_set = 0  # speed set point of the speed loop, speed units
        self.command = 0  # last command, 0.01 % of full speed
        self.enabled = False
        self.homing = False  # homing may drive below soft_min
        self.stalled = False
        self._seen = hall.edges
        self._sign = 1
        self._cross_us = 0  # when the modelled speed last crossed zero
        # first-order lag over 0 … _MAX_DT_MS ms, as fractions of 2**16 (a tick may come late)
        self._alphas = [int(65536 * (1 - math.exp(-k / self.lag_ms)) + 0.5)
                        for k in range(_MAX_DT_MS + 1)]
        self._driven_ms = 0
        self._speed_valid = False
        self._plausible = self.v_max // 10  # hall speed trusted this close to the model's
        self._slow = self.v_max // 20  # below this modelled speed an edge's sign is unsure

    def set_gains(self, loop, g):
        """Set any of p, i, d, i_clamp, antiwindup of loop "position" or "velocity"."""
        k, k_clamp = _GAIN_SCALE[loop]
        pid = self.position_pid if loop == "position" else self.speed_pid
        pid.set(p=g["p"] * k if "p" in g else None,
                i=g["i"] * k if "i" in g else None,
                d=g["d"] * k if "d" in g else None,
                i_clamp=g["i_clamp"] * k_clamp if "i_clamp" in g else None,
                antiwindup=g.get("antiwindup"))
        self.gains[loop].update(g)

    # -- sensing ---------------------------------------------------------------------------
    def sense(self, now_us, dt_ms):
        """Update the position from the model and the hall edges, estimate speed, watch for
        a stall.

        One hall channel counting falling edges cannot count position by itself: the level
        is a function of the position (FACTS F), high on the first half of each pitch, so a
        falling edge is at k·p + p/2 when moving out and at k·p when moving in, and a leg
        dithering across k·p gives a falling edge on every inward crossing and none outward.
        So the position is dead-reckoned from the modelled speed and, at each edge, snapped
        to the nearest boundary of the kind that direction produces: exact at every edge,
        sub-pulse in between, and never more than one pitch past the last edge (a jammed leg
        cannot seem to move on).
        """
        dt_ms = 1 if dt_ms < 1 else (_MAX_DT_MS if dt_ms > _MAX_DT_MS else dt_ms)
        sign = self._sign  # the direction at the last tick
        v0 = self._model
        crossed = self._model_speed(now_us, dt_ms)
        v1 = self._model
        x = self.position_mp + (v0 + v1) * dt_ms * 500 // SPEED_US_PER_MP  # mean speed · dt
        edges = self.hall.edges
        n = (edges - self._seen) & EDGE_MASK
        if n:
            self._seen = edges
            since_us = ticks_diff(now_us, self.hall.last_us)
            if v0 == 0 or (crossed and ticks_diff(self.hall.last_us, self._cross_us) >= 0):
                sign = self._sign  # it started from standstill, or the edge came after
                # the reversal: the new direction
            at_edge = x - v1 * since_us // SPEED_US_PER_MP
            if -self._slow < v1 < self._slow:
                # Turning (or nearly standing): the model's sign is no guide, but the
                # dead-reckoned position is close: take the nearer boundary of either kind.
                out = (at_edge // MILLI) * MILLI + _HALF_MP
                inward = ((at_edge + _HALF_MP) // MILLI) * MILLI
                da = out - at_edge
                db = inward - at_edge
                sign = 1 if (da if da >= 0 else -da) <= (db if db >= 0 else -db) else -1
            if sign > 0:  # moving out: a falling edge at k·p + p/2
                edge = (at_edge // MILLI) * MILLI + _HALF_MP
                self._low_mp, self._high_mp = edge - _HALF_MP, edge + MILLI
            else:  # moving in: a falling edge at k·p
                edge = ((at_edge + _HALF_MP) // MILLI) * MILLI
                self._low_mp, self._high_mp = edge - MILLI, edge + _HALF_MP
            x = edge + (x - at_edge)
            self._speed_valid = True
        if x <= self._low_mp:
            x = self._low_mp + 1
        elif x >= self._high_mp:
            x = self._high_mp - 1
        self.position_mp = x
        self.count = (x + _HALF_MP) // MILLI
        v = self.speed
        self._sense_speed(now_us)
        self.accel = (self.speed - v) * 1000 // dt_ms
        c = self.command
        driven = self.enabled and (c >= self.stall_command or c <= -self.stall_command)
        self._driven_ms = self._driven_ms + dt_ms if driven and not n else 0
        self.stalled = self._driven_ms >= self.stall_ms
        return n

    def _sense_speed(self, now_us):
        v = 0
        if self._speed_valid:
            since = ticks_diff(now_us, self.hall.last_us)
            if since < 0 or since >= _SPEED_TIMEOUT_US:
                self._speed_valid = False  # stays invalid until the next edge (no ticks wrap)
            else:
                w = self.hall.interval_us
                if w < since:
                    w = since  # no edge yet for longer than the last interval: slower now
                if w > 0:
                    v = PULSE_SPEED_US // w
                    if self._sign < 0:
                        v = -v
        self.speed = v

    def _model_speed(self, now_us, dt_ms):
        # Edges carry no direction. The DIR pin gives the wrong sign while the actuator still
        # coasts after a reversal (FACTS F), so edges are signed by a model of the speed the
        # ESCON is actually running: a first-order lag (exact discretisation) of the command
        # held since the last tick. If the modelled speed crosses zero within this tick, the
        # time of the crossing is found in 1 ms steps, and an edge after it takes the new sign.
        # Returns whether it crossed; ints only (while loop: `range` would allocate).
        target = self.command * self.v_max // FULL if self.enabled else 0
        v0 = self._model
        v1 = v0 + (((target - v0) * self._alphas[dt_ms]) >> 16)
        self._model = v1
        crossed = (v0 > 0 and v1 <= 0) or (v0 < 0 and v1 >= 0)
        if crossed:
            v = v0
            k = 0
            while k < dt_ms:
                k += 1
                v += ((target - v) * self._alphas[1]) >> 16
                if (v0 > 0 and v <= 0) or (v0 < 0 and v >= 0):
                    break
            self._cross_us = ticks_add(now_us, (k - dt_ms) * 1000)
        if v1 > 0:
            self._sign = 1
        elif v1 < 0:
            self._sign = -1
        return crossed

    # -- control ---------------------------------------------------------------------------
    def follow(self, target_mp, speed, stamp_ms):
        """A set point: the target (milli-pulses) and its speed (speed units), stamped with
        the time it is for (ms on the sender's clock; None: not stamped). The ESCON follows
        a command through a first-order lag (lag_ms), so the command leads the speed set
        point by lag · its rate of change, taken from consecutive stamped set points."""
        lead = 0
        last = self._ff_stamp
        if stamp_ms is not None and last is not None:
            d = stamp_ms - last
            if 0 < d <= 100:
                lead = (speed - self.feed_forward) * self.lag_ms // d
        lim = self.v_max
        self.lead = lim if lead > lim else (-lim if lead < -lim else lead)
        self._ff_stamp = stamp_ms
        self.target_mp = self.set_point_mp = target_mp
        self.feed_forward = speed
        self._follow_ms = -1  # the first position step takes the target as it came

    def position_step(self):
        """Position loop: speed set point from the position error (+ feed-forward). Between
        set points (one late, two in one tick) the target moves on with its speed, for
        _FOLLOW_MS at most."""
        ta = self.position_pid.ta_ms
        if self._follow_ms < 0:
            self._follow_ms = _FOLLOW_MS
        elif self._follow_ms > 0 and self.feed_forward:
            self._follow_ms -= ta
            d = self.feed_forward * ta * 1000
            t = self.target_mp + (d // SPEED_US_PER_MP if d >= 0 else -(-d // SPEED_US_PER_MP))
            lo = self.soft_min * MILLI
            hi = self.soft_max * MILLI
            self.target_mp = lo if t < lo else (hi if t > hi else t)
        v = self.position_pid.update(self.target_mp - self.position_mp) + self.feed_forward
        lim = self.v_max
        self.speed_set = lim if v > lim else (-lim if v < -lim else v)

    def speed_step(self):
        """Speed loop: feed-forward of the set point (+ the lag's lead) plus PID on the
        measured speed. The hall speed (a pitch over the time between two edges) is a poor
        measure when the leg turns near an edge: two edges close together read as a large
        speed, whose correction starts a limit cycle. So the measured speed the PID sees is
        kept within a tenth of full speed of the modelled one."""
        v = self.speed_set
        if v == 0 and self.position_pid.e == 0:
            self.speed_pid.reset()  # on target: stand still, no integral creep
            self.apply(0)
            return
        m = self._model
        d = self._plausible
        meas = self.speed
        meas = m + d if meas > m + d else (m - d if meas < m - d else meas)
        y = self.speed_pid.update(v - meas)
        self.apply((v + self.lead) * FULL // self.v_max + y)

    def apply(self, command):
        """Send a command to the ESCON, never past the soft range (SPEC §9.3)."""
        if command > FULL:
            command = FULL
        elif command < -FULL:
            command = -FULL
        if not self.homing:
            if command > 0 and self.count >= self.soft_max:
                command = 0
            elif command < 0 and self.count <= self.soft_min:
                command = 0
        self.command = command
        if self.enabled:
            self.drive.command(command)

    def stop(self):
        """Standstill with the drive on."""
        self.speed_set = 0
        self.feed_forward = 0
        self.lead = 0
        self._ff_stamp = None
        self._follow_ms = 0
        self.speed_pid.reset()
        self.apply(0)

    def enable(self, on):
        self.enabled = on
        self.command = 0
        self.speed_set = 0
        self.stalled = False
        self._driven_ms = 0
        self.position_pid.reset()
        self.speed_pid.reset()
        if on:
            self.drive.command(0)
        else:
            self.drive.off()

    def hold(self, target_pulses):
        """Aim at a target in pulses and stand there."""
        self.hold_mp(target_pulses * MILLI)

    def hold_mp(self, target_mp):
        """Aim at a target in milli-pulses and stand there."""
        self.target_mp = self.set_point_mp = target_mp
        self.feed_forward = 0
        self.lead = 0
        self._ff_stamp = None
        self._follow_ms = 0

    def zero(self):
        """Homed: against the retracted end stop, the start of a pitch (level high)."""
        self.position_mp = 0
        self.count = 0
        self._low_mp = -MILLI
        self._high_mp = _HALF_MP
        self.target_mp = self.set_point_mp = 0
        self._model = 0
