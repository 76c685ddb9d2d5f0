"""The host's half of an update's wire format (docs/UPDATES.md, SPEC §9.2): the signed
manifest of an image and its chunks. The board's half is firmware/common/update.py.

    files = ota.image_files(stage)            # {path: bytes}: what an update may change
    text = ota.manifest_text("motor1", "motor", "0.3.0+gabc", files, trial_ms=60000)
    begin = ota.begin_message(key, text)      # {"op": "begin", "manifest": text, "hmac": hex}
    for payload in ota.chunks(index, files[path]): ...
"""

import hashlib
import hmac
import json
import pathlib
import struct

CHUNK_MAX = 1024  # firmware/common/update.py CHUNK_MAX
CHUNK_HEADER = "<HI"
MANIFEST_INDEX = 0xFFFF  # firmware/common/update.py MANIFEST_INDEX
TRIAL_MS = 60000  # a new image must report healthy within this, or the board goes back
KEY_BYTES = 32
# An update carries only the modules (common/, <kind>/): never the stable loader (main.py,
# loader.py: replaced over USB only), board.json (the site's: deploy), update.key or data files.
PACKAGES = ("common", "motor", "imu")


def image_files(stage):
    """{path on the board: bytes} of a built image's updatable files (common/, <kind>/)."""
    stage = pathlib.Path(stage)
    out = {}
    for p in sorted(stage.rglob("*")):
        rel = p.relative_to(stage).as_posix()
        if p.is_file() and rel.split("/")[0] in PACKAGES:
            out[rel] = p.read_bytes()
    return out


def manifest_text(node, kind, version, files, trial_ms=TRIAL_MS):
    """The manifest (the exact text that is signed): node, kind, version, trial_ms and
    [path, size, sha256] per file, in path order."""
    entries = [[p, len(d), hashlib.sha256(d).hexdigest()] for p, d in sorted(files.items())]
    return json.dumps(
        {"node": node, "kind": kind, "version": version, "trial_ms": trial_ms, "files": entries},
        separators=(",", ":"),
    )


def signature(key, text):
    return hmac.new(key, text.encode(), hashlib.sha256).hexdigest()


def begin_message(key, text):
    """The update's first message; the manifest text follows in chunks (manifest_sender)."""
    return {"op": "begin", "size": len(text.encode()), "hmac": signature(key, text)}


def manifest_sender(text):
    return Sender({MANIFEST_INDEX: text.encode()}, state="manifest")


def files_sender(text, files):
    """The Sender of an image's files {path: bytes}, indexed in the manifest's order."""
    return Sender({k: files[p] for k, p in enumerate(manifest_paths(text))})


def manifest_paths(text):
    return [e[0] for e in json.loads(text)["files"]]


def chunk(index, offset, data):
    return struct.pack(CHUNK_HEADER, index, offset) + bytes(data)


def chunks(index, data, size=CHUNK_MAX):
    """The chunks of one file, in order: (offset, payload)."""
    return [(o, chunk(index, o, data[o : o + size])) for o in range(0, len(data), size)]


def stored_manifest(text, key=None):
    """The manifest.json an image carries: the manifest and its signature ("" unsigned: a
    deploy without a key; the board only uses it to know its own files)."""
    return json.dumps({"manifest": text, "hmac": signature(key, text) if key else ""}) + "\n"


def parse_key(text):
    """A site key from its hex text; ValueError unless it is KEY_BYTES bytes."""
    key = bytes.fromhex(text.strip())
    if len(key) != KEY_BYTES:
        raise ValueError("an update key is %d bytes (%d hex digits)" % (KEY_BYTES, 2 * KEY_BYTES))
    return key


class Sender:
    """Which chunks go out next, from the board's acknowledgements (go-back-N over offsets).

    `files` are {index: bytes} (the image's files by manifest index, or the manifest itself).
    on_state(d) takes a report in `state` ({"file", "offset", "need", "gap"}) and returns
    the payloads to send: the window after the acknowledged position, or, the first time
    the board reports a gap at a position (the chunk after it was lost), the window again
    from there. timeout() resends the window when the board has said nothing for a while."""

    def __init__(self, files, window=4, state="receiving"):
        self.files = files
        self.state = state
        self.window = window
        self.seq = None  # [(index, offset, payload)] of the files the board needs
        self.acked = 0  # index into seq of the first chunk not acknowledged
        self.sent = 0  # index into seq of the first chunk never sent
        self.bytes_sent = 0
        self.chunks_sent = 0
        self._went_back = None  # the acknowledged position last gone back to

    def _plan(self, need):
        self.seq = [(k, o, p) for k in need for o, p in chunks(k, self.files[k])]

    def position(self, file, offset):
        for n, (k, o, _) in enumerate(self.seq):
            if (k, o) >= (file, offset):
                return n
        return len(self.seq)

    @property
    def done(self):
        return self.seq is not None and self.acked >= len(self.seq)

    def on_state(self, d):
        if d.get("state") != self.state:
            return []
        if self.seq is None:
            self._plan(d.get("need", []))
        at = self.position(d["file"], d["offset"])
        if at > self.acked:
            self.acked = at
        if d.get("gap") and self._went_back != self.acked and self.sent > self.acked:
            self._went_back = self.acked  # once per position: the rest of the window is
            self.sent = self.acked  # behind the lost chunk and says so too
        return self._more()

    def _more(self):
        out = []
        while self.sent < len(self.seq) and self.sent < self.acked + self.window:
            out.append(self.seq[self.sent][2])
            self.sent += 1
        self.chunks_sent += len(out)
        self.bytes_sent += sum(len(p) for p in out)
        return out

    def timeout(self):
        if self.seq is None:
            return []
        self.sent = self.acked
        return self._more()

    @property
    def total_bytes(self):
        return sum(len(p) - 6 for _, _, p in self.seq or [])
