"""WiFi as it is: a seeded link profile per station, and TCP over it (docs/WIFI_PROFILES.md).

Each board is a WiFi station with a `Channel` of its own: a log-normal one-way latency per
frame (MAC retries give it its right tail) and three kinds of episode, each a Poisson process
in time with durations drawn uniformly:
    spike   the air is busy (a neighbour, a background scan): frames wait until it ends
    burst   frames are lost even after the MAC's retries (interference)
    gap     the same, a few hundred ms long (a group-key rekey, a microwave, the engine)
Over the channel each direction is one TCP stream (`Stream`): in order, nothing lost, only
late. A segment lost in a burst or a gap is resent by fast retransmit once three later
segments got through (their duplicate ACKs), if the sender's window let them go out, else
by the retransmission timer, backed off while the air stays lossy:
    board -> broker  the board's lwIP (ESP-IDF defaults, MicroPython keeps them): the timer
                     ticks every 500 ms (2 x CONFIG_LWIP_TCP_TMR_INTERVAL 250) and the RTO
                     settles at 3 ticks on a LAN (sv starts at CONFIG_LWIP_TCP_RTO_TIME 1500
                     / 500 and a sub-tick RTT leaves it there): resent 1.0-1.5 s after the
                     loss, then 3 s, 6 s later (rto << tcp_backoff[n]); initial cwnd
                     4380 bytes (LWIP_TCP_CALC_INITIAL_CWND of MSS 1440)
    broker -> board  Linux: RTO = srtt + 200 ms (TCP_RTO_MIN), doubled on each retry;
                     initial cwnd 10 segments (RFC 6928)
The profiles' numbers and where they come from: PROFILES and docs/WIFI_PROFILES.md.
`fixed(hop_ms)` is the old fixed delay (no tail, no loss), for comparison.

    link = profile("boat")
    ch = Channel(link, random.Random(seed))
    up = Stream(ch, link, random.Random(seed + 1), sender=LWIP)
    up.send(t_us, item, nbytes); ... up.due() -> us or None; up.pop_ready(now_us) -> [items]
"""

import bisect
import collections
import math

# one-way figures per station; the sources are in docs/WIFI_PROFILES.md
PROFILES = {
    # a quiet lab, the boards a few metres from the AP, power save off
    "lab": {
        "base_ms": 1.5,  # median one-way (pings of 2-5 ms round trip with power save off)
        "sigma": 0.45,  # log-normal shape: p99 = 2.85 x median
        "spike_per_min": 0.5,
        "spike_ms": (50.0, 120.0),
        "burst_per_min": 0.2,
        "burst_ms": (10.0, 40.0),
        "gap_per_hour": 0.0,
        "gap_ms": (200.0, 400.0),
    },
    # on board: a steel or carbon hull, the engine, a marina's other networks
    "boat": {
        "base_ms": 2.5,
        "sigma": 0.6,  # p99 = 4 x median
        "spike_per_min": 2.0,
        "spike_ms": (50.0, 200.0),
        "burst_per_min": 1.0,
        "burst_ms": (20.0, 60.0),
        "gap_per_hour": 6.0,
        "gap_ms": (200.0, 500.0),
    },
    # a board behind a bulkhead, a busy channel
    "bad": {
        "base_ms": 5.0,
        "sigma": 0.8,  # p99 = 6.4 x median
        "spike_per_min": 10.0,
        "spike_ms": (50.0, 200.0),
        "burst_per_min": 6.0,
        "burst_ms": (30.0, 150.0),
        "gap_per_hour": 60.0,
        "gap_ms": (200.0, 800.0),
    },
}
DEFAULT = "boat"  # ./demo and the benches
NAMES = tuple(PROFILES)

SPIKE, LOSS = "spike", "loss"  # what an episode does to a frame sent in it

LWIP, LINUX = "lwip", "linux"  # the sender's TCP
LWIP_TICK_US = 500_000  # tcp_slowtmr: 2 x CONFIG_LWIP_TCP_TMR_INTERVAL (250 ms)
LWIP_RTO_TICKS = 3  # CONFIG_LWIP_TCP_RTO_TIME 1500 ms / 500: where sv stays on a LAN
LWIP_WINDOW_BYTES = 4380  # initial cwnd: min(4 MSS, max(2 MSS, 4380)), MSS 1440
LINUX_RTO_MIN_US = 200_000  # TCP_RTO_MIN (HZ / 5)
LINUX_WINDOW_BYTES = 10 * 1448  # initial cwnd 10 segments (RFC 6928)
DUPACKS = 3  # duplicate ACKs that trigger fast retransmit (both stacks)
MAX_BASE_FACTOR = 20.0  # a frame's latency at most this many medians (the MAC gives up)
OVERHEAD_BYTES = 44  # TCP/IP headers and MQTT's fixed header, per message


