"""Probes on unmodified firmware objects, for measurements the firmware does not make itself.

Latency from an IMU sample to the PWM update it causes:
- `probe_imu(node, clock, sink)`: `sink("sample", stamp, t_us)` when the IMU node read the
  sample it then publishes with header.stamp = `stamp` (t_us: the start of its read);
- `probe_motor(node, clock, sink)`: `sink("pwm", stamp, t_us)` at the end of the first
  control tick (which writes the PWM duty) after the motor node took in a set point whose
  `stamp` is that IMU stamp.
Both wrap instance attributes only (the node's own methods and its handler table); the
firmware's code is untouched. Stamps are rounded to the 1 ms they are sent with.

`ActuatorTrace(actuators, every_ms, sink)`: a world device that reports the actuators'
positions `sink(t_us, [x_mm, ...])` on a fixed grid (the ground truth of a real-time run).
"""

import re


_STAMP = re.compile(rb'"stamp"\s*:\s*(-?[0-9.eE+-]+)')


_last = [None, None]  # the last set point message searched and its stamp: the three motor
# boards take in the same message one after another


def _stamp(msg):
    """The set point's "stamp", rounded to ms (a regular expression: the probe runs with every
    set point on every board, and the node has parsed the JSON already), or None."""
    if msg == _last[0]:
        return _last[1]
    _last[0] = bytes(msg) if isinstance(msg, bytearray) else msg
    _last[1] = stamp = _search_stamp(msg)
    return stamp


def _search_stamp(msg):
    m = _STAMP.search(msg if isinstance(msg, (bytes, bytearray)) else msg.encode())
    if m is None:
        return None
    try:
        return round(float(m.group(1)), 3)
    except ValueError:
        return None


def probe_imu(node, clock, sink):
    sample = node.sample
    publish_raw = node.publish_raw  # with every sample, in every mode (beside stewart/imu)
    read_us = [0]

    def timed_sample(now):
        read_us[0] = clock.now_us()
        sample(now)

    def timed_publish_raw(stamp):
        sink("sample", round(stamp, 3), read_us[0])
        publish_raw(stamp)

    node.sample = timed_sample
    node.publish_raw = timed_publish_raw


def probe_motor(node, clock, sink):
    topic = (node.prefix + "/setpoints").encode()
    handler = node._handlers[topic]
    control_tick = node.control_tick
    pending = []

    def timed_setpoints(msg):
        handler(msg)
        stamp = _stamp(msg)
        if stamp is not None:
            pending.append(stamp)

    def timed_tick(now_us, now_ms):
        control_tick(now_us, now_ms)
        if pending:
            t = clock.now_us()
            for stamp in pending:
                sink("pwm", stamp, t)
            del pending[:]

    node._handlers[topic] = timed_setpoints
    node.control_tick = timed_tick


class Latency:
    """Pairs "sample" and "pwm" events by stamp: IMU sample -> PWM update, in ms."""

    def __init__(self):
        self.sample_us = {}
        self.ms = []
        self.recording = True

    def __call__(self, kind, stamp, t_us):
        if kind == "sample":
            self.sample_us[stamp] = t_us
        elif self.recording:
            t0 = self.sample_us.get(stamp)
            if t0 is not None:
                self.ms.append((t_us - t0) / 1000)


class ActuatorTrace:
    def __init__(self, actuators, every_ms, sink):
        self.actuators = actuators
        self.every_us = int(every_ms * 1000)
        self.sink = sink
        self._next = 0

    def step(self, t0, t1):
        if t1 >= self._next:
            self._next = t1 - t1 % self.every_us + self.every_us
            self.sink(t1, [a.x for a in self.actuators])
        return ()
