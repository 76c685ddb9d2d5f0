"""Stand-in for MicroPython's ESP32 `network` module, station (STA) mode only.

Modelled on micropython ports/esp32/network_wlan.c, network_common.c and modnetwork.h
(HEAD 1c3c201); constant values agree with micropython-esp32-stubs 1.27 (ESP32_GENERIC).

The access point the station sees is `environment` (reset it in test fixtures):
`ssid`, `password` (None accepts any), `connect_delay_ms` (300), `up` (set False to take the
AP away), and the addresses DHCP hands out. Time is the emulator clock
(`host_emulator.clock.now_us()`): `connect()` returns at once and the station gets its IP
`connect_delay_ms` later; every query brings the station up to date first.

Each emulated board (host_emulator.board.EmulatedBoard) has its own station, as each ESP32
has its own radio: the WLAN object is a handle onto the station of the board active when it
is used (the process' one when none is).

Modem sleep (docs/WIFI.md): a station boots with power save on, as ESP-IDF does
(WIFI_PS_MIN_MODEM, `config("pm")` reads PM_PERFORMANCE): the radio sleeps between the AP's
DTIM beacons, and what the broker sends to the board waits at the AP for the next one.
`downlink_wake_us(t)` says when bytes that reach the AP at t reach the board; both socket back
ends (host_emulator/umqtt/bus_stream.py, tcp.py) hold the board's incoming bytes until then.
Beacons come every `environment.beacon_interval_tu` (100 TU = 102.4 ms) on a grid from time 0,
a DTIM every `dtim_period` beacons (2: hostapd's default), PM_POWERSAVE (WIFI_PS_MAX_MODEM)
wakes every `listen_interval` beacons (3: ESP-IDF's default). `environment.ignore_pm` (False)
emulates a firmware that leaves power save on: `config(pm=...)` is accepted and changes
nothing. `config(pm=)` before `active(True)` raises OSError("Wifi Invalid Mode"), a value
other than the three constants RuntimeError("Wifi Unknown Error 0x0102"): stricter than the
chip may be, where ESP-IDF documents nothing (FACTS B4).

Simplifications: a lost AP is noticed at once (a real ESP32 waits for a beacon timeout);
`active(False)` also forgets the connect request; one WLAN(AP_IF) object exists but AP mode
is not emulated; buffered frames reach the board at the DTIM beacon itself (the AP sends
them a few ms after it); uplink is never held (the station wakes to transmit).
"""

from host_emulator import board as _board
from host_emulator import clock

# Interfaces (WIFI_IF_STA / WIFI_IF_AP)
STA_IF = 0
AP_IF = 1

# status() values: modnetwork.h STAT_*, and ESP-IDF wifi_err_reason_t for the errors
STAT_IDLE = 1000
STAT_CONNECTING = 1001
STAT_GOT_IP = 1010
STAT_BEACON_TIMEOUT = 200
STAT_NO_AP_FOUND = 201
STAT_WRONG_PASSWORD = 202  # WIFI_REASON_AUTH_FAIL
STAT_ASSOC_FAIL = 203  # deprecated alias of STAT_CONNECT_FAIL
STAT_CONNECT_FAIL = 203  # WIFI_REASON_ASSOC_FAIL
STAT_HANDSHAKE_TIMEOUT = 204
STAT_NO_AP_FOUND_W_COMPATIBLE_SECURITY = 210
STAT_NO_AP_FOUND_IN_AUTHMODE_THRESHOLD = 211
STAT_NO_AP_FOUND_IN_RSSI_THRESHOLD = 212
_REASON_ASSOC_LEAVE = 8  # after disconnect(): status() reads STAT_IDLE
_REASON_CONNECTION_FAIL = 205

_HOSTNAME_DEFAULT = "mpy-esp32"  # ports/esp32/mpconfigport.h
_MIN_RETRY_US = 1000  # a failed attempt takes at least 1 ms before the next one

