"""The position loop following a moving set point (SPEC §3, firmware/motor/channel.py): the
hold band (0.2 pulse) is for a standing target only; a set point that moves with its speed
fed forward is followed to the milli-pulse, with no standing offset inside the band."""

import math

import pytest

from test_rehoming import driving_with_the_controllers_gain

CENTRE, AMPLITUDE, RATE = 150.0, 6.0, 1.0  # pulses, pulses, rad/s: a slow sea, 7.6 mm/s peak
PERIOD_MS = 10  # the controller's set point rate


def set_point(t):
    """The set point (pulses) and its speed (pulses/s) at t (s)."""
    return CENTRE + AMPLITUDE * math.sin(RATE * t), AMPLITUDE * RATE * math.cos(RATE * t)


def follow(rig, seconds, settle_s=3.0):
    """Stream the moving set point; each leg's tracking errors (the board's own position
    estimate less the set point, pulses) after settle_s."""
    errors = ([], [])
    n = int(seconds * 1000) // PERIOD_MS
    for k in range(n):
        t = k * PERIOD_MS / 1000
        x, v = set_point(t)
        rig.setpoints({1: x, 2: x}, dot={1: v, 2: v}, stamp=t)
        rig.run(PERIOD_MS)
        if t >= settle_s:
            now, _ = set_point(t + PERIOD_MS / 1000)
            for ch, e in zip(rig.node.channels, errors):
                e.append(ch.position_mp / 1000 - now)
    return errors


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_moving_set_point_is_followed_inside_the_hold_band(seed):
    # with the band on a moving target too, each leg stood off by 0.05-0.1 pulse (0.07-0.11
    # rms): the largest part of the compensation's residual tilt (bench/compensation.py)
    rig = driving_with_the_controllers_gain(seed)
    try:
        for errors in follow(rig, 12.0):
            mean = sum(errors) / len(errors)
            rms = math.sqrt(sum(e * e for e in errors) / len(errors))
            assert abs(mean) < 0.02 and rms < 0.055, (mean, rms)
    finally:
        rig.close()


def test_a_standing_target_is_still_held_still():
    # the set point stops moving (no speed fed forward): the leg comes to rest inside the band
    # and stays there, no command back and forth
    rig = driving_with_the_controllers_gain(4)
    try:
        follow(rig, 2.0, settle_s=2.0)
        x, _ = set_point(2.0)
        for _ in range(100):
            rig.setpoints({1: x, 2: x})
            rig.run(PERIOD_MS)
        sent = []
        for ch in rig.node.channels:
            inner = ch.drive.command
            ch.drive.command = lambda c, inner=inner: (sent.append(c), inner(c))
        before = rig.true_pulses()
        for _ in range(100):
            rig.setpoints({1: x, 2: x})
            rig.run(PERIOD_MS)
        assert set(sent) == {0}
        assert all(abs(a - b) < 0.01 for a, b in zip(rig.true_pulses(), before))  # coasting out
        assert all(abs(ch.position_mp - x * 1000) < 200 for ch in rig.node.channels)
    finally:
        rig.close()
