"""Lockstep mode: several boards in one process on the virtual clock, deterministic and
faster than real time, talking over an in-process bus with MQTT's semantics.

Every millisecond of virtual time the world moves (actuators, hall edges, IRQs), then each
board's node polls once, as its main loop would. The firmware is the very same code that
main.py runs; only the loop around it is the harness's. A board whose watchdog bites is reset
(its pins released, host_emulator.board) and stays down: lockstep does not reboot it.

A board's board.json may have a "wifi" section (`board_config(wifi={"ssid": "x"})`, or
`Lockstep(wifi=...)` for every board it configures): its firmware then brings the emulated
WLAN up (host_emulator.network) and its radio's power save holds what the bus sends it
(modem sleep, docs/WIFI.md). An IMU board on a real broker (its board.json's mqtt.host not
the bus) is not quiet in a gap (imu.stale_ms 0, unless set): the broker's round trip is wall
time, not the board's.
"""

import copy
import pathlib
import sys
import tempfile

from host_emulator import board as emulated
from host_emulator import bus as message_bus
from host_emulator import clock, runtime
from host_emulator.actuator import motor_board_actuators
from host_emulator.bno055 import BNO055
from host_emulator.sea import SineSea

FIRMWARE = pathlib.Path(__file__).resolve().parent.parent / "firmware"
BUS_HOST = "lockstep.bus"
BUS_PORT = 1883


class Board:
    """An emulated board in lockstep: its hardware, its node (the firmware's object) and its
    board.json."""

    wake_us = 0  # when its main loop's sleep ends (Lockstep(sleep=True))

    def __init__(self, hw, node, config):
        self.hw = hw
        self.node = node
        self.config = config

    @property
    def state(self):
        return self.node.state_name()


class MotorBoard(Board):
    """A motor board and its two actuators."""

    def __init__(self, hw, node, actuators, config):
        Board.__init__(self, hw, node, config)
        self.actuators = actuators

    def counts(self):
        return [ch.count for ch in self.node.channels]


class ImuBoard(Board):
    """The IMU board and its BNO055 model."""

    def __init__(self, hw, node, chip, config):
        Board.__init__(self, hw, node, config)
        self.chip = chip


class _NoBroker:
    """The host's client while the broker is gone: what it sends is lost."""

    def publish(self, *args, **kwargs):
        pass

    def subscribe(self, *args, **kwargs):
        pass


