"""The board's flash filesystem, rooted in a host directory, and MicroPython's `os` over it."""

import builtins
import errno
import os
import posixpath
import types

FLASH_BYTES = 2 * 1024 * 1024 - 4096 * 4  # a 4 MB module's default vfs partition, about
BLOCK = 4096


class Flash:
    """The board's filesystem rooted in a host directory. Paths are MicroPython paths ('/' is
    the flash root, relative to the board's cwd); no path resolves outside the root."""

    S_IFDIR = 0x4000
    S_IFREG = 0x8000

    def __init__(self, root, on_write_open=None):
        self.root = os.path.realpath(root)
        self.cwd = "/"
        self.on_write_open = on_write_open

    def board_path(self, path):
        if isinstance(path, bytes):
            path = path.decode()
        if not isinstance(path, str):
            raise TypeError("can't convert %s to str" % type(path).__name__)
        p = posixpath.normpath(posixpath.join(self.cwd, path)) if path else self.cwd
        return posixpath.normpath("/" + p.lstrip("/"))  # "/.." is "/": nothing above the root

    def host(self, path):
        rel = self.board_path(path).lstrip("/")
        real = os.path.join(self.root, rel) if rel else self.root
        parts = rel.split("/") if rel else []
        cur = self.root
        for part in parts:  # no symlinks on a board's flash: never follow one out
            cur = os.path.join(cur, part)
            if os.path.islink(cur):
                raise OSError(errno.ENOENT, "ENOENT")
        return real

    @staticmethod
    def _oserror(e):
        code = e.errno if isinstance(e, OSError) and e.errno else errno.EIO
        return OSError(code, errno.errorcode.get(code, str(code)))

    def open(self, path, mode="r", *args, **kwargs):
        real = self.host(path)
        if any(c in mode for c in "wax+") and self.on_write_open is not None:
            self.on_write_open(self.board_path(path))
        try:
            return builtins.open(real, mode, *args, **kwargs)
        except OSError as e:
            raise self._oserror(e) from None

    def stat_tuple(self, path):
        try:
            st = os.stat(self.host(path))
        except OSError as e:
            raise self._oserror(e) from None
        is_dir = os.path.isdir(self.host(path))
        mode = self.S_IFDIR if is_dir else self.S_IFREG
        size = 0 if is_dir else st.st_size
        t = int(st.st_mtime)
        return (mode, 0, 0, 0, 0, 0, size, t, t, t)

    def used_bytes(self):
        n = 0
        for dirpath, dirnames, filenames in os.walk(self.root):
            n += BLOCK * len(dirnames)
            for f in filenames:
                n += (os.path.getsize(os.path.join(dirpath, f)) + BLOCK - 1) // BLOCK * BLOCK
        return n

    def module(self, release):
        """A MicroPython-shaped `os` module over this flash."""
        fs = self
        m = types.ModuleType("os")
        m.sep = "/"

        def wrap(fn):
            def f(*a):
                try:
                    return fn(*a)
                except OSError as e:
                    raise fs._oserror(e) from None

            f.__name__ = fn.__name__
            return f

        def ilistdir(path=""):
            real = fs.host(path)
            if not os.path.isdir(real):
                raise OSError(errno.ENOENT if not os.path.exists(real) else errno.ENOTDIR, "ENOENT")
            out = []
            for name in sorted(os.listdir(real)):
                p = os.path.join(real, name)
                if os.path.islink(p):
                    continue
                if os.path.isdir(p):
                    out.append((name, fs.S_IFDIR, 0, 0))
                else:
                    out.append((name, fs.S_IFREG, 0, os.path.getsize(p)))
            return iter(out)

        def listdir(path=""):
            return [t[0] for t in ilistdir(path)]

        def mkdir(path):
            os.mkdir(fs.host(path))

        def remove(path):
            real = fs.host(path)
            if os.path.isdir(real):
                raise OSError(errno.EISDIR, "EISDIR")
            os.remove(real)

        def rmdir(path):
            real = fs.host(path)
            if fs.board_path(path) == "/":
                raise OSError(errno.EINVAL, "EINVAL")
            os.rmdir(real)

        def rename(old, new):
            os.rename(fs.host(old), fs.host(new))

        def getcwd():
            return fs.cwd

        def chdir(path):
            real = fs.host(path)
            if not os.path.isdir(real):
                raise OSError(errno.ENOENT, "ENOENT")
            fs.cwd = fs.board_path(path)

        def stat(path):
            return fs.stat_tuple(path)

        def statvfs(path):
            fs.stat_tuple(path)
            blocks = FLASH_BYTES // BLOCK
            free = max(0, blocks - fs.used_bytes() // BLOCK)
            return (BLOCK, BLOCK, blocks, free, free, 0, 0, 0, 0, 255)

        class uname_result(tuple):
            sysname = property(lambda s: s[0])
            nodename = property(lambda s: s[1])
            release = property(lambda s: s[2])
            version = property(lambda s: s[3])
            machine = property(lambda s: s[4])

        def uname():
            return uname_result(
                (
                    "esp32",
                    "esp32",
                    release,
                    "v%s on 2024-11-29" % release,
                    "Generic ESP32 module with ESP32",
                )
            )

        for fn in (ilistdir, listdir, mkdir, remove, rmdir, rename, getcwd, chdir, stat, statvfs):
            setattr(m, fn.__name__, wrap(fn))
        m.uname = uname
        m.sync = lambda: None
        m.urandom = os.urandom
        return m
