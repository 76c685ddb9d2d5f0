"""Firmware updates over the broker (docs/UPDATES.md).

    stewart update [BOARD ...] [--site SITE] [--mpy] [--stop] [--trial-s S] [--force]

For each board named (all of the site's by default): build its image as deploy does (same
layout, same version string, --mpy), send a manifest signed with the site's update key
(the secrets file's `update_key`; `stewart deploy` put it on the board), then only the files
the board does not already have (it compares the manifest's sha256 with its own image's),
in chunks acknowledged by offset (a board that already runs the version is left alone
unless --force). Once every board has staged its image, each switches to
it and reboots on trial; the command waits until each reports its new version confirmed, or
that it rolled back and why. A board in DRIVE or TUNE refuses an update: `--stop` first
stops it and parks it in IDLE (confirmed); after an update every motor board boots unhomed
and must be homed again before it drives.
"""

import argparse
import json
import os
import queue
import sys
import tempfile
import time

import paho.mqtt.client as mqtt

from tools.rig import image, ota, site as sitemod

BEGIN_RETRY_S = 2.0
RESEND_S = 0.3  # no acknowledgement for this long while receiving: the window again
STOP_TIMEOUT_S = 30.0
REFUSING = ("DRIVE", "TUNE")
BOOTED = ("running", "trial", "rolled_back")  # update/state after a boot (firmware: boot_report)


class UpdateError(Exception):
    pass


class Plan:
    """One board's update: its image files, signed manifest and progress."""

    def __init__(self, node, kind, files, text, key):
        self.node = node
        self.kind = kind
        self.files = files
        self.text = text
        self.begin = ota.begin_message(key, text)
        self.version = json.loads(text)["version"]
        self.manifest_sender = ota.manifest_sender(text)
        self.sender = ota.files_sender(text, files)
        self.state = "begin"  # begin, manifest, receiving, staged, switching, done, failed
        self.result = None
        self.heard = 0.0
        self.started = time.monotonic()
        self.staged_s = None
        self.done_s = None

    def progress(self):
        s = self.sender
        if s.seq is None:
            return 0, 0
        acked = sum(len(p) - 6 for _, _, p in s.seq[: s.acked])
        return acked, s.total_bytes


def plan_for(node, kind, files, version, key, trial_ms=ota.TRIAL_MS):
    """The Plan that puts `files` {path: bytes} on `node` as `version`."""
    return Plan(node, kind, files, ota.manifest_text(node, kind, version, files, trial_ms), key)


def build_plans(site, boards, key, workdir, mpy=False, trial_ms=ota.TRIAL_MS, version_text=None):
    plans = []
    for b in boards:
        stage = image.build(
            b.kind,
            site.board_json(b.node, masked=True),
            "%s/%s" % (workdir, b.node),
            mpy=mpy,
            version_text=version_text,
        )
        plans.append(
            plan_for(b.node, b.kind, ota.image_files(stage), _version_of(stage), key, trial_ms)
        )
    return plans


def _version_of(stage):
    d = json.loads((stage / "manifest.json").read_text())
    return json.loads(d["manifest"])["version"]


class Broker:
    """A paho session (the controller's user) that queues the boards' status and update
    reports for run()."""

    def __init__(self, host, port, prefix, user=None, password=None):
        self.prefix = prefix
        self.inbox = queue.Queue()
        self.status = {}
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id="stewart-update-%d" % int(time.time() * 1000),
            protocol=mqtt.MQTTv311,
        )
        if user:
            self.client.username_pw_set(user, password)
        self.client.on_message = self._on_message
        self.client.connect(host, port, keepalive=10)
        self.client.subscribe(
            [(prefix + "/node/+/status", 1), (prefix + "/node/+/update/state", 1)]
        )
        self.client.loop_start()

    def _on_message(self, client, userdata, msg):
        try:
            body = json.loads(msg.payload)
        except ValueError:
            return
        parts = msg.topic.split("/")
        if msg.topic.endswith("/status"):
            self.status[parts[-2]] = body
        else:
            self.inbox.put((parts[-3], body, msg.retain))

    def drain(self):
        while True:
            try:
                self.inbox.get_nowait()
            except queue.Empty:
                return

    def send(self, node, what, payload, qos=0):
        topic = "%s/node/%s/update/%s" % (self.prefix, node, what)
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        self.client.publish(topic, payload, qos=qos)

    def cmd(self, node, name):
        self.client.publish(
            "%s/node/%s/cmd" % (self.prefix, node), json.dumps({"cmd": name}), qos=1
        )

    def close(self):
        self.client.disconnect()
        self.client.loop_stop()


