"""In-process MQTT 3.1.1 message bus for deterministic lockstep tests (no sockets, no threads).

A `Bus` behaves like a QoS-0 broker: topic filters with `+`/`#`, retained messages, last wills,
clean and persistent sessions, session takeover, keep-alive enforcement on the emulator clock.
Section numbers refer to the MQTT 3.1.1 OASIS standard (29 Oct 2014).

Buses are addressed like brokers: `register(host, port, bus)` makes every emulated
`umqtt.simple.MQTTClient` whose server/port is host:port talk to the bus instead of TCP.

    bus = register("192.168.1.10", 1883, Bus())
    host = bus.host_client("host")
    host.subscribe("stewart/node/+/status", lambda topic, payload: ...)
    s = bus.connect("motor1", will=("stewart/node/motor1/status", b'{"online": false}', True))
    s.subscribe("stewart/cmd"); s.publish("stewart/node/motor1/status", b"...", retain=True)
    s.inbox.popleft()  -> (b"stewart/cmd", b"...")
"""

import errno
import json
import math
from collections import deque

from host_emulator import clock

# CONNACK return codes, §3.2.2.3 Table 3.1
CONNACK_ACCEPTED = 0
CONNACK_BAD_PROTOCOL = 1
CONNACK_IDENTIFIER_REJECTED = 2
CONNACK_SERVER_UNAVAILABLE = 3
CONNACK_BAD_CREDENTIALS = 4
CONNACK_NOT_AUTHORIZED = 5

_MAX_LEN = 65535  # UTF-8 string length limit, §1.5.3


class Refused(Exception):
    """The bus refused a CONNECT; `code` is the CONNACK return code (§3.2.2.3)."""

    def __init__(self, code):
        super().__init__(code)
        self.code = code


class Message:
    """One PUBLISH as the bus received it (topic: str, payload: bytes)."""

    __slots__ = ("topic", "payload", "retain", "sender")

    def __init__(self, topic, payload, retain=False, sender=None):
        self.topic = topic
        self.payload = payload
        self.retain = retain
        self.sender = sender

    def __repr__(self):
        return "Message(%r, %r, retain=%r, sender=%r)" % (
            self.topic,
            self.payload,
            self.retain,
            self.sender,
        )


PINGRESP = "PINGRESP"  # in an inbox: the answer to the session's PINGREQ, in order (§3.13)


class Delivery(tuple):
    """`(topic: bytes, payload: bytes)` in an inbox; `.retain` is the RETAIN flag it arrived
    with: 1 only for retained messages sent because of a new subscription (§3.3.1.3)."""

    def __new__(cls, topic, payload, retain=False):
        self = tuple.__new__(cls, (topic, payload))
        self.retain = retain
        return self


# --- topic names and filters (§4.7) -----------------------------------------------------------


def _text(s, what):
    if isinstance(s, (bytes, bytearray, memoryview)):
        s = bytes(s).decode("utf-8")
    if not isinstance(s, str):
        raise TypeError("%s must be str or bytes, not %s" % (what, type(s).__name__))
    if not s:
        raise ValueError("%s must be at least one character long [MQTT-4.7.3-1]" % what)
    if "\0" in s:
        raise ValueError("%s must not contain U+0000 [MQTT-4.7.3-2]" % what)
    if len(s.encode("utf-8")) > _MAX_LEN:
        raise ValueError("%s longer than 65535 bytes [MQTT-4.7.3-3]" % what)
    return s


_checked_names = {}  # topic name (str or bytes) -> the valid str: every PUBLISH is checked


def check_topic_name(topic):
    """Return `topic` as str, or raise ValueError if it is not a valid Topic Name."""
    try:
        return _checked_names[topic]  # validity is a function of the name alone
    except (KeyError, TypeError):  # new, or unhashable (bytearray, memoryview)
        pass
    name = _text(topic, "topic name")
    if "+" in name or "#" in name:
        raise ValueError("wildcards are not allowed in a topic name [MQTT-3.3.2-2]: %r" % name)
    if isinstance(topic, (str, bytes)) and len(_checked_names) < 4096:
        _checked_names[topic] = name
    return name


def check_topic_filter(topic_filter):
    """Return the filter as str, or raise ValueError if it is not a valid Topic Filter."""
    f = _text(topic_filter, "topic filter")
    levels = f.split("/")
    for i, level in enumerate(levels):
        if "#" in level and (level != "#" or i != len(levels) - 1):
            raise ValueError("'#' must be a whole, last level [MQTT-4.7.1-2]: %r" % f)
        if "+" in level and level != "+":
            raise ValueError("'+' must occupy a whole level [MQTT-4.7.1-3]: %r" % f)
    return f


