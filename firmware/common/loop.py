# The main loop every board runs (SPEC §9.1): read board.json, build the node, poll it and
# sleep for what it asks, paced with time.sleep_ms; node.shutdown() whatever ends the loop.
import time

import micropython

from common import config
from common.log import log


def run(build, path="board.json"):
    micropython.alloc_emergency_exception_buf(100)
    try:
        node = build(config.load(path))
        try:
            while True:
                time.sleep_ms(node.poll())
        finally:  # a bug, Ctrl-C from mpremote: outputs safe first
            node.shutdown()
    except Exception as e:  # say why in the console
        log("fatal", repr(e))
        raise
