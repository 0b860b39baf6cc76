"""The docs stand alone: every relative link in README.md and docs/*.md names a file of this repository."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _docs() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "models").glob("*.md"))]


def broken_links(doc: Path) -> list[str]:
    """Relative link targets in `doc` that do not exist (URLs and in-page anchors are not checked)."""
    bad = []
    for target in LINK.findall(doc.read_text(encoding="utf-8")):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if path and not (doc.parent / path).exists():
            bad.append(target)
    return bad


def test_every_relative_link_in_the_docs_exists():
    problems = {str(d.relative_to(REPO)): broken_links(d) for d in _docs()}
    assert {k: v for k, v in problems.items() if v} == {}


def test_no_doc_cites_files_outside_the_repository():
    for doc in _docs():
        text = doc.read_text(encoding="utf-8")
        assert "DESIGN.md" not in text and "../shared" not in text, doc


def test_the_link_check_sees_a_broken_link(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("[ok](x.md) [gone](missing/file.md) [web](https://example.org) [here](#a)\n")
    assert broken_links(doc) == ["missing/file.md"]


# a home, a session's work tree, or an interpreter in a scratch venv (a command's own scratch folder,
# `git worktree add /tmp/before`, is an instruction, not a machine's path)
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|root|home|Users)/|(?<![\w.])/tmp/[\w.-]*venv")


def test_no_doc_names_a_path_of_one_machine():
    """Paths such as /tmp/venv/bin/python or /home/x/... are true on one machine only."""
    found = {str(d.relative_to(REPO)): MACHINE_PATH.findall(d.read_text(encoding="utf-8")) for d in _docs()}
    assert {k: v for k, v in found.items() if v} == {}
