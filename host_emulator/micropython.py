"""Stand-in for the `micropython` module."""

from host_emulator import board as _board


def const(x):
    return x


def schedule(fn, arg):
    """Queue fn(arg) on the active board; RuntimeError when the queue is full, as on the VM."""
    _board.current().scheduler.push(fn, arg)


def alloc_emergency_exception_buf(size):
    if not isinstance(size, int):
        raise TypeError("can't convert %s to int" % type(size).__name__)


_heap_locked = 0


def heap_lock():
    # CPython cannot forbid allocation; the MicroPython VM tests check it for real.
    global _heap_locked
    _heap_locked += 1


def heap_unlock():
    global _heap_locked
    _heap_locked -= 1
    return _heap_locked


def opt_level(level=None):
    return 0 if level is None else None


def mem_info(verbose=False):
    print("mem: emulated (CPython)")


def kbd_intr(chr):
    pass
