"""The layer rule of docs/ARCHITECTURE.md, enforced by reading every import (ast)."""

import ast
import functools
import pathlib

REPO = pathlib.Path(__file__).resolve().parent.parent
FIRMWARE_PACKAGES = {"common", "motor", "imu", "loader"}  # loader: the stable loader module
# What an ESP32 build of MicroPython has (built in or frozen) that the firmware may import.
MICROPYTHON_MODULES = {
    "array",
    "binascii",
    "collections",
    "errno",
    "gc",
    "hashlib",
    "io",
    "json",
    "machine",
    "math",
    "micropython",
    "network",
    "os",
    "random",
    "re",
    "select",
    "socket",
    "struct",
    "sys",
    "time",
    "umqtt",
}
# host_emulator's own layers, bottom up (docs/ARCHITECTURE.md): imports only go down.
EMULATOR_LAYERS = [
    {"clock", "probes", "flashfs", "wifi", "build", "shared_legs"},
    {"i2c", "world", "bus", "actuator", "sea"},
    {"board", "bno055", "underway", "wifi_bus", "mounted"},
    {"mptime", "micropython", "native", "network"},
    {"machine"},
    {"umqtt"},
    {"runtime"},
    {"lockstep", "run"},
    {"platform", "serial"},
    {"serial_board"},
]
# Imports inside functions that stay: MicroPython's import semantics emulated (the firmware
# imported into an installed runtime).
INNER_IMPORTS_EMULATING_MICROPYTHON = {
    ("host_emulator/lockstep.py", "motor"),  # motor.board, once runtime.install() has run
    ("host_emulator/lockstep.py", "imu"),
}


def _files(room):
    return sorted(p for p in (REPO / room).rglob("*.py") if "__pycache__" not in p.parts)


def _imports(path):
    """(module, line, inside a function) of every absolute import in the file; for
    `from package import name`, the module is package.name (a submodule or not: its room and
    layer are the package's either way)."""
    tree = ast.parse(path.read_text(), str(path))
    inner = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inner.update(id(n) for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom)))
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                yield a.name, n.lineno, id(n) in inner
        elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
            for a in n.names:
                yield n.module + "." + a.name, n.lineno, id(n) in inner


def _room(module):
    top = module.split(".")[0]
    if top in FIRMWARE_PACKAGES:
        return "firmware"
    if top == "tools":
        parts = module.split(".")
        return "tools/" + parts[1] if len(parts) > 1 else "tools"
    if top in ("host_emulator", "tests", "bench"):
        return top
    return None  # the standard library or a third-party package


def _violations(room, allowed, check=None):
    out = []
    for path in _files(room):
        rel = path.relative_to(REPO).as_posix()
        for module, line, _ in _imports(path):
            target = _room(module)
            if target is not None and target != room and target not in allowed:
                out.append("%s:%d imports %s (%s)" % (rel, line, module, target))
            elif check is not None:
                why = check(rel, module)
                if why:
                    out.append("%s:%d imports %s: %s" % (rel, line, module, why))
    return out


def test_firmware_imports_only_firmware_and_micropython():
    def micropython_only(rel, module):
        top = module.split(".")[0]
        if top not in FIRMWARE_PACKAGES and top not in MICROPYTHON_MODULES:
            return "not a module of MicroPython on the ESP32"
        return None

    assert _violations("firmware", set(), micropython_only) == []


def test_geometry_imports_nothing_of_the_project():
    def stdlib_math_only(rel, module):
        return None if module in ("math", "kinematics") else "not the standard library's math"

    assert _violations("tools/geometry", set(), stdlib_math_only) == []


def test_the_rig_imports_only_geometry():
    assert _violations("tools/rig", {"tools/geometry"}) == []


def test_the_emulator_never_imports_the_rig_or_the_tooling():
    def firmware_only_in_lockstep(rel, module):
        if _room(module) == "firmware" and rel != "host_emulator/lockstep.py":
            return "the firmware is booted from lockstep (or from a flash image)"
        return None

    assert (
        _violations("host_emulator", {"tools/geometry", "firmware"}, firmware_only_in_lockstep)
        == []
    )


def test_the_tooling_imports_no_tests():
    assert _violations("tools/dev", {"tools/rig", "tools/geometry", "host_emulator"}) == []


def _emulator_layer(module):
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 else parts[0]
    for i, layer in enumerate(EMULATOR_LAYERS):
        if name in layer:
            return i
    raise AssertionError("host_emulator.%s: not in EMULATOR_LAYERS (add it to its layer)" % name)


def test_the_emulator_modules_import_only_downwards():
    bad = []
    for path in _files("host_emulator"):
        rel = path.relative_to(REPO)
        own = ("host_emulator." + ".".join(rel.with_suffix("").parts[1:])).replace(".__init__", "")
        if own == "host_emulator":
            continue
        mine = _emulator_layer(own)
        for module, line, _ in _imports(path):
            if not module.startswith("host_emulator."):
                continue
            if module.split(".")[1] == own.split(".")[1]:
                continue  # inside one package (bno055/, serial/, umqtt/)
            if _emulator_layer(module) >= mine:
                bad.append(
                    "%s:%d imports %s (layer %d, its own %d)"
                    % (rel, line, module, _emulator_layer(module), mine)
                )
    assert bad == []


@functools.cache
def _inner_imports():
    found = set()
    for room in ("host_emulator", "tools"):
        for path in _files(room):
            rel = path.relative_to(REPO).as_posix()
            found.update(
                (rel, module.split(".")[0]) for module, _, inner in _imports(path) if inner
            )
    return found


def test_no_import_inside_a_function():
    found = _inner_imports()
    new = found - INNER_IMPORTS_EMULATING_MICROPYTHON
    assert sorted(new) == [], "import at the top of the module (docs/ARCHITECTURE.md)"
