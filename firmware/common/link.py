# The board's link to the broker: WiFi station, MQTT with a last will, subscriptions,
# keepalive pings, reconnection with back-off (FACTS B2: umqtt.simple pings only when told to
# and does not resubscribe).
#
# The control loop never waits on the network (SPEC §9.3). umqtt.simple only opens the
# connection: connect(timeout=) bounds the TCP connect and the wait for CONNACK, and runs
# only while the link is down, after before_block() has put the drives to standstill. From
# then on the socket is non-blocking and common/mqtt.py reads and writes it: a poll takes at
# most read_budget bytes and never waits for the rest of a packet, a publish the socket
# cannot take now is kept and sent on the next poll. Whatever goes wrong on the link (a
# broken or stalled connection, a broker that stops answering pings, MemoryError, a bug in
# the client) is a link fault: the connection is dropped, on_down() stops the drives, the
# reason is logged and kept for the node to report, and the link reconnects with back-off.
import socket
from time import ticks_add, ticks_diff, ticks_ms

from common import mqtt
from common.log import log

try:
    import network
except ImportError:  # a port without WiFi (the unix port): the broker is reached directly
    network = None

from umqtt.simple import MQTTClient, MQTTException

MAX_PACKET = 2048  # bytes: a longer PUBLISH is skipped unread (SPEC payloads are < 600 B)
READ_BUDGET = 8192  # bytes read per poll at most: a flood cannot hold the loop
MAX_HANDLED = 8  # messages handed to on_message per poll (newest-only topics do not count)
NEWEST_TRIES = 32  # newest-only topics: the newest messages of a poll tried, newest first
SEND_BACKLOG = 8192  # bytes kept when the socket cannot take a publish at once
SEND_STALL_MS = 1000  # a backlog the socket has not taken for this long: link fault
PACKET_STALL_MS = 200  # no byte for this long in the middle of a packet: link fault (what
# follows it, the newer set points, is stuck behind it; at WiFi rates a packet takes < 10 ms)
_RELOG_MS = 30000  # an unchanged connection error is logged again this often
_BACKOFF_MS = (500, 8000)  # first and longest wait between connect attempts
_CONNACK_REFUSED = {4: "bad user name or password", 5: "not authorised"}
# WLAN.config("pm") as the status says it (docs/WIFI.md): ESP-IDF's wifi_ps_type_t
PM_NAMES = {0: "none", 1: "performance", 2: "powersave"}


