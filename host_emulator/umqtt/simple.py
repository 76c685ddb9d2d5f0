"""Stand-in for micropython-lib's `umqtt.simple` 1.8.0 (the release frozen into the
MicroPython firmware the project supports: connect(timeout=) is there since 1.5.0), so the
unmodified firmware runs on CPython. Written from its behaviour, packet by packet, over the
MicroPython-style sockets of host_emulator/umqtt/sockets.py (the in-process bus or TCP):

- connect() blocks: for the TCP connect and for CONNACK, bounded only by `timeout` (None:
  forever), which stays set on the socket afterwards;
- check_msg() reads the first byte without blocking and then puts the socket in blocking
  mode for the rest of the packet (and leaves it there);
- subscribe(), publish(qos=1) and unsubscribe() block for their acks, handing PUBLISHes met
  on the way to the callback; publish() writes in several calls;
- sizes are len() of what it is given: a str with non-ASCII text is miscounted and the
  broker drops the connection; a user with password None is a TypeError;
- no socket option is set; the firmware sets what it needs on `client.sock`;
- a method used before connect() raises AttributeError (sock is None); the broker's close
  is OSError(-1) in wait_msg() and an IndexError in connect() (the 4-byte read gives b"").
"""

import struct

from host_emulator.umqtt import sockets as socket
from host_emulator.umqtt.sockets import close_all  # noqa: F401 (re-exported)

_CONNACK, _PUBACK, _SUBACK, _UNSUBACK, _PINGRESP = 0x20, 0x40, 0x90, 0xB0, 0xD0
_MAX_SIZE = 2097152  # the largest remaining length simple.py asserts it can encode


class MQTTException(Exception):
    pass


def _varlen(n):
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


class MQTTClient:
    def __init__(
        self,
        client_id,
        server,
        port=0,
        user=None,
        password=None,
        keepalive=0,
        ssl=None,
        ssl_params={},
    ):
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
        assert 0 <= qos <= 2
        assert topic
        self.lw_topic = topic
        self.lw_msg = msg
        self.lw_qos = qos
        self.lw_retain = retain

    def _write_str(self, s):
        self.sock.write(struct.pack("!H", len(s)))
        self.sock.write(s)

    def connect(self, clean_session=True, timeout=None):
        if self.sock:
            self.sock.close()
        self.sock = socket.socket()
        self.sock.settimeout(timeout)
        self.sock.connect(socket.getaddrinfo(self.server, self.port)[0][-1])
        if self.ssl:
            raise NotImplementedError("emulator: TLS (ssl=) is not emulated")
        flags = clean_session << 1
        size = 12 + len(self.client_id)
        if self.user:
            flags |= 0xC0  # user name and password, always both
            size += 4 + len(self.user) + len(self.pswd)
        if self.keepalive:
            assert self.keepalive < 65536
        if self.lw_topic:
            flags |= 0x04 | (self.lw_qos & 3) << 3 | self.lw_retain << 5
            size += 4 + len(self.lw_topic) + len(self.lw_msg)
        self.sock.write(b"\x10" + _varlen(size))
        self.sock.write(b"\x00\x04MQTT\x04" + bytes((flags,)) + struct.pack("!H", self.keepalive))
        self._write_str(self.client_id)
        if self.lw_topic:
            self._write_str(self.lw_topic)
            self._write_str(self.lw_msg)
        if self.user:
            self._write_str(self.user)
            self._write_str(self.pswd)
        ack = self.sock.read(4)
        assert ack[0] == _CONNACK and ack[1] == 2
        if ack[3] != 0:
            raise MQTTException(ack[3])
        return ack[2] & 1

    def disconnect(self):
        self.sock.write(b"\xe0\x00")
        self.sock.close()

    def ping(self):
        """PINGREQ only; the PINGRESP is consumed by a later check_msg()/wait_msg()."""
        self.sock.write(b"\xc0\x00")

    def publish(self, topic, msg, retain=False, qos=0):
        size = 2 + len(topic) + len(msg) + (2 if qos > 0 else 0)
        assert size < _MAX_SIZE
        self.sock.write(bytes((0x30 | qos << 1 | retain,)) + _varlen(size))
        self._write_str(topic)
        if qos > 0:
            self.pid += 1
            pid = self.pid
            self.sock.write(struct.pack("!H", pid))
        self.sock.write(msg)
        if qos == 1:
            while True:
                if self.wait_msg() == _PUBACK:
                    assert self.sock.read(1) == b"\x02"
                    got = self.sock.read(2)
                    if got[0] << 8 | got[1] == pid:
                        return
        elif qos == 2:
            assert 0

    def _ack_pid(self, extra):
        # after an ack's first byte: its length byte, the packet id, `extra` - 1 more bytes
        # (simple.py checks the length byte of a PUBACK only)
        ack = self.sock.read(1 + 2 + (extra - 1))
        return ack[1] << 8 | ack[2], ack[3:]

    def _sub_or_unsub(self, first, topic, ack_op, qos=None):
        self.pid += 1
        pid = self.pid
        self.sock.write(bytes((first,)) + _varlen(4 + len(topic) + (qos is not None)))
        self.sock.write(struct.pack("!H", pid))
        self._write_str(topic)
        if qos is not None:
            self.sock.write(bytes((qos,)))
        while True:
            if self.wait_msg() == ack_op:
                got, codes = self._ack_pid(2 if qos is not None else 1)
                assert got == pid
                if codes and codes[0] == 0x80:
                    raise MQTTException(0x80)
                return

    def subscribe(self, topic, qos=0):
        assert self.cb is not None, "Subscribe callback is not set"
        self._sub_or_unsub(0x82, topic, _SUBACK, qos)

    def unsubscribe(self, topic):
        self._sub_or_unsub(0xA2, topic, _UNSUBACK)

    def _read_len(self):
        n, shift = 0, 0
        while True:
            b = self.sock.read(1)[0]
            n |= (b & 0x7F) << shift
            if not b & 0x80:
                return n
            shift += 7

    def wait_msg(self):
        """One packet: a PUBLISH goes to the callback (returns its first byte), a PINGRESP
        returns None, any other packet's first byte is returned with the rest unread."""
        first = self.sock.read(1)
        self.sock.setblocking(True)
        if first is None:
            return None
        if first == b"":
            raise OSError(-1, "connection closed")  # MicroPython: errno -1
        if first[0] == _PINGRESP:
            assert self.sock.read(1)[0] == 0
            return None
        op = first[0]
        if op & 0xF0 != 0x30:
            return op
        size = self._read_len()
        n = self.sock.read(2)
        n = n[0] << 8 | n[1]
        topic = self.sock.read(n)
        size -= n + 2
        if op & 6:
            pid = self.sock.read(2)
            pid = pid[0] << 8 | pid[1]
            size -= 2
        msg = self.sock.read(size)
        self.cb(topic, msg)
        if op & 6 == 2:
            self.sock.write(b"\x40\x02" + struct.pack("!H", pid))
        elif op & 6 == 4:
            assert 0
        return op

    def check_msg(self):
        """Like wait_msg() if the first byte of a packet is there, else None at once."""
        self.sock.setblocking(False)
        return self.wait_msg()
