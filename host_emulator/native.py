"""Marks native blocking calls (socket connect, MQTT waits).

On a board, while the VM is blocked inside a native call, scheduled callbacks do not run:
pin edges pile up in the scheduler queue and those beyond its depth are lost. Around such a
call, the emulator advances the world without draining the queue.
"""

import contextlib

from host_emulator import world as _world


@contextlib.contextmanager
def blocking():
    _world.begin_native()
    try:
        yield
    finally:
        _world.end_native()
