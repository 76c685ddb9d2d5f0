# The one clock of the scenarios in tests/vm, which run unchanged in the MicroPython VM and under
# CPython. Import it before any firmware module (the firmware binds time.ticks_* at import).
#
# - MicroPython VM: puts mp/ (a fake `time` with virtual ticks, a fake `machine`) first on
#   sys.path and drops the `time` already imported: the pyscript build's asyncio, which the
#   tools/dev/mpvm.mjs harness imports before the script, has loaded its frozen time.py, so a
#   time.py on the path alone would not be seen.
# - CPython: host_emulator.runtime.install(VirtualClock()) (emulated machine, micropython, and
#   MicroPython's ticks_* in CPython's time).
#
# Both start the ticks WRAP_AFTER_MS before ticks_ms and ticks_us wrap at 2**30, so a scenario
# that runs longer than that crosses the wrap.
import sys

MICROPYTHON = sys.implementation.name == "micropython"
IMPL = sys.implementation.name
WRAP_AFTER_MS = 5000
OFFSET_MS = (1 << 30) - WRAP_AFTER_MS  # ticks_ms wraps here; and ticks_us: 1000·2**30 ≡ 0

if MICROPYTHON:
    _here = __file__.rsplit("/", 1)[0] if "/" in __file__ else "."
    sys.path.insert(0, _here + "/mp")
    if "time" in sys.modules:
        del sys.modules["time"]
    import time

    time.start(OFFSET_MS)
    advance_us = time.advance_us
else:
    import os

    _root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    for _p in (os.path.join(_root, "firmware"), _root):
        if _p not in sys.path:
            sys.path.insert(1, _p)
    from host_emulator import clock as _clock
    from host_emulator import runtime as _runtime

    _vc = _clock.VirtualClock()
    _runtime.install(_vc, ticks_offset_ms=OFFSET_MS)

    def advance_us(n):
        _vc.advance_to(_vc.now_us() + n)


def emit(result):
    """Print the scenario's one result line (the firmware's log lines never start with '{')."""
    import json

    print(json.dumps(result))