# Power save (ports/esp32/network_wlan.c: WLAN.PM_* are ESP-IDF's wifi_ps_type_t)
# (only on the class, as on the port: the module has no PM_* names)
_PS_NONE = 0  # WIFI_PS_NONE: the radio stays awake
_PS_MIN_MODEM = 1  # WIFI_PS_MIN_MODEM: ESP-IDF's default, wakes for every DTIM beacon
_PS_MAX_MODEM = 2  # WIFI_PS_MAX_MODEM: wakes every listen_interval beacons
_ESP_ERR_INVALID_ARG = 0x102
_TU_US = 1024  # one 802.11 time unit
_LISTEN_INTERVAL = 3  # wifi_sta_config_t.listen_interval 0 means 3 (esp_wifi_types.h)


class Environment:
    """The emulated WiFi access point (module-level `environment`)."""

    def __init__(self):
        self.reset()

    def reset(self):
        """Default AP, station off, hostname back to default (for test fixtures)."""
        self.ssid = None  # None: any SSID is found
        self.password = None  # None: any key is accepted
        self.connect_delay_ms = 300
        self.ip = "192.168.4.2"
        self.netmask = "255.255.255.0"
        self.gateway = "192.168.4.1"
        self.dns = "192.168.4.1"
        self.mac = b"\x24\x0a\xc4\x00\x00\x01"
        self.rssi = -55
        self.channel = 1
        self.beacon_interval_tu = 100  # hostapd's beacon_int default (ap_config.c)
        self.dtim_period = 2  # hostapd's dtim_period default (ap_config.c)
        self.ignore_pm = False  # True: config(pm=...) changes nothing (power save stays on)
        self._up = True
        self._changes = []  # [(t_us, up)]: when the AP went away or came back
        _sta.reset()
        global _hostname
        _hostname = _HOSTNAME_DEFAULT

    @property
    def up(self):
        return self._up

    @up.setter
    def up(self, value):
        value = bool(value)
        if value != self._up:
            self._up = value
            self._changes.append((clock.now_us(), value))

    def up_at(self, t_us):
        """Was the AP up at time t_us?"""
        state = self._up
        for t, up in reversed(self._changes):
            if t <= t_us:
                return up
            state = not up
        return state

    def went_down_after(self, t_us):
        """First time after t_us at which the AP went away, or None."""
        for t, up in self._changes:
            if t > t_us and not up:
                return t
        return None


class _Station:
    """The ESP32's one STA state (network_wlan.c keeps it in statics)."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.active = False
        self.requested = False  # wifi_sta_connect_requested
        self.connected = False  # wifi_sta_connected (has an IP)
        self.reason = 0  # wifi_sta_disconn_reason, 0 = none
        self.conf_reconnects = 0  # 0 = retry forever, else number of attempts
        self.failures = 0  # wifi_sta_reconnects
        self.attempt_end = None  # when the current attempt succeeds or fails, None = not trying
        self.connected_since = None
        self.ssid = ""
        self.key = ""
        self.static = None  # (ip, netmask, gw, dns) set with ifconfig()
        self.pm = _PS_MIN_MODEM  # as ESP-IDF boots (esp_wifi_set_ps: default MIN_MODEM)

    def sleep_interval_us(self):
        """How often the radio wakes for beacons; 0: it does not sleep."""
        if self.pm == _PS_NONE:
            return 0
        beacons = environment.dtim_period if self.pm == _PS_MIN_MODEM else _LISTEN_INTERVAL
        return int(environment.beacon_interval_tu * _TU_US * max(1, int(beacons)))

    def downlink_wake_us(self, t_us):
        """When bytes that reach the AP at t_us reach the board: at once if the radio is
        awake (PM_NONE) or not associated (nothing to sleep for), else at the next wake."""
        every = self.sleep_interval_us() if self.active else 0
        if not every:
            return t_us
        self.update()
        if not self.connected:
            return t_us
        return -(-t_us // every) * every

    def update(self):
        """Play the station's life forward to now."""
        env = environment
        now = clock.now_us()
        while True:
            if self.connected:
                t = env.went_down_after(self.connected_since)
                if t is None or t > now:
                    return
                self.connected = False
                self.reason = STAT_BEACON_TIMEOUT
                self._failed(t)
                continue
            if not (self.active and self.requested) or self.attempt_end is None:
                return
            done = self.attempt_end
            if done > now:
                return
            if not env.up_at(done) or (env.ssid is not None and self.ssid != env.ssid):
                self.reason = STAT_NO_AP_FOUND
                self._failed(done)
            elif env.password is not None and self.key != env.password:
                self.reason = STAT_WRONG_PASSWORD
                self._failed(done)
            else:
                self.connected = True
                self.connected_since = done
                self.reason = 0  # IP_EVENT_STA_GOT_IP clears the error

    def _failed(self, t):
        # WIFI_EVENT_STA_DISCONNECTED: retry unless `reconnects` is used up.
        self.attempt_end = None
        if not self.requested:
            return
        self.failures += 1
        if self.conf_reconnects and self.failures >= self.conf_reconnects:
            return  # gave up: `reconnects` retries are used
        self.attempt_end = t + max(_delay_us(), _MIN_RETRY_US)


