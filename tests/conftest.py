import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from host_emulator import clock, runtime  # noqa: E402
from tools.dev import brokers  # noqa: E402


@pytest.fixture(autouse=True)
def isolated_runtime():
    """Each test leaves the emulated MicroPython runtime as it found it: what runtime.install()
    (a Lockstep, a Rig) put into sys.modules and CPython's time, the clock and the world."""
    before = runtime.snapshot()
    yield
    runtime.restore(before)


@pytest.fixture(scope="session")
def mosquitto():
    """A Mosquitto broker on 127.0.0.1 at a free port, shared by the session."""
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    broker = brokers.start_mosquitto()
    yield broker
    broker.stop()


@pytest.fixture
def vclock():
    """The emulator on a virtual clock for one test; the previous clock afterwards."""
    old = clock.get()
    c = clock.use(clock.VirtualClock())
    yield c
    clock.use(old)
