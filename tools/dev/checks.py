"""Static checks of the MicroPython firmware: mpy-cross compiles it, pyright type-checks it.

    .venv/bin/python -m tools.dev.checks            # both; exit 1 on any failure
    .venv/bin/python -m tools.dev.checks mpy        # mpy-cross only
    .venv/bin/python -m tools.dev.checks pyright    # pyright only
    .venv/bin/python -m tools.dev.checks stubs      # MicroPython's stubs into typings/, if missing

pyright uses firmware/pyrightconfig.json: the ESP32 stubs in typings/ as its typeshed, and
an empty stand-in venv (typings/.novenv) so that nothing from the host's CPython resolves.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mpy_cross as mpy_cross_package  # PyPI mpy-cross: the package holds the native binary

REPO = Path(__file__).resolve().parents[2]
TYPINGS = REPO / "typings"
PYRIGHT = REPO / "node_modules" / ".bin" / "pyright"
PYRIGHT_CONFIG = REPO / "firmware" / "pyrightconfig.json"
# Pinned with the firmware's MicroPython version; esp32-stubs 1.27 wants stdlib-stubs >=1.27,<1.28.
STUBS = ["micropython-esp32-stubs==1.27.0.post1", "micropython-stdlib-stubs==1.27.0.post2"]
_STAMP = TYPINGS / ".installed"
_NOVENV = TYPINGS / ".novenv" / "lib" / "python3.8" / "site-packages"


def _root(root):
    p = Path(root)
    return p if p.is_absolute() else REPO / p


def firmware_files(root="firmware"):
    """Every .py under root (sorted), skipping __pycache__."""
    return sorted(p for p in _root(root).rglob("*.py") if "__pycache__" not in p.parts)


def _mpy_cross_binary():
    mpy_cross_package.fix_perms()
    return mpy_cross_package.mpy_cross


def mpy_cross(path, march=None):
    """Compile one file with mpy-cross into a temp dir; the error text, or None if it compiled."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [_mpy_cross_binary(), "-o", os.path.join(tmp, "out.mpy")]
        if march:
            cmd.append("-march=" + march)
        r = subprocess.run(cmd + [str(path)], capture_output=True, text=True)
    if r.returncode == 0:
        return None
    return (r.stderr + r.stdout).strip() or "mpy-cross exit %d" % r.returncode


NO_ARCH = "SyntaxError: invalid arch"  # plain mpy-cross on @native/@viper code: needs -march


def mpy_cross_all(root="firmware"):
    """Compile every .py under root, as bytecode and with -march=xtensawin (as the ESP32 does).
    Returns [(path, error)] for the failures; empty if all compiled. A plain compile that fails
    only because the file has @native/@viper code (NO_ARCH) is not a failure."""
    jobs = [(p, m) for p in firmware_files(root) for m in (None, "xtensawin")]
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as ex:
        errors = list(ex.map(lambda j: mpy_cross(*j), jobs))
    failed = {}
    for (p, m), err in zip(jobs, errors):
        if err and not (m is None and NO_ARCH in err) and p not in failed:  # one report per file
            failed[p] = ("[-march=%s] " % m if m else "") + err
    return sorted(failed.items())


def install_stubs(force=False):
    """pip-install the pinned stubs into typings/ unless already there; True if it installed."""
    want = "\n".join(STUBS) + "\n"
    if not force and _STAMP.is_file() and _STAMP.read_text() == want:
        return False
    shutil.rmtree(TYPINGS, ignore_errors=True)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--disable-pip-version-check",
            "--no-deps",
            "--target",
            str(TYPINGS),
        ]
        + STUBS,
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        raise RuntimeError("pip install of the stubs failed:\n" + r.stdout + r.stderr)
    _NOVENV.mkdir(parents=True, exist_ok=True)  # pyright's "venv": empty, no host package resolves
    _STAMP.write_text(want)
    return True


def pyright_firmware():
    """Run pyright on firmware/ against the ESP32 stubs: (returncode, report); 0 is no errors."""
    install_stubs()
    if not PYRIGHT.exists():
        return 2, "pyright not found at %s: run scripts/setup.sh (npm ci)" % PYRIGHT
    r = subprocess.run(
        [str(PYRIGHT), "--project", str(PYRIGHT_CONFIG)], capture_output=True, text=True, cwd=REPO
    )
    return r.returncode, (r.stdout + r.stderr).strip()


CHECKS = ("mpy", "pyright", "stubs")


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.dev.checks",
        description=__doc__.split("\n\n", 1)[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "checks", nargs="*", metavar="CHECK", help="%s (default: mpy pyright)" % ", ".join(CHECKS)
    )
    args = ap.parse_args(argv)
    unknown = [w for w in args.checks if w not in CHECKS]
    if unknown:
        ap.error("unknown check %r (want: %s)" % (unknown[0], ", ".join(CHECKS)))
    what = args.checks or ["mpy", "pyright"]
    ok = True
    for w in what:
        if w == "stubs":
            if install_stubs():
                print("stubs: installed into typings/")
        elif w == "mpy":
            n = len(firmware_files())
            failed = mpy_cross_all()
            for path, err in failed:
                print("%s:\n  %s" % (path.relative_to(REPO), err.replace("\n", "\n  ")))
            print("mpy-cross: %d of %d files failed" % (len(failed), n))
            ok &= not failed
        elif w == "pyright":
            rc, report = pyright_firmware()
            print(report)
            ok &= rc == 0
        else:
            print("unknown check %r (want: mpy, pyright, stubs)" % w, file=sys.stderr)
            return 2
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
