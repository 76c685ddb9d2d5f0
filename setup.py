"""pyproject.toml's build, plus two things a wheel must carry that are not Python packages of
their own: the firmware (firmware/: copied to every board, so it travels as data) and the
Mosquitto template (mosquitto/stewart.conf), both into tools/rig/bundle/ (tools/rig/image.py
looks there when it does not run from a checkout), and the git commit the package was built
from (tools/rig/_commit.txt, read by tools/rig/version.py)."""

import os
import pathlib
import shutil
import subprocess

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = pathlib.Path(__file__).resolve().parent


class BuildWithBundle(build_py):
    def run(self):
        super().run()
        rig = pathlib.Path(self.build_lib) / "tools" / "rig"
        bundle = rig / "bundle"
        shutil.rmtree(bundle, ignore_errors=True)
        for src in sorted((ROOT / "firmware").rglob("*.py")):
            if "__pycache__" not in src.parts:
                dest = bundle / "firmware" / src.relative_to(ROOT / "firmware")
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dest)
        (bundle / "mosquitto").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / "mosquitto" / "stewart.conf", bundle / "mosquitto" / "stewart.conf")
        (rig / "_commit.txt").write_text(_commit() + "\n")


def _commit():
    if os.environ.get("STEWART_COMMIT"):  # a tree exported without .git (tests/test_install.py)
        return os.environ["STEWART_COMMIT"]
    try:
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short=7", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except OSError:
        return "unknown"
    if head.returncode != 0:
        return "unknown"
    return head.stdout.strip() + (".dirty" if dirty.stdout.strip() else "")


setup(cmdclass={"build_py": BuildWithBundle})
