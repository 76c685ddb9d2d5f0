"""Real MQTT brokers for tests and demos, bound to 127.0.0.1 at a free port.

- `start_mosquitto(config_lines=(), port=None)`: a Mosquitto subprocess with a temporary config.
- `start_embedded(port=None)`: amqtt's broker in a background thread with its own asyncio loop.

amqtt 0.12.1 quirks seen in tests: a new client also gets the retained messages matching
other clients' subscriptions, and a will is sometimes published after a clean DISCONNECT
(a race in its session loop); Mosquitto is the reference.

Both return a `Broker` (`host`, `port`, `stop()`, context manager):

    with start_mosquitto() as broker:
        client = MQTTClient("x", broker.host, broker.port)
"""

import asyncio
import logging
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import threading
import time

from amqtt.broker import Broker as AmqttBroker  # amqtt 0.12.1 (the developer set)

from tools.rig import mosquitto as mosquitto_files

HOST = "127.0.0.1"
MOSQUITTO_PATHS = ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto")


def free_port(host=HOST):
    """A TCP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_port(host, port, timeout=5.0, alive=lambda: True):
    """Wait until host:port accepts a TCP connection; False on timeout or if `alive()` fails."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


class Broker:
    """A running broker; `stop()` ends it (idempotent)."""

    kind = "broker"

    def __init__(self, host, port):
        self.host = host
        self.port = port

    def stop(self):
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

    def __repr__(self):
        return "<%s %s:%d>" % (type(self).__name__, self.host, self.port)


# --- Mosquitto -------------------------------------------------------------------------------


def find_mosquitto():
    """Path of the mosquitto binary, or None."""
    for path in MOSQUITTO_PATHS:
        if os.access(path, os.X_OK):
            return path
    return shutil.which("mosquitto")


class MosquittoBroker(Broker):
    kind = "mosquitto"

    def __init__(self, host, port, proc, workdir):
        super().__init__(host, port)
        self.proc = proc
        self.workdir = workdir

    @property
    def log_path(self):
        return os.path.join(self.workdir, "mosquitto.log")

    def log(self):
        """What mosquitto wrote so far (for failure messages)."""
        try:
            with open(self.log_path, encoding="utf-8", errors="replace") as f:
                return f.read()
        except OSError:
            return ""

    def stop(self):
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5)
            self.proc = None
        if self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
            self.workdir = None


def start_mosquitto(config_lines=(), port=None, timeout=5.0):
    """Start Mosquitto on 127.0.0.1:`port` (a free one if None) with extra `config_lines`
    (e.g. "password_file /path", "allow_anonymous false"). Adds `allow_anonymous true` unless
    the lines set it, and `set_tcp_nodelay true`. Raises RuntimeError if mosquitto is missing
    or does not come up. Files the config names should live in `broker.workdir` or be
    readable by anyone: a root-started mosquitto keeps running as root (`user` = current)."""
    exe = find_mosquitto()
    if exe is None:
        raise RuntimeError(
            "mosquitto is not installed (looked in %s and PATH); "
            "install it, e.g. `apt-get install mosquitto`" % ", ".join(MOSQUITTO_PATHS)
        )
    port = free_port() if port is None else int(port)
    workdir = tempfile.mkdtemp(prefix="mosquitto-")
    lines = list(config_lines)
    keys = {line.split()[0] for line in lines if line.strip()}
    conf = ["listener %d %s" % (port, HOST)]
    if "allow_anonymous" not in keys:
        conf.append("allow_anonymous true")
    if "user" not in keys:
        # As root, mosquitto would switch to user "mosquitto" and then fail to read our files.
        conf.append("user %s" % pwd.getpwuid(os.geteuid()).pw_name)
    conf += [
        "set_tcp_nodelay true",
        "persistence false",
        "log_dest stderr",
        "log_type error",
        "log_type warning",
        "log_type notice",
        "log_type information",
    ]
    conf += lines
    conf_path = os.path.join(workdir, "mosquitto.conf")
    with open(conf_path, "w") as f:
        f.write("\n".join(conf) + "\n")
    log = open(os.path.join(workdir, "mosquitto.log"), "wb")
    try:
        proc = subprocess.Popen(
            [exe, "-c", conf_path], stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
        )
    finally:
        log.close()
    broker = MosquittoBroker(HOST, port, proc, workdir)
    if not wait_port(HOST, port, timeout, alive=lambda: proc.poll() is None):
        text = broker.log()
        broker.stop()
        raise RuntimeError("mosquitto did not start on %s:%d:\n%s" % (HOST, port, text))
    return broker


