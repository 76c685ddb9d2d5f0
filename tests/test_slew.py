"""The speed loop's slew (FACTS H): its command rises by at most full scale per slew_ms,
across standstill too (a reversal drops to standstill, then rises the other way), and falls
towards standstill at once."""

from support import Rig

FULL = 10000  # motor.units.FULL: 100 % of full speed, in 0.01 %


def record(rig, ch, ms, legs):
    """The commands the channel's ESCON got while set points to `legs` stream at 100 Hz."""
    sent = []
    drive = ch.drive
    inner = drive.command
    drive.command = lambda c: (sent.append(c), inner(c))
    try:
        for _ in range(ms // 10):
            rig.setpoints(legs)
            rig.run(10)
    finally:
        drive.command = inner
    return sent


def rise(a, b):
    """How far command b went past a away from standstill (0 if it did not)."""
    if b > 0:
        return max(0, b - max(a, 0))
    if b < 0:
        return max(0, min(a, 0) - b)
    return 0


def test_a_full_speed_reversal_goes_through_standstill_at_the_slew():
    rig = Rig()
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        ch = rig.node.channels[0]
        step = ch.slew_step
        assert step == FULL * ch.tick_ms // rig.node.motion["slew_ms"] > 0
        out = record(rig, ch, 400, {1: 300, 2: 100})  # out at full speed
        back = record(rig, ch, 400, {1: 0, 2: 100})  # and at once back in
        assert max(out) == FULL and min(back) == -FULL
        sent = out + back
        assert max(rise(a, b) for a, b in zip(sent, sent[1:])) <= step
        flips = [(a, b) for a, b in zip(sent, sent[1:]) if a > 0 > b]
        assert flips and all(b >= -step for a, b in flips)  # the reverse starts from 0
    finally:
        rig.close()