class Link:
    """Set subscriptions, latest (topics of which only the newest message a poll read
    counts: on_message() is tried on the newest, then the next older while it returns
    False (refused), at most NEWEST_TRIES; the rest of the backlog is dropped unparsed),
    will, on_message(topic, msg), on_oversize(topic, length), on_up(), on_down(),
    before_block(), after_poll(now_ms) before the first poll(now_ms).

    probe(now_ms) sends a PINGREQ at once (besides the keepalive's); unanswered_ms(now_ms)
    says for how long the link has been silent since one: a node that streams and has no
    downlink traffic to watch (the IMU board) tells a WiFi gap from it (docs/WIFI.md)."""

    def __init__(
        self,
        mqtt_config,
        wifi=None,
        client_id="board",
        client_factory=MQTTClient,
        wlan=None,
        nodelay=True,
    ):
        m = mqtt_config
        self._mqtt = m
        self._wifi = wifi if wifi and wifi.get("ssid") else None
        self.client_id = client_id
        self._factory = client_factory
        self._wlan = wlan
        self.nodelay = nodelay  # set TCP_NODELAY on the socket (no umqtt.simple release does)
        self.subscriptions = []
        self.latest = set()  # topics (bytes) whose backlog is dropped for the newest message
        self.will = None  # (topic, payload), retained
        self.on_message = None
        self.on_oversize = None  # (topic or None, length) of a PUBLISH skipped unread
        self.on_up = None
        self.on_down = None
        self.before_block = None
        self.after_poll = None
        self.client = None
        self.sock = None
        self.connected = False
        self.last_error = None  # why the link is down, or the last fault while it was up
        self.faults = 0  # link faults since boot (connections lost, refused or unreachable)
        self.dropped = 0  # messages not sent (backlog full) or not read (over MAX_PACKET)
        self.keepalive_s = m.get("keepalive", 10)
        self.connect_timeout_s = m.get("connect_timeout", 0.4)
        self.max_packet = MAX_PACKET
        self._reader = mqtt.Reader(MAX_PACKET)
        self._writer = mqtt.Writer(SEND_BACKLOG)
        self._newest = {}  # topic -> the newest message of a `latest` topic this poll
        self._backoff_ms = _BACKOFF_MS[0]
        self._retry_ms = None  # ticks_ms of the next connect attempt (None: now)
        self._ping_ms = 0  # when the next PINGREQ is due
        self._pong_ms = None  # when the first PINGREQ since the last PINGRESP was sent, or None
        self._heard_ms = 0  # when the last byte came from the broker
        self._stalled_ms = None  # since when the send backlog has not moved
        self._partial_ms = None  # since when a packet begun has had no byte
        self._wifi_started = False
        self.wifi_pm = None  # the radio's power save as read back, None: no WLAN
        self._logged_ms = 0

    def poll(self, now_ms):
        try:
            if self.connected:
                self._service(now_ms)
            elif self._retry_ms is None or ticks_diff(now_ms, self._retry_ms) >= 0:
                self._connect(now_ms)
        except Exception as e:  # MemoryError, a client's bug: a link fault, not the loop's end
            self._lost("link fault: %r" % (e,), now_ms)
        if self.after_poll is not None:
            self.after_poll(now_ms)

    # -- up ---------------------------------------------------------------------------------
    def _service(self, now_ms):
        sock = self.sock
        r = self._reader
        start = r.received
        handled = 0
        try:
            while handled < MAX_HANDLED and r.received - start < READ_BUDGET:
                kind = r.read(sock)
                if kind is None:
                    break
                if kind == mqtt.PUBLISH:
                    handled += self._publish_in()
                    if not self.connected:
                        return  # a handler's publish failed: the link is already down
                elif kind == mqtt.PINGRESP:
                    self._pong_ms = None
                elif kind == mqtt.SUBACK:
                    self._suback()
            if r.received != start:
                self._heard_ms = now_ms
            if r.kind == 0 or r.received != start:
                self._partial_ms = None if r.kind == 0 else now_ms
            elif self._partial_ms is None:
                self._partial_ms = now_ms
            elif ticks_diff(now_ms, self._partial_ms) > PACKET_STALL_MS:
                raise OSError(-1, "a packet stalled mid-way for %d ms" % PACKET_STALL_MS)
            if not self._writer.flush(sock):
                if self._stalled_ms is None:
                    self._stalled_ms = now_ms
                elif ticks_diff(now_ms, self._stalled_ms) > SEND_STALL_MS:
                    raise OSError(-1, "send stalled for %d ms" % SEND_STALL_MS)
            else:
                self._stalled_ms = None
            if self._pong_ms is not None:
                if ticks_diff(now_ms, self._pong_ms) > self.keepalive_s * 500:
                    raise OSError(-1, "no PINGRESP within %d ms" % (self.keepalive_s * 500))
            elif ticks_diff(now_ms, self._ping_ms) >= 0:
                self._ping(now_ms)  # the broker drops us after 1.5 x keepalive
        except (OSError, mqtt.ProtocolError) as e:
            self._lost("connection lost: %s" % _why(e), now_ms)
        self._deliver_newest()

    def _ping(self, now_ms):
        self._send(mqtt.PINGREQ_PACKET)
        if self._pong_ms is None:
            self._pong_ms = now_ms
        self._ping_ms = ticks_add(now_ms, self.keepalive_s * 500)

    def probe(self, now_ms):
        """A PINGREQ now (MQTT 3.1.1 allows one at any time, §3.12; the broker answers each)."""
        if not self.connected:
            return
        try:
            self._ping(now_ms)
        except Exception as e:  # OSError, MemoryError: a link fault
            self._lost("ping failed: %s" % _why(e), now_ms)

    def unanswered_ms(self, now_ms):
        """How long a PINGREQ has waited with nothing at all from the broker since (0: none
        waits, or the broker spoke since it was sent)."""
        if not self.connected or self._pong_ms is None:
            return 0
        waited = ticks_diff(now_ms, self._pong_ms)
        silent = ticks_diff(now_ms, self._heard_ms)
        return max(0, min(waited, silent))

    def _publish_in(self):
        r = self._reader
        topic = r.topic()
        if r.oversize:
            self.dropped += 1
            if self.on_oversize is not None:
                self.on_oversize(topic, r.oversize)
            return 1
        msg = r.payload()
        if topic in self.latest:
            kept = self._newest.get(topic)
            if kept is None:
                kept = self._newest[topic] = []
            kept.append(msg)
            if len(kept) > NEWEST_TRIES:
                kept.pop(0)  # the backlog: dropped unparsed
            return 0
        if self.on_message is not None:
            self.on_message(topic, msg)
        return 1

    def _deliver_newest(self):
        newest = self._newest
        if not newest:
            return
        for topic in list(newest):
            kept = newest.pop(topic)
            while kept and self.on_message is not None:
                if self.on_message(topic, kept.pop()) is not False:
                    break  # taken (or not a refusal): the older ones are the backlog

    def _suback(self):
        r = self._reader
        for k in range(2, r.length):
            if r.body[k] == 0x80:  # §3.9.3: failure, e.g. the broker's ACL
                t = self.subscriptions[k - 2] if k - 2 < len(self.subscriptions) else "?"
                self._error("mqtt: the broker refused the subscription to %s" % t)

    def publish(self, topic, payload, retain=False):
        if not self.connected:
            return False
        try:
            return self._send(mqtt.publish_packet(topic, payload, retain))
        except Exception as e:  # OSError, MemoryError: a link fault
            self._lost("publish failed: %s" % _why(e), ticks_ms())
            return False

    def _send(self, packet):
        ok = self._writer.send(self.sock, packet)
        if not ok:
            self.dropped += 1
        return ok

    # -- down -------------------------------------------------------------------------------
    def _wifi_up(self):
        if self._wifi is None or network is None:
            return True
        if self._wlan is None:
            self._wlan = network.WLAN(network.STA_IF)
        w = self._wlan
        if w.isconnected():
            return True
        if not self._wifi_started:
            w.active(True)
            self._radio_awake(w)
            w.connect(self._wifi["ssid"], self._wifi.get("password", ""))
            self._wifi_started = True
            log("link", "wifi: joining %s" % self._wifi["ssid"])
        elif w.status() == getattr(network, "STAT_WRONG_PASSWORD", -1000):
            self._error("wifi: wrong password for %s" % self._wifi["ssid"])
        return False

    def _radio_awake(self, w):
        # An ESP32 station boots in modem sleep (WIFI_PS_MIN_MODEM): what the broker sends
        # waits at the AP for the next DTIM beacon, 100-300 ms (docs/WIFI.md). Keep the
        # radio awake; MicroPython >= 1.21 has `pm`. The mode read back goes in the status.
        pm_none = getattr(w, "PM_NONE", None)
        try:
            if pm_none is not None:
                w.config(pm=pm_none)
            pm = w.config("pm")
        except Exception as e:  # OSError, ValueError: a port without `pm`
            self._error("wifi: cannot turn power save off: %r" % (e,))
            return
        self.wifi_pm = PM_NAMES.get(pm, str(pm))
        if pm != pm_none:
            self._error("wifi: power save is still %s" % self.wifi_pm)

    def _connect(self, now_ms):
        if not self._wifi_up():
            self._retry_ms = ticks_add(now_ms, 100)
            return
        m = self._mqtt
        where = "%s:%s" % (m["host"], m.get("port", 1883))
        if self.before_block is not None:
            self.before_block()
        user = m.get("user") or None
        # umqtt.simple sends the password whenever there is a user: len(None) is a TypeError
        password = (m.get("password") or "") if user else None
        c = self._factory(
            self.client_id,
            m["host"],
            m.get("port", 1883),
            user=user,
            password=password,
            keepalive=self.keepalive_s,
        )
        if self.will is not None:
            c.set_last_will(self.will[0], self.will[1], True)
        try:
            try:
                c.connect(timeout=self.connect_timeout_s)  # umqtt.simple >= 1.5.0
            except TypeError:
                if c.sock is not None:
                    raise  # the call ran: the TypeError is its own
                c.connect()  # an older release: no bound but TCP's own (docs/LINK.md)
            sock = c.sock
            if sock is None:
                raise OSError(-1, "no socket after connect()")
            sock.setblocking(False)
            if self.nodelay:
                _set_nodelay(sock)
        except MQTTException as e:  # the broker answered and refused (CONNACK code)
            code = e.args[0] if e.args else 0
            self._fail_connect(
                c, "mqtt: %s (CONNACK %s)" % (_CONNACK_REFUSED.get(code, "refused"), code), now_ms
            )
            return
        except Exception as e:  # OSError, IndexError (closed before CONNACK), ...
            self._fail_connect(c, "mqtt: cannot connect to %s (%s)" % (where, _why(e)), now_ms)
            return
        self.client = c
        self.sock = sock
        self._reader.reset()
        self._writer = mqtt.Writer(SEND_BACKLOG)
        self._newest = {}
        self._stalled_ms = None
        self._partial_ms = None
        self._pong_ms = None
        self._heard_ms = now_ms
        self._ping_ms = ticks_add(now_ms, self.keepalive_s * 500)
        self.connected = True
        self._backoff_ms = _BACKOFF_MS[0]
        if self.subscriptions:
            self._send(mqtt.subscribe_packet(1, self.subscriptions))
        log("link", "mqtt: connected to %s" % where)
        if self.on_up is not None:
            self.on_up()

    def _fail_connect(self, c, reason, now_ms):
        _close(c.sock)
        self.faults += 1
        self._error(reason)
        self._retry_ms = ticks_add(now_ms, self._backoff_ms)
        self._backoff_ms = min(self._backoff_ms * 2, _BACKOFF_MS[1])

    def _lost(self, reason, now_ms):
        was_up = self.connected
        self.connected = False
        _close(self.sock)  # no DISCONNECT: the broker sees a drop and sends our will
        self.client = None
        self.sock = None
        self._newest = {}
        self.faults += 1
        self._error(reason)
        self._retry_ms = ticks_add(now_ms, self._backoff_ms)
        self._backoff_ms = min(self._backoff_ms * 2, _BACKOFF_MS[1])
        if was_up and self.on_down is not None:
            self.on_down()

    def _error(self, reason):
        # a new reason at once; the same again every _RELOG_MS, so a console opened later
        # (monitor) still shows why the board is not connected
        now = ticks_ms()
        if reason != self.last_error or ticks_diff(now, self._logged_ms) >= _RELOG_MS:
            log("link", reason)
            self._logged_ms = now
        self.last_error = reason


def _set_nodelay(sock):
    # Nagle holds a small write until the last one is ACKed (up to the peer's delayed-ACK
    # time, ~40 ms); ESP32 ports accept the option since v1.23 (FACTS G). Older: no option.
    opt = getattr(socket, "TCP_NODELAY", None)
    if opt is None:
        return
    try:
        sock.setsockopt(getattr(socket, "IPPROTO_TCP", 6), opt, 1)
    except OSError:
        pass


def _close(sock):
    if sock is None:
        return
    try:
        sock.close()
    except Exception:  # already closed or never opened
        pass


def _why(e):
    if isinstance(e, OSError) and len(e.args) > 1:
        return "OSError %s: %s" % (e.args[0], e.args[1])
    return repr(e)
