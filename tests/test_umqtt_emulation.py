"""host_emulator.umqtt.simple against the bus, a real Mosquitto and amqtt's embedded broker."""

import contextlib
import errno
import os
import select
import socket
import threading
import time

import paho.mqtt.client as paho
import pytest

from tools.dev import brokers
from host_emulator import bus as B
from host_emulator.umqtt import bus_stream
from host_emulator.umqtt.simple import MQTTClient, MQTTException

WILL = b'{"online": false}'


# --- helpers ----------------------------------------------------------------------------------


def wait_until(pred, timeout=3.0, step=0.005):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


def poll(client, pred, timeout=3.0):
    """Call check_msg() until pred() holds (or timeout); returns pred()."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        client.check_msg()
        if pred():
            return True
        time.sleep(0.005)
    return pred()


class Watcher:
    """A paho client that records (topic, payload, retain) of everything under `filt`."""

    def __init__(self, broker, filt="#", client_id=None):
        self.got = []
        self._subscribed = threading.Event()
        self.c = paho.Client(
            paho.CallbackAPIVersion.VERSION2,
            client_id=client_id or "watcher-%d" % id(self),
            protocol=paho.MQTTv311,
        )
        self.c.on_message = lambda c, u, m: self.got.append((m.topic, bytes(m.payload), m.retain))
        self.c.on_subscribe = lambda *a: self._subscribed.set()
        self.c.connect(broker.host, broker.port)
        self.c.loop_start()
        self.c.subscribe(filt)
        assert self._subscribed.wait(3), "watcher SUBACK"

    def publish(self, topic, payload, retain=False, qos=1):
        self.c.publish(topic, payload, qos=qos, retain=retain).wait_for_publish(3)

    def has(self, item):
        return wait_until(lambda: item in self.got)

    def close(self):
        self.c.disconnect()
        self.c.loop_stop()


@pytest.fixture
def bus():
    b = B.register("10.99.0.1", 1883, B.Bus("test"))
    yield b
    B.unregister("10.99.0.1", 1883)


@pytest.fixture
def embedded():
    # Per test: amqtt 0.12.1 sends a new client the retained messages matching *other*
    # clients' subscriptions (Broker._handle_client_session), which would leak across tests.
    broker = brokers.start_embedded()
    yield broker
    broker.stop()


@pytest.fixture(params=["mosquitto", "embedded"])
def broker(request):
    return request.getfixturevalue(request.param)


_ids = iter(range(10**6))


def uid(prefix="c"):
    return "%s-%d-%d" % (prefix, os.getpid(), next(_ids))


# --- API strictness (no broker needed) --------------------------------------------------------


def test_port_default_and_attributes():
    c = MQTTClient("id", "h")
    assert (c.port, c.sock, c.cb, c.pid, c.keepalive) == (1883, None, None, 0, 0)
    assert MQTTClient("id", "h", ssl=True).port == 8883
    assert MQTTClient("id", "h", 1999).port == 1999


@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.publish("t", "m"),
        lambda c: c.check_msg(),
        lambda c: c.wait_msg(),
        lambda c: c.ping(),
        lambda c: c.disconnect(),
        lambda c: c.unsubscribe("t"),
    ],
)
def test_use_before_connect_fails_like_umqtt(call):
    c = MQTTClient("id", "10.99.0.1")
    with pytest.raises(AttributeError, match="'NoneType' object has no attribute"):
        call(c)


def test_asserts_like_umqtt(bus):
    c = MQTTClient("id", "10.99.0.1")
    with pytest.raises(AssertionError):
        c.subscribe("t")  # no callback set
    with pytest.raises(AssertionError):
        c.set_last_will("t", "m", qos=3)
    with pytest.raises(AssertionError):
        c.set_last_will("", "m")
    c.connect()
    with pytest.raises(AssertionError):
        c.publish("t", b"m", qos=2)
    with pytest.raises(AssertionError):
        c.publish("t", b"x" * 2097152)
    with pytest.raises(AssertionError):
        MQTTClient("k", "10.99.0.1", keepalive=65536).connect()


# --- bus backend ------------------------------------------------------------------------------


def test_bus_round_trip_and_idle(bus):
    host = bus.host_client("host")
    seen = []
    host.subscribe("stewart/#", lambda t, p: seen.append((t, p)))
    c = MQTTClient("motor1", "10.99.0.1")
    assert c.connect() == 0
    got = []
    c.set_callback(lambda t, m: got.append((t, m)))
    c.subscribe(b"stewart/cmd")
    assert c.check_msg() is None  # idle
    host.publish("stewart/cmd", {"cmd": "home"})
    host.publish("stewart/cmd", "two")
    assert c.check_msg() == 0x30
    assert got == [(b"stewart/cmd", b'{"cmd":"home"}')]  # one message per check_msg
    assert c.check_msg() == 0x30 and c.check_msg() is None
    assert got[1] == (b"stewart/cmd", b"two")
    c.publish("stewart/M1/P_Controller_State", '{"seq": 1}')
    c.publish(b"stewart/x", b"q1", qos=1)
    assert seen == [
        ("stewart/cmd", b'{"cmd":"home"}'),
        ("stewart/cmd", b"two"),
        ("stewart/M1/P_Controller_State", b'{"seq": 1}'),
        ("stewart/x", b"q1"),
    ]


def test_bus_retained_and_will_on_socket_close(bus):
    host = bus.host_client("host")
    c = MQTTClient("motor1", "10.99.0.1")
    c.set_last_will("stewart/node/motor1/status", WILL, retain=True)
    c.connect()
    c.publish("stewart/node/motor1/status", b'{"online": true}', retain=True)
    seen = []
    host.subscribe("stewart/node/+/status", lambda t, p: seen.append(p))
    assert seen == [b'{"online": true}']  # retained
    c.sock.close()  # power cut / lost link: no DISCONNECT
    assert seen[-1] == WILL and bus.retained()["stewart/node/motor1/status"] == WILL
    with pytest.raises(OSError) as e:
        c.publish("a", "b")
    assert e.value.errno == errno.EBADF


def test_close_all_drops_every_connection_like_a_reset(bus):
    from host_emulator.umqtt import simple

    seen = []
    bus.host_client("host").subscribe("st/+", lambda t, p: seen.append(t))
    clients = []
    for name in ("a", "b"):
        c = MQTTClient(name, "10.99.0.1")
        c.set_last_will("st/" + name, WILL)
        c.connect()
        clients.append(c)
    simple.close_all()
    assert sorted(seen) == ["st/a", "st/b"] and bus.clients() == {"host": bus.clients()["host"]}
    with pytest.raises(OSError):
        clients[0].publish("st/x", "y")


def test_bus_clean_disconnect_sends_no_will(bus):
    c = MQTTClient("m", "10.99.0.1")
    c.set_last_will("st/m", WILL)
    c.connect()
    c.disconnect()
    assert bus.published == 0 and bus.clients() == {}
    with pytest.raises(OSError):
        c.disconnect()  # the socket is closed
    assert c.connect() == 0  # and a new connect works


def test_bus_retained_flag_and_messages_met_during_subscribe(bus):
    bus.publish("st/a", b"kept", retain=True)
    c = MQTTClient("m", "10.99.0.1")
    c.connect()
    got = []
    c.set_callback(lambda t, m: got.append((t, m)))
    c.subscribe("cmd")
    bus.publish("cmd", b"1")
    bus.publish("cmd", b"2")
    c.subscribe("st/#")  # reading up to the SUBACK delivers what came before it
    assert got == [(b"cmd", b"1"), (b"cmd", b"2")]
    assert c.check_msg() == 0x31 and got[-1] == (b"st/a", b"kept")  # retained after SUBACK


def test_bus_pingresp_is_read_by_check_msg(bus):
    c = MQTTClient("m", "10.99.0.1", keepalive=10)
    c.connect()
    got = []
    c.set_callback(lambda t, m: got.append(m))
    c.subscribe("t")
    c.ping()
    bus.publish("t", b"after ping")
    assert c.check_msg() is None and got == []  # the PINGRESP came first
    assert c.check_msg() == 0x30 and got == [b"after ping"]


_CONNECT = b"\x10\x0e\x00\x04MQTT\x04\x02\x00\x0a\x00\x02pp"  # clean, keepalive 10, id "pp"


@pytest.mark.parametrize("where", ["bus", "mosquitto"])
def test_every_pingreq_is_answered_however_often(where, request):
    """MQTT 3.1.1 lets a client send PINGREQ at any time (§3.12); Mosquitto answers each,
    20 back to back or one every 10 ms (the IMU board's probes, docs/WIFI.md), and so does
    the bus."""
    if where == "bus":
        request.getfixturevalue("bus")
        sock = bus_stream.BusStream(B.lookup("10.99.0.1", 1883))
        sock.connect(("10.99.0.1", 1883))
        sock.setblocking(False)

        def read(n):
            return sock.read(n) or b""
    else:
        m = request.getfixturevalue("mosquitto")
        sock = socket.create_connection((m.host, m.port), timeout=3)

        def read(n):
            got = b""
            while len(got) < n:
                got += sock.recv(n - len(got))
            return got

    sock.write(_CONNECT) if where == "bus" else sock.sendall(_CONNECT)
    assert read(4) == b"\x20\x02\x00\x00"
    send = sock.write if where == "bus" else sock.sendall
    send(b"\xc0\x00" * 20)
    assert read(40) == b"\xd0\x00" * 20
    for _ in range(10):
        send(b"\xc0\x00")
        time.sleep(0.01)
    assert read(20) == b"\xd0\x00" * 10
    sock.close()


def test_bus_session_present(bus):
    c = MQTTClient("m", "10.99.0.1")
    assert c.connect(clean_session=False) == 0
    c.set_callback(lambda t, m: None)
    c.subscribe("cmd")
    c.disconnect()
    assert c.connect(clean_session=False) == 1
    assert bus.clients()["m"].subscriptions == ["cmd"]


def test_bus_refused_credentials(bus):
    bus.users = {"board": "secret"}
    with pytest.raises(MQTTException) as e:
        MQTTClient("m", "10.99.0.1", user="board", password="wrong").connect()
    assert e.value.args == (5,)
    with pytest.raises(MQTTException):
        MQTTClient("m", "10.99.0.1").connect()
    assert MQTTClient("m", "10.99.0.1", user="board", password="secret").connect() == 0


def test_bus_takeover_and_broker_stop_raise_oserror(bus):
    a = MQTTClient("same", "10.99.0.1")
    a.connect()
    got = []
    a.set_callback(lambda t, m: got.append(m))
    a.subscribe("t")
    bus.publish("t", b"before")
    MQTTClient("same", "10.99.0.1").connect()  # takes the session over
    assert a.check_msg() == 0x30 and got == [b"before"]  # buffered data is still read
    with pytest.raises(OSError) as e:
        a.check_msg()
    assert e.value.errno == -1  # simple.py: OSError(-1) when read() returns b""
    with pytest.raises(OSError):
        a.publish("t", b"x")
    bus.stop()
    with pytest.raises(OSError) as e:
        a.connect()
    assert e.value.errno == errno.ECONNREFUSED


def test_bus_protocol_violation_closes_connection(bus):
    watch = []
    bus.host_client("h").subscribe("st/#", lambda t, p: watch.append(p))
    c = MQTTClient("m", "10.99.0.1")
    c.set_last_will("st/m", WILL)
    c.connect()
    c.publish("a/+", b"wildcard in a topic name")  # the broker drops such a client
    assert watch == [WILL]
    with pytest.raises(OSError):
        c.check_msg()
    c.connect()
    c.set_callback(lambda t, m: None)
    with pytest.raises(OSError):
        c.subscribe("a/#/b")


def test_bus_non_ascii_str_is_miscounted_like_umqtt(bus):
    got = []
    bus.host_client("h").subscribe("#", lambda t, p: got.append((t, p)))
    c = MQTTClient("m", "10.99.0.1")
    c.connect()
    c.publish("t", "22.5°C".encode())  # bytes: sized right
    assert got == [("t", "22.5°C".encode())]
    # str: len() counts 6 characters, 7 bytes go out: the broker takes the first 6 as the
    # payload and the stray "C" as the start of the next packet (the stream is out of step)
    c.publish("t", "22.5°C")
    assert got[1:] == [("t", "22.5°".encode())]
    c.publish("t", b"x" * 70)  # read as the body of the stray packet: malformed, dropped
    assert len(got) == 2 and bus.clients().keys() == {"h"}
    with pytest.raises(OSError):
        c.check_msg()


def test_bus_wait_msg_deadlock_and_on_block(bus):
    c = MQTTClient("m", "10.99.0.1")
    c.connect()
    got = []
    c.set_callback(lambda t, m: got.append(m))
    c.subscribe("t")
    with pytest.raises(RuntimeError, match="deadlock"):
        c.wait_msg()
    bus.on_block = lambda session: bus.publish("t", b"woke")
    assert c.wait_msg() == 0x30 and got == [b"woke"]


def test_bus_keepalive_enforced_on_emulator_clock(bus, vclock):
    seen = []
    bus.host_client("h").subscribe("st/#", lambda t, p: seen.append(t))
    pinger = MQTTClient("pinger", "10.99.0.1", keepalive=2)
    pinger.set_last_will("st/pinger", WILL)
    pinger.connect()
    quiet = MQTTClient("quiet", "10.99.0.1", keepalive=2)
    quiet.set_last_will("st/quiet", WILL)
    quiet.connect()
    for t_ms in range(500, 6001, 500):
        vclock.advance_to(t_ms * 1000)
        if t_ms % 1000 == 0:
            pinger.ping()
        pinger.check_msg()
    assert seen == ["st/quiet"]  # dropped after 1.5 x keepalive without a packet
    with pytest.raises(OSError):
        quiet.check_msg()


def test_native_blocking_wraps_the_waits(bus, monkeypatch):
    """A read that has to wait is a native blocking call (the board's soft IRQs wait)."""
    calls = []

    class FakeNative:
        @staticmethod
        @contextlib.contextmanager
        def blocking():
            calls.append("enter")
            yield
            calls.append("exit")

    monkeypatch.setattr(bus_stream, "native", FakeNative)
    c = MQTTClient("m", "10.99.0.1")
    c.connect()  # the bus answers at once: nothing to wait for
    c.set_callback(lambda t, m: None)
    c.subscribe("t")
    assert calls == []
    bus.on_block = lambda session: bus.publish("t", b"x")
    c.wait_msg()
    assert calls == ["enter", "exit"]
    c.check_msg()  # non-blocking: not wrapped
    c.publish("t", b"q0")
    assert calls == ["enter", "exit"]


# --- real brokers -----------------------------------------------------------------------------


def test_real_round_trip(broker):
    w = Watcher(broker, "rt/#")
    try:
        c = MQTTClient(uid(), broker.host, broker.port)
        assert c.connect(timeout=3) == 0
        got = []
        c.set_callback(lambda t, m: got.append((t, m)))
        c.subscribe("rt/in")
        assert c.check_msg() is None  # idle
        w.publish("rt/in", b"from host")
        assert poll(c, lambda: got == [(b"rt/in", b"from host")])
        c.publish("rt/out", "from board")
        c.publish(b"rt/out", b"qos1", qos=1)  # returns after PUBACK
        assert w.has(("rt/out", b"from board", False))
        assert w.has(("rt/out", b"qos1", False))
        assert c.check_msg() is None
        c.disconnect()
        with pytest.raises(OSError):
            c.check_msg()
    finally:
        w.close()


def test_real_retained_status_and_will_when_socket_killed(broker):
    node = uid("motor")
    topic = "stewart/node/%s/status" % node
    c = MQTTClient(node, broker.host, broker.port, keepalive=30)
    c.set_last_will(topic, WILL, retain=True)
    c.connect(timeout=3)
    c.publish(topic, b'{"online": true}', retain=True, qos=1)
    w = Watcher(broker, topic)
    try:
        assert w.has((topic, b'{"online": true}', True))  # retained, for a late subscriber
        c.sock.close()  # kill the socket: no DISCONNECT
        assert w.has((topic, WILL, False))
        w2 = Watcher(broker, topic)
        try:
            assert w2.has((topic, WILL, True))  # the will replaced the retained status
        finally:
            w2.close()
        with pytest.raises(OSError):
            c.publish(topic, b"x")
    finally:
        w.close()


def test_real_no_will_on_clean_disconnect(mosquitto):
    # Mosquitto only: amqtt 0.12.1 sometimes publishes the will after a clean DISCONNECT
    # (its wait_disconnect races with the connection close; seen in its debug log).
    broker = mosquitto
    w = Watcher(broker, "cw/#")
    try:
        clean = MQTTClient(uid(), broker.host, broker.port)
        clean.set_last_will("cw/clean", WILL)
        clean.connect(timeout=3)
        clean.disconnect()
        sentinel = MQTTClient(uid(), broker.host, broker.port)
        sentinel.set_last_will("cw/sentinel", WILL)
        sentinel.connect(timeout=3)
        sentinel.sock.close()
        assert w.has(("cw/sentinel", WILL, False))
        assert ("cw/clean", WILL, False) not in w.got
    finally:
        w.close()


def test_real_sets_no_socket_option_and_reads_pingresp(mosquitto):
    """No umqtt.simple release sets TCP_NODELAY (FACTS G): neither does the stand-in."""
    c = MQTTClient(uid(), mosquitto.host, mosquitto.port, keepalive=60)
    c.connect(timeout=3)
    sock = c.sock.stream.sock
    assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 0
    c.ping()
    assert wait_until(lambda: select.select([sock], [], [], 0)[0])
    assert c.check_msg() is None  # the PINGRESP was consumed
    assert not select.select([sock], [], [], 0.05)[0]
    c.disconnect()


class FakeBroker:
    """A raw TCP peer on 127.0.0.1 that accepts one CONNECT and records what follows."""

    def __init__(self):
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.host, self.port = self.srv.getsockname()
        self.connect_packet = None
        self.conn = None
        self._ready = threading.Event()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        self.srv.settimeout(5)
        conn, _ = self.srv.accept()
        conn.settimeout(5)
        head = conn.recv(2)
        n = head[1]  # short CONNECT: one length byte
        body = b""
        while len(body) < n:
            body += conn.recv(n - len(body))
        self.connect_packet = head + body
        conn.sendall(b"\x20\x02\x00\x00")  # CONNACK accepted
        self.conn = conn
        self._ready.set()

    def recv(self, timeout):
        assert self._ready.wait(5)
        self.conn.settimeout(timeout)
        try:
            return self.conn.recv(100)
        except socket.timeout:
            return b""

    def close(self):
        for s in (self.conn, self.srv):
            if s is not None:
                s.close()


def test_real_keepalive_sent_but_never_pinged_by_itself():
    """umqtt never pings by itself: only ping() sends PINGREQ (the broker enforces keepalive)."""
    fb = FakeBroker()
    try:
        c = MQTTClient("ka", fb.host, fb.port, keepalive=7)
        assert c.connect(timeout=3) == 0
        pkt = fb.connect_packet
        assert pkt[2:8] == b"\x00\x04MQTT" and pkt[8] == 4  # MQTT 3.1.1
        assert (pkt[10] << 8 | pkt[11]) == 7  # keepalive passed through
        assert fb.recv(0.3) == b""  # nothing was sent
        c.ping()
        assert fb.recv(3) == b"\xc0\x00"  # PINGREQ, only on request
    finally:
        fb.close()


def test_real_refused_credentials(tmp_path):
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    pw = brokers.mosquitto_passwd(str(tmp_path / "passwd"), "board", "secret")
    os.chmod(tmp_path, 0o755)
    with brokers.start_mosquitto(["allow_anonymous false", "password_file " + pw]) as b:
        for user, password in [("board", "wrong"), ("nobody", "secret"), (None, None)]:
            c = MQTTClient(uid(), b.host, b.port, user=user, password=password)
            with pytest.raises(MQTTException) as e:
                c.connect(timeout=3)
            assert e.value.args == (5,)
            with pytest.raises(OSError):
                poll(c, lambda: False, timeout=1.0)  # the broker closed the connection
        ok = MQTTClient(uid(), b.host, b.port, user="board", password="secret")
        assert ok.connect(timeout=3) == 0
        ok.disconnect()


def test_start_mosquitto_without_binary_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(brokers, "MOSQUITTO_PATHS", ())
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(RuntimeError, match="mosquitto is not installed"):
        brokers.start_mosquitto()


def test_real_connection_refused():
    port = brokers.free_port()
    c = MQTTClient(uid(), "127.0.0.1", port)
    with pytest.raises(OSError) as e:
        c.connect(timeout=2)
    assert e.value.errno == errno.ECONNREFUSED
    with pytest.raises(OSError):
        c.publish("t", b"x")


@pytest.mark.parametrize(
    "start", [brokers.start_mosquitto, brokers.start_embedded], ids=["mosquitto", "embedded"]
)
def test_real_oserror_after_broker_stops(start):
    if start is brokers.start_mosquitto and brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    b = start()
    try:
        c = MQTTClient(uid(), b.host, b.port)
        c.connect(timeout=3)
        c.set_callback(lambda t, m: None)
        c.subscribe("t")
        assert c.check_msg() is None
    finally:
        b.stop()
    with pytest.raises(OSError):
        poll(c, lambda: False, timeout=3.0)
    with pytest.raises(OSError):
        c.publish("t", b"x")
    with pytest.raises(OSError) as e:
        c.connect(timeout=2)
    assert e.value.errno == errno.ECONNREFUSED
