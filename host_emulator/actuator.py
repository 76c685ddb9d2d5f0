"""Moteck ID10 linear actuator behind a Maxon ESCON 50/5 in speed mode, with its hall sensor.

- Set value (SPEC §2/§3): PWM duty 10 % = standstill … 90 % = full speed `v_max_mm_s`
  extending (72.1 mm/s datasheet, 57.5 at full load, 112 mm/s measured), `retract_ratio`
  times that retracting (a loaded leg); a duty outside 10 … 90 %, a PWM frequency the
  ESCON cannot read (its PWM input takes 10 Hz … 5 kHz) or no PWM at all means standstill;
  DIR low = extend; enable low = disabled (the motor runs down).
- The ESCON's speed loop and the motor answer like a first-order lag `lag_ms`, optionally
  after a dead time `dead_ms`; `gain` scales the speed (mismatch between actuators).
- End stops at 0 and `stroke_mm` (457 mm).
- Hall: the level is a function of the position (FACTS F): high on the first `hall_duty`
  of each 1.27 mm pitch, low on the rest; the pitches start at `hall_phase` · p from the
  retracted end stop. Both edges sit at fixed positions. `bounce` adds that many extra
  low/high chatters after each falling edge, within `bounce_us`.

The firmware is told none of these numbers (SPEC: it reads board.json's nominal speed and
learns the rest): `spread()` draws them per actuator from a seeded range.
"""

import math
import random

ESCON_PWM_HZ = (10, 5000)
DATASHEET_MM_S = 72.1  # no-load speed at 90 % duty (SPEC §2)
# Identical actuators at the board's nominal speed: the comparison case (`--ideal`).
IDEAL = {"retract_ratio": 1.0, "lag_ms": 30.0, "hall_duty": 0.5, "hall_phase": 0.0}
# Ranges of spread(): a real ID10 behind its ESCON, loaded or not, tuned or not.
WIDE = {
    "v_max_mm_s": (55.0, 150.0),
    "retract_ratio": (0.6, 1.0),
    "lag_ms": (20.0, 60.0),
    "hall_duty": (0.4, 0.6),
    "hall_phase": (0.0, 1.0),
}
# A loaded platform of datasheet actuators: units 12 % apart, retracting at 0.75–0.95 of
# their extending speed, the ESCONs' lags and the hall magnets as they come.
REALISTIC = dict(
    WIDE, v_max_mm_s=(DATASHEET_MM_S * 0.94, DATASHEET_MM_S * 1.06), retract_ratio=(0.75, 0.95)
)