class Lockstep:
    def __init__(self, step_us=500, ticks_offset_ms=0, sleep=False, wifi=None):
        """sleep=True: a board polls again only when the sleep its poll() asked for is over,
        as main.py's `time.sleep_ms(node.poll())` (faster; messages wait for the next poll
        as on the board); False: every board polls every millisecond. wifi: the "wifi"
        section of every board.json board_config() and imu_config() make (None: none)."""
        self.sleep = sleep
        self.wifi = wifi
        self.clock = clock.VirtualClock()
        self.world = runtime.install(self.clock, step_us, ticks_offset_ms)
        if str(FIRMWARE) not in sys.path:
            sys.path.insert(0, str(FIRMWARE))
        self.bus = message_bus.Bus("lockstep")
        message_bus.register(BUS_HOST, BUS_PORT, self.bus)
        self.boards = []
        self.host = self.bus.host_client("host")
        self.hooks = []  # hook(now_us), each step after the world moved, before the boards poll
        self._flash = None

    def broker_gone(self):
        """The broker stops (every board's connection drops); the host's client, its broker
        gone, loses what it sends until broker_back()."""
        self.bus.stop()
        self.host = _NoBroker()

    def broker_back(self, subscriptions):
        """The broker runs again; the host reconnects and subscribes ((topic, callback)
        pairs)."""
        self.bus.start()
        self.host = self.bus.host_client("host")
        for topic, callback in subscriptions:
            self.host.subscribe(topic, callback)

    def close(self):
        message_bus.unregister(BUS_HOST, BUS_PORT)
        if self._flash is not None:
            self._flash.cleanup()

    def flash_path(self, name):
        """A file in this run's scratch "flash" (the boards share the process' cwd)."""
        if self._flash is None:
            self._flash = tempfile.TemporaryDirectory(prefix="lockstep-flash-")
        return str(pathlib.Path(self._flash.name) / name)

    def board_config(self, node="motor1", legs=(1, 2), **sections):
        """A motor board's board.json; its learned speeds go to this run's scratch flash."""
        cfg = {
            "node": node,
            "kind": "motor",
            "legs": list(legs),
            "mqtt": {"host": BUS_HOST, "port": BUS_PORT},
        }
        if self.wifi is not None:
            cfg["wifi"] = dict(self.wifi)
        cfg.update(copy.deepcopy(sections))
        motion = cfg.setdefault("motion", {})
        motion.setdefault("learned_file", self.flash_path(node + "-learned.json"))
        return cfg

    def add_motor_board(self, config=None, positions_mm=(0.0, 0.0), **actuator):
        """Boot a motor board from `config` (a board.json dict) with its two actuators
        (`actuator`: Actuator keywords for both, or params=[dict, dict] one each)."""
        from motor import board as motor_board

        cfg = config if config is not None else self.board_config()
        motion = cfg.setdefault("motion", {})
        motion.setdefault("learned_file", self.flash_path(cfg["node"] + "-learned.json"))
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

    def imu_config(self, node="imu", **sections):
        cfg = {"node": node, "kind": "imu", "mqtt": {"host": BUS_HOST, "port": BUS_PORT}}
        if self.wifi is not None:
            cfg["wifi"] = dict(self.wifi)
        cfg.update(copy.deepcopy(sections))
        imu = cfg.setdefault("imu", {})
        imu.setdefault("offsets_file", self.flash_path(node + "-calibration.json"))
        return cfg

    def add_imu_board(self, config=None, motion=None, **chip):
        """Boot an IMU board from `config` (a board.json dict) on a BNO055 model moved by
        `motion` (a host_emulator.sea source; default the sine sea); `chip`: BNO055 options."""
        from imu import board as imu_board

        cfg = config if config is not None else self.imu_config()
        if cfg.get("mqtt", {}).get("host") != BUS_HOST and "stale_ms" not in cfg.get("imu", {}):
            # a real broker answers in wall time while the virtual clock runs ahead: every
            # PINGREQ would look unanswered and the board quiet (docs/WIFI.md)
            cfg = copy.deepcopy(cfg)
            cfg.setdefault("imu", {})["stale_ms"] = 0
        pins = imu_board.settings(cfg)["pins"]
        hw = self.world.add_board(emulated.EmulatedBoard(cfg["node"]))
        model = BNO055(motion if motion is not None else SineSea(), **chip)
        hw.i2c_bus(pins["scl"], pins["sda"]).attach(pins["address"], model)
        with hw.active():
            node = imu_board.build(cfg)
        b = ImuBoard(hw, node, model, cfg)
        self.boards.append(b)
        return b

    def reboot(self, board):
        """A reset (machine.reset(), a watchdog bite): the board's hardware as a reset leaves
        it (pins floating: the drives' enable falls), then its firmware boots again from its
        board.json; its devices stay where they are, its session is taken over on connect."""
        if isinstance(board, MotorBoard):
            from motor import board as kind
        else:
            from imu import board as kind
        board.hw.hard_reset()
        with board.hw.active():
            board.node = kind.build(board.config)
        board.wake_us = 0

    @property
    def now_ms(self):
        return self.clock.now_us() // 1000

    def run(self, ms, until=None):
        """Run `ms` milliseconds, or until `until()` is true (checked after every step). A
        board's poll may take virtual time of its own (an I2C transfer): the end is a time,
        not a number of steps.

        Each step is a millisecond; with sleep=True, a step goes on to the next moment
        something is due (a board's main loop wakes, a hook's `next_us()`), in whole
        milliseconds: the world still moves in its own step_us, edges and IRQs at their
        times. A hook without `next_us` is run every millisecond."""
        now_us = self.clock.now_us
        advance_to = self.world.advance_to
        boards = self.boards
        sleep = self.sleep
        make_active = emulated.make_active
        end = now_us() + int(ms) * 1000
        hooks = self.hooks
        jump = sleep and all(hasattr(h, "next_us") for h in hooks)
        while now_us() < end:
            now = now_us()
            t = now + 1000
            if jump:
                due = end
                for b in boards:
                    if b.wake_us < due:
                        due = b.wake_us
                for h in hooks:
                    n = h.next_us()
                    if n is not None and n < due:
                        due = n
                if due > t:  # whole milliseconds, as the boards' sleep_ms
                    t = now + (due - now + 999) // 1000 * 1000
            advance_to(t if t < end else end)
            now = now_us()
            for hook in hooks:
                hook(now)
            for b in boards:
                if sleep and now < b.wake_us or b.hw.reset_cause is not None:
                    continue  # (a board its watchdog reset stays down: no reboot here)
                prev = make_active(b.hw)  # (b.hw.active() without its object)
                try:
                    wait_ms = b.node.poll()
                except emulated.BoardReset:
                    continue  # it was reset inside its poll (its watchdog bit a native call)
                finally:
                    make_active(prev)
                b.wake_us = now + (wait_ms if wait_ms and wait_ms > 0 else 0) * 1000
            if until is not None and until():
                return True
        return False
