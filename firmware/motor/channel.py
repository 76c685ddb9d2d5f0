# One actuator: hall counter -> position and speed; position loop -> speed set point (+ feed-
# forward) -> speed PID -> command -> ESCON (thesis Fig. 5.10 cascade). The thesis had every
# piece twice (M1_/M2_); here a board holds two Channel objects.
from time import ticks_diff
from micropython import const

from common.pid import PID
from motor.estimator import Estimator
from motor.units import FULL, MILLI, SPEED_US_PER_MP, speed_from_mm_s

# From the gains' units (motor.defaults.GAINS) to the loops' integer units (motor.units):
# position: (pulses/s per pulse) -> (0.1 mm/s per milli-pulse); velocity: (% per m/s) ->
# (0.01 % per 0.1 mm/s). i_clamp is in the output unit: pulses/s -> 0.1 mm/s, % -> 0.01 %.
_GAIN_SCALE = {"position": (0.0127, 12.7), "velocity": (0.01, 100.0)}

# a standing target (no speed fed forward): |target - position| below this is on target,
# hold still (no limit cycle inside a half pitch). A moving one is followed to the milli-pulse:
# the band would leave the leg up to 0.2 pulse behind it (0.03° of platform tilt, SPEC §3)
_HOLD_BAND_MP = const(200)
_FOLLOW_MS = const(50)  # a set point's target moves on with its speed for this long at most
STALL_TRAVEL_MP = const(3000)  # driven one way, modelled three pitches on, no edge: stalled
_HELD_UNIT_US = const(100)  # the commands held between two ticks are weighed in these ...
_HELD_MAX = const(20000)  # ... over 2 s at most (command · time stays below 2**30)
_BRAKE_MARGIN_MP = const(1500)  # braking aims this far inside the soft range: the
# estimate's error (where the end stop sits in its half pitch, the hall's duty, dead
# reckoning) stays within a pulse and a half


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
        v_max = speed_from_mm_s(motion["v_max_mm_s"])  # board.json's; the estimator learns
        self.soft_min = motion["soft_min"]
        self.soft_max = motion["soft_max"]
        self.stall_ms = motion["stall_ms"]
        self.stall_command = int(motion["stall_speed"] * FULL)
        self.tick_ms = 1000 // gains["velocity_hz"]
        self.position_every = gains["velocity_hz"] // gains["position_hz"]
        # the position loop's output is clamped by the learned speed of its direction later
        self.position_pid = PID(2 * v_max, self.tick_ms * self.position_every)
        self.speed_pid = PID(
            FULL, self.tick_ms, dead_band=speed_from_mm_s(gains["dead_band"] * 1000)
        )
        self.gains = {"position": {}, "velocity": {}}  # as set, in the units of motor.defaults
        self.set_gains("position", gains["position"])
        self.set_gains("velocity", gains["velocity"])
        self.est = Estimator(hall, motion)
        self.position_mp = 0  # position estimate, milli-pulses (0 = retracted end): est's
        self.count = 0  # the same, to the nearest pulse
        self.speed = 0  # measured speed, speed units, signed
        self.accel = 0  # its change, speed units per second
        self.target_mp = 0  # position target, milli-pulses (moves on between set points)
        self.set_point_mp = 0  # the set point as commanded (telemetry's set_point)
        self.feed_forward = 0  # speed units, from set_point_dot
        self.lead = 0  # speed units: the ESCON lag's compensation, lag · d(set_point_dot)/dt
        self._ff_stamp = None  # the set point's stamp (ms), for that derivative
        self._follow_ms = 0  # how long the target may still move on with feed_forward
        self.speed_set = 0  # speed set point of the speed loop, speed units
        self.command = 0  # last command, 0.01 % of full speed
        self.enabled = False
        # what the ESCON was driven with since the last sense(): a command applied between
        # ticks (a stop, a blocking connect's standstill) holds from then on, the one before
        # up to then (on the hall's clock: the ticks' own)
        self._ticks_us = hall.ticks_us
        self._sensed_us = hall.ticks_us()
        self._held = 0  # ∫ command dt over the pieces before the present one (· 100 µs)
        self._piece_at = 0  # when the present one began (100 µs since the last sense())
        self._changed = False  # the command changed since the last sense()
        self.homing = False  # homing may drive below soft_min
        # the stall watch (SPEC §9.3 rule 3): how long, and how far by the model, the leg has
        # been driven one way (_driven_sign) since its last hall edge; every run starts at 0
        self.stalled = False
        self._driven_sign = 0
        self.driven_ms = 0  # (the fault report says how long)
        self._driven_mp = 0
        # the soft range's braking: the speed allowed towards an edge of the range is the
        # room left over brake_ms (a first-order approach; >= 4 true lags: no overshoot)
        self.brake_ms = motion["brake_ms"]
        # the speed loop's slew at a reversal: while the leg still moves the old way (or
        # stands), a command the other way rises from standstill by at most slew_step per
        # tick, full scale in slew_ms; towards standstill at once (FACTS H). 0: no limit
        slew_ms = motion["slew_ms"]
        self.slew_step = FULL * self.tick_ms // slew_ms if slew_ms > 0 else 0
        self.zero(False)  # until homed, the power-up position counts as 0

    def set_gains(self, loop, g):
        """Set any of p, i, d, i_clamp, antiwindup of loop "position" or "velocity"."""
        k, k_clamp = _GAIN_SCALE[loop]
        pid = self.position_pid if loop == "position" else self.speed_pid
        pid.set(
            p=g["p"] * k if "p" in g else None,
            i=g["i"] * k if "i" in g else None,
            d=g["d"] * k if "d" in g else None,
            i_clamp=g["i_clamp"] * k_clamp if "i_clamp" in g else None,
            antiwindup=g.get("antiwindup"),
        )
        self.gains[loop].update(g)

    # -- sensing ---------------------------------------------------------------------------
    def sense(self, now_us, dt_ms):
        """Move the position estimate on (motor.estimator) with the command held since the
        last tick, and watch for a stall: a leg commanded to move that does not. Driven one
        way (at least stall_speed of full speed) with no hall edge for stall_ms, or over
        STALL_TRAVEL_MP of the travel the learned speed models (a dead hall or a jam at
        speed shows within a few pitches, not after 300 ms of full speed). An edge, a
        command below stall_speed or a reversal starts the watch afresh: a leg holding its
        target, dithering across it, is not stalled."""
        est = self.est
        dt = 1 if dt_ms < 1 else dt_ms
        n = est.update(self._held_command(now_us), now_us, dt)
        self.position_mp = est.position_mp
        self.count = est.count
        v = self.speed
        self.speed = est.speed
        self.accel = (self.speed - v) * 1000 // dt
        c = self.command
        s = 0
        if self.enabled and not n:
            s = 1 if c >= self.stall_command else (-1 if c <= -self.stall_command else 0)
        if s == 0 or s != self._driven_sign:
            self.driven_ms = 0
            self._driven_mp = 0
        self._driven_sign = s
        if s:
            self.driven_ms += dt
            self._driven_mp += est.step_mp if s > 0 else -est.step_mp
        self.stalled = self.driven_ms >= self.stall_ms or self._driven_mp >= STALL_TRAVEL_MP
        return n

    def _held_command(self, now_us):
        """The command the ESCON was driven with since the last sense(), weighed by how long
        each was held: a command applied between two ticks (a stop handled just before this
        tick, a blocking connect's standstill) did not hold for the whole of it. Taken as
        the latest, the model misses what the one before did: a full-command burst cut by a
        stop reads as half its impulse, the leg coasts on past the model, and the next edge,
        signed by the nearer boundary, is counted the wrong way (a pulse)."""
        c = self.command if self.enabled else 0
        if self._changed:
            whole = self._since_sensed(now_us)
            if whole > 0:
                c = (self._held + c * (whole - self._piece_at)) // whole
        self._sensed_us = now_us
        self._held = 0
        self._piece_at = 0
        self._changed = False
        return c

    def _since_sensed(self, now_us):
        """Time since the last sense(), in 100 µs (at most 2 s)."""
        d = ticks_diff(now_us, self._sensed_us) // _HELD_UNIT_US
        return 0 if d < 0 else (_HELD_MAX if d > _HELD_MAX else d)

    def _carry(self, command):
        """The ESCON is driven with `command` (0 while disabled) from now on."""
        was = self.command if self.enabled else 0
        if command != was:
            at = self._since_sensed(self._ticks_us())
            self._held += was * (at - self._piece_at)
            self._piece_at = at
            self._changed = True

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
                lead = (speed - self.feed_forward) * self.est.lag_ms // d  # learned lag
        lim = self.est.v_out if lead > 0 else self.est.v_in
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
        elif self._follow_ms > 0:
            self._follow_ms -= ta
            d = self.feed_forward * ta * 1000
            t = self.target_mp + (d // SPEED_US_PER_MP if d >= 0 else -(-d // SPEED_US_PER_MP))
            lo = self.soft_min * MILLI
            hi = self.soft_max * MILLI
            self.target_mp = lo if t < lo else (hi if t > hi else t)
        else:
            # the set points stopped coming: the target stands, so its speed is 0 (a speed
            # fed forward to a standing target pushes the leg off it, the position loop's
            # hold band pulls it back: a limit cycle inside one half pitch, no edge)
            self.feed_forward = 0
            self.lead = 0
        e = self.target_mp - self.position_mp
        if not self.feed_forward and -_HOLD_BAND_MP < e < _HOLD_BAND_MP:
            e = 0  # a standing target, reached: hold still
        v = self.position_pid.update(e) + self.feed_forward
        if v > 0:
            lim = self.est.v_out
            self.speed_set = lim if v > lim else v
        else:
            lim = self.est.v_in
            self.speed_set = -lim if v < -lim else v

    def speed_step(self):
        """Speed loop: feed-forward of the set point (+ the lag's lead) over the learned speed
        of its direction, plus PID on the measured speed. The hall speed (a pitch over the
        time across the last three edges) is a poor measure when the leg turns near an edge:
        two edges close together read as a large speed, whose correction starts a limit
        cycle. So the measured speed the PID sees is kept within a tenth of full speed of the
        modelled one (the model's speed is learned from the hall: the measurement corrects
        it, on a longer time scale)."""
        v = self.speed_set
        if v == 0 and self.position_pid.e == 0:
            self.speed_pid.reset()  # on target: stand still, no integral creep
            self.apply(0)
            return
        est = self.est
        m = est.model
        d = est.v_out // 10
        meas = self.speed
        meas = m + d if meas > m + d else (m - d if meas < m - d else meas)
        y = self.speed_pid.update(v - meas)
        f = v + self.lead
        self.apply(self._slewed(f * FULL // (est.v_out if f > 0 else est.v_in) + y))

    def _slewed(self, c):
        """Command c, limited at a reversal: against the leg's modelled motion (or from
        standstill) it rises from the last command, or from 0 across it, by at most
        slew_step; with the motion, and towards standstill, it is not limited."""
        step = self.slew_step
        if step:
            p = self.command
            m = self.est.model  # the leg's modelled speed: the old way still, or standing
            if c > 0 and m <= 0:
                lo = p if p > 0 else 0
                if c > lo + step:
                    return lo + step
            elif c < 0 and m >= 0:
                hi = p if p < 0 else 0
                if c < hi - step:
                    return hi - step
        return c

    def apply(self, command):
        """Send a command to the ESCON, never past the soft range (SPEC §9.3): towards an
        edge of the range, at most the speed that stops in the room left (braking), and
        nothing at or past it."""
        if command > FULL:
            command = FULL
        elif command < -FULL:
            command = -FULL
        if not self.homing:
            if command > 0:
                room = self.soft_max * MILLI - _BRAKE_MARGIN_MP - self.position_mp
                if room <= 0 or self.count >= self.soft_max:
                    command = 0
                else:
                    c = self._brake(room, self.est.v_out)
                    command = c if command > c else command
            elif command < 0:
                room = self.position_mp - self.soft_min * MILLI - _BRAKE_MARGIN_MP
                if room <= 0 or self.count <= self.soft_min:
                    command = 0
                else:
                    c = self._brake(room, self.est.v_in)
                    command = -c if command < -c else command
        if self.enabled:
            self._carry(command)
            self.drive.command(command)
        self.command = command

    def _brake(self, room_mp, v_full):
        """The largest command (0 … FULL) whose speed stops within room_mp over brake_ms."""
        if room_mp > 1000000:
            return FULL  # a metre away (integer range: room · 127 < 2**30)
        v = room_mp * 127 // (10 * self.brake_ms)  # speed units: mp · 12.7 / ms
        if v >= v_full:
            return FULL
        return v * FULL // v_full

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
        self._carry(0)
        self.enabled = on
        self.command = 0
        self.speed_set = 0
        self.stalled = False
        self._driven_sign = 0
        self.driven_ms = 0
        self._driven_mp = 0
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

    def zero(self, at_stop=True):
        """Homed: against the retracted end stop (the estimator reads the hall level there);
        at_stop False: the power-up position, counted as 0 until homed."""
        self.est.zero(at_stop)
        self.position_mp = 0
        self.count = 0
        self.target_mp = self.set_point_mp = 0
