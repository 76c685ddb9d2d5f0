"""The recording hook of the process that runs the controller core (`--record FILE` and
`--foxglove` of tools.rig.controller and ./demo). Light, so the controller's command starts
as fast as without it: the recorder itself (MCAP, FK, Foxglove) runs in a process of its own
(child.py), which only that process imports.

A `ControllerTap` records what the controller core takes in and sends out on the controller's
own clock, and the times it was polled (/controller/poll): replay.py feeds exactly that back.

    recording = RunRecording("run.mcap", foxglove=None, run={"site": ...})
    code = run_with_paho(recording.wrap(make_controller), ...)
    recording.close()
"""

import argparse
import contextlib
import json
import os
import pickle
import queue
import subprocess
import sys
import threading
import time

from tools.rig.recording import channels as C

CHILD = "tools.rig.recording.child"  # the recorder's process (python -m CHILD)
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


class ProcessRecorder:
    """The recorder (and the live server) in a process of its own (child.py): message() puts
    a tuple on a queue and returns; a feeder thread pickles it into the child's stdin;
    parsing, FK, encoding and file I/O run in the child and share no GIL with the control
    path. The child ignores SIGINT (Ctrl-C ends the controller; close() then ends the file
    properly), ends its files when its stdin closes (the controller gone, however it ended),
    and runs at a lower priority (nice +child.NICE): on a busy host the control path goes
    first and the queue holds what the recorder has not written yet."""

    def __init__(
        self, path=None, foxglove=None, prefix="stewart", max_bytes=None, max_seconds=None
    ):
        self.prefix = prefix.rstrip("/") + "/"
        self._q = queue.SimpleQueue()
        self._q.put((path, foxglove, prefix, max_bytes, max_seconds))
        path_env = os.pathsep.join(p for p in (REPO, os.environ.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", CHILD],
            stdin=subprocess.PIPE,
            env=dict(os.environ, PYTHONPATH=path_env),
        )
        self._feeder = threading.Thread(target=self._feed, name="recorder-feeder", daemon=True)
        self._feeder.start()

    def _feed(self):
        pipe = self._proc.stdin
        alive = True
        while True:
            item = self._q.get()
            if alive:
                try:
                    pickle.dump(item, pipe, protocol=pickle.HIGHEST_PROTOCOL)
                    if item is None or self._q.empty():
                        pipe.flush()
                except OSError:  # the child has ended: close() reports its exit code
                    alive = False
            if item is None:
                break
        with contextlib.suppress(OSError):
            pipe.close()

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
        self._feeder.join()
        code = self._proc.wait()
        if code != 0:
            print(
                "recorder: the recorder process ended with code %s: the recording may be "
                "incomplete" % code,
                file=sys.stderr,
                flush=True,
            )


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
            getattr(recorder, "recorder", None), "prefix", "stewart/"
        )
        self._now = None
        self._held_ns = None  # the time of the call in progress
        self._depth = 0
        recorder.set_metadata(
            "clock", {"log_time_zero_ns": str(self.base_ns), "source": "controller"}
        )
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
                self.recorder.set_metadata(
                    "controller", {"config": json.dumps(cfg), "created_ns": str(created)}
                )
            return _Tapped(self, ctl)

        return make

    def incoming(self, topic, payload, t_ns):
        sub = topic[len(self.prefix) :] if topic.startswith(self.prefix) else topic
        if not C.is_controller_output(sub):
            self.recorder.message(topic, payload, self.base_ns + t_ns)

    def polled(self, t_ns):
        self.recorder.write(C.POLL, b"{}", self.base_ns + t_ns)


class RunRecording:
    """The recording of one controller run, as the controller's and the demo's options ask
    (an MCAP file, a live Foxglove server, both or neither): wrap(make_controller) is the call
    site in the process that runs the core; truth(rows) adds an emulated run's ground truth
    (host_emulator.platform rows, t = the controller's seconds) as /truth; close() at the end."""

    def __init__(
        self, path=None, foxglove=None, prefix="stewart", run=None, max_bytes=None, max_seconds=None
    ):
        self.path = path or None
        self.recorder = None
        if path or foxglove:  # the file rotated after max_bytes or max_seconds (McapSink)
            self.recorder = ProcessRecorder(path, foxglove, prefix, max_bytes, max_seconds)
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


# -- the options -----------------------------------------------------------------------------------
def parse_hostport(text, default_port=8765):
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError("expected HOST:PORT, e.g. 127.0.0.1:%d" % default_port)
    return host, int(port)


def _positive(text):
    x = float(text)
    if not x > 0:
        raise argparse.ArgumentTypeError("must be more than 0, not %s" % text)
    return x


def add_rotation_arguments(ap):
    """--rotate-mb and --rotate-min: an MCAP file rotated by size or by time (see
    rotation())."""
    ap.add_argument("--rotate-mb", type=_positive, help="start a new file after this many MB")
    ap.add_argument("--rotate-min", type=_positive, help="start a new file after this many minutes")


def rotation(args):
    """{"max_bytes", "max_seconds"} of --rotate-mb / --rotate-min (None: not by that)."""
    return {
        "max_bytes": None if args.rotate_mb is None else int(args.rotate_mb * 1e6),
        "max_seconds": None if args.rotate_min is None else args.rotate_min * 60,
    }


def add_live_arguments(ap):
    """--record FILE (with --rotate-mb / --rotate-min) and --foxglove [HOST:PORT] (the
    controller's options)."""
    ap.add_argument("--record", metavar="FILE", help="record the run into this MCAP file")
    add_rotation_arguments(ap)
    ap.add_argument(
        "--foxglove",
        nargs="?",
        const=("127.0.0.1", 8765),
        type=parse_hostport,
        metavar="HOST:PORT",
        help="serve the run live to Foxglove (default 127.0.0.1:8765)",
    )
