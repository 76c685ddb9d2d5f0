"""A command applied between two control ticks holds from then on, the one before up to then:
the position model integrates what the ESCON was driven with (motor/channel.py), not the
latest command for the whole tick."""

import pytest

from support import Rig
from test_rehoming import POSITION_P, board_config, drive_to

# leg 5 of the realistic spread, seed 1 (bench/compensation.py's bad WiFi rows lost a pulse
# on it): a slow ESCON, a narrow high half
LEG = dict(hall_duty=0.405, hall_phase=0.541, lag_ms=57.6, retract_ratio=0.826, v_max_mm_s=69.6)
AT = 150  # pulses: where it happens
JUMP = 3  # pulses: the set point's jump, full command for a tick or two


@pytest.fixture
def rig():
    r = Rig(config=board_config(), positions_mm=(30.0, 50.0), params=[LEG, LEG])
    for leg in (1, 2):  # the controller's position gain
        r.publish("stewart/M%d/P_Controller_Setting" % leg, {"p": POSITION_P})
    r.home()
    assert r.park()
    r.send("drive")
    drive_to(r, AT)
    yield r
    r.close()


def test_a_stop_cutting_a_full_command_burst_loses_no_edge(rig):
    # bench/compensation.py, bad WiFi: set points resume after a gap, the leg, turning from
    # creeping in (or standing, inside the hold band), is sent out, the slew rising to full
    # command, and the controller's next hold stops it ({"cmd": "stop"}) between two ticks.
    # Taken as held since the tick before, the stop's 0 hid the burst's last tick from the
    # model: the leg coasted on past it, twice as far as modelled, and the edge at the end of
    # the coast, near the modelled standstill, signed by the nearer boundary, was counted
    # the wrong way: a pulse lost. At 16 places across a pitch, the stop 1…9 ms into a tick,
    # every edge keeps the count on the true half.
    a = rig.board.actuators[0]
    est = rig.node.channels[0].est
    offset = est.half - a.half
    lost = []
    for k in range(16):
        x = AT + k / 16
        for d in (1, 3, 5, 7, 9):
            for _ in range(60):  # stand at x
                rig.setpoints({1: x, 2: AT})
                rig.run(10)
            for _ in range(2):  # creeping in
                rig.setpoints({1: x - 0.3, 2: AT})
                rig.run(10)
            rig.setpoints({1: x + JUMP, 2: AT})  # and out at full command
            rig.run(10 + d)
            rig.send("stop")  # (handled at the board's next poll: inside a tick)
            rig.run(600)
            if est.half - a.half != offset:
                lost.append((k, d, est.half - a.half - offset))
                offset = est.half - a.half
            rig.send("drive")
    assert lost == []
    assert est.edge_faults == 0
