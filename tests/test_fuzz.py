"""Fuzzing the boards' intake with a seeded generator: every topic a board subscribes to gets
FUZZ_N payloads (mutated valid messages and raw garbage), straight into the node's message
handler, and the link's packet reader gets FUZZ_N random byte streams.

What must hold for every payload: no exception escapes, nothing is an "internal error",
no leg's target leaves the soft range, and a set point is taken exactly when an oracle of the
test's own (SPEC §9.3: six finite entries in the soft range, optional set_point_dot of six
finite entries in ±1000) says the whole pose is valid; a refused one changes nothing."""

import copy
import json
import math
import random

import pytest

from host_emulator import runtime
from support import Rig
from test_motor_states import driving as drive

FUZZ_N = 10000
SEED = 20261217
SOFT = (0, 354)  # SPEC §9.3 default soft range, pulses

_WEIRD = [
    None,
    True,
    False,
    "",
    "1",
    "nan",
    [],
    {},
    [1],
    {"a": 1},
    0,
    -0.0,
    1e308,
    -1e308,
    float("inf"),
    float("-inf"),
    float("nan"),
    2**64,
    -(2**64),
    354.0001,
    -0.0001,
    354,
    0,
    1e-320,
    "x" * 300,
]


def weird(rnd):
    if rnd.random() < 0.5:
        return copy.deepcopy(rnd.choice(_WEIRD))
    return rnd.uniform(-500, 900) if rnd.random() < 0.7 else rnd.randint(-10, 400)


def mutate(rnd, body):
    """A copy of a JSON-able dict with a few random changes."""
    d = json.loads(json.dumps(body))
    for _ in range(rnd.randint(1, 3)):
        r = rnd.random()
        keys = list(d)
        if r < 0.15 and keys:
            del d[rnd.choice(keys)]
        elif r < 0.25:
            d[rnd.choice(["pad", "set_point ", "P", "cmd", "stamp", "duty"])] = weird(rnd)
        elif keys:
            k = rnd.choice(keys)
            v = d[k]
            if isinstance(v, list) and v and rnd.random() < 0.8:
                if rnd.random() < 0.2:
                    v = v[: rnd.randint(0, len(v))] if rnd.random() < 0.5 else v + [weird(rnd)]
                else:
                    v[rnd.randrange(len(v))] = weird(rnd)
                d[k] = v
            else:
                d[k] = weird(rnd)
    return d


def encode(rnd, body):
    """The payload as bytes: usually JSON (NaN/Infinity as Python writes them), sometimes
    damaged on the byte level."""
    raw = json.dumps(body).encode()
    r = rnd.random()
    if r < 0.05:
        return raw[: rnd.randint(0, len(raw))]
    if r < 0.08:
        return bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 40)))
    if r < 0.10:
        return raw.replace(b'"', b"'")
    if r < 0.12:
        return json.dumps([body]).encode()
    return raw


def finite_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def pose_valid(body):
    """The oracle: is this stewart/setpoints message a pose every board takes?"""
    if not isinstance(body, dict) or set(body) - {"stamp", "set_point", "set_point_dot"}:
        return False
    sp = body.get("set_point")
    if not (
        isinstance(sp, list)
        and len(sp) == 6
        and all(finite_number(x) and SOFT[0] <= x <= SOFT[1] for x in sp)
    ):
        return False
    if "stamp" in body and not (finite_number(body["stamp"]) and abs(body["stamp"]) <= 1e10):
        return False
    spd = body.get("set_point_dot")
    if spd is not None and not (
        isinstance(spd, list)
        and len(spd) == 6
        and all(finite_number(x) and -1000 <= x <= 1000 for x in spd)
    ):
        return False
    return True


@pytest.fixture(scope="module")
def driving():
    """A motor board in DRIVE. Module-scoped, so set up before conftest's isolated_runtime
    takes its snapshot: it restores the runtime itself."""
    before = runtime.snapshot()
    r = Rig()
    try:
        drive(r)
        yield r
    finally:
        r.close()
        runtime.restore(before)


def internal_errors(rig):
    return [e for e in rig.errors() if "internal error" in e.get("error", "")]


def deliver(rig, topic, payload):
    rig.node.on_message(topic.encode(), payload)  # what the link hands the node


def test_setpoints_fuzz_one_pose_taken_exactly_when_valid(driving):
    rig, rnd = driving, random.Random(SEED)
    node = rig.node
    legs = [ch.motor for ch in node.channels]
    taken = refused = 0
    for n in range(FUZZ_N):
        base = {"stamp": n / 100, "set_point": [rnd.uniform(0, 354) for _ in range(6)]}
        if rnd.random() < 0.5:
            base["set_point_dot"] = [rnd.uniform(-50, 50) for _ in range(6)]
        body = mutate(rnd, base) if rnd.random() < 0.9 else base
        payload = encode(rnd, body)
        try:
            parsed = json.loads(payload)
        except ValueError:
            parsed = None
        before = [ch.set_point_mp for ch in node.channels]
        deliver(rig, "stewart/setpoints", payload)
        after = [ch.set_point_mp for ch in node.channels]
        if parsed is not None and pose_valid(parsed):
            assert after == [int(parsed["set_point"][leg - 1] * 1000 + 0.5) for leg in legs], body
            taken += 1
        else:
            assert after == before, body  # refused whole: this board's entries untouched
            refused += 1
        assert all(SOFT[0] * 1000 <= ch.target_mp <= SOFT[1] * 1000 for ch in node.channels)
    assert taken > 500 and refused > 5000  # the generator reaches both sides
    assert not internal_errors(rig)
    assert node.state_name() == "DRIVE"


