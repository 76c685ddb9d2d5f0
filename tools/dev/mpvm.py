"""Run code in the genuine MicroPython VM (the npm WebAssembly port, v1.27) from Python.

One node process per call (~0.1 s). See tools/dev/mpvm.mjs for how a run works.

    run(code, paths={"/lib": "firmware"})   # -> everything the script printed
    run_file("script.py", paths=...)
    heap_per_call(setup_code, call_code, n) # -> bytes the VM allocates per call
    locked_call(setup_code, call_code)      # -> True if the call allocates (MemoryError under
                                            #    heap_lock)

CLI:  .venv/bin/python -m tools.dev.mpvm script.py --path /lib=firmware [--heapsize N] [--timeout S]

Differences from an ESP32 worth knowing: floats are double precision; the heap grows on
demand (so `heapsize` is only the start size and a big allocation never runs out); there is
no `machine`/`socket`; `asyncio.run(coro)` is deferred to the end of the script (the VM
cannot block); top-level `await` works.

heap_lock pitfalls (each hangs the VM until the timeout kills node): a MemoryError that
escapes the script while the heap is locked (a module-level assignment or `for i in ...`
under the lock allocates a globals-dict slot, so keep locked code inside a function), and an
extra heap_unlock() (the lock depth goes negative: the heap stays locked). Catch the
MemoryError and unlock once, first thing (as `locked_call` does), or unlock in `finally`.
"""

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MJS = Path(__file__).with_name("mpvm.mjs")
MARKER = "\x01MPVM-EXCEPTION"


class MicroPythonError(Exception):
    """The script raised. `type` is the exception class name, `traceback` MicroPython's
    traceback text (also str(self)), `output` what the script printed before."""

    def __init__(self, type_, traceback, output=""):
        super().__init__(traceback)
        self.type = type_
        self.traceback = traceback
        self.output = output


class MicroPythonTimeout(TimeoutError):
    """Node had to be killed; `output` is what the script printed until then."""

    def __init__(self, timeout, output=""):
        super().__init__("MicroPython VM still running after %g s; killed" % timeout)
        self.output = output


def _command(paths, heapsize):
    node = shutil.which("node")
    if node is None:
        raise RuntimeError("node not found on PATH (./test or scripts/setup.sh installs it)")
    if not (REPO / "node_modules" / "@micropython" / "micropython-webassembly-pyscript").is_dir():
        raise RuntimeError("node_modules missing: run scripts/setup.sh (npm ci)")
    cmd = [node, str(MJS), "--heapsize", str(int(heapsize))]
    for vm_dir, host_dir in (paths or {}).items():
        host = Path(host_dir)
        if not host.is_absolute() and not host.exists():
            host = REPO / host  # relative to the repo when not relative to the cwd
        if not host.is_dir():
            raise FileNotFoundError("paths[%r]: no such directory: %s" % (vm_dir, host_dir))
        cmd += ["--path", "%s=%s" % (vm_dir, host.resolve())]
    return cmd


def _result(rc, out, err):
    if rc == 0:
        return out
    if rc == 1 and MARKER in err:
        _, _, tail = err.partition(MARKER + " ")
        type_, _, tb = tail.partition("\n")
        raise MicroPythonError(type_, tb, out)
    raise RuntimeError("mpvm.mjs failed (exit %d): %s" % (rc, err.strip()))


