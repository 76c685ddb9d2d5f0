"""host_emulator.bus: MQTT 3.1.1 semantics of the in-process bus."""

import json

import pytest

from host_emulator import bus as B


@pytest.fixture
def bus():
    return B.Bus("test")


def drain(session):
    out = list(session.inbox)
    session.inbox.clear()
    return out


# --- topic filters (§4.7) ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "filt, topic, expected",
    [
        ("sport/tennis/player1/#", "sport/tennis/player1", True),  # '#' matches the parent
        ("sport/tennis/player1/#", "sport/tennis/player1/ranking", True),
        ("sport/tennis/player1/#", "sport/tennis/player1/score/wimbledon", True),
        ("sport/#", "sport", True),
        ("#", "sport/tennis", True),
        ("sport/tennis/#", "sport/tennisplayer1", False),
        ("sport/tennis/+", "sport/tennis/player1", True),
        ("sport/tennis/+", "sport/tennis/player1/ranking", False),
        ("sport/+", "sport", False),
        ("sport/+", "sport/", True),  # '+' matches an empty level
        ("+/+", "/finance", True),
        ("/+", "/finance", True),
        ("+", "/finance", False),
        ("+/tennis/#", "sport/tennis/player1", True),
        ("a/b", "a/b", True),
        ("a/b", "a/b/c", False),
        ("a/b/c", "a/b", False),
        ("#", "$SYS/broker/uptime", False),  # [MQTT-4.7.2-1]
        ("+/monitor/Clients", "$SYS/monitor/Clients", False),
        ("$SYS/#", "$SYS/monitor/Clients", True),
        ("$SYS/monitor/+", "$SYS/monitor/Clients", True),
        ("stewart/node/+/status", "stewart/node/motor1/status", True),
    ],
)
def test_topic_matches(filt, topic, expected):
    assert B.topic_matches(filt, topic) is expected


@pytest.mark.parametrize("bad", ["", "a/#/b", "a#", "#/a", "a/b#", "a+/b", "a/+b", "a\0b"])
def test_invalid_filters_rejected(bad):
    with pytest.raises(ValueError):
        B.check_topic_filter(bad)


@pytest.mark.parametrize("good", ["#", "+", "a/+/b", "a/#", "/", "+/+", "$SYS/#"])
def test_valid_filters_accepted(good):
    assert B.check_topic_filter(good) == good


@pytest.mark.parametrize("bad", ["", "a/+", "a/#", "#"])
def test_invalid_topic_names_rejected(bad, bus):
    with pytest.raises(ValueError):
        B.check_topic_name(bad)
    with pytest.raises(ValueError):
        bus.publish(bad, b"x")


# --- delivery ---------------------------------------------------------------------------------


def test_inbox_in_publish_order_one_copy_per_client(bus):
    a = bus.connect("a")
    b = bus.connect("b")
    a.subscribe("x/#")
    a.subscribe("x/+")  # overlaps: still one copy (§3.3.5)
    b.publish("x/1", b"one")
    b.publish("y/1", b"ignored")
    b.publish("x/2", "two")
    a.publish("x/3", b"three")  # a client gets its own messages in 3.1.1
    got = drain(a)
    assert got == [(b"x/1", b"one"), (b"x/2", b"two"), (b"x/3", b"three")]
    assert all(type(t) is bytes and type(p) is bytes for t, p in got)
    assert drain(b) == []
    assert bus.published == 4 and bus.delivered == 3


def test_unsubscribe_stops_delivery(bus):
    a = bus.connect("a")
    a.subscribe("t")
    bus.publish("t", b"1")
    a.unsubscribe("t")
    bus.publish("t", b"2")
    assert drain(a) == [(b"t", b"1")]


def test_retained_delivered_on_subscribe_with_retain_flag(bus):
    pub = bus.connect("pub")
    pub.publish("st/m1", b"online", retain=True)
    pub.publish("st/m2", b"other", retain=True)
    pub.publish("st/m1", b"newer", retain=True)  # replaces the old one
    pub.publish("st/m3", b"not retained")
    sub = bus.connect("sub")
    sub.subscribe("st/+")
    got = drain(sub)
    assert sorted(got) == [(b"st/m1", b"newer"), (b"st/m2", b"other")]
    assert all(d.retain for d in got)
    pub.publish("st/m1", b"live", retain=True)
    (live,) = drain(sub)
    assert live == (b"st/m1", b"live") and live.retain is False  # [MQTT-3.3.1-9]
    sub.subscribe("st/+")  # subscribing again re-sends retained messages [MQTT-3.8.4-3]
    assert sorted(drain(sub)) == [(b"st/m1", b"live"), (b"st/m2", b"other")]


def test_empty_retained_payload_deletes(bus):
    pub = bus.connect("pub")
    pub.publish("st/m1", b"online", retain=True)
    early = bus.connect("early")
    early.subscribe("st/#")
    drain(early)
    pub.publish("st/m1", b"", retain=True)
    # the empty message still reaches current subscribers [MQTT-3.3.1-10]
    assert drain(early) == [(b"st/m1", b"")]
    assert bus.retained() == {}
    late = bus.connect("late")
    late.subscribe("st/#")
    assert drain(late) == []


def test_will_published_on_drop(bus):
    watch = bus.connect("watch")
    watch.subscribe("st/#")
    s = bus.connect("m1", will=("st/m1", b'{"online": false}', True))
    s.drop()
    assert drain(watch) == [(b"st/m1", b'{"online": false}')]
    assert bus.retained() == {"st/m1": b'{"online": false}'}
    assert not s.connected
    with pytest.raises(OSError):
        s.publish("st/m1", b"after drop")


