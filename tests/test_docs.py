"""The repository stands on its own: every "SPEC §n" and "FACTS Xn" cited anywhere names a
section of docs/SPEC.md or docs/FACTS.md, no tracked file points outside the repository, the
paths and links the documents give exist, and every board.json key the firmware accepts is
documented in the contract."""

import importlib.util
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


# -- the pages of docs/: the stewart command, the benchmark page, the README's figures ----------

BENCH = REPO / "bench"
BOARD_KEY = re.compile(r"`(pins|gains|motion|imu)\.([a-z_]+)`")


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def report():
    return _load("bench_report", BENCH / "report.py")


def test_every_stewart_command_and_option_is_in_the_docs():
    """docs/COMMANDS.md lists every subcommand's --help; a command or option the parsers have
    and the page does not fails here (tools/dev/commands_doc.py regenerates the page)."""
    from tools.dev import commands_doc

    problems = commands_doc.missing((DOCS / "COMMANDS.md").read_text())
    assert not problems, (
        "docs/COMMANDS.md lacks (run .venv/bin/python -m tools.dev.commands_doc):\n  "
        + "\n  ".join(problems)
    )


def test_the_command_check_finds_a_missing_option():
    from tools.dev import commands_doc

    page = (DOCS / "COMMANDS.md").read_text()
    assert "--heading-tau" in page
    assert "stewart run: --heading-tau not listed" in commands_doc.missing(
        page.replace("--heading-tau", "--h-tau")
    )
    assert "stewart jog: no section" in commands_doc.missing(
        page.replace("## stewart jog\n", "## jog\n")
    )


def test_the_benchmark_page_names_existing_commits_and_has_every_bench(report):
    """docs/BENCHMARKS.md (bench/report.py) parses, each section was measured on a commit of
    this repository, and every bench script has a section and an entry in report.BENCHES."""
    sections = report.parse((DOCS / "BENCHMARKS.md").read_text())
    assert sections, "docs/BENCHMARKS.md has no sections: run .venv/bin/python bench/report.py"
    problems = []
    for name, (meta, body) in sections.items():
        for key in ("command", "mode", "commit", "machine", "date"):
            if not meta.get(key):
                problems.append("section %s: no %s" % (name, key))
        sha = meta.get("commit", "")
        ok = subprocess.run(
            ["git", "cat-file", "-e", sha + "^{commit}"], cwd=REPO, capture_output=True
        ).returncode
        if ok != 0:
            problems.append("section %s: commit %r is not in this repository" % (name, sha))
        if meta.get("mode") not in ("full", "quick"):
            problems.append("section %s: mode %r" % (name, meta.get("mode")))
        if "```text\n" not in body:
            problems.append("section %s: no output" % name)
    registered = {b.name for b in report.BENCHES}
    for script in sorted(BENCH.glob("*.py")):
        name = script.stem
        if name in report.NOT_BENCHES:
            continue
        if name not in registered:
            problems.append(
                "bench/%s.py has no entry in BENCHES of bench/report.py: add one" % name
            )
        if name not in sections:
            problems.append(
                "bench/%s.py has no section %r in docs/BENCHMARKS.md: run "
                ".venv/bin/python bench/report.py --only %s and commit the page"
                % (name, name, name)
            )
    for name in sorted(registered):
        if not (BENCH / (name + ".py")).exists():
            problems.append("BENCHES names bench/%s.py, which does not exist" % name)
    assert not problems, "docs/BENCHMARKS.md:\n  " + "\n  ".join(problems)


def test_the_benchmark_page_parser_reads_what_the_report_writes(report):
    bench = report.Bench("example", "an example", quick=["--quick"])
    meta = {
        "command": ".venv/bin/python bench/example.py",
        "mode": "full",
        "commit": "abc1234",
        "dirty": False,
        "machine": "2 × CPU",
        "date": "2026-01-01 00:00 UTC",
        "wall_s": 3,
        "exit": 0,
    }
    text = report.format_section(bench, meta, "a | b\nfigure 1.0\n")
    parsed = report.parse(text)
    assert parsed["example"][0] == meta
    assert report.output_of(parsed["example"][1]) == "a | b\nfigure 1.0\n"


def test_the_readmes_headline_figures_are_the_benchmark_pages(report):
    """The README's headline table is copied from docs/BENCHMARKS.md (bench/report.py
    --readme), not typed: a figure changed by hand, or a page regenerated without the
    README, fails here."""
    readme = (REPO / "README.md").read_text()
    start, end = "<!-- headline -->\n", "<!-- /headline -->\n"
    assert start in readme and end in readme, "README.md has no headline markers"
    table = readme.split(start, 1)[1].split(end, 1)[0]
    expected = report.readme_table((DOCS / "BENCHMARKS.md").read_text())
    assert table == expected, "run .venv/bin/python bench/report.py --readme"
    assert "not found" not in table, "a headline figure was not found in its bench's output"


def test_the_readme_is_a_landing_page():
    assert len((REPO / "README.md").read_text().splitlines()) <= 200


def test_board_json_keys_named_in_the_documents_exist():
    """A `section.key` of board.json a document names (`motion.v_max_mm_s`) is a key some
    board kind's firmware accepts: a renamed or removed key leaves no stale page behind."""
    known = {}
    for kind in ("motor", "imu"):
        for section, keys in _defaults(kind).items():
            known.setdefault(section, set()).update(keys)
    bad = []
    for doc in documents():
        for k, line in enumerate((REPO / doc).read_text().splitlines(), 1):
            for section, key in BOARD_KEY.findall(line):
                if key not in known.get(section, ()):
                    bad.append("%s:%d: `%s.%s`" % (doc, k, section, key))
    assert not bad, "board.json keys no firmware accepts:\n  " + "\n  ".join(bad)
