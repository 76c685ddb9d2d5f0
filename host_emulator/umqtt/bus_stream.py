"""The in-process back end of the stand-in's sockets: an MQTT 3.1.1 byte stream to a
`host_emulator.bus.Bus`, so the client reads and writes bytes as it would over TCP, and a
board's partial reads, malformed packets and blocking waits behave as on a socket.

What the client writes is parsed packet by packet and acted on at once (CONNECT, PUBLISH
QoS 0/1, SUBSCRIBE, UNSUBSCRIBE, PINGREQ, DISCONNECT); what the bus sends back (CONNACK,
SUBACK, UNSUBACK, PUBACK, PINGRESP and the deliveries of the session's inbox) is appended to
the receive buffer in the order a broker sends it. A malformed packet makes the bus drop the
session (its will is published) and the stream reads EOF after what was already there.

Lockstep time does not move by itself: a blocking read that finds nothing calls
`bus.on_block(session)` once to advance the world; if that brings nothing it raises
RuntimeError (an emulator deadlock), never waits. `hold` (bytes, or None) limits how much
more of the receive buffer reads may see: a fault injection for partial messages.

A board whose WiFi is on when it connects receives through the air (host_emulator/umqtt/
air.py): with its radio in modem sleep, what the bus sends it (deliveries and acks alike)
reaches the receive buffer only at the radio's next wake; a blocking read waits for it (the
board's native call: the world moves on), bounded by the socket's timeout as the ESP32 port
bounds it (stream.port_wait_s).
"""

import errno
import struct

from host_emulator import board as _board
from host_emulator import bus as _bus
from host_emulator import clock as _clock
from host_emulator import native, network
from host_emulator import world as _world
from host_emulator.umqtt.air import Air
from host_emulator.umqtt.stream import Stream, port_wait_s

# MQTT 3.1.1 packet types (§2.2.1)
_CONNECT, _PUBLISH, _PUBACK, _SUBSCRIBE = 1, 3, 4, 8
_UNSUBSCRIBE, _PINGREQ, _DISCONNECT = 10, 12, 14


class Malformed(Exception):
    pass


def _length(n):
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def packet(first, body):
    n = len(body)
    # (a remaining length under 128 is its one byte: most packets)
    return bytes((first, n)) + body if n < 0x80 else bytes((first,)) + _length(n) + body


def _split(buf):
    """(first byte, body, bytes used) of the first complete packet in buf, or None."""
    if len(buf) < 2:
        return None
    n, shift, i = 0, 0, 1
    while True:
        if i >= len(buf):
            return None
        b = buf[i]
        n |= (b & 0x7F) << shift
        i += 1
        if not b & 0x80:
            break
        shift += 7
        if shift >= 28:
            raise Malformed("remaining length over 4 bytes")
    if len(buf) < i + n:
        return None
    return buf[0], bytes(buf[i : i + n]), i + n


class _Body:
    def __init__(self, body):
        self.b = body
        self.i = 0

    def take(self, n):
        if self.i + n > len(self.b):
            raise Malformed("packet shorter than its fields")
        out = self.b[self.i : self.i + n]
        self.i += n
        return out

    def u16(self):
        return struct.unpack("!H", self.take(2))[0]

    def string(self):
        return self.take(self.u16())

    def rest(self):
        out = self.b[self.i :]
        self.i = len(self.b)
        return out

    def done(self):
        return self.i >= len(self.b)


