"""The repository stands on its own: every "SPEC §n" and "FACTS Xn" cited anywhere names a
section of docs/SPEC.md or docs/FACTS.md, no tracked file points outside the repository, the
paths and links the documents give exist, and every board.json key the firmware accepts is
documented in the contract."""

import os
import pathlib
import re
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
SKIP_DIRS = {
    ".git",
    ".venv",
    "node_modules",
    "typings",
    "__pycache__",
    ".pytest_cache",
    ".hypothesis",
}

# Places outside the repository that files once pointed to (the session's shared folder with
# its copy of the specification, the facts and the thesis), and the machine's own paths.
# Spelled in pieces so that this file does not match itself.
OUTSIDE = [
    re.compile(p)
    for p in (
        r"\.\./" + "shared",
        r"\b" + "shared" + r"/(SPEC|FACTS|STYLE)",
        r"(^|[\s`'\"(])" + "seed" + r"/",
        r"/" + "work" + r"/(shared|main|wt)\b",
    )
]

# Documents another branch writes, linked from here already: checked once they exist.
PENDING = {"docs/ARCHITECTURE.md"}

SPEC_REF = re.compile(r"\bSPEC\b((?:\s*(?:,|/|and|or)?\s*§\s*\d+(?:\.\d+)*)+)")
SPEC_NUM = re.compile(r"§\s*(\d+(?:\.\d+)*)")
FACTS_REF = re.compile(r"\bFACTS(?:\.md)?((?:\s*(?:,|/|and)?\s*\b[A-Z]\d?\b(?![\w'’-]))+)")
FACTS_KEY = re.compile(r"\b([A-Z]\d?)\b")
SPEC_HEADING = re.compile(r"^#{2,4}\s+(\d+(?:\.\d+)*)\.?\s", re.M)
FACTS_HEADING = re.compile(r"^#{2,4}\s+([A-Z]\d?)\.\s", re.M)
MD_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
REPO_PATH = re.compile(
    r"`((?:firmware|host_emulator|tools|tests|bench|site|mosquitto|scripts"
    r"|docs)/[A-Za-z0-9_./-]*)`"
)
# A path after one of FACTS.md's source keys on its line is the upstream project's
# ("MP `docs/library/time.rst`"), not this repository's.
UPSTREAM = re.compile(r"\b(MP|MPL|BOSCH|ARD|CP|HINCH)\b|\bJosverl/")


