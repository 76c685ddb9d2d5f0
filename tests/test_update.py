"""The update path on an emulated flash (host_emulator/flashfs.py): firmware/common/update.py
stages a signed image, firmware/loader.py switches to it on trial and rolls back; the host's
half (tools/rig/ota.py) makes the manifest and the chunks. Every flash write of an update,
its switch and its trial boot is cut in turn (`test_power_cut_at_every_step`)."""

import hashlib
import hmac as cpython_hmac
import json
import os

import pytest

from host_emulator import runtime
from host_emulator.flashfs import Flash, PowerCut
from host_emulator.lockstep import FIRMWARE
from tools.rig import ota

KEY = bytes(range(32))
V1 = {
    "common/__init__.py": b"",
    "common/big.py": bytes(range(256)) * 12,  # 3072 B: three chunks
    "motor/__init__.py": b"",
    "motor/node.py": b"# v1\n" * 300,
    "motor/gone.py": b"# only in v1\n",
}
V2 = dict(V1)
V2["motor/node.py"] = b"# v2\n" * 310  # changed
V2["motor/new.py"] = b"# only in v2\n" * 90  # added
del V2["motor/gone.py"]


@pytest.fixture(autouse=True)
def firmware():
    with runtime.installed():
        import sys

        sys.path.insert(0, str(FIRMWARE))
        try:
            yield
        finally:
            sys.path.remove(str(FIRMWARE))
            for m in [m for m in sys.modules if m.split(".")[0] in ("common", "loader")]:
                del sys.modules[m]


def text_of(files, version, node="motor1", trial_ms=ota.TRIAL_MS):
    return ota.manifest_text(node, "motor", version, files, trial_ms)


def factory(key=KEY):
    """A board as deploy leaves it: image v1 at the top, its manifest, the key."""
    files = dict(V1)
    files["main.py"] = b"import loader\n"
    files["board.json"] = json.dumps({"node": "motor1", "kind": "motor"}).encode()
    files["manifest.json"] = ota.stored_manifest(text_of(V1, "v1")).encode()
    if key is not None:
        files["update.key"] = key.hex().encode()
    return Flash(files)


class Node:
    name = "motor1"
    kind = "motor"

    def __init__(self):
        self.reports = []
        self.updates = []
        self.refused = None

    def report(self, what, reason, force=False):
        self.reports.append((what, reason))

    def update_refused(self):
        return self.refused

    def publish_update(self, d, retain):
        self.updates.append(dict(d))


class Reset(Exception):
    pass


def updater(flash):
    from common.update import Updater

    def reset():
        raise Reset()

    node = Node()
    return node, Updater(node, flash, reset)


def stage(u, node, files=V2, version="v2", key=KEY, perturb=None, steps=20000):
    """Drive an update as the host does (ota.Sender), through `perturb(payloads)` (what the
    link delivers of each burst); returns the Sender."""
    text = text_of(files, version)
    seen = len(node.updates)
    u.on_cmd(ota.begin_message(key, text))
    senders = (ota.manifest_sender(text), ota.files_sender(text, files))
    sender = senders[1]
    quiet = 0
    for now in range(steps):
        out = []
        for d in node.updates[seen:]:
            for s in senders:
                out += s.on_state(d)
            quiet = 0
        seen = len(node.updates)
        if u.state in ("staged", "idle"):
            return sender
        quiet += 1
        if quiet > 50:
            out += senders[0 if u.state == "manifest" else 1].timeout()
            quiet = 0
        for p in perturb(out) if perturb else out:
            u.on_chunk(p)
        u.step(now, True)
    raise AssertionError("not staged after %d steps: %s" % (steps, u.state))


def offer(u, key, text):
    """begin and the manifest's chunks, in order."""
    u.on_cmd(ota.begin_message(key, text))
    for _, payload in ota.chunks(ota.MANIFEST_INDEX, text.encode()):
        u.on_chunk(payload)


def switched(flash):
    """Staged, committed, and the board's reset after the switch."""
    node, u = updater(flash)
    stage(u, node)
    u.on_cmd({"op": "commit"})
    with pytest.raises(Reset):
        for now in range(0, 1000, 10):
            u.step(now, True)