class BusStream(Stream):
    def __init__(self, bus):
        self.bus = bus
        self.session = None
        self.hold = None
        self.options = {}  # (level, option) -> value, as the caller set them
        self._tx = bytearray()
        self._rx = bytearray()
        self._eof = False  # the bus closed the connection (after what is in _rx)
        self._closed = False
        self._air = None  # the board's last hop when its WiFi is on (connect())
        self._board = None

    def __repr__(self):
        return "<bus stream %r %r>" % (self.bus.name, self.session)

    def setsockopt(self, level, opt, value):
        self.options[(level, opt)] = value

    def connect(self, addr):
        if not self.bus.running:
            raise OSError(errno.ECONNREFUSED, "ECONNREFUSED")
        radio = network.radio_of_active_board()
        self._air = Air(radio) if radio is not None else None
        self._board = _board.active_or_none()

    def _arrive(self, data):
        """Bytes the bus sends the client: into the receive buffer, through the air."""
        air = self._air
        if air is None:
            self._rx += data
        else:
            self._rx += air.send(data, _clock.now_us())

    def _in_air(self):
        return self._air is not None and bool(self._air.chunks)

    # -- the broker's side ------------------------------------------------------------------
    def _pump(self):
        """Move the session's deliveries into the receive buffer; notice a closed session."""
        bus = self.bus
        if bus._expired_at != _clock.now_us():  # (Bus.expire's own first test, inline)
            bus.expire()
        air = self._air
        if air is not None and air.chunks:
            self._rx += air.arrived(_clock.now_us())
        s = self.session
        if s is None:
            return
        while s.inbox:
            d = s.inbox.popleft()
            if d is _bus.PINGRESP:
                self._arrive(b"\xd0\x00")
                continue
            retain = 1 if getattr(d, "retain", False) else 0
            self._arrive(packet(0x30 | retain, struct.pack("!H", len(d[0])) + d[0] + d[1]))
        if not s.connected:
            self._eof = True

    def _handle(self, first, body):
        kind = first >> 4
        if first & 0xF6 == 0x30 and self.session is not None and len(body) >= 2:
            # a QoS 0 PUBLISH (the firmware's every message): the general case's checks and
            # actions without its field reader
            n = (body[0] << 8) | body[1]
            if 2 + n <= len(body):
                topic = body[2 : 2 + n]
                try:
                    _bus.check_topic_name(topic)
                except ValueError:
                    raise Malformed("bad topic name") from None
                self.session.publish(topic, body[2 + n :], bool(first & 1))
                self._pump()
                return
        b = _Body(body)
        if self.session is None:
            if kind != _CONNECT:
                raise Malformed("first packet is not CONNECT")  # [MQTT-3.1.0-1]
            self._connect(b)
            return
        s = self.session
        if kind not in (_PUBLISH, _SUBSCRIBE, _UNSUBSCRIBE) and first & 0x0F:
            raise Malformed("reserved flags set")  # [MQTT-2.2.2-2]
        if kind in (_PINGREQ, _DISCONNECT) and body or kind == _PUBACK and len(body) != 2:
            raise Malformed("wrong remaining length")
        if kind == _PUBLISH:
            qos = (first >> 1) & 3
            if qos == 3:
                raise Malformed("QoS 3")  # [MQTT-3.3.1-4]
            topic = b.string()
            pid = b.u16() if qos else None
            try:
                _bus.check_topic_name(topic)
            except ValueError:
                raise Malformed("bad topic name") from None
            s.publish(topic, b.rest(), bool(first & 1))
            self._pump()
            if qos == 1:
                self._arrive(packet(0x40, struct.pack("!H", pid)))
            elif qos == 2:
                self._arrive(packet(0x50, struct.pack("!H", pid)))  # PUBREC
        elif kind == _SUBSCRIBE:
            if first & 0x0F != 2:
                raise Malformed("SUBSCRIBE flags")  # [MQTT-3.8.1-1]
            pid = b.u16()
            filters = []
            while not b.done():
                f = b.string()
                qos = b.take(1)[0]
                if qos > 2:
                    raise Malformed("SUBSCRIBE QoS")  # [MQTT-3.8.3-4]
                try:
                    _bus.check_topic_filter(f)
                except ValueError:
                    raise Malformed("bad topic filter") from None
                filters.append(f)
            if not filters:
                raise Malformed("SUBSCRIBE without a filter")  # [MQTT-3.8.3-3]
            self._pump()
            self._arrive(packet(0x90, struct.pack("!H", pid) + bytes(len(filters))))
            for f in filters:  # the retained messages follow the SUBACK
                s.subscribe(f)
            self._pump()
        elif kind == _UNSUBSCRIBE:
            if first & 0x0F != 2:
                raise Malformed("UNSUBSCRIBE flags")  # [MQTT-3.10.1-1]
            pid = b.u16()
            while not b.done():
                s.unsubscribe(b.string())
            self._pump()
            self._arrive(packet(0xB0, struct.pack("!H", pid)))
        elif kind == _PINGREQ:
            s.pingreq()
            self._pump()
        elif kind == _DISCONNECT:
            s.disconnect()
            self._eof = True
        elif kind == _PUBACK:
            s.ping()  # any packet keeps the session alive; the bus sends QoS 0 only
        else:
            raise Malformed("packet type %d from a client" % kind)

    def _connect(self, b):
        if b.string() != b"MQTT" or b.take(1) != b"\x04":
            self._arrive(packet(0x20, b"\x00\x01"))  # unacceptable protocol version
            self._eof = True
            return
        flags = b.take(1)[0]
        keepalive = b.u16()
        client_id = b.string()
        will = None
        if flags & 0x04:
            topic, msg = b.string(), b.string()
            will = (topic, msg, bool(flags & 0x20))
        user = b.string().decode("utf-8") if flags & 0x80 else None
        password = b.string().decode("utf-8") if flags & 0x40 else None
        if not b.done():
            raise Malformed("CONNECT longer than its fields")
        try:
            self.session = self.bus.connect(
                client_id,
                will=will,
                clean_session=bool(flags & 2),
                user=user,
                password=password,
                keepalive=keepalive,
            )
        except _bus.Refused as e:
            self._arrive(packet(0x20, bytes((0, e.code))))
            self._eof = True  # the server closes the connection [MQTT-3.2.2-5]
            return
        except ConnectionRefusedError:
            self._eof = True
            return
        self._arrive(packet(0x20, bytes((1 if self.session.session_present else 0, 0))))

    def _violation(self):
        if self.session is not None:
            self.session.drop()  # the broker closes: the will goes out
        self._eof = True
        self._tx.clear()

    # -- the client's side ------------------------------------------------------------------
    def _send(self, data, block):
        if self._closed:
            raise OSError(errno.EBADF, "EBADF")
        self._pump()
        if self._eof:
            raise OSError(errno.ECONNRESET, "ECONNRESET")
        self._tx += data
        try:
            while True:
                p = _split(self._tx)
                if p is None:
                    break
                first, body, used = p
                del self._tx[:used]
                self._handle(first, body)
                if self._eof:
                    self._tx.clear()
                    break
        except Malformed:
            self._violation()
        return len(data)

    def _visible(self):
        return len(self._rx) if self.hold is None else min(self.hold, len(self._rx))

    def readinto(self, buf, n=None):
        # the firmware's every poll reads here, non-blocking, mostly a byte at a time: what
        # Stream.readinto does over _recv(want, False), in one call
        if self.timeout != 0 or self._closed or self.hold is not None:
            return Stream.readinto(self, buf, n)
        mv = memoryview(buf).cast("B")
        want = len(mv) if n is None else min(n, len(mv))
        if want < 0:
            return Stream.readinto(self, buf, n)
        s = self.session  # _pump() only when it has something to do (its tests, inline)
        if (
            self.bus._expired_at != _clock.now_us()
            or s is None
            or s.inbox
            or not s.connected
            or self._air is not None
        ):
            self._pump()
        rx = self._rx
        k = want if want < len(rx) else len(rx)
        if k:
            mv[:k] = rx[:k]
            del rx[:k]
            return k
        return 0 if self._eof and not rx and not self._in_air() else None

    def _wait_for_air(self):
        """A blocking read with nothing visible but bytes in the air: the board waits in the
        native call for them, at most as long as the port's timeout lets it; False if that
        ran out first."""
        wait = self._air.next_us() - _clock.now_us()
        bound = None if not self.timeout else int(port_wait_s(self.timeout) * 1e6)
        with native.blocking():
            _world.spend_us(wait if bound is None else min(wait, bound), self._board)
        self._pump()
        return bound is None or wait <= bound

    def _recv(self, n, block):
        if self._closed:
            raise OSError(errno.EBADF, "EBADF")
        self._pump()
        while block and not self._visible() and self._in_air():
            if not self._wait_for_air():
                raise OSError(errno.ETIMEDOUT, "ETIMEDOUT")
        if not self._visible() and block and not self._eof and self.bus.on_block is not None:
            with native.blocking():  # the board waits in a native call: its IRQs wait too
                self.bus.on_block(self.session)
            self._pump()
        k = min(n, self._visible())
        if k:
            out = bytes(self._rx[:k])
            del self._rx[:k]
            if self.hold is not None:
                self.hold -= k
            return out
        if self._eof and not self._rx and not self._in_air():
            return b""
        if not block:
            return None
        if self.timeout:
            raise OSError(errno.ETIMEDOUT, "ETIMEDOUT")  # lockstep: the wait found nothing
        raise RuntimeError(
            "emulator deadlock: a blocking read on bus %r would wait forever "
            "(nothing pending for %r; set bus.on_block to advance the world)"
            % (self.bus.name, self.session and self.session.client_id)
        )

    def close(self):
        """Close without DISCONNECT: the bus publishes the will."""
        if not self._closed:
            self._closed = True
            if self.session is not None:
                self.session.drop()
