"""The bring-up commands (`stewart stop|cmd|jog|calibrate`, tools/rig/bringup.py) against
emulated boards in real time (host_emulator.run, the firmware unmodified) over a real
Mosquitto, through the contract's topics; and the version every board reports."""

import json
import re

import pytest

from tools.dev.realtime import BoardProcess, Host, StepTimeout, board_config, imu_config
from tools.rig import cli, version

SECRETS = {"wifi": {"password": "emulated"}, "mqtt": {"motor1": "m1", "imu": "i", "host": "h"}}
PARK, TOL = 100.0, 3.0


@pytest.fixture(scope="module")
def rig(mosquitto, tmp_path_factory):
    """motor1 (legs 1, 2) and the IMU board running, and a site file naming them."""
    tmp = tmp_path_factory.mktemp("bringup")
    raw = {
        "rig": "bench",
        "broker": {"host": mosquitto.host, "port": mosquitto.port},
        "wifi": {"ssid": "emulated-ap"},
        "boards": [
            {"node": "motor1", "kind": "motor", "legs": [1, 2], "port": "socket://127.0.0.1:1"},
            {"node": "imu", "kind": "imu", "port": "socket://127.0.0.1:2"},
        ],
    }
    path = tmp / "bench.json"
    path.write_text(json.dumps(raw))
    (tmp / "bench.secrets.json").write_text(json.dumps(SECRETS))
    motor = BoardProcess(board_config(mosquitto.host, mosquitto.port), start_mm=(4.0, 6.0))
    imu = BoardProcess(imu_config(mosquitto.host, mosquitto.port), extra_args=("--sea", "still"))
    host = Host(mosquitto.host, mosquitto.port, client_id="test-bringup")
    try:
        host.wait(
            lambda: (
                host.status("motor1").get("state") == "START"
                and host.status("imu").get("state") == "RUN"
            ),
            30,
            "both boards up",
        )
        yield str(path), host
    except StepTimeout as e:
        pytest.fail("%s\n--- motor1 ---\n%s\n--- imu ---\n%s" % (e, motor.console(), imu.console()))
    finally:
        host.close()
        motor.close()
        imu.close()


def stewart(capsys, *args):
    rc = cli.main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_boards_report_the_tools_version(rig):
    _, host = rig
    assert host.status("motor1")["version"] == version.describe()
    assert host.status("imu")["version"] == version.describe()
    assert re.fullmatch(r"\d+\.\d+\.\d+\+(g[0-9a-f]{7}(\.dirty)?|unknown)", version.describe())


def test_bring_up_sequence(rig, capsys):
    site, host = rig
    # Not homed: jog and idle are refused, each with what to do.
    rc, out, err = stewart(capsys, "jog", "1", "20", "--site", site, "--hold", "0")
    assert rc == 1 and "jog needs motor1 homed and in IDLE" in err
    assert "stewart cmd motor1 home" in err
    rc, out, err = stewart(capsys, "cmd", "motor1", "idle", "--site", site)
    assert rc == 1 and "motor1 refused idle: " in out and "not homed" in out, out
    # An IMU board has no home: refused here, before anything is sent.
    rc, out, err = stewart(capsys, "cmd", "imu", "home", "--site", site)
    assert rc == 1 and "imu is an imu board: its commands are calibrate, reset" in err

    rc, out, err = stewart(capsys, "cmd", "motor1", "home", "--site", site)
    assert rc == 0, out + err
    host.wait(
        lambda: host.status("motor1").get("state") == "IDLE" and host.parked([1, 2], PARK, TOL),
        30,
        "homed and parked",
    )

    # A jog beyond the soft range is refused; one inside moves only that leg.
    rc, out, err = stewart(capsys, "jog", "2", "400", "--site", site, "--hold", "0")
    assert rc == 1 and "outside its soft range 0..354" in err, err
    rc, out, err = stewart(capsys, "jog", "1", "20", "--site", site, "--hold", "0.5")
    assert rc == 0, out + err
    m = re.search(r"leg 1 at ([\d.]+) pulses \(target (\d+)\)", out)
    assert m and abs(float(m.group(1)) - int(m.group(2))) <= 1.0, out
    assert 118 <= int(m.group(2)) <= 122, out
    assert "motor1 back to IDLE" in out
    assert abs(host.p_state(2)["process_value"] - PARK) <= TOL  # the other leg stayed
    host.wait(lambda: host.status("motor1").get("state") == "IDLE", 5, "IDLE after the jog")

    # stop: every board to standstill, confirmed.
    rc, out, err = stewart(capsys, "stop", "--site", site)
    assert rc == 0 and "stopped   motor1: IDLE, homed, halted: stop" in out, out + err
    rc, out, err = stewart(capsys, "cmd", "motor1", "idle", "--site", site)
    assert rc == 0 and "motor1 idle: motor1: IDLE, homed" in out, out


def test_calibrate_imu(rig, capsys):
    site, host = rig
    # The emulated chip, started with the thesis' offsets, confirms its calibration (3/3/3/3).
    rc, out, err = stewart(capsys, "calibrate", "imu", "--site", site, "--timeout", "20")
    assert rc == 0 and "sys 3 gyro 3 accel 3 mag 3" in out, out + err
    assert "offsets stored on the board" in out and '"source": "stored"' in out
    host.wait(lambda: host.status("imu").get("offsets") == "stored", 5, "stored offsets")
    rc, out, err = stewart(capsys, "calibrate", "imu", "--site", site, "--force")
    assert rc == 0 and "offsets stored on the board" in out, out + err
    rc, out, err = stewart(capsys, "cmd", "imu", "calibrate", "--defaults", "--site", site)
    assert rc == 0, out + err


def test_stop_without_a_broker_says_where_it_looked(tmp_path, capsys):
    path = tmp_path / "r.json"
    path.write_text(
        json.dumps(
            {
                "broker": {"host": "127.0.0.1", "port": 1},
                "boards": [{"node": "m", "kind": "motor", "legs": [1, 2], "port": "/dev/null"}],
            }
        )
    )
    (tmp_path / "r.secrets.json").write_text(json.dumps({"mqtt": {"host": "h"}}))
    rc, out, err = stewart(capsys, "stop", "--site", str(path))
    assert rc == 1 and "cannot reach the broker at 127.0.0.1:1" in err


def test_stop_with_the_template_secrets_names_the_file(tmp_path, capsys):
    path = tmp_path / "r.json"
    path.write_text(
        json.dumps(
            {
                "broker": {"host": "127.0.0.1", "port": 1},
                "boards": [{"node": "m", "kind": "motor", "legs": [1, 2], "port": "/dev/null"}],
            }
        )
    )
    (tmp_path / "r.secrets.json").write_text(json.dumps({"mqtt": {"host": "CHANGE-ME"}}))
    rc, out, err = stewart(capsys, "stop", "--site", str(path))
    assert rc == 2 and "r.secrets.json" in err and "CHANGE-ME" in err