def topic_matches(topic_filter, topic):
    """True if Topic Name `topic` matches `topic_filter` (both valid str), per §4.7."""
    # §4.7.2: filters starting with a wildcard do not match topics starting with '$'.
    if topic.startswith("$") and topic_filter[:1] in ("+", "#"):
        return False
    f = topic_filter.split("/")
    t = topic.split("/")
    for i, level in enumerate(f):
        if level == "#":
            return True  # '#' also matches the parent level: "a/#" matches "a" (§4.7.1.2)
        if i >= len(t):
            return False
        if level != "+" and level != t[i]:
            return False
    return len(f) == len(t)


def _payload(payload):
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return bytes(payload)
    if isinstance(payload, str):
        return payload.encode("utf-8")
    raise TypeError("payload must be bytes or str, not %s" % type(payload).__name__)


# --- sessions ---------------------------------------------------------------------------------


class BusSession:
    """A client's connection to the bus (what a broker keeps per network connection)."""

    def __init__(self, bus, client_id, will, clean_session, keepalive, filters, session_present):
        self.bus = bus
        self.client_id = client_id
        self.will = will  # Message or None
        self.clean_session = clean_session
        self.keepalive = keepalive  # seconds, 0 = off (§3.1.2.10)
        self.session_present = session_present
        self.connected = True
        self.inbox = deque()  # Delivery((topic: bytes, payload: bytes)), in publish order
        self._filters = filters  # filter -> None (or callback, HostClient)
        self._match_cache = {}  # topic -> does any filter match (cleared when filters change)
        self.last_seen_us = clock.now_us()

    def __repr__(self):
        return "<%s %r%s>" % (
            type(self).__name__,
            self.client_id,
            "" if self.connected else " closed",
        )

    @property
    def subscriptions(self):
        return list(self._filters)

    def _active(self):
        self.bus.expire()
        if not self.connected:
            raise OSError(errno.ENOTCONN, "bus session %r is closed" % self.client_id)
        self.last_seen_us = clock.now_us()  # any Control Packet resets the keep-alive timer

    def subscribe(self, topic_filter, qos=0):
        """Subscribe; returns the granted QoS (always 0: the bus is QoS 0 only).
        Matching retained messages are queued right away (§3.3.1.3 [MQTT-3.3.1-6])."""
        self._active()
        f = check_topic_filter(topic_filter)
        self._filters[f] = None  # a repeated filter replaces the old one (§3.8.4)
        self._match_cache.clear()
        self.bus._send_retained(self, f)
        return 0

    def unsubscribe(self, topic_filter):
        self._active()
        self._filters.pop(check_topic_filter(topic_filter), None)
        self._match_cache.clear()

    def publish(self, topic, payload, retain=False):
        self._active()
        self.bus.publish(topic, payload, retain, sender=self.client_id)

    def ping(self):
        """A packet that only keeps the session alive (a PUBACK)."""
        self._active()

    def pingreq(self):
        """PINGREQ (§3.12): keeps the session alive and is answered with a PINGRESP in the
        inbox, behind what was queued before it, as Mosquitto answers every one, however
        often (tests/test_umqtt_emulation.py)."""
        self._active()
        self.bus.pingreq(self)

    def disconnect(self):
        """Clean DISCONNECT: the will is discarded, not published (§3.14.4 [MQTT-3.14.4-3])."""
        if self.connected:
            self.bus._close(self, publish_will=False)

    def drop(self):
        """The network connection is lost (no DISCONNECT): the will is published (§3.1.2.5)."""
        if self.connected:
            self.bus._close(self, publish_will=True)

    # routing, called by the bus
    def _matches(self, topic):
        hit = self._match_cache.get(topic)
        if hit is None:
            hit = self._match_cache[topic] = any(topic_matches(f, topic) for f in self._filters)
        return hit

    def _offer(self, msg):
        # Overlapping subscriptions deliver one copy per client (§3.3.5).
        if self._matches(msg.topic):
            self.inbox.append(Delivery(msg.topic.encode("utf-8"), msg.payload, False))
            self.bus.delivered += 1

    def _offer_retained(self, topic_filter, topic, payload):
        self.inbox.append(Delivery(topic.encode("utf-8"), payload, True))
        self.bus.delivered += 1


