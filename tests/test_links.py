"""The repository's documents are self-contained: every link resolves inside the repository.

* Every relative Markdown link and image in README.md, docs/*.md and reports/**/*.md names an existing file
  (or folder), and, where it carries a ``#fragment``, an existing heading of that file under GitHub's slug
  rules (lower case, punctuation dropped, spaces to hyphens, ``-1``, ``-2`` for repeated headings).
* No link leaves the repository (``../shared/...`` from the top level does), and no document or source file
  names the project's private method statement or paper copy (``shared/spec``, ``shared/paper``): a clone has
  neither, so users are pointed to docs/method.md.
* The slug and link parsers are checked on hand-made text first, so that a parser that finds nothing cannot
  pass the repository checks vacuously.
"""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]

# [text](target "title") and ![alt](target); the text may hold one level of brackets ([`a`] (b) is not a link)
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REF_DEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)  # [label]: target
_HTML_SRC = re.compile(r"<(?:img|a)\b[^>]*\b(?:src|href)=\"([^\"]+)\"", re.I)
_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
_HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$", re.M)
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto:, ...
_OUTSIDE = re.compile(r"shared/(?:spec|paper)|\.\./shared")


def _strip_code(text: str) -> str:
    """Text without fenced blocks and inline code spans (a link inside code is not a link)."""
    return _CODE_SPAN.sub("", _FENCE.sub("", text))


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading (github-slugger): on the rendered text, lower case, drop every
    character that is not a letter, digit, space, hyphen or underscore, then spaces to hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link renders as its text
    text = re.sub(r"<[^>]+>", "", text)  # inline HTML tags render as nothing
    text = text.replace("`", "")
    text = re.sub(r"(\*\*|__|\*)(.+?)\1", r"\2", text)  # emphasis markers are not text
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)  # \w: unicode letters, digits, underscore
    return text.replace(" ", "-")


def heading_anchors(markdown: str) -> set[str]:
    """Every anchor of a Markdown file's headings, with GitHub's -1, -2, ... for repeated slugs."""
    seen: dict[str, int] = {}
    anchors = set()
    for match in _HEADING.finditer(_FENCE.sub("", markdown)):
        slug = github_slug(match.group(2))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def relative_links(markdown: str) -> list[str]:
    """The targets of the links and images of a Markdown text that point into a file tree (not a URL)."""
    text = _strip_code(markdown)
    targets = [m.group(1) for m in _LINK.finditer(text)]
    targets += _REF_DEF.findall(text) + _HTML_SRC.findall(text)
    return [target for target in targets if not _EXTERNAL.match(target)]


@cache
def _anchors_of(path: Path) -> frozenset[str]:
    return frozenset(heading_anchors(path.read_text(encoding="utf-8")))


def link_problems(document: Path, root: Path = ROOT) -> list[str]:
    """What is wrong with the relative links of ``document``: a missing file or anchor, a path outside root."""
    problems = []
    for target in relative_links(document.read_text(encoding="utf-8")):
        path_part, _, fragment = target.partition("#")
        resolved = (document.parent / unquote(path_part)).resolve() if path_part else document.resolve()
        where = f"{document.relative_to(root)}: link {target!r}"
        if not resolved.is_relative_to(root.resolve()):
            problems.append(f"{where} leaves the repository")
        elif not resolved.exists():
            problems.append(f"{where}: no such file")
        elif fragment and resolved.suffix == ".md" and unquote(fragment).lower() not in _anchors_of(resolved):
            problems.append(f"{where}: {resolved.name} has no heading with anchor #{fragment}")
    return problems


