"""Stand-in for micropython-lib `umqtt.simple` 1.8.0 (micropython/umqtt.simple/umqtt/simple.py
@ee4bb8f) so unmodified firmware runs on CPython. Same public API, same failure modes.

The backend is chosen at `connect()`:
- a `host_emulator.bus.Bus` registered at server:port: in-process, instant, deterministic;
- otherwise a real broker over TCP, through paho-mqtt 2.2.0 (MQTT 3.1.1) with its network
  loop in a background thread; inbound packets are queued and handed out by
  `check_msg()`/`wait_msg()` in the caller's thread, as the board would read its socket.

`client.sock` is the connection object (None before `connect()`, as in simple.py);
`client.sock.close()` drops the link without DISCONNECT, like closing the board's socket.

Errors follow simple.py: a method used before `connect()` raises AttributeError (sock is None),
a refused CONNACK raises MQTTException(code), a broken link raises OSError (OSError(-1) when
reading hits the broker's close, as simple.py's wait_msg does on b""). errno values come from
the `errno` module the firmware sees (on a real ESP32: ETIMEDOUT 116, ENOTCONN 128).
"""

import contextlib
import errno
import socket
import struct
import threading
import time
import weakref
from collections import deque

from host_emulator import bus as _bus

# simple.py's connect(timeout=None) blocks forever; the emulator bounds the wait for CONNACK.
DEFAULT_CONNECT_TIMEOUT = 5.0

_PUBACK, _SUBACK, _UNSUBACK = 0x40, 0x90, 0xB0


class MQTTException(Exception):
    pass


def _blocking():
    """`host_emulator.native.blocking()` if the emulator provides it: a blocking native call."""
    try:
        from host_emulator import native
    except ModuleNotFoundError as e:
        if e.name != "host_emulator.native":
            raise
        return contextlib.nullcontext()
    return native.blocking()


def _bytes(x):
    # simple.py writes str or any buffer to the socket; len() of anything else raises TypeError.
    if isinstance(x, str):
        return x.encode("utf-8")
    if isinstance(x, (bytes, bytearray, memoryview)):
        return bytes(x)
    raise TypeError("object of type '%s' has no len()" % type(x).__name__)


def _miscounted(*items):
    # simple.py sizes packets with len() of what it is given: for a str with non-ASCII text
    # that counts characters, not the UTF-8 bytes written, so the packet is malformed.
    return any(isinstance(x, str) and not x.isascii() for x in items)


def _no_sock(attr):
    return AttributeError("'NoneType' object has no attribute '%s'" % attr)


