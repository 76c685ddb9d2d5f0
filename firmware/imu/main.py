# IMU board entry point (SPEC §9.1): the polling loop of common/loop.py over imu/board.py.
from common.loop import run
from imu import board

run(board.build)
