# The IMU board's set-up: the only place that constructs machine objects (SPEC §2, §4;
# board.json's "pins" and "imu" over imu/defaults.py). The node gets the chip, the link and
# the offsets file handed in, so tests and the MicroPython VM can hand it fakes.
from machine import I2C, WDT, Pin, SoftI2C

from common import config as board_config
from common.defaults import MQTT, WIFI
from common.link import Link
from imu import defaults
from imu.bno055 import BNO055, MODES, axis_map, pack_offsets
from imu.node import ImuNode
from imu.offsets_file import OffsetsFile

BOARD = {
    "node": "imu",
    "kind": "imu",
    "wifi": WIFI,
    "mqtt": MQTT,
    "pins": defaults.PINS,
    "gains": {},
    "imu": defaults.IMU,
}


def settings(raw):
    """board.json merged over the defaults, checked; ValueError names what is wrong."""
    c = board_config.merge(BOARD, raw)
    if c["kind"] != "imu":
        raise ValueError("board.json: kind %r is not an IMU board" % c["kind"])
    m = c["imu"]
    if m["mode"] not in MODES:
        raise ValueError(
            "board.json: imu.mode %r is not a mode the board runs (%s)"
            % (m["mode"], ", ".join(sorted(MODES)))
        )
    try:
        axis_map(m["placement"])
        pack_offsets(m["offsets"])
    except ValueError as e:
        raise ValueError("board.json: imu: %s" % e)
    rate = m["rate_hz"]
    if not isinstance(rate, int) or rate < 1 or 1000 % rate:
        raise ValueError("board.json: imu.rate_hz must divide 1000 (100, 50, ...)")
    if not isinstance(m["mag_every"], int) or m["mag_every"] < 1:
        raise ValueError("board.json: imu.mag_every must be 1 or more")
    for key in ("topic", "mag_topic"):
        t = m[key]
        if not t or "#" in t or "+" in t or t[0] == "/" or t[-1] == "/":
            raise ValueError("board.json: imu.%s %r is not an MQTT topic level path" % (key, t))
    if c["pins"]["i2c"] not in (0, 1, "soft"):
        raise ValueError('board.json: pins.i2c must be 0 or 1 (hardware) or "soft"')
    return c


def build(raw):
    c = settings(raw)
    p = c["pins"]
    scl = Pin(p["scl"])
    sda = Pin(p["sda"])
    if p["i2c"] == "soft":
        i2c = SoftI2C(scl, sda, freq=p["freq"], timeout=p["timeout_us"])
    else:
        # ports/esp32/machine_i2c.c takes timeout= (µs); the generic stubs do not list it
        i2c = I2C(
            p["i2c"],
            scl=scl,
            sda=sda,
            freq=p["freq"],  # pyright: ignore[reportCallIssue]
            timeout=p["timeout_us"],
        )
    chip = BNO055(i2c, p["address"], c["imu"]["retries"])
    link = Link(c["mqtt"], c["wifi"], client_id=c["node"])
    wdt = WDT(timeout=c["imu"]["wdt_ms"]) if c["imu"]["wdt_ms"] > 0 else None
    return ImuNode(c, chip, link, OffsetsFile(c["imu"]["offsets_file"]), wdt)