class MQTTClient:
    def __init__(self, client_id, server, port=0, user=None, password=None, keepalive=0,
                 ssl=None, ssl_params={}):
        if port == 0:
            port = 8883 if ssl else 1883
        self.client_id = client_id
        self.sock = None
        self.server = server
        self.port = port
        self.ssl = ssl
        self.ssl_params = ssl_params
        self.pid = 0
        self.cb = None
        self.user = user
        self.pswd = password
        self.keepalive = keepalive
        self.lw_topic = None
        self.lw_msg = None
        self.lw_qos = 0
        self.lw_retain = False

    def set_callback(self, f):
        self.cb = f

    def set_last_will(self, topic, msg, retain=False, qos=0):
        # Like simple.py: only checked here, stored, and sent with the next CONNECT.
        assert 0 <= qos <= 2
        assert topic
        self.lw_topic = topic
        self.lw_msg = msg
        self.lw_qos = qos
        self.lw_retain = retain

    def connect(self, clean_session=True, timeout=None):
        """CONNECT; returns the session-present flag (0 or 1, an int as in simple.py)."""
        if self.sock:
            self.sock.close()  # no DISCONNECT: the broker publishes the old will
        if self.keepalive:
            assert self.keepalive < 65536
        if self.user and self.pswd is None:
            raise TypeError("object of type 'NoneType' has no len()")  # simple.py len(self.pswd)
        bus = _bus.lookup(self.server, self.port)
        if bus is not None:
            self.sock = _BusLink(bus)
        else:
            if self.ssl:
                raise NotImplementedError("emulator: TLS (ssl=) is not emulated")
            self.sock = _PahoLink(self.server, self.port)
        will = None
        if self.lw_topic:
            will = (_bytes(self.lw_topic), _bytes(self.lw_msg), bool(self.lw_retain), self.lw_qos)
        user = _bytes(self.user).decode("utf-8") if self.user else None
        pswd = _bytes(self.pswd).decode("utf-8") if self.user else None
        cid = _bytes(self.client_id).decode("utf-8")
        with _blocking():
            return self.sock.connect(cid, bool(clean_session), user, pswd, self.keepalive,
                                     will, timeout)

    def disconnect(self):
        if self.sock is None:
            raise _no_sock("write")
        self.sock.disconnect()

    def ping(self):
        """PINGREQ only; the PINGRESP is consumed by a later check_msg()/wait_msg()."""
        if self.sock is None:
            raise _no_sock("write")
        self.sock.ping()

    def publish(self, topic, msg, retain=False, qos=0):
        if self.sock is None:
            raise _no_sock("write")
        broken = _miscounted(topic, msg)
        topic = _bytes(topic)
        msg = _bytes(msg)
        sz = 2 + len(topic) + len(msg)
        if qos > 0:
            sz += 2
        assert sz < 2097152
        if qos == 2:
            # simple.py writes the QoS 2 PUBLISH and then hits `assert 0`; the PUBREC that
            # follows would desynchronise its reader. We refuse before sending anything.
            assert 0, "QoS 2 is not supported by umqtt.simple"
        if qos > 0:
            self.pid += 1
        if broken:
            self.sock.protocol_error()  # the broker drops a client sending garbage
            return
        token = self.sock.publish(topic, msg, bool(retain), qos, self.pid)
        if qos == 1 and token is not None:
            with _blocking():
                self._wait_ack(_PUBACK, token)

    def subscribe(self, topic, qos=0):
        assert self.cb is not None, "Subscribe callback is not set"
        if self.sock is None:
            raise _no_sock("write")
        self.pid += 1
        if _miscounted(topic):
            self.sock.protocol_error()
            token = None
        else:
            token = self.sock.subscribe(_bytes(topic), qos, self.pid)
        with _blocking():
            code = self._wait_ack(_SUBACK, token)
        if code == 0x80:
            raise MQTTException(code)

    def unsubscribe(self, topic):
        if self.sock is None:
            raise _no_sock("write")
        self.pid += 1
        token = self.sock.unsubscribe(_bytes(topic), self.pid)
        with _blocking():
            self._wait_ack(_UNSUBACK, token)

    def wait_msg(self):
        """Wait for one packet: a PUBLISH goes to the callback (returns its first byte),
        a PINGRESP returns None."""
        if self.sock is None:
            raise _no_sock("read")
        with _blocking():
            ev = self.sock.read_event(True)
        return self._process(ev)

    def check_msg(self):
        """Like wait_msg() if a packet is pending, else None at once."""
        if self.sock is None:
            raise _no_sock("setblocking")
        ev = self.sock.read_event(False)
        if ev is None:
            return None
        return self._process(ev)

    # internals
    def _process(self, ev):
        kind = ev[0]
        if kind == "ping":
            return None
        if kind == "ack":
            return ev[1]  # simple.py returns the op of other packets to its caller
        _, topic, msg, op = ev
        self.cb(topic, msg)
        if op & 6 == 4:
            assert 0  # simple.py: a QoS 2 delivery (after calling the callback)
        return op

    def _wait_ack(self, op, token):
        # As simple.py: read packets until the ack; PUBLISHes met on the way go to the callback.
        while True:
            ev = self.sock.read_event(True)
            if ev[0] == "ack":
                if ev[1] == op and ev[2] == token:
                    return ev[3]
                continue
            self._process(ev)


# --- backend: in-process bus -------------------------------------------------------------------

_open_links = weakref.WeakSet()  # every connection made, for close_all()


def close_all():
    """Close every emulated MQTT connection of this process without DISCONNECT, as a board's
    reset does (the brokers publish the wills)."""
    for link in list(_open_links):
        try:
            link.close()
        except Exception:  # already gone
            pass
    _open_links.clear()