def image_in(flash, slot):
    """The firmware files of image `slot` ("" the top), without its manifest."""
    if slot:
        return {p: d for p, d in flash.tree(slot).items() if p != "manifest.json"}
    return {p: d for p, d in flash.files.items() if p.split("/")[0] in ("common", "motor")}


def boot(flash):
    """What the loader boots: (slot, on trial, version of that image)."""
    import loader

    slot, trial = loader.select(flash)
    files = image_in(flash, slot)
    version = {repr(sorted(V1.items())): "v1", repr(sorted(V2.items())): "v2"}.get(
        repr(sorted(files.items()))
    )
    assert version is not None, "slot %r holds no complete image: %s" % (slot, sorted(files))
    return slot, trial is not None, version


def healthy(u, ms=None):
    from common.update import HEALTHY_MS

    for now in range(0, (ms or HEALTHY_MS) + 20, 10):
        u.step(now, True)


# -- HMAC --------------------------------------------------------------------------------------
@pytest.mark.parametrize("key_len", [0, 1, 32, 64, 65, 200])
def test_hmac_is_rfc_2104_as_cpython_computes_it(key_len):
    from common import sign

    key = bytes((7 * k + 3) & 0xFF for k in range(key_len))
    for msg in (b"", b"x", os.urandom(1000)):
        want = cpython_hmac.new(key, msg, hashlib.sha256).digest()
        assert sign.hmac_sha256(key, msg) == want
    assert sign.equal(b"abc", b"abc") and not sign.equal(b"abc", b"abd")
    assert not sign.equal(b"abc", b"ab")


# -- a whole update ------------------------------------------------------------------------
def test_update_stages_only_what_differs_switches_on_trial_and_confirms():
    flash = factory()
    node, u = updater(flash)
    sender = stage(u, node)
    assert u.state == "staged", node.reports
    # only the changed and the new file went over the wire; the rest was copied on the board
    need = next(d["need"] for d in node.updates if d["state"] == "receiving")
    assert [ota.manifest_paths(text_of(V2, "v2"))[k] for k in need] == [
        "motor/new.py",
        "motor/node.py",
    ]
    assert sender.bytes_sent == sum(len(V2[p]) for p in ("motor/new.py", "motor/node.py")) + 6 * (
        2 + 2
    )
    assert boot(flash) == ("", False, "v1")  # staged, not switched: v1 still boots
    switched(flash)
    assert boot(flash) == ("a", True, "v2")
    node, u = updater(flash)
    u.on_link_up()
    assert node.updates[-1] == {"state": "trial", "slot": "a"}
    healthy(u)
    assert node.updates[-1] == {"state": "running", "slot": "a"}
    assert boot(flash) == ("a", False, "v2")
    # the next update goes into b, copying from a
    node, u = updater(flash)
    v3 = dict(V2, **{"common/big.py": b"v3"})
    stage(u, node, v3, "v3")
    assert u.slot == "b" and image_in(flash, "b") == v3


def _perturbed(kind):
    """A link that loses, repeats or reorders one chunk of the first bursts."""
    done = []

    def perturb(out):
        if not out or len(done) > 2:
            return out
        done.append(1)
        if kind == "lost":
            return out[1:]
        if kind == "duplicated":
            return out[:1] + out
        return out[1:2] + out[:1] + out[2:]  # reordered

    return perturb


@pytest.mark.parametrize("kind", ["lost", "duplicated", "reordered"])
def test_a_chunk_lost_duplicated_or_reordered_is_harmless(kind):
    flash = factory()
    node, u = updater(flash)
    stage(u, node, perturb=_perturbed(kind))
    assert u.state == "staged" and image_in(flash, "a") == V2
    assert node.reports == []


def test_a_wrong_key_is_refused_and_nothing_changes():
    flash = factory()
    before = dict(flash.files)
    node, u = updater(flash)
    with pytest.raises(ValueError, match="does not verify"):
        offer(u, b"\x01" * 32, text_of(V2, "v2"))
    assert node.updates[-1]["state"] == "idle" and "does not verify" in node.updates[-1]["error"]
    assert flash.files == before and flash.steps == 0


def test_a_manifest_for_another_board_or_with_a_bad_path_is_refused():
    flash = factory()
    node, u = updater(flash)
    with pytest.raises(ValueError, match="not motor1"):
        offer(u, KEY, ota.manifest_text("motor2", "motor", "v2", V2))
    bad = dict(V2, **{"main.py": b"x"})
    with pytest.raises(ValueError, match="not a firmware module"):
        offer(u, KEY, text_of(bad, "v2"))
    assert flash.steps == 0


