"""Proof that the firmware is MicroPython: it compiles with mpy-cross, type-checks against the
ESP32 stubs, and the harness that runs code in the real MicroPython VM works."""

import pytest

from tools.dev import checks, mpvm

FIRMWARE = checks.REPO / "firmware"
FILES = checks.firmware_files()


def test_firmware_dir_exists():
    assert FIRMWARE.is_dir()


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(FIRMWARE)) for p in FILES])
@pytest.mark.parametrize("march", [None, "xtensawin"])
def test_mpy_cross_compiles(path, march):
    err = checks.mpy_cross(path, march=march)
    if march is None and err and checks.NO_ARCH in err:
        pytest.skip("@native/@viper code: compiles only with -march (and never in the wasm VM)")
    assert err is None, err


def test_pyright_no_errors():
    rc, report = checks.pyright_firmware()
    assert rc == 0, "pyright on firmware/:\n" + report


# --- the VM harness ---


def test_vm_is_micropython():
    out = mpvm.run("import sys\nprint(sys.implementation.name)")
    assert out == "micropython\n"


def test_vm_imports_from_paths(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "mod.py").write_text("VALUE = 6 * 7\n")
    (tmp_path / "pkg" / "__pycache__").mkdir()
    (tmp_path / "pkg" / "__pycache__" / "junk.py").write_text("this is not python(\n")
    out = mpvm.run(
        "import os, pkg.mod\nprint(pkg.mod.VALUE, sorted(os.listdir('/app/pkg')))",
        paths={"/app": str(tmp_path)},
    )
    assert out == "42 ['__init__.py', 'mod.py']\n"


def test_vm_exception_surfaces():
    with pytest.raises(mpvm.MicroPythonError) as ei:
        mpvm.run("print('before')\ndef f():\n    raise ValueError('boom 7')\nf()")
    e = ei.value
    assert e.type == "ValueError"
    assert "ValueError: boom 7" in str(e) and "Traceback" in e.traceback
    assert e.output == "before\n"


def test_vm_timeout_kills_node():
    with pytest.raises(mpvm.MicroPythonTimeout) as ei:
        mpvm.run("print('spinning')\nwhile True:\n    pass", timeout=1)
    assert ei.value.output == "spinning\n"


def test_heap_lock_allocation_raises_memoryerror():
    # The MemoryError is caught and the heap unlocked at once, inside a function: a MemoryError
    # escaping while the heap is locked, or a module-level statement under the lock, hangs the VM.
    code = """\
import micropython
def alloc():
    return [1, 2, 3]
def under_lock(f):
    micropython.heap_lock()
    try:
        f()
    except MemoryError as e:
        micropython.heap_unlock()
        return repr(e)
    micropython.heap_unlock()
    return 'no MemoryError'
print(under_lock(alloc))
"""
    assert mpvm.run(code, timeout=10) == "MemoryError()\n"
    assert mpvm.locked_call("", "x = [1]") is True
    assert mpvm.locked_call("", "y = 1 + 2") is False


def test_heap_per_call():
    assert mpvm.heap_per_call("", "x = []", 50) > 0
    assert mpvm.heap_per_call("", "y = 1 + 2", 50) == 0
    assert mpvm.heap_per_call("a = 1.5", "z = a * 2.0", 50) == 16  # one boxed float
