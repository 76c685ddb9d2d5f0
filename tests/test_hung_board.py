"""A motor board hung in a native call (SPEC §9.3 rule 6, docs/WIFI.md): its loop never runs
again, its legs keep their last duty until the watchdog resets the chip, which releases its
pins: the ESCONs lose their enable and the legs stand still."""

from support import Rig

STILL_MM_S = 1.0
BOUND_US = 1_500_000  # a hung board's legs stand still within 1.5 s (docs/WIFI.md)


class Speeds:
    """A world device that records when the legs were last moving."""

    def __init__(self, actuators):
        self.actuators = actuators
        self.moving_us = None

    def step(self, t0, t1):
        if any(abs(a.v) >= STILL_MM_S for a in self.actuators):
            self.moving_us = t1
        return ()


def test_a_board_hung_mid_drive_stops_its_legs_by_its_watchdog():
    rig = Rig()
    try:
        rig.home()
        assert rig.park()
        rig.send("drive")
        for _ in range(30):  # moving out fast
            rig.setpoints({1: 300, 2: 300})
            rig.run(10)
        legs = rig.board.actuators
        assert all(abs(a.v) > 20 for a in legs)
        speeds = rig.ls.world.add_device(Speeds(legs))
        hw = rig.board.hw
        rig.node.link.poll = lambda now_ms: hw.spend_us(5_000_000)  # never returns in time
        t_hang = rig.ls.clock.now_us()
        rig.run(10)  # the board's poll blocks for 5 s of virtual time, the world goes on
        assert hw.reset_cause == "watchdog"
        assert hw.gpios[19].level() == 0  # the enable line released
        assert speeds.moving_us is not None and speeds.moving_us - t_hang <= BOUND_US
        rig.run(500)
        assert all(abs(a.v) < STILL_MM_S for a in legs)  # the board stays down
    finally:
        rig.close()
