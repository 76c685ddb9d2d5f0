"""tools/rig/deploy.py end to end, without hardware: the real `mpremote` copies into an emulated
ESP32 (host_emulator/serial_board.py, reached at socket://127.0.0.1:PORT and speaking
MicroPython's raw REPL), which then boots the deployed main.py and joins a Mosquitto started
with the rig's configuration (mosquitto/stewart.conf, per-node users, ACL)."""

import json
import pathlib
import re
import subprocess
import sys
import threading
import uuid

import pytest

from tools.dev import brokers
from host_emulator.serial_board import SerialBoardProcess
from tools.rig import deploy, image, site

REPO = pathlib.Path(__file__).resolve().parent.parent
SECRETS = {
    "wifi": {"password": "emulated"},
    "mqtt": {"motor1": "motor1-pw", "host": "host-pw"},
    "update_key": "5a" * 32,  # docs/UPDATES.md: deploy puts it on the board as update.key
}
TIMEOUT = 15.0  # guards only


def run(module, *args, timeout=180):
    return subprocess.run(
        [sys.executable, "-m", module] + list(args),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def make_site(tmp, url, broker_port, secrets=SECRETS, name="bench"):
    raw = {
        "rig": name,
        "broker": {"host": "127.0.0.1", "port": broker_port},
        "wifi": {"ssid": "emulated-ap"},
        "boards": [{"node": "motor1", "kind": "motor", "legs": [1, 2], "port": url}],
    }
    path = tmp / ("%s.json" % name)
    path.write_text(json.dumps(raw))
    (tmp / ("%s.secrets.json" % name)).write_text(json.dumps(secrets))
    return path


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    """Mosquitto with the rig's configuration for a one-board site (motor1 and host)."""
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    tmp = tmp_path_factory.mktemp("broker")
    path = make_site(tmp, "socket://127.0.0.1:1", 1)
    b = brokers.start_site_broker(site.load(path), tmp / "mosquitto")
    yield b
    b.stop()


@pytest.fixture
def board(tmp_path):
    boards = []

    def make(*extra):
        b = SerialBoardProcess(tmp_path / "flash", name="motor1", extra_args=extra)
        b.plug()
        boards.append(b)
        return b

    yield make
    for b in boards:
        b.stop()


def retained_status(broker, node):
    """The broker's retained status of `node` (None if none), seen by the controller user."""
    import paho.mqtt.client as mqtt

    got, done = {}, threading.Event()
    marker = "stewart/test/" + uuid.uuid4().hex

    def on_connect(c, u, f, rc, p):
        c.subscribe([("stewart/node/%s/status" % node, 0), (marker, 0)])

    def on_subscribe(c, u, mid, rcs, p):
        c.publish(marker, b"m")  # retained messages come before it

    def on_message(c, u, msg):
        if msg.topic == marker:
            done.set()
        else:
            got["status"] = json.loads(msg.payload)

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="t-" + uuid.uuid4().hex)
    c.username_pw_set("host", SECRETS["mqtt"]["host"])
    c.on_connect, c.on_subscribe, c.on_message = on_connect, on_subscribe, on_message
    c.connect(broker.host, broker.port)
    c.loop_start()
    try:
        assert done.wait(TIMEOUT), "no answer from the broker"
    finally:
        c.disconnect()
        c.loop_stop()
    return got.get("status")


def flash_matches_image(flash, site_path):
    s = site.load(site_path)
    # The same version text as the deploy stamped (a commit made meanwhile changes it).
    stamped = re.search(r"VERSION = '([^']+)'", (flash / image.VERSION_FILE).read_text())
    want = image.listing(
        image.build(
            "motor",
            s.board_json("motor1"),
            flash.parent / "expected",
            version_text=stamped.group(1),
            key=s.update_key(required=False),
        )
    )
    have = image.listing(flash)
    return all(have.get(p) == v for p, v in want.items())


