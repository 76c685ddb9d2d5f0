"""tools/rig/site.py (the rig's site configuration and its secrets, board.json), its schema
(tools/rig/site_schema.py: types and ranges, every error at once), the Mosquitto files
(tools/rig/mosquitto.py) and `stewart site`."""

import json
import pathlib
import subprocess

import pytest

from support import THESIS_SECRETS
from tools.rig import cli, mosquitto, site, site_schema

REPO = pathlib.Path(__file__).resolve().parent.parent
THESIS = REPO / "site" / "thesis-rig.json"
SECRETS = THESIS_SECRETS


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
        ("motor1", "motor", [1, 2]),
        ("motor2", "motor", [3, 4]),
        ("motor3", "motor", [5, 6]),
        ("imu", "imu", None),
        ("imu2", "imu", None),
    ]
    assert [(b.node, b.mount, b.optional) for b in thesis.boards if b.kind == "imu"] == [
        ("imu", "base", False),
        ("imu2", "top", True),
    ]
    assert len({b.port for b in thesis.boards}) == 5
    assert thesis.controller_user == "host"
    assert [b.node for b in thesis.select(["imu", "motor1"])] == ["motor1", "imu"]
    assert thesis.select([]) == thesis.select(["all"]) == thesis.boards


def test_board_json_has_the_spec_shape(thesis):
    m = thesis.board_json("motor2")
    assert m["node"] == "motor2" and m["kind"] == "motor" and m["legs"] == [3, 4]
    assert m["wifi"] == {"ssid": "stewart-rig", "password": "wifi-secret"}
    assert m["mqtt"] == {
        "host": "192.168.1.10",
        "port": 1883,
        "prefix": "stewart",
        "user": "motor2",
        "password": "p2",
    }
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
        mqtt = {
            "host": "",
            "port": 0,
            "user": "",
            "password": "",
            "prefix": "",
            "keepalive": 10,
            "connect_timeout": 0.4,
        }
        config.merge(
            {
                "node": "",
                "kind": "",
                "legs": [],
                "wifi": {"ssid": "", "password": ""},
                "mqtt": mqtt,
                "pins": defaults.PINS,
                "gains": defaults.GAINS,
                "motion": defaults.MOTION,
            },
            m,
        )
    finally:
        sys.path.remove(str(REPO / "firmware"))


def test_the_imu_lever_arm_is_the_sites_or_half_a_metre_up(tmp_path):
    raw = thesis_raw()
    assert site.load(write_site(tmp_path, raw)).imu_lever_arm_m == (0.0, 0.0, 0.5)
    raw["boat"] = {"imu_lever_arm_m": [0.2, 0, 1.5]}
    assert site.load(write_site(tmp_path, raw)).imu_lever_arm_m == (0.2, 0.0, 1.5)
    raw["boat"] = {"imu_lever_arm_m": [0.2, 1.5]}
    with pytest.raises(site.SiteError, match=r"boat\.imu_lever_arm_m"):
        site.load(write_site(tmp_path, raw))