def test_no_key_on_the_board_refuses():
    flash = factory(key=None)
    node, u = updater(flash)
    with pytest.raises(ValueError, match="no update key"):
        u.on_cmd(ota.begin_message(KEY, text_of(V2, "v2")))


def test_a_truncated_image_is_not_staged_and_cannot_be_committed():
    flash = factory()
    node, u = updater(flash)
    text = text_of(V2, "v2")
    offer(u, KEY, text)
    short = {p: V2[p][:-100] if p == "motor/node.py" else V2[p] for p in V2}
    sender = ota.files_sender(text, short)
    seen = 0
    for now in range(3000):
        out = []
        for d in node.updates[seen:]:
            out += sender.on_state(d)
        seen = len(node.updates)
        for p in out:
            u.on_chunk(p)
        u.step(now, True)
    assert u.state == "receiving"  # waits for the missing bytes
    with pytest.raises(ValueError, match="nothing staged"):
        u.on_cmd({"op": "commit"})
    assert boot(flash) == ("", False, "v1")


def test_a_corrupt_chunk_fails_its_file_sha256():
    flash = factory()
    node, u = updater(flash)

    def corrupt(out):  # the files' chunks (the manifest's would fail its HMAC)
        return [p if p[:2] == b"\xff\xff" else p[:-1] + bytes([p[-1] ^ 1]) for p in out]

    stage(u, node, perturb=corrupt)
    assert u.state == "idle" and "sha256 differs" in node.reports[-1][1]
    assert boot(flash) == ("", False, "v1")


def test_refused_in_drive_and_no_commit_once_the_board_drives():
    flash = factory()
    node, u = updater(flash)
    node.refused = "the board is in DRIVE: stop it first"
    with pytest.raises(ValueError, match="DRIVE"):
        u.on_cmd(ota.begin_message(KEY, text_of(V2, "v2")))
    assert flash.steps == 0
    node.refused = None
    stage(u, node)
    node.refused = "the board is in DRIVE: stop it first"
    with pytest.raises(ValueError, match="commit refused"):
        u.on_cmd({"op": "commit"})
    assert boot(flash) == ("", False, "v1")


def test_once_switched_neither_a_new_update_nor_an_abort_can_undo_the_switch():
    flash = factory()
    node, u = updater(flash)
    stage(u, node)
    u.on_cmd({"op": "commit"})
    for op in ({"op": "abort"}, ota.begin_message(KEY, text_of(V2, "v3"))):
        with pytest.raises(ValueError, match="resetting"):
            u.on_cmd(op)
    assert u.state == "switching" and image_in(flash, "a") == V2
    with pytest.raises(Reset):
        for now in range(0, 1000, 10):
            u.step(now, True)


def test_a_trial_that_never_reports_healthy_rolls_back_and_says_why():
    import loader

    flash = factory()
    switched(flash)
    for _ in range(loader.TRIAL_BOOTS):
        assert boot(flash) == ("a", True, "v2")  # resets before it is healthy
    assert boot(flash) == ("", False, "v1")
    node, u = updater(flash)
    u.on_link_up()
    assert node.updates[-1]["state"] == "rolled_back"
    assert "no healthy report in 2 boots" in node.reports[-1][1]
    node, u = updater(flash)  # reported once
    u.on_link_up()
    assert node.updates[-1] == {"state": "running", "slot": ""}


def test_a_trial_image_that_fails_goes_back_on_the_next_boot():
    import loader

    flash = factory()
    switched(flash)
    assert boot(flash) == ("a", True, "v2")
    loader.end_trial(flash, "the image stopped: ImportError('no module named x')")
    assert boot(flash) == ("", False, "v1")
    assert "ImportError" in loader.read_json(flash, loader.ROLLBACK)["why"]


# -- power cuts --------------------------------------------------------------------------------
def life(flash):
    """Update v1 -> v2 from wherever the flash is, through the trial, to a confirmed boot;
    returns the phases' step counts."""
    phases = {}
    node, u = updater(flash)
    stage(u, node)
    phases["staging"] = flash.steps
    u.on_cmd({"op": "commit"})
    phases["switch"] = flash.steps
    with pytest.raises(Reset):
        for now in range(0, 1000, 10):
            u.step(now, True)
    boot(flash)  # (the steps of staging and switch counted apart: not switched())
    node, u = updater(flash)
    u.on_link_up()
    healthy(u)
    phases["trial"] = flash.steps
    return phases


