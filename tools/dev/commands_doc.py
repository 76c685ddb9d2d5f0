"""docs/COMMANDS.md's reference part: every `stewart` command's `--help`, as the parsers print it.

    .venv/bin/python -m tools.dev.commands_doc          rewrite the page's generated part
    .venv/bin/python -m tools.dev.commands_doc --check  exit 1 if a command or option is missing

The page's text before the `<!-- commands -->` marker is written by hand and kept; the part
between the markers is generated. tests/test_docs.py checks, with `missing()`, that every
subcommand has its section and that every option its parser knows appears in it.
"""

import argparse
import contextlib
import io
import os
import pathlib
import re
import sys

from tools.rig import cli

ROOT = pathlib.Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "COMMANDS.md"
START, END = "<!-- commands -->\n", "<!-- /commands -->\n"
WIDTH = "100"  # the help's line width (argparse reads $COLUMNS)
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def commands():
    """Every command as its argv: ["stop"], ["site", "check"], ... in the parser's order."""
    out = []
    for action in cli.build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, parser in action.choices.items():
                subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
                out.append([name])
                for sub in subs:
                    out += [[name, s] for s in sub.choices]
    return out


def help_text(argv):
    """What `stewart ARGV --help` prints."""
    buf = io.StringIO()
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
            cli.main(list(argv) + ["--help"])
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved
    return buf.getvalue()


def heading(argv):
    return "## stewart %s" % " ".join(argv)


def generated():
    parts = ["## stewart\n\n```text\n%s```\n" % help_text([])]
    for argv in commands():
        parts.append("%s\n\n```text\n%s```\n" % (heading(argv), help_text(argv)))
    return "\n".join(parts)


def sections(text):
    """{heading: its text} of the page's generated part."""
    out, current = {}, None
    for line in text.splitlines(keepends=True):
        if line.startswith("## "):
            current = line.strip()
            out[current] = ""
        elif current:
            out[current] += line
    return out


def missing(page_text):
    """["stewart X: no section"] / ["stewart X: --opt not listed"] for what the parsers have
    and the page does not."""
    have = sections(page_text.split(START, 1)[-1])
    problems = []
    for argv in commands():
        name = heading(argv)
        if name not in have:
            problems.append("%s: no section" % name[3:])
            continue
        listed = set(OPTION.findall(have[name]))
        for opt in sorted(set(OPTION.findall(help_text(argv))) - listed):
            problems.append("%s: %s not listed" % (name[3:], opt))
    return problems


def write():
    text = PAGE.read_text() if PAGE.exists() else "# The stewart command\n\n"
    head = text.split(START, 1)[0]
    PAGE.write_text(head + START + generated() + END)


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m tools.dev.commands_doc", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--check", action="store_true", help="only report what is missing")
    args = ap.parse_args(argv)
    if args.check:
        problems = missing(PAGE.read_text())
        for p in problems:
            print(p)
        return 1 if problems else 0
    write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
