"""An emulated WiFi hop for the controller's link (developer tooling: the demo and the benches
inject it into tools.rig.controller.run_with_paho as its `relay`)."""

import collections


class Hop:
    """Messages held for a fixed time (an emulated WiFi hop), delivered by pump()."""

    def __init__(self, seconds, clock):
        self.seconds = seconds
        self.clock = clock
        self._held = collections.deque()  # (due, fn, args), due in order

    def __call__(self, fn, *args):
        if self.seconds <= 0:
            return fn(*args)
        self._held.append((self.clock() + self.seconds, fn, args))

    def pump(self):
        now = self.clock()
        while self._held and self._held[0][0] <= now:
            _, fn, args = self._held.popleft()
            fn(*args)

    def flush(self):
        while self._held:
            _, fn, args = self._held.popleft()
            fn(*args)
