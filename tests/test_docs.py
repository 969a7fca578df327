"""The documentation is self-contained and speaks of the project alone: no file points outside
the repository; the user docs (README.md, docs/, conf/, examples/) name no issue of the tracker,
no path of one machine and no history of how they were written; and every citation of a section
of docs/MODEL.md names a heading that exists there.

A citation is the section sign followed by a heading of that file: a section (``## X``), a
subsection by its path (``X / Y``) or a subsection by its name alone (``Y``), as the file's
first lines say. Checked: every section sign on a line that mentions the file's name, and
every section sign inside the file itself.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "docs" / "MODEL.md"
#: where the repository's own text lives (generated results and the venv are not scanned)
SCANNED_DIRS = ("aoa_ipp", "pipeline", "analysis", "conf", "docs", "bench", "tests", "baselines",
                "examples")
SCANNED_FILES = ("README.md", "Makefile", "pyproject.toml")
TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".txt", ".json", ".cfg", ".ini", ".csv",
                 ".proto", ".sh"}
SKIPPED_PARTS = {"__pycache__", ".pytest_cache", ".hypothesis"}
SECTION_SIGN = "\u00a7"

#: The two documents the project started from lived outside the repository; the names are
#: assembled here so that this file does not match its own patterns.
_SPEC, _DESIGN = "SP" + "EC", "DES" + "IGN"
OUTSIDE = [re.compile(p) for p in (re.escape(_SPEC + ".md"), re.escape(_DESIGN + ".md"),
                                   re.escape(".." + "/shared"), r"\b" + _SPEC + r"(\s+\"|'s\b)")]

#: The top-level sections the code and the other documents rely on, in order.
SECTIONS = ["Units", "Model", "Estimator", "Objective", "Planners", "Scenarios", "Randomness",
            "Metrics", "Choices the paper leaves open"]


#: The user docs: what a user reads (and the configs and examples a user copies).
USER_DOCS = ("README.md", "docs", "conf", "examples")
#: Mentions of the tracker: "issue 10", "issues 3 and 4", "the issue's goal", "#12".
ISSUE = re.compile(r"\bissues?\b|\bissue's\b|(?<![\w&#/])#\d+\b", re.IGNORECASE)
#: Absolute paths, except /tmp and names that only look like paths: MCAP topics (/aoa/...,
#: /foxglove/...) and Hydra's config groups (/hydra/...).
ABSOLUTE = re.compile(r"(?<![\w.:/~\]\)>$-])/(?!tmp\b|aoa/|foxglove/|hydra/)[A-Za-z_][\w.-]*/")
#: How a text was written rather than what the project does.
HISTORY = re.compile(r"\b(?:previous|earlier|later|last|this|another|first) session\b|"
                     r"\bsession that\b|\b(?:before|after) this (?:work|change|pass)\b",
                     re.IGNORECASE)


def user_doc_files():
    files = []
    for name in USER_DOCS:
        path = ROOT / name
        candidates = [path] if path.is_file() else sorted(path.rglob("*"))
        files += [p for p in candidates if p.is_file() and p.suffix in TEXT_SUFFIXES
                  and not SKIPPED_PARTS & set(p.relative_to(ROOT).parts)
                  and ".egg-info" not in str(p)]
    return files


def offending_lines(pattern: re.Pattern, files) -> list[str]:
    return [f"{path.relative_to(ROOT)}:{i}: {line.strip()[:160]}"
            for path in files for i, line in enumerate(read(path).splitlines(), 1)
            if pattern.search(line)]


@pytest.mark.parametrize("pattern", [ISSUE, ABSOLUTE, HISTORY], ids=["issue", "path", "history"])
def test_user_docs_speak_of_the_project_alone(pattern):
    files = user_doc_files()
    assert ROOT / "README.md" in files and len(files) > 20
    found = offending_lines(pattern, files)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("line, pattern", [
    ("see issue 10, first study", ISSUE), ("the issue's author decides", ISSUE),
    ("Issues 3 and 4", ISSUE), ("fixed in #12", ISSUE),
    ("Written from `/work/lb/results`", ABSOLUTE), ("out=/root/x/y", ABSOLUTE),
    ("cd /home/me/aoa", ABSOLUTE), ("not re-measured in the session that started it", HISTORY),
    ("the previous session's numbers", HISTORY)])
def test_the_patterns_catch_what_they_are_for(line, pattern):
    assert pattern.search(line)


@pytest.mark.parametrize("line", [
    "out=/tmp/aoa-x/y", "`aoa_ipp.Step` on `/aoa/step`", "`override /hydra/sweeper: optuna`",
    "docs/MODEL.md#rig-tree", "https://example.org/a/b", "results/table2_3/planner.l=1",
    "a tissue of lies", "a colour #fff, a heading ### Foo"])
def test_the_patterns_leave_ordinary_text_alone(line):
    assert not any(p.search(line) for p in (ISSUE, ABSOLUTE, HISTORY)), line


def repository_text_files():
    files = [ROOT / name for name in SCANNED_FILES if (ROOT / name).is_file()]
    for d in SCANNED_DIRS:
        for path in sorted((ROOT / d).rglob("*")):
            if (path.is_file() and path.suffix in TEXT_SUFFIXES
                    and not SKIPPED_PARTS & set(path.relative_to(ROOT).parts)):
                files.append(path)
    return files


def read(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace")


def headings(text: str):
    """[(level, title, parent section title)] of the ``##`` and ``###`` headings."""
    out, section = [], None
    in_code = False
    for line in text.splitlines():
        if line.startswith("```"):
            in_code = not in_code
        if in_code:
            continue
        m = re.match(r"(#{2,3}) (.+?)\s*$", line)
        if m:
            level, title = len(m.group(1)), m.group(2)
            if level == 2:
                section = title
            out.append((level, title, section))
    return out


