# The motor board's set-up: the only place that constructs machine objects (SPEC §2 pins,
# overridden by board.json). Everything it builds is handed to the node, so tests and the
# MicroPython VM can hand the node fakes instead.
from machine import PWM, WDT, Pin

from common import config as board_config
from common.defaults import MQTT, WIFI
from common.link import Link
from motor import defaults
from motor.channel import Channel
from motor.drive import Drive
from motor.hall import HallCounter
from motor.node import MotorNode

BOARD = {
    "node": "motor1",
    "kind": "motor",
    "legs": [1, 2],
    "wifi": WIFI,
    "mqtt": MQTT,
    "pins": defaults.PINS,
    "gains": defaults.GAINS,
    "motion": defaults.MOTION,
}


def settings(raw):
    """board.json merged over the defaults, checked; ValueError names what is wrong."""
    c = board_config.merge(BOARD, raw)
    if c["kind"] != "motor":
        raise ValueError("board.json: kind %r is not a motor board" % c["kind"])
    legs = c["legs"]
    if (
        not isinstance(legs, list)
        or len(legs) != 2
        or any(not isinstance(n, int) or not 1 <= n <= 6 for n in legs)
    ):
        raise ValueError("board.json: legs must name two legs of 1..6, e.g. [1, 2]")
    g = c["gains"]
    if g["velocity_hz"] % g["position_hz"] or 1000 % g["velocity_hz"]:
        raise ValueError("board.json: velocity_hz must divide 1000 and position_hz divide it")
    return c


def build(raw):
    c = settings(raw)
    pins = c["pins"]
    m = c["motion"]
    enable = Pin(pins["enable"], Pin.OUT, value=0)  # drives off until the node says so
    channels = []
    for k in range(2):
        pwm = PWM(Pin(pins["pwm"][k]), freq=pins["pwm_hz"], duty_u16=0)
        direction = Pin(pins["dir"][k], Pin.OUT, value=0)
        hall = HallCounter(
            Pin(pins["hall"][k], Pin.IN, Pin.PULL_UP), debounce_us=m["debounce_ms"] * 1000
        )
        channels.append(Channel(c["legs"][k], hall, Drive(pwm, direction), m, c["gains"]))
    link = Link(c["mqtt"], c["wifi"], client_id=c["node"])
    wdt = WDT(timeout=m["wdt_ms"]) if m["wdt_ms"] > 0 else None
    return MotorNode(c, channels, enable, link, wdt)