def test_overrides_merge_site_then_board(tmp_path):
    raw = thesis_raw()
    raw["motor"]["gains"] = {"position": {"p": 10.0}}
    raw["boards"][1]["gains"] = {"position": {"i": 1.0}}
    raw["boards"][1]["pins"] = {"enable": 23}
    s = site.load(write_site(tmp_path, raw))
    assert s.board_json("motor1")["gains"] == {"position": {"p": 10.0}}
    assert s.board_json("motor2")["gains"] == {"position": {"p": 10.0, "i": 1.0}}
    assert s.board_json("motor2")["pins"] == {"enable": 23}


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda r: r["boards"][0].update(kind="stepper"),
            "boards[0].kind: 'stepper' is not one of 'motor', 'imu'",
        ),
        (lambda r: r["boards"][1].update(legs=[2, 3]), "leg 2 is also driven by board motor1"),
        (
            lambda r: r["boards"][1].update(legs=[3, 7]),
            "boards[1].legs[1]: 7 is greater than the maximum of 6",
        ),
        (lambda r: r["boards"][1].update(node="motor1"), "used twice"),
        (lambda r: r["boards"][1].update(port="/dev/ttyUSB0"), "is also board motor1's"),
        (lambda r: r["boards"][3].update(legs=[1, 2]), "drives no legs"),
        (lambda r: r["boards"][0].update(gains={"velocty": {}}), "unknown key 'velocty'"),
        (lambda r: r["motor"].update(motion={"v_max": 1}), "unknown key 'v_max'"),
        (lambda r: r["boards"][0].update(node="motor/1"), "'motor/1' must be a name of 1-32"),
        (lambda r: r["broker"].pop("host"), "broker: 'host' is missing"),
        (lambda r: r["wifi"].update(password="x"), "the password is a secret"),
        (lambda r: r["boards"][0].pop("port"), "'port' is missing"),
        (
            lambda r: r["motor"]["motion"].update(v_max_mm_s="fast"),
            'motor.motion.v_max_mm_s: "fast" is a string, must be a number',
        ),
        (
            lambda r: r["boards"][0].update(pins={"pwm": [99, 100]}),
            "boards[0].pins.pwm[0]: 99 is greater than the maximum of 33",
        ),
        (
            lambda r: r["motor"]["motion"].update(lag_ms=30.5),
            "lag_ms: 30.5 is a number, must be an integer",
        ),
        (lambda r: r["boards"][3].update(imu={"placement": "P9"}), "'P9' is not one of 'P0'"),
        (lambda r: r["broker"].update(port=70000), "70000 is greater than the maximum of 65535"),
        (lambda r: r["motor"]["gains"].update(velocity_hz=300), "300 is not one of 1, 2, 4"),
    ],
)
def test_validation_names_the_problem(tmp_path, change, message):
    raw = thesis_raw()
    change(raw)
    with pytest.raises(
        site.SiteError, match=message.replace("(", r"\(").replace(".", r"\.").replace("[", r"\[")
    ):
        s = site.load(write_site(tmp_path, raw))
        for b in s.boards:
            s.board_json(b.node)


def test_every_problem_is_reported_at_once(tmp_path):
    raw = thesis_raw()
    raw["motor"]["motion"]["v_max_mm_s"] = "fast"
    raw["boards"][0]["pins"] = {"pwm": [99, 100]}
    raw["boards"][1]["gains"] = {"velocty": {}}
    raw["boards"][2]["legs"] = [1, 2]
    with pytest.raises(site.SiteError) as e:
        site.load(write_site(tmp_path, raw))
    text = "\n".join(e.value.errors)
    assert len(e.value.errors) == 6, text
    for part in (
        "v_max_mm_s",
        "pwm[0]: 99",
        "pwm[1]: 100",
        "'velocty'",
        "leg 1 is also driven by board motor1",
        "leg 2 is also driven",
    ):
        assert part in text
    assert str(e.value).startswith("%s: 6 problems:" % (tmp_path / "rig.json"))


def test_the_shipped_site_and_the_defaults_pass_their_schema():
    """Every default of the firmware passes the schema made from it (the ranges fit it)."""
    for kind in ("motor", "imu"):
        defaults = site_schema.firmware_defaults(kind)
        schema = site_schema.kind_schema(kind)
        assert site_schema.errors(defaults, schema) == []
        for where in site_schema.RANGES:  # every range names a key the firmware has
            k, *path = where.split(".")
            if k == kind:
                node = defaults
                for part in path:
                    assert part in node, where
                    node = node[part]
    assert site.validate(thesis_raw()) == []


def test_site_sections_are_the_boards_merged_sections():
    """site_schema.SECTIONS names the sections firmware/<kind>/board.py's BOARD merges, with
    the same defaults: the schema is built from what the board really checks against."""
    import importlib
    import sys

    from host_emulator import runtime

    runtime.install()
    sys.path.insert(0, str(REPO / "firmware"))
    try:
        for kind in ("motor", "imu"):
            board = importlib.import_module("%s.board" % kind)
            merged = {k for k, v in board.BOARD.items() if isinstance(v, dict)} - {"wifi", "mqtt"}
            assert merged == {s for s, _ in site_schema.SECTIONS[kind]}
            for section, value in site_schema.firmware_defaults(kind).items():
                assert board.BOARD[section] == value
        modes = importlib.import_module("imu.bno055").MODES
        assert sorted(site_schema.BNO055_MODES) == sorted(modes)
    finally:
        sys.path.remove(str(REPO / "firmware"))


