"""tools/rig/site.py: the rig's site configuration, its secrets, board.json and Mosquitto files."""

import json
import pathlib
import subprocess

import pytest

from tools.rig import site

REPO = pathlib.Path(__file__).resolve().parent.parent
THESIS = REPO / "site" / "thesis-rig.json"
SECRETS = {"wifi": {"password": "wifi-secret"},
           "mqtt": {"motor1": "p1", "motor2": "p2", "motor3": "p3", "imu": "pi", "host": "ph"}}


def write_site(tmp_path, raw, secrets=SECRETS, name="rig"):
    path = tmp_path / ("%s.json" % name)
    path.write_text(json.dumps(raw))
    if secrets is not None:
        (tmp_path / ("%s.secrets.json" % name)).write_text(json.dumps(secrets))
    return path


def thesis_raw():
    return json.loads(THESIS.read_text())


@pytest.fixture
def thesis(tmp_path):
    secrets = tmp_path / "thesis-rig.secrets.json"
    secrets.write_text(json.dumps(SECRETS))
    return site.load(THESIS, secrets)


def test_thesis_rig_boards(thesis):
    assert [(b.node, b.kind, b.legs) for b in thesis.boards] == [
        ("motor1", "motor", [1, 2]), ("motor2", "motor", [3, 4]), ("motor3", "motor", [5, 6]),
        ("imu", "imu", None)]
    assert len({b.port for b in thesis.boards}) == 4
    assert thesis.controller_user == "host"
    assert [b.node for b in thesis.select(["imu", "motor1"])] == ["motor1", "imu"]
    assert thesis.select([]) == thesis.select(["all"]) == thesis.boards


def test_board_json_has_the_spec_shape(thesis):
    m = thesis.board_json("motor2")
    assert m["node"] == "motor2" and m["kind"] == "motor" and m["legs"] == [3, 4]
    assert m["wifi"] == {"ssid": "stewart-rig", "password": "wifi-secret"}
    assert m["mqtt"] == {"host": "192.168.1.10", "port": 1883, "prefix": "stewart",
                         "user": "motor2", "password": "p2"}
    assert {"pins", "gains"} <= set(m)
    i = thesis.board_json("imu")
    assert "legs" not in i and i["kind"] == "imu" and i["mqtt"]["user"] == "imu"
    # The firmware accepts what the site makes (its own merge rules).
    import importlib
    import sys
    sys.path.insert(0, str(REPO / "firmware"))
    try:
        from common import config
        defaults = importlib.import_module("motor.defaults")
        mqtt = {"host": "", "port": 0, "user": "", "password": "", "prefix": "",
                "keepalive": 10, "connect_timeout": 0.4}
        config.merge({"node": "", "kind": "", "legs": [], "wifi": {"ssid": "", "password": ""},
                      "mqtt": mqtt,
                      "pins": defaults.PINS, "gains": defaults.GAINS,
                      "motion": defaults.MOTION}, m)
    finally:
        sys.path.remove(str(REPO / "firmware"))


def test_overrides_merge_site_then_board(tmp_path):
    raw = thesis_raw()
    raw["motor"]["gains"] = {"position": {"p": 10.0}}
    raw["boards"][1]["gains"] = {"position": {"i": 1.0}}
    raw["boards"][1]["pins"] = {"enable": 23}
    s = site.load(write_site(tmp_path, raw))
    assert s.board_json("motor1")["gains"] == {"position": {"p": 10.0}}
    assert s.board_json("motor2")["gains"] == {"position": {"p": 10.0, "i": 1.0}}
    assert s.board_json("motor2")["pins"] == {"enable": 23}


