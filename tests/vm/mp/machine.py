# VM-only stand-in for `machine` (the WebAssembly port has none): motor/hall.py imports Pin.
# Scenarios hand the firmware fakehw objects directly; this only satisfies the imports.
from fakehw import PWM, Pin  # noqa: F401


class WDT:
    def __init__(self, id=0, timeout=5000):
        self.timeout = timeout
        self.feeds = 0

    def feed(self):
        self.feeds += 1
