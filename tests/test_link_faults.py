"""The board's link under faults (SPEC §9.3: the control loop never waits on the network; any
link fault stops the drives, is reported, and the link reconnects with back-off).

Over real sockets: the firmware's common/link.py on the emulator's umqtt.simple stand-in
(which blocks where the genuine one blocks), through tests/faultproxy.py in front of a real
Mosquitto. A call that should return while the network stalls runs in a thread: the test
asserts it returned while the fault was still in place (no durations are asserted).
In lockstep: a whole motor board whose broker stream stops mid-packet."""

import json
import socket
import sys
import threading
import time

import paho.mqtt.client as paho
import pytest

from faultproxy import FaultProxy
from host_emulator import clock, runtime
from host_emulator.lockstep import FIRMWARE
from support import Rig
from test_motor_states import driving

RETURNS_S = 10.0  # a call that has not returned by then is stuck on the network


@pytest.fixture
def realtime():
    """The emulated runtime on the wall clock (sockets move in real time)."""
    old = clock.get()
    runtime.install(clock.RealClock())
    if str(FIRMWARE) not in sys.path:
        sys.path.insert(0, str(FIRMWARE))
    yield
    clock.use(old)


@pytest.fixture
def proxy(mosquitto):
    p = FaultProxy(mosquitto.host, mosquitto.port)
    yield p
    p.close()


class Host:
    """A paho client publishing straight to the broker."""

    def __init__(self, broker):
        self.c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv311)
        self.c.connect(broker.host, broker.port)
        self.c.loop_start()

    def publish(self, topic, payload):
        self.c.publish(topic, payload, qos=1).wait_for_publish(5)

    def close(self):
        self.c.loop_stop()
        self.c.disconnect()


def returns(fn, *args):
    """Run fn(*args) in a thread; True if it returned within RETURNS_S."""
    t = threading.Thread(target=fn, args=args, daemon=True)
    t.start()
    t.join(RETURNS_S)
    return not t.is_alive()


def make_link(host, port, topics=("t/#",), **mqtt):
    from common.link import Link

    cfg = {"host": host, "port": port, "keepalive": 10}
    cfg.update(mqtt)
    link = Link(cfg, client_id="link-under-test")
    link.subscriptions = list(topics)
    link.got = []
    link.on_message = lambda t, m: link.got.append((t, m))
    return link


def _ticks():
    return time.ticks_ms()  # MicroPython's, added to `time` by runtime.install()


def poll_until(link, pred, polls=2000):
    """Poll as a board's loop would (every 2 ms) until pred() holds or `polls` are done."""
    for _ in range(polls):
        link.poll(_ticks())
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def connected(link, host):
    """Poll until the link is up and its subscription took (a probe message came back)."""
    assert poll_until(link, lambda: link.connected), link.last_error
    for _ in range(50):
        host.publish("t/probe", b"p")
        if poll_until(link, lambda: (b"t/probe", b"p") in link.got, 100):
            return
    raise AssertionError("the subscription never took")


def test_a_publish_cut_after_3_bytes_does_not_hold_the_loop(realtime, mosquitto, proxy):
    link = make_link(proxy.host, proxy.port)
    downs = []
    link.on_down = lambda: downs.append(link.last_error)
    host = Host(mosquitto)
    try:
        connected(link, host)
        proxy.down.hold_after(3)
        host.publish("t/setpoint", b'{"set_point": [1, 2, 3, 4, 5, 6]}')
        assert poll_until(link, lambda: proxy.down.hold == 0)  # 3 bytes are through
        for _ in range(20):  # umqtt.simple's check_msg() would block in the first of these
            assert returns(link.poll, _ticks())
            assert proxy.down.hold is not None, "released while polling: cannot tell"
        # a packet that stalls mid-way is a link fault: what follows it is stuck behind it
        assert poll_until(link, lambda: not link.connected)
        assert "stalled" in downs[0]
        proxy.down.release()
        assert poll_until(link, lambda: link.connected, polls=3000)  # after the back-off
    finally:
        host.close()


def test_connect_to_a_broker_that_never_answers_returns_and_backs_off(realtime, proxy):
    proxy.silent = True  # accepts TCP, never forwards: no CONNACK ever
    link = make_link(proxy.host, proxy.port, connect_timeout=0.2)
    blocked = []
    link.before_block = lambda: blocked.append(True)
    assert returns(link.poll, _ticks())
    assert proxy.accepted == 1 and blocked == [True]
    assert not link.connected and "ETIMEDOUT" in link.last_error
    assert returns(link.poll, _ticks())
    assert proxy.accepted == 1  # backing off, not retrying at once
    assert link.faults == 1