def _delay_us():
    return max(0, int(environment.connect_delay_ms * 1000))


def station():
    """The station of the active board (made on first use; a reset board gets a new one),
    or the process' own when no board is active."""
    b = _board.active_or_none()
    if b is None:
        return _sta
    if b.wifi is None:
        b.wifi = _Station()
    return b.wifi


def radio_of_active_board():
    """What a socket opened now holds its incoming bytes by: the active board's station if
    its WiFi is on (bring it up first), else None (no WLAN: nothing is held)."""
    b = _board.active_or_none()
    st = _sta if b is None else b.wifi
    return st if st is not None and st.active else None


_sta = _Station()
_hostname = _HOSTNAME_DEFAULT
environment = Environment()


def hostname(name=None):
    """network.hostname([name]) (extmod/modnetwork.c)."""
    global _hostname
    if name is None:
        return _hostname
    _hostname = str(name)


def ipconfig(*args, **kwargs):
    """Module-level ipconfig: only 'dns' (network_common.c esp_network_ipconfig)."""
    if kwargs:
        if args:
            raise TypeError("can't specify pos and kw args")
        for key, value in kwargs.items():
            if key != "dns":
                raise ValueError("unexpected key")
            environment.dns = str(value)
        return None
    if len(args) != 1:
        raise TypeError("must query one param")
    if args[0] != "dns":
        raise ValueError("unexpected key")
    return environment.dns


def _int_of(value):
    """mp_obj_get_int: an int or a bool, nothing else."""
    if not isinstance(value, int):
        raise TypeError("can't convert %s to int" % type(value).__name__)
    return int(value)


def _set_pm(sta, value):
    """config(pm=value): esp_wifi_set_ps (network_wlan.c), as strict as docs/WIFI.md says."""
    ps = _int_of(value)
    if not sta.active:
        raise OSError("Wifi Invalid Mode")  # ESP_ERR_WIFI_MODE (network_common.c)
    if ps not in (_PS_NONE, _PS_MIN_MODEM, _PS_MAX_MODEM):
        raise RuntimeError("Wifi Unknown Error 0x%04x" % _ESP_ERR_INVALID_ARG)
    if not environment.ignore_pm:
        sta.pm = ps


