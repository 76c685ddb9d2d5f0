"""host_emulator/wifi.py and wifi_bus.py: the WiFi profiles' statistics (seeded: a long tail,
bursts of loss that TCP resends late, gaps), TCP's recovery on each stack, the fixed delay, and
the profile on the lockstep bus (a station per board, the host wired)."""

import random

import pytest

from host_emulator import wifi as W
from host_emulator import bus as B
from host_emulator.bus import Bus
from host_emulator.wifi_bus import WifiBus

PERIOD_US = 10_000  # a 100 Hz stream, as the IMU's and the set points
SIZE = 400  # bytes of an IMU message


def delays(link, sender, minutes, seed=1):
    """Each message's delay (ms) over one stream of `link`, and the stream and its channel."""
    link = W.profile(link)
    ch = W.Channel(link, random.Random(seed))
    s = W.Stream(ch, link, random.Random(seed + 1), sender=sender)
    out = []
    n = int(minutes * 60e6 / PERIOD_US)
    for k in range(n + 1000):  # 10 s more: the last ones come out
        t = k * PERIOD_US
        if k < n:
            s.send(t, t, SIZE)
        out.extend((t - sent) / 1000.0 for sent in s.pop_ready(t))
    return sorted(out), s, ch


def q(sorted_xs, p):
    return sorted_xs[min(len(sorted_xs) - 1, int(p * len(sorted_xs)))]


@pytest.mark.parametrize("sender", [W.LWIP, W.LINUX])
def test_boat_has_a_long_tail_bursts_and_gaps(sender):
    d, s, ch = delays("boat", sender, 60)
    assert len(d) == s.sent  # TCP: every message arrives, late, none lost
    assert q(d, 0.5) <= 10.0  # most within one sampling step
    assert q(d, 0.999) >= 50.0  # the tail: spikes of 50-200 ms
    assert ch.episodes["spike"] > 60 and ch.episodes["burst"] > 30 and ch.episodes["gap"] >= 1
    assert s.lost > 0 and s.fast > 0  # short bursts: fast retransmit
    assert s.losses > s.fast  # gaps: the retransmission timer
    rto_ms = 1000.0 if sender == W.LWIP else W.LINUX_RTO_MIN_US / 1000.0
    assert d[-1] >= rto_ms  # a gap costs at least the timer's wait


def test_the_profiles_order_from_lab_to_bad():
    tails = {name: q(delays(name, W.LWIP, 10)[0], 0.999) for name in W.NAMES}
    assert tails["lab"] < tails["boat"] < tails["bad"]
    assert tails["bad"] >= 1000.0  # gaps every minute: lwIP's timer


def test_seeded():
    assert delays("boat", W.LWIP, 2, seed=3)[0] == delays("boat", W.LWIP, 2, seed=3)[0]
    assert delays("boat", W.LWIP, 2, seed=3)[0] != delays("boat", W.LWIP, 2, seed=4)[0]


def test_the_fixed_delay_is_kept():
    d, s, ch = delays(W.fixed(10.0), W.LWIP, 1)
    assert set(d) == {10.0} and s.lost == 0 and not ch.episodes


def _one_loss(sender, loss_ms, stream_period_us=PERIOD_US, n=200):
    """A stream through one loss episode of loss_ms at 100 ms (no other episode): the delay
    of the first message sent in it (ms), and the stream."""
    link = W.fixed(2.0)
    ch = W.Channel(link, random.Random(1))
    ch._episodes = [(100_000, 100_000 + loss_ms * 1000, W.LOSS)]
    s = W.Stream(ch, link, random.Random(2), sender=sender)
    got = {}
    for k in range(n):
        t = k * stream_period_us
        s.send(t, t, SIZE)
        for sent in s.pop_ready(t):
            got[sent] = t
    for k in range(n, n + 1000):
        t = k * stream_period_us
        for sent in s.pop_ready(t):
            got[sent] = t
    first = min(t for t in got if t >= 100_000)
    return (got[first] - first) / 1000.0, s


@pytest.mark.parametrize("sender", [W.LWIP, W.LINUX])
def test_a_short_burst_is_resent_after_three_duplicate_acks(sender):
    late, s = _one_loss(sender, 15)
    assert s.lost == 2 and s.fast == 1
    assert late <= 15 + 3 * 10 + 20  # the burst, three more messages, the round trips


