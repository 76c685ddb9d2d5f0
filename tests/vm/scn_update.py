# Scenario: an update staged by common/update.py on a real filesystem (the VM's), every step
# as a board's poll makes it: HMAC-SHA256 over hashlib, the manifest and file chunks, the
# copies, the switch (firmware/loader.py). Prints one JSON line; in the MicroPython VM also
# the heap the staging keeps and the largest flash write of one step.
import vclock

import gc
import json
import os
import struct
from binascii import hexlify
from hashlib import sha256

import loader
from common import sign, update

ROOT = "/tmp/flash" if vclock.MICROPYTHON else "/tmp/scn-update-flash"
KEY = bytes(range(32))


def rmtree(d):
    try:
        names = os.listdir(d)
    except OSError:
        return
    for n in names:
        p = d + "/" + n
        if os.stat(p)[0] & 0x4000:
            rmtree(p)
        else:
            os.remove(p)
    os.rmdir(d)


def put(fs, path, data):
    update.make_dirs(fs, path)
    with fs.open(path, "wb") as f:
        f.write(data)


def manifest(files, version):
    entries = [
        [p, len(files[p]), hexlify(sha256(files[p]).digest()).decode()] for p in sorted(files)
    ]
    return json.dumps(
        {"node": "motor1", "kind": "motor", "version": version, "trial_ms": 60000, "files": entries}
    )


class Node:
    name = "motor1"
    kind = "motor"

    def __init__(self):
        self.last = None
        self.reports = []

    def report(self, what, reason, force=False):
        self.reports.append(reason)

    def update_refused(self):
        return None

    def publish_update(self, d, retain):
        self.last = d


class Writes:
    """loader.Files, counting the bytes each step writes."""

    def __init__(self, fs):
        self.fs = fs
        self.step_bytes = 0

    def __getattr__(self, name):
        return getattr(self.fs, name)

    def open(self, rel, mode="rb"):
        f = self.fs.open(rel, mode)
        if "w" not in mode:
            return f
        outer = self

        class Counted:
            def write(self, data):
                outer.step_bytes += len(data)
                return f.write(data)

            def close(self):
                f.close()

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

        return Counted()


def main():
    rmtree(ROOT)
    os.mkdir(ROOT)
    fs = Writes(loader.Files(ROOT))
    v1 = {
        "common/__init__.py": b"",
        "common/a.py": bytes(range(256)) * 20,
        "motor/__init__.py": b"",
        "motor/b.py": b"# v1\n" * 400,
    }
    v2 = dict(v1)
    v2["motor/b.py"] = b"# v2\n" * 420
    for p, d in v1.items():
        put(fs, p, d)
    put(fs, "manifest.json", json.dumps({"manifest": manifest(v1, "v1"), "hmac": ""}).encode())
    put(fs, "update.key", hexlify(KEY))
    node = Node()
    u = update.Updater(node, fs, reset=lambda: None)
    text = manifest(v2, "v2")
    mac = hexlify(sign.hmac_sha256(KEY, text.encode())).decode()
    u.on_cmd({"op": "begin", "size": len(text), "hmac": mac})
    raw = text.encode()
    for o in range(0, len(raw), update.CHUNK_MAX):
        u.on_chunk(struct.pack("<HI", update.MANIFEST_INDEX, o) + raw[o : o + update.CHUNK_MAX])
    paths = sorted(v2)
    gc.collect()
    heap0 = gc.mem_alloc() if vclock.MICROPYTHON else 0
    heap_max = 0
    worst_write = 0
    steps = 0
    while u.state not in ("staged", "idle") and steps < 1000:
        d = node.last
        if d and d.get("state") == "receiving" and d["file"] < len(paths):
            k, o = d["file"], d["offset"]
            data = v2[paths[k]][o : o + update.CHUNK_MAX]
            u.on_chunk(struct.pack("<HI", k, o) + data)
        fs.step_bytes = 0
        u.step(steps * 10, True)
        worst_write = max(worst_write, fs.step_bytes)
        steps += 1
        if vclock.MICROPYTHON:
            heap_max = max(heap_max, gc.mem_alloc() - heap0)
    staged = {}
    for p in paths:
        with fs.open("a/" + p, "rb") as f:
            staged[p] = f.read() == v2[p]
    u.on_cmd({"op": "commit"})
    vectors = [hexlify(sign.hmac_sha256(k, m)).decode() for k, m in VECTORS]
    vclock.emit(
        {
            "impl": vclock.IMPL,
            "state": u.state,
            "staged": staged,
            "pointer": loader.read_json(fs, loader.TRIAL),
            "reports": node.reports,
            "worst_write": worst_write,
            "heap_max": heap_max,
            "hmac": vectors,
        }
    )
    rmtree(ROOT)


VECTORS = [
    (b"", b""),
    (b"key", b"The quick brown fox jumps over the lazy dog"),
    (b"k" * 100, b"x" * 300),
]
main()
