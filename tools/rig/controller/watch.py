"""The controller's watch on its boards' streams (SPEC §9.3: each motor board's
P_Controller_State and the IMU's stream are heartbeats in DRIVE), and the round trip to
the motor boards (the prediction's lead)."""

import collections


class Heartbeats:
    """When each stream (a name: a motor board's node, "imu") was last heard, and, while
    armed, the longest silence seen on each (s: the figures the bounds are set from)."""

    def __init__(self):
        self.last = {}  # name -> host time last heard
        self.worst = {}  # name -> longest silence while armed (s)
        self.armed_at = None

    def arm(self, now):
        """Start watching: every stream's silence counts from now at the earliest."""
        self.armed_at = now
        self.worst = {}

    def disarm(self):
        self.armed_at = None

    def heard(self, name, now):
        if self.armed_at is not None:
            self.worst[name] = max(self.worst.get(name, 0.0), self.silent(name, now))
        self.last[name] = now

    def silent(self, name, now):
        """How long the stream has been silent (s), since it was armed at the earliest."""
        last = self.last.get(name)
        since = (
            self.armed_at
            if last is None or (self.armed_at is not None and last < self.armed_at)
            else last
        )
        return 0.0 if since is None else now - since

    def worst_ms(self):
        return {k: round(v * 1000, 1) for k, v in sorted(self.worst.items())}


class RoundTrips:
    """The round trip to each motor board, through one leg of it: the board echoes its target
    in P_Controller_State, so the time since that value was sent (only if exactly one recent
    set point matches it). Each board's control tick has its own phase: the lead uses the
    mean over the boards of each one's shortest recent round trip."""

    def __init__(self, legs):
        self._sent = {leg: collections.deque(maxlen=64) for leg in legs}  # (set point, t)
        self._rtt = {leg: collections.deque(maxlen=50) for leg in legs}

    def sent(self, set_point, now):
        """A stewart/setpoints message went out (its six set points, as sent)."""
        for leg, q in self._sent.items():
            q.append((set_point[leg - 1], now))

    def echoed(self, leg, sp, now):
        """Leg `leg` reported set point `sp`: whether that measured a round trip."""
        sent = self._sent.get(leg)
        if sent is None or not isinstance(sp, (int, float)):
            return False
        hits = [k for k, (x, _) in enumerate(sent) if abs(x - sp) < 0.0011]
        if len(hits) != 1:
            return False
        k = hits[0]
        self._rtt[leg].append(now - sent[k][1])
        for _ in range(k + 1):
            sent.popleft()
        return True

    def mean_of_shortest(self):
        """The mean over the boards of each one's shortest recent round trip (s), or None
        before every board has one."""
        mins = [min(r) for r in self._rtt.values() if r]
        if len(mins) < len(self._rtt):
            return None
        return sum(mins) / len(mins)
