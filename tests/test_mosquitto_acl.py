"""The shipped Mosquitto configuration (mosquitto/stewart.conf + the ACL and password file that
tools/rig/site.py makes): per-node users, each board publishes only its own topics and reads only
what it needs; the controller reads and writes everything. A real Mosquitto enforces it."""

import json
import pathlib
import threading
import uuid

import pytest

from support import THESIS_SECRETS
from tools.dev import brokers
from tools.rig import site

REPO = pathlib.Path(__file__).resolve().parent.parent
SECRETS = THESIS_SECRETS
TIMEOUT = 10.0  # a guard, not a measurement


@pytest.fixture(scope="module")
def rig_broker(tmp_path_factory):
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    tmp = tmp_path_factory.mktemp("acl")
    secrets = tmp / "thesis-rig.secrets.json"
    secrets.write_text(json.dumps(SECRETS))
    s = site.load(REPO / "site" / "thesis-rig.json", secrets)
    broker = brokers.start_site_broker(s, tmp / "mosquitto")
    yield broker
    broker.stop()


class Client:
    """A paho client that records what it receives, in order."""

    def __init__(self, broker, user, password):
        import paho.mqtt.client as mqtt

        self.got = []
        self.cond = threading.Condition()
        self.connack = None
        self.suback = {}
        self.c = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id="t-" + uuid.uuid4().hex,
            protocol=mqtt.MQTTv311,
        )
        if user is not None:
            self.c.username_pw_set(user, password)
        self.c.on_connect = self._on_connect
        self.c.on_message = self._on_message
        self.c.on_subscribe = self._on_subscribe
        self.c.connect(broker.host, broker.port, keepalive=30)
        self.c.loop_start()
        self.wait(lambda: self.connack is not None, "CONNACK")

    def _on_connect(self, client, userdata, flags, rc, properties):
        with self.cond:
            self.connack = rc
            self.cond.notify_all()

    def _on_message(self, client, userdata, msg):
        with self.cond:
            self.got.append((msg.topic, msg.payload))
            self.cond.notify_all()

    def _on_subscribe(self, client, userdata, mid, rcs, properties):
        with self.cond:
            self.suback[mid] = [int(r.value) if hasattr(r, "value") else int(r) for r in rcs]
            self.cond.notify_all()

    def wait(self, pred, what):
        with self.cond:
            if not self.cond.wait_for(pred, TIMEOUT):
                raise AssertionError("not within %.0f s: %s" % (TIMEOUT, what))

    def subscribe(self, topic):
        _, mid = self.c.subscribe(topic)
        self.wait(lambda: mid in self.suback, "SUBACK for " + topic)
        return self.suback[mid][0]

    def publish(self, topic, payload):
        self.c.publish(topic, payload).wait_for_publish(TIMEOUT)

    def topics(self):
        with self.cond:
            return [t for t, _ in self.got]

    def close(self):
        self.c.disconnect()
        self.c.loop_stop()


@pytest.fixture
def clients(rig_broker):
    made = []

    def make(user, password=None):
        c = Client(rig_broker, user, SECRETS["mqtt"].get(user) if password is None else password)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def delivered(sender, receiver, denied, allowed):
    """Publish `denied` topics, then `allowed` ones, from `sender`; once the last allowed one
    has reached `receiver` (subscribed to stewart/#), a denied one would have arrived before
    it (Mosquitto forwards one client's messages in order). Returns the topics received."""
    marker = uuid.uuid4().hex.encode()
    for t in denied + allowed[:-1]:
        sender.publish(t, b"x")
    sender.publish(allowed[-1], marker)
    receiver.wait(lambda: (allowed[-1], marker) in receiver.got, "marker on " + allowed[-1])
    return receiver.topics()


def test_logins(clients):
    assert clients("motor1").connack == 0
    assert clients("host").connack == 0
    assert clients(None).connack != 0  # anonymous refused
    assert clients("motor1", "wrong").connack != 0
    assert clients("nobody", "x").connack != 0


def test_motor_board_publishes_only_its_own_topics(clients):
    host = clients("host")
    assert host.subscribe("stewart/#") == 0
    m1 = clients("motor1")
    got = delivered(
        m1,
        host,
        denied=[
            "stewart/M3/P_Controller_State",
            "stewart/node/motor2/status",
            "stewart/setpoints",
            "stewart/cmd",
            "stewart/imu",
            "stewart/M1/P_Controller_Setting",
        ],
        allowed=[
            "stewart/M1/P_Controller_State",
            "stewart/M2/V_Controller_State",
            "stewart/M2/tune",
            "stewart/node/motor1/error",
            "stewart/node/motor1/status",
        ],
    )
    assert "stewart/M1/P_Controller_State" in got and "stewart/node/motor1/error" in got
    for t in (
        "stewart/M3/P_Controller_State",
        "stewart/node/motor2/status",
        "stewart/setpoints",
        "stewart/cmd",
        "stewart/imu",
        "stewart/M1/P_Controller_Setting",
    ):
        assert t not in got


