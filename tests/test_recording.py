"""Recording, replay and live view (tools/rig/recording): a lockstep run of the whole platform
recorded from inside the controller, read back with the `mcap` reader; replay into a fresh
controller core; a WebSocket client on the Foxglove server; a recorder under 1 kHz of MQTT."""

import asyncio
import collections
import contextlib
import io
import json
import random
import struct
import threading
import time

import jsonschema
import paho.mqtt.client as mqtt
import pytest
import websockets
from mcap.reader import make_reader

from host_emulator import runtime, sea
from host_emulator.platform import Platform
from tools.geometry import kinematics as K
from tools.rig.controller import PlatformController
from tools.rig.recording import channels as C
from tools.rig.recording import layout, plot
from tools.rig.recording import record as R
from tools.rig.recording import replay as RP
from tools.rig.recording.sinks import FoxgloveSink, McapSink
from tools.rig.recording.tap import ControllerTap, RunRecording

BASE_NS = 1_700_000_000 * 10**9  # the recording's log-time zero (any fixed value)
STATE_HZ = 20  # host_emulator.platform's P/V_Controller_State rate
MAG_EVERY = 10

# every channel a run has, with its schema (name, encoding)
EXPECTED = {
    "stewart/imu": "sensor_msgs/Imu",
    "stewart/mag": "sensor_msgs/MagneticField",
    "stewart/imu/calibration": "stewart/ImuCalibration",
    "stewart/setpoints": "stewart/Setpoints",
    "stewart/controller/status": "stewart/ControllerStatus",
    "/attitude": "stewart/Attitude",
    "stewart/imu/raw": "sensor_msgs/Imu",
    "stewart/controller/attitude": "stewart/AttitudeEstimate",
    "/attitude/estimate": "stewart/AttitudeEstimateDeg",
    "/platform/pose": "stewart/PlatformPose",
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/truth": "stewart/GroundTruth",
    "/controller/poll": "stewart/ControllerPoll",
}
for _leg in range(1, 7):
    for _k in ("P_Controller_State", "V_Controller_State", "P_Controller_Setting"):
        EXPECTED["stewart/M%d/%s" % (_leg, _k)] = "stewart/" + _k
for _node in ("motor1", "motor2", "motor3", "imu"):
    EXPECTED["stewart/node/%s/status" % _node] = "stewart/NodeStatus"