def test_a_half_open_connection_is_a_link_fault(realtime, mosquitto, proxy):
    link = make_link(proxy.host, proxy.port, keepalive=1)
    downs = []
    link.on_down = lambda: downs.append(link.last_error)
    host = Host(mosquitto)
    try:
        connected(link, host)
        proxy.half_open()  # a partition: no FIN, no RST, nothing
        assert poll_until(link, lambda: not link.connected, polls=3000)
        assert downs and "PINGRESP" in downs[0]
    finally:
        host.close()


def test_a_probe_tells_a_silent_link_from_a_live_one(realtime, mosquitto, proxy):
    """probe() sends a PINGREQ at once; unanswered_ms() is 0 once Mosquitto answered, and
    grows while nothing comes back (the IMU board's quiet, docs/WIFI.md), long before the
    keepalive's fault."""
    link = make_link(proxy.host, proxy.port)
    host = Host(mosquitto)
    try:
        connected(link, host)
        for _ in range(5):
            link.probe(_ticks())
            time.sleep(0.05)
            link.poll(_ticks())
            assert link.unanswered_ms(_ticks()) == 0
        proxy.half_open()
        link.probe(_ticks())
        time.sleep(0.1)
        link.poll(_ticks())
        assert link.unanswered_ms(_ticks()) >= 100 and link.connected
    finally:
        host.close()


def test_a_connection_closed_mid_message_is_a_link_fault_and_reconnects(realtime, mosquitto, proxy):
    link = make_link(proxy.host, proxy.port)
    downs = []
    link.on_down = lambda: downs.append(link.last_error)
    host = Host(mosquitto)
    try:
        connected(link, host)
        proxy.down.hold_after(3)
        host.publish("t/x", b"x" * 100)
        assert poll_until(link, lambda: proxy.down.hold == 0)
        proxy.drop()
        proxy.down.release()
        assert poll_until(link, lambda: not link.connected)
        assert "closed" in downs[0]
        assert poll_until(link, lambda: link.connected, polls=3000)  # after the back-off
    finally:
        host.close()


class ClosingBroker:
    """Accepts one connection, reads the CONNECT, closes without CONNACK."""

    def __init__(self):
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.host, self.port = self.srv.getsockname()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        conn, _ = self.srv.accept()
        conn.settimeout(5)
        got = b""
        while len(got) < 2 or len(got) < 2 + got[1]:  # the whole CONNECT (short: < 128 B)
            chunk = conn.recv(256)
            if not chunk:
                break
            got += chunk
        conn.close()

    def close(self):
        self.srv.close()


def test_a_broker_closing_before_connack_is_a_link_fault_not_a_crash(realtime):
    b = ClosingBroker()
    try:
        link = make_link(b.host, b.port)
        link.poll(_ticks())  # umqtt.simple: IndexError from the 4-byte read that got b""
        assert not link.connected and "IndexError" in link.last_error
    finally:
        b.close()


def test_a_user_with_an_empty_password_connects(realtime, mosquitto):
    link = make_link(mosquitto.host, mosquitto.port, user="board", password="")
    assert poll_until(link, lambda: link.connected), link.last_error  # not a TypeError


def test_the_firmware_sets_tcp_nodelay_and_the_client_does_not(realtime, mosquitto):
    for nodelay in (True, False):
        link = make_link(mosquitto.host, mosquitto.port)
        link.nodelay = nodelay
        assert poll_until(link, lambda: link.connected), link.last_error
        s = link.sock.stream.sock
        assert bool(s.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)) == nodelay
        link.sock.close()


def test_any_exception_of_the_client_is_a_link_fault(realtime):
    from common.link import Link

    class Broken:
        sock = None

        def __init__(self, *a, **k):
            pass

        def set_last_will(self, *a):
            pass

        def connect(self, **k):
            raise MemoryError("memory allocation failed")

    link = Link({"host": "127.0.0.1", "port": 9}, client_factory=Broken)
    link.poll(_ticks())
    assert not link.connected and "MemoryError" in link.last_error