def mosquitto_passwd(path, user, password):
    """Create (or replace) a Mosquitto password file holding one user."""
    exe = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
    if not os.access(exe, os.X_OK):
        raise RuntimeError("mosquitto_passwd is not installed")
    subprocess.run(
        [exe, "-b", "-c", path, user, password],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        timeout=10,
    )
    return path


# --- amqtt (embedded) ------------------------------------------------------------------------


class _SnapshotDict(dict):
    """amqtt 0.12.1 iterates its subscription table across awaits while other sessions
    subscribe, and deletes from it while iterating it (broker.py: _handle_client_session,
    _del_all_subscriptions, broadcasting): "RuntimeError: dictionary changed size during
    iteration", the session dropped. Iterating a snapshot is what that code means."""

    def __iter__(self):
        return iter(list(dict.keys(self)))

    def keys(self):
        return list(dict.keys(self))

    def items(self):
        return list(dict.items(self))

    def values(self):
        return list(dict.values(self))


class _ProbeFilter(logging.Filter):
    """amqtt 0.12.1 logs a TCP connection that closes before its first byte (a port probe:
    `socket.create_connection(...).close()`, as the demo's reachability check does) as an
    error and a warning: "No data from (client @=...) : No data to decode MQTT packet fixed
    header" and "Failed to initialize client session: No data to decode ...". Nothing went
    wrong there (MQTT starts with the client's CONNECT; no byte, no session), so exactly
    those two records are dropped; every other record, a malformed first packet included,
    still shows."""

    NO_DATA = "No data to decode MQTT packet fixed header"

    def filter(self, record):
        text = record.getMessage()
        return not (
            self.NO_DATA in text
            and (
                text.startswith("No data from ")
                or text.startswith("Failed to initialize client session: ")
            )
        )


_probe_filter = _ProbeFilter()


class EmbeddedBroker(Broker):
    kind = "amqtt"

    def __init__(self, host, port):
        super().__init__(host, port)
        self._loop = None
        self._thread = None
        self._broker = None
        self._done = None

    def _start(self, timeout):
        ready = threading.Event()
        error = []

        def run():
            loop = asyncio.new_event_loop()
            self._loop = loop
            asyncio.set_event_loop(loop)
            try:
                loop.run_until_complete(self._serve(ready))
            except BaseException as e:  # report start-up failures to the caller
                error.append(e)
                ready.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=run, name="amqtt-%d" % self.port, daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise RuntimeError("amqtt broker did not start on %s:%d" % (self.host, self.port))
        if error:
            raise RuntimeError("amqtt broker failed to start: %r" % (error[0],)) from error[0]

    async def _serve(self, ready):
        config = {
            "listeners": {"default": {"type": "tcp", "bind": "%s:%d" % (self.host, self.port)}},
            # Only anonymous auth: no $SYS, no packet logging, no files, no network.
            "plugins": {
                "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}
            },
        }
        self._broker = AmqttBroker(config)
        logging.getLogger("amqtt.broker").addFilter(_probe_filter)  # once: filters are a set
        self._broker._subscriptions = _SnapshotDict()  # see _SnapshotDict
        self._done = asyncio.Event()
        await self._broker.start()
        ready.set()
        await self._done.wait()
        await self._broker.shutdown()
        # amqtt leaves per-client tasks behind; end them here, not at loop.close().
        rest = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in rest:
            t.cancel()
        await asyncio.gather(*rest, return_exceptions=True)

    def stop(self):
        if self._thread is None:
            return
        loop, done = self._loop, self._done
        if loop is not None and done is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(done.set)
            except RuntimeError:
                pass  # loop already closed
        self._thread.join(timeout=10)
        self._thread = None


def start_embedded(port=None, timeout=5.0):
    """Start amqtt's broker on 127.0.0.1:`port` (a free one if None) in a daemon thread."""
    broker = EmbeddedBroker(HOST, free_port() if port is None else int(port))
    try:
        broker._start(timeout)
    except BaseException:
        broker.stop()
        raise
    return broker  # start() returned: the listening socket is open (no probe: amqtt logs it)


def start_site_broker(site, workdir):
    """Mosquitto on 127.0.0.1 at a free port with a site's password file, ACL and
    mosquitto/stewart.conf (tools.rig.mosquitto.write); for tests and trials."""
    conf = mosquitto_files.write(site, workdir)
    lines = [
        ln
        for ln in conf.read_text().splitlines()
        if ln.strip() and not ln.startswith("#") and not ln.startswith("listener")
    ]
    return start_mosquitto(lines)
