"""The controller's link: a PlatformController over paho-mqtt, with its poll loop."""

import json
import socket
import sys
import threading
import time

import paho.mqtt.client as mqtt

from tools.rig.controller.states import State


class _Direct:
    """No relay: every message is handed on at once."""

    def __call__(self, fn, *args):
        return fn(*args)

    def pump(self):
        pass

    def flush(self):
        pass


def run_with_paho(
    make_controller,
    host,
    port,
    user=None,
    password=None,
    prefix="stewart",
    now=None,
    relay=None,
    on_poll=None,
    stats=None,
    out=None,
    auth=None,
):
    """Run a PlatformController over paho-mqtt until it is done; returns its exit code (0
    stopped, 1 aborted or no broker, 130 Ctrl-C after sending stop).

    make_controller(publish, now) -> the controller (publish(topic, payload, retain=False);
    now() -> s: `now`, default time.monotonic() since the start). relay: every message the
    controller receives and every one it sends goes through relay(fn, *args) (default: fn(*args)
    at once); relay.pump() is called at every poll and relay.flush() at the end (developer
    tooling injects an emulated WiFi hop here: tools/dev/hop.py). on_poll(ctl): called after
    each poll (under the lock), may call ctl.abort(). stats: a dict, kept up to date with "received"
    and "sent" message counts. out(line): where the connection problems go (stderr). auth:
    where the credentials came from, named when the broker refuses them."""
    out = out or (lambda line: print(line, file=sys.stderr, flush=True))
    if now is None:
        t0 = time.monotonic()
        now = lambda: time.monotonic() - t0  # noqa: E731
    stats = {} if stats is None else stats
    stats.setdefault("received", 0)
    stats.setdefault("sent", 0)
    lock = threading.RLock()
    # a relay holds messages: pump it often
    pause = 0.005 if relay is None else 0.001
    relay = relay or _Direct()
    client = mqtt.Client(
        mqtt.CallbackAPIVersion.VERSION2,
        client_id="controller-%d" % (time.time_ns() % 1000000),
        protocol=mqtt.MQTTv311,
    )
    if user:
        client.username_pw_set(user, password)
    client.will_set(
        prefix + "/controller/status",
        json.dumps({"state": "OFFLINE", "reason": "controller connection lost"}),
        retain=True,
    )

    def send(topic, payload, retain):
        client.publish(topic, payload, qos=1 if "/cmd" in topic else 0, retain=retain)
        stats["sent"] += 1

    def publish(topic, payload, retain=False):
        relay(send, topic, payload, retain)

    ctl = make_controller(publish, now)
    connected = threading.Event()
    refused = []  # the broker's answer, when it refused us

    def on_socket_open(c, userdata, sock):
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass

    def on_connect(c, userdata, flags, reason_code, properties):
        if reason_code.is_failure:
            if not refused:  # paho retries: say it once, then give up
                refused.append(reason_code)
                out(
                    "controller: the broker at %s:%d refused the connection: %s%s"
                    % (
                        host,
                        port,
                        reason_code,
                        " (%s)" % auth if auth else " (no user given: --site or --user)",
                    )
                )
                c.disconnect()
                connected.set()
            return
        c.subscribe(prefix + "/#", qos=0)
        connected.set()

    def on_message(c, userdata, msg):
        with lock:
            stats["received"] += 1
            relay(ctl.on_message, msg.topic, msg.payload)

    client.on_socket_open = on_socket_open
    client.on_connect = on_connect
    client.on_message = on_message
    try:
        client.connect(host, port, keepalive=10)
    except OSError as e:
        out("controller: cannot reach the broker at %s:%d: %s" % (host, port, e))
        return 1
    client.loop_start()
    try:
        if not connected.wait(10):
            out("controller: no connection to the broker at %s:%d" % (host, port))
            return 1
        if refused:
            return 1
        while True:
            with lock:
                relay.pump()
                ctl.poll()
                if on_poll is not None and not ctl.done:
                    on_poll(ctl)
                if ctl.done:
                    break
            time.sleep(pause)
        if ctl.state == State.ABORTED:
            out("controller: ABORTED: %s" % ctl.reason)
        return ctl.exit_code
    except KeyboardInterrupt:
        with lock:
            ctl.stop("Ctrl-C")
        return 130
    finally:
        with lock:
            relay.flush()  # the stop commands go out now
        time.sleep(0.2)  # let the stop commands and the last status go out
        client.disconnect()
        client.loop_stop()
