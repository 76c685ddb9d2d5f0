"""micropython-lib's genuine `umqtt.simple`, release 1.3.4 from the package registry (PyPI),
loaded under CPython over a MicroPython-style socket module, for tests that run the firmware
over the real client instead of the emulator's stand-in.

The registry holds it as an sdist without setup.py, which `pip download` refuses to prepare;
the archive itself is fetched from the registry's simple index (PEP 503, what pip reads:
the index pip is configured with: $PIP_INDEX_URL, `pip config`, else pip's
default), checked against its pinned sha256 and unpacked into a cache
directory. `load()` returns the module, or raises Unavailable when the registry cannot be
reached (tests skip then, saying so).

Its imports are MicroPython's u-names (usocket, ustruct, ubinascii); the socket module it
gets is host_emulator/umqtt/sockets.py, whose sockets give `read`/`write`/`setblocking`/
`settimeout` with MicroPython's semantics over CPython's sockets (or the in-process bus).
"""

import binascii
import hashlib
import importlib.util
import io
import os
import re
import struct
import sys
import tarfile
import tempfile
import subprocess
import urllib.request

from pip._internal.models.index import PyPI  # pip's default index, named by pip itself

from host_emulator.umqtt import sockets

PROJECT = "micropython-umqtt-simple"
VERSION = "1.3.4"
SHA256 = "b6a2520239e3992c63a7de9370ee9b3d9d27819a90359c521f1c0f7ccab8d12f"
MEMBER = "micropython-umqtt.simple-%s/umqtt/simple.py" % VERSION
CACHE = os.path.join(tempfile.gettempdir(), "genuine-umqtt-simple-%s-%s" % (VERSION, SHA256[:12]))
_U_NAMES = {"usocket": sockets, "ustruct": struct, "ubinascii": binascii}


class Unavailable(Exception):
    pass


def _index_url():
    url = os.environ.get("PIP_INDEX_URL", "")
    if not url:
        r = subprocess.run(
            [sys.executable, "-m", "pip", "config", "get", "global.index-url"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        url = r.stdout.strip() if r.returncode == 0 else ""
    return (url or PyPI.simple_url).rstrip("/")


def _download():
    page = "%s/%s/" % (_index_url(), PROJECT)
    try:
        html = urllib.request.urlopen(page, timeout=30).read().decode("utf-8", "replace")
        m = re.search(r'href="([^"#]*-%s\.tar\.gz)[^"]*"' % re.escape(VERSION), html)
        if m is None:
            raise Unavailable("%s lists no %s %s sdist" % (page, PROJECT, VERSION))
        url = urllib.request.urljoin(page, m.group(1))
        data = urllib.request.urlopen(url, timeout=30).read()
    except OSError as e:
        raise Unavailable("the package registry cannot be reached (%s): %s" % (page, e)) from e
    digest = hashlib.sha256(data).hexdigest()
    if digest != SHA256:
        raise AssertionError("%s: sha256 %s, pinned %s" % (url, digest, SHA256))
    with tarfile.open(fileobj=io.BytesIO(data)) as t:
        return t.extractfile(MEMBER).read()


def path():
    """The genuine simple.py in the cache (downloaded the first time)."""
    target = os.path.join(CACHE, "simple.py")
    if not os.path.exists(target):
        source = _download()
        os.makedirs(CACHE, exist_ok=True)
        tmp = target + ".%d" % os.getpid()
        with open(tmp, "wb") as f:
            f.write(source)
        os.replace(tmp, target)
    return target


def load():
    """A fresh module object of the genuine umqtt.simple."""
    spec = importlib.util.spec_from_file_location("umqtt.simple", path())
    module = importlib.util.module_from_spec(spec)
    saved = {name: sys.modules.get(name) for name in _U_NAMES}
    sys.modules.update(_U_NAMES)
    try:
        spec.loader.exec_module(module)
    finally:
        for name, old in saved.items():
            if old is None:
                del sys.modules[name]
            else:
                sys.modules[name] = old
    return module
