"""The documents: their sizes, their links, and no session history anywhere in the tree.

Fast and import-free (only the standard library): reads files, runs `git ls-files`.
"""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

README_MAX = 12_000
WORKSPACE_MAX = 15_000

# [text](target) (not images' alt text alone: ![alt](target) matches too), <img src="target">, and
# reference definitions "[label]: target" at the start of a line.
INLINE_LINK = re.compile(r"\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
IMG_SRC = re.compile(r"<img\b[^>]*\bsrc\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
REFERENCE_DEF = re.compile(r"^\s{0,3}\[[^\]\n]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.MULTILINE | re.DOTALL)
CODE_SPAN = re.compile(r"`[^`\n]*`")

HISTORY = re.compile(r"\bsessions? \d+", re.IGNORECASE)
TEXT_SUFFIXES = {".md", ".py", ".yaml", ".json", ".txt", ".toml", ".sh"}


def markdown_files():
    files = [ROOT / name for name in ("README.md", "WORKSPACE.md", "CHANGELOG.md")]
    files = [f for f in files if f.exists()]
    files += sorted((ROOT / "docs").rglob("*.md"))
    return files


def links(text):
    """Every link target in a markdown text, code blocks and code spans left out."""
    text = FENCE.sub("", text)
    text = CODE_SPAN.sub("", text)
    found = INLINE_LINK.findall(text) + IMG_SRC.findall(text) + REFERENCE_DEF.findall(text)
    return found


def is_external(target):
    return bool(re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE)) or target.startswith("//")


def test_link_parser_sees_every_form():
    text = (
        "[a](x.md) ![b](img/y.png) <img src=\"z.png\" width=3> [c](w.md#part) [d](#top)\n"
        "[e][ref]\n\n[ref]: docs/v.md\n`[no](code.md)`\n```\n[no](fenced.md)\n```\n"
    )
    assert links(text) == ["x.md", "img/y.png", "w.md#part", "#top", "z.png", "docs/v.md"]


def test_readme_size():
    assert (ROOT / "README.md").stat().st_size <= README_MAX


def test_workspace_size():
    assert (ROOT / "WORKSPACE.md").stat().st_size <= WORKSPACE_MAX


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path):
    broken = []
    for target in links(path.read_text(encoding="utf-8")):
        if is_external(target):
            continue
        target = target.split("#", 1)[0]
        if not target:  # an anchor within the page
            continue
        resolved = (path.parent / target).resolve()
        if not resolved.exists():
            broken.append(target)
    assert not broken, f"{path.relative_to(ROOT)}: broken links {broken}"


def tracked_text_files():
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    for name in out.split("\0"):
        if not name or name.startswith(".git/") or Path(name).suffix not in TEXT_SUFFIXES:
            continue
        path = ROOT / name
        if path.is_file():
            yield name, path


def test_history_pattern():
    # built from parts so that this file does not match itself
    assert HISTORY.search("as in " + "session" + " 26's run")
    assert HISTORY.search("Session" + "s 25 and 26")
    assert not HISTORY.search('@pytest.fixture(scope="session")')
    assert not HISTORY.search("one session, then another")


def test_no_session_history_in_the_tree():
    offenders = []
    for name, path in tracked_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), 1):
            match = HISTORY.search(line)
            if match:
                offenders.append(f"{name}:{number}: {match.group(0)}")
    assert not offenders, f"{len(offenders)} lines of session history:\n" + "\n".join(offenders[:50])