class HostClient(BusSession):
    """Host-side client for tests and tools: callbacks run synchronously, in publish order."""

    def subscribe(self, topic_filter, callback):
        """`callback(topic: str, payload: bytes)` for every matching message (each matching
        filter's callback is called, as paho's message_callback_add does)."""
        self._active()
        f = check_topic_filter(topic_filter)
        self._filters[f] = callback
        self._match_cache.clear()
        self.bus._send_retained(self, f)
        self.bus._run_callbacks()
        return 0

    def publish(self, topic, payload, retain=False):
        """`payload` may be bytes, str, or a dict/list (sent as JSON)."""
        if isinstance(payload, (dict, list)):
            payload = json.dumps(payload, separators=(",", ":"))
        BusSession.publish(self, topic, payload, retain)

    def _offer(self, msg):
        # _match_cache here: topic -> the callbacks of the filters it matches, in order
        cbs = self._match_cache.get(msg.topic)
        if cbs is None:
            cbs = self._match_cache[msg.topic] = tuple(
                cb for f, cb in self._filters.items() if topic_matches(f, msg.topic)
            )
        for cb in cbs:
            self.bus._callbacks.append((cb, msg.topic, msg.payload))
        if cbs:
            self.bus.delivered += 1

    def _offer_retained(self, topic_filter, topic, payload):
        self.bus._callbacks.append((self._filters[topic_filter], topic, payload))
        self.bus.delivered += 1


# --- the bus ----------------------------------------------------------------------------------


