# The main loop every board runs (SPEC §9.1): read board.json, build the node, poll it and
# sleep for what it asks, paced with time.sleep_ms; node.shutdown() whatever ends the loop.
# On a board that moves something (node.standstill), a LoopGuard on machine.Timer 0 commands
# standstill if a pass is held up (common/guard.py); the node hears of it on the next pass
# (on_loop_held).
import time

import micropython
from machine import Timer

from common import config
from common.guard import LoopGuard
from common.log import log

GUARD_TIMER = 0  # ESP32 hardware timer 0 (of 0-3)


def guard(node, timer):
    """Arm a LoopGuard for `node`; its link's before_block() pauses it (the node commands
    standstill itself there)."""
    g = LoopGuard(timer, node.standstill)
    link = node.link
    inner = link.before_block

    def before_block():
        if inner is not None:
            inner()
        g.pause()

    link.before_block = before_block
    return g


def tend(node, g, now_ms):
    """The loop's part, once per pass: hand a trip to the node, then feed the guard."""
    held = g.take()
    if held:
        node.on_loop_held(held)
    g.feed(now_ms)


def run(build, path="board.json"):
    micropython.alloc_emergency_exception_buf(100)
    try:
        node = build(config.load(path))
        g = guard(node, Timer(GUARD_TIMER)) if node.standstill is not None else None
        try:
            while True:
                if g is not None:
                    tend(node, g, time.ticks_ms())
                time.sleep_ms(node.poll())
        finally:  # a bug, Ctrl-C from mpremote: outputs safe first
            if g is not None:
                g.stop()
            node.shutdown()
    except Exception as e:  # say why in the console
        log("fatal", repr(e))
        raise
