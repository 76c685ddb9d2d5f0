"""An emulated WiFi hop for the controller's link (developer tooling: the demo and the benches
inject it into tools.rig.controller.run_with_paho as its `relay`).

    Hop(0.010, time.monotonic)             every message held 10 ms (the fixed delay)
    WifiHop("boat", time.monotonic, seed)  a WiFi profile (host_emulator/wifi.py)

In real time the hop sits at the controller: what a board sends waits on that board's uplink
(a TCP stream of the profile over the board's own air, keyed by the topic's board), what the
controller sends waits on one downlink (the boards' downlinks are one stream here: the relay
sees each message once, before the broker fans it out; the lockstep platform has one per
board, host_emulator/wifi_bus.py)."""

import collections
import random

from host_emulator import wifi
from tools.rig.controller.config import DEFAULT_BOARDS
from tools.rig.recording.channels import is_controller_output

DOWNLINK = "downlink"


class Hop:
    """Messages held for a fixed time (an emulated WiFi hop), delivered by pump()."""

    def __init__(self, seconds, clock):
        self.seconds = seconds
        self.clock = clock
        self._held = collections.deque()  # (due, fn, args), due in order

    def __call__(self, fn, *args):
        if self.seconds <= 0:
            return fn(*args)
        self._held.append((self.clock() + self.seconds, fn, args))

    def pump(self):
        now = self.clock()
        while self._held and self._held[0][0] <= now:
            _, fn, args = self._held.popleft()
            fn(*args)

    def flush(self):
        while self._held:
            _, fn, args = self._held.popleft()
            fn(*args)


_LEG_BOARD = {"M%d" % leg: node for node, legs in DEFAULT_BOARDS for leg in legs}


def stream_of(topic, prefix="stewart/"):
    """Which stream a message at the controller crossed: the sending board's uplink, or the
    downlink for what the controller sends."""
    sub = topic[len(prefix) :] if topic.startswith(prefix) else topic
    if is_controller_output(sub):
        return DOWNLINK
    first, _, rest = sub.partition("/")
    if first == "node":
        return rest.partition("/")[0]
    if first in ("imu", "mag"):
        return "imu"
    return _LEG_BOARD.get(first, first)


class WifiHop:
    """Messages over a WiFi profile's streams (host_emulator/wifi.py), delivered by pump()."""

    def __init__(self, link, clock, seed=0):
        self.link = wifi.profile(link)
        self.clock = clock
        self.seed = seed
        self._streams = {}  # name -> wifi.Stream of (fn, args)

    def _stream(self, name):
        s = self._streams.get(name)
        if s is None:
            rng = random.Random("%s/%s" % (self.seed, name))
            sender = wifi.LINUX if name == DOWNLINK else wifi.LWIP
            s = self._streams[name] = wifi.Stream(
                wifi.Channel(self.link, rng), self.link, rng, sender=sender
            )
        return s

    def __call__(self, fn, *args):
        topic, payload = args[0], args[1]
        size = len(topic) + len(payload or b"")
        self._stream(stream_of(topic)).send(self.clock() * 1e6, (fn, args), size)

    def pump(self):
        now = self.clock() * 1e6
        for s in list(self._streams.values()):
            for fn, args in s.pop_ready(now):
                fn(*args)

    def flush(self):
        for s in list(self._streams.values()):
            for fn, args in s.flush():
                fn(*args)


def relay_for(hop_ms, link, clock, seed=0):
    """The relay for run_with_paho: a fixed hop of hop_ms if given, else the WiFi profile
    `link` (a name; None: no relay, nothing added)."""
    if hop_ms:
        return Hop(hop_ms / 1000.0, clock)
    return WifiHop(link, clock, seed) if link else None


def add_link_arguments(ap):
    """--wifi PROFILE (default boat) and --hop-ms MS (a fixed hop instead) of ./demo."""
    ap.add_argument(
        "--wifi",
        default=wifi.DEFAULT,
        choices=list(wifi.NAMES) + ["none"],
        help="the emulated WiFi between the boards and the controller: a profile "
        "(docs/WIFI_PROFILES.md) or none (default %s)" % wifi.DEFAULT,
    )
    ap.add_argument(
        "--hop-ms",
        type=float,
        default=0.0,
        help="instead of --wifi, hold every message at the controller this long each way "
        "(a fixed WiFi hop: IMU -> controller -> motor board is two)",
    )


def wifi_of(args):
    """The profile --wifi names, or None."""
    return None if args.wifi == "none" else args.wifi


def link_text(args):
    """The link for a title: ", hops 10 ms", ", WiFi boat" or ""."""
    if args.hop_ms:
        return ", hops %g ms" % args.hop_ms
    return ", WiFi %s" % args.wifi if wifi_of(args) else ""
