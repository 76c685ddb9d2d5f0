"""A control tick allocates nothing: measured in the genuine MicroPython VM (tools.dev.mpvm).

The rows are the benches' own (bench/heap_per_tick.py for the motor board, bench/imu_board.py
for the IMU board), so what the benches print for the control path is what is asserted here:
the hall IRQ handler, a channel's tick, the node's control tick, the IMU's read and checks of
a sample. Message handling and publishing allocate (the benches show them for scale) and are
not asserted. Each row's check line shows the call did its work (edges counted, the board
still in DRIVE or RUN), so a path that returned early cannot pass as free."""

import pathlib
import sys

import pytest

BENCH = pathlib.Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH))
import heap_per_tick  # noqa: E402  (bench/ scripts import each other by name)
import imu_board  # noqa: E402

sys.path.remove(str(BENCH))

N = 20  # calls measured per row, after one warm-up
CONTROL_PATH = {  # row -> what its check line starts with
    "HallCounter.on_edge, edge accepted": "edges %d rejected 0" % (N + 1),
    "HallCounter.on_edge, bounce rejected": "edges 0 rejected %d" % (N + 1),
    "Channel.sense+position_step+speed_step, moving (1 edge/tick)": "count ",
    "Channel.sense+position_step+speed_step, holding on target": "count 0 speed 0 command 0",
    "Channel.apply+sense, reversing each tick (model crosses 0)": "crossings ",
    "MotorNode.control_tick, DRIVE, both legs moving": "DRIVE None ",
    "BNO055.read (54-byte burst, decode)": "RUN ",
    "BNO055.read + operating/sys_status/fusion/quaternion_ok": "RUN ",
    "ImuNode.sample, link down (read and checks only)": "RUN %d 0 " % (N + 1),
}
ROWS = {row[0]: row[1:] for row in heap_per_tick.ROWS + imu_board.ROWS}


def test_every_control_path_row_is_a_bench_row():
    assert set(CONTROL_PATH) <= set(ROWS)


@pytest.mark.parametrize("what", sorted(CONTROL_PATH))
def test_the_control_path_allocates_nothing(what):
    setup, call, check = ROWS[what]
    bytes_per_call, state = heap_per_tick.measure(setup, call, check, N)
    assert state.startswith(CONTROL_PATH[what]), state
    assert bytes_per_call == 0, "%s: %.1f bytes per call in the VM" % (what, bytes_per_call)
