"""The controller's command line (tools/rig/controller/cli.py): its error paths say what to do
in one line on stderr (issue 12 item 4), the password never comes from the command line, and
the boards' configured speed is the one source of the legs' speed budget."""

import json
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from support import THESIS_SECRETS
from tools.dev import brokers
from tools.rig import controller as C
from tools.rig.controller import cli

REPO = pathlib.Path(__file__).resolve().parent.parent
SECRETS = THESIS_SECRETS


@pytest.fixture
def rig(tmp_path):
    """A copy of the shipped site file (no secrets file next to it yet)."""
    site = tmp_path / "rig.json"
    shutil.copy(REPO / "site" / "thesis-rig.json", site)
    return site


def run_main(capsys, monkeypatch, argv, env=None):
    monkeypatch.delenv(cli.PASSWORD_ENV, raising=False)
    for k, v in (env or {}).items():
        monkeypatch.setenv(k, v)
    code = C.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_a_missing_secrets_file_is_named(rig, capsys, monkeypatch):
    code, out, err = run_main(capsys, monkeypatch, ["--site", str(rig)])
    assert code == 2 and out == ""
    assert str(rig.with_name("rig.secrets.json")) in err and "not found" in err
    assert "Not authorized" not in err and len(err.strip().splitlines()) == 1


def test_a_secrets_file_still_holding_the_placeholder_is_named(rig, capsys, monkeypatch):
    shutil.copy(REPO / "site" / "secrets.template.json", rig.with_name("rig.secrets.json"))
    code, out, err = run_main(capsys, monkeypatch, ["--site", str(rig)])
    assert code == 2 and out == ""
    assert str(rig.with_name("rig.secrets.json")) in err and "CHANGE-ME" in err
    assert "host" in err and len(err.strip().splitlines()) == 1


def test_a_bad_site_file_gives_one_clean_line(rig, capsys, monkeypatch):
    raw = json.loads(rig.read_text())
    raw["motor"]["motion"]["v_maxmm_s"] = raw["motor"]["motion"].pop("v_max_mm_s", 112.0)
    rig.write_text(json.dumps(raw))
    code, out, err = run_main(capsys, monkeypatch, ["--site", str(rig)])
    assert code == 2 and out == "" and "Traceback" not in err
    assert "v_maxmm_s" in err and len(err.strip().splitlines()) == 1
    # and from a shell: exit code 2, one line on stderr
    r = subprocess.run(
        [sys.executable, "-m", "tools.rig.controller", "--site", str(rig)],
        cwd=str(REPO),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "v_maxmm_s" in r.stderr


def test_the_password_never_comes_from_the_command_line(rig, monkeypatch):
    with pytest.raises(SystemExit) as e:
        C.build_parser().parse_args(["--broker", "h:1", "--password", "secret"])
    assert e.value.code == 2
    # from the site's secrets file, or the environment
    rig.with_name("rig.secrets.json").write_text(json.dumps(SECRETS))
    args = C.build_parser().parse_args(["--site", str(rig)])
    _, _, user, password = C.config_from_args(args, environ={})
    assert (user, password) == ("host", "ph")
    args = C.build_parser().parse_args(["--site", str(rig)])
    _, _, _, password = C.config_from_args(args, environ={cli.PASSWORD_ENV: "from-env"})
    assert password == "from-env"
    args = C.build_parser().parse_args(["--broker", "h:1", "--user", "op"])
    assert C.config_from_args(args, environ={cli.PASSWORD_ENV: "pw"})[2:] == ("op", "pw")
    with pytest.raises(cli.ConfigError, match=cli.PASSWORD_ENV):
        C.config_from_args(args, environ={})


def test_the_boards_configured_speed_is_the_one_source_of_the_budget(rig):
    firmware = cli.configured_speed()  # firmware/motor/defaults.py: what a board runs without
    args = C.build_parser().parse_args(["--broker", "h:1"])
    cfg, *_ = C.config_from_args(args, environ={})
    assert cfg["v_max"] == firmware / 1000.0 and cfg["v_cap"] is None
    raw = json.loads(rig.read_text())
    raw["motor"]["motion"]["v_max_mm_s"] = 90.0
    raw["boards"][1].setdefault("motion", {})["v_max_mm_s"] = 80.0  # motor2's own
    rig.write_text(json.dumps(raw))
    rig.with_name("rig.secrets.json").write_text(json.dumps(SECRETS))
    args = C.build_parser().parse_args(["--site", str(rig), "--v-max", "60"])
    cfg, *_ = C.config_from_args(args, environ={})
    assert cfg["v_max"] == pytest.approx(0.080) and cfg["v_cap"] == pytest.approx(0.060)
    ctl = C.PlatformController(lambda *a: None, lambda: 0.0, cfg, log=lambda s: None)
    assert ctl.law.v_max == ((0.060, 0.060),) * 6  # the cap caps it


def test_controller_errors_go_to_stderr(capsys, monkeypatch):
    port = brokers.free_port()  # nothing listens there
    code, out, err = run_main(capsys, monkeypatch, ["--broker", "127.0.0.1:%d" % port])
    assert code == 1 and "cannot reach the broker" in err and "broker" not in out
    code, out, err = run_main(capsys, monkeypatch, [])
    assert code == 2 and "--broker" in err and out == ""


def test_a_refused_login_is_said_once_and_names_the_secrets_file(
    rig, tmp_path, capsys, monkeypatch
):
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    passwd = tmp_path / "passwd"
    brokers.mosquitto_passwd(passwd, "host", "the-right-one")
    broker = brokers.start_mosquitto(["password_file %s" % passwd, "allow_anonymous false"])
    try:
        secrets = rig.with_name("rig.secrets.json")
        secrets.write_text(json.dumps(SECRETS))  # "host": "ph", not what the broker has
        code, out, err = run_main(
            capsys,
            monkeypatch,
            ["--site", str(rig), "--broker", "%s:%d" % (broker.host, broker.port)],
        )
    finally:
        broker.stop()
    assert code == 1
    lines = [x for x in err.splitlines() if "refused" in x]
    assert len(lines) == 1 and str(secrets) in lines[0] and "user host" in lines[0], err


def test_help_says_each_default_once():
    text = C.build_parser().format_help()
    assert "(default: None)" not in text and "default: default" not in text
    assert "--password" not in text
    options = text[text.index("options:") : text.index("Examples:")]
    for entry in re.split(r"\n  (?=-)", options):  # one option with its help
        assert entry.count("default") <= 1, entry
