"""Host-side helpers for a board running in real time (host_emulator.run) over a real broker.

- `BoardProcess`: one emulated board as a subprocess (`python -m host_emulator.run`); its
  stdout/stderr is the board's serial console, collected line by line (and optionally echoed).
- `Host`: the host's MQTT client (paho-mqtt 2.x, CallbackAPIVersion.VERSION2, TCP_NODELAY)
  that records what the boards publish and waits for conditions on it, each wait bounded.

Used by tools/dev/demo.py and tests/test_board_realtime.py.

    with BoardProcess(board_json, start_mm=(40, 70)) as board, Host(broker) as host:
        host.wait(lambda: host.status("motor1").get("online"), 10, "board online")
        host.cmd("home")
"""

import collections
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

import paho.mqtt.client as mqtt

from tools.rig import image

REPO = pathlib.Path(__file__).resolve().parents[2]


class StepTimeout(Exception):
    """A bounded wait ran out: `what` did not happen within `timeout` seconds."""

    def __init__(self, what, timeout):
        super().__init__("%s: not within %.1f s" % (what, timeout))
        self.what = what
        self.timeout = timeout


def board_config(host, port, node="motor1", legs=(1, 2), prefix="stewart", **extra):
    """A motor board's board.json (SPEC §9.1) for a broker at host:port. The emulated access
    point (host_emulator/network.py) accepts any SSID and key unless told otherwise."""
    cfg = {
        "node": node,
        "kind": "motor",
        "legs": list(legs),
        "wifi": {"ssid": "emulated-ap", "password": "emulated"},
        "mqtt": {"host": host, "port": int(port), "prefix": prefix},
    }
    cfg.update(extra)
    return cfg


def imu_config(host, port, node="imu", prefix="stewart", **extra):
    """An IMU board's board.json (SPEC §9.1) for a broker at host:port."""
    cfg = {
        "node": node,
        "kind": "imu",
        "wifi": {"ssid": "emulated-ap", "password": "emulated"},
        "mqtt": {"host": host, "port": int(port), "prefix": prefix},
    }
    cfg.update(extra)
    return cfg


# --- the board ------------------------------------------------------------------------------

MOTOR_BOARDS = (("motor1", (1, 2)), ("motor2", (3, 4)), ("motor3", (5, 6)))


def platform_boards(host, port, **kwargs):
    """The rig's four boards, three motor boards and the IMU board, each a BoardProcess
    (`kwargs`: BoardProcess's, e.g. key, version_text) on the broker at host:port;
    {node: BoardProcess}. Closes what it started if one fails to start."""
    boards = {}
    try:
        for node, legs in MOTOR_BOARDS:
            boards[node] = BoardProcess(board_config(host, port, node=node, legs=legs), **kwargs)
        boards["imu"] = BoardProcess(imu_config(host, port), **kwargs)
    except BaseException:
        for b in boards.values():
            b.close()
        raise
    return boards