# --- lockstep: a whole motor board -------------------------------------------------------------


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_a_stalled_packet_stops_the_legs_but_not_the_loop(rig):
    driving(rig)
    rig.node.link.sock.stream.hold = 3  # the broker's next packet stops after 3 bytes
    t0 = rig.ls.now_ms
    uptime = rig.node._uptime.ms
    rig.setpoints({1: 300, 2: 300})
    rig.run(300)
    assert rig.node._uptime.ms - uptime >= 290  # the loop ran its ticks through the stall
    assert rig.node.halted == "link_lost"  # stalled mid-packet 200 ms: a link fault
    assert all(ch.command == 0 for ch in rig.node.channels)
    assert any("stalled" in e["error"] for e in rig.errors(t0)) or not rig.node.link.connected
    assert rig.run(2000, lambda: rig.node.link.connected)  # a new connection
    rig.run(50)
    assert any(e["about"] == "link" and "stalled" in e["error"] for e in rig.errors(t0))


def test_a_link_fault_is_reported_once_the_link_is_back(rig):
    rig.run(100)
    rig.ls.bus.clients()[rig.name].drop()
    assert rig.run(3000, lambda: not rig.node.link.connected)
    assert rig.run(3000, lambda: rig.node.link.connected)
    rig.run(50)
    assert any(
        e["about"] == "link" and "link faults since boot" in e["error"] for e in rig.errors()
    )
    assert json.loads(json.dumps(rig.status()))["online"]


# --- the stand-in blocks where umqtt.simple blocks ----------------------------------------------


def blocked(fn, *args):
    """Start fn(*args) in a thread; (thread, outcome list) with the thread still running
    after a moment (it is waiting on the network)."""
    out = []

    def run():
        try:
            out.append(fn(*args))
        except Exception as e:  # what the client raised, for the test to look at
            out.append(e)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(0.5)
    return t, out


def test_the_stand_in_check_msg_blocks_after_the_first_byte(realtime, mosquitto, proxy):
    from umqtt.simple import MQTTClient

    c = MQTTClient("standin", proxy.host, proxy.port)
    c.connect()
    got = []
    c.set_callback(lambda t, m: got.append(m))
    c.subscribe("t/#")
    host = Host(mosquitto)
    try:
        proxy.down.hold_after(3)
        host.publish("t/a", b"held")
        for _ in range(500):
            if proxy.down.hold == 0:
                break
            time.sleep(0.002)
        t, out = blocked(c.check_msg)
        assert t.is_alive()  # in the middle of the packet: waiting for the rest
        proxy.down.release()
        t.join(RETURNS_S)
        assert out == [0x30] and got == [b"held"]
    finally:
        host.close()


def test_the_stand_in_connect_blocks_until_the_broker_answers_or_goes(realtime, proxy):
    from umqtt.simple import MQTTClient

    proxy.silent = True
    c = MQTTClient("standin", proxy.host, proxy.port)
    t, out = blocked(c.connect)  # no timeout: as simple.py, it waits for CONNACK
    assert t.is_alive()
    proxy.drop()
    t.join(RETURNS_S)
    assert len(out) == 1 and isinstance(out[0], IndexError)  # the 4-byte read gave b""


# --- the packet I/O in the genuine MicroPython VM ------------------------------------------------

VM_SCRIPT = r"""
from common import mqtt
class Sock:  # hands out 7 bytes per call, then nothing (non-blocking); takes half a write
    def __init__(self, d): self.d, self.i = d, 0
    def readinto(self, buf):
        if self.i >= len(self.d): return None
        n = min(len(buf), 7, len(self.d) - self.i)
        buf[:n] = self.d[self.i:self.i + n]; self.i += n; return n
    def write(self, b): return len(b) // 2
s = Sock(mqtt.publish_packet("stewart/imu", "x" * 200, True) + b"\xd0\x00"
         + mqtt.publish_packet("t", "hi"))
r, out = mqtt.Reader(64), []
while s.i < len(s.d) or r.kind:
    k = r.read(s)
    if k is not None:
        out.append([k, r.oversize, r.topic() if k == 3 else None,
                    r.payload() if k == 3 and not r.oversize else None])
w = mqtt.Writer(1000)
print(repr([out, w.send(s, b"abcdefgh"), w.pending(), w.flush(s), w.pending(),
            mqtt.subscribe_packet(1, ["a/#", "b"])]))
"""


def test_the_packet_io_runs_in_the_micropython_vm():
    from tools.dev import mpvm

    out = mpvm.run(VM_SCRIPT, paths={"/lib": str(FIRMWARE)})
    assert out.strip() == repr(
        [
            [[3, 213, b"stewart/imu", None], [13, 0, None, None], [3, 0, b"t", b"hi"]],
            True,
            4,
            False,
            2,
            b"\x82\x0c\x00\x01\x00\x03a/#\x00\x00\x01b\x00",
        ]
    )
