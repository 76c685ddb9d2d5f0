# Firmware updates over the link (SPEC §9.2 update topics, docs/UPDATES.md): a signed
# manifest, the files that differ sent in chunks acknowledged by offset, the others copied
# from the running image, all staged into the image directory that does not run; then one
# rename switches the next boot to it, on trial (loader.py).
#
# The control loop keeps its period: a message only queues a chunk; step(), once per poll,
# makes at most one flash write of at most CHUNK_MAX bytes (or one removal while clearing
# the old image). Nothing that runs changes before the switch: a refused manifest, a chunk
# that does not verify, a power cut while staging leave the running image as it was.
from binascii import unhexlify
from hashlib import sha256
import json
import struct
from time import ticks_diff

import loader
from common import sign
from common.log import log

KEY_FILE = "update.key"  # the site's key, hex; put there by `stewart deploy`, never in an image
MANIFEST_FILE = "manifest.json"  # in each image: {"manifest": the signed text, "hmac": hex}
CHUNK_MAX = 1024  # data bytes per chunk (+ 6 header bytes: under the link's 2048-byte packet)
CHUNK_HEADER = "<HI"  # the manifest's file index, the offset in that file
HEADER_LEN = 6
QUEUE = 4  # chunks received and not yet written (4 KB of RAM at most)
TRIAL_MS = (5000, 600000)  # the manifest's trial_ms must lie within these
HEALTHY_MS = 3000  # a trial image connected this long (status published) is confirmed
SWITCH_MS = 300  # from the switch to the reset: the reply goes out first
MAX_FILE = 262144  # bytes: no firmware file is near this
FREE_MARGIN = 16384  # bytes the flash keeps free beyond a staged image

MANIFEST_INDEX = 0xFFFF  # the chunks' file index of the manifest itself
MANIFEST_MAX = 8192  # bytes of manifest text (held in RAM until it verifies)

IDLE = "idle"
OFFERED = "manifest"  # receiving the manifest
CLEARING = "clearing"  # removing what the other image directory held
RECEIVING = "receiving"
STAGED = "staged"
SWITCHING = "switching"


def _name_ok(part):
    if not part or part[0] == ".":
        return False
    for c in part:
        if not (c.isalpha() or c.isdigit() or c in "_-."):
            return False
    return True


def check_manifest(m, node, kind):
    """The files of manifest `m` (a dict), as [(path, size, sha256 bytes)]; ValueError if it
    is not one for this board."""
    if m.get("node") != node or m.get("kind") != kind:
        raise ValueError("manifest is for %s (%s), not %s" % (m.get("node"), m.get("kind"), node))
    if not isinstance(m.get("version"), str):
        raise ValueError("manifest has no version")
    t = m.get("trial_ms")
    if not isinstance(t, int) or not TRIAL_MS[0] <= t <= TRIAL_MS[1]:
        raise ValueError("trial_ms must be an integer %d..%d" % TRIAL_MS)
    files = m.get("files")
    if not isinstance(files, list) or not files:
        raise ValueError("manifest has no files")
    out = []
    seen = set()
    for e in files:
        if not isinstance(e, list) or len(e) != 3:
            raise ValueError("a manifest file is [path, size, sha256]")
        path, size, digest = e
        parts = path.split("/") if isinstance(path, str) else ()
        if (
            len(parts) < 2
            or parts[0] not in ("common", kind)
            or not all(_name_ok(p) for p in parts)
            or not (path.endswith(".py") or path.endswith(".mpy"))
            or path in seen
        ):
            raise ValueError("manifest path %r is not a firmware module" % (path,))
        if not isinstance(size, int) or not 0 <= size <= MAX_FILE:
            raise ValueError("%s: size must be 0..%d" % (path, MAX_FILE))
        if not isinstance(digest, str) or len(digest) != 64:
            raise ValueError("%s: sha256 must be 64 hex digits" % path)
        seen.add(path)
        out.append((path, size, unhexlify(digest)))
    return out


def read_key(fs):
    try:
        with fs.open(KEY_FILE, "rb") as f:
            return unhexlify(f.read().strip())
    except (OSError, ValueError):
        return None


def join(slot, path):
    return slot + "/" + path if slot else path


def make_dirs(fs, path):
    parts = path.split("/")
    for k in range(1, len(parts)):
        d = "/".join(parts[:k])
        if not fs.exists(d):
            fs.mkdir(d)


