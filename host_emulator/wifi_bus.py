"""A WiFi profile (host_emulator/wifi.py) on the lockstep bus: every board a station with its
own air, the host and the broker wired.

What a board publishes crosses its uplink (its lwIP's TCP stream to the broker) before the
broker routes it; what the broker sends a board crosses that board's downlink (Linux's TCP
stream from the broker), one copy per board, each late in its own way. A board's PINGREQ
takes its uplink, in order with its PUBLISHes, and the broker's PINGRESP its downlink. The
host's clients (the controller, tests) sit on the broker's wire: nothing of theirs is held.
A last will is the broker's own message: not held on the way in.

    link = WifiBus(bus, "boat", seed=1)
    ... link.pump(now_us) every step; link.next_us() says when something is due
"""

import random

from host_emulator import bus as bus_mod
from host_emulator import clock, wifi
from host_emulator.bus import HostClient


PING_BYTES = 2  # PINGREQ and PINGRESP (§3.12, §3.13)


def _nbytes(msg):
    return len(msg.topic) + len(msg.payload)


class _Ping:
    """A board's PINGREQ on its uplink."""

    __slots__ = ("session",)

    def __init__(self, session):
        self.session = session


class WifiBus:
    def __init__(self, bus, link, seed=0):
        """link: a profile name (wifi.PROFILES) or a profile dict (wifi.profile, wifi.fixed)."""
        self.bus = bus
        self.link = wifi.profile(link)
        self.seed = seed
        self._channels = {}  # station -> wifi.Channel
        self._up = {}  # station -> Stream of Message
        self._down = {}  # station -> Stream of (session, Message)
        bus.on_publish = self._uplink
        bus.on_route = self._downlink
        bus.on_ping = self._ping

    def _rng(self, station, what):
        return random.Random("%s/%s/%s" % (self.seed, station, what))

    def _channel(self, station):
        ch = self._channels.get(station)
        if ch is None:
            ch = self._channels[station] = wifi.Channel(self.link, self._rng(station, "air"))
        return ch

    def _stream(self, streams, station, sender):
        s = streams.get(station)
        if s is None:
            s = streams[station] = wifi.Stream(
                self._channel(station), self.link, self._rng(station, sender), sender=sender
            )
        return s

    def _station(self, client_id):
        """The connected board of that client id, or None (the host, a will)."""
        s = self.bus.clients().get(client_id)
        return None if s is None or isinstance(s, HostClient) else client_id

    def _uplink(self, msg):
        station = self._station(msg.sender)
        if station is None:
            return False  # the broker routes it now
        self._stream(self._up, station, wifi.LWIP).send(clock.now_us(), msg, _nbytes(msg))
        return True

    def _downlink(self, session, msg):
        if isinstance(session, HostClient) or not session._matches(msg.topic):
            return False
        stream = self._stream(self._down, session.client_id, wifi.LINUX)
        stream.send(clock.now_us(), (session, msg), _nbytes(msg))
        return True

    def _ping(self, session):
        if self._station(session.client_id) is None:
            return False
        self._stream(self._up, session.client_id, wifi.LWIP).send(
            clock.now_us(), _Ping(session), PING_BYTES
        )
        return True

    def _pong(self, session):
        stream = self._stream(self._down, session.client_id, wifi.LINUX)
        stream.send(clock.now_us(), (session, bus_mod.PINGRESP), PING_BYTES)

    @property
    def lost(self):
        """Segments lost on the air so far (each resent by TCP: late, not gone)."""
        return sum(s.lost for s in list(self._up.values()) + list(self._down.values()))

    def episodes(self):
        """{station: {"spike": n, "burst": n, "gap": n}} drawn so far."""
        return {k: dict(ch.episodes) for k, ch in self._channels.items()}

    def next_us(self):
        dues = [s.due() for s in list(self._up.values()) + list(self._down.values())]
        dues = [d for d in dues if d is not None]
        return min(dues) if dues else None

    def pump(self, now_us):
        bus = self.bus
        for s in list(self._up.values()):
            for msg in s.pop_ready(now_us):
                if isinstance(msg, _Ping):
                    self._pong(msg.session)  # Mosquitto answers at once
                else:
                    bus.deliver(msg)  # at the broker: retained, the host, the boards' downlinks
        for s in list(self._down.values()):
            for session, msg in s.pop_ready(now_us):
                if msg is bus_mod.PINGRESP:
                    bus.pingresp(session)
                elif session.connected and bus.running:
                    session._offer(msg)
