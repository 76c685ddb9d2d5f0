"""The firmware over the genuine umqtt.simple (1.3.4 from the package registry, see
tests/genuine_umqtt.py) against a real Mosquitto: the boards boot in lockstep (their time is
virtual, the sockets real), connect, stream, take commands; and a PUBLISH held mid-packet
by tests/faultproxy.py does not hold their loop (the genuine check_msg() would: it blocks
after the first byte)."""

import json
import sys
import threading
import time

import paho.mqtt.client as paho
import pytest

import genuine_umqtt
from faultproxy import FaultProxy
from host_emulator import run as emulator_run
from host_emulator.lockstep import Lockstep


@pytest.fixture
def genuine():
    try:
        module = genuine_umqtt.load()
    except genuine_umqtt.Unavailable as e:
        pytest.skip(str(e))
    return module


@pytest.fixture
def lockstep(genuine):
    """A Lockstep whose boards import the genuine umqtt.simple (the firmware's modules are
    imported afresh, so common.link binds the genuine MQTTClient)."""
    ls = Lockstep()
    stand_in = sys.modules["umqtt.simple"]
    sys.modules["umqtt.simple"] = genuine
    emulator_run.forget_firmware_modules()
    try:
        yield ls
    finally:
        ls.close()
        sys.modules["umqtt.simple"] = stand_in
        emulator_run.forget_firmware_modules()


class Host:
    def __init__(self, broker, topics):
        self.got = []
        self.c = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv311)
        self.c.on_message = lambda c, u, m: self.got.append((m.topic, json.loads(m.payload)))
        ready = threading.Event()
        self.c.on_subscribe = lambda *a: ready.set()
        self.c.connect(broker.host, broker.port)
        self.c.loop_start()
        self.c.subscribe([(t, 0) for t in topics])
        assert ready.wait(5), "no SUBACK"

    def on(self, topic):
        return [m for t, m in self.got if t == topic]

    def publish(self, topic, body):
        self.c.publish(topic, json.dumps(body), qos=1).wait_for_publish(5)

    def close(self):
        self.c.loop_stop()
        self.c.disconnect()


def wait(pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not pred():
        time.sleep(0.02)
    return pred()


def test_the_boards_boot_stream_and_take_commands_over_the_genuine_client(
    lockstep, mosquitto, genuine
):
    host = Host(mosquitto, ["stewart/imu", "stewart/node/+/status", "stewart/node/+/error"])
    try:
        mqtt = {"host": mosquitto.host, "port": mosquitto.port}
        imu = lockstep.add_imu_board(lockstep.imu_config(node="imu-genuine", mqtt=mqtt))
        motor = lockstep.add_motor_board(lockstep.board_config(node="motor-genuine", mqtt=mqtt))
        assert lockstep.run(
            5000,
            lambda: imu.state == "RUN" and imu.node.link.connected and motor.node.link.connected,
        )
        assert isinstance(motor.node.link.client, genuine.MQTTClient)
        lockstep.run(1000)
        assert wait(lambda: len(host.on("stewart/imu")) >= imu.node.samples > 50)
        host.publish("stewart/node/motor-genuine/cmd", {"cmd": "drive"})  # refused: not homed
        assert lockstep.run(
            5000, lambda: wait(lambda: host.on("stewart/node/motor-genuine/error"), 0.01)
        )
        err = host.on("stewart/node/motor-genuine/error")[-1]
        assert "drive refused" in err["error"]
        status = host.on("stewart/node/motor-genuine/status")
        assert status and status[-1]["online"] and status[-1]["state"] == "START"
    finally:
        host.close()


def test_a_publish_held_mid_packet_does_not_hold_the_loop_over_the_genuine_client(
    lockstep, mosquitto
):
    proxy = FaultProxy(mosquitto.host, mosquitto.port)
    host = Host(mosquitto, ["stewart/node/+/status"])
    try:
        cfg = lockstep.board_config(
            node="motor-held", mqtt={"host": proxy.host, "port": proxy.port}
        )
        motor = lockstep.add_motor_board(cfg)
        assert lockstep.run(5000, lambda: motor.node.link.connected)
        assert wait(lambda: host.on("stewart/node/motor-held/status"))
        proxy.down.hold_after(3)
        host.publish("stewart/node/motor-held/cmd", {"cmd": "stop"})
        assert wait(lambda: proxy.down.hold == 0)  # 3 bytes of the PUBLISH are through
        release = threading.Timer(5.0, proxy.down.release)  # so a blocked loop would end
        release.start()
        ticks = motor.node._uptime.ms
        lockstep.run(300)
        held = proxy.down.hold is not None
        release.cancel()
        assert held, "the loop waited for the rest of the packet"
        assert motor.node._uptime.ms - ticks >= 290  # and ran its control ticks meanwhile
        proxy.down.release()
    finally:
        host.close()
        proxy.close()