class _BusLink:
    """A connection to a Bus. Acks and PINGRESPs are answered at once but queued behind the
    messages already in the inbox, as they would be in a socket's receive buffer."""

    def __init__(self, bus):
        _open_links.add(self)
        self.bus = bus
        self.session = None
        self.closed = False
        self.failed = False  # the TCP connect failed: the socket never connected
        self._acks = deque()  # [messages ahead of it, event]

    def __repr__(self):
        return "<bus link %r %r>" % (self.bus.name, self.session)

    def connect(self, client_id, clean_session, user, password, keepalive, will, timeout):
        try:
            self.session = self.bus.connect(client_id, will=will and will[:3],
                                            clean_session=clean_session, user=user,
                                            password=password, keepalive=keepalive)
        except _bus.Refused as e:
            raise MQTTException(e.code) from None
        except ConnectionRefusedError:
            self.failed = True
            raise OSError(errno.ECONNREFUSED, "ECONNREFUSED") from None
        return 1 if self.session.session_present else 0

    def _live(self):
        if self.closed:
            raise OSError(errno.EBADF, "socket closed")
        if self.failed:
            raise OSError(errno.ENOTCONN, "ENOTCONN")
        self.bus.expire()
        s = self.session
        if s is None or not s.connected:
            raise OSError(errno.ECONNRESET, "connection closed by the broker")
        return s

    def _queue(self, event):
        self._acks.append([len(self.session.inbox), event])

    def publish(self, topic, msg, retain, qos, pid):
        s = self._live()
        try:
            _bus.check_topic_name(topic)
        except ValueError:
            s.drop()  # a malformed PUBLISH: the broker closes the connection [MQTT-3.3.2-2]
            return None
        if qos not in (0, 1):
            s.drop()  # QoS bits 11 are malformed [MQTT-3.3.1-4]
            return None
        s.publish(topic, msg, retain)
        if qos == 1:
            self._queue(("ack", _PUBACK, pid, 0))
            return pid
        return None

    def subscribe(self, topic_filter, qos, pid):
        s = self._live()
        if qos not in (0, 1, 2):
            s.drop()  # [MQTT-3.8.3-4]
            return pid
        n = len(s.inbox)
        try:
            s.subscribe(topic_filter, qos)
        except ValueError:
            s.drop()  # an invalid filter: the broker closes the connection (§4.7)
            return pid
        self._acks.append([n, ("ack", _SUBACK, pid, 0)])  # SUBACK before the retained messages
        return pid

    def unsubscribe(self, topic_filter, pid):
        s = self._live()
        try:
            s.unsubscribe(topic_filter)
        except ValueError:
            s.drop()
            return pid
        self._queue(("ack", _UNSUBACK, pid, 0))
        return pid

    def ping(self):
        self._live().ping()
        self._queue(("ping",))

    def protocol_error(self):
        """We sent something malformed: the broker closes the connection."""
        self._live().drop()

    def disconnect(self):
        self._live().disconnect()
        self.closed = True

    def close(self):
        """Close the socket without DISCONNECT: the broker publishes the will."""
        if not self.closed:
            self.closed = True
            if self.session is not None:
                self.session.drop()

    kill = close

    def _next(self):
        if self._acks and self._acks[0][0] <= 0:
            return self._acks.popleft()[1]
        s = self.session
        if s is not None and s.inbox:
            d = s.inbox.popleft()
            for a in self._acks:
                a[0] -= 1
            return ("msg", d[0], d[1], 0x31 if getattr(d, "retain", False) else 0x30)
        return None

    def read_event(self, block):
        if self.closed:
            raise OSError(errno.EBADF, "socket closed")
        if self.failed:
            raise OSError(errno.ENOTCONN, "ENOTCONN")
        self.bus.expire()
        ev = self._next()
        if ev is not None:
            return ev
        s = self.session
        if s is None or not s.connected:
            raise OSError(-1, "connection closed by the broker")  # simple.py: read gave b""
        if not block:
            return None
        if self.bus.on_block is not None:
            self.bus.on_block(s)
            ev = self._next()
            if ev is not None:
                return ev
            if not s.connected:
                raise OSError(-1, "connection closed by the broker")
        raise RuntimeError("emulator deadlock: wait_msg() on bus %r would block forever "
                           "(nothing pending for %r; set bus.on_block to advance the world)"
                           % (self.bus.name, s.client_id))