def citable(text: str) -> set[str]:
    """Every name a citation may use: sections, ``Section / Subsection`` and subsection names."""
    names = set()
    for level, title, section in headings(text):
        names.add(title)
        if level == 3:
            names.add(f"{section} / {title}")
    return names


def resolve(rest: str, names: set[str]) -> str | None:
    """The heading a citation starting with ``rest`` (the text after the sign) names, or None.

    The longest name that ``rest`` starts with and that ends at a word boundary; a citation
    that goes on with `` / `` after a section names a subsection, which must then exist.
    """
    best = None
    for name in names:
        if rest.startswith(name):
            after = rest[len(name):len(name) + 1]
            if after and (after.isalnum() or after in "-_"):
                continue
            if best is None or len(name) > len(best):
                best = name
    if best is None or rest[len(best):].startswith(" / "):
        return None
    return best


def citations(path: Path):
    """[(line number, text after the section sign)] of the citations in ``path``."""
    out = []
    for i, line in enumerate(read(path).splitlines(), 1):
        if path == MODEL or "MODEL.md" in line:
            out += [(i, line[m.end():]) for m in re.finditer(SECTION_SIGN, line)]
    return out


def github_anchor(title: str) -> str:
    """The anchor GitHub gives a markdown heading."""
    return re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")


def test_model_has_the_agreed_sections_and_unique_names():
    hs = headings(read(MODEL))
    assert [title for level, title, _ in hs if level == 2] == SECTIONS
    titles = [title for _, title, _ in hs]
    assert len(titles) == len(set(titles)), "heading names must be unique (cited by name alone)"
    for name in ("Estimator / Particle filter", "Estimator / Gaussian-sum UKF",
                 "Planners / Tree search", "Planners / Cross-entropy method"):
        assert name in citable(read(MODEL))


def test_resolve_rejects_what_is_not_a_heading():
    names = citable(read(MODEL))
    assert resolve("Estimator / Sigma points).", names) == "Estimator / Sigma points"
    assert resolve("Sigma points, and more", names) == "Sigma points"
    assert resolve("Metrics", names) == "Metrics"
    assert resolve("Estimators", names) is None
    assert resolve("Estimator / Sigma pints", names) is None
    assert resolve("Heading", names) is None


def test_no_file_refers_outside_the_repository():
    files = repository_text_files()
    assert MODEL in files and ROOT / "README.md" in files
    found = [f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
             for path in files
             for i, line in enumerate(read(path).splitlines(), 1)
             if any(p.search(line) for p in OUTSIDE)]
    assert not found, "\n".join(found)


def test_every_citation_names_an_existing_heading():
    names = citable(read(MODEL))
    cited, bad = 0, []
    for path in repository_text_files():
        for i, rest in citations(path):
            cited += 1
            if resolve(rest, names) is None:
                bad.append(f"{path.relative_to(ROOT)}:{i}: {SECTION_SIGN}{rest}")
    assert cited > 20  # the science modules cite it; a scan that finds nothing is broken
    assert not bad, "citations of headings docs/MODEL.md does not have:\n" + "\n".join(bad)


@pytest.mark.parametrize("path", [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))],
                         ids=lambda p: p.name)
def test_links_to_model_sections_resolve(path):
    anchors = {github_anchor(title) for _, title, _ in headings(read(MODEL))}
    links = re.findall(r"\]\((?:docs/)?MODEL\.md#([^)]+)\)", read(path))
    assert all(a in anchors for a in links), [a for a in links if a not in anchors]


# ------------------------------------------------------------------ docs/CONFIG.md
def test_config_reference_is_the_generated_one(tmp_path):
    """docs/CONFIG.md is what ``python -m pipeline.reference --update-doc`` writes from the
    parameter declarations; the command rewrites a stale copy."""
    import subprocess
    import sys

    from pipeline import reference

    doc = ROOT / "docs" / "CONFIG.md"
    assert read(doc) == reference.markdown(), \
        "docs/CONFIG.md is stale: run python -m pipeline.reference --update-doc"
    stale = read(doc).replace("| `planner.l` | int | `3` |", "| `planner.l` | int | `4` |")
    assert stale != read(doc)
    copy = tmp_path / "CONFIG.md"
    copy.write_text(stale, encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pipeline.reference", "--update-doc", str(copy)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    assert copy.read_text(encoding="utf-8") == read(doc)


# ------------------------------------------------------------------ docs/RUNNING.md
def test_exit_status_table_is_the_generated_one(tmp_path):
    """docs/RUNNING.md's exit-status table is ``pipeline.app.EXIT_STATUS``, as ``python -m
    pipeline.reference --update-running`` writes it (``aoa-run --help`` prints the same
    statuses); the command rewrites a stale copy and leaves the rest of the file alone."""
    import subprocess
    import sys

    from pipeline import reference
    from pipeline.app import EXIT_STATUS

    doc = ROOT / "docs" / "RUNNING.md"
    text = read(doc)
    assert reference.update_running(text) == text, \
        "docs/RUNNING.md is stale: run python -m pipeline.reference --update-running"
    table = text.split(reference.EXIT_BEGIN)[1].split(reference.EXIT_END)[0]
    assert [line.split(" | ")[0].lstrip("| ") for line in table.strip().splitlines()[2:]] == \
        [str(code) for code in sorted(EXIT_STATUS)] == ["0", "1", "2", "3", "130", "143"]
    stale = text.replace("| 143 |", "| 142 |")
    copy = tmp_path / "RUNNING.md"
    copy.write_text(stale, encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pipeline.reference", "--update-running", str(copy)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    assert copy.read_text(encoding="utf-8") == text