def test_site_file_does_not_depend_on_board_py_text(tmp_path, monkeypatch):
    """The defaults come from defaults.py, not from parsing board.py: a board.py reworded (or
    absent) changes nothing."""
    import shutil
    from tools.rig import image

    fw = tmp_path / "firmware"
    shutil.copytree(image.FIRMWARE, fw)
    (fw / "motor" / "board.py").write_text("# reworded\nBOARD = dict(pins=defaults.PINS)\n")
    monkeypatch.setattr(image, "FIRMWARE", fw)
    assert site.load(THESIS).board("motor1").sections["motion"] == {"v_max_mm_s": 112.0}


def test_motion_is_the_boards_own(tmp_path):
    s = site.load(THESIS)
    assert s.motion("motor2")["v_max_mm_s"] == 112.0  # the site's, over the default
    assert s.motion("motor2")["soft_max"] == 354  # firmware/motor/defaults.py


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
    assert (REPO / "mosquitto" / "thesis-rig.acl").read_text() == mosquitto.acl_text(thesis)


def test_acl_lists_each_boards_topics(thesis):
    acl = mosquitto.acl_text(thesis)
    block = acl.split("user motor2\n")[1].split("\n\n")[0].splitlines()
    assert "topic write stewart/M3/P_Controller_State" in block
    assert "topic read stewart/M4/V_Controller_Setting" in block
    assert not any("M1" in ln or "M5" in ln for ln in block)
    imu = acl.split("user imu\n")[1].splitlines()
    assert "topic write stewart/imu" in imu and "topic read stewart/cmd" in imu
    assert "pattern write stewart/node/%u/status" in acl


def test_the_top_imu_has_topics_of_its_own(thesis, tmp_path):
    j = thesis.board_json("imu2")
    assert j["imu"]["topic"] == "imu2" and j["imu"]["mag_topic"] == "imu2/mag"
    assert "topic" not in thesis.board_json("imu").get("imu", {})  # the base's: the defaults
    assert thesis.imu_board("top").node == "imu2" and thesis.imu_board("base").node == "imu"
    block = mosquitto.acl_text(thesis).split("user imu2\n")[1].split("\n\n")[0].splitlines()
    assert "topic write stewart/imu2" in block and "topic write stewart/imu2/mag" in block
    assert not any(ln.endswith("stewart/imu") or ln.endswith("stewart/mag") for ln in block)
    raw = thesis_raw()
    raw["boards"].append(dict(raw["boards"][-1], node="imu3", port="/dev/ttyUSB9"))
    with pytest.raises(site.SiteError, match="a second IMU board on the top"):
        site.load(write_site(tmp_path, raw))


def test_mosquitto_conf(tmp_path, thesis):
    conf = mosquitto.conf_text(thesis, tmp_path, listener="1884 127.0.0.1")
    lines = [ln for ln in conf.splitlines() if ln and not ln.startswith("#")]
    assert "set_tcp_nodelay true" in lines and "allow_anonymous false" in lines
    assert "listener 1884 127.0.0.1" in lines
    assert "password_file %s/passwd" % tmp_path in lines
    assert "acl_file %s/acl" % tmp_path in lines


def test_cli_board_json_masks_secrets(tmp_path, capsys):
    path = write_site(tmp_path, thesis_raw())
    assert cli.main(["site", "board-json", str(path), "motor1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mqtt"]["password"] == "***" and out["wifi"]["password"] == "***"
    assert cli.main(["site", "check", str(path)]) == 0
    assert cli.main(["site", "check", str(write_site(tmp_path, {"boards": []}, name="bad"))]) == 2


def test_cli_site_check_prints_every_error_and_exits_2(tmp_path, capsys):
    raw = thesis_raw()
    raw["motor"]["motion"]["v_max_mm_s"] = "fast"
    raw["boards"][0]["pins"] = {"pwm": [99, 100]}
    assert cli.main(["site", "check", str(write_site(tmp_path, raw))]) == 2
    err = capsys.readouterr().err
    assert "3 problems" in err and "v_max_mm_s" in err and "pwm[1]: 100" in err
    assert "Traceback" not in err
