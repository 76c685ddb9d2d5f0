# VM-only stand-in for `machine` (the WebAssembly port has none): motor/hall.py imports Pin.
# Scenarios hand the firmware fakehw objects directly; this only satisfies the imports.
# Built on fakehw; a subset of host_emulator/machine.py (tests/test_fake_machines.py).
from fakehw import PWM, Pin  # noqa: F401


class WDT:
    def __init__(self, id=0, timeout=5000):
        self.timeout = timeout
        self.feeds = 0

    def feed(self):
        self.feeds += 1