for _node in ("motor1", "motor2", "motor3"):
    EXPECTED["stewart/node/%s/cmd" % _node] = "stewart/Command"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A lockstep run (boot, home, park, 4 s of DRIVE on the sine sea) recorded through the
    controller tap, with the ground truth; returns the file's path and the platform's report.
    Module-scoped, so set up before conftest's isolated_runtime takes its snapshot: it
    restores the runtime itself (the next module's tests must not see the lockstep's)."""
    before = runtime.snapshot()
    path = str(tmp_path_factory.mktemp("rec") / "run.mcap")
    rec = R.Recorder([McapSink(path)])
    tap = ControllerTap(rec, base_ns=BASE_NS, run={"sea": "sine", "source": "lockstep"})
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            sea.SineSea(),
            tap.wrap(lambda pub, now: PlatformController(pub, now, {})),
            hop_ms=10,
            seed=3,
            state_hz=STATE_HZ,
            mag_every=MAG_EVERY,
        )
        try:
            p.start()
            p.measure(3, settle_s=1.0)
            report = p.report()
            for row in p.truth.rows:
                rec.write_json(C.TRUTH, row, BASE_NS + int(round(row["t"] * 1e9)))
        finally:
            p.close()
            rec.close()
            runtime.restore(before)
    return path, report


def _read(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        msgs = collections.defaultdict(list)  # topic -> [(log, publish, data)]
        order = []
        schemas = {}
        for schema, channel, m in r.iter_messages(log_time_order=False):
            msgs[channel.topic].append((m.log_time, m.publish_time, m.data))
            order.append((channel.topic, m.data))
            schemas[channel.topic] = (schema, channel.message_encoding)
    return summary, meta, msgs, order, schemas


def test_every_channel_is_there_with_its_schema(run):
    path, report = run
    assert report["controller_state"] == "DRIVE"
    _, meta, msgs, _, schemas = _read(path)
    assert set(EXPECTED) <= set(msgs), set(EXPECTED) - set(msgs)
    assert "/invalid" not in msgs
    for topic, (schema, encoding) in schemas.items():
        if topic in EXPECTED:
            assert schema.name == EXPECTED[topic], topic
        if schema.encoding == "jsonschema":
            assert encoding == "json"
            validator = jsonschema.Draft7Validator(json.loads(schema.data))
            for _, _, data in msgs[topic]:
                validator.validate(json.loads(data))  # every payload fits its schema
        else:
            assert (schema.encoding, encoding) == ("protobuf", "protobuf"), topic
            assert schema.data  # the FileDescriptorSet Foxglove decodes with
    cfg = json.loads(meta["controller"]["config"])
    assert cfg["gains"] == {"position": {"p": 60.0}} and cfg["lead_s"] == "auto"
    assert meta["run"]["sea"] == "sine"
    assert int(meta["clock"]["log_time_zero_ns"]) == BASE_NS
    boards = {n: json.loads(v) for n, v in meta["boards"].items()}
    assert set(boards) == {"motor1", "motor2", "motor3", "imu"}
    assert all(b.get("version") for b in boards.values())


def _rate(entries):
    t = [e[0] for e in entries]
    return (len(t) - 1) / ((t[-1] - t[0]) / 1e9)


def test_counts_follow_the_published_rates(run):
    _, _, msgs, _, _ = _read(run[0])
    imu = _rate(msgs["stewart/imu"])
    expected = {
        "stewart/imu": 100.0,
        "stewart/mag": 100.0 / MAG_EVERY,
        "/platform/pose": 20.0,
        "/scene": 20.0,
        "/truth": 50.0,
    }
    for leg in range(1, 7):
        expected["stewart/M%d/P_Controller_State" % leg] = STATE_HZ
        expected["stewart/M%d/V_Controller_State" % leg] = STATE_HZ
    for topic, hz in expected.items():
        assert _rate(msgs[topic]) == pytest.approx(hz, rel=0.02), topic
    # one set point and one attitude per IMU sample in DRIVE; /tf: boat + platform transforms
    sp = msgs["stewart/setpoints"]
    in_drive = [m for m in msgs["stewart/imu"] if m[0] >= sp[0][0]]
    assert len(sp) == pytest.approx(len(in_drive), rel=0.02)
    assert len(msgs["/attitude"]) == len(msgs["stewart/imu"])
    # the controller's own estimate beside the chip's fusion, one per 5 raw samples
    assert len(msgs["stewart/controller/attitude"]) == pytest.approx(
        len(msgs["stewart/imu/raw"]) / 5, abs=1
    )
    assert len(msgs["/attitude/estimate"]) == len(msgs["stewart/controller/attitude"])
    last = json.loads(msgs["/attitude/estimate"][-1][2])
    assert last["chip"] and 0 <= last["difference_deg"] < 5
    assert len(msgs["/tf"]) == len(msgs["stewart/imu"]) + len(msgs["/platform/pose"])
    assert imu == pytest.approx(100.0, rel=0.02)


def test_timestamps_are_monotonic_per_channel(run):
    _, _, msgs, _, _ = _read(run[0])
    for topic, entries in msgs.items():
        logs = [e[0] for e in entries]
        assert logs == sorted(logs), topic
        assert logs[0] >= BASE_NS, topic
    for topic in ("stewart/imu", "stewart/M1/P_Controller_State", "stewart/setpoints"):
        pub = [e[1] for e in msgs[topic]]  # the payloads' stamps
        assert pub == sorted(pub) and pub[0] != msgs[topic][0][0], topic


def test_the_derived_pose_is_the_projects_forward_kinematics(run):
    _, _, msgs, order, _ = _read(run[0])
    latest = {}
    poses = 0
    for topic, data in order:
        if topic.endswith("/P_Controller_State"):
            latest[int(topic.split("/")[1][1:])] = json.loads(data)["process_value"]
        elif topic == "/platform/pose":
            d = json.loads(data)
            assert d["process_value"] == [latest[leg] for leg in range(1, 7)]
            pose, (_, residual, ok) = K.forward(K.lengths_from_pulses(d["process_value"]))
            assert ok and d["fk_ok"]
            got = (d["x"], d["y"], d["z"], d["phi"], d["theta"], d["psi"])
            assert got == pytest.approx(pose, abs=1e-9)
            assert K.leg_lengths(got) == pytest.approx(d["lengths_m"], abs=1e-9)
            poses += 1
    assert poses == len(msgs["/platform/pose"]) > 50


def test_replay_reproduces_the_recorded_set_points_bit_for_bit(run, tmp_path):
    out = str(tmp_path / "replayed.mcap")
    res = RP.replay(run[0], out=out)
    f = res.compare()
    assert f["exact_timing"] and f["recorded"] > 300
    assert f["bit_for_bit"], f
    assert res.state == "DRIVE"
    # the replayed run is a recording of its own: replaying it gives the same again
    again = RP.replay(out).compare()
    assert again["bit_for_bit"] and again["recorded"] == f["recorded"]


def test_replay_with_another_option_commands_otherwise(run):
    f = RP.replay(run[0], {"lead_s": 0.0}).compare()
    assert f["replayed"] == f["recorded"] and f["matched_stamps"] == f["recorded"]
    assert f["identical"] < f["recorded"] // 2
    assert 0.05 < f["max_set_point_diff_pulses"] < 5  # no lead: behind by ~20 ms of motion


def test_plot_from_a_recording(run, tmp_path):
    s = plot.read_series(run[0])
    assert len(s.truth) > 100 and len(s.setpoints) > 300 and len(s.attitude) > 300
    assert all(len(s.position[leg]) > 50 for leg in range(1, 7))
    png = tmp_path / "run.png"
    assert plot.main([run[0], "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_shipped_layout_is_the_built_one():
    with open(layout.LAYOUT_JSON) as f:
        shipped = json.load(f)
    assert shipped == json.loads(layout.layout_json())
    text = json.dumps(shipped)
    for topic in ("/attitude", "/scene", "stewart/setpoints", "P_Controller_State"):
        assert topic in text


# -- live ------------------------------------------------------------------------------------------
def test_a_websocket_client_receives_the_channels_live(run):
    """foxglove-sdk's server fed with the recorded run's messages; a client speaking Foxglove's
    WebSocket protocol (the `websockets` package) subscribes to what it advertises."""
    _, _, msgs, order, _ = _read(run[0])
    want = {
        "stewart/imu",
        "stewart/setpoints",
        "stewart/M1/P_Controller_State",
        "/attitude",
        "/platform/pose",
        "/tf",
        "/scene",
    }
    sink = FoxgloveSink("127.0.0.1", 0)
    rec = R.Recorder([sink])
    stop = threading.Event()

    first = next(k for k, (topic, _) in enumerate(order) if topic == "stewart/setpoints")
    drive = [(t, d) for t, d in order[first : first + 2000] if t.startswith("stewart/")]

    def feed():  # 2000 messages of DRIVE, again and again, until the client has them all
        for _ in range(50):
            for topic, data in drive:
                if stop.is_set():
                    return
                rec.message(topic, data, time.time_ns())
            time.sleep(0.01)

    async def client():
        got = collections.Counter()
        subs = {}
        async with websockets.connect(
            "ws://127.0.0.1:%d" % sink.port, subprotocols=["foxglove.sdk.v1"], close_timeout=1
        ) as ws:
            assert json.loads(await ws.recv())["op"] == "serverInfo"
            threading.Thread(target=feed, daemon=True).start()
            while not want <= {t for t, n in got.items() if n}:
                m = await asyncio.wait_for(ws.recv(), 30)
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "advertise":
                        new = [c for c in d["channels"] if c["topic"] not in subs.values()]
                        for c in new:
                            assert c["schemaName"] and c["encoding"] in ("json", "protobuf")
                            subs[c["id"]] = c["topic"]
                        await ws.send(
                            json.dumps(
                                {
                                    "op": "subscribe",
                                    "subscriptions": [
                                        {"id": c["id"], "channelId": c["id"]} for c in new
                                    ],
                                }
                            )
                        )
                elif m[0] == 1:  # message data: opcode, subscription id, log time, payload
                    sub_id, _log = struct.unpack_from("<IQ", m, 1)
                    got[subs[sub_id]] += 1
                    if subs[sub_id] == "stewart/imu":
                        assert json.loads(m[13:])["header"]["frame_id"] == "imu_bno055"
            stop.set()
        return got

    try:
        got = asyncio.run(client())
    finally:
        stop.set()
        rec.close()
    assert want <= set(got)


# -- the recorder on a real broker -----------------------------------------------------------------
def test_a_recorder_under_a_1khz_load_drops_nothing(mosquitto, tmp_path):

    path = str(tmp_path / "load.mcap")
    rec = R.open_recorder(path, prefix="load")
    ready = threading.Event()
    stop = threading.Event()
    result = {}
    t = threading.Thread(
        target=lambda: result.setdefault(
            "n", R.record(mosquitto.host, mosquitto.port, rec, "load", ready=ready, stop=stop)
        )
    )
    t.start()
    assert ready.wait(10)
    pub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="load-publisher")
    pub.connect(mosquitto.host, mosquitto.port)
    pub.loop_start()
    n = 3000  # 3 s at 1 kHz
    t0 = time.monotonic()
    infos = []
    for k in range(n):
        body = {
            "header": {"seq": k, "stamp": k / 1000.0, "frame_id": "imu_bno055"},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        }
        infos.append(pub.publish("load/imu", json.dumps(body), qos=1))
        delay = t0 + (k + 1) / 1000.0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    for info in infos:
        info.wait_for_publish(10)
    deadline = time.monotonic() + 20
    while rec.recorder.received < n and time.monotonic() < deadline:
        time.sleep(0.05)
    stop.set()
    t.join(20)
    pub.loop_stop()
    pub.disconnect()
    rec.close()
    assert result["n"] == n
    _, _, msgs, _, _ = _read(path)
    seqs = [json.loads(d)["header"]["seq"] for _, _, d in msgs["load/imu"]]
    assert seqs == list(range(n))  # count in = count out, in order
    assert len(msgs["/attitude"]) == n


def test_rotated_files_replay_as_one_run(run, tmp_path):
    """Files rotate by size; every part carries the run's metadata; the parts together replay
    exactly as the one file."""
    path = str(tmp_path / "part.mcap")
    sink = McapSink(path, max_bytes=40_000, chunk_size=16_000)
    for name, fields in RP.metadata([run[0]]).items():  # as the tap does: before the messages
        sink.set_metadata(name, fields)
    for topic, _, log_ns, data in RP.messages([run[0]]):
        if topic.startswith("stewart/") or topic == C.POLL.topic:
            spec = (
                C.POLL
                if topic == C.POLL.topic
                else C.json_spec(topic, *C.mqtt_schema(topic[len("stewart/") :]))
            )
            sink.write(spec, data, log_ns, log_ns, 0)
    sink.close()
    assert len(sink.paths) >= 3
    assert all("controller" in RP.metadata([p]) for p in sink.paths)
    f = RP.replay(sink.paths).compare()
    assert f["bit_for_bit"] and f["recorded"] > 300


def _record_lockstep(recording, ms, truth=False):
    """`recording` around the controller of a lockstep platform: boot, home, park, drive, `ms`
    more (and the ground truth, with truth=True); closed at the end."""
    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(
            sea.SineSea(),
            recording.wrap(lambda pub, now: PlatformController(pub, now, {})),
            hop_ms=10,
            seed=4,
        )
        try:
            p.start()
            p.ls.run(ms)
            if truth:
                recording.truth(p.truth.rows)
        finally:
            p.close()
            recording.close()


def test_the_controller_process_recording_replays_too(tmp_path):
    """RunRecording (what tools.rig.controller --record and ./demo use: the recorder in a
    process of its own) around a lockstep run: the file is complete after close() and replays
    bit for bit."""
    path = str(tmp_path / "proc.mcap")
    _record_lockstep(RunRecording(path, run={"source": "lockstep"}), 1000, truth=True)
    f = RP.replay(path).compare()
    assert f["bit_for_bit"] and f["recorded"] > 50
    assert RP.metadata([path])["run"]["source"] == "lockstep"


def test_the_record_command_keeps_retained_statuses_and_the_run_notes(mosquitto, tmp_path):

    pub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="retainer")
    pub.connect(mosquitto.host, mosquitto.port)
    pub.loop_start()
    status = {
        "online": True,
        "node": "motor9",
        "kind": "motor",
        "state": "IDLE",
        "version": "9.9.9",
    }
    pub.publish("cli/node/motor9/status", json.dumps(status), qos=1, retain=True).wait_for_publish(
        5
    )
    path = str(tmp_path / "cli.mcap")
    with contextlib.redirect_stdout(io.StringIO()):
        assert (
            R.main(
                [
                    "--broker",
                    "%s:%d" % (mosquitto.host, mosquitto.port),
                    "--prefix",
                    "cli",
                    "--seconds",
                    "1",
                    "--out",
                    path,
                    "--note",
                    "sea=harbour",
                ]
            )
            == 0
        )
    pub.publish("cli/node/motor9/status", b"", qos=1, retain=True).wait_for_publish(5)
    pub.loop_stop()
    pub.disconnect()
    _, meta, msgs, _, schemas = _read(path)
    assert [json.loads(d) for _, _, d in msgs["cli/node/motor9/status"]] == [status]
    assert schemas["cli/node/motor9/status"][0].name == "stewart/NodeStatus"
    assert meta["run"]["sea"] == "harbour"
    assert json.loads(meta["boards"]["motor9"])["version"] == "9.9.9"


def test_a_payload_that_is_not_json_goes_to_invalid():
    class Sink:
        def __init__(self):
            self.got = []

        def write(self, spec, data, log_time_ns, publish_time_ns, sequence):
            self.got.append((spec.topic, spec.schema_name, json.loads(data), sequence))

        def close(self):
            pass

    sink = Sink()
    rec = R.Recorder([sink], derive=False)
    rec.message("stewart/imu", b"\xff not json", 5)
    rec.message("stewart/node/imu/error", b'["a list"]', 6)
    rec.message("stewart/node/imu/error", b'{"error": "bad"}', 7)
    assert sink.got == [
        (
            "/invalid",
            "stewart/InvalidPayload",
            {"topic": "stewart/imu", "payload": "\ufffd not json"},
            1,
        ),
        (
            "/invalid",
            "stewart/InvalidPayload",
            {"topic": "stewart/node/imu/error", "payload": '["a list"]'},
            2,
        ),
        ("stewart/node/imu/error", "stewart/Error", {"error": "bad"}, 3),
    ]


def test_replay_is_exact_when_the_clock_moves_within_a_call(tmp_path):
    """In real time the clock moves while the core works on a message (it reads it more than
    once per call): the tap holds it still per call, so the recording still replays exactly.
    (Failed before the hold: the demo's recording replayed 20 of 396 set points identically.)"""
    path = str(tmp_path / "moving.mcap")
    rec = R.Recorder([McapSink(path)])
    tap = ControllerTap(rec, base_ns=BASE_NS)
    make = tap.wrap(lambda pub, now: PlatformController(pub, now, {}))
    rng = random.Random(1)
    late = [0.0]

    def moving(now):  # every read of the clock comes 0-200 µs after the last (a loaded host)
        def f():
            late[0] += rng.uniform(0.0, 2e-4)
            return now() + late[0]

        return f

    with contextlib.redirect_stdout(io.StringIO()):
        p = Platform(sea.SineSea(), lambda pub, now: make(pub, moving(now)), hop_ms=10, seed=5)
        try:
            p.start()
            p.ls.run(1000)
        finally:
            p.close()
            rec.close()
    f = RP.replay(path).compare()
    assert f["recorded"] > 50 and f["bit_for_bit"], f


def test_the_controllers_record_option_rotates_too(tmp_path):
    """tools.rig.controller --record FILE --rotate-mb MB (as the record command): the
    controller's own recording is rotated by size into parts that replay as one run."""
    from tools.rig.controller import cli as controller_cli
    from tools.rig.recording.tap import rotation

    path = str(tmp_path / "ctl.mcap")
    args = controller_cli.build_parser().parse_args(
        ["--broker", "h:1", "--record", path, "--rotate-mb", "0.05"]
    )
    assert rotation(args) == {"max_bytes": 50_000, "max_seconds": None}
    with pytest.raises(SystemExit), contextlib.redirect_stderr(io.StringIO()):
        controller_cli.build_parser().parse_args(["--record", path, "--rotate-min", "0"])
    _record_lockstep(RunRecording(path, run={"source": "lockstep"}, **rotation(args)), 2000)
    n = len(list(tmp_path.glob("ctl*.mcap")))
    assert n >= 2
    parts = [path] + [str(tmp_path / ("ctl.%d.mcap" % k)) for k in range(1, n)]  # in order
    f = RP.replay(parts).compare()
    assert f["bit_for_bit"] and f["recorded"] > 50