def spread(seed, n, ranges=REALISTIC, **fixed):
    """n actuators' parameters (dicts of Actuator keywords), drawn uniformly from `ranges`
    with random.Random(seed); `fixed` overrides a key for all of them (e.g. v_max_mm_s)."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        p = {k: rng.uniform(lo, hi) for k, (lo, hi) in sorted(ranges.items())}
        p.update(fixed)
        out.append(p)
    return out


def ideal(n, v_max_mm_s):
    return [dict(IDEAL, v_max_mm_s=v_max_mm_s) for _ in range(n)]


class Actuator:
    def __init__(
        self,
        board,
        pwm_pin,
        dir_pin,
        enable_pin,
        hall_pin,
        *,
        v_max_mm_s=112.0,
        lag_ms=30.0,
        dead_ms=0.0,
        gain=1.0,
        retract_ratio=1.0,
        hall_duty=0.5,
        hall_phase=0.0,
        stroke_mm=457.0,
        pulse_mm=1.27,
        position_mm=0.0,
        bounce=0,
        bounce_us=800,
        seed=0,
        name="leg",
    ):
        self.board = board
        self.name = name
        self._pwm_pin = pwm_pin
        self._pwm_gpio = board.gpio(pwm_pin)  # a board keeps its Gpio objects (resets too)
        self._dir = board.gpio(dir_pin)
        self._enable = board.gpio(enable_pin)
        self._hall = board.gpio(hall_pin)
        self.v_max_mm_s = v_max_mm_s
        self.lag_s = lag_ms / 1000
        self.dead_us = int(dead_ms * 1000)
        self.gain = gain
        self.retract_ratio = retract_ratio
        self.hall_duty = hall_duty
        self.hall_phase = hall_phase
        self._phase_mm = hall_phase * pulse_mm
        self._high_mm = hall_duty * pulse_mm  # the high part of each pitch
        self.stroke_mm = stroke_mm
        self.pulse_mm = pulse_mm
        self.x = float(position_mm)  # mm from the retracted end
        self.v = 0.0  # mm/s
        self.bounce = bounce
        self.bounce_us = bounce_us
        self._rng = random.Random(seed)
        self._later = []  # (t_us, level) of bounce edges past the current step
        self._decay = {}  # step length (µs) -> exp(-dt / lag)
        self._sv_key = None  # the board's pin_changes when set_value was computed, its result
        self._sv = 0.0
        self._delayed = []  # (t_us, set value) waiting out the dead time
        self._cmd = 0.0
        self.jammed = False  # stuck: no motion whatever the set value (a stall, for tests)
        self.falling_edges = 0  # true falling edges emitted (without bounce)
        self.edges = 0  # true edges emitted, both kinds (without bounce)
        self.trace = None  # set to a list to record (t_us, x_mm, v_mm_s, set value)
        self._set_half(self._half(self.x))
        self._hall.ext_level = 1 if self._m % 2 == 0 else 0

    # -- the ESCON's reading of its inputs -----------------------------------------------------
    def set_value(self):
        """Speed the ESCON is asked for, mm/s (signed), from the pins right now (recomputed
        only when a pin of the board changed, board.Gpio's pin_changes: it is read every
        step)."""
        changes = self.board.pin_changes
        if changes == self._sv_key:
            return self._sv
        self._sv_key = changes
        self._sv = v = self._set_value()
        return v

    def _set_value(self):
        if self._enable.level() == 0:
            return 0.0
        pd = self.board.pwm_duty(self._pwm_pin)
        if pd is None:
            return 0.0
        duty, freq = pd
        if not ESCON_PWM_HZ[0] <= freq <= ESCON_PWM_HZ[1] or not 0.1 <= duty <= 0.9:
            return 0.0
        v = (duty - 0.1) / 0.8 * self.v_max_mm_s * self.gain
        return -v * self.retract_ratio if self._dir.level() else v

    def _command(self, t_us):
        sv = self.set_value()
        if not self.dead_us:
            return sv
        if not self._delayed or self._delayed[-1][1] != sv:
            self._delayed.append((t_us + self.dead_us, sv))
        while len(self._delayed) > 1 and self._delayed[1][0] <= t_us:
            self._delayed.pop(0)
        head_t, head_v = self._delayed[0]
        if head_t <= t_us:
            self._cmd = head_v
        return self._cmd

    # -- motion -----------------------------------------------------------------------------------
    def _half(self, x):
        """Index of the hall's half pitch at x (mm): level high where it is even."""
        k = math.floor((x - self._phase_mm) / self.pulse_mm)
        r = x - self._phase_mm - k * self.pulse_mm
        return 2 * k + (1 if r >= self._high_mm else 0)

    def _boundary(self, m):
        """Where half pitch m starts (mm)."""
        return self._phase_mm + (m >> 1) * self.pulse_mm + (self._high_mm if m & 1 else 0.0)

    def _level(self, x):
        return 1 if self._half(x) % 2 == 0 else 0

    @property
    def position_pulses(self):
        return self.x / self.pulse_mm

    @property
    def half(self):
        """The index of the hall's half pitch the actuator is in (ground truth: a count that
        keeps its offset to it has lost no edge)."""
        return self._m

    def step(self, t0, t1):
        # every step of every actuator (6 x 200/s and more): attributes read once
        if self.dead_us:
            vc = self._command(t0)
        elif self.board.pin_changes == self._sv_key:  # set_value()'s cached case, inline
            vc = self._sv
        else:
            vc = self.set_value()
        if self.jammed:
            self.v = vc = 0.0
        v0 = self.v
        later = self._later
        if vc == 0.0 and v0 == 0.0 and not later:  # standing still
            if self.trace is not None:
                self.trace.append((t1, self.x, 0.0, 0.0))
            return ()
        dt_us = t1 - t0
        dt = dt_us / 1e6
        lag = self.lag_s
        a = self._decay.get(dt_us)
        if a is None:  # the lag's decay over this step length (a handful of lengths recur)
            a = math.exp(-dt / lag) if lag > 0 else 0.0
            if len(self._decay) < 64:
                self._decay[dt_us] = a
        x0 = self.x
        v1 = vc + (v0 - vc) * a
        x1 = x0 + vc * dt + (v0 - vc) * lag * (1 - a)
        if x1 <= 0.0:
            x1, v1 = 0.0, max(v1, 0.0) if vc > 0 else 0.0
        elif x1 >= self.stroke_mm:
            x1, v1 = self.stroke_mm, min(v1, 0.0) if vc < 0 else 0.0
        self.x = x1
        self.v = v1
        if self.trace is not None:
            self.trace.append((t1, x1, v1, vc))
        events = None
        if later:
            events = [e for e in later if e[0] <= t1]
            self._later = [e for e in later if e[0] > t1]
        m = self._m
        inside = self._lo <= x1 < self._hi
        i1 = m if inside else self._half(x1)
        # a turn needs the speed and the command non-zero and of opposite signs (most steps:
        # no call)
        turn = self._turn_s(v0, vc, dt) if (v0 < 0.0) != (vc < 0.0) and v0 and vc else None
        if turn is None:
            if i1 != m:
                if events is None:
                    events = []
                self._crossings(t0, t1, 0.0, dt, x0, v0, vc, i1, events)
        else:  # the motion turns inside the step: edges on the way there and back
            if events is None:
                events = []
            xt = self._at(turn, x0, v0, vc)
            self._crossings(t0, t1, 0.0, turn, x0, v0, vc, self._half(xt), events)
            self._crossings(t0, t1, turn, dt, x0, v0, vc, i1, events)
        if not inside or self._m != i1:
            self._set_half(i1)
        return events or ()

    def _set_half(self, m):
        self._m = m
        self._lo = self._boundary(m)  # the half's extent: no floor() while inside it
        self._hi = self._boundary(m + 1)

    def _at(self, s, x0, v0, vc):
        """Position s seconds into the step (the lag's exact solution, inside the stroke)."""
        if self.lag_s <= 0:
            x = x0 + vc * s
        else:
            x = x0 + vc * s + (v0 - vc) * self.lag_s * (1 - math.exp(-s / self.lag_s))
        return min(max(x, 0.0), self.stroke_mm)

    def _turn_s(self, v0, vc, dt):
        """When (s into the step) the speed crosses zero, if it does inside the step."""
        if self.lag_s <= 0 or v0 == 0.0 or vc == 0.0 or (v0 > 0) == (vc > 0):
            return None
        s = self.lag_s * math.log((v0 - vc) / -vc)
        return s if 0.0 < s < dt else None

    def _crossings(self, t0, t1, sa, sb, x0, v0, vc, i_end, events):
        """The hall edges between sa and sb (s into the step, the motion monotonic there)
        from half self._m to i_end, each at its time (Newton on the lag's solution)."""
        i0 = self._m
        if i_end == i0:
            return
        self._m = i_end
        up = i_end > i0
        xa = self._at(sa, x0, v0, vc)
        xb = self._at(sb, x0, v0, vc)
        lag = self.lag_s
        stroke = self.stroke_mm
        for m in range(i0 + 1, i_end + 1) if up else range(i0, i_end, -1):
            b = self._boundary(m)
            s = sa + (b - xa) / (xb - xa) * (sb - sa) if xb != xa else sa
            for _ in range(3):  # Newton on x(s) = b (x(s): _at's, with this e)
                if lag > 0:
                    e = math.exp(-s / lag)
                    x = x0 + vc * s + (v0 - vc) * lag * (1 - e)
                else:
                    e = 0.0
                    x = x0 + vc * s
                v = vc + (v0 - vc) * e
                if v == 0.0:
                    break
                s -= (min(max(x, 0.0), stroke) - b) / v
                s = min(max(s, sa), sb)
            tb = t0 + int(s * 1e6)
            level = (1 if m % 2 == 0 else 0) if up else (1 if (m - 1) % 2 == 0 else 0)
            events.append((tb, self._hall, level))
            self.edges += 1
            if level == 0:
                self.falling_edges += 1
                self._chatter(tb, t1, events)

    def _chatter(self, t, t1, events):
        for _ in range(self.bounce):
            for level in (1, 0):
                t += self._rng.randint(20, max(21, self.bounce_us // (2 * self.bounce)))
                (events if t <= t1 else self._later).append((t, self._hall, level))


def motor_board_actuators(
    board, pins, positions_mm=(0.0, 0.0), names=("A", "B"), params=None, **kw
):
    """The two actuators of a motor board wired as `pins` (motor.defaults.PINS layout);
    params: a keyword dict per actuator (spread()), over kw."""
    return [
        Actuator(
            board,
            pins["pwm"][k],
            pins["dir"][k],
            pins["enable"],
            pins["hall"][k],
            position_mm=positions_mm[k],
            name=names[k],
            **dict(kw, **(params[k] if params else {})),
        )
        for k in range(2)
    ]
