"""The package installs into a fresh virtual environment with only the rig host's dependencies
(requirements.txt: no Node, no amqtt, no pytest; numpy for imufusion) and works from another
directory:
the firmware and the Mosquitto template travel inside it (setup.py: tools/rig/bundle/).

Slow: a fresh venv, pip from the package index (about a minute)."""

import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from tools.rig import version

REPO = pathlib.Path(__file__).resolve().parent.parent
DEVELOPER_ONLY = ("amqtt", "matplotlib", "pytest", "hypothesis", "micropython-esp32-stubs")
pytestmark = pytest.mark.timeout(900)


def pinned(path):
    out = {}
    for line in (REPO / path).read_text().splitlines():
        line = line.split("#")[0].strip()
        if "==" in line:
            name, ver = line.split("==")
            out[name.lower().replace("_", "-")] = ver
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv bin directory, a directory outside the repository with a site and its secrets)."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"  # the working tree as it is (tracked and new files), without .git
    files = (
        subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"],
            cwd=REPO,
            capture_output=True,
            check=True,
        )
        .stdout.decode()
        .split("\0")
    )
    for rel in files:
        p = REPO / rel
        if rel and p.is_file() and not p.is_symlink():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, src / rel)
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    r = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "--no-compile",
            "-q",
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        env=dict(os.environ, STEWART_COMMIT=version.commit()),
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    elsewhere = tmp / "elsewhere"
    (elsewhere / "site").mkdir(parents=True)
    shutil.copyfile(REPO / "site" / "thesis-rig.json", elsewhere / "site" / "thesis-rig.json")
    secrets = {
        "wifi": {"password": "w"},
        "mqtt": {u: "pw" for u in ("motor1", "motor2", "motor3", "imu", "imu2", "host")},
    }
    (elsewhere / "site" / "thesis-rig.secrets.json").write_text(json.dumps(secrets))
    return venv / "bin", elsewhere


def run(bin_dir, cwd, *args):
    env = {"PATH": "%s:/usr/bin:/bin" % bin_dir, "HOME": str(cwd), "LANG": "C.UTF-8"}
    return subprocess.run(
        [str(bin_dir / "stewart")] + list(args),
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_only_the_host_set_is_installed(installed):
    bin_dir, _ = installed
    r = subprocess.run(
        [str(bin_dir / "python"), "-m", "pip", "freeze"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    have = {
        ln.split("==")[0].lower().replace("_", "-"): ln.split("==")[1]
        for ln in r.stdout.splitlines()
        if "==" in ln
    }
    for name, ver in pinned("requirements.txt").items():
        assert have.get(name) == ver, (name, have.get(name))
    assert not [n for n in DEVELOPER_ONLY if n in have], have


def test_stewart_runs_from_another_directory(installed):
    bin_dir, here = installed
    r = run(bin_dir, here, "--help")
    assert r.returncode == 0 and "usage: stewart" in r.stdout, r.stderr
    r = run(bin_dir, here, "--version")
    assert r.returncode == 0 and r.stdout.startswith("stewart %s " % version.describe()), r.stdout
    r = run(bin_dir, here, "site", "check", "site/thesis-rig.json")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "secrets site/thesis-rig.secrets.json: complete" in r.stdout
    r = run(
        bin_dir, here, "deploy", "--site", "site/thesis-rig.json", "--dry-run", "--stage", "stage"
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "motor1 (motor, legs 1 2) on /dev/ttyUSB0" in r.stdout
    # The images hold the repository's firmware, byte for byte, and the version.
    for node, kind in (("motor1", "motor"), ("imu", "imu")):
        stage = here / "stage" / node
        for pkg in ("common", kind):
            for src in (REPO / "firmware" / pkg).rglob("*.py"):
                rel = "%s/%s" % (pkg, src.relative_to(REPO / "firmware" / pkg).as_posix())
                if rel == "common/version.py":  # stamped
                    continue
                assert (stage / rel).read_bytes() == src.read_bytes(), rel
        for name in ("main.py", "loader.py"):  # the stable loader, at the top
            assert (stage / name).read_bytes() == (REPO / "firmware" / name).read_bytes()
        assert re.search(
            r"VERSION = '%s'" % re.escape(version.describe()),
            (stage / "common" / "version.py").read_text(),
        )
    # The broker's files, from the template the package carries.
    r = run(bin_dir, here, "site", "mosquitto", "site/thesis-rig.json", "--out", "mq")
    if shutil.which("mosquitto_passwd") or os.path.exists("/usr/bin/mosquitto_passwd"):
        assert r.returncode == 0, r.stderr
        assert "set_tcp_nodelay true" in (here / "mq" / "stewart.conf").read_text()
    # The developer set's commands say what is missing instead of a traceback.
    r = run(bin_dir, here, "demo")
    assert r.returncode == 1 and "developer set" in r.stdout + r.stderr, r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
