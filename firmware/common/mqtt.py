# The board's own MQTT 3.1.1 packet I/O over the socket umqtt.simple connected (QoS 0 only).
#
# umqtt.simple's check_msg() reads one byte without blocking and then blocks for the rest of
# the packet, its subscribe() blocks for SUBACK and its publish() writes with the socket in
# blocking mode in up to four calls: a stalled TCP session holds the caller for as long as it
# lasts. Here every socket call is non-blocking (FACTS G): the Reader assembles packets across
# polls in a buffer of its own, the Writer keeps what the socket did not take and sends it on
# the next poll. Section numbers: MQTT 3.1.1 (OASIS, 29 Oct 2014).
from micropython import const

PUBLISH = const(3)
SUBACK = const(9)
PINGRESP = const(13)

PINGREQ_PACKET = b"\xc0\x00"  # §3.12
_SUBSCRIBE = const(0x82)  # §3.8.1: type 8, flags 0010
_MAX_LENGTH_BYTES = const(4)  # §2.2.3: the remaining length takes at most four bytes


class ProtocolError(Exception):
    """The broker sent what MQTT 3.1.1 does not allow: the connection is unusable."""


def encode_length(n):
    """§2.2.3 variable length encoding of `n` as bytes."""
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _string(s):
    return bytes((len(s) >> 8, len(s) & 0xFF)) + s


def publish_packet(topic, payload, retain=False):
    """PUBLISH, QoS 0 (§3.3): one buffer, so it is written (or kept) whole."""
    if isinstance(topic, str):
        topic = topic.encode()
    if isinstance(payload, str):
        payload = payload.encode()
    body = len(topic) + 2 + len(payload)
    return b"".join(
        (bytes((0x30 | (1 if retain else 0),)), encode_length(body), _string(topic), payload)
    )


def subscribe_packet(pid, topics):
    """One SUBSCRIBE for every filter, QoS 0 (§3.8): the SUBACK is read like any packet."""
    parts = [bytes((pid >> 8, pid & 0xFF))]
    for t in topics:
        parts.append(_string(t.encode() if isinstance(t, str) else t))
        parts.append(b"\x00")
    body = b"".join(parts)
    return bytes((_SUBSCRIBE,)) + encode_length(len(body)) + body


class Reader:
    """Assembles incoming packets from a non-blocking socket.

    read(sock) returns a packet type when one is complete (its body is `body[:length]`),
    or None when the socket has nothing more for now; a PUBLISH longer than `max_packet` is
    read and thrown away (`oversize` is its length, its topic kept when it fits), so no
    payload can exhaust the heap. EOF raises OSError; a malformed header ProtocolError.
    """

    def __init__(self, max_packet):
        self.body = bytearray(max_packet)
        self._mv = memoryview(self.body)
        self._one = bytearray(1)
        self.received = 0  # bytes taken from the socket
        self.reset()

    def reset(self):
        self.kind = 0  # type of the packet being read, 0 = waiting for its first byte
        self.flags = 0
        self.length = 0
        self._shift = 0  # while the remaining length is read; -1 once it is complete
        self._got = 0  # body bytes read so far
        self.oversize = 0  # > 0: the packet's length, its body being skipped

    def _byte(self, sock):
        n = sock.readinto(self._one)
        if n is None:
            return -1  # nothing there now
        if n == 0:
            raise OSError(-1, "connection closed by the broker")
        self.received += 1
        return self._one[0]

    def read(self, sock):
        if self.kind == 0:
            b = self._byte(sock)
            if b < 0:
                return None
            if b >> 4 == 0:
                raise ProtocolError("packet type 0")
            self.reset()
            self.kind = b >> 4
            self.flags = b & 0x0F
        while self._shift >= 0:
            b = self._byte(sock)
            if b < 0:
                return None
            self.length |= (b & 0x7F) << self._shift
            if b & 0x80 == 0:
                self._shift = -1
                if self.length > len(self.body):
                    self.oversize = self.length
            else:
                self._shift += 7
                if self._shift >= 7 * _MAX_LENGTH_BYTES:
                    raise ProtocolError("remaining length over 4 bytes")
        cap = len(self.body)
        keep = cap // 2  # a skipped packet keeps its first half buffer (the topic) intact
        while self._got < self.length:
            start = self._got
            if start >= cap:  # skipping: the rest cycles through the second half
                start = keep + (start - cap) % (cap - keep)
            want = min(self.length - self._got, cap - start)
            n = sock.readinto(self._mv[start : start + want])
            if n is None:
                return None
            if n == 0:
                raise OSError(-1, "connection closed by the broker")
            self.received += n
            self._got += n
        kind = self.kind
        self.kind = 0
        return kind

    def topic(self):
        """The topic of the PUBLISH just read (bytes), or None if it did not fit."""
        n = (self.body[0] << 8) | self.body[1]
        if self.oversize and 2 + n > len(self.body) // 2:
            return None
        if 2 + n > self.length:
            raise ProtocolError("topic longer than the PUBLISH")
        return bytes(self._mv[2 : 2 + n])

    def payload(self):
        """The payload of the PUBLISH just read (QoS 0: right after the topic), as bytes."""
        n = (self.body[0] << 8) | self.body[1]
        start = 2 + n
        if self.flags & 6:
            start += 2  # a packet identifier (QoS 1/2: never subscribed, but allowed)
        return bytes(self._mv[start : self.length])


class Writer:
    """Writes whole packets to a non-blocking socket; what it does not take now is kept (up
    to `capacity` bytes) and sent first on the next flush(). A packet that does not fit is
    dropped whole (counted): the stream never carries half a packet followed by another."""

    def __init__(self, capacity):
        self.capacity = capacity
        self._out = b""
        self.dropped = 0  # packets refused because the backlog was full
        self.sent = 0  # bytes the socket took

    def pending(self):
        return len(self._out)

    def send(self, sock, packet):
        """True if the packet went out or was queued behind the backlog."""
        if self._out:
            self.flush(sock)
        if self._out:
            if len(self._out) + len(packet) > self.capacity:
                self.dropped += 1
                return False
            self._out = self._out + packet
            return True
        self._out = packet
        self.flush(sock)
        return True

    def flush(self, sock):
        """Write what the socket takes now; True when nothing is left."""
        out = self._out
        if not out:
            return True
        n = sock.write(out)
        if n is None:
            n = 0  # EAGAIN: the send buffer is full
        self.sent += n
        self._out = out[n:] if n < len(out) else b""
        return not self._out