def profile(name_or_dict):
    """The profile dict of a name in PROFILES, or of a dict of the same keys (completed from
    the fixed delay's zeros where a key is missing)."""
    if isinstance(name_or_dict, dict):
        p = dict(fixed(0.0))
        p.update(name_or_dict)
        return p
    try:
        return dict(PROFILES[name_or_dict])
    except KeyError:
        raise ValueError(
            "no WiFi profile %r (profiles: %s)" % (name_or_dict, ", ".join(NAMES))
        ) from None


def fixed(hop_ms):
    """The fixed delay: every frame `hop_ms` late, no tail, no episodes."""
    return {
        "base_ms": float(hop_ms),
        "sigma": 0.0,
        "spike_per_min": 0.0,
        "spike_ms": (0.0, 0.0),
        "burst_per_min": 0.0,
        "burst_ms": (0.0, 0.0),
        "gap_per_hour": 0.0,
        "gap_ms": (0.0, 0.0),
    }


class _Process:
    """One kind of episode: starts as a Poisson process (rate per s), uniform durations."""

    def __init__(self, name, kind, rate_per_s, dur_ms, rng, counts):
        self.name = name
        self.kind = kind
        self.counts = counts
        self.rate = rate_per_s
        self.lo_us, self.hi_us = dur_ms[0] * 1000.0, dur_ms[1] * 1000.0
        self.rng = rng
        self.next_us = None  # drawn from the first time asked about on

    def _after(self, t_us):
        return t_us + self.rng.expovariate(self.rate) * 1e6 if self.rate > 0 else math.inf

    def until(self, horizon_us, out):
        if self.next_us is None:
            self.next_us = self._after(horizon_us)
        while self.next_us <= horizon_us:
            start = self.next_us
            end = start + self.rng.uniform(self.lo_us, self.hi_us)
            bisect.insort(out, (start, end, self.kind))
            self.counts[self.name] += 1
            self.next_us = self._after(start)


class Channel:
    """One station's air: its episodes in time, drawn lazily from its own generator, and
    the per-frame latency. Queries must not go back before the earliest time still asked
    about (`forget(t)` drops what ended before t)."""

    def __init__(self, link, rng):
        self.base_us = link["base_ms"] * 1000.0
        self.sigma = link["sigma"]
        self.rng = rng
        self._episodes = []  # (start_us, end_us, kind), by start
        self.episodes = collections.Counter()  # "spike", "burst", "gap" -> how many so far
        self._processes = [
            _Process(
                "spike", SPIKE, link["spike_per_min"] / 60.0, link["spike_ms"], rng, self.episodes
            ),
            _Process(
                "burst", LOSS, link["burst_per_min"] / 60.0, link["burst_ms"], rng, self.episodes
            ),
            _Process(
                "gap", LOSS, link["gap_per_hour"] / 3600.0, link["gap_ms"], rng, self.episodes
            ),
        ]

    def latency_us(self):
        """One frame's latency across the air (log-normal around base_us)."""
        if not self.sigma:
            return self.base_us
        return self.base_us * min(MAX_BASE_FACTOR, math.exp(self.sigma * self.rng.gauss(0, 1)))

    def at(self, t_us):
        """The episode a frame sent at t_us falls in: (kind, end_us), LOSS first; or None."""
        for p in self._processes:
            p.until(t_us, self._episodes)
        hit = None
        for start, end, kind in self._episodes:
            if start > t_us:
                break
            if end > t_us and (hit is None or kind == LOSS):
                hit = (kind, end)
        return hit

    def lossy(self, t_us):
        e = self.at(t_us)
        return e is not None and e[0] == LOSS

    def forget(self, t_us):
        """Drop the episodes that ended before t_us (no query goes back before it)."""
        if self._episodes and self._episodes[0][1] < t_us:
            self._episodes = [e for e in self._episodes if e[1] >= t_us]


