"""Bring-up and safety commands over the rig's broker, through the contract's topics (SPEC §9.2):

    stewart stop                       every board to standstill (stewart/cmd), confirmed
    stewart cmd NODE|all home|idle|drive|stop|tune|reset|calibrate [--duty N]
    stewart jog LEG PULSES             one leg by PULSES, only from a homed board in IDLE
    stewart calibrate imu              live CALIB_STAT until 3/3/3/3, then store the offsets

They log in as the site's controller user (password from the secrets file) and wait, bounded,
for the boards' answer: a status that shows the command took effect, or the reason on the
board's error topic.
"""

import json
import sys
import threading
import time
import uuid

import paho.mqtt.client as mqtt

MOTOR_COMMANDS = ("home", "idle", "drive", "stop", "tune", "reset")
IMU_COMMANDS = ("calibrate", "reset")
JOG_PERIOD_S = 0.1  # set points while jogging: well inside the boards' link_timeout (300 ms)
ARRIVED_PULSES = 1.0


class BringupError(Exception):
    """A bring-up command could not do its job; the message says why and what to do."""


class RigLink:
    """The controller user's MQTT session (paho-mqtt 2.x): the latest message per topic, the
    boards' errors as they come, and bounded waits on them."""

    def __init__(self, site, secrets_hint=True, client_id=None):
        self.site = site
        self.prefix = site.prefix
        self.latest = {}  # topic -> (time, decoded payload, live: not a retained copy)
        self.errors = []  # (time, node, payload)
        self.cond = threading.Condition()
        self._connack = None
        self._subscribed = False
        self.client = None
        self.client_id = client_id or "stewart-cli-" + uuid.uuid4().hex[:8]

    def connect(self, timeout=5.0):
        host, port = self.site.broker["host"], self.site.broker["port"]
        user = self.site.controller_user
        password = self.site.mqtt_password(user)
        c = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2, client_id=self.client_id, protocol=mqtt.MQTTv311
        )
        c.username_pw_set(user, password)
        c.on_connect = self._on_connect
        c.on_subscribe = self._on_subscribe
        c.on_message = self._on_message
        try:
            c.connect(host, port, keepalive=10)
        except OSError as e:
            why = (
                "cannot reach the broker at %s:%d (%s): is Mosquitto running there "
                "(broker.host in %s)?" % (host, port, e, self.site.path)
            )
            raise BringupError(why) from e
        c.loop_start()
        self.client = c
        with self.cond:
            self.cond.wait_for(
                lambda: (
                    self._connack is not None and (self._connack.is_failure or self._subscribed)
                ),
                timeout,
            )
        if self._connack is None or not (self._connack.is_failure or self._subscribed):
            self.close()
            raise BringupError(
                "no answer from the broker at %s:%d within %.0f s" % (host, port, timeout)
            )
        if self._connack.is_failure:
            self.close()
            raise BringupError(
                "the broker at %s:%d refused user %r: %s; check its password "
                "in %s and the broker's password file (stewart site mosquitto)"
                % (host, port, user, self._connack, self.site.secrets_path)
            )
        return self

    def imu_topic(self, node, part):
        """<prefix>/<the IMU board's topic>/<part> (a top IMU's are its own; site.py)."""
        return "%s/%s/%s" % (self.prefix, self.site.imu_topics(self.site.board(node))[0], part)

    def _on_subscribe(self, client, userdata, mid, reason_codes, properties):
        with self.cond:
            self._subscribed = True  # from here on a board's new message reaches us live
            self.cond.notify_all()

    def _on_connect(self, client, userdata, flags, reason_code, properties):
        with self.cond:
            self._connack = reason_code
            self.cond.notify_all()
        if not reason_code.is_failure:
            client.subscribe(
                [
                    (self.prefix + "/node/+/status", 1),
                    (self.prefix + "/node/+/error", 1),
                    (self.prefix + "/+/P_Controller_State", 0),
                ]
                + [
                    (self.imu_topic(b.node, part), qos)
                    for b in self.site.boards
                    if b.kind == "imu"
                    for part, qos in (("calibration", 0), ("offsets", 1))
                ]
            )

    def _on_message(self, client, userdata, msg):
        try:
            body = json.loads(msg.payload)
        except ValueError:
            body = msg.payload.decode("utf-8", "replace")
        now = time.monotonic()
        with self.cond:
            self.latest[msg.topic] = (now, body, not msg.retain)
            if msg.topic.endswith("/error"):
                self.errors.append((now, msg.topic.split("/")[-2], body))
            self.cond.notify_all()

    def close(self):
        if self.client is not None:
            self.client.disconnect()
            self.client.loop_stop()
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- reading -----------------------------------------------------------------------------
    def body(self, topic):
        with self.cond:
            got = self.latest.get(topic)
        return got[1] if got else None

    def status(self, node):
        s = self.body("%s/node/%s/status" % (self.prefix, node))
        return s if isinstance(s, dict) else {}

    def since(self, topic, t):
        """The message on `topic` published live after monotonic time `t` (not the broker's
        retained copy of an older one), or None."""
        with self.cond:
            got = self.latest.get(topic)
        return got[1] if got and got[0] > t and got[2] else None

    def error_since(self, node, t):
        with self.cond:
            for when, n, body in self.errors:
                if n == node and when > t:
                    return body
        return None

    def wait(self, predicate, timeout):
        """Wait until predicate() is true (checked on every message); its last value."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                value = predicate()
                left = deadline - time.monotonic()
                if value or left <= 0:
                    return value
                self.cond.wait(min(left, 0.1))

    def settle(self, seconds=0.3):
        """Give the broker time to deliver the retained statuses."""
        time.sleep(seconds)

    # -- writing -----------------------------------------------------------------------------
    def publish(self, topic, body, qos=1):
        info = self.client.publish(topic, json.dumps(body), qos=qos)
        info.wait_for_publish(5)

    def cmd(self, name, node=None, **extra):
        topic = "%s/cmd" % self.prefix if node is None else "%s/node/%s/cmd" % (self.prefix, node)
        self.publish(topic, dict(extra, cmd=name))


def _error_text(body):
    if isinstance(body, dict):
        return body.get("reason") or body.get("error") or json.dumps(body)
    return str(body)


def _state_line(node, s):
    if not s:
        return "%s: no status (never connected to this broker?)" % node
    if s.get("online") is False:
        return "%s: offline" % node
    bits = [s.get("state", "?")]
    if s.get("homed") is not None:
        bits.append("homed" if s["homed"] else "not homed")
    if s.get("halted"):
        bits.append("halted: %s" % s["halted"])
    if s.get("fault"):
        bits.append("fault: %s" % s["fault"])
    if s.get("version"):
        bits.append("version %s" % s["version"])
    return "%s: %s" % (node, ", ".join(bits))


# --- stop -----------------------------------------------------------------------------------


def stop(link, out=print, timeout=2.0):
    """{"cmd": "stop"} to every board at once (stewart/cmd), then each motor board's status
    until it shows standstill. Returns the motor boards that did not confirm."""
    t0 = time.monotonic()
    link.cmd("stop")
    motors = [b.node for b in link.site.motor_boards()]

    def still(node):
        # halted "stop" (IDLE, DRIVE, TUNE stopped, now or by an earlier stop), ERROR (drives
        # disabled), or START answering this stop (homing ended: no "halted" there).
        s = link.status(node)
        fresh = link.since("%s/node/%s/status" % (link.prefix, node), t0) is not None
        return s.get("online") is not False and (
            s.get("state") == "ERROR"
            or s.get("halted") == "stop"
            or (fresh and s.get("state") == "START")
        )

    link.wait(lambda: all(still(n) for n in motors), timeout)
    missing = [n for n in motors if not still(n)]
    for n in motors:
        out(("stopped   " if n not in missing else "NO ANSWER ") + _state_line(n, link.status(n)))
    return missing


# --- cmd ------------------------------------------------------------------------------------


def command(link, node, name, extra, out=print, timeout=3.0):
    """One command to one board (or all): waits for its status to change or its refusal.
    Returns 0 done, 1 refused or no answer."""
    nodes = [b.node for b in link.site.select([] if node == "all" else [node])]
    kinds = {b.node: b.kind for b in link.site.boards}
    for n in nodes:
        allowed = MOTOR_COMMANDS if kinds[n] == "motor" else IMU_COMMANDS
        if name not in allowed and node != "all":
            raise BringupError(
                "%s is a%s %s board: its commands are %s"
                % (n, "n" if kinds[n] == "imu" else "", kinds[n], ", ".join(allowed))
            )
    link.settle()
    before = {n: dict(link.status(n)) for n in nodes}
    t0 = time.monotonic()
    link.cmd(name, None if node == "all" else node, **extra)

    def answered(n):
        if link.error_since(n, t0) is not None:
            return True
        fresh = link.since("%s/node/%s/status" % (link.prefix, n), t0)
        if name == "calibrate" and link.since(link.imu_topic(n, "offsets"), t0):
            return True  # the answer to calibrate is its offsets (the status may not change)
        return fresh is not None and fresh != before[n]

    targets = [
        n for n in nodes if name in (MOTOR_COMMANDS if kinds[n] == "motor" else IMU_COMMANDS)
    ]
    link.wait(lambda: all(answered(n) for n in targets), timeout)
    rc = 0
    for n in targets:
        err = link.error_since(n, t0)
        if err is not None:
            out("%s refused %s: %s" % (n, name, _error_text(err)))
            rc = 1
        elif not answered(n):
            out(
                "%s: no answer to %s within %.0f s (%s)"
                % (n, name, timeout, _state_line(n, link.status(n)))
            )
            rc = 1
        else:
            out("%s %s: %s" % (n, name, _state_line(n, link.status(n))))
    return rc


# --- jog ------------------------------------------------------------------------------------


def jog(link, leg, pulses, hold=None, out=print, timeout=30.0):
    """Move one leg by `pulses` from where it stands (SPEC §9.2 P_Controller_Setting
    set_point), only from a homed board in IDLE; hold it there for `hold` seconds (None: until
    Enter), then back to IDLE (both legs park). Returns 0, or 1 when the leg did not arrive."""
    board = link.site.leg_board(leg)
    node = board.node
    motion = link.site.motion(node)
    link.wait(lambda: link.status(node), 1.0)
    s = link.status(node)
    if s.get("online") is False or not s:
        raise BringupError(
            "%s (leg %d) is not online: check it with `stewart monitor %s`" % (node, leg, node)
        )
    if s.get("state") != "IDLE" or not s.get("homed") or s.get("halted"):
        raise BringupError(
            "jog needs %s homed and in IDLE; it is %s. Home it first: "
            "`stewart cmd %s home`, then `stewart cmd %s idle`"
            % (node, _state_line(node, s).split(": ", 1)[1], node, node)
        )
    state_topic = "%s/M%d/P_Controller_State" % (link.prefix, leg)
    p = link.wait(lambda: link.body(state_topic), 2.0)
    if not isinstance(p, dict) or "process_value" not in p:
        raise BringupError("no %s from %s: is it publishing?" % (state_topic, node))
    start = float(p["process_value"])
    target = round(start + pulses)
    lo, hi = motion["soft_min"], motion["soft_max"]
    if not lo <= target <= hi:
        raise BringupError(
            "leg %d at %.0f pulses + %d = %d is outside its soft range %d..%d "
            "pulses" % (leg, start, pulses, target, lo, hi)
        )
    t0 = time.monotonic()
    link.cmd("drive", node)
    if (
        not link.wait(
            lambda: link.status(node).get("state") == "DRIVE" or link.error_since(node, t0), 3.0
        )
        or link.status(node).get("state") != "DRIVE"
    ):
        err = link.error_since(node, t0)
        raise BringupError(
            "%s did not enter DRIVE: %s" % (node, _error_text(err) if err else "no answer")
        )
    setting = "%s/M%d/P_Controller_Setting" % (link.prefix, leg)
    mm = motion["v_max_mm_s"]
    out("leg %d (%s): %.0f -> %d pulses" % (leg, node, start, target))
    rc = 0
    try:
        deadline = time.monotonic() + timeout
        while True:
            link.publish(setting, {"set_point": target}, qos=0)
            err = link.error_since(node, t0)
            if err is not None:
                raise BringupError("%s refused the set point: %s" % (node, _error_text(err)))
            pv = (link.body(state_topic) or {}).get("process_value", start)
            if abs(float(pv) - target) <= ARRIVED_PULSES:
                out("leg %d at %.1f pulses (target %d)" % (leg, float(pv), target))
                break
            if time.monotonic() > deadline:
                out(
                    "leg %d did not arrive within %.0f s: at %.1f pulses (target %d, v_max "
                    "%.1f mm/s)" % (leg, timeout, float(pv), target, mm)
                )
                rc = 1
                break
            time.sleep(JOG_PERIOD_S)
        if rc == 0:
            _hold(link, setting, target, hold, out)
    except BaseException:  # Ctrl-C or a refusal: standstill where it is, not back to park
        link.cmd("stop", node)
        out("%s stopped where it stands (back to park: stewart cmd %s idle)" % (node, node))
        raise
    link.cmd("idle", node)  # both legs back to park, IDLE
    link.wait(lambda: link.status(node).get("state") == "IDLE", 3.0)
    out(
        "%s back to IDLE (park %d pulses): %s"
        % (node, motion["park"], _state_line(node, link.status(node)))
    )
    return rc


def _hold(link, setting, target, hold, out):
    """Keep the set point alive while the operator measures: `hold` s, or until Enter."""
    done = threading.Event()
    if hold is None:
        out("holding; press Enter to park again")
        threading.Thread(target=lambda: (sys.stdin.readline(), done.set()), daemon=True).start()
        end = None
    else:
        end = time.monotonic() + hold
    while not done.is_set() and (end is None or time.monotonic() < end):
        link.publish(setting, {"set_point": target}, qos=0)
        done.wait(JOG_PERIOD_S)


# --- calibrate ------------------------------------------------------------------------------


def calibrate_imu(link, node=None, force=False, out=print, timeout=600.0, live=None):
    """Show CALIB_STAT (stewart/imu/calibration) until 3/3/3/3 (or at once with `force`), then
    {"cmd": "calibrate"}: the board reads the offsets and stores them. Returns 0 stored, 1 not."""
    imus = [b.node for b in link.site.boards if b.kind == "imu"]
    if not imus:
        raise BringupError("%s has no IMU board" % link.site.path)
    node = node or imus[0]
    topic = link.imu_topic(node, "calibration")
    live = sys.stdout.isatty() if live is None else live
    deadline = time.monotonic() + timeout
    last = None
    out(
        "CALIB_STAT of %s (3 each): gyro: hold it still; accel: still on each of 6 faces; "
        "mag: figure-eights" % node
    )
    while not force:
        c = link.wait(lambda: link.body(topic), min(1.0, max(0.0, deadline - time.monotonic())))
        if isinstance(c, dict):
            levels = tuple(c.get(k) for k in ("sys", "gyro", "accel", "mag"))
            if levels != last:
                text = "sys %s gyro %s accel %s mag %s" % levels
                if live:
                    sys.stdout.write("\r" + text + "   ")
                    sys.stdout.flush()
                else:
                    out(text)
                last = levels
            if levels == (3, 3, 3, 3):
                if live:
                    sys.stdout.write("\n")
                break
        if time.monotonic() >= deadline:
            if live:
                sys.stdout.write("\n")
            out(
                "not calibrated within %.0f s (last: %s); nothing stored"
                % (
                    timeout,
                    "sys %s gyro %s accel %s mag %s" % last
                    if last
                    else "no stewart/imu/calibration at all: is the IMU board online?",
                )
            )
            return 1
        time.sleep(0.05)
    t0 = time.monotonic()
    offsets_topic = link.imu_topic(node, "offsets")
    extra = {"force": True} if force else {}
    link.cmd("calibrate", node, **extra)
    got = link.wait(lambda: link.since(offsets_topic, t0) or link.error_since(node, t0), 10.0)
    err = link.error_since(node, t0)
    if err is not None:
        out("%s refused calibrate: %s" % (node, _error_text(err)))
        return 1
    if not got:
        out("%s: no offsets on %s within 10 s" % (node, offsets_topic))
        return 1
    out(
        "offsets %s: %s"
        % (
            "stored on the board" if got.get("stored") else "read, NOT stored",
            json.dumps({k: v for k, v in got.items() if k not in ("stored",)}),
        )
    )
    return 0 if got.get("stored") else 1
