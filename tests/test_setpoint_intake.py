"""The set-point contract of SPEC §9.3 in lockstep: a `stewart/setpoints` message is one pose,
refused whole if any of its entries is invalid (whichever board's legs it names); under a
backlog only the newest set point counts; refusals are rate-limited but always counted."""

import json

import pytest

from support import Rig
from test_motor_states import driving

MILLI = 1000


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def set_points(rig):
    return [ch.set_point_mp / MILLI for ch in rig.node.channels]


def pose(**legs):
    sp = [100.0] * 6
    for k, v in legs.items():
        sp[int(k[1:]) - 1] = v
    return sp


def reported(rig, since):
    """Refusals accounted for on the error topic: each report plus the ones it counts."""
    return sum(1 + e.get("suppressed", 0) for e in rig.errors(since))


@pytest.mark.parametrize(
    "body",
    [
        {"set_point": pose(l1=150, l2=150, l5=999)},  # another board's leg out of range
        {"set_point": pose(l1=150, l2=150, l6=-1)},
        {"set_point": pose(l1=150, l2=150, l4="x")},
        {"set_point": pose(l1=150, l2=150), "set_point_dot": [0, 0, 0, 0, 0, 1e9]},
        {"set_point": pose(l1=150, l2=150), "set_point_dot": [0, 0, None, 0, 0, 0]},
        {"set_point": pose(l1=150, l2=150)[:5]},
    ],
)
def test_a_pose_with_any_invalid_entry_is_refused_whole(rig, body):
    driving(rig)
    before = set_points(rig)
    t0 = rig.ls.now_ms
    rig.run(300)  # past the error gap
    rig.publish("stewart/setpoints", body)
    rig.run(20)
    assert set_points(rig) == before  # not even this board's own, valid entries
    assert reported(rig, t0) == 1


def test_under_a_backlog_only_the_newest_set_point_counts(rig):
    driving(rig)
    handled = []
    handler = rig.node._handlers[b"stewart/setpoints"]
    rig.node._handlers[b"stewart/setpoints"] = lambda msg: (handled.append(msg), handler(msg))
    for k in range(200):  # a flood: garbage and valid set points, all in one poll's backlog
        rig.publish("stewart/setpoints", b"garbage %d" % k)
        rig.publish("stewart/setpoints", {"set_point": pose(l1=100 + k % 50, l2=100)})
    rig.setpoints({1: 140.0, 2: 160.0})
    polls = 5  # 24 kB of backlog: read_budget bytes per poll
    rig.run(polls)
    assert set_points(rig) == [140.0, 160.0]  # the newest
    assert len(handled) <= polls  # one per poll at most: the backlog was dropped unparsed


def test_garbage_after_a_valid_set_point_does_not_hide_it(rig):
    driving(rig)
    rig.setpoints({1: 150.0, 2: 170.0})
    for k in range(5):  # a garbage flood: the newest messages of the poll are refused
        rig.publish("stewart/setpoints", b"garbage %d" % k)
    rig.run(1)
    assert set_points(rig) == [150.0, 170.0]  # the newest valid one, at once


def test_every_refusal_is_counted_on_the_wire_even_the_last_of_a_burst(rig):
    rig.home()  # IDLE: set points are still checked (and no link timeout is reported)
    rig.run(300)
    t0 = rig.ls.now_ms
    for _ in range(9):
        rig.publish("stewart/setpoints", {"set_point": pose(l3=1e6)})
        rig.run(30)  # inside the 200 ms gap: counted, not each sent
    rig.run(500)  # no further error: the count must go out on its own
    assert reported(rig, t0) == 9


def test_set_point_on_a_leg_setting_is_checked_before_any_gain_is_applied(rig):
    driving(rig)
    gains = dict(rig.node.channels[0].gains["position"])
    rig.run(250)  # past the 200 ms between error reports, before the 300 ms link timeout
    rig.publish("stewart/M1/P_Controller_Setting", {"p": 3.0, "set_point": 1e9})
    rig.run(20)
    assert rig.node.channels[0].gains["position"] == gains
    assert any("set_point" in e["error"] for e in rig.errors())


def test_an_oversize_payload_is_dropped_unread_and_reported(rig):
    driving(rig)
    rig.run(250)  # past the 200 ms between error reports, before the 300 ms link timeout
    t0 = rig.ls.now_ms
    rig.publish("stewart/setpoints", json.dumps({"set_point": [100.0] * 6, "pad": "x" * 100000}))
    rig.setpoints({1: 130.0, 2: 170.0})
    rig.run(20)
    assert rig.node.link.connected
    assert set_points(rig) == [130.0, 170.0]
    assert any("over the 2048-byte limit" in e["error"] for e in rig.errors(t0))
