"""What recording costs: the recorder's throughput, and the control path with and without it.

    .venv/bin/python bench/recording.py [--seconds 10] [--pairs 2] [--no-realtime]

1. Throughput, in this process: a lockstep run's messages (the whole platform, recorded from
   inside the controller) written again as fast as they come, messages per second for
      MCAP only        the MCAP writer (zstd chunks), no derived channels
      MCAP + derived   with FK pose, attitudes, Foxglove /tf and /scene (what `record` does)
      + live server    the same to an MCAP file and foxglove-sdk's WebSocket server
   and over Mosquitto: a publisher sends a burst as fast as paho will, `record` writes it;
   messages per second from the first to the last one written, and whether any was lost.
2. The controller core's CPU per IMU message (lockstep, wall time of on_message for
   stewart/imu, DRIVE): bare, and through the ControllerTap to a threaded recorder.
3. Latency IMU sample -> PWM update in real time over Mosquitto (./demo's run_realtime: four
   board processes, the controller over paho), runs without and with recording (--record and
   a Foxglove server) alternating, `--pairs` of each, side by side in this one invocation.
"""

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import paho.mqtt.client as mqtt  # noqa: E402

from host_emulator import sea  # noqa: E402
from host_emulator.platform import Platform  # noqa: E402
from tools.dev import brokers  # noqa: E402
from tools.dev.demo import DemoFailed, run_realtime  # noqa: E402
from tools.rig.controller import PlatformController  # noqa: E402
from tools.rig.recording import record as R  # noqa: E402
from tools.rig.recording import replay as RP  # noqa: E402
from tools.rig.recording.sinks import FoxgloveSink, McapSink  # noqa: E402
from tools.rig.recording.tap import ControllerTap, ProcessRecorder  # noqa: E402


def lockstep_recording(path, seconds):
    rec = R.Recorder([McapSink(path)])
    tap = ControllerTap(rec, base_ns=0)
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            sea.SineSea(),
            tap.wrap(lambda pub, now: PlatformController(pub, now, {})),
            hop_ms=10,
            seed=1,
        )
        try:
            p.start()
            p.ls.run(seconds * 1000)
        finally:
            p.close()
            rec.close()


def throughput(messages, sinks, derive):
    rec = R.Recorder(sinks, derive=derive)
    t = time.perf_counter()
    for topic, log_ns, data in messages:
        rec.message(topic, data, log_ns)
    rec.close()
    return len(messages) / (time.perf_counter() - t)


def broker_throughput(n, tmp):

    if brokers.find_mosquitto() is None:
        return None
    broker = brokers.start_mosquitto()
    try:
        path = os.path.join(tmp, "burst.mcap")
        rec = R.open_recorder(path, prefix="burst")
        ready, stop = threading.Event(), threading.Event()
        times = []
        inner = rec.recorder
        orig = inner.message

        def timed(topic, payload, t_ns):
            orig(topic, payload, t_ns)
            times.append(time.perf_counter())

        inner.message = timed
        th = threading.Thread(
            target=R.record,
            args=(broker.host, broker.port, rec, "burst"),
            kwargs={"ready": ready, "stop": stop},
        )
        th.start()
        ready.wait(10)
        pub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="burst")
        pub.connect(broker.host, broker.port)
        pub.loop_start()
        body = json.dumps(
            {
                "header": {"seq": 0, "stamp": 1.0, "frame_id": "imu_bno055"},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
                "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
            }
        )
        infos = [pub.publish("burst/imu", body, qos=1) for _ in range(n)]
        for i in infos:
            i.wait_for_publish(30)
        deadline = time.monotonic() + 30
        while len(times) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        stop.set()
        th.join(30)
        pub.loop_stop()
        pub.disconnect()
        rec.close()
        got = len(times)
        return got, (got - 1) / (times[-1] - times[0]) if got > 1 else float("nan")
    finally:
        broker.stop()


def core_cost(seconds, how, tmp):
    """Mean and p99 wall µs of PlatformController.on_message(stewart/imu) in DRIVE."""
    costs = []

    class Timed(PlatformController):
        def on_message(self, topic, payload):
            if topic != "stewart/imu" or self.state != "DRIVE":
                return super().on_message(topic, payload)
            t = time.perf_counter()
            super().on_message(topic, payload)
            costs.append((time.perf_counter() - t) * 1e6)

    make = lambda pub, now: Timed(pub, now, {})  # noqa: E731
    rec = None
    if how == "thread":
        rec = R.open_recorder(os.path.join(tmp, "core.mcap"))
    elif how == "process":
        rec = ProcessRecorder(os.path.join(tmp, "core.mcap"))
    if rec is not None:
        make = ControllerTap(rec, base_ns=0).wrap(make)
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(sea.SineSea(), make, hop_ms=10, seed=1)
        try:
            p.start()
            p.ls.run(seconds * 1000)
        finally:
            p.close()
            if rec:
                rec.close()
    costs.sort()
    return statistics.mean(costs), costs[int(0.99 * (len(costs) - 1))], len(costs)