def test_a_gap_waits_for_lwips_coarse_timer():
    """The window fills within ~100 ms at 100 Hz: no duplicate ACKs, the board's lwIP resends
    on its 500 ms timer, 3 ticks: 1.0-1.5 s after the loss."""
    late, s = _one_loss(W.LWIP, 300)
    assert s.fast == 0 and 1000 <= late <= 1520


def test_a_gap_on_linux_backs_off_from_200_ms():
    late, s = _one_loss(W.LINUX, 300)
    assert s.fast == 0
    rto = W.LINUX_RTO_MIN_US / 1000 + 4.0  # + srtt
    assert 3 * rto <= late <= 3 * rto + 20  # resent at rto (lost again), then 2 rto later


def test_on_the_bus_each_board_is_a_station_and_the_host_is_wired(vclock):
    bus = Bus()
    link = WifiBus(bus, W.fixed(5.0), seed=1)
    host_seen = []
    host = bus.host_client("host")
    host.subscribe("stewart/#", lambda topic, payload: host_seen.append(topic))
    a = bus.connect("motor1", will=("stewart/node/motor1/status", b'{"online": false}'))
    a.subscribe("stewart/setpoints")
    a.publish("stewart/M1/P_Controller_State", b"{}")
    assert host_seen == []  # on motor1's uplink
    host.publish("stewart/setpoints", b"{}")
    assert host_seen == ["stewart/setpoints"] and not a.inbox  # wired; on motor1's downlink
    due = link.next_us()
    assert due == 5000
    vclock.advance_to(due)
    link.pump(due)
    assert host_seen == ["stewart/setpoints", "stewart/M1/P_Controller_State"]
    assert [t for t, _ in a.inbox] == [b"stewart/setpoints"]
    a.drop()  # its will is the broker's own message: not held
    assert host_seen[-1] == "stewart/node/motor1/status"


def test_on_the_bus_a_boards_pingreq_crosses_its_air_both_ways_in_order(vclock):
    """A board's PINGREQ waits behind its PUBLISHes on its uplink, and the broker's PINGRESP
    crosses its downlink: it comes back after the round trip, and not at all while the air
    is lost (what the IMU board tells a gap from, docs/WIFI.md)."""
    bus = Bus()
    link = WifiBus(bus, W.fixed(5.0), seed=1)
    host_seen = []
    bus.host_client("host").subscribe("stewart/#", lambda t, p: host_seen.append(t))
    imu = bus.connect("imu")
    imu.publish("stewart/imu/raw", b"{}")
    imu.pingreq()
    assert not imu.inbox and host_seen == []
    vclock.advance_to(5000)
    link.pump(5000)
    assert host_seen == ["stewart/imu/raw"] and not imu.inbox  # the answer is on its way
    vclock.advance_to(10000)
    link.pump(10000)
    assert list(imu.inbox) == [B.PINGRESP]
    imu.inbox.clear()
    link._channel("imu")._episodes = [(10000, 300_000, W.LOSS)]
    imu.pingreq()
    for t in range(11000, 300_000, 1000):
        vclock.advance_to(t)
        link.pump(t)
    assert not imu.inbox  # lost: resent by lwIP's timer, 1.0-1.5 s after
    host = bus.host_client("host2")
    assert host.pingreq() is None and list(host.inbox) == [B.PINGRESP]  # wired: at once


def test_the_realtime_hop_keys_each_message_by_its_board():
    from tools.dev.hop import DOWNLINK, WifiHop, relay_for, stream_of

    assert stream_of("stewart/M3/P_Controller_State") == "motor2"
    assert stream_of("stewart/imu") == "imu" and stream_of("stewart/node/motor3/status") == "motor3"
    assert stream_of("stewart/setpoints") == DOWNLINK
    assert stream_of("stewart/node/motor1/cmd") == DOWNLINK
    now = [0.0]
    hop = relay_for(0, W.fixed(3.0), lambda: now[0])
    assert isinstance(hop, WifiHop) and relay_for(0, None, lambda: 0.0) is None
    got = []
    hop(lambda topic, payload: got.append(topic), "stewart/imu", b"{}")
    hop.pump()
    assert got == []
    now[0] = 0.0031
    hop.pump()
    assert got == ["stewart/imu"]