def run(code, paths=None, heapsize=2 * 1024 * 1024, timeout=60):
    """Run `code` in a fresh VM and return everything it printed (stdout and stderr).

    `paths` maps a VM directory (e.g. "/lib") to a host directory whose .py files are copied
    in (keeping sub-folders); the VM directory is put on sys.path. Raises MicroPythonError if
    the script raised, MicroPythonTimeout if it ran longer than `timeout` seconds."""
    proc = subprocess.Popen(
        _command(paths, heapsize),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        out, err = proc.communicate(code.encode(), timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise MicroPythonTimeout(timeout, out.decode("utf-8", "replace")) from None
    return _result(proc.returncode, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"))


def run_file(path, paths=None, heapsize=2 * 1024 * 1024, timeout=60):
    """run() on the contents of a file."""
    return run(Path(path).read_text(), paths=paths, heapsize=heapsize, timeout=timeout)


def _indent(code):
    return "".join("    " + line + "\n" for line in code.splitlines()) or "    pass\n"


_HEAP_TEMPLATE = """\
import gc
{setup}
def _mpvm_call():
{call}
def _mpvm_empty():
    pass
def _mpvm_measure(f, n):
    f()  # warm-up: first-call effects (interning, lazy caches) are not counted
    gc.collect()
    gc.disable()
    a = gc.mem_alloc()
    for _ in range(n):
        f()
    b = gc.mem_alloc()
    gc.enable()
    return b - a
_mpvm_used = _mpvm_measure(_mpvm_call, {n}) - _mpvm_measure(_mpvm_empty, {n})
print("MPVM-HEAP", _mpvm_used)
{after}"""


def heap_per_call(setup_code, call_code, n=100, paths=None, timeout=60):
    """Bytes the VM allocates per execution of `call_code` (mean over n calls, after one warm-up).

    `setup_code` runs at module level; `call_code` becomes the body of a function, so names
    it assigns are locals and the module's globals are readable. gc.collect() runs before and
    the GC is disabled during the n calls; the cost of an empty call is subtracted."""
    return heap_and_output(setup_code, call_code, "", n, paths, timeout)[0]


def heap_and_output(setup_code, call_code, after_code="", n=100, paths=None, timeout=60):
    """heap_per_call, then `after_code` at module level; returns (bytes per call, output)."""
    code = _HEAP_TEMPLATE.format(
        setup=setup_code, call=_indent(call_code), n=int(n), after=after_code
    )
    out = run(code, paths=paths, timeout=timeout)
    line = [ln for ln in out.splitlines() if ln.startswith("MPVM-HEAP ")][-1]
    return int(line.split()[1]) / n, out


_LOCK_TEMPLATE = """\
import micropython
{setup}
def _mpvm_call():
{call}
def _mpvm_locked(f):
    micropython.heap_lock()
    try:
        f()
    except MemoryError:
        micropython.heap_unlock()  # first thing: a MemoryError escaping under the lock hangs the VM
        return True
    micropython.heap_unlock()
    return False
_mpvm_call()  # warm-up outside the lock
print("MPVM-LOCKED", _mpvm_locked(_mpvm_call))
"""


def locked_call(setup_code, call_code, paths=None, timeout=60):
    """True if one execution of `call_code` (after a warm-up call) raises MemoryError under
    micropython.heap_lock(), i.e. it allocates; False if it runs without allocating."""
    code = _LOCK_TEMPLATE.format(setup=setup_code, call=_indent(call_code))
    out = run(code, paths=paths, timeout=timeout)
    return [ln for ln in out.splitlines() if ln.startswith("MPVM-LOCKED ")][-1].split()[1] == "True"


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.dev.mpvm", description="Run a script in the MicroPython VM."
    )
    ap.add_argument("script")
    ap.add_argument("--path", action="append", default=[], metavar="VMDIR=HOSTDIR")
    ap.add_argument("--heapsize", type=int, default=2 * 1024 * 1024)
    ap.add_argument("--timeout", type=float, default=None, help="seconds (default: none)")
    a = ap.parse_args(argv)
    paths = {}
    for spec in a.path:
        vm_dir, sep, host_dir = spec.partition("=")
        if not sep or not vm_dir:
            ap.error("--path wants VMDIR=HOSTDIR, got %r" % spec)
        paths[vm_dir] = host_dir
    # Stream the output live; only stderr (the traceback) is captured.
    with open(a.script, "rb") as f:
        proc = subprocess.Popen(_command(paths, a.heapsize), stdin=f, stderr=subprocess.PIPE)
        try:
            _, err = proc.communicate(timeout=a.timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            print("mpvm: killed after %g s" % a.timeout, file=sys.stderr)
            return 124
    try:
        _result(proc.returncode, "", err.decode("utf-8", "replace"))
    except MicroPythonError as e:
        sys.stderr.write(e.traceback)
        return 1
    except RuntimeError as e:
        print(e, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
