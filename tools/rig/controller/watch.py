"""The controller's watch on its boards' streams (SPEC §9.3: each motor board's
P_Controller_State and the IMU's stream are heartbeats in DRIVE)."""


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