def test_no_will_on_clean_disconnect(bus):
    watch = bus.connect("watch")
    watch.subscribe("#")
    s = bus.connect("m1", will=("st/m1", b"dead"))
    s.disconnect()
    s.drop()  # already closed: nothing more happens
    assert drain(watch) == []
    assert bus.retained() == {}


def test_takeover_drops_old_session(bus):
    watch = bus.connect("watch")
    watch.subscribe("st/#")
    old = bus.connect("m1", will=("st/m1", b"old died"))
    old.subscribe("cmd")
    new = bus.connect("m1")
    assert not old.connected and new.connected
    assert bus.clients()["m1"] is new
    # Mosquitto 2.0.11 publishes the old will on takeover (checked against it)
    assert drain(watch) == [(b"st/m1", b"old died")]
    bus.publish("cmd", b"x")
    assert drain(old) == [] and drain(new) == []  # clean session: no subscriptions carried
    with pytest.raises(OSError):
        old.subscribe("cmd")


def test_persistent_session_keeps_subscriptions(bus):
    s = bus.connect("m1", clean_session=False)
    assert s.session_present is False
    s.subscribe("cmd/#")
    s.disconnect()
    bus.publish("cmd/a", b"while away")  # QoS 0 while offline is not queued
    s2 = bus.connect("m1", clean_session=False)
    assert s2.session_present is True and s2.subscriptions == ["cmd/#"]
    bus.publish("cmd/b", b"back")
    assert drain(s2) == [(b"cmd/b", b"back")]
    s2.drop()
    s3 = bus.connect("m1", clean_session=True)  # discards the stored session
    assert s3.session_present is False and s3.subscriptions == []


def test_refused_connects(bus):
    with pytest.raises(B.Refused) as e:
        bus.connect("", clean_session=False)
    assert e.value.code == 2
    anon = bus.connect("")  # clean session: the bus assigns an id
    assert anon.client_id
    bus.users = {"u": "pw"}
    for user, pw in [(None, None), ("u", "bad"), ("x", "pw")]:
        with pytest.raises(B.Refused) as e:
            bus.connect("c", user=user, password=pw)
        assert e.value.code == 5
    assert bus.connect("c", user="u", password="pw").connected


def test_host_client_sync_callbacks_in_publish_order(bus):
    host = bus.host_client("host")
    seen = []

    def relay(topic, payload):
        seen.append(("relay", topic, payload))
        if topic == "a":
            host.publish("b", {"from": "a"})  # nested publish: queued behind "c"

    host.subscribe("a", relay)
    host.subscribe("b", lambda t, p: seen.append(("b", t, p)))
    host.subscribe("+", lambda t, p: seen.append(("any", t, p)))
    s = bus.connect("board")
    s.publish("a", b"1")
    s.publish("c", b"3")
    assert seen == [
        ("relay", "a", b"1"),
        ("any", "a", b"1"),
        ("b", "b", b'{"from":"a"}'),
        ("any", "b", b'{"from":"a"}'),
        ("any", "c", b"3"),
    ]
    assert json.loads(seen[2][2]) == {"from": "a"}


def test_host_client_gets_retained_on_subscribe(bus):
    bus.publish("st/m1", b"on", retain=True)
    got = []
    bus.host_client("h").subscribe("st/#", lambda t, p: got.append((t, p)))
    assert got == [("st/m1", b"on")]


def test_on_publish_hook_can_delay_delivery(bus):
    held = []
    bus.on_publish = lambda msg: held.append(msg) or True
    sub = bus.connect("sub")
    sub.subscribe("t")
    bus.connect("pub").publish("t", b"late", retain=True)
    assert drain(sub) == [] and bus.retained() == {} and bus.published == 1
    bus.deliver(held.pop())
    assert drain(sub) == [(b"t", b"late")] and bus.retained() == {"t": b"late"}
    bus.on_publish = lambda msg: False  # observing only
    bus.publish("t", b"now")
    assert drain(sub) == [(b"t", b"now")]


def test_keepalive_expiry_on_emulator_clock(bus, vclock):
    watch = bus.connect("watch")
    watch.subscribe("st/#")
    quiet = bus.connect("quiet", will=("st/quiet", b"gone"), keepalive=2)
    pinger = bus.connect("pinger", will=("st/pinger", b"gone"), keepalive=2)
    for t_ms in (1000, 2000, 2900):
        vclock.advance_to(t_ms * 1000)
        pinger.ping()
    assert quiet.connected  # 2.9 s < 1.5 x 2 s
    vclock.advance_to(3_000_001)
    bus.expire()
    assert not quiet.connected and pinger.connected
    assert drain(watch) == [(b"st/quiet", b"gone")]


def test_stop_closes_everything_and_refuses(bus):
    watch = bus.connect("watch", will=("w", b"x"))
    bus.publish("r", b"1", retain=True)
    bus.stop()
    assert not watch.connected and bus.clients() == {}
    with pytest.raises(ConnectionRefusedError):
        bus.connect("again")
    bus.start()
    assert bus.connect("again").connected and bus.retained() == {}


def test_registry():
    b = B.Bus()
    try:
        assert B.register("192.168.1.10", 1883, b) is b
        assert B.lookup("192.168.1.10", 1883) is b
        assert B.lookup("192.168.1.10", 1884) is None
        assert B.unregister("192.168.1.10", 1883) is b
        assert B.lookup("192.168.1.10", 1883) is None
        fresh = B.register("h", 1)
        assert isinstance(fresh, B.Bus) and B.lookup("h", 1) is fresh
    finally:
        B.unregister("192.168.1.10", 1883)
        B.unregister("h", 1)
