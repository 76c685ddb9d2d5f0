"""An emulated board flash for the update path, with power cuts.

`Flash` has the methods of the firmware's `loader.Files` (open, rename, remove, mkdir, rmdir,
listdir, exists, free) over an in-memory tree, with LittleFS v2's guarantees and no more
(FACTS B5): a rename, a removal, a mkdir is one atomic step; what is written into a file
becomes visible at its close, all of it or none. It is harsher where LittleFS would be kinder:
opening an existing file for writing truncates it at once (LittleFS keeps the old content until
the close), so a cut in the middle of rewriting a file in place loses it.

Every change is a numbered step (`steps`, `log`). With `cut_at=N` the N-th step raises
PowerCut before it takes effect: what was committed stays, open files are lost, and the test
boots again on the same Flash (`revive()`).
"""

import errno


class PowerCut(BaseException):
    """The board lost power (BaseException: no firmware `except Exception` survives it)."""


def _missing(path):
    return OSError(errno.ENOENT, "ENOENT", path)


class _Writer:
    def __init__(self, flash, path):
        self.flash = flash
        self.path = path
        self.epoch = flash.epoch
        self.pending = bytearray()

    def write(self, data):
        self.flash.step("write %s (%d B)" % (self.path, len(data)))
        self._alive()
        self.pending += data
        return len(data)

    def close(self):
        if self.pending is None:
            return
        self.flash.step("close %s" % self.path)
        self._alive()
        self.flash.files[self.path] = bytes(self.pending)
        self.pending = None

    def _alive(self):
        if self.epoch != self.flash.epoch:
            raise OSError(errno.EBADF, "a file opened before the power cut")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is None or not issubclass(exc[0], PowerCut):
            self.close()
        return False


class _Reader:
    def __init__(self, data):
        self.data = data
        self.at = 0

    def read(self, n=-1):
        end = len(self.data) if n is None or n < 0 else self.at + n
        out = self.data[self.at : end]
        self.at += len(out)
        return out

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class Flash:
    def __init__(self, files=None, size=2 * 1024 * 1024):
        self.files = {}  # path -> bytes (committed)
        self.dirs = {""}
        self.size = size
        self.steps = 0
        self.cut_at = None
        self.log = []  # the steps' descriptions, in order
        self.epoch = 0  # counts the power cuts: files opened before one are dead
        self.root = ""
        for path, data in (files or {}).items():
            self._put(path, data)

    def _put(self, path, data):
        parts = path.split("/")
        for k in range(1, len(parts)):
            self.dirs.add("/".join(parts[:k]))
        self.files[path] = bytes(data)

    def step(self, what):
        self.steps += 1
        if self.cut_at is not None and self.steps == self.cut_at:
            self.cut_at = None
            self.epoch += 1
            raise PowerCut("power cut at step %d: %s" % (self.steps, what))
        self.log.append(what)

    def revive(self):
        """After a cut: the flash as committed (open files are lost)."""
        self.epoch += 1

    # -- loader.Files -----------------------------------------------------------------------
    def path(self, rel):
        return rel

    def _parent_ok(self, path):
        parent = path.rsplit("/", 1)[0] if "/" in path else ""
        if parent not in self.dirs:
            raise _missing(parent)

    def open(self, path, mode="rb"):
        if "w" in mode:
            self._parent_ok(path)
            if path in self.dirs:
                raise OSError(errno.EISDIR, "EISDIR", path)
            self.step("open %s" % path)
            self.files[path] = b""  # created (or truncated) at once; the data at the close
            return _Writer(self, path)
        if path not in self.files:
            raise _missing(path)
        return _Reader(self.files[path])

    def rename(self, a, b):
        if a not in self.files:
            raise _missing(a)
        self._parent_ok(b)
        self.step("rename %s -> %s" % (a, b))
        self.files[b] = self.files.pop(a)

    def remove(self, path):
        if path not in self.files:
            raise _missing(path)
        self.step("remove %s" % path)
        del self.files[path]

    def mkdir(self, path):
        if path in self.dirs or path in self.files:
            raise OSError(errno.EEXIST, "EEXIST", path)
        self._parent_ok(path)
        self.step("mkdir %s" % path)
        self.dirs.add(path)

    def rmdir(self, path):
        if path not in self.dirs or not path:
            raise _missing(path)
        if self.listdir(path):
            raise OSError(errno.ENOTEMPTY, "ENOTEMPTY", path)
        self.step("rmdir %s" % path)
        self.dirs.discard(path)

    def listdir(self, path):
        if path not in self.dirs:
            return []
        pre = path + "/" if path else ""
        names = set()
        for p in list(self.files) + list(self.dirs):
            if p and p.startswith(pre) and "/" not in p[len(pre) :]:
                names.add((p[len(pre) :], p in self.dirs))
        return sorted(names)

    def exists(self, path):
        return path in self.files or path in self.dirs

    def free(self):
        return self.size - sum(len(d) for d in self.files.values())

    # -- for tests --------------------------------------------------------------------------
    def tree(self, top):
        """{path under `top`: bytes} of the committed files."""
        pre = top + "/" if top else ""
        return {p[len(pre) :]: d for p, d in self.files.items() if p.startswith(pre)}


class CuttingFiles:
    """The firmware's flash access (an object with loader.Files' methods: the board's own
    filesystem, the process' working directory) with a power cut: the change `at` (a step
    number, or the first step whose description starts with that text, as Flash.log words
    them) raises PowerCut before it happens. Files are written unbuffered, so what a cut
    leaves on the disk is what the firmware had written. One counter may serve several
    boots (`cut` is spent once)."""

    def __init__(self, at):
        self.at = at
        self.steps = 0
        self.cut = None  # the step's description, once cut
        self.fs = None  # set by wrap()

    def wrap(self, fs):
        self.fs = fs
        return self

    def step(self, what):
        if self.cut is not None:
            return
        self.steps += 1
        at = self.at
        if (isinstance(at, int) and self.steps == at) or (
            isinstance(at, str) and what.startswith(at)
        ):
            self.cut = what
            raise PowerCut("power cut at update step %d: %s" % (self.steps, what))

    def open(self, rel, mode="rb"):
        if "w" not in mode:
            return self.fs.open(rel, mode)
        self.step("open %s" % rel)
        return _CutWriter(self, open(self.fs.path(rel), mode, buffering=0), rel)

    def rename(self, a, b):
        self.step("rename %s -> %s" % (a, b))
        self.fs.rename(a, b)

    def remove(self, rel):
        self.step("remove %s" % rel)
        self.fs.remove(rel)

    def mkdir(self, rel):
        self.step("mkdir %s" % rel)
        self.fs.mkdir(rel)

    def rmdir(self, rel):
        self.step("rmdir %s" % rel)
        self.fs.rmdir(rel)

    def __getattr__(self, name):  # path, listdir, exists, free: no change
        return getattr(self.fs, name)


class _CutWriter:
    def __init__(self, files, f, rel):
        self.files, self.f, self.rel = files, f, rel

    def write(self, data):
        self.files.step("write %s (%d B)" % (self.rel, len(data)))
        return self.f.write(data)

    def close(self):
        if not self.f.closed:
            self.files.step("close %s" % self.rel)
            self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if exc[0] is not None and issubclass(exc[0], PowerCut):
            self.f.close()  # the process "dies": nothing more is written
        else:
            self.close()
        return False