class BoardProcess:
    """`python -m host_emulator.run --kind <board.json's kind>` on a board.json (dict), in its
    own temporary directory (board.json and the flash image). `echo(line)` is called for every
    console line, from a reader thread. start_mm / v_max: a motor board's actuators."""

    def __init__(
        self,
        board_json,
        start_mm=(0.0, 0.0),
        v_max=None,
        echo=None,
        python=None,
        extra_args=(),
        key=None,
        version_text=None,
    ):
        self.board_json = board_json
        self.echo = echo
        self._lines = []
        self._lock = threading.Lock()
        self._interrupted = False
        self.workdir = pathlib.Path(tempfile.mkdtemp(prefix="board-%s-" % board_json["node"]))
        kind = board_json.get("kind", "motor")
        self.flash = self.workdir / "flash"  # key, version_text: tools.rig.image.build's
        image.build(kind, board_json, self.flash, key=key, version_text=version_text)
        args = [
            python or sys.executable,
            "-u",
            "-m",
            "host_emulator.run",
            "--kind",
            kind,
            "--flash",
            str(self.workdir / "flash"),
            "--start-mm",
            ",".join("%g" % x for x in start_mm),
        ]
        if v_max is not None:
            args += ["--v-max", "%g" % v_max]
        args += list(extra_args)
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + (
            os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else ""
        )
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            args,
            cwd=str(REPO),
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            bufsize=1,
            start_new_session=False,
        )
        self._reader = threading.Thread(target=self._read, name="board-console", daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            with self._lock:
                self._lines.append(line)
            if self.echo is not None:
                self.echo(line)

    @property
    def pid(self):
        return self.proc.pid

    def alive(self):
        return self.proc.poll() is None

    def lines(self):
        with self._lock:
            return list(self._lines)

    def console(self, last=200):
        """The console so far (its last `last` lines), for failure messages."""
        lines = self.lines()
        head = ["... (%d lines before)" % (len(lines) - last)] if len(lines) > last else []
        return "\n".join(head + lines[-last:])

    def kill(self):
        """SIGKILL: the process dies at once, its socket is closed by the OS (no DISCONNECT)."""
        if self.alive():
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def interrupt(self):
        """SIGINT once, without waiting (to stop several boards at the same time; stop()
        then waits for this one)."""
        if self.alive() and not self._interrupted:
            self._interrupted = True
            self.proc.send_signal(signal.SIGINT)

    def stop(self, timeout=5.0):
        """SIGINT (run.py ends main.py, whose `finally` turns the drives off), then SIGKILL."""
        if self.alive():
            self.interrupt()
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reader.join(timeout=2)
        return self.proc.returncode

    def close(self):
        self.stop()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- the host -------------------------------------------------------------------------------


class Host:
    """The host's MQTT client: subscribes to `<prefix>/#`, keeps the latest message of every
    topic, a bounded history, per-topic counts, and calls `listeners` (topic, body, t) for
    each message (in paho's network thread). Bodies are parsed JSON (raw bytes if not JSON);
    `t` is time.monotonic() at arrival."""

    def __init__(
        self, host, port, prefix="stewart", client_id=None, history=20000, connect_timeout=10.0
    ):
        self.prefix = prefix
        self.history = collections.deque(maxlen=history)  # (t, topic, body)
        self.latest = {}  # topic -> (t, body)
        self.counts = collections.Counter()
        self.retained = {}  # topic -> did its latest message come with the retain flag
        self.listeners = []
        self._cond = threading.Condition()
        self._connected = threading.Event()
        self._mqtt = mqtt
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id=client_id or "host-%d" % os.getpid(),
            protocol=mqtt.MQTTv311,
        )
        self.client.on_socket_open = self._on_socket_open
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self.client.connect(host, int(port), keepalive=30)
        self.client.loop_start()
        if not self._connected.wait(connect_timeout):
            self.close()
            raise StepTimeout(
                "host connected to the broker at %s:%s" % (host, port), connect_timeout
            )

    # callbacks (paho's thread)
    @staticmethod
    def _on_socket_open(client, userdata, sock):
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass  # not a TCP socket (e.g. a websocket wrapper)

    def _on_connect(self, client, userdata, flags, reason_code, properties):
        if not reason_code.is_failure:
            client.subscribe(self.prefix + "/#", qos=0)
            self._connected.set()

    def _on_message(self, client, userdata, msg):
        t = time.monotonic()
        try:
            body = json.loads(msg.payload)
        except ValueError:
            body = bytes(msg.payload)
        with self._cond:
            self.history.append((t, msg.topic, body))
            self.latest[msg.topic] = (t, body)
            self.retained[msg.topic] = bool(msg.retain)
            self.counts[msg.topic] += 1
            self._cond.notify_all()
        for f in self.listeners:
            f(msg.topic, body, t)

    # waiting
    def wait(self, predicate, timeout, what):
        """Wait until predicate() is true (checked on every message and every 50 ms);
        returns its value, or raises StepTimeout(what, timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise StepTimeout(what, timeout)
                self._cond.wait(min(left, 0.05))

    # reading
    def body(self, topic, default=None):
        with self._cond:
            entry = self.latest.get(topic)
        return default if entry is None else entry[1]

    def status(self, node):
        """The node's latest status (retained), or {}."""
        b = self.body("%s/node/%s/status" % (self.prefix, node))
        return b if isinstance(b, dict) else {}

    def p_state(self, leg):
        b = self.body("%s/M%d/P_Controller_State" % (self.prefix, leg))
        return b if isinstance(b, dict) else None

    def since(self, t, topic=None):
        """[(t, topic, body)] that arrived at or after monotonic time t (on `topic`)."""
        with self._cond:
            return [m for m in self.history if m[0] >= t and (topic is None or m[1] == topic)]

    def parked(self, legs, park=100.0, tol=3.0):
        return self.at(dict((leg, park) for leg in legs), tol)

    def at(self, targets, tol=3.0):
        """Does every leg's latest process_value lie within tol of its target {leg: pulses}?"""
        for leg, x in targets.items():
            s = self.p_state(leg)
            if s is None or abs(s["process_value"] - x) > tol:
                return False
        return True

    # sending
    def publish(self, topic, body, qos=0, retain=False):
        payload = body if isinstance(body, (bytes, str)) else json.dumps(body)
        return self.client.publish(topic, payload, qos=qos, retain=retain)

    def cmd(self, name, node=None, **extra):
        topic = ("%s/node/%s/cmd" % (self.prefix, node)) if node else self.prefix + "/cmd"
        return self.publish(topic, dict(cmd=name, **extra), qos=1)

    def setpoints(self, set_point, set_point_dot=None, stamp=None):
        body = {
            "stamp": time.time() if stamp is None else stamp,
            "set_point": [float(x) for x in set_point],
        }
        if set_point_dot is not None:
            body["set_point_dot"] = [float(x) for x in set_point_dot]
        return self.publish(self.prefix + "/setpoints", body)

    def close(self):
        try:
            self.client.disconnect()
        finally:
            self.client.loop_stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def legs_vector(values, fill=100.0):
    """[6 pulses] with {leg: value} filled in, the other legs at `fill`."""
    out = [float(fill)] * 6
    for leg, v in values.items():
        out[leg - 1] = float(v)
    return out
