"""`stewart update`'s engine (tools/rig/update.py) against a real Mosquitto and four emulated
boards in real time (`python -m host_emulator.run`: main.py, the stable loader, reboots that
read the flash again): the whole platform updated and confirmed, an image that crashes at
import rolled back, an update in DRIVE refused (and done with --stop)."""

import json
import time

import pytest

from tools.dev import brokers
from tools.dev.realtime import MOTOR_BOARDS, BoardProcess, board_config, platform_boards
from tools.rig import ota, update

KEY = bytes(range(100, 132))
TRIAL_MS = 20000


@pytest.fixture(scope="module")
def broker():
    if brokers.find_mosquitto() is None:
        pytest.skip("mosquitto is not installed")
    b = brokers.start_mosquitto()
    yield b
    b.stop()


@pytest.fixture(scope="module")
def rig(broker):
    boards = platform_boards(broker.host, broker.port, key=KEY, version_text="v1")
    try:
        link = update.Broker(broker.host, broker.port, "stewart")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(link.status) < 4:
            time.sleep(0.1)
        assert len(link.status) == 4, {n: b.console(20) for n, b in boards.items()}
        yield boards, link
    finally:
        for b in boards.values():
            b.close()


def plan(board, version, change=None, trial_ms=TRIAL_MS):
    """The board's image as the update would send it: v1's files with the version (and
    `change` {path: bytes}) replaced."""
    files = ota.image_files(board.flash)
    files["common/version.py"] = ("VERSION = %r\n" % version).encode()
    files.update(change or {})
    cfg = board.board_json
    return update.plan_for(cfg["node"], cfg["kind"], files, version, KEY, trial_ms)


def wait_status(link, node, pred, timeout=30):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred(link.status.get(node, {})):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.timeout(300)
def test_all_four_boards_update_and_confirm_then_a_crashing_image_rolls_back(rig):
    boards, link = rig
    plans = [plan(b, "v2") for b in boards.values()]
    results = update.run(link, plans, out=print, timeout_s=120)
    assert all(ok for ok, _ in results.values()), results
    for p in plans:  # only common/version.py differed: one file sent per board
        assert p.sender.chunks_sent >= 1 and p.sender.bytes_sent < 200
        assert wait_status(link, p.node, lambda s: s.get("version") == "v2")
    for node, _ in MOTOR_BOARDS:  # rebooted: unhomed, in START
        s = link.status[node]
        assert s["state"] == "START" and s["homed"] is False
    assert (boards["motor1"].flash / "image.json").exists()
    again = update.run(link, [plan(b, "v2") for b in boards.values()], out=print)
    assert all(r == (True, "already runs v2") for r in again.values()), again

    # an image whose motor node fails at import: the board goes back to v2 and says why
    crash = {"motor/node.py": b"raise ImportError('a broken image')\n"}
    results = update.run(link, [plan(boards["motor2"], "v3", crash)], out=print, timeout_s=120)
    ok, text = results["motor2"]
    assert not ok and "rolled back" in text and "a broken image" in text
    assert wait_status(link, "motor2", lambda s: s.get("version") == "v2" and s.get("online"))


@pytest.mark.timeout(300)
def test_an_update_in_drive_is_refused_and_done_with_stop(rig):
    boards, link = rig
    node = "motor3"
    link.cmd(node, "home")
    assert wait_status(link, node, lambda s: s.get("state") == "IDLE", 60)
    link.cmd(node, "drive")
    assert wait_status(link, node, lambda s: s.get("state") == "DRIVE")
    with pytest.raises(update.UpdateError, match="DRIVE"):
        update.run(link, [plan(boards[node], "v4")], out=print)
    # the board itself refuses too, whatever the host believes
    p = plan(boards[node], "v4")
    link.send(node, "cmd", p.begin, qos=1)
    deadline = time.monotonic() + 10
    refused = None
    while time.monotonic() < deadline and refused is None:
        n, d, _ = link.inbox.get(timeout=10)
        if n == node and "DRIVE" in (d.get("error") or ""):
            refused = d
    assert refused is not None and refused["state"] == "idle"
    results = update.run(link, [plan(boards[node], "v4")], out=print, stop=True, timeout_s=120)
    assert results[node][0], results
    assert wait_status(link, node, lambda s: s.get("version") == "v4")
    assert link.status[node]["homed"] is False  # home again before it drives
    assert json.loads((boards[node].flash / "image.json").read_text())["slot"] in ("a", "b")


@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    "cut, first",
    [
        ("open a/", "rebooted during the update"),  # staging: a staged file begun
        ("rename trial.json.tmp", "did not happen"),  # the switch itself
        ("rename image.json.tmp", "v5 confirmed"),  # the trial's confirmation
    ],
)
def test_a_power_cut_during_an_update_leaves_a_board_that_boots_and_updates(broker, cut, first):
    """host_emulator.run --power-cut-at: the power goes at that flash step, once; the board
    boots one complete image, says so, and the next update (if one is needed) succeeds."""
    cfg = board_config(broker.host, broker.port, node="cut", legs=(1, 2))
    board = BoardProcess(cfg, key=KEY, version_text="v1", extra_args=["--power-cut-at", cut])
    link = update.Broker(broker.host, broker.port, "stewart")
    try:
        assert wait_status(link, "cut", lambda s: s.get("online") and s.get("version") == "v1")
        results = update.run(link, [plan(board, "v5")], out=print, timeout_s=120)
        ok, text = results["cut"]
        assert first in text, (text, board.console(40))
        assert any("power cut at update step" in ln for ln in board.lines())
        if not ok:
            assert wait_status(link, "cut", lambda s: s.get("version") == "v1" and s["online"])
            results = update.run(link, [plan(board, "v5")], out=print, timeout_s=120)
            assert results["cut"][0], results
        assert wait_status(link, "cut", lambda s: s.get("version") == "v5")
    finally:
        link.close()
        board.close()