def realtime(seconds, record_dir):
    broker = brokers.start_mosquitto()
    try:
        kw = {}
        if record_dir:
            kw = {
                "record": os.path.join(record_dir, "rt-%d.mcap" % time.time_ns()),
                "foxglove": ("127.0.0.1", 0),
            }
        return run_realtime(broker.host, broker.port, seconds, sea="sine", seed=1, **kw)
    finally:
        broker.stop()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--seconds", type=float, default=10.0, help="DRIVE per lockstep and per real-time run, s"
    )
    ap.add_argument("--pairs", type=int, default=2, help="real-time runs without/with recording")
    ap.add_argument("--burst", type=int, default=20000, help="messages in the Mosquitto burst")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of sections 1 and 2")
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--only-realtime", action="store_true", help="section 3 only")
    args = ap.parse_args(argv)
    print("# .venv/bin/python bench/recording.py %s" % " ".join(argv or sys.argv[1:]))
    print(
        "# load average at the start %.1f %.1f %.1f on %d CPUs"
        % (os.getloadavg() + (os.cpu_count(),))
    )
    tmp = tempfile.mkdtemp(prefix="bench-recording-")
    if not args.only_realtime:
        lockstep_sections(args, tmp)
    elif args.no_realtime:
        return 0
    if not args.no_realtime:
        realtime_section(args, tmp)
    print("# load average at the end %.1f %.1f %.1f" % os.getloadavg())
    return 0


def lockstep_sections(args, tmp):
    src = os.path.join(tmp, "run.mcap")
    lockstep_recording(src, args.seconds)
    msgs = [(t, ns, d) for t, _, ns, d in RP.messages([src]) if t.startswith("stewart/")]
    print(
        "\n## 1. recorder throughput (%d MQTT messages of a lockstep run: %d s of the whole "
        "platform incl. homing; best of %d)"
        % (len(msgs), round((msgs[-1][1] - msgs[0][1]) / 1e9), args.rounds)
    )
    kinds = {
        "MCAP only": (lambda: [McapSink(os.path.join(tmp, "a.mcap"))], False),
        "MCAP + derived": (lambda: [McapSink(os.path.join(tmp, "b.mcap"))], True),
        "MCAP + derived + live server": (
            lambda: [McapSink(os.path.join(tmp, "c.mcap")), FoxgloveSink("127.0.0.1", 0)],
            True,
        ),
    }
    rates = {k: 0.0 for k in kinds}
    for _ in range(args.rounds):  # interleaved, the best of each: the machine's load drifts
        for k, (sinks, derive) in kinds.items():
            rates[k] = max(rates[k], throughput(msgs, sinks(), derive))
    span = (msgs[-1][1] - msgs[0][1]) / 1e9
    for k, v in rates.items():
        print(
            "%-30s %8.0f messages/s  (the run made %.0f/s: %.0f× headroom)"
            % (k, v, len(msgs) / span, v / (len(msgs) / span))
        )
    b = broker_throughput(args.burst, tmp)
    if b is not None:
        print(
            "%-30s %8.0f messages/s  through Mosquitto, %d of %d written"
            % ("record (paho -> MCAP+derived)", b[1], b[0], args.burst)
        )

    print("\n## 2. the controller core per IMU message in DRIVE (lockstep, wall µs)")
    labels = {
        "bare": "bare",
        "thread": "tap, recorder in a thread",
        "process": "tap, recorder process",
    }
    got = {k: [] for k in labels}
    for _ in range(args.rounds):  # interleaved: the machine's load drifts
        for how in labels:
            got[how].append(core_cost(args.seconds, how, tmp))
    for how, label in labels.items():
        rs = got[how]
        print(
            "%-30s mean %6.1f µs  p99 %6.1f µs  (median of %d runs, %d samples each)"
            % (
                label,
                statistics.median(r[0] for r in rs),
                statistics.median(r[1] for r in rs),
                len(rs),
                rs[0][2],
            ),
            flush=True,
        )


def realtime_section(args, tmp):
    print(
        "\n## 3. latency IMU sample -> PWM update, real time over Mosquitto, %g s DRIVE per "
        "run, sine sea" % args.seconds
    )
    rows = {False: [], True: []}
    for _ in range(args.pairs):
        for rec in (False, True):
            try:
                r = realtime(args.seconds, tmp if rec else None)
            except DemoFailed as e:  # a loaded machine misses real-time steps: say so, go on
                print(
                    "%-30s failed: %s" % ("recording + live server" if rec else "no recording", e),
                    flush=True,
                )
                continue
            rows[rec].append(r)
            print(
                "%-30s p50 %5.1f ms  p99 %5.1f ms  ratio %.3f  (%d pairs, %.0f messages/s)"
                % (
                    "recording + live server" if rec else "no recording",
                    r["latency_p50_ms"],
                    r["latency_p99_ms"],
                    r["ratio"],
                    r["latency_samples"],
                    r["messages_per_s"],
                ),
                flush=True,
            )
    for rec in (False, True):
        rs = rows[rec]
        if not rs:
            continue
        print(
            "%-30s p50 %5.1f ms  p99 %5.1f ms  (median over %d runs)"
            % (
                "=> recording + live" if rec else "=> no recording",
                statistics.median(r["latency_p50_ms"] for r in rs),
                statistics.median(r["latency_p99_ms"] for r in rs),
                len(rs),
            )
        )


if __name__ == "__main__":
    sys.exit(main())