def bring_to_idle(broker, plans, stop, out):
    """Refuse (UpdateError) if a board is in DRIVE or TUNE, unless `stop`: then stop it,
    park it (idle) and wait until it says IDLE."""
    busy = [p.node for p in plans if broker.status.get(p.node, {}).get("state") in REFUSING]
    if not busy:
        return
    if not stop:
        raise UpdateError(
            "%s in DRIVE or TUNE: an update needs the platform at standstill "
            "(stewart update --stop stops and parks it first)" % ", ".join(busy)
        )
    for node in busy:
        out("%s: stop, then idle" % node)
        broker.cmd(node, "stop")
        broker.cmd(node, "idle")
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while time.monotonic() < deadline:
        if all(broker.status.get(n, {}).get("state") == "IDLE" for n in busy):
            return
        time.sleep(0.05)
    raise UpdateError("%s did not reach IDLE within %.0f s" % (", ".join(busy), STOP_TIMEOUT_S))


def run(broker, plans, out=print, stop=False, timeout_s=300.0, progress=None, force=False):
    """Update every plan's board (unless it already runs the plan's version and not
    `force`); returns {node: (ok, text)}."""
    time.sleep(0.3)  # the retained statuses
    broker.drain()  # reports from before this update
    for p in plans:
        if not force and broker.status.get(p.node, {}).get("version") == p.version:
            p.state = "done"
            p.result = (True, "already runs %s" % p.version)
            out("%s: already runs %s" % (p.node, p.version))
    todo = [p for p in plans if p.state != "done"]
    if todo:
        bring_to_idle(broker, todo, stop, out)
        _update(broker, todo, out, stop, timeout_s, progress)
    return {p.node: p.result for p in plans}


def _update(broker, plans, out, stop, timeout_s, progress):
    by_node = {p.node: p for p in plans}
    for p in plans:
        broker.send(p.node, "cmd", p.begin, qos=1)
        p.heard = time.monotonic()
    deadline = time.monotonic() + timeout_s
    committed = False
    while time.monotonic() < deadline:
        try:
            node, d, retained = broker.inbox.get(timeout=0.05)
        except queue.Empty:
            node = d = None
        now = time.monotonic()
        p = by_node.get(node)
        if p is not None and not (retained and p.state != "switching"):
            _on_state(broker, p, d, now, out)
        for q in plans:
            if q.state == "begin" and now - q.heard > BEGIN_RETRY_S:
                broker.send(q.node, "cmd", q.begin, qos=1)
                q.heard = now
            elif q.state in ("manifest", "receiving") and now - q.heard > RESEND_S:
                sender = q.manifest_sender if q.state == "manifest" else q.sender
                for payload in sender.timeout():
                    broker.send(q.node, "chunk", payload)
                q.heard = now
        if progress is not None:
            progress(plans)
        if not committed and all(q.state in ("staged", "failed") for q in plans):
            if all(q.state == "failed" for q in plans):
                break
            bring_to_idle(broker, [q for q in plans if q.state == "staged"], stop, out)
            for q in plans:
                if q.state == "staged":
                    broker.send(q.node, "cmd", {"op": "commit"}, qos=1)
                    q.state = "switching"
                    out("%s: switching to %s" % (q.node, q.version))
            committed = True
        if all(q.state in ("done", "failed") for q in plans):
            break
    for q in plans:
        if q.result is None:
            q.result = (False, "no answer within %.0f s (state %s)" % (timeout_s, q.state))


