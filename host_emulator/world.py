"""The world the boards live in: devices (actuators, sensors) and boards moved on together.

The world moves in steps of `step_us`; each step's pin edges fire at their own time (the clock
is held there while the IRQ handlers run), and the boards' scheduler queues are drained as a
VM between bytecodes would, except inside native blocking calls (`begin_native`/`end_native`,
host_emulator.native), where the queue fills and overflows as on the board.

One world is current at a time (`current()`); host_emulator.runtime.install() puts a fresh one
in place.
"""

import operator

from host_emulator import clock as _clock

_event_time = operator.itemgetter(0)  # events are (t_us, gpio, level)


class World:
    def __init__(self, step_us=500):
        self.step_us = step_us
        self.devices = []
        self.boards = []
        self.t_us = _clock.now_us()

    def add_device(self, device):
        self.devices.append(device)
        return device

    def add_board(self, b):
        self.boards.append(b)
        return b

    def advance_to(self, t_us, drain=True, blocked=None):
        """Move the world on to t_us. drain=False: no board's soft IRQs run (a native call
        of unknown board); blocked: that board's do not (it is inside a native call), the
        others' do: every board has its own CPU."""
        clock = _clock.get()
        devices = self.devices
        boards = self.boards
        step_us = self.step_us
        try:
            while self.t_us < t_us:
                t0 = self.t_us
                t1 = t0 + step_us
                if t1 > t_us:
                    t1 = t_us
                events = None  # most steps have no edge: no list for them
                for d in devices:
                    ev = d.step(t0, t1)
                    if ev:
                        if events is None:
                            events = list(ev)
                        else:
                            events.extend(ev)
                if events:
                    events.sort(key=_event_time)  # stable: same-time edges keep device order
                    for te, gpio, level in events:
                        clock.hold(te)
                        gpio.drive(level)
                        if drain and gpio.board is not blocked:
                            gpio.board.scheduler.run()
                clock.hold(t1)
                self.t_us = t1
                for b in boards:  # (the checks inline: 4 boards × every step)
                    wdt = b.wdt_timeout_ms
                    if wdt is not None and t1 - b.wdt_fed_us > wdt * 1000:
                        b.check_watchdog(t1)  # it bites (unless the board is resetting)
                    if drain and b.scheduler.queue and b is not blocked:
                        b.scheduler.run()
        finally:
            clock.release()


_world = World()
_native_depth = 0


def current():
    """The world the emulated time functions move."""
    return _world


def use(world):
    """Make `world` the current one; returns the one it replaces."""
    global _world
    prev, _world = _world, world
    return prev


def sync():
    """Bring the world up to now (real time moves on its own; virtual time is there)."""
    if _clock.get().realtime:
        _world.advance_to(_clock.now_us(), drain=_native_depth == 0)


def begin_native():
    global _native_depth
    sync()
    _native_depth += 1


def end_native():
    global _native_depth
    if _clock.get().realtime:
        _world.advance_to(_clock.now_us(), drain=False)
    _native_depth -= 1


def spend_us(us, board=None):
    """The time a native blocking call of `board` takes (an I2C transfer on the wire): the
    world moves on by `us` without draining that board's scheduler queue (its soft IRQs wait,
    as in native code; the other boards' run: each has its own CPU; board None: nobody's).
    Real time: waits only for spans of a millisecond or more (a timeout, a long clock
    stretch); shorter ones are lost in the host's own overhead."""
    if us <= 0:
        return
    clock = _clock.get()
    drain = board is not None
    if clock.realtime:
        if us >= 1000:
            clock.wall_wait_until(clock.now_us() + us)
        _world.advance_to(clock.now_us(), drain=drain, blocked=board)
        _reset_if_bitten(board)
        return
    target = clock.now_us() + int(us)
    _world.advance_to(target, drain=drain, blocked=board)
    if clock.now_us() < target:  # a world that was not installed on this clock
        clock.advance_to(target)
    _reset_if_bitten(board)


def _reset_if_bitten(board):
    """A board whose watchdog bit during its native call does not return from it."""
    if board is not None and board.reset_cause is not None:
        board.raise_reset()