class _Target:
    """One file being written into the staged image, hashed as it goes."""

    def __init__(self, fs, path, size, digest):
        self.fs = fs
        self.path = path
        self.size = size
        self.digest = digest
        self.done = 0
        self._f = None
        self._h = sha256()

    def write(self, data):
        if self._f is None:
            make_dirs(self.fs, self.path)
            self._f = self.fs.open(self.path, "wb")
        if data:
            self._f.write(data)
            self._h.update(data)
            self.done += len(data)

    def finish(self):
        """None when the file is complete and its sha256 is the manifest's, else why not."""
        if self._f is None:
            self.write(b"")
        self.close()
        if self.done != self.size:
            return "%s: %d of %d bytes" % (self.path, self.done, self.size)
        if not sign.equal(self._h.digest(), self.digest):
            return "%s: sha256 differs from the manifest's" % self.path

    def close(self):
        if self._f is not None:
            self._f.close()
            self._f = None


class Updater:
    """The board's side of an update. `node` gives name, kind, report(), update_refused()
    (None, or why its state forbids an update) and publish_update(dict, retain)."""

    def __init__(self, node, fs=None, reset=None):
        self.node = node
        self.fs = fs if fs is not None else loader.Files()
        self._reset = reset
        self.state = IDLE
        self.version = None  # of the image being staged
        self.slot = None  # where it is staged
        self.error = None
        self.on_trial = False
        self.rolled_back = None  # the loader's rollback record, until reported
        self.written = 0  # bytes written into staged images since boot
        self._files = []
        self._queue = []
        self._source = None  # the running image's file being copied
        self._text = bytearray()  # the manifest as it arrives
        self._healthy_ms = None
        self._switch_ms = None
        self.boot_checks()

    # -- boot -------------------------------------------------------------------------------
    def boot_checks(self):
        fs = self.fs
        self.on_trial = fs.exists(loader.TRIAL)
        self.rolled_back = loader.read_json(fs, loader.ROLLBACK)

    def boot_report(self):
        """The retained record of what this boot runs (the host reads it after a switch)."""
        d = {"state": "trial" if self.on_trial else "running", "slot": self.running_slot()}
        if self.rolled_back is not None:
            d["state"] = "rolled_back"
            d["rolled_back"] = self.rolled_back
        return d

    def running_slot(self):
        if self.on_trial:
            t = loader.read_json(self.fs, loader.TRIAL)
            if t is not None:
                return t.get("slot")
        return loader.active_slot(self.fs)

    def on_link_up(self):
        if self.rolled_back is not None:
            why = self.rolled_back.get("why")
            self.node.report(
                "update",
                "rolled back from %s (%s): %s"
                % (self.rolled_back.get("version"), self.rolled_back.get("slot"), why),
                force=True,
            )
        self.node.publish_update(self.boot_report(), True)
        if self.rolled_back is not None:
            loader.discard(self.fs, loader.ROLLBACK)
            self.rolled_back = None

    # -- messages ---------------------------------------------------------------------------
    def on_cmd(self, d):
        op = d.get("op")
        if self.state == SWITCHING and op in ("begin", "abort"):
            raise ValueError("switched to %s: the board is resetting" % self.version)
        if op == "begin":
            self._begin(d)
        elif op == "commit":
            self._commit()
        elif op == "abort":
            self._stop(None)
            self._publish()
        elif op == "state":
            self._publish()
        else:
            raise ValueError("update op must be begin, commit, abort or state")

    def _refuse(self, why):
        self._stop(why)
        self._publish()
        raise ValueError(why)

    def _begin(self, d):
        why = self.node.update_refused()
        if why is None and self.on_trial:
            why = "this image is on trial: wait until it is confirmed"
        if why is not None:
            self._refuse("update refused: " + why)
        key = read_key(self.fs)
        if key is None:
            self._refuse("no update key on the board (stewart deploy puts it there)")
        size = d.get("size")
        mac = d.get("hmac")
        if not isinstance(size, int) or not 0 < size <= MANIFEST_MAX or not isinstance(mac, str):
            self._refuse("begin needs size (1..%d bytes of manifest) and hmac (hex)" % MANIFEST_MAX)
        try:
            mac = unhexlify(mac)
        except ValueError:
            mac = b""
        self._stop(None)
        self._key = key
        self._mac = mac
        self._hmac_hex = d["hmac"]
        self._text = bytearray()
        self._text_size = size
        self.state = OFFERED
        self._publish()

    def _manifest_chunk(self, index, offset, data):
        """The manifest arrives in chunks too (it is over the link's packet limit)."""
        if index != MANIFEST_INDEX or offset != len(self._text):
            self._ack(offset > len(self._text))
            return
        if len(data) == 0 or offset + len(data) > self._text_size:
            self.fail("manifest chunk at %d does not fit its %d bytes" % (offset, self._text_size))
            return
        self._text.extend(data)
        if len(self._text) < self._text_size:
            self._ack()
            return
        text = bytes(self._text).decode()
        self._text = bytearray()
        self._accept(text)

    def _accept(self, text):
        if not sign.equal(sign.hmac_sha256(self._key, text.encode()), self._mac):
            self._refuse("manifest does not verify under the site key")
        try:
            m = json.loads(text)
            files = check_manifest(m, self.node.name, self.node.kind)
        except ValueError as e:
            self._refuse("manifest refused: %s" % e)
        self._free_space(sum(f[1] for f in files))
        running = self.running_slot()
        self.slot = "b" if running == "a" else "a"
        self.version = m["version"]
        self._trial_ms = m["trial_ms"]
        self._signed = {"manifest": text, "hmac": self._hmac_hex}
        have = self._running_files(running)
        self._files = []
        for path, size, digest in files:
            if size == 0:
                source = ""  # made here, nothing to send or copy
            else:
                source = join(running, path) if have.get(path) == digest else None
            self._files.append([_Target(self.fs, join(self.slot, path), size, digest), source])
        self._clear = [self.slot]
        self.state = CLEARING
        log("update", "staging %s into %s/" % (self.version, self.slot))
        self._publish()

    def _free_space(self, need):
        free = self.fs.free()
        if free is not None and free < need + FREE_MARGIN:
            self._refuse("not enough flash: %d bytes free, %d needed" % (free, need + FREE_MARGIN))

    def _running_files(self, slot):
        d = loader.read_json(self.fs, join(slot, MANIFEST_FILE))
        try:
            m = json.loads(d["manifest"]) if d else {}
            return {p: unhexlify(s) for p, _, s in m.get("files", [])}
        except (ValueError, TypeError, KeyError):
            return {}

    def on_chunk(self, msg):
        """A chunk: queued if it is the next one wanted, else only acknowledged again."""
        if self.state not in (OFFERED, RECEIVING) or len(msg) < HEADER_LEN:
            return
        index, offset = struct.unpack(CHUNK_HEADER, msg[:HEADER_LEN])
        if self.state == OFFERED:
            self._manifest_chunk(index, offset, msg[HEADER_LEN:])
            return
        want = self._want
        if want is None or (index, offset) < want:
            self._ack()  # repeated: the host learns where the board is
            return
        if (index, offset) != want or len(self._queue) >= QUEUE:
            self._ack(True)  # one was lost (or the queue is full): the host goes back
            return
        t = self._files[index][0]
        n = len(msg) - HEADER_LEN
        if n == 0 or n > CHUNK_MAX or offset + n > t.size:
            self.fail("chunk of %d bytes at %s:%d does not fit" % (n, t.path, offset))
            return
        self._queue.append((index, msg[HEADER_LEN:]))
        self._want = self._next_wanted(index, offset + n)

    def _next_wanted(self, index, offset):
        if offset < self._files[index][0].size:
            return (index, offset)
        return self._first_wanted(index + 1)

    def _first_wanted(self, index):
        for k in range(index, len(self._files)):
            if self._files[k][1] is None:
                return (k, 0)
        return None

    def _commit(self):
        if self.state == SWITCHING:
            return
        if self.state != STAGED:
            self._refuse("commit refused: nothing staged (%s)" % self.state)
        why = self.node.update_refused()
        if why is not None:
            self._refuse("commit refused: " + why)
        loader.switch(self.fs, self.slot, self.version, self._trial_ms)
        self.state = SWITCHING
        self._switch_ms = None
        log("update", "switched to %s (%s/), on trial" % (self.version, self.slot))
        self._publish()

    # -- the loop's part --------------------------------------------------------------------
    def busy(self):
        return self.state != IDLE

    def step(self, now_ms, connected):
        """Once per poll: at most one flash write (or removal)."""
        if self.on_trial:
            self._trial_step(now_ms, connected)
        s = self.state
        if s == CLEARING:
            self._clear_step()
        elif s == RECEIVING:
            self._receive_step()
        elif s == SWITCHING:
            if self._switch_ms is None:
                self._switch_ms = now_ms
            elif ticks_diff(now_ms, self._switch_ms) >= SWITCH_MS:
                self.reset()

    def reset(self):
        if self._reset is not None:
            self._reset()
            return
        import machine

        machine.reset()

    def _trial_step(self, now_ms, connected):
        if not connected:
            self._healthy_ms = None
        elif self._healthy_ms is None:
            self._healthy_ms = now_ms
        elif ticks_diff(now_ms, self._healthy_ms) >= HEALTHY_MS:
            loader.confirm(self.fs)
            self.on_trial = False
            log("update", "this image is confirmed")
            self.node.publish_update(self.boot_report(), True)

    def _clear_step(self):
        stack = self._clear
        d = stack[-1]
        entries = self.fs.listdir(d)
        if entries:
            name, is_dir = entries[0]
            if is_dir:
                stack.append(d + "/" + name)
            else:
                self.fs.remove(d + "/" + name)
            return
        if len(stack) > 1:
            self.fs.rmdir(stack.pop())
            return
        if not self.fs.exists(d):
            self.fs.mkdir(d)
        self.state = RECEIVING
        self._queue = []
        self._copy = 0
        self._want = self._first_wanted(0)
        self._source = None
        self._publish()

    def _receive_step(self):
        if self._queue:
            index, data = self._queue.pop(0)
            t = self._files[index][0]
            t.write(data)
            self.written += len(data)
            if t.done == t.size and not self._finish(t):
                return
            self._ack()
            self._check_staged()
            return
        if self._copy < len(self._files):
            self._copy_step()
            self._check_staged()

    def _copy_step(self):
        while self._copy < len(self._files) and self._files[self._copy][1] is None:
            self._copy += 1
        if self._copy >= len(self._files):
            return
        t, source = self._files[self._copy]
        if not source:
            self._copy += 1
            self._finish(t)
            return
        if self._source is None:
            self._source = self.fs.open(source, "rb")
        data = self._source.read(CHUNK_MAX)
        t.write(data)
        self.written += len(data)
        if t.done >= t.size or not data:
            self._source.close()
            self._source = None
            self._copy += 1
            self._finish(t)

    def _finish(self, t):
        why = t.finish()
        if why is not None:
            self.fail(why)
            return False
        return True

    def _check_staged(self):
        if self.state != RECEIVING or self._want is not None or self._queue:
            return
        if self._copy < len(self._files) and any(
            f[1] is not None for f in self._files[self._copy :]
        ):
            return
        loader.write_json(self.fs, join(self.slot, MANIFEST_FILE), self._signed)
        self.state = STAGED
        log("update", "%s staged in %s/" % (self.version, self.slot))
        self._publish()

    # -- ending -----------------------------------------------------------------------------
    def fail(self, why):
        self._stop(why)
        self.node.report("update", why, force=True)
        self._publish()

    def _stop(self, why):
        for t, _ in self._files:
            t.close()
        source = self._source
        if source is not None:
            source.close()
            self._source = None
        self._files = []
        self._queue = []
        self.state = IDLE
        self.error = why

    # -- reports ----------------------------------------------------------------------------
    def _ack(self, gap=False):
        """The acknowledgement (the position written up to) is the state report; `gap`: a
        chunk came that is not the next one (the one before it was lost)."""
        self._publish(gap)

    def _publish(self, gap=False):
        d = {"state": self.state, "version": self.version, "slot": self.slot}
        if gap:
            d["gap"] = True
        if self.error is not None and self.state == IDLE:
            d["error"] = self.error
        if self.state == OFFERED:
            d["file"], d["offset"] = MANIFEST_INDEX, len(self._text)
            d["need"] = [MANIFEST_INDEX]
        if self.state == RECEIVING:
            w = self._written_position()
            d["file"], d["offset"] = w
            d["need"] = [k for k in range(len(self._files)) if self._files[k][1] is None]
        self.node.publish_update(d, False)

    def _written_position(self):
        """(index, offset) up to which the chunks are written: the acknowledgement."""
        for k in range(len(self._files)):
            t, source = self._files[k]
            if source is None and t.done < t.size:
                return (k, t.done)
        return (len(self._files), 0)
