"""The tools' version: the release and the git commit they come from, e.g. "0.2.0+g72c4432"
(PEP 440's local part; ".dirty" when the checkout has uncommitted changes to tracked files).
Board images carry the same text (tools/rig/image.py: common/version.py), and every board
reports it in its status (`version`), so `stewart --version` and a board's status can be
compared.

From a git checkout the commit is asked of git; an installed package reads the commit that
setup.py stamped into tools/rig/_commit.txt when it was built.
"""

import functools
import pathlib
import subprocess

RELEASE = "0.2.0"  # pyproject.toml's version
PACKAGE = pathlib.Path(__file__).resolve().parent
STAMP = PACKAGE / "_commit.txt"


def git_commit(root=None):
    """The short commit of the checkout at `root` (+ ".dirty"), or None outside git."""
    root = pathlib.Path(root) if root else PACKAGE.parents[1]
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=7", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + (".dirty" if dirty.stdout.strip() else "")


@functools.lru_cache(maxsize=None)
def commit():
    """The commit these tools come from: git's, else the build's stamp, else "unknown"."""
    found = git_commit()
    if found:
        return found
    try:
        return STAMP.read_text().strip() or "unknown"
    except OSError:
        return "unknown"


def describe():
    c = commit()
    return "%s+%s" % (RELEASE, "unknown" if c == "unknown" else "g" + c)
