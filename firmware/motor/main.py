# Motor board entry point (SPEC §9.1): read board.json, build the node, run the polling loop.
import time

import micropython

from common import config
from common.log import log
from motor import board

micropython.alloc_emergency_exception_buf(100)


def main():
    node = board.build(config.load("board.json"))
    try:
        while True:
            time.sleep_ms(node.poll())
    finally:  # whatever ends the loop (a bug, Ctrl-C from mpremote): drives off first
        node.shutdown()


try:
    main()
except Exception as e:  # say why in the console; the drives are already off
    log("fatal", repr(e))
    raise
