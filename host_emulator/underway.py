"""A boat underway: any sea source (host_emulator.sea) on a boat that moves through the water,
changes course (turns) and speed, with the centripetal and surge accelerations that follow.

    boat = Underway(SineSea(), speed_m_s=2.0, turns=Zigzag(5.0, 30.0, 90.0, rate_deg_s=6.0))
    underway()        # the preset: that one

Frames and conventions are sea.py's (world z up, body x forward, y left, z up).
"""

import math

from host_emulator.sea import MotionSource, MotionState, SineSea, Turn, smoothstep


class Zigzag:
    """Turns that alternate: `degrees` one way from first_s, back the other way every_s
    later, and so on (a boat that keeps its mean course); each a Turn of `rate_deg_s`."""

    def __init__(self, first_s, every_s, degrees, rate_deg_s=6.0, ramp_s=3.0):
        self.turn = Turn(0.0, degrees, rate_deg_s, ramp_s)
        if every_s < self.turn.duration:
            raise ValueError("every_s is shorter than a turn (%.1f s)" % self.turn.duration)
        self.first = first_s
        self.every = every_s

    def at(self, t):
        u = t - self.first
        if u <= 0:
            return 0.0, 0.0, 0.0
        k = int(u // self.every)
        y, dy, ddy = self.turn.at(u - k * self.every)
        if k % 2:  # on the way back: from the turned course towards the first
            full = self.turn.at(self.turn.duration)[0]
            return full - y, -dy, -ddy
        return y, dy, ddy


class SpeedChange:
    """The boat's speed through the water changes by `delta_m_s` from start_s over
    duration_s (smoothstep: the surge acceleration starts and ends at zero, peaks at
    1.5·delta/duration)."""

    def __init__(self, start_s, delta_m_s, duration_s):
        self.start, self.delta, self.duration = start_s, delta_m_s, duration_s

    def at(self, t):
        """(speed added, surge acceleration) at t."""
        u = (t - self.start) / self.duration
        if u <= 0:
            return 0.0, 0.0
        if u >= 1:
            return self.delta, 0.0
        s, ds, _ = smoothstep(u)
        return self.delta * s, self.delta * ds / self.duration


class Underway(MotionSource):
    """A boat moving through the water at `speed_m_s` (+ the SpeedChanges), on the course
    of its heading (no leeway), rolling, pitching and heaving as `sea` (a source) says;
    `turns` (a Turn or Zigzag, or None) change its course on top of the sea's yaw. Its
    centre of rotation accelerates with the surge v' along the heading and the centripetal
    v·ψ' to the side the boat turns (left for ψ' > 0): acc_world gains
    (v'·cosψ − v·ψ'·sinψ, v'·sinψ + v·ψ'·cosψ, 0)."""

    def __init__(self, sea, speed_m_s=2.0, turns=None, speed_changes=()):
        self.sea = sea
        self.speed = speed_m_s
        self.turns = turns
        self.speed_changes = tuple(speed_changes)

    def speed_at(self, t):
        """(speed through the water m/s, surge acceleration m/s²) at t."""
        v, dv = self.speed, 0.0
        for c in self.speed_changes:
            a, b = c.at(t)
            v, dv = v + a, dv + b
        return v, dv

    def state(self, t_s):
        s = self.sea.state(t_s)
        yaw, dyaw = s.yaw, s.dyaw
        dd = s.dd
        if self.turns is not None:
            ty, tdy, tddy = self.turns.at(t_s)
            yaw, dyaw, dd = yaw + ty, dyaw + tdy, (dd[0], dd[1], dd[2] + tddy)
        v, dv = self.speed_at(t_s)
        cy, sy = math.cos(yaw), math.sin(yaw)
        a = s.acc_world
        acc = (a[0] + dv * cy - v * dyaw * sy, a[1] + dv * sy + v * dyaw * cy, a[2])
        return MotionState(
            t_s, s.roll, s.pitch, yaw, s.droll, s.dpitch, dyaw, acc, s.heave, s.heave_rate, dd
        )


def underway(sea=None, speed_m_s=2.0):
    """The preset: the thesis' sine sea on a boat at 2 m/s that turns 90° at 6 °/s from 5 s
    and back 30 s later, and so on (each turn 18 s: 15 s at 6 °/s and two 3 s ramps; the
    turn's centripetal acceleration v·ψ' = 2 · 0.105 = 0.21 m/s²)."""
    return Underway(sea or SineSea(), speed_m_s, Zigzag(5.0, 30.0, 90.0, 6.0))
