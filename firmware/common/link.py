# The board's link to the broker: WiFi station, umqtt.simple with a last will, subscriptions,
# keepalive pings and reconnection with back-off (FACTS B2: umqtt.simple pings only when told
# to and does not resubscribe). Nothing here blocks for long: WiFi is polled, the one blocking
# call (connect) has a socket timeout and is preceded by before_block(), so the node can put
# its drives to standstill first; reads are non-blocking (check_msg).
from time import ticks_add, ticks_diff, ticks_ms

from common.log import log

try:
    import network
except ImportError:  # a port without WiFi (the unix port): the broker is reached directly
    network = None

from umqtt.simple import MQTTClient, MQTTException

_MAX_MSGS = 8  # inbound messages handled per poll, so a flood cannot starve the control loop
_RELOG_MS = 30000  # an unchanged connection error is logged again this often


class Link:
    """Set subscriptions, will, on_message(topic, msg), on_up(), on_down(), before_block()
    before the first poll(now_ms)."""

    def __init__(self, mqtt, wifi=None, client_id="board", client_factory=MQTTClient,
                 wlan=None):
        self._mqtt = mqtt
        self._wifi = wifi if wifi and wifi.get("ssid") else None
        self.client_id = client_id
        self._factory = client_factory
        self._wlan = wlan
        self.subscriptions = []
        self.will = None  # (topic, payload), retained
        self.on_message = None
        self.on_up = None
        self.on_down = None
        self.before_block = None
        self.client = None
        self.connected = False
        self.last_error = None
        self.keepalive_s = mqtt.get("keepalive", 10)
        self.connect_timeout_s = mqtt.get("connect_timeout", 0.4)
        self._backoff_ms = 500
        self._retry_ms = None  # ticks_ms of the next connect attempt (None: now)
        self._ping_ms = 0
        self._wifi_started = False
        self._got = False
        self._logged_ms = 0

    def poll(self, now_ms):
        if self.connected:
            self._service(now_ms)
        elif self._retry_ms is None or ticks_diff(now_ms, self._retry_ms) >= 0:
            self._connect(now_ms)

    # -- up ---------------------------------------------------------------------------------
    def _service(self, now_ms):
        c = self.client
        if c is None:
            return
        try:
            n = 0
            while n < _MAX_MSGS:
                self._got = False
                c.check_msg()
                if not self._got:
                    break
                n += 1
            if ticks_diff(now_ms, self._ping_ms) >= 0:
                c.ping()  # the broker drops us after 1.5 × keepalive without one
                self._ping_ms = ticks_add(now_ms, self.keepalive_s * 500)
        except OSError as e:
            self._lost("connection lost: %r" % e, now_ms)

    def _deliver(self, topic, msg):
        self._got = True
        if self.on_message is not None:
            self.on_message(topic, msg)

    def publish(self, topic, payload, retain=False):
        c = self.client
        if c is None:
            return False
        try:
            c.publish(topic, payload, retain)
            return True
        except OSError as e:
            self._lost("publish failed: %r" % e, None)
            return False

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
            w.connect(self._wifi["ssid"], self._wifi.get("password", ""))
            self._wifi_started = True
            log("link", "wifi: joining %s" % self._wifi["ssid"])
        elif w.status() == getattr(network, "STAT_WRONG_PASSWORD", -1000):
            self._error("wifi: wrong password for %s" % self._wifi["ssid"])
        return False

    def _connect(self, now_ms):
        if not self._wifi_up():
            self._retry_ms = ticks_add(now_ms, 100)
            return
        m = self._mqtt
        if self.before_block is not None:
            self.before_block()
        c = self._factory(self.client_id, m["host"], m.get("port", 1883),
                          user=m.get("user") or None, password=m.get("password") or None,
                          keepalive=self.keepalive_s)
        c.set_callback(self._deliver)
        if self.will is not None:
            c.set_last_will(self.will[0], self.will[1], True)
        try:
            try:
                c.connect(timeout=self.connect_timeout_s)  # umqtt.simple >= 1.5
            except TypeError:
                c.connect()
            for t in self.subscriptions:
                c.subscribe(t)
        except MQTTException as e:  # the broker answered and refused (CONNACK code)
            code = e.args[0] if e.args else 0
            why = "refused"
            if code == 4:
                why = "bad user name or password"
            elif code == 5:
                why = "not authorised"
            self._fail_connect(c, "mqtt: %s (CONNACK %s)" % (why, code), now_ms)
            return
        except OSError as e:
            self._fail_connect(c, "mqtt: cannot reach %s:%s (%r)"
                               % (m["host"], m.get("port", 1883), e), now_ms)
            return
        self.client = c
        self.connected = True
        self.last_error = None
        self._backoff_ms = 500
        self._ping_ms = ticks_add(now_ms, self.keepalive_s * 500)
        log("link", "mqtt: connected to %s:%s" % (m["host"], m.get("port", 1883)))
        if self.on_up is not None:
            self.on_up()

    def _fail_connect(self, c, reason, now_ms):
        try:
            c.disconnect()
        except Exception:  # the socket may never have opened; nothing to close then
            pass
        self._error(reason)
        self._retry_ms = ticks_add(now_ms, self._backoff_ms)
        self._backoff_ms = min(self._backoff_ms * 2, 8000)

    def _lost(self, reason, now_ms):
        self.connected = False
        c = self.client
        try:
            if c is not None:
                c.sock.close()  # no DISCONNECT: the broker sees a drop and sends our will
        except Exception:  # already gone
            pass
        self.client = None
        self._error(reason)
        self._retry_ms = None if now_ms is None else ticks_add(now_ms, self._backoff_ms)
        if self.on_down is not None:
            self.on_down()

    def _error(self, reason):
        # a new reason at once; the same again every _RELOG_MS, so a console opened later
        # (monitor) still shows why the board is not connected
        now = ticks_ms()
        if reason != self.last_error or ticks_diff(now, self._logged_ms) >= _RELOG_MS:
            log("link", reason)
            self._logged_ms = now
        self.last_error = reason