class WLAN:
    IF_STA = STA_IF
    IF_AP = AP_IF
    PM_NONE = _PS_NONE
    PM_PERFORMANCE = _PS_MIN_MODEM
    PM_POWERSAVE = _PS_MAX_MODEM

    _instances = {}

    def __new__(cls, interface_id=STA_IF):
        # The ESP32 returns one static object per interface.
        if interface_id not in (STA_IF, AP_IF):
            raise ValueError("invalid WLAN interface identifier")
        obj = cls._instances.get(interface_id)
        if obj is None:
            obj = object.__new__(cls)
            obj._if = interface_id
            cls._instances[interface_id] = obj
        return obj

    def __repr__(self):
        return "<WLAN %s>" % ("STA" if self._if == STA_IF else "AP")

    def _sta_only(self):
        if self._if != STA_IF:
            raise NotImplementedError("emulator: AP mode is not emulated")

    def active(self, *args):
        sta = station()
        if self._if != STA_IF:
            if args and args[0]:
                self._sta_only()
            return False
        if args:
            on = bool(args[0])
            if on and not sta.active:
                sta.active = True
                sta.failures = 0  # WIFI_EVENT_STA_START
            elif not on and sta.active:
                sta.update()
                if sta.connected or sta.attempt_end is not None:
                    sta.reason = _REASON_ASSOC_LEAVE
                sta.active = False
                sta.connected = False
                sta.requested = False
                sta.attempt_end = None
        return sta.active

    def connect(self, ssid=None, key=None, *, bssid=None):
        """Start connecting and return at once (esp_wifi_connect)."""
        sta = station()
        self._sta_only()
        if ssid is not None:
            sta.ssid = ssid.decode() if isinstance(ssid, bytes) else str(ssid)
        if key is not None:
            sta.key = key.decode() if isinstance(key, bytes) else str(key)
        if bssid is not None and len(bssid) != 6:
            raise ValueError()
        if not sta.active:
            raise OSError("Wifi Not Started")  # ESP_ERR_WIFI_NOT_STARTED (network_common.c)
        sta.update()
        # A new request restarts the attempt. The old disconnect reason stays until an event
        # replaces it, as on the ESP32 (e.g. STAT_IDLE after disconnect() until GOT_IP).
        sta.connected = False
        sta.failures = 0
        sta.attempt_end = clock.now_us() + _delay_us()
        sta.requested = True

    def disconnect(self):
        sta = station()
        self._sta_only()
        if not sta.active:
            raise OSError("Wifi Not Started")
        sta.update()
        sta.requested = False
        if sta.connected or sta.attempt_end is not None:
            sta.reason = _REASON_ASSOC_LEAVE
        sta.connected = False
        sta.attempt_end = None

    def isconnected(self):
        sta = station()
        if self._if != STA_IF:
            return False
        sta.update()
        return sta.connected

    def status(self, param=None):
        sta = station()
        if param is None:
            if self._if != STA_IF:
                return None
            sta.update()
            r = sta.reason
            # Same order as network_wlan_status()
            if sta.connected:
                return STAT_GOT_IP
            if r in (
                STAT_NO_AP_FOUND,
                STAT_NO_AP_FOUND_IN_RSSI_THRESHOLD,
                STAT_NO_AP_FOUND_IN_AUTHMODE_THRESHOLD,
                STAT_NO_AP_FOUND_W_COMPATIBLE_SECURITY,
            ):
                return r
            if r in (STAT_WRONG_PASSWORD, _REASON_CONNECTION_FAIL):
                return STAT_WRONG_PASSWORD
            if r == _REASON_ASSOC_LEAVE:
                return STAT_IDLE
            if sta.requested and (sta.conf_reconnects == 0 or sta.failures < sta.conf_reconnects):
                return STAT_CONNECTING
            if r == 0:
                return STAT_IDLE
            return r
        if param == "rssi":
            self._sta_only()
            sta.update()
            if not sta.connected:
                raise OSError("Wifi Not Connected")
            return environment.rssi
        if param == "stations":
            raise OSError("AP required")
        raise ValueError("unknown status param")

    def scan(self):
        sta = station()
        self._sta_only()
        if not sta.active:
            raise OSError("STA must be active")
        if not environment.up:
            return []
        ssid = (environment.ssid or "emulated-ap").encode()
        return [
            (ssid, b"\x02\x00\x00\x00\x00\x01", environment.channel, environment.rssi, 3, False)
        ]

    def _addresses(self):
        sta = station()
        sta.update()
        if sta.static is not None:
            return sta.static
        if self._if == STA_IF and sta.connected:
            env = environment
            return (env.ip, env.netmask, env.gateway, env.dns)
        return ("0.0.0.0", "0.0.0.0", "0.0.0.0", "0.0.0.0")

    def ifconfig(self, *args):
        """(ip, netmask, gateway, dns), or set them with a 4-tuple (static IP)."""
        sta = station()
        if not args:
            return self._addresses()
        cfg = args[0]
        if isinstance(cfg, str):
            if cfg != "dhcp" or self._if != STA_IF:
                raise ValueError("invalid arguments")
            sta.static = None
            return None
        if len(cfg) != 4:
            raise ValueError("requested length 4 but object has length %d" % len(cfg))
        sta.static = tuple(str(x) for x in cfg)

    def ipconfig(self, *args, **kwargs):
        """Query 'addr4' -> (ip, netmask), 'gw4', 'dhcp4'; set addr4=, gw4=, dhcp4=."""
        sta = station()
        if kwargs:
            if args:
                raise TypeError("can't specify pos and kw args")
            ip, mask, gw, dns = self._addresses()
            for key, value in kwargs.items():
                if key == "dhcp4":
                    if value:
                        sta.static = None
                        continue
                elif key == "addr4":
                    if isinstance(value, str):
                        ip, _, bits = value.partition("/")
                        if bits:
                            m = (0xFFFFFFFF << (32 - int(bits))) & 0xFFFFFFFF
                            mask = ".".join(str((m >> s) & 255) for s in (24, 16, 8, 0))
                    else:
                        ip, mask = value
                elif key == "gw4":
                    gw = value
                else:
                    raise ValueError("unexpected key")
                sta.static = (ip, mask, gw, dns)
            return None
        if len(args) != 1:
            raise TypeError("must query one param")
        ip, mask, gw, _dns = self._addresses()
        key = args[0]
        if key == "addr4":
            return (ip, mask)
        if key == "gw4":
            return gw
        if key == "dhcp4":
            return sta.static is None
        raise ValueError("unexpected key")

    def config(self, *args, **kwargs):
        sta = station()
        if args and kwargs:
            raise TypeError("either pos or kw args are allowed")
        if kwargs:
            for key, value in kwargs.items():
                if key == "reconnects":
                    self._sta_only()
                    n = int(value)
                    sta.conf_reconnects = 0 if n == -1 else n + 1  # -1 = forever
                elif key in ("hostname", "dhcp_hostname"):
                    hostname(value)
                elif key == "mac":
                    if len(bytes(value)) != 6:
                        raise ValueError("invalid buffer length")
                    environment.mac = bytes(value)
                elif key == "channel":
                    environment.channel = int(value)
                elif key == "pm":
                    _set_pm(sta, value)
                elif key in ("txpower", "protocol", "bandwidth"):
                    setattr(sta, "cfg_" + key, value)
                elif key in (
                    "ssid",
                    "essid",
                    "hidden",
                    "security",
                    "authmode",
                    "key",
                    "password",
                    "max_clients",
                ):
                    raise OSError("AP required")
                else:
                    raise ValueError("unknown config param")
            return None
        if len(args) != 1:
            raise TypeError("can query only one param")
        key = args[0]
        if key == "mac":
            return environment.mac
        if key in ("ssid", "essid"):
            return sta.ssid
        if key in ("hostname", "dhcp_hostname"):
            return _hostname
        if key == "reconnects":
            return sta.conf_reconnects - 1
        if key == "channel":
            return environment.channel
        if key == "txpower":
            return getattr(sta, "cfg_txpower", 20.0)
        if key == "pm":
            return sta.pm  # esp_wifi_get_ps
        if key in ("hidden", "security", "authmode", "max_clients"):
            raise OSError("AP required")
        raise ValueError("unknown config param")
