"""The documentation: every Python example in README.md and docs/*.md runs, every relative link
and anchor resolves, and every module, function and file the pages cite exists.

Examples run in a temporary folder holding a link to the repository's ``static_data``, so they
may use the bundled files by the relative paths the README gives (as from the repository's root)
and write files without leaving them behind.
"""

from __future__ import annotations

import importlib
import os
import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^(```|~~~)")
# [text](target) or ![alt](target); the target ends at whitespace or the closing parenthesis
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _split(text: str) -> tuple[list[str], list[tuple[str, str]]]:
    """The lines outside fenced code blocks, and each fenced block as (info string, code)."""
    prose: list[str] = []
    blocks: list[tuple[str, str]] = []
    fence, info, code = None, "", []
    for line in text.splitlines():
        stripped = line.strip()
        if fence is None:
            m = _FENCE.match(stripped)
            if m:
                fence, info, code = m.group(1), stripped[3:].strip(), []
            else:
                prose.append(line)
        elif stripped.startswith(fence):
            blocks.append((info, "\n".join(code) + "\n"))
            fence = None
        else:
            code.append(line)
    assert fence is None, "an unclosed code fence"
    return prose, blocks


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: inline markup dropped, lower case, punctuation removed,
    spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text stays
    text = text.replace("`", "").replace("*", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    prose, _ = _split(path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    anchors = set()
    for line in prose:
        m = _HEADING.match(line)
        if not m:
            continue
        slug = _slug(m.group(2))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")  # GitHub numbers repeats
    return anchors


def _links(path: Path) -> list[str]:
    prose, _ = _split(path.read_text(encoding="utf-8"))
    text = re.sub(r"`[^`]*`", "", "\n".join(prose))  # code spans hold no links
    return _LINK.findall(text)


def _examples() -> list:
    cases = []
    for path in DOCS:
        _, blocks = _split(path.read_text(encoding="utf-8"))
        pythons = [code for info, code in blocks if info.split()[:1] == ["python"]]
        cases += [pytest.param(path, code, id=f"{path.relative_to(ROOT)}-{k + 1}") for k, code in enumerate(pythons)]
    return cases


def test_the_docs_are_found():
    names = {p.name for p in DOCS}
    assert {"README.md", "cli.md", "formats.md", "dashboard.md", "arm.md", "results.md", "method.md"} <= names
    assert _examples(), "README.md has a Python example"


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(path: Path):
    broken = []
    for target in _links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto: are not checked here
            continue
        file_part, _, anchor = target.partition("#")
        where = (path.parent / unquote(file_part)).resolve() if file_part else path
        if not where.exists():
            broken.append(f"{target}: no file {where.relative_to(ROOT) if where.is_relative_to(ROOT) else where}")
        elif anchor and where.suffix == ".md" and anchor not in _anchors(where):
            broken.append(f"{target}: no heading with anchor #{anchor} in {where.name}")
    assert not broken, f"{path.name}: " + "; ".join(broken)


def test_the_anchor_rule_is_githubs():
    # Anchors as GitHub renders them for headings of these pages.
    assert _slug("The drumming task's stiffness") == "the-drumming-tasks-stiffness"
    assert _slug("Gains file (`fjrtune.gains/1`)") == "gains-file-fjrtunegains1"
    assert _slug("Search, not one descent") == "search-not-one-descent"
    assert _slug("fjrtune synth") == "fjrtune-synth"


def _cited(path: Path) -> tuple[set[str], set[str]]:
    """The dotted ``fjrtune.`` names in code spans and the repository paths a page cites."""
    prose, _ = _split(path.read_text(encoding="utf-8"))
    text = "\n".join(prose)
    names = {m.group(0) for span in re.findall(r"`([^`]+)`", text)
             for m in re.finditer(r"\bfjrtune(?:\.\w+)+(?![\w/-])", span)}  # not format names (fjrtune.gains/1)
    paths = {m.group(1).rstrip(".,;:)") for m in
             re.finditer(r"(?<![\w/.])((?:solver|robot|app|tests|benchmarks|scripts|static_data|docs)/[\w./<>-]+)", text)}
    return names, {p for p in paths if "<" not in p and ".." not in p}


def _resolves(name: str) -> bool:
    parts = name.split(".")
    for k in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        try:
            for attr in parts[k:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cited_name_and_file_exists(path: Path):
    # The docs name modules, functions and files; a rename must take the docs with it.
    names, paths = _cited(path)
    missing = sorted(n for n in names if not _resolves(n)) + sorted(p for p in paths if not (ROOT / p).exists())
    assert not missing, f"{path.name} cites what does not exist: {', '.join(missing)}"


@pytest.mark.parametrize(("path", "code"), _examples())
def test_every_python_example_runs(path: Path, code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    os.symlink(ROOT / "static_data", tmp_path / "static_data")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"{path.name} example", "exec"), {"__name__": "__doc_example__"})
