"""The speed loop's slew at a reversal (FACTS H): while the leg still moves the old way (or
stands), a command the other way rises from standstill by at most full scale per slew_ms;
once the leg turns, and towards standstill, nothing is slowed."""

from support import Rig

FULL = 10000  # motor.units.FULL: 100 % of full speed, in 0.01 %


def record(rig, ch, ms, legs):
    """(command, the leg's modelled speed then) for each command the ESCON got while set
    points to `legs` stream at 100 Hz."""
    sent = []
    drive = ch.drive
    inner = drive.command
    drive.command = lambda c: (sent.append((c, ch.est.model)), inner(c))
    try:
        for _ in range(ms // 10):
            rig.setpoints(legs)
            rig.run(10)
    finally:
        drive.command = inner
    return sent


def test_a_full_speed_reversal_rises_through_standstill_at_the_slew():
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
        assert max(c for c, _ in out) == FULL and min(c for c, _ in back) == -FULL
        sent = out + back
        against = [  # a command in, while the leg still moves out or stands
            (a, b) for (a, _), (b, m) in zip(sent, sent[1:]) if b < 0 and m >= 0
        ]
        assert against, "no reversal seen"
        assert all(min(a, 0) - b <= step for a, b in against)
        assert any(a == FULL for a, _ in against)  # from full speed out
    finally:
        rig.close()
