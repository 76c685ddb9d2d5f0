"""Shared helpers for the emulator tests: a lockstep rig with a host that records the wire."""

import json

from host_emulator.lockstep import Lockstep

# BNO055 options for a test that needs the fused orientation to be the truth and the
# accelerometer at the boat's centre of rotation (the default is the chip's own fusion, 0.5 m
# up: host_emulator/bno055/fusion.py, test_bno055_fusion.py)
IDEAL_IMU = {"fusion": "ideal", "lever_arm_m": (0.0, 0.0, 0.0)}


def closing(make):
    """For a fixture (`yield from closing(Rig)`): a factory of make(...) objects, each closed
    after the test."""
    made = []

    def factory(*args, **kwargs):
        x = make(*args, **kwargs)
        made.append(x)
        return x

    try:
        yield factory
    finally:
        for x in made:
            x.close()


def recorder(messages, now_ms):
    """A bus callback that appends (now_ms(), topic, JSON body or raw bytes) to `messages`."""

    def record(topic, payload):
        try:
            body = json.loads(payload)
        except ValueError:
            body = payload
        messages.append((now_ms(), topic, body))

    return record


# The secrets file of site/thesis-rig.json's users, as the site, broker and controller tests
# write it (a password per board and the controller's user)
THESIS_SECRETS = {
    "wifi": {"password": "wifi-secret"},
    "mqtt": {
        "motor1": "p1",
        "motor2": "p2",
        "motor3": "p3",
        "imu": "pi",
        "imu2": "pt",
        "host": "ph",
    },
}


class Rig:
    """A lockstep emulator with one motor board and a host client on the bus."""

    def __init__(self, config=None, positions_mm=(30.0, 50.0), ticks_offset_ms=0, **actuator):
        self.ls = Lockstep(ticks_offset_ms=ticks_offset_ms)
        self.messages = []  # (t_ms, topic, payload dict or raw bytes)
        self.ls.host.subscribe("stewart/#", recorder(self.messages, lambda: self.ls.now_ms))
        self.board = self.ls.add_motor_board(config, positions_mm, **actuator)
        self.node = self.board.node
        self.name = self.node.name
        assert self.run(2000, lambda: self.node.link.connected), "board did not connect"

    def close(self):
        self.ls.close()

    def reboot(self):
        """The board resets (a watchdog bite) and boots again; the legs stay where they are."""
        self.ls.reboot(self.board)
        self.node = self.board.node
        assert self.run(2000, lambda: self.node.link.connected), "board did not connect"

    # -- driving it -------------------------------------------------------------------------
    def run(self, ms, until=None):
        return self.ls.run(ms, until)

    def send(self, cmd, node=None, **extra):
        topic = "stewart/node/%s/cmd" % node if node else "stewart/cmd"
        self.ls.host.publish(topic, json.dumps(dict(cmd=cmd, **extra)))
        self.run(20)

    def publish(self, topic, payload):
        self.ls.host.publish(
            topic, payload if isinstance(payload, (str, bytes)) else json.dumps(payload)
        )

    def setpoints(self, legs, dot=None, stamp=0.0):
        sp = [100.0] * 6
        for leg, v in legs.items():
            sp[leg - 1] = v
        body = {"stamp": stamp, "set_point": sp}
        if dot is not None:
            d = [0.0] * 6
            for leg, v in dot.items():
                d[leg - 1] = v
            body["set_point_dot"] = d
        self.publish("stewart/setpoints", body)

    # -- reading the wire -------------------------------------------------------------------
    @property
    def state(self):
        return self.board.state

    def status(self):
        for _, topic, body in reversed(self.messages):
            if topic == "stewart/node/%s/status" % self.name:
                return body
        return None

    def errors(self, since=0):
        return [
            b
            for t, topic, b in self.messages
            if topic == "stewart/node/%s/error" % self.name and t >= since
        ]

    def on(self, topic, since=0):
        return [b for t, tp, b in self.messages if tp == topic and t >= since]

    def counts(self):
        return self.board.counts()

    def true_pulses(self):
        return [a.position_pulses for a in self.board.actuators]

    def home(self, timeout_ms=60000):
        self.send("home")
        assert self.run(timeout_ms, lambda: self.state == "IDLE"), "homing did not finish"

    def park(self, timeout_ms=10000):
        park = self.node.motion["park"]
        return self.run(
            timeout_ms,
            lambda: (
                all(abs(c - park) <= 0 for c in self.counts())
                and all(abs(ch.speed) == 0 for ch in self.node.channels)
            ),
        )
