"""The IMU board over a real Mosquitto broker: the firmware in lockstep on the virtual clock
(umqtt.simple's stand-in talks to the broker over a TCP socket), a paho subscriber as the
host. The board's 100 Hz is its own virtual time, so the stamps are checked, not wall time."""

import json
import threading
import time

import paho.mqtt.client as mqtt

from host_emulator import sea
from host_emulator.lockstep import Lockstep


def test_100_hz_over_mosquitto_no_gap_over_30_ms(mosquitto):
    got = []
    done = threading.Event()
    host = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="imu-test-host")
    host.on_message = lambda c, u, m: got.append((m.topic, json.loads(m.payload)))
    host.on_subscribe = lambda *a: done.set()
    host.connect(mosquitto.host, mosquitto.port)
    host.subscribe(
        [
            ("stewart/imu", 0),
            ("stewart/mag", 0),
            ("stewart/imu/calibration", 0),
            ("stewart/node/imu-mq/status", 0),
        ]
    )
    host.loop_start()
    ls = Lockstep()
    try:
        assert done.wait(5), "no SUBACK from mosquitto"
        cfg = ls.imu_config(node="imu-mq")
        cfg["mqtt"] = {"host": mosquitto.host, "port": mosquitto.port}
        b = ls.add_imu_board(cfg, sea.IrregularSea(seed=7))
        assert ls.run(5000, lambda: b.state == "RUN" and b.node.link.connected)
        ls.run(3000)
        sent = b.node.samples
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and sum(t == "stewart/imu" for t, _ in got) < sent:
            time.sleep(0.05)
    finally:
        ls.close()
        host.loop_stop()
        host.disconnect()
    imu = [m for t, m in got if t == "stewart/imu"]
    assert len(imu) == sent >= 295  # every sample arrived, at 100 Hz of board time
    seq = [m["header"]["seq"] for m in imu]
    assert seq == list(range(seq[0], seq[0] + len(seq)))
    stamps = [m["header"]["stamp"] for m in imu]
    assert max(b - a for a, b in zip(stamps, stamps[1:])) <= 0.030
    assert sum(t == "stewart/mag" for t, _ in got) == len(imu)
    assert sum(t == "stewart/imu/calibration" for t, _ in got) >= 2
    status = [m for t, m in got if t.endswith("/status")]
    assert status[-1]["state"] == "RUN" and status[-1]["kind"] == "imu"
