"""Record a run: every MQTT message under the prefix into an MCAP file, with the derived channels.

    python -m tools.rig.recording.record --broker HOST:PORT [--out run.mcap] [--seconds S]
        [--rotate-mb 100] [--rotate-min 60] [--foxglove [HOST:PORT]] [--site site/x.json]

Each topic is a channel with a JSON schema for its payload (channels.py); log time = the
time the message was received (ns since the Unix epoch), publish time = the payload's own stamp
(header.stamp or stamp: the board's uptime) where it has one, else the log time. The derived
channels (/platform/pose, /attitude, /tf, /scene) are computed as the messages arrive, so the
file opens in Foxglove as a moving 3D model. Files rotate by size or time (run.mcap,
run.1.mcap, ...). The run's metadata (MCAP metadata records): "run" (what was given: site,
sea, ...), "controller" (its configuration: gains, lead, ...), "boards" (each board's kind,
firmware version and commit from its status), "clock" (the log-time base of a recording made
inside the controller).

Inside the controller process (`--record FILE` of tools.rig.controller, and ./demo), tap.py's
`ControllerTap` records what the controller core takes in and sends out on the controller's
own clock, into a recorder in a process of its own (child.py, which builds one of these).

    rec = Recorder([McapSink("run.mcap")])       # and/or sinks.FoxgloveSink(...)
    rec.message("stewart/imu", payload, t_ns)      # for every message
    rec.close()
"""

import argparse
import json
import queue
import sys
import threading
import time

import paho.mqtt.client as mqtt

from tools.rig import site as site_mod
from tools.rig.helptext import DefaultsHelpFormatter
from tools.rig.recording import channels as C
from tools.rig.recording.derived import Derived
from tools.rig.recording.sinks import FoxgloveSink, McapSink
from tools.rig.recording.tap import add_rotation_arguments, parse_hostport, rotation


class Recorder:
    """Fans each message out to its sinks (sinks.McapSink, sinks.FoxgloveSink), with the derived
    channels. message() for MQTT messages (topic, payload bytes/str, receive time ns)."""

    def __init__(self, sinks, prefix="stewart", derive=True, pose_hz=20.0):
        self.sinks = list(sinks)
        self.prefix = prefix.rstrip("/") + "/"
        self.derived = Derived(pose_hz=pose_hz) if derive else None
        self._specs = {}
        self.sequence = 0
        self.received = 0
        self.boards = {}  # node -> {"kind", "version", "commit"}

    def spec(self, topic, sub):
        s = self._specs.get(topic)
        if s is None:
            name, schema = C.mqtt_schema(sub)
            s = self._specs[topic] = C.json_spec(topic, name, schema)
        return s

    def write(self, spec, data, log_time_ns, publish_time_ns=None):
        self.sequence += 1
        pt = log_time_ns if publish_time_ns is None else publish_time_ns
        for sink in self.sinks:
            sink.write(spec, data, log_time_ns, pt, self.sequence)

    def write_json(self, spec, body, log_time_ns):
        self.write(spec, json.dumps(body).encode(), log_time_ns)

    def message(self, topic, payload, log_time_ns):
        self.received += 1
        data = payload.encode() if isinstance(payload, str) else bytes(payload)
        sub = topic[len(self.prefix) :] if topic.startswith(self.prefix) else topic
        try:
            body = json.loads(data)
        except (ValueError, UnicodeDecodeError):
            body = None
        if not isinstance(body, dict):
            return self.write_json(
                C.INVALID_SPEC,
                {"topic": topic, "payload": data.decode("utf-8", "replace")},
                log_time_ns,
            )
        self.write(self.spec(topic, sub), data, log_time_ns, C.stamp_ns(body))
        if sub.startswith("node/") and sub.endswith("/status"):
            self._board(sub.split("/")[1], body)
        if self.derived is not None:
            for spec, d, pt in self.derived.on_message(sub, body, log_time_ns):
                self.write(spec, d, log_time_ns, pt)

    def _board(self, node, st):
        b = self.boards.setdefault(node, {})
        for k in ("kind", "version", "commit"):
            if st.get(k) is not None:
                b[k] = st[k]
        self.set_metadata("boards", {n: json.dumps(v) for n, v in self.boards.items()})

    def set_metadata(self, name, fields):
        for sink in self.sinks:
            if hasattr(sink, "set_metadata"):
                sink.set_metadata(name, fields)

    def close(self):
        for sink in self.sinks:
            sink.close()