def test_power_cut_at_every_step():
    flash = factory()
    phases = life(flash)
    assert boot(flash) == ("a", False, "v2")
    total = flash.steps
    table = []
    for cut in range(1, total + 1):
        flash = factory()
        flash.cut_at = cut
        try:
            life(flash)
        except PowerCut as e:
            what = str(e)
        else:
            raise AssertionError("no cut at step %d" % cut)
        flash.revive()
        slot, trial, version = boot(flash)  # one complete image, whatever the step
        node, u = updater(flash)
        u.on_link_up()
        phase = next(p for p, n in phases.items() if cut <= n)
        table.append((phase, what, slot, version, node.updates[-1]["state"]))
        if phase == "staging":
            assert (slot, version) == ("", "v1")
        if phase == "trial":
            assert version == "v2" or node.updates[-1]["state"] == "rolled_back"
        # and an update from here still ends on v2, confirmed
        flash2 = flash
        if trial:
            healthy(u)
        if boot(flash2)[2] != "v2":
            life(flash2)
        assert boot(flash2)[1:] == (False, "v2")
    print_table(table)


def print_table(rows):
    """The power-cut table of docs/UPDATES.md (pytest -s shows it)."""
    last = None
    for phase, what, slot, version, state in rows:
        key = (phase, slot, version, state)
        if key != last:
            shown = slot or '""'
            print("%-8s %-60s boots %-2s %s, reports %s" % (phase, what, shown, version, state))
            last = key


# -- in the MicroPython VM ---------------------------------------------------------------------
def test_the_update_runs_in_the_micropython_vm_with_bounded_writes_and_heap():
    """tests/vm/scn_update.py in the genuine VM (tools/dev/mpvm.py) on its own filesystem:
    staged and switched, one write of at most a chunk per step, HMAC as CPython's."""
    import pathlib

    from tools.dev import mpvm

    repo = pathlib.Path(__file__).resolve().parent.parent
    out = mpvm.run(
        (repo / "tests" / "vm" / "scn_update.py").read_text(),
        paths={"/lib": "firmware", "/vm": "tests/vm"},
        timeout=60,
    )
    r = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][0])
    assert r["impl"] == "micropython" and r["reports"] == []
    assert r["state"] == "switching" and all(r["staged"].values()) and len(r["staged"]) == 4
    assert r["pointer"]["slot"] == "a" and r["pointer"]["boots"] == 0
    assert 0 < r["worst_write"] <= 1024  # update.CHUNK_MAX: one bounded write per poll
    assert r["heap_max"] < 48 * 1024  # the staging's heap beyond what it started with
    vectors = [(b"", b""), (b"key", b"The quick brown fox jumps over the lazy dog")]
    vectors.append((b"k" * 100, b"x" * 300))
    assert r["hmac"] == [cpython_hmac.new(k, m, hashlib.sha256).hexdigest() for k, m in vectors]


def test_update_micropython_itself_is_not_supported_and_says_so(capsys):
    from tools.rig import update

    assert update.main(["--micropython", "firmware.bin", "--site", "site/thesis-rig.json"]) == 2
    assert "docs/UPDATES.md" in capsys.readouterr().err


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise():
    import io

    from tools.rig import update

    class Tty(io.StringIO):
        def isatty(self):
            return True

    p = update.plan_for("motor1", "motor", V2, "v2", KEY)
    p.state = "receiving"
    p.sender.on_state({"state": "receiving", "file": 0, "offset": 0, "need": [3, 4]})
    lines, bar = io.StringIO(), Tty()
    show_lines, show_bar = update.progress_printer(lines), update.progress_printer(bar)
    for k in range(len(p.sender.seq) + 1):
        p.sender.acked = k
        show_lines([p])
        show_bar([p])
    out = lines.getvalue().splitlines()
    assert out[0].startswith("motor1: 0% of") and out[-1].startswith("motor1: 100% of")
    assert len(out) <= 5  # a line per quarter, not per chunk
    assert "\n" not in bar.getvalue() and bar.getvalue().endswith("motor1 100%")
