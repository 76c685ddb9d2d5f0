"""`stewart` (tools/rig/cli.py) and its error paths: serial ports missing / no permission /
busy, a monitor on a port that never appears, deploy's dry run and a closed pipe, flash's
MicroPython check, help texts, the embedded broker's first screen, the board image's version,
and Mosquitto reading the files `stewart site mosquitto` writes after dropping to its user."""

import json
import os
import pathlib
import pty
import shutil
import subprocess
import sys

import pytest

from tools.rig import flash, image, serial_ports, site, version

REPO = pathlib.Path(__file__).resolve().parent.parent
THESIS = REPO / "site" / "thesis-rig.json"
SECRETS = {
    "wifi": {"password": "w"},
    "mqtt": {u: "pw-" + u for u in ("motor1", "motor2", "motor3", "imu", "imu2", "host")},
}


def stewart(*args, cwd=REPO, stdin=subprocess.DEVNULL, timeout=120, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "tools.rig.cli"] + list(args),
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=stdin,
        env=dict(os.environ, PYTHONPATH=str(REPO), **(env or {})),
        **kw,
    )


@pytest.fixture
def secrets(tmp_path):
    path = tmp_path / "thesis-rig.secrets.json"
    path.write_text(json.dumps(SECRETS))
    return path


# --- serial ports ---------------------------------------------------------------------------


@pytest.fixture
def tty():
    """A real character device: the slave end of a pseudo terminal."""
    master, slave = pty.openpty()
    path = os.ttyname(slave)
    yield path
    os.close(slave)
    os.close(master)


def test_a_missing_port_lists_the_ports_that_exist():
    why = serial_ports.diagnose("/dev/ttyUSB97")
    assert why.startswith("/dev/ttyUSB97 does not exist")
    here = [p.name for p in serial_ports.list_ports()]
    assert ("ports on this host: " + ", ".join(here)) in why if here else "none" in why


def test_a_port_without_permission_names_the_group(tty):
    os.chown(tty, 0, 0)
    os.chmod(tty, 0o660)
    code = "from tools.rig import serial_ports; print(serial_ports.diagnose(%r))" % tty
    r = subprocess.run(
        [
            "setpriv",
            "--reuid=nobody",
            "--regid=nogroup",
            "--clear-groups",
            sys.executable,
            "-c",
            code,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        timeout=30,
    )
    if r.returncode != 0 and "setpriv" in r.stderr:
        pytest.skip("cannot drop privileges here: %s" % r.stderr.strip())
    assert "no permission to open %s (it belongs to group root)" % tty in r.stdout, r.stderr
    assert "usermod -aG root" in r.stdout


def test_a_busy_port_names_the_program(tty):
    holder = subprocess.Popen(["sleep", "60"], stdin=open(tty, "rb"))
    try:
        why = serial_ports.diagnose(tty)
        assert why == (
            "%s is in use by sleep (pid %d): stop it (a monitor, a serial terminal, "
            "another deploy) and try again" % (tty, holder.pid)
        )
    finally:
        holder.kill()
        holder.wait()
    assert serial_ports.diagnose(tty) is None


def test_ports_lists_by_id_names(tmp_path, tty):
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    (by_id / "usb-Silicon_Labs_CP2102_0001-if00-port0").symlink_to(tty)
    assert serial_ports.by_id_names(by_id) == {
        os.path.realpath(tty): str(by_id / "usb-Silicon_Labs_CP2102_0001-if00-port0")
    }
    r = stewart("ports")
    assert r.returncode == 0 and r.stdout.strip(), r.stderr


def test_monitor_on_a_port_that_never_appears_ends_with_1():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.rig.monitor",
            "--port",
            "motor1=/dev/ttyUSB97",
            "--seconds",
            "1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1
    assert "motor1 | -- /dev/ttyUSB97: cannot open: /dev/ttyUSB97 does not exist" in r.stdout
    assert "monitor: motor1 never connected on /dev/ttyUSB97" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "tools.rig.monitor", "--port", "/dev/ttyUSB97", "--wait", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "no board connected within 1 s" in r.stderr


# --- deploy ---------------------------------------------------------------------------------


def test_deploy_dry_run_names_no_deleted_directory(tmp_path, secrets):
    r = stewart("deploy", "--site", str(THESIS), "--secrets", str(secrets), "--dry-run", "motor1")
    assert r.returncode == 0, r.stderr
    assert "fs cp IMAGE/common/link.py :common/link.py" in r.stdout
    assert "/tmp/deploy-" not in r.stdout and "IMAGE: each board's image" in r.stdout
    stage = tmp_path / "stage"
    r = stewart(
        "deploy",
        "--site",
        str(THESIS),
        "--secrets",
        str(secrets),
        "--dry-run",
        "motor1",
        "--stage",
        str(stage),
    )
    assert r.returncode == 0, r.stderr
    assert "fs cp %s/motor1/common/link.py :common/link.py" % stage in r.stdout
    assert (stage / "motor1" / "common" / "link.py").is_file()  # the commands can be run


def test_deploy_dry_run_without_secrets_plans_with_masked_passwords(tmp_path):
    site_path = tmp_path / "rig.json"
    shutil.copyfile(THESIS, site_path)
    r = stewart("deploy", "--site", str(site_path), "--dry-run", "imu")
    assert r.returncode == 0, r.stderr
    assert "rig.secrets.json not found" in r.stderr and "*** for the passwords" in r.stderr


def test_a_closed_pipe_ends_quietly(secrets):
    for args in (
        ["deploy", "--site", str(THESIS), "--secrets", str(secrets), "--dry-run"],
        ["--help"],
    ):
        p = subprocess.Popen(
            [sys.executable, "-m", "tools.rig.cli"] + args,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=dict(os.environ, PYTHONPATH=str(REPO)),
        )
        p.stdout.readline()  # `| head -1`
        p.stdout.close()
        err = p.stderr.read().decode()
        p.wait(timeout=60)
        assert "Traceback" not in err and "BrokenPipeError" not in err, err
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.rig.deploy",
            "--site",
            str(THESIS),
            "--secrets",
            str(secrets),
            "--dry-run",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        timeout=60,
    )
    assert r.returncode == 0


