"""Lockstep mode: several boards in one process on the virtual clock, deterministic and
faster than real time, talking over an in-process bus with MQTT's semantics.

Every millisecond of virtual time the world moves (actuators, hall edges, IRQs), then each
board's node polls once, as its main loop would. The firmware is the very same code that
main.py runs; only the loop around it is the harness's.
"""

import copy
import pathlib
import sys

from host_emulator import board as emulated
from host_emulator import bus as message_bus
from host_emulator import clock, runtime
from host_emulator.actuator import motor_board_actuators

FIRMWARE = pathlib.Path(__file__).resolve().parent.parent / "firmware"
BUS_HOST = "lockstep.bus"
BUS_PORT = 1883


class MotorBoard:
    """An emulated motor board: its hardware, its node and its two actuators."""

    def __init__(self, hw, node, actuators, config):
        self.hw = hw
        self.node = node
        self.actuators = actuators
        self.config = config

    @property
    def state(self):
        from motor.node import STATE_NAMES
        return STATE_NAMES[self.node.state]

    def counts(self):
        return [ch.count for ch in self.node.channels]


class Lockstep:
    def __init__(self, step_us=500, ticks_offset_ms=0):
        self.clock = clock.VirtualClock()
        self.world = runtime.install(self.clock, step_us, ticks_offset_ms)
        if str(FIRMWARE) not in sys.path:
            sys.path.insert(0, str(FIRMWARE))
        self.bus = message_bus.Bus("lockstep")
        message_bus.register(BUS_HOST, BUS_PORT, self.bus)
        self.boards = []
        self.host = self.bus.host_client("host")

    def close(self):
        message_bus.unregister(BUS_HOST, BUS_PORT)

    def board_config(self, node="motor1", legs=(1, 2), **sections):
        cfg = {"node": node, "kind": "motor", "legs": list(legs),
               "mqtt": {"host": BUS_HOST, "port": BUS_PORT}}
        cfg.update(copy.deepcopy(sections))
        return cfg

    def add_motor_board(self, config=None, positions_mm=(0.0, 0.0), **actuator):
        """Boot a motor board from `config` (a board.json dict) with its two actuators."""
        from motor import board as motor_board
        cfg = config if config is not None else self.board_config()
        hw = self.world.add_board(emulated.EmulatedBoard(cfg["node"]))
        pins = motor_board.settings(cfg)["pins"]
        actuators = motor_board_actuators(hw, pins, positions_mm, **actuator)
        for a in actuators:
            self.world.add_device(a)
        with hw.active():
            node = motor_board.build(cfg)
        b = MotorBoard(hw, node, actuators, cfg)
        self.boards.append(b)
        return b

    @property
    def now_ms(self):
        return self.clock.now_us() // 1000

    def run(self, ms, until=None):
        """Run `ms` milliseconds, or until `until()` is true (checked every ms)."""
        for _ in range(int(ms)):
            self.world.advance_to(self.clock.now_us() + 1000)
            for b in self.boards:
                with b.hw.active():
                    b.node.poll()
            if until is not None and until():
                return True
        return False