@pytest.mark.parametrize("change, message", [
    (lambda r: r["boards"][0].update(kind="stepper"), "unknown board kind 'stepper'"),
    (lambda r: r["boards"][1].update(legs=[2, 3]), "leg 2 is also driven by board motor1"),
    (lambda r: r["boards"][1].update(legs=[3, 7]), "legs must name two legs of 1..6"),
    (lambda r: r["boards"][1].update(node="motor1"), "used twice"),
    (lambda r: r["boards"][1].update(port="/dev/ttyUSB0"), "is also board motor1's"),
    (lambda r: r["boards"][3].update(legs=[1, 2]), "drives no legs"),
    (lambda r: r["boards"][0].update(gains={"velocty": {}}), "unknown key 'velocty'"),
    (lambda r: r["motor"].update(motion={"v_max": 1}), "unknown key 'v_max'"),
    (lambda r: r["boards"][0].update(node="motor/1"), "must be a name"),
    (lambda r: r["broker"].pop("host"), "needs \"host\""),
    (lambda r: r["wifi"].update(password="x"), "the password is a secret"),
    (lambda r: r["boards"][0].pop("port"), "needs \"port\""),
])
def test_validation_names_the_problem(tmp_path, change, message):
    raw = thesis_raw()
    change(raw)
    with pytest.raises(site.SiteError, match=message.replace("(", r"\(").replace(".", r"\.")):
        s = site.load(write_site(tmp_path, raw))
        for b in s.boards:
            s.board_json(b.node)


def test_missing_secrets_file_says_what_to_do(tmp_path):
    s = site.load(write_site(tmp_path, thesis_raw(), secrets=None))
    with pytest.raises(site.SiteError, match="secrets.template.json"):
        s.board_json("motor1")


def test_missing_and_placeholder_secrets(tmp_path):
    sec = json.loads(json.dumps(SECRETS))
    del sec["mqtt"]["motor3"]
    s = site.load(write_site(tmp_path, thesis_raw(), sec))
    s.board_json("motor1")
    with pytest.raises(site.SiteError, match="MQTT password for user 'motor3'"):
        s.board_json("motor3")
    template = json.loads((REPO / "site" / "secrets.template.json").read_text())
    s = site.load(write_site(tmp_path, thesis_raw(), template))
    with pytest.raises(site.SiteError, match="CHANGE-ME"):
        s.board_json("motor1")
    assert set(template["mqtt"]) == {u for u, _ in s.users()}


def test_secrets_are_ignored_by_git():
    r = subprocess.run(["git", "check-ignore", "-q", "site/thesis-rig.secrets.json"], cwd=REPO)
    assert r.returncode == 0
    r = subprocess.run(["git", "check-ignore", "-q", "site/secrets.template.json"], cwd=REPO)
    assert r.returncode == 1


def test_shipped_acl_is_the_generated_one(thesis):
    assert (REPO / "mosquitto" / "thesis-rig.acl").read_text() == site.acl_text(thesis)


def test_acl_lists_each_boards_topics(thesis):
    acl = site.acl_text(thesis)
    block = acl.split("user motor2\n")[1].split("\n\n")[0].splitlines()
    assert "topic write stewart/M3/P_Controller_State" in block
    assert "topic read stewart/M4/V_Controller_Setting" in block
    assert not any("M1" in ln or "M5" in ln for ln in block)
    imu = acl.split("user imu\n")[1].splitlines()
    assert "topic write stewart/imu" in imu and "topic read stewart/cmd" in imu
    assert "pattern write stewart/node/%u/status" in acl


def test_mosquitto_conf(tmp_path, thesis):
    conf = site.mosquitto_conf(thesis, tmp_path, listener="1884 127.0.0.1")
    lines = [ln for ln in conf.splitlines() if ln and not ln.startswith("#")]
    assert "set_tcp_nodelay true" in lines and "allow_anonymous false" in lines
    assert "listener 1884 127.0.0.1" in lines
    assert "password_file %s/passwd" % tmp_path in lines
    assert "acl_file %s/acl" % tmp_path in lines


def test_cli_board_json_masks_secrets(tmp_path, capsys):
    path = write_site(tmp_path, thesis_raw())
    assert site.main(["board-json", str(path), "motor1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mqtt"]["password"] == "***" and out["wifi"]["password"] == "***"
    assert site.main(["check", str(path)]) == 0
    assert site.main(["check", str(write_site(tmp_path, {"boards": []}, name="bad"))]) == 2