@pytest.mark.parametrize(
    "topic, base",
    [
        (
            "stewart/M1/P_Controller_Setting",
            {"p": 12.0, "i": 0.0, "d": 0.0, "i_clamp": 0.0, "antiwindup": True, "set_point": 120.0},
        ),
        (
            "stewart/M2/V_Controller_Setting",
            {"p": 225.0, "i": 100.0, "d": 0.0, "i_clamp": 15.0, "antiwindup": True},
        ),
        ("stewart/cmd", {"cmd": "stop"}),
        ("stewart/node/motor1/cmd", {"cmd": "tune", "duty": 50}),
    ],
)
def test_motor_topics_fuzz_never_crash_nor_leave_the_soft_range(topic, base):
    rig, rnd = Rig(), random.Random(SEED + hash(topic) % 1000)
    try:
        from test_motor_states import driving as drive

        drive(rig)
        node = rig.node
        for _ in range(FUZZ_N):
            body = mutate(rnd, base) if rnd.random() < 0.95 else base
            if topic.endswith("/cmd") and rnd.random() < 0.5:
                body["cmd"] = rnd.choice(
                    [
                        "stop",
                        "idle",
                        "drive",
                        "tune",
                        "reset",
                        "calibrate",
                        "home",
                        "",
                        "STOP",
                        None,
                        1,
                    ]
                )
            deliver(rig, topic, encode(rnd, body))
            for ch in node.channels:
                assert SOFT[0] * 1000 <= ch.target_mp <= SOFT[1] * 1000
                for loop in ("position", "velocity"):
                    g = ch.gains[loop]
                    assert all(
                        finite_number(g[k]) and 0 <= g[k] <= 1e6 for k in ("p", "i", "d", "i_clamp")
                    )
            if node.state_name() == "START" and node.homing:
                node._cmd_stop({})  # a fuzzed "home" would retract for a minute: not the point
        assert not internal_errors(rig)
    finally:
        rig.close()


def test_imu_topics_fuzz_never_crash():
    from host_emulator.lockstep import Lockstep

    ls = Lockstep()
    rnd = random.Random(SEED + 7)
    try:
        b = ls.add_imu_board()
        assert ls.run(3000, lambda: b.state == "RUN")
        errors = []
        ls.host.subscribe("stewart/node/imu/error", lambda t, p: errors.append(json.loads(p)))
        for _ in range(FUZZ_N):
            body = mutate(rnd, {"cmd": rnd.choice(["calibrate", "reset", "stop", "drive"])})
            b.node.on_message(b"stewart/node/imu/cmd", encode(rnd, body))
            if b.node.state_name() != "RUN":
                ls.run(50)  # let a calibrate/reset job step
        assert not [e for e in errors if "internal error" in e.get("error", "")]
    finally:
        ls.close()


class Stream:
    """A non-blocking socket over fixed bytes, handed out in random chunks."""

    def __init__(self, data, rnd):
        self.data, self.rnd, self.i = data, rnd, 0

    def readinto(self, buf):
        if self.i >= len(self.data):
            return 0 if self.rnd.random() < 0.5 else None
        n = min(len(buf), self.rnd.randint(1, 64), len(self.data) - self.i)
        buf[:n] = self.data[self.i : self.i + n]
        self.i += n
        return n


def test_packet_reader_fuzz_only_packets_or_a_protocol_fault():
    import sys
    from host_emulator.lockstep import FIRMWARE

    if str(FIRMWARE) not in sys.path:
        sys.path.insert(0, str(FIRMWARE))
    from common import mqtt

    rnd = random.Random(SEED + 11)
    packets = faults = 0
    for _ in range(FUZZ_N):
        if rnd.random() < 0.5:  # a valid PUBLISH, maybe damaged
            topic = bytes(rnd.randrange(32, 127) for _ in range(rnd.randint(0, 40)))
            data = bytearray(mqtt.publish_packet(topic, bytes(rnd.randint(0, 3000))))
            for _ in range(rnd.randint(0, 3)):
                data[rnd.randrange(len(data))] = rnd.randrange(256)
        else:
            data = bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 200)))
        r = mqtt.Reader(256)
        s = Stream(bytes(data), rnd)
        try:
            for _ in range(1000):
                kind = r.read(s)
                if kind is None:
                    if s.i >= len(s.data):
                        break
                    continue
                packets += 1
                assert r.length <= 256 or r.oversize
                if kind == mqtt.PUBLISH:
                    topic = r.topic()
                    assert topic is None or isinstance(topic, bytes)
                    if not r.oversize:
                        assert isinstance(r.payload(), bytes)
        except (mqtt.ProtocolError, OSError):
            faults += 1  # the link drops the connection: a link fault, never a crash
    assert packets > 1000 and faults > 100