def reads(board, host, denied, allowed):
    """Subscribe `board` to every topic (Mosquitto 2.0 grants a denied subscription in the
    SUBACK and then delivers nothing on it), publish the denied ones from the controller, then
    the allowed ones; returns what the board received once the last allowed one is there."""
    for t in denied + allowed:
        assert board.subscribe(t) in (0, 0x80), t
    for t in denied + allowed[:-1]:
        host.publish(t, b"{}")
    marker = uuid.uuid4().hex.encode()
    host.publish(allowed[-1], marker)
    board.wait(lambda: (allowed[-1], marker) in board.got, "marker on " + allowed[-1])
    return board.topics()


def test_motor_board_reads_only_what_it_needs(clients):
    m1 = clients("motor1")
    host = clients("host")
    allowed = [
        "stewart/cmd",
        "stewart/setpoints",
        "stewart/node/motor1/cmd",
        "stewart/M1/P_Controller_Setting",
        "stewart/M2/V_Controller_Setting",
    ]
    got = reads(
        m1,
        host,
        denied=[
            "stewart/M3/P_Controller_Setting",
            "stewart/node/motor2/cmd",
            "stewart/imu",
            "stewart/M2/P_Controller_State",
        ],
        allowed=allowed,
    )
    assert got == allowed
    m1b = clients("motor1")
    m1b.subscribe("stewart/#")  # a wildcard reaches only the topics it may read
    host.publish("stewart/M5/P_Controller_Setting", b"{}")
    host.publish("stewart/imu", b"{}")
    host.publish("stewart/setpoints", b"{}")
    m1b.wait(lambda: "stewart/setpoints" in m1b.topics(), "set points via stewart/#")
    assert m1b.topics() == ["stewart/setpoints"]


def test_imu_board(clients):
    host = clients("host")
    host.subscribe("stewart/#")
    imu = clients("imu")
    got = delivered(
        imu,
        host,
        denied=["stewart/M1/P_Controller_State", "stewart/setpoints", "stewart/node/motor1/status"],
        allowed=[
            "stewart/imu/calibration",
            "stewart/mag",
            "stewart/imu/offsets",
            "stewart/node/imu/status",
            "stewart/imu",
            "stewart/imu/raw",
        ],
    )
    assert {"stewart/imu", "stewart/imu/raw", "stewart/mag", "stewart/imu/calibration"} <= set(got)
    assert not {
        "stewart/M1/P_Controller_State",
        "stewart/setpoints",
        "stewart/node/motor1/status",
    } & set(got)
    assert reads(
        imu,
        host,
        denied=["stewart/setpoints", "stewart/M1/P_Controller_Setting", "stewart/node/motor1/cmd"],
        allowed=["stewart/node/imu/cmd", "stewart/cmd"],
    ) == ["stewart/node/imu/cmd", "stewart/cmd"]


def test_controller_reads_and_writes_everything(clients):
    m2 = clients("motor2")
    m2.subscribe("stewart/setpoints")
    m2.subscribe("stewart/node/motor2/cmd")
    host = clients("host")
    host.publish("stewart/node/motor2/cmd", b'{"cmd": "home"}')
    host.publish("stewart/setpoints", b"{}")
    m2.wait(lambda: "stewart/setpoints" in m2.topics(), "set points at motor2")
    assert m2.topics() == ["stewart/node/motor2/cmd", "stewart/setpoints"]


def test_only_the_controller_writes_a_boards_update_topics(clients):
    """docs/UPDATES.md: a board reads its own update/cmd and update/chunk and writes its own
    update/state; no board (itself included) may write another's or its own commands."""
    host = clients("host")
    assert host.subscribe("stewart/#") == 0
    m1, m2 = clients("motor1"), clients("motor2")
    got = delivered(
        m2,
        host,
        denied=[
            "stewart/node/motor1/update/cmd",
            "stewart/node/motor1/update/chunk",
            "stewart/node/motor2/update/cmd",
            "stewart/node/motor1/update/state",
        ],
        allowed=["stewart/node/motor2/update/state"],
    )
    for t in got:
        assert "/update/cmd" not in t and "/update/chunk" not in t and "motor1" not in t
    got = reads(
        m1,
        host,
        denied=["stewart/node/motor2/update/cmd", "stewart/node/motor2/update/chunk"],
        allowed=["stewart/node/motor1/update/cmd", "stewart/node/motor1/update/chunk"],
    )
    assert "stewart/node/motor1/update/cmd" in got and "stewart/node/motor1/update/chunk" in got
    assert "stewart/node/motor2/update/cmd" not in got
    assert "stewart/node/motor2/update/chunk" not in got