# --- backend: real broker via paho-mqtt ----------------------------------------------------------

_paho_class = None


def _paho_client_class():
    """paho Client subclass; the overrides use paho-mqtt 2.2.0 private methods (pinned)."""
    global _paho_class
    if _paho_class is not None:
        return _paho_class
    from paho.mqtt import client as mqtt

    class Client(mqtt.Client):
        umqtt_link = None

        def _check_keepalive(self):
            # umqtt never pings on its own (the firmware calls ping()), so paho's automatic
            # PINGREQ and its PINGRESP watchdog are off; the broker still enforces
            # 1.5 x keepalive [MQTT-3.1.2-24]. paho has no public switch for this.
            pass

        def _handle_connack(self):
            # The raw 3.1.1 return code (paho converts it to an MQTT 5 reason code).
            if self.umqtt_link is not None:
                self.umqtt_link._on_connack(bytes(self._in_packet["packet"][:2]))
            return super()._handle_connack()

        def _handle_pingresp(self):
            rc = super()._handle_pingresp()
            if self.umqtt_link is not None:
                self.umqtt_link._push(("ping",))
            return rc

        def _handle_pubackcomp(self, cmd):
            # Only real PUBACKs (paho's on_publish also fires for QoS 0 sends).
            mid = struct.unpack("!H", bytes(self._in_packet["packet"][:2]))[0]
            rc = super()._handle_pubackcomp(cmd)
            if cmd == "PUBACK" and self.umqtt_link is not None:
                self.umqtt_link._push(("ack", _PUBACK, mid, 0))
            return rc

    _paho_class = Client
    return Client