def _on_state(broker, p, d, now, out):
    p.heard = now
    state = d.get("state")
    if p.state in ("begin", "manifest", "receiving", "staged"):
        if state in BOOTED:  # a boot's report: the board reset in the middle (power?)
            p.state = "failed"
            why = "the board rebooted during the update; it runs %s" % d.get("running")
            p.result = (False, why)
            out("%s: FAILED: rebooted during the update" % p.node)
            return
        if d.get("error") and state == "idle":
            p.state = "failed"
            p.result = (False, d["error"])
            out("%s: FAILED: %s" % (p.node, d["error"]))
            return
        if state == "manifest":
            p.state = "manifest"
            for payload in p.manifest_sender.on_state(d):
                broker.send(p.node, "chunk", payload)
        elif state in ("clearing", "receiving") and d.get("version") == p.version:
            if p.state in ("begin", "manifest"):
                need = d.get("need")
                if need is not None:
                    out("%s: sending %d of %d files" % (p.node, len(need), len(p.files)))
            if state == "receiving":
                p.state = "receiving"
                for payload in p.sender.on_state(d):
                    broker.send(p.node, "chunk", payload)
        elif state == "staged" and d.get("version") == p.version:
            if p.state != "staged":
                p.staged_s = now - p.started
                out("%s: staged (%d bytes sent)" % (p.node, p.sender.bytes_sent))
            p.state = "staged"
        return
    if p.state == "switching":
        if state == "running" and d.get("running") == p.version:
            p.state = "done"
            p.done_s = now - p.started
            p.result = (True, "%s confirmed" % p.version)
            out("%s: %s running, confirmed" % (p.node, p.version))
        elif state == "running" and d.get("running") != p.version:
            p.state = "failed"
            p.result = (False, "came back on %s: the switch did not happen" % d.get("running"))
            out("%s: FAILED: back on %s without switching" % (p.node, d.get("running")))
        elif state == "rolled_back":
            why = (d.get("rolled_back") or {}).get("why")
            p.state = "failed"
            p.result = (False, "rolled back to %s: %s" % (d.get("running"), why))
            out("%s: ROLLED BACK: %s" % (p.node, why))


def progress_printer(stream=sys.stdout):
    """A one-line bar on a terminal; a line per board and 25 % otherwise."""
    shown = {}
    tty = stream.isatty()

    def show(plans):
        parts = []
        for p in plans:
            done, total = p.progress()
            pct = 100 * done // total if total else (100 if p.state != "begin" else 0)
            parts.append("%s %3d%%" % (p.node, pct))
            if not tty and pct // 25 != shown.get(p.node, -1):
                shown[p.node] = pct // 25
                stream.write("%s: %d%% of %d bytes\n" % (p.node, pct, total))
        if tty:
            stream.write("\r" + "  ".join(parts))
        stream.flush()

    return show


def main(argv=None):
    ap = argparse.ArgumentParser(prog="stewart update", description=__doc__.splitlines()[0])
    ap.add_argument("boards", nargs="*", help="nodes to update (default: all of the site's)")
    ap.add_argument("--site", default=os.environ.get("STEWART_SITE"), help="the site file")
    ap.add_argument("--secrets", help="the secrets file (default: <rig>.secrets.json)")
    ap.add_argument("--mpy", action="store_true", help="precompile the modules (mpy-cross)")
    ap.add_argument("--stop", action="store_true", help="stop and park boards in DRIVE/TUNE")
    ap.add_argument(
        "--trial-s",
        type=float,
        default=ota.TRIAL_MS / 1000,
        help="seconds a new image has to report healthy before the board goes back",
    )
    ap.add_argument("--timeout-s", type=float, default=300.0, help="give up after this long")
    ap.add_argument("--force", action="store_true", help="also boards that run this version")
    ap.add_argument(
        "--micropython",
        metavar="FILE",
        help="update MicroPython itself (not supported yet: docs/UPDATES.md says why)",
    )
    args = ap.parse_args(argv)
    if args.micropython:
        print(
            "update: --micropython is not implemented: see docs/UPDATES.md (MicroPython "
            "itself); flash it over USB with `stewart flash`",
            file=sys.stderr,
        )
        return 2
    if not args.site:
        ap.error("name the site file: --site site/<rig>.json (or set STEWART_SITE)")
    try:
        site = sitemod.load(args.site, args.secrets)
        boards = site.select(args.boards)
        key = site.update_key()
        user = site.controller_user
        password = site.mqtt_password(user)
    except sitemod.SiteError as e:
        print("update: %s" % e, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="update-") as tmp:
        plans = build_plans(site, boards, key, tmp, args.mpy, int(args.trial_s * 1000))
        b = site.broker
        broker = Broker(b["host"], b["port"], site.prefix, user, password)
        try:
            results = run(
                broker,
                plans,
                out=lambda s: print("\nupdate: " + s, flush=True),
                stop=args.stop,
                timeout_s=args.timeout_s,
                progress=progress_printer(),
                force=args.force,
            )
        except UpdateError as e:
            print("update: %s" % e, file=sys.stderr)
            return 1
        finally:
            broker.close()
    print("\nupdate report:")
    for node, (ok, text) in results.items():
        print("  %-8s %-6s %s" % (node, "OK" if ok else "FAILED", text))
    print("motor boards boot unhomed after an update: home them before they drive")
    return 0 if all(ok for ok, _ in results.values()) else 1


if __name__ == "__main__":
    from tools.rig.cli import exit_cleanly

    exit_cleanly(main)