class ThreadedRecorder:
    """A Recorder behind a queue: message() only enqueues (the caller's thread does no
    encoding, FK or I/O), a writer thread does the rest. Nothing is dropped: the queue has no
    bound; close() writes out what is queued."""

    def __init__(self, recorder):
        self.recorder = recorder
        self._q = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            item = self._q.get()
            if item is None:
                return
            getattr(self.recorder, item[0])(*item[1:])

    def message(self, topic, payload, log_time_ns):
        self._q.put(("message", topic, payload, log_time_ns))

    def write(self, spec, data, log_time_ns, publish_time_ns=None):
        self._q.put(("write", spec, data, log_time_ns, publish_time_ns))

    def write_json(self, spec, body, log_time_ns):
        self._q.put(("write_json", spec, body, log_time_ns))

    def set_metadata(self, name, fields):
        self._q.put(("set_metadata", name, fields))

    def close(self):
        self._q.put(None)
        self._thread.join()
        self.recorder.close()


def open_recorder(
    path=None, foxglove=None, prefix="stewart", threaded=True, max_bytes=None, max_seconds=None
):
    """A recorder on an MCAP file (path) and/or a live Foxglove server (foxglove: (host,
    port)); None if neither is asked for."""
    sinks = []
    if path:
        sinks.append(McapSink(path, max_bytes=max_bytes, max_seconds=max_seconds))
    if foxglove:
        sinks.append(FoxgloveSink(*foxglove))
    if not sinks:
        return None
    rec = Recorder(sinks, prefix=prefix)
    return ThreadedRecorder(rec) if threaded else rec


def build_parser():
    ap = argparse.ArgumentParser(
        prog="stewart record",
        description="Record every message of a run under the topic prefix into an MCAP file "
        "(and derived channels: the platform's pose, attitudes, Foxglove 3D).",
        formatter_class=DefaultsHelpFormatter,
    )
    ap.add_argument("--broker", type=lambda s: parse_hostport(s, 1883), metavar="HOST:PORT")
    ap.add_argument("--site", help="a site file: broker, prefix, user and password")
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--prefix", default=None, help="topic prefix (default stewart)")
    ap.add_argument("--out", default="run.mcap", help="the MCAP file")
    ap.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    add_rotation_arguments(ap)
    ap.add_argument(
        "--foxglove",
        nargs="?",
        const=("127.0.0.1", 8765),
        type=parse_hostport,
        metavar="HOST:PORT",
        help="also serve live to Foxglove",
    )
    ap.add_argument(
        "--note",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a field of the run's metadata (e.g. sea=irregular)",
    )
    return ap


def record(
    host,
    port,
    recorder,
    prefix="stewart",
    user=None,
    password=None,
    seconds=None,
    ready=None,
    stop=None,
):
    """Subscribe to prefix/# at host:port and hand every message to recorder.message (receive
    time, ns since the epoch) until `seconds` have passed, stop (a threading.Event) is set or
    Ctrl-C. ready: an Event set once subscribed. Returns the number of messages received."""
    count = [0]
    subscribed = ready or threading.Event()
    client = mqtt.Client(
        mqtt.CallbackAPIVersion.VERSION2,
        client_id="recorder-%d" % (time.time_ns() % 1000000),
        protocol=mqtt.MQTTv311,
    )
    if user:
        client.username_pw_set(user, password)

    def on_connect(c, userdata, flags, reason_code, properties):
        if not reason_code.is_failure:
            c.subscribe(prefix + "/#", qos=0)

    def on_subscribe(c, userdata, mid, reason_codes, properties):
        subscribed.set()

    def on_message(c, userdata, msg):
        count[0] += 1
        recorder.message(msg.topic, msg.payload, time.time_ns())

    client.on_connect = on_connect
    client.on_subscribe = on_subscribe
    client.on_message = on_message
    client.connect(host, port, keepalive=10)
    client.loop_start()
    stop = stop or threading.Event()
    try:
        deadline = None if seconds is None else time.monotonic() + seconds
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            stop.wait(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        client.disconnect()
        client.loop_stop()
    return count[0]


def main(argv=None):
    args = build_parser().parse_args(argv)
    broker, prefix, user, password = args.broker, args.prefix, args.user, args.password
    run = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if args.site:
        s = site_mod.load(args.site)
        broker = broker or (s.broker["host"], s.broker["port"])
        prefix = prefix or s.broker.get("prefix", "stewart")
        run["site"] = args.site
        if user is None:
            user = s.controller_user
            try:
                password = password or s.mqtt_password(user)
            except ValueError:
                password = None
    if broker is None:
        raise SystemExit("record: --broker HOST:PORT (or --site) is needed")
    prefix = prefix or "stewart"
    for note in args.note:
        k, _, v = note.partition("=")
        run[k] = v
    rec = open_recorder(args.out, args.foxglove, prefix, **rotation(args))
    rec.set_metadata("run", run)
    print(
        "record: %s:%d %s/# -> %s%s (Ctrl-C ends)"
        % (
            broker[0],
            broker[1],
            prefix,
            args.out,
            "" if not args.foxglove else ", live on ws://%s:%d" % args.foxglove,
        ),
        flush=True,
    )
    try:
        n = record(broker[0], broker[1], rec, prefix, user, password, args.seconds)
    finally:
        rec.close()
    print("record: %d messages written to %s" % (n, args.out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
