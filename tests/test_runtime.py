"""host_emulator.runtime: install() makes this process an emulated MicroPython runtime, and
what it did can be undone (tests/conftest.py does so after every test)."""

import sys
import time

from host_emulator import clock, machine, runtime, world


def test_install_then_restore_leaves_the_process_as_it_was():
    before = runtime.snapshot()
    had_machine, had_ticks = "machine" in sys.modules, hasattr(time, "ticks_ms")
    w = runtime.install(clock.VirtualClock(), ticks_offset_ms=5)
    assert sys.modules["machine"] is machine and world.current() is w
    assert time.ticks_ms() == 5 and time.ticks_diff(1, 2) == -1  # type: ignore[attr-defined]
    runtime.restore(before)
    assert ("machine" in sys.modules) == had_machine
    assert hasattr(time, "ticks_ms") == had_ticks and world.current() is before[3]


def test_a_test_installs_the_runtime():
    runtime.install()
    assert sys.modules["machine"] is machine and hasattr(time, "sleep_ms")


def test_and_the_next_test_does_not_see_it():
    assert "machine" not in sys.modules and "umqtt.simple" not in sys.modules
    assert not hasattr(time, "ticks_ms") and not hasattr(time, "sleep_ms")


def test_installed_is_undone_after_its_block():
    with runtime.installed() as w:
        assert world.current() is w and sys.modules["micropython"] is not None
    assert "micropython" not in sys.modules and world.current() is not w
