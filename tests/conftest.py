import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


@pytest.fixture(scope="session")
def mosquitto():
    """A Mosquitto broker on 127.0.0.1 at a free port, shared by the session."""
    from tools.dev import brokers

    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    broker = brokers.start_mosquitto()
    yield broker
    broker.stop()


@pytest.fixture
def vclock():
    """The emulator on a virtual clock for one test; the previous clock afterwards."""
    from host_emulator import clock

    old = clock.get()
    c = clock.use(clock.VirtualClock())
    yield c
    clock.use(old)