def test_dry_run_prints_the_plan_and_touches_nothing(tmp_path):
    secrets = tmp_path / "s.json"
    secrets.write_text(
        json.dumps(
            {
                "wifi": {"password": "w"},
                "mqtt": {u: "x" for u in ("motor1", "motor2", "motor3", "imu", "imu2", "host")},
            }
        )
    )
    r = run(
        "tools.rig.deploy",
        "--site",
        "site/thesis-rig.json",
        "--secrets",
        str(secrets),
        "--dry-run",
        "motor2",
        "imu",
        "--mpy",
    )
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "motor2 (motor, legs 3 4) on /dev/ttyUSB1" in out and "imu (imu) on /dev/ttyUSB3" in out
    assert "connect /dev/ttyUSB1 fs mkdir :common" in out and " + fs cp " in out
    assert "fs sha256sum" in out and "connect /dev/ttyUSB3 reset" in out
    assert "common/link.mpy" in out and "\n    main.py " in out and "\n    main.mpy" not in out
    assert "motor1" not in out.split("deploy report")[0]


def test_image_refuses_emulator_modules(tmp_path):
    em = REPO / "host_emulator" / "machine.py"
    with pytest.raises(image.ImageError, match="emulator"):
        image.check_files([(em, "lib/x.py")])
    fake = tmp_path / "machine.py"
    fake.write_text("")
    for rel in ("machine.py", "network.py", "umqtt/simple.py", "time.mpy"):
        with pytest.raises(image.ImageError, match="shadows MicroPython's built-in"):
            image.check_files([(fake, rel)])
    image.check_files(image.firmware_files("motor"))  # the real firmware passes


def test_deploy_boots_the_board_and_it_joins_the_broker(tmp_path, broker, board):
    flash = tmp_path / "flash"
    (flash / "common").mkdir(parents=True)
    (flash / "machine.py").write_text("# a stale emulator stand-in: shadows the built-in\n")
    (flash / "common" / "old.py").write_text("# a module the firmware no longer has\n")
    (flash / "calibration.json").write_text("{}")  # data the user keeps
    (flash / "image.json").write_text('{"slot": "a"}')  # an update's image: no longer boots
    b = board()
    site_path = make_site(tmp_path, b.url, broker.port)
    r = run("tools.rig.deploy", "--site", str(site_path))
    assert r.returncode == 0, r.stdout + r.stderr + b.log()
    assert "motor1   OK" in r.stdout and "joined the broker" in r.stdout, r.stdout
    assert "removed common/old.py machine.py" in r.stdout
    assert flash_matches_image(flash, site_path)
    assert not (flash / "machine.py").exists() and (flash / "calibration.json").exists()
    assert (flash / "update.key").read_text().strip() == SECRETS["update_key"]
    assert not (flash / "image.json").exists()
    status = retained_status(broker, "motor1")
    assert status and status["online"] is True and status["node"] == "motor1", status

    # monitor shows its console: a soft reboot runs the deployed main.py again
    r = run(
        "tools.rig.monitor",
        "--site",
        str(site_path),
        "--soft-reboot",
        "--until",
        "mqtt: connected",
        "--seconds",
        str(TIMEOUT),
    )
    assert r.returncode == 0, r.stdout + b.log()
    lines = r.stdout.splitlines()
    assert any(ln.endswith("motor1 | MPY: soft reboot") for ln in lines), r.stdout
    assert any("motor1 | " in ln and "boots in START, legs [1, 2]" in ln for ln in lines)

    # a second deploy copies only what changed (main.py: removed first, copied last)
    r = run("tools.rig.deploy", "--site", str(site_path), "--no-reset")
    assert r.returncode == 0, r.stdout + r.stderr
    copied = re.search(r"\((\d+) copied, (\d+) up to date\)", r.stdout)
    assert copied and copied.group(1) == "1" and int(copied.group(2)) > 0, r.stdout


def test_unplugged_during_deploy_then_a_rerun_finishes(tmp_path, broker, board):
    b = board("--unplug-after-writes", "6")
    site_path = make_site(tmp_path, b.url, broker.port)
    r = run("tools.rig.deploy", "--site", str(site_path))
    assert r.returncode == 1
    err = r.stderr + r.stdout
    assert "motor1: FAILED: copy: lost the board on %s" % b.url in err, err
    assert "run deploy again" in err and "stewart deploy --site" in err
    assert b.wait_exit(TIMEOUT) == 3  # it was unplugged
    flash = tmp_path / "flash"
    assert not (flash / "main.py").exists()  # half a deploy never boots
    r = run("tools.rig.deploy", "--site", str(site_path))  # nobody plugged it back in
    assert r.returncode == 1 and "cannot open %s" % b.url in r.stderr, r.stderr
    b.plug([])
    r = run("tools.rig.deploy", "--site", str(site_path))
    assert r.returncode == 0, r.stdout + r.stderr + b.log()
    assert "up to date" in r.stdout and "joined the broker" in r.stdout
    assert flash_matches_image(flash, site_path)


