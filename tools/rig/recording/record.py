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

Inside the controller process (`--record FILE` of tools.rig.controller, and ./demo), a
`ControllerTap` records what the controller core takes in and sends out on the controller's
own clock, and the times it was polled (/controller/poll): replay.py feeds exactly that back.

    rec = Recorder([McapSink("run.mcap")])       # and/or live.FoxgloveSink(...)
    rec.message("stewart/imu", payload, t_ns)      # for every message
    rec.close()
"""

import argparse
import contextlib
import json
import os
import queue
import sys
import threading
import time

from tools.rig.recording import channels as C

LIBRARY = "stewart-recorder"


class McapSink:
    """An MCAP file (the `mcap` package's writer, zstd chunks), rotated after `max_bytes` or
    `max_seconds` of log time: path, then stem.1.mcap, stem.2.mcap, ..."""

    def __init__(self, path, max_bytes=None, max_seconds=None, chunk_size=1 << 20):
        self.path = path
        self.max_bytes = max_bytes
        self.max_ns = None if max_seconds is None else int(max_seconds * 1e9)
        self.chunk_size = chunk_size
        self.paths = []
        self.metadata = {}  # name -> dict, written into every file
        self._writer = None
        self.messages = 0

    def _open(self, t_ns):
        from mcap.writer import CompressionType, Writer
        stem, ext = os.path.splitext(self.path)
        path = self.path if not self.paths else "%s.%d%s" % (stem, len(self.paths), ext or ".mcap")
        d = os.path.dirname(os.path.abspath(path))
        os.makedirs(d, exist_ok=True)
        self._file = open(path, "wb")
        w = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)
        self._writer = w
        self._schemas = {}  # (name, encoding, data) -> id
        self._channels = {}  # topic -> id
        self._opened_ns = t_ns
        self.paths.append(path)

    def _rotate_due(self, t_ns):
        if self.max_bytes is not None and self._file.tell() >= self.max_bytes:
            return True
        return self.max_ns is not None and t_ns - self._opened_ns >= self.max_ns

    def write(self, spec, data, log_time_ns, publish_time_ns, sequence):
        if self._writer is None:
            self._open(log_time_ns)
        elif self._rotate_due(log_time_ns):
            self._finish()
            self._open(log_time_ns)
        w = self._writer
        cid = self._channels.get(spec.topic)
        if cid is None:
            key = (spec.schema_name, spec.schema_encoding, spec.schema_data)
            sid = self._schemas.get(key)
            if sid is None:
                sid = self._schemas[key] = w.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema_data)
            cid = self._channels[spec.topic] = w.register_channel(
                spec.topic, spec.message_encoding, sid)
        w.add_message(cid, log_time_ns, data, publish_time_ns, sequence=sequence & 0xFFFFFFFF)
        self.messages += 1

    def set_metadata(self, name, fields):
        self.metadata[name] = fields

    def _finish(self):
        for name, fields in self.metadata.items():
            self._writer.add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v)
                                             for k, v in fields.items()})
        self._writer.finish()
        self._file.close()
        self._writer = None

    def close(self):
        if self._writer is None and not self.paths:
            self._open(0)  # a run with no message still leaves its file (and metadata)
        if self._writer is not None:
            self._finish()


class Recorder:
    """Fans each message out to its sinks (McapSink, live.FoxgloveSink), with the derived
    channels. message() for MQTT messages (topic, payload bytes/str, receive time ns)."""

    def __init__(self, sinks, prefix="stewart", derive=True, pose_hz=20.0):
        self.sinks = list(sinks)
        self.prefix = prefix.rstrip("/") + "/"
        self.derived = C.Derived(pose_hz=pose_hz) if derive else None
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
        sub = topic[len(self.prefix):] if topic.startswith(self.prefix) else topic
        try:
            body = json.loads(data)
        except (ValueError, UnicodeDecodeError):
            body = None
        if not isinstance(body, dict):
            return self.write_json(C.INVALID_SPEC, {
                "topic": topic, "payload": data.decode("utf-8", "replace")}, log_time_ns)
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


class ProcessRecorder:
    """The recorder (and the live server) in a process of its own: message() puts a tuple on
    a multiprocessing queue (its feeder thread pickles it into a pipe) and returns; parsing,
    FK, encoding and file I/O run in the child and share no GIL with the control path. The
    child ignores SIGINT (Ctrl-C ends the controller; close() then ends the file properly) and
    runs at a lower priority (nice +NICE): on a busy host the control path goes first and the
    queue holds what the recorder has not written yet."""

    def __init__(self, path=None, foxglove=None, prefix="stewart", max_bytes=None,
                 max_seconds=None):
        import multiprocessing
        ctx = multiprocessing.get_context("spawn")
        self.prefix = prefix.rstrip("/") + "/"
        self._q = ctx.Queue()
        self._proc = ctx.Process(target=_recorder_process, name="recorder", daemon=True,
                                 args=(self._q, path, foxglove, prefix, max_bytes, max_seconds))
        self._proc.start()

    def message(self, topic, payload, log_time_ns):
        self._q.put(("m", topic, payload, log_time_ns))

    def write(self, spec, data, log_time_ns, publish_time_ns=None):
        self._q.put(("w", spec.topic, data, log_time_ns, publish_time_ns))

    def write_json(self, spec, body, log_time_ns):
        self._q.put(("j", spec.topic, body, log_time_ns))

    def set_metadata(self, name, fields):
        self._q.put(("meta", name, fields))

    def close(self):
        """Wait until the child has written everything queued and closed its files (a
        recording is worth the wait); a failed child is reported, not raised (the run's own
        outcome must not be hidden by it)."""
        self._q.put(None)
        self._q.close()
        self._q.join_thread()
        self._proc.join()
        if self._proc.exitcode != 0:
            print("recorder: the recorder process ended with code %s: the recording may be "
                  "incomplete" % self._proc.exitcode, file=sys.stderr, flush=True)


NICE = 10


def _recorder_process(q, path, foxglove, prefix, max_bytes, max_seconds):
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(NICE)
    except (AttributeError, OSError):
        pass
    rec = open_recorder(path, foxglove, prefix, threaded=False, max_bytes=max_bytes,
                        max_seconds=max_seconds)
    specs = {s.topic: s for s in (C.POLL, C.TRUTH, C.INVALID_SPEC, C.POSE, C.ATTITUDE)}
    try:
        while True:
            item = q.get()
            if item is None:
                break
            kind = item[0]
            if kind == "m":
                rec.message(item[1], item[2], item[3])
            elif kind == "w":
                rec.write(specs[item[1]], item[2], item[3], item[4])
            elif kind == "j":
                rec.write_json(specs[item[1]], item[2], item[3])
            else:
                rec.set_metadata(item[1], item[2])
    finally:
        rec.close()


# -- inside the controller process ---------------------------------------------------------------------
class _Tapped:
    """A PlatformController whose inputs and polls go through the tap first, each on the
    clock the tap holds still for the call."""

    def __init__(self, tap, inner):
        self._tap = tap
        self._inner = inner

    def on_message(self, topic, payload):
        with self._tap.held() as t_ns:
            self._tap.incoming(topic, payload, t_ns)
            return self._inner.on_message(topic, payload)

    def poll(self):
        with self._tap.held() as t_ns:
            self._tap.polled(t_ns)
            return self._inner.poll()

    def __getattr__(self, name):
        return getattr(self._inner, name)


class ControllerTap:
    """Records what a controller core takes in (on_message), sends (publish) and when it was
    polled, at the controller's own time: wrap(make_controller) is the one call site.

    The controller's clock is handed to it in whole nanoseconds and held still for the length
    of each call (on_message, poll, its construction): every now() the core asks for within a
    call is the time the call was recorded at (log time = base_ns + those ns), so a replay at
    the recorded times gives the core the very same floats, in real time as in lockstep.
    The broker's echoes of the controller's own messages are not recorded (they are recorded
    as sent); so neither is another client's message on those topics (a `cmd` sent by hand:
    `record` beside the controller has those)."""

    def __init__(self, recorder, base_ns=None, run=None):
        self.recorder = recorder
        self.base_ns = time.time_ns() if base_ns is None else int(base_ns)
        self.prefix = getattr(recorder, "prefix", None) or getattr(
            getattr(recorder, "recorder", None), "prefix", "stewart/")
        self._now = None
        self._held_ns = None  # the time of the call in progress
        self._depth = 0
        recorder.set_metadata("clock", {"log_time_zero_ns": str(self.base_ns),
                                        "source": "controller"})
        if run:
            recorder.set_metadata("run", run)

    def _t_ns(self):
        if self._held_ns is not None:
            return self._held_ns
        return int(round(self._now() * 1e9))

    @contextlib.contextmanager
    def held(self):
        """The clock held still for one call (nested calls share the outer one's time)."""
        if self._depth == 0:
            self._held_ns = int(round(self._now() * 1e9))
        self._depth += 1
        try:
            yield self._held_ns
        finally:
            self._depth -= 1
            if self._depth == 0:
                self._held_ns = None

    def wrap(self, make_controller):
        """make_controller(publish, now) -> controller: the same, recorded."""

        def make(publish, now):
            self._now = now

            def publish_recorded(topic, payload, retain=False):
                self.recorder.message(topic, payload, self.base_ns + self._t_ns())
                return publish(topic, payload, retain)

            with self.held() as created:
                ctl = make_controller(publish_recorded, lambda: self._t_ns() / 1e9)
            cfg = getattr(ctl, "cfg", None)
            if cfg is not None:
                self.recorder.set_metadata("controller", {
                    "config": json.dumps(cfg), "created_ns": str(created)})
            return _Tapped(self, ctl)

        return make

    def incoming(self, topic, payload, t_ns):
        sub = topic[len(self.prefix):] if topic.startswith(self.prefix) else topic
        if not C.is_controller_output(sub):
            self.recorder.message(topic, payload, self.base_ns + t_ns)

    def polled(self, t_ns):
        self.recorder.write(C.POLL, b"{}", self.base_ns + t_ns)


def open_recorder(path=None, foxglove=None, prefix="stewart", threaded=True, max_bytes=None,
                  max_seconds=None):
    """A recorder on an MCAP file (path) and/or a live Foxglove server (foxglove: (host,
    port)); None if neither is asked for."""
    sinks = []
    if path:
        sinks.append(McapSink(path, max_bytes=max_bytes, max_seconds=max_seconds))
    if foxglove:
        from tools.rig.recording.live import FoxgloveSink
        sinks.append(FoxgloveSink(*foxglove))
    if not sinks:
        return None
    rec = Recorder(sinks, prefix=prefix)
    return ThreadedRecorder(rec) if threaded else rec


class RunRecording:
    """The recording of one controller run, as the controller's and the demo's options ask
    (an MCAP file, a live Foxglove server, both or neither): wrap(make_controller) is the call
    site in the process that runs the core; truth(rows) adds an emulated run's ground truth
    (host_emulator.platform rows, t = the controller's seconds) as /truth; close() at the end."""

    def __init__(self, path=None, foxglove=None, prefix="stewart", run=None, process=True):
        self.path = path or None
        if not (path or foxglove):
            self.recorder = None
        elif process:
            self.recorder = ProcessRecorder(path, foxglove, prefix)
        else:
            self.recorder = open_recorder(path, foxglove, prefix, threaded=False)
        self.tap = None if self.recorder is None else ControllerTap(self.recorder, run=run)

    def wrap(self, make_controller):
        return make_controller if self.tap is None else self.tap.wrap(make_controller)

    def truth(self, rows):
        if self.recorder is None:
            return
        for row in rows:
            self.recorder.write_json(C.TRUTH, row, self.tap.base_ns + int(round(row["t"] * 1e9)))

    def close(self):
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None


# -- the command line ----------------------------------------------------------------------------------
def parse_hostport(text, default_port=8765):
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError("expected HOST:PORT, e.g. 127.0.0.1:%d" % default_port)
    return host, int(port)


def add_live_arguments(ap):
    """--record FILE and --foxglove [HOST:PORT] (the controller's and the demo's options)."""
    ap.add_argument("--record", metavar="FILE", help="record the run into this MCAP file")
    ap.add_argument("--foxglove", nargs="?", const=("127.0.0.1", 8765), type=parse_hostport,
                    metavar="HOST:PORT",
                    help="serve the run live to Foxglove (default 127.0.0.1:8765)")


def build_parser():
    ap = argparse.ArgumentParser(
        prog="python -m tools.rig.recording.record",
        description="Record every message of a run under the topic prefix into an MCAP file "
                    "(and derived channels: the platform's pose, attitudes, Foxglove 3D).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--broker", type=lambda s: parse_hostport(s, 1883), metavar="HOST:PORT")
    ap.add_argument("--site", help="a site file: broker, prefix, user and password")
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--prefix", default=None, help="topic prefix (default stewart)")
    ap.add_argument("--out", default="run.mcap", help="the MCAP file")
    ap.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    ap.add_argument("--rotate-mb", type=float, help="start a new file after this many MB")
    ap.add_argument("--rotate-min", type=float, help="start a new file after this many minutes")
    ap.add_argument("--foxglove", nargs="?", const=("127.0.0.1", 8765), type=parse_hostport,
                    metavar="HOST:PORT", help="also serve live to Foxglove")
    ap.add_argument("--note", action="append", default=[], metavar="KEY=VALUE",
                    help="a field of the run's metadata (e.g. sea=irregular)")
    return ap


def record(host, port, recorder, prefix="stewart", user=None, password=None, seconds=None,
           ready=None, stop=None):
    """Subscribe to prefix/# at host:port and hand every message to recorder.message (receive
    time, ns since the epoch) until `seconds` have passed, stop (a threading.Event) is set or
    Ctrl-C. ready: an Event set once subscribed. Returns the number of messages received."""
    import paho.mqtt.client as mqtt

    count = [0]
    subscribed = ready or threading.Event()
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                         client_id="recorder-%d" % (time.time_ns() % 1000000),
                         protocol=mqtt.MQTTv311)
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
        from tools.rig import site as site_mod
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
    rec = open_recorder(args.out, args.foxglove, prefix,
                        max_bytes=None if args.rotate_mb is None else int(args.rotate_mb * 1e6),
                        max_seconds=None if args.rotate_min is None else args.rotate_min * 60)
    rec.set_metadata("run", run)
    print("record: %s:%d %s/# -> %s%s (Ctrl-C ends)" % (
        broker[0], broker[1], prefix, args.out,
        "" if not args.foxglove else ", live on ws://%s:%d" % args.foxglove), flush=True)
    try:
        n = record(broker[0], broker[1], rec, prefix, user, password, args.seconds)
    finally:
        rec.close()
    print("record: %d messages written to %s" % (n, args.out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
