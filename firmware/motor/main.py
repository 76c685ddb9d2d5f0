# Motor board entry point (SPEC §9.1): the polling loop of common/loop.py over motor/board.py.
from common.loop import run
from motor import board

run(board.build)