def test_wrong_mqtt_password_is_reported(tmp_path, broker, board):
    b = board()
    wrong = dict(SECRETS, mqtt={"motor1": "not-the-password", "host": "host-pw"})
    site_path = make_site(tmp_path, b.url, broker.port, secrets=wrong)
    r = run("tools.rig.deploy", "--site", str(site_path))
    assert r.returncode == 1
    assert "refused the board's MQTT login" in r.stderr and "motor1" in r.stderr, r.stderr
    assert "not authorised (CONNACK 5)" in r.stderr or "bad user name" in r.stderr
    # in the monitor: the board says so on its console after every boot
    r = run(
        "tools.rig.monitor",
        "--port",
        "motor1=" + b.url,
        "--soft-reboot",
        "--until",
        "mqtt: (bad user name or password|not authorised)",
        "--seconds",
        str(TIMEOUT),
    )
    assert r.returncode == 0, r.stdout + b.log()
    # and in the node's status: it never comes online (a board without a connection cannot
    # publish; the broker holds no online status for it)
    status = retained_status(broker, "motor1")
    assert not (status or {}).get("online"), status


def test_old_micropython_is_refused(tmp_path, broker, board):
    b = board("--mp-version", "1.20.0")
    site_path = make_site(tmp_path, b.url, broker.port)
    r = run("tools.rig.deploy", "--site", str(site_path))
    assert r.returncode == 1
    assert "MicroPython v1.20.0; this firmware needs v1.22 or later" in r.stderr, r.stderr
    assert not (tmp_path / "flash" / "main.py").exists()


def test_deploy_plan_steps():
    """The copy step's order: main.py removed first and copied last; stale modules removed."""
    s = site.load(REPO / "site" / "thesis-rig.json")
    d = deploy.BoardDeploy(s, s.board("motor1"))
    d.stage = pathlib.Path("/stage")
    d.files = {
        "main.py": (1, "a"),
        "board.json": (1, "b"),
        "common/link.py": (1, "c"),
        "motor/node.py": (1, "d"),
    }
    args = d.copy_args(
        {"main.py": 1, "common/old.py": 1, "motor/node.py": 1, "boot.py": 1, "network.py": 1},
        {"common", "motor"},
    )
    cmds = " ".join(args).split(" + ")
    assert cmds[0] == "fs rm :main.py" and cmds[-1] == "fs cp /stage/main.py :main.py"
    assert "fs rm :common/old.py" in cmds and "fs rm :network.py" in cmds
    assert not any("boot.py" in c for c in cmds) and not any("mkdir" in c for c in cmds)


def test_a_board_unplugged_mid_copy_is_not_blamed_on_its_firmware():
    """mpremote on a vanished port also fails to leave the raw REPL: the disconnect is the
    cause, and deploy says so rather than asking whether MicroPython is flashed."""
    s = site.load(REPO / "site" / "thesis-rig.json")
    d = deploy.BoardDeploy(s, s.board("motor1"))
    err = (
        "mpremote: socket disconnected\n"
        "mpremote.transport.TransportError: could not enter raw repl\n"
    )
    r = subprocess.CompletedProcess(["mpremote"], 1, stdout="", stderr=err)
    text = d._explain("copy", r)
    assert "lost the board on /dev/ttyUSB0 in the middle of it" in text, text
    assert "is MicroPython flashed" not in text
    r = subprocess.CompletedProcess(
        ["mpremote"],
        1,
        stdout="",
        stderr="mpremote.transport.TransportError: could not enter raw repl\n",
    )
    assert "is MicroPython flashed on it" in d._explain("survey", r)


def test_the_serial_board_answers_session_after_session(tmp_path, board):
    """A real ESP32 never stops answering: thirty mpremote sessions in a row, each one
    leaving while the board still writes (its prompt after the result), all answered."""
    b = board()
    for i in range(30):
        r = subprocess.run(
            [sys.executable, "-m", "mpremote", "connect", b.url, "eval", "%d*3" % i],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0 and r.stdout.strip() == str(i * 3), "session %d: %s%s%s" % (
            i,
            r.stdout,
            r.stderr,
            b.log(),
        )