class Bus:
    """An in-process broker. Attributes tests may use:

    - `published`, `delivered`: message counters (PUBLISHes received incl. wills; copies delivered).
    - `on_publish(msg) -> bool`: called for every PUBLISH before routing; return True to hold
      the message and route it later with `bus.deliver(msg)` (e.g. to model link latency).
    - `on_route(session, msg) -> bool`: called for every session a routed message goes to;
      return True to hold that copy and hand it over later with `session._offer(msg)` (a
      link per subscriber: host_emulator/wifi_bus.py).
    - `on_ping(session) -> bool`: called for every PINGREQ; return True to hold it and
      answer it later with `bus.pingresp(session)` (the link's latency both ways).
    - `on_block(session)`: called when an emulated client blocks (`wait_msg`) on an empty
      inbox; it should advance the world until something arrives. Unset, that is a deadlock.
    - `users`: None (anonymous allowed) or {user: password}; other logins get CONNACK 5.
    """

    def __init__(self, name="bus", users=None):
        self.name = name
        self.users = users
        self.on_publish = None
        self.on_route = None
        self.on_ping = None
        self.on_block = None
        self.published = 0
        self.delivered = 0
        self.running = True
        self._clients = {}  # client_id -> connected BusSession, in connect order
        self._stored = {}  # client_id -> filters of a disconnected persistent session (§3.1.2.4)
        self._retained = {}  # topic -> payload
        self._callbacks = deque()  # host callbacks waiting to run, in publish order
        self._dispatching = False
        self._auto_id = 0
        self._expired_at = None
        # expire(): before this time no session can have been silent too long (the earliest
        # keep-alive deadline when it last looked, lowered when a client connects)
        self._no_expiry_until = -math.inf

    def __repr__(self):
        return "<Bus %r: %d clients, %d retained>" % (
            self.name,
            len(self._clients),
            len(self._retained),
        )

    # connections
    def connect(
        self,
        client_id,
        will=None,
        clean_session=True,
        user=None,
        password=None,
        keepalive=0,
        _cls=BusSession,
    ):
        """CONNECT (§3.1); returns a BusSession. `will` is (topic, payload[, retain]).
        Raises Refused(code) for a refused CONNACK, ConnectionRefusedError if the bus is stopped."""
        if not self.running:
            raise ConnectionRefusedError(errno.ECONNREFUSED, "bus %r is stopped" % self.name)
        self.expire()
        if isinstance(client_id, (bytes, bytearray)):
            client_id = bytes(client_id).decode("utf-8")
        if client_id == "":
            if not clean_session:
                raise Refused(CONNACK_IDENTIFIER_REJECTED)  # [MQTT-3.1.3-8]
            self._auto_id += 1
            client_id = "auto-%d" % self._auto_id  # the server assigns one [MQTT-3.1.3-6]
        if (
            self.users is not None
            and not issubclass(_cls, HostClient)
            and (user is None or self.users.get(user) != password)
        ):
            raise Refused(CONNACK_NOT_AUTHORIZED)  # what Mosquitto 2.0 answers (tested)
        if will is not None:
            topic, payload = will[0], will[1]
            retain = bool(will[2]) if len(will) > 2 else False
            will = Message(check_topic_name(topic), _payload(payload), retain, client_id)
        old = self._clients.get(client_id)
        if old is not None:
            # Takeover [MQTT-3.1.4-2]: the server disconnects the existing client. Mosquitto
            # 2.0.11 publishes the old connection's will then (tested; amqtt 0.12.1 does not).
            self._close(old, publish_will=True)
        if clean_session:
            self._stored.pop(client_id, None)  # [MQTT-3.1.2-6]
            filters, present = {}, False
        else:
            filters = self._stored.pop(client_id, None)
            present = filters is not None  # session present flag [MQTT-3.2.2-2]
            filters = filters if present else {}
        s = _cls(self, client_id, will, bool(clean_session), int(keepalive), filters, present)
        self._clients[client_id] = s
        if s.keepalive:
            deadline = s.last_seen_us + s.keepalive * 1_500_000
            self._no_expiry_until = min(self._no_expiry_until, deadline)
        return s

    def host_client(self, client_id="host"):
        """A HostClient (no will, no keep-alive, no login); it takes over a client of the
        same id."""
        return self.connect(client_id, _cls=HostClient)

    def clients(self):
        return dict(self._clients)

    def _close(self, session, publish_will):
        session.connected = False
        if self._clients.get(session.client_id) is session:
            del self._clients[session.client_id]
        if not session.clean_session:
            self._stored[session.client_id] = session._filters
        will, session.will = session.will, None
        if publish_will and will is not None:
            self.publish(will.topic, will.payload, will.retain, sender=session.client_id)

    def expire(self, now_us=None):
        """Drop clients silent for more than 1.5 x keep-alive on the emulator clock
        ([MQTT-3.1.2-24]); their wills are published."""
        now = clock.now_us() if now_us is None else now_us
        if now == self._expired_at:
            return  # already looked at this instant
        self._expired_at = now
        if now <= self._no_expiry_until:
            return  # no deadline has passed yet (a packet only moves a deadline later)
        self._no_expiry_until = math.inf  # (a client connecting meanwhile lowers it)
        first = math.inf
        for s in list(self._clients.values()):
            if s.keepalive and s.connected:
                deadline = s.last_seen_us + s.keepalive * 1_500_000
                if now > deadline:
                    s.drop()
                elif deadline < first:
                    first = deadline
        self._no_expiry_until = min(self._no_expiry_until, first)

    def stop(self):
        """The broker goes away: every connection closes, no wills are sent (no broker left to
        send them), retained messages and stored sessions are lost (a broker without
        persistence). `connect` raises ConnectionRefusedError until `start()`."""
        self.running = False
        for s in list(self._clients.values()):
            s.connected = False
        self._clients.clear()
        self._stored.clear()
        self._retained.clear()
        self._callbacks.clear()

    def start(self):
        self.running = True

    # messages
    def publish(self, topic, payload, retain=False, sender=None):
        """Publish as the broker itself would forward a PUBLISH from `sender`."""
        msg = Message(check_topic_name(topic), _payload(payload), bool(retain), sender)
        self.published += 1
        if self.on_publish is not None and self.on_publish(msg):
            return  # held by the hook; it calls deliver(msg) later
        self.deliver(msg)

    def deliver(self, msg):
        """Route a Message now: update retained state, fan out to subscribers."""
        if not self.running:
            return
        if msg.retain:
            if msg.payload:
                self._retained[msg.topic] = msg.payload  # [MQTT-3.3.1-5]
            else:
                self._retained.pop(msg.topic, None)  # zero bytes deletes it [MQTT-3.3.1-10/11]
        # Forwarded to current subscribers with RETAIN 0 (even the deleting one) [MQTT-3.3.1-9/12].
        route = self.on_route
        for s in list(self._clients.values()):
            if route is None or not route(s, msg):
                s._offer(msg)
        self._run_callbacks()

    def pingreq(self, session):
        """A PINGREQ from `session` (its keep-alive already reset): answered now, or by the
        on_ping hook later."""
        if self.on_ping is None or not self.on_ping(session):
            self.pingresp(session)

    def pingresp(self, session):
        if session.connected and self.running:
            session.inbox.append(PINGRESP)

    def retained(self):
        """{topic: payload} of the retained messages."""
        return dict(self._retained)

    def _send_retained(self, session, topic_filter):
        for topic, payload in list(self._retained.items()):
            if topic_matches(topic_filter, topic):
                session._offer_retained(topic_filter, topic, payload)

    def _run_callbacks(self):
        # A callback that publishes only queues more callbacks: everyone sees publish order.
        if self._dispatching:
            return
        self._dispatching = True
        try:
            while self._callbacks:
                cb, topic, payload = self._callbacks.popleft()
                cb(topic, payload)
        finally:
            self._dispatching = False


# --- registry: buses addressed like brokers -----------------------------------------------------

_registry = {}


def register(host, port, bus=None):
    """Make `bus` (a new one if None) the broker at host:port for emulated clients; returns it."""
    bus = Bus("%s:%d" % (host, port)) if bus is None else bus
    _registry[(str(host), int(port))] = bus
    return bus


def unregister(host, port):
    """Forget host:port; returns the bus that was there, or None."""
    return _registry.pop((str(host), int(port)), None)


def lookup(host, port):
    """The bus registered at host:port, or None."""
    return _registry.get((str(host), int(port)))


def unregister_all():
    _registry.clear()