@pytest.mark.timeout(300)
def test_stewart_update_through_a_sites_broker_and_acl(tmp_path, capsys):
    """The command as a user runs it: the site file, its secrets (the controller's password,
    update_key), Mosquitto with the site's password file and ACL, a board deployed with the
    site's board.json and key."""
    from tools.rig import site as sitemod
    from tools.rig import version

    secrets = {
        "wifi": {"password": "emulated"},
        "mqtt": {"motor1": "m1-pw", "host": "host-pw"},
        "update_key": KEY.hex(),
    }
    (tmp_path / "ota.secrets.json").write_text(json.dumps(secrets))

    def site_file(port):
        raw = {
            "rig": "ota",
            "broker": {"host": "127.0.0.1", "port": port},
            "wifi": {"ssid": "emulated-ap"},
            "boards": [{"node": "motor1", "kind": "motor", "legs": [1, 2], "port": "/dev/null"}],
        }
        (tmp_path / "ota.json").write_text(json.dumps(raw))
        return sitemod.load(tmp_path / "ota.json")

    b = brokers.start_site_broker(site_file(1), tmp_path / "mosquitto")
    s = site_file(b.port)
    board = BoardProcess(s.board_json("motor1"), key=s.update_key(), version_text="v1")
    link = update.Broker(b.host, b.port, "stewart", "host", "host-pw")
    try:
        assert wait_status(link, "motor1", lambda st: st.get("version") == "v1"), board.console()
        rc = update.main(["--site", str(tmp_path / "ota.json"), "--trial-s", "20"])
        out = capsys.readouterr().out
        assert rc == 0, out + board.console(40)
        assert "motor1   OK" in out and "home them before they drive" in out
        assert wait_status(link, "motor1", lambda st: st.get("version") == version.describe())
    finally:
        link.close()
        board.close()
        b.stop()


class Perturbing:
    """The update's broker session with a link that loses the 3rd chunk, repeats the 5th,
    and swaps the 7th and 8th."""

    def __init__(self, broker):
        self.broker = broker
        self.chunks = 0
        self.held = None

    def __getattr__(self, name):
        return getattr(self.broker, name)

    def send(self, node, what, payload, qos=0):
        if what != "chunk":
            return self.broker.send(node, what, payload, qos)
        self.chunks += 1
        n = self.chunks
        if n == 3:
            return None  # lost
        if n == 7:
            self.held = payload  # goes out after the 8th
            return None
        self.broker.send(node, what, payload, qos)
        if n == 5:
            self.broker.send(node, what, payload, qos)  # repeated
        if n == 8:
            self.broker.send(node, what, self.held, qos)
        return None


@pytest.mark.timeout(300)
def test_chunks_lost_repeated_and_reordered_over_mosquitto(rig):
    boards, link = rig
    files = ota.image_files(boards["motor1"].flash)
    full = {p: d + b"\n# v6\n" for p, d in files.items() if p != "common/version.py"}
    wire = Perturbing(link)
    p = plan(boards["motor1"], "v6", full)
    results = update.run(wire, [p], out=print, timeout_s=120)
    assert results["motor1"][0], (results, boards["motor1"].console(60))
    chunks = len(p.sender.seq)
    assert chunks > 150  # every module sent (a full image)
    assert chunks < p.sender.chunks_sent < 1.2 * chunks  # the gaps made up, not much again
    assert wait_status(link, "motor1", lambda s: s.get("version") == "v6")


@pytest.mark.timeout(300)
def test_an_image_that_never_reaches_the_broker_is_rolled_back_by_the_loaders_timer(rig):
    """The trial image runs its loop but never connects: the loader's one-shot timer ends
    the trial after trial_ms, and the board comes back on its image and says why."""
    boards, link = rig
    board = boards["motor1"]
    before = link.status["motor1"]["version"]
    source = (board.flash / "common" / "link.py").read_text()
    if (board.flash / "image.json").exists():  # the running image's own copy
        slot = json.loads((board.flash / "image.json").read_text())["slot"]
        source = (board.flash / slot / "common" / "link.py").read_text()
    head = "    def _connect(self, now_ms):\n"
    assert head in source
    deaf = source.replace(head, head + "        return  # never connects\n")
    p = plan(board, "v7", {"common/link.py": deaf.encode()}, trial_ms=5000)
    results = update.run(link, [p], out=print, timeout_s=120)
    ok, text = results["motor1"]
    assert not ok and "no healthy report within 5000 ms" in text, (text, board.console(30))
    assert wait_status(link, "motor1", lambda s: s.get("version") == before and s["online"])