class _PahoLink:
    """A TCP connection to a real broker, run by paho in a background thread."""

    def __init__(self, host, port):
        _open_links.add(self)
        self.host = host
        self.port = port
        self.client = None
        self.closed = False
        self.failed = False  # the TCP connect failed: the socket never connected
        self.read_timeout = None  # simple.py: the connect timeout lasts until the first read
        self._cond = threading.Condition()
        self._events = deque()
        self._lost = False
        self._connack = None

    def __repr__(self):
        return "<paho link %s:%s>" % (self.host, self.port)

    # paho thread side
    def _push(self, event):
        with self._cond:
            self._events.append(event)
            self._cond.notify_all()

    def _on_connack(self, raw):
        with self._cond:
            self._connack = raw
            self._cond.notify_all()

    def _on_message(self, client, userdata, m):
        op = 0x30 | (0x08 if m.dup else 0) | (m.qos << 1) | (1 if m.retain else 0)
        self._push(("msg", m.topic.encode("utf-8"), bytes(m.payload), op))

    def _on_subscribe(self, client, userdata, mid, reason_codes, properties):
        self._push(("ack", _SUBACK, mid, int(reason_codes[0].value) if reason_codes else 0))

    def _on_unsubscribe(self, client, userdata, mid, reason_codes, properties):
        self._push(("ack", _UNSUBACK, mid, 0))

    def _on_disconnect(self, client, userdata, flags, reason_code, properties):
        with self._cond:
            self._lost = True
            self._cond.notify_all()

    @staticmethod
    def _on_socket_open(client, userdata, sock):
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # see FACTS.md F

    # caller side
    def connect(self, client_id, clean_session, user, password, keepalive, will, timeout):
        from paho.mqtt import client as mqtt

        if not client_id and not clean_session:
            raise MQTTException(2)  # the broker would refuse it [MQTT-3.1.3-8]; paho won't send
        wait = DEFAULT_CONNECT_TIMEOUT if timeout is None else timeout
        c = _paho_client_class()(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id,
                                 clean_session=clean_session, protocol=mqtt.MQTTv311,
                                 reconnect_on_failure=False)
        c.umqtt_link = self
        c.connect_timeout = wait
        if user:
            c.username_pw_set(user, password)
        if will is not None:
            topic, msg, retain, qos = will
            c.will_set(topic.decode("utf-8"), msg, qos, retain)
        c.on_socket_open = self._on_socket_open
        c.on_message = self._on_message
        c.on_subscribe = self._on_subscribe
        c.on_unsubscribe = self._on_unsubscribe
        c.on_disconnect = self._on_disconnect
        self.client = c
        try:
            c.connect(self.host, self.port, keepalive)
        except ConnectionRefusedError:
            self.failed = True
            raise OSError(errno.ECONNREFUSED, "ECONNREFUSED") from None
        except socket.timeout:
            self.failed = True
            raise OSError(errno.ETIMEDOUT, "ETIMEDOUT") from None
        except OSError:
            self.failed = True
            raise
        c.loop_start()
        deadline = time.monotonic() + wait
        with self._cond:
            while self._connack is None and not self._lost:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            connack, lost = self._connack, self._lost
        if connack is None:
            self._kill()
            if lost:
                # simple.py: resp = sock.read(4) got b"", then resp[0] fails
                raise IndexError("bytes index out of range")
            raise OSError(errno.ETIMEDOUT, "ETIMEDOUT (no CONNACK)")
        if connack[1] != 0:
            raise MQTTException(connack[1])  # the broker then closes [MQTT-3.2.2-5]
        self.read_timeout = timeout
        return connack[0] & 1

    def _live(self):
        if self.closed:
            raise OSError(errno.EBADF, "socket closed")
        if self.failed:
            raise OSError(errno.ENOTCONN, "ENOTCONN")
        with self._cond:
            if self._lost:
                raise OSError(errno.ECONNRESET, "connection closed by the broker")
        return self.client

    def protocol_error(self):
        """We sent something malformed: the broker closes the connection; so do we, for it."""
        self._live()
        self._violation()

    def _violation(self):
        with self._cond:
            self._lost = True
            self._cond.notify_all()
        self._kill()

    def _check(self, rc):
        from paho.mqtt import client as mqtt
        if rc == mqtt.MQTT_ERR_NO_CONN:
            raise OSError(errno.ECONNRESET, "connection closed by the broker")

    def publish(self, topic, msg, retain, qos, pid):
        c = self._live()
        try:
            _bus.check_topic_name(topic)
        except ValueError:
            self._violation()  # [MQTT-3.3.2-2]; paho itself would refuse to send it
            return None
        if qos not in (0, 1):
            self._violation()  # [MQTT-3.3.1-4]
            return None
        info = c.publish(topic.decode("utf-8"), msg, qos, retain)
        self._check(info.rc)
        return info.mid if qos == 1 else None

    def subscribe(self, topic_filter, qos, pid):
        c = self._live()
        try:
            _bus.check_topic_filter(topic_filter)
            if qos not in (0, 1, 2):
                raise ValueError(qos)
        except ValueError:
            self._violation()  # §4.7, [MQTT-3.8.3-4]
            return None
        rc, mid = c.subscribe(topic_filter.decode("utf-8"), qos)
        self._check(rc)
        return mid

    def unsubscribe(self, topic_filter, pid):
        c = self._live()
        try:
            _bus.check_topic_filter(topic_filter)
        except ValueError:
            self._violation()
            return None
        rc, mid = c.unsubscribe(topic_filter.decode("utf-8"))
        self._check(rc)
        return mid

    def ping(self):
        c = self._live()
        self._check(c._send_pingreq())  # paho 2.2.0 has no public PINGREQ

    def disconnect(self):
        c = self._live()
        c.disconnect()  # the loop thread writes DISCONNECT, closes the socket and ends
        c.loop_stop()
        self.closed = True

    def _kill(self):
        c = self.client
        if c is None:
            return
        sock = c.socket()
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)  # FIN without DISCONNECT: the will goes out
            except OSError:
                pass
        c.loop_stop()
        sock = c.socket()
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

    def close(self):
        """Close the socket without DISCONNECT: the broker publishes the will."""
        if not self.closed:
            self.closed = True
            self._kill()

    kill = close

    def read_event(self, block):
        if self.closed:
            raise OSError(errno.EBADF, "socket closed")
        if self.failed:
            raise OSError(errno.ENOTCONN, "ENOTCONN")
        timeout, self.read_timeout = self.read_timeout, None
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                if self._events:
                    return self._events.popleft()
                if self._lost:
                    raise OSError(-1, "connection closed by the broker")
                if not block:
                    return None
                if deadline is None:
                    self._cond.wait()
                else:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise OSError(errno.ETIMEDOUT, "ETIMEDOUT")
                    self._cond.wait(left)