class _Loss:
    """A lost segment not yet recovered: when its resend reaches the receiver, the bytes sent
    since (the sender's window) and the duplicate ACKs they earned."""

    __slots__ = ("at_us", "recovery_us", "bytes", "dupacks")

    def __init__(self, at_us, recovery_us, nbytes):
        self.at_us = at_us
        self.recovery_us = recovery_us
        self.bytes = nbytes
        self.dupacks = 0


class Stream:
    """One direction of one TCP connection over a Channel: items come out in the order they
    went in, each when it and every one before it has arrived."""

    def __init__(self, channel, link, rng, sender=LINUX):
        self.channel = channel
        self.rng = rng
        self.sender = sender
        self.srtt_us = 2.0 * link["base_ms"] * 1000.0
        self.window = LWIP_WINDOW_BYTES if sender == LWIP else LINUX_WINDOW_BYTES
        self._queue = collections.deque()  # [ready_us or _Loss, item]
        self._loss = None
        self.sent = 0
        self.lost = 0  # segments lost on the air (each resent: late, not gone)
        self.losses = 0  # losses recovered (the first lost segment of each)
        self.fast = 0  # ... of them by fast retransmit (the rest by the timer)

    # -- TCP's recovery ---------------------------------------------------------------------
    def _first_resend_us(self, at_us):
        if self.sender == LWIP:  # the 3rd tick of a 500 ms timer whose phase is anywhere
            return at_us + (LWIP_RTO_TICKS - 1) * LWIP_TICK_US + self.rng.uniform(0, LWIP_TICK_US)
        return at_us + LINUX_RTO_MIN_US + self.srtt_us

    def _backoff_us(self, k):
        """The k-th (1, 2, ...) wait after a resend that was lost again."""
        if self.sender == LWIP:  # rto << tcp_backoff[k] = {1, 2, 3, ...}
            return (LWIP_RTO_TICKS << k) * LWIP_TICK_US
        return (LINUX_RTO_MIN_US + self.srtt_us) * (2**k)

    def _rto_recovery(self, at_us):
        """When the retransmission timer's resend of a segment lost at at_us arrives."""
        t = self._first_resend_us(at_us)
        k = 0
        while self.channel.lossy(t):
            k += 1
            t += self._backoff_us(k)
        return t + self.channel.latency_us()

    # -- the stream ---------------------------------------------------------------------------
    def send(self, t_us, item, nbytes):
        """The sender writes `item` (`nbytes` on the wire) at t_us."""
        self.sent += 1
        ch = self.channel
        ch.forget(t_us)
        loss = self._loss
        if loss is not None and t_us >= loss.recovery_us:
            loss = self._loss = None  # recovered: the stream flows again
        nbytes += OVERHEAD_BYTES
        if loss is not None and loss.bytes + nbytes > self.window:
            loss.bytes += nbytes  # the window is full: it waits at the sender
            self._queue.append([loss, item])
            return
        episode = ch.at(t_us)
        d = ch.latency_us()
        if episode is not None and episode[0] == LOSS:
            self.lost += 1
            if loss is None:
                loss = self._loss = _Loss(t_us, self._rto_recovery(t_us), 0)
                self.losses += 1
            loss.bytes += nbytes
            self._queue.append([loss, item])
            return
        ready = (episode[1] if episode is not None else t_us) + d
        self._queue.append([ready, item])
        if loss is not None:  # got through behind a lost one: a duplicate ACK
            loss.bytes += nbytes
            loss.dupacks += 1
            if loss.dupacks == DUPACKS:
                resend = ready + ch.latency_us()  # the 3rd duplicate ACK is back
                if not ch.lossy(resend):
                    arrives = resend + ch.latency_us()
                    if arrives < loss.recovery_us:
                        loss.recovery_us = arrives
                        self.fast += 1

    @staticmethod
    def _ready(entry):
        r = entry[0]
        return r.recovery_us if isinstance(r, _Loss) else r

    def due(self):
        """When the next item comes out (us), or None."""
        return self._ready(self._queue[0]) if self._queue else None

    def pop_ready(self, now_us):
        """The items that have arrived by now_us, in order."""
        out = []
        q = self._queue
        while q and self._ready(q[0]) <= now_us:
            out.append(q.popleft()[1])
        return out

    def flush(self):
        out = [e[1] for e in self._queue]
        self._queue.clear()
        return out