def test_a_bad_site_is_one_clean_line_per_problem(tmp_path):
    raw = json.loads(THESIS.read_text())
    raw["motor"]["motion"]["v_maxmm_s"] = 80
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    for args in (
        ["site", "check", str(path)],
        ["deploy", "--site", str(path), "--dry-run"],
        ["stop", "--site", str(path)],
    ):
        r = stewart(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert "motor.motion: unknown key 'v_maxmm_s'" in r.stderr and "Traceback" not in r.stderr


# --- flash ----------------------------------------------------------------------------------


def fake_image(tmp_path, banner):
    path = tmp_path / "fw.bin"
    path.write_bytes(b"\xe9\x05\x02\x20" + b"\x00" * 100 + banner + b"\x00" * 100)
    return path


def test_flash_checks_the_micropython_version(tmp_path):
    ok = fake_image(tmp_path, b"MicroPython v1.24.1 on 2024-11-29; Generic ESP32 module")
    assert flash.check_image(ok) == "v1.24.1 (2024-11-29)"
    r = stewart("flash", "/dev/ttyUSB0", str(ok), "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "-m esptool --chip esp32 --port /dev/ttyUSB0 erase-flash" in r.stdout
    assert "write-flash -z 0x1000 %s" % ok in r.stdout
    old = fake_image(tmp_path, b"MicroPython v1.19.1 on 2022-06-18; ESP32 module")
    r = stewart("flash", "/dev/ttyUSB0", str(old), "--dry-run")
    assert r.returncode == 1 and "v1.19.1" in r.stderr and "needs v1.22 or later" in r.stderr
    junk = fake_image(tmp_path, b"nothing to see")
    r = stewart("flash", "/dev/ttyUSB0", str(junk), "--dry-run")
    assert r.returncode == 1 and "is not a MicroPython image" in r.stderr


def test_flash_refuses_a_missing_port_before_esptool(tmp_path):
    ok = fake_image(tmp_path, b"MicroPython v1.24.1 on 2024-11-29; Generic ESP32 module")
    r = stewart("flash", "/dev/ttyUSB97", str(ok))
    assert r.returncode == 1 and "/dev/ttyUSB97 does not exist" in r.stderr


def test_esptool_is_the_pinned_one():
    r = subprocess.run(
        [sys.executable, "-m", "esptool", "version"], capture_output=True, text=True, timeout=60
    )
    pinned = [
        ln
        for ln in (REPO / "requirements.txt").read_text().splitlines()
        if ln.startswith("esptool==")
    ][0].split("==")[1]
    assert r.returncode == 0 and pinned in r.stdout, r.stdout + r.stderr


# --- help, version --------------------------------------------------------------------------


def test_help_texts():
    r = stewart("--help")
    assert r.returncode == 0
    for name in (
        "stop",
        "cmd",
        "jog",
        "calibrate",
        "ports",
        "flash",
        "site",
        "run",
        "deploy",
        "monitor",
        "record",
        "replay",
        "plot",
        "demo",
    ):
        assert "\n    %s " % name in r.stdout or "\n    %s\n" % name in r.stdout, name
    for args in (
        ["stop"],
        ["cmd"],
        ["jog"],
        ["calibrate"],
        ["flash"],
        ["site", "mosquitto"],
        ["deploy"],
        ["monitor"],
        ["run"],
        ["record"],
        ["replay"],
        ["plot"],
        ["demo"],
    ):
        r = stewart(*args, "--help")
        assert r.returncode == 0, (args, r.stderr)
        assert "usage: stewart %s" % args[0] in r.stdout, r.stdout
        assert "(default: None)" not in r.stdout and ".py" not in r.stdout.split("\n")[0]
    r = subprocess.run(
        [sys.executable, "-m", "tools.dev.checks", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and "unknown check" not in r.stderr and "mpy" in r.stdout


def test_version_names_the_commit():
    r = stewart("--version")
    assert r.returncode == 0
    commit = subprocess.run(
        ["git", "rev-parse", "--short=7", "HEAD"], cwd=REPO, capture_output=True, text=True
    ).stdout.strip()
    assert r.stdout.startswith("stewart 0.2.0+g%s" % commit), r.stdout
    assert version.RELEASE in (REPO / "pyproject.toml").read_text()


def test_the_image_carries_the_version(tmp_path):
    dest = image.build("motor", {"node": "motor1"}, tmp_path / "img")
    text = (dest / "common" / "version.py").read_text()
    assert "VERSION = %r" % version.describe() in text
    assert not (dest / ".version.py").exists()
    assert 'VERSION = "dev"' in (image.FIRMWARE / "common" / "version.py").read_text()
    mpy = image.build("imu", {"node": "imu"}, tmp_path / "mpy", mpy=True, version_text="9.9")
    assert (mpy / "common" / "version.mpy").is_file()


# --- the embedded broker's first screen -----------------------------------------------------


def test_a_port_probe_is_no_error_on_the_embedded_broker(caplog):
    import logging
    import socket
    import time

    from tools.dev import brokers

    caplog.set_level(logging.INFO, logger="amqtt")
    with brokers.start_embedded() as b:
        socket.create_connection((b.host, b.port), timeout=5).close()  # the demo's probe
        bad = socket.create_connection((b.host, b.port), timeout=5)
        bad.sendall(b"\x30\x00")  # a PUBLISH before CONNECT: a real protocol error
        time.sleep(0.5)
        bad.close()
        time.sleep(0.3)
    texts = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert not any("No data to decode MQTT packet fixed header" in t for t in texts), texts
    assert any("CONNECT" in t or "Invalid" in t or "Failed" in t for t in texts), texts


# --- Mosquitto, started as root with the generated files ------------------------------------


def test_mosquitto_as_root_reads_the_generated_files(secrets):
    import grp
    import tempfile
    import uuid

    from tools.dev import brokers
    from tools.rig import mosquitto

    if os.geteuid() != 0:
        pytest.skip("needs root (Mosquitto drops from root to its own user)")
    try:
        grp.getgrnam("mosquitto")
    except KeyError:
        pytest.skip("no mosquitto user and group (Debian's mosquitto package makes them)")
    exe = brokers.find_mosquitto()
    if exe is None:
        pytest.skip("mosquitto is not installed")
    s = site.load(THESIS, secrets)
    base = pathlib.Path(tempfile.mkdtemp(prefix="stewart-etc-"))  # as /etc: others may enter
    os.chmod(base, 0o755)
    try:
        out = base / "stewart"
        conf = mosquitto.write(s, out)
        gid = grp.getgrnam("mosquitto").gr_gid
        for p, mode in ((out, 0o750), (out / "passwd", 0o640), (out / "acl", 0o640)):
            st = p.stat()
            assert (st.st_mode & 0o777, st.st_uid, st.st_gid) == (mode, 0, gid), p
        port = brokers.free_port()
        text = conf.read_text().replace("listener 1883", "listener %d 127.0.0.1" % port)
        main = base / "mosquitto.conf"
        main.write_text("user mosquitto\npersistence false\nlog_dest stderr\n" + text)
        os.chmod(main, 0o644)
        proc = subprocess.Popen(
            [exe, "-c", str(main)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        try:
            up = brokers.wait_port("127.0.0.1", port, 5, alive=lambda: proc.poll() is None)
            assert up, proc.communicate(timeout=5)[0]
            import paho.mqtt.client as mqtt

            rc = {}
            c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=uuid.uuid4().hex)
            c.username_pw_set("host", SECRETS["mqtt"]["host"])
            c.on_connect = lambda cl, u, f, reason, p: rc.setdefault("rc", reason)
            c.connect("127.0.0.1", port)
            c.loop_start()
            for _ in range(100):
                if "rc" in rc:
                    break
                __import__("time").sleep(0.05)
            c.loop_stop()
            c.disconnect()
            assert "rc" in rc and not rc["rc"].is_failure, rc
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_an_existing_directory_keeps_its_mode(tmp_path, secrets):
    from tools.rig import mosquitto

    out = tmp_path / "etc"
    out.mkdir(mode=0o755)
    os.chmod(out, 0o755)
    mosquitto.write(site.load(THESIS, secrets), out)
    assert out.stat().st_mode & 0o777 == 0o755
    want = 0o640 if mosquitto.broker_group() is not None else 0o600
    assert (out / "passwd").stat().st_mode & 0o777 == want
    assert (out / "acl").stat().st_mode & 0o777 == want
