"""The repository is self-contained: it refers to no document it does not ship, and every
"paper notes N" the code and docs cite has an entry N in docs/paper-notes.md."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: What is searched: the package, docs, tests, benchmarks, examples and the top-level files.
TREES = ("src", "docs", "tests", "benchmarks", "examples", "scripts")
FILES = ("README.md", "Makefile", "pyproject.toml")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".c", ".h", ".cfg", ".ini", ".yml", ".yaml",
                 ".json", ".sh", ".rst", ".csv", ""}
SKIP_PARTS = {"__pycache__", ".pytest_cache", ".ruff_cache"}
#: Modules other people are cleaning up at the moment: deliberately NOT skipped, so that a
#: reference left in them fails here too.
MUST_BE_SEARCHED = ("src/rimless/experiments/reproduce2d.py",
                    "src/rimless/experiments/reproduce3d.py")

# Built from pieces so that this file does not match itself.
FORBIDDEN = {
    "a design document the repository does not ship": re.compile(re.escape("DESIGN" + ".md")),
    "an external list of corrections": re.compile("err" + "ata", re.IGNORECASE),
    "a shared directory outside the repository": re.compile(
        re.escape(".." + "/shared") + "|" + re.escape("/work" + "/shared")),
    "an issue number of a tracker the repository does not ship": re.compile(
        r"\b" + "iss" + r"ue\s*#?\s*\d", re.IGNORECASE),
}


def _files() -> list[Path]:
    out = [ROOT / f for f in FILES if (ROOT / f).is_file()]
    for tree in TREES:
        base = ROOT / tree
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*")):
            rel = p.relative_to(ROOT)
            if (not p.is_file() or p.suffix not in TEXT_SUFFIXES
                    or SKIP_PARTS.intersection(rel.parts)
                    or any(part.endswith(".egg-info") for part in rel.parts)):
                continue
            out.append(p)
    return out


def _text(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return ""


def test_the_study_modules_are_searched_too():
    searched = {p.relative_to(ROOT).as_posix() for p in _files()}
    for rel in MUST_BE_SEARCHED:
        if (ROOT / rel).exists():
            assert rel in searched


def test_no_reference_to_documents_outside_the_repository():
    hits = []
    for p in _files():
        for n, line in enumerate(_text(p).splitlines(), 1):
            for what, pattern in FORBIDDEN.items():
                if pattern.search(line):
                    hits.append(f"{p.relative_to(ROOT)}:{n}: {what}: {line.strip()[:100]}")
    assert not hits, "references the repository cannot resolve:\n" + "\n".join(hits)


# "paper notes 6", "paper notes 1-4", "paper notes 5 and 6", "paper notes 11-13"; in Python
# source a citation may continue in the next string literal ("paper notes " "11-12").
_CITE = re.compile(r"paper notes[\s\"']*(\d+(?:\s*(?:-|and|,)\s*\d+)*)")
_HEADING = re.compile(r"^#{2,4}\s+(\d+)\.\s", re.MULTILINE)


def _cited(text: str) -> set[int]:
    out: set[int] = set()
    for m in _CITE.finditer(text):
        for part in re.split(r"\s*(?:and|,)\s*", m.group(1)):
            lo, _, hi = part.partition("-")
            out.update(range(int(lo), int(hi or lo) + 1))
    return out


def test_every_cited_paper_note_exists():
    notes = (ROOT / "docs" / "paper-notes.md").read_text(encoding="utf-8")
    entries = [int(n) for n in _HEADING.findall(notes)]
    assert entries == list(range(1, len(entries) + 1)), f"entries not numbered 1..n: {entries}"
    assert re.search(r"^## Model\s*$", notes, re.MULTILINE), "no 'Model' section"
    missing = []
    for p in _files():
        if p.name == "paper-notes.md":
            continue
        text = _text(p)
        for n in sorted(_cited(text) - set(entries)):
            missing.append(f"{p.relative_to(ROOT)}: paper notes {n}")
    assert not missing, "cited but not in docs/paper-notes.md:\n" + "\n".join(missing)


def test_the_citation_parser():
    assert _cited("(paper notes 6)") == {6}
    assert _cited("paper notes 1-4 and paper notes 5 and 6") == {1, 2, 3, 4, 5, 6}
    assert _cited('f"(paper notes "\n   "11-12) and') == {11, 12}
    assert _cited("(paper notes 13: 1)") == {13}
    assert _cited("(paper notes, Model)") == set()