def documents(root: Path = ROOT) -> list[Path]:
    """README.md, docs/*.md and reports/**/*.md."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md")), *sorted((root / "reports").rglob("*.md"))]


# --- the parsers on hand-made text -----------------------------------------------------------------------


@pytest.mark.parametrize("heading, slug", [
    ("Plant", "plant"),
    ("Where the paper is ambiguous", "where-the-paper-is-ambiguous"),
    ("Intermediate steps, only for n >= 3 (51), (52), (60), (61)",
     "intermediate-steps-only-for-n--3-51-52-60-61"),
    ("The order-4 scheme (since 2026-12-18)", "the-order-4-scheme-since-2026-12-18"),
    ("The `multi_nussbaum` comparator", "the-multi_nussbaum-comparator"),
    ("**Bold** and [a link](x.md)", "bold-and-a-link"),
])
def test_github_slug_by_hand(heading, slug):
    assert github_slug(heading) == slug


def test_repeated_headings_get_numbered_anchors():
    text = "# Results\n\n## Results\n\n```\n# not a heading\n```\n### Results\n"
    assert heading_anchors(text) == {"results", "results-1", "results-2"}


def test_relative_links_by_hand():
    text = ("See [the method](docs/method.md#plant), ![a figure](figures/a.png \"Fig. 1\"), "
            "[web](https://example.org/x.md), [mail](mailto:a@b.c), `[code](not/a/link.md)`,\n"
            "```\n[fenced](neither.md)\n```\n[ref]: reports/README.md\n<img src=\"b.png\">\n")
    assert relative_links(text) == ["docs/method.md#plant", "figures/a.png", "reports/README.md", "b.png"]


def test_link_problems_finds_each_kind(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "method.md").write_text("# Method\n\n## Plant\n")
    readme = tmp_path / "README.md"
    readme.write_text("[ok](docs/method.md#plant) [ok too](docs/) [gone](docs/none.md) "
                      "[no anchor](docs/method.md#metrics) [outside](../shared/spec/CONTROLLER.md) "
                      "[self](#top)\n")
    problems = link_problems(readme, tmp_path)
    assert len(problems) == 4, problems
    assert "no such file" in problems[0] and "'docs/none.md'" in problems[0]
    assert "#metrics" in problems[1]
    assert "leaves the repository" in problems[2]
    assert "#top" in problems[3]


# --- the repository ---------------------------------------------------------------------------------------


def test_the_documents_exist_and_link_somewhere():
    docs = documents()
    assert (ROOT / "docs" / "method.md") in docs and all(path.exists() for path in docs)
    assert len(docs) > 10, docs  # README, docs and the committed reports
    assert sum(len(relative_links(path.read_text(encoding="utf-8"))) for path in docs) > 20


@pytest.mark.parametrize("document", documents(), ids=lambda path: str(path.relative_to(ROOT)))
def test_every_link_resolves_inside_the_repository(document):
    assert link_problems(document) == []


def test_method_md_has_the_anchors_the_code_points_to():
    anchors = _anchors_of(ROOT / "docs" / "method.md")
    for anchor in ("plant", "controller", "examples", "variants", "metrics", "integration", "findings",
                   "reference"):
        assert anchor in anchors, anchor


def _text_files() -> list[Path]:
    files = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
    for folder, pattern in (("torch_adaptive", "*.py"), ("experiments", "*")):
        files += [path for path in (ROOT / folder).rglob(pattern) if path.is_file() and "__pycache__" not in
                  path.parts and path.suffix in {".py", ".toml", ".md", ".txt", ""}]
    return files


def test_no_file_points_outside_the_repository():
    """README, docs, the package (hence everything its report writers emit) and experiments never name the
    project's private method statement or paper copy; reports/ is checked as well (the committed output)."""
    files = _text_files() + sorted((ROOT / "reports").rglob("*.md"))
    assert any(path.name == "_summary.py" for path in files)  # the writers are among the files read
    offenders = [f"{path.relative_to(ROOT)}:{number}: {line.strip()}"
                 for path in files
                 for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
                 if _OUTSIDE.search(line)]
    assert offenders == []


def test_the_outside_pattern_catches_what_it_must():
    for line in ("Spec: `shared/spec/CONTROLLER.md`", "[paper](../shared/paper/x.md)", "../shared"):
        assert _OUTSIDE.search(line), line
    for line in ("docs/method.md#variants", "shared=True", "spec §8"):
        assert not _OUTSIDE.search(line), line


def test_every_mention_of_a_method_anchor_exists():
    """Docstrings, messages and table writers name sections as ``docs/method.md#anchor``: each must exist."""
    anchors = _anchors_of(ROOT / "docs" / "method.md")
    mention = re.compile(r"docs/method\.md#([\w-]+)")
    found = {(path.relative_to(ROOT), anchor) for path in _text_files()
             for anchor in mention.findall(path.read_text(encoding="utf-8"))}
    assert {anchor for _, anchor in found} >= {"variants", "metrics", "controller", "examples"}  # the writers'
    assert [(str(path), anchor) for path, anchor in sorted(found) if anchor not in anchors] == []