def tracked_files():
    """The repository's tracked files (git), or every file outside the environments."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True, timeout=30
        ).stdout
        names = [n for n in out.decode().split("\0") if n]
    except (OSError, subprocess.CalledProcessError):
        names = []
        for root, dirs, files in os.walk(REPO):
            dirs[:] = [d for d in dirs if d not in SKIP_DIRS]
            names += [os.path.relpath(os.path.join(root, f), REPO) for f in files]
    return [n for n in names if n.split("/")[0] not in SKIP_DIRS and (REPO / n).is_file()]


def text_files():
    """[(name, text)] of the tracked text files."""
    out = []
    for name in tracked_files():
        data = (REPO / name).read_bytes()
        if b"\0" in data[:8192]:
            continue
        out.append((name, data.decode("utf-8", errors="replace")))
    return out


def spec_refs(text):
    """The section numbers of every "SPEC §n" in `text` ("SPEC §5, §7" gives both)."""
    return [n for m in SPEC_REF.finditer(text) for n in SPEC_NUM.findall(m.group(1))]


def facts_refs(text):
    """The section keys of every "FACTS Xn" in `text` ("FACTS A1, A3" gives both)."""
    return [k for m in FACTS_REF.finditer(text) for k in FACTS_KEY.findall(m.group(1))]


def headings(path, pattern):
    return set(pattern.findall(path.read_text()))


def test_reference_parsers_find_what_the_code_writes():
    assert spec_refs("Contracts (SPEC §9): `board.json` as in SPEC §9.1") == ["9", "9.1"]
    assert spec_refs("(SPEC §2/§3): PWM, and SPEC §5, §7; SPEC: 5/5/10") == ["2", "3", "5", "7"]
    assert facts_refs("(FACTS A6: SoftI2C ...) see FACTS.md F, FACTS B1)") == ["A6", "F", "B1"]
    assert facts_refs('FACTS A1, A3 and FACTS G). FACTS: or FACTS "x"') == ["A1", "A3", "G"]
    assert facts_refs("the FACTS A), and FACTS Bosch") == ["A"]


def test_every_spec_and_facts_reference_names_a_section():
    spec = headings(DOCS / "SPEC.md", SPEC_HEADING)
    facts = headings(DOCS / "FACTS.md", FACTS_HEADING)
    assert {"1", "2", "9", "9.1", "9.2", "9.3"} <= spec
    assert {"A", "A1", "A6", "B1", "B3", "C", "G"} <= facts
    missing = []
    for name, text in text_files():
        for n in spec_refs(text):
            if n not in spec:
                missing.append("%s: SPEC §%s" % (name, n))
        for k in facts_refs(text):
            if k not in facts:
                missing.append("%s: FACTS %s" % (name, k))
    assert not missing, (
        "references to sections docs/SPEC.md or docs/FACTS.md does not "
        "have:\n  " + "\n  ".join(missing)
    )


def test_no_tracked_file_points_outside_the_repository():
    me = pathlib.Path(__file__).resolve().relative_to(REPO).as_posix()
    found = []
    for name, text in text_files():
        if name == me:
            continue
        for k, line in enumerate(text.splitlines(), 1):
            if any(p.search(line) for p in OUTSIDE):
                found.append("%s:%d: %s" % (name, k, line.strip()[:100]))
    assert not found, "files that point outside the repository:\n  " + "\n  ".join(found)


def documents():
    return ["README.md"] + sorted(
        n for n in tracked_files() if n.startswith("docs/") and n.endswith(".md")
    )


@pytest.mark.parametrize("doc", documents())
def test_links_and_paths_of_a_document_exist(doc):
    text = (REPO / doc).read_text()
    base = (REPO / doc).parent
    bad = []
    for target in MD_LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor on the same page
        path = (base / target.split("#")[0]).resolve()
        rel = path.relative_to(REPO).as_posix() if REPO in path.parents else str(path)
        if REPO not in path.parents and path != REPO:
            bad.append("link %s leaves the repository" % target)
        elif not path.exists() and rel not in PENDING:
            bad.append("link %s: no such file" % target)
    for line in text.splitlines():
        for m in REPO_PATH.finditer(line):
            p = m.group(1)
            if UPSTREAM.search(line[: m.start()]):
                continue
            if not (REPO / p.rstrip("/")).exists():
                bad.append("path `%s`: no such file or directory" % p)
    assert not bad, "%s:\n  %s" % (doc, "\n  ".join(bad))


def _defaults(kind):
    """{section: dict} of firmware/<kind>/defaults.py (plain dicts: no hardware imported)."""
    scope = {}
    path = REPO / "firmware" / kind / "defaults.py"
    exec(compile(path.read_text(), str(path), "exec"), scope)
    return {name.lower(): v for name, v in scope.items() if name.isupper() and isinstance(v, dict)}


@pytest.mark.parametrize("kind", ["motor", "imu"])
def test_every_board_json_key_is_in_the_contract(kind):
    """board.json is a contract (SPEC §9.1): a key the firmware accepts is documented there."""
    text = (DOCS / "SPEC.md").read_text()
    contract = text[text.index("### 9.1") : text.index("### 9.2")]
    sections = _defaults(kind)
    sections.pop("thesis_offsets", None)  # the value of imu.offsets, not a section
    assert sections, kind
    missing = [
        "%s.%s" % (name, key)
        for name, keys in sections.items()
        for key in keys
        if "`%s`" % key not in contract
    ]
    assert not missing, (
        "board.json keys of a %s board that docs/SPEC.md §9.1 does not "
        "describe: %s" % (kind, ", ".join(missing))
    )
