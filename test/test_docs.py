"""The user's documents: a short README whose commands and links work, and results that say
how to reprint every table."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "RESULTS.md"

# A command that reprints a table (integer-ros, make or one of the repository's scripts):
# in an indented or fenced code block, or in backticks.
_RUNS = r"(?:integer-ros|make|python scripts/\S+\.py|bash scripts/\S+\.sh)"
COMMAND = re.compile(rf"^(?: {{4}}|\t)\s*(?:[A-Z_]+=\S+\s+)*{_RUNS}\s"
                     rf"|`(?:[A-Z_]+=\S+\s+)*{_RUNS}\s[^`]+`", re.MULTILINE)
LINK = re.compile(r"\]\(([^)\s]+)\)")
# Commands that start rclpy (nodes, live replay, experiments through DDS).
STARTS_RCLPY = re.compile(r"(?:^|\s)(?:register|adapt) --ros-args|--live\b|adapt-experiment|"
                          r"integer-ros (?:register|adapt|play|soak)\b")


def _tables(text: str) -> list[tuple[int, int]]:
    """(first line, line after the last) of every markdown table: a header, a |---| row."""
    lines = text.splitlines()
    spans, i = [], 0
    while i < len(lines) - 1:
        if lines[i].startswith("|") and re.match(r"^\|\s*:?-{3,}", lines[i + 1]):
            j = i + 2
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            spans.append((i, j))
            i = j
        else:
            i += 1
    return spans


def _code_blocks(text: str) -> list[str]:
    """Indented (4 spaces) and fenced code blocks, each as one string."""
    blocks, current, fenced = [], [], False
    for line in text.splitlines() + [""]:
        if line.startswith("```"):
            if current:
                blocks.append("\n".join(current))
                current = []
            fenced = not fenced
        elif fenced or line.startswith("    "):
            current.append(line)
        elif current:
            blocks.append("\n".join(current))
            current = []
    return blocks


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", path.read_text(), re.MULTILINE)}


def test_readme_is_a_short_page():
    assert README.stat().st_size < 10_000, f"README.md is {README.stat().st_size} bytes"


def test_readme_make_commands_are_makefile_targets():
    targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.MULTILINE))
    used = set(re.findall(r"(?:^|\s|`)make ([\w-]+)", README.read_text(), re.MULTILINE))
    assert {"demo", "test"} <= used, used
    assert used <= targets, f"README names make targets the Makefile lacks: {used - targets}"


@pytest.mark.parametrize("name", ["README.md", "bags/README.md", "docs/RESULTS.md",
                                  "docs/TRAINING.md", "docs/ADAPTATION.md",
                                  "docs/RELIABILITY.md", "docs/DISTRIBUTED.md"])
def test_links_resolve_to_files_and_headings(name):
    doc = ROOT / name
    for target in LINK.findall(doc.read_text()):
        if target.startswith(("http://", "https://")):
            continue
        path, _, anchor = target.partition("#")
        file = (doc.parent / path).resolve() if path else doc
        assert file.exists(), f"{name} links to a missing file: {target}"
        if anchor:
            assert anchor in _anchors(file), f"{name} links to a missing heading: {target}"


@pytest.mark.parametrize("name", ["README.md", "docs/RESULTS.md", "docs/TRAINING.md",
                                  "docs/ADAPTATION.md", "docs/RELIABILITY.md"])
def test_commands_that_start_rclpy_keep_dds_on_loopback(name):
    blocks = [b for b in _code_blocks((ROOT / name).read_text()) if STARTS_RCLPY.search(b)]
    for block in blocks:
        assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in block, f"{name}:\n{block}"


def test_readme_shows_a_node_command():
    assert any(STARTS_RCLPY.search(b) for b in _code_blocks(README.read_text()))


def test_every_results_table_follows_its_command():
    text = RESULTS.read_text()
    lines = text.splitlines()
    spans = _tables(text)
    assert len(spans) >= 5, "docs/RESULTS.md holds one table per claim"
    headings = [i for i, line in enumerate(lines) if line.startswith("#")]
    previous_end = 0
    for start, end in spans:
        # The command sits in the table's own section, after the table before it.
        since = max([previous_end] + [h for h in headings if h < start])
        before = "\n".join(lines[since:start])
        assert COMMAND.search(before), (
            f"docs/RESULTS.md line {start + 1}: no integer-ros / make command between the "
            f"section heading or the previous table and this table: {lines[start]}")
        previous_end = end


def test_command_check_refuses_a_table_without_one():
    # The check above must fail when a table loses its command.
    text = "Intro.\n\n    integer-ros evaluate bag\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n" \
           "Prose only.\n\n| c | d |\n|---|---|\n| 3 | 4 |\n"
    lines, spans = text.splitlines(), _tables(text)
    assert len(spans) == 2
    first = "\n".join(lines[:spans[0][0]])
    second = "\n".join(lines[spans[0][1]:spans[1][0]])
    assert COMMAND.search(first) and not COMMAND.search(second)
    # a script of the repository reprints a table too; any other python line does not
    assert COMMAND.search("    python scripts/auto_report.py bags/sample_hdl64 5,10 4 1")
    assert not COMMAND.search("    python -c 'print(1)'\n`python my_notes.py`")


# \s instead of a space, so that a grep of the project for these phrases does not find this file.
HISTORY = re.compile(r"sessions?\s[0-9]|issue\s[0-9]|issue\s#|[(]issue|this\scpu|"
                     r"the\stwo\scores|measured\shere|this\smachine", re.IGNORECASE)
STATED_AS_FACTS = ["README.md", "bags/README.md", "docs/RESULTS.md", "docs/TRAINING.md",
                   "docs/ADAPTATION.md", "docs/RELIABILITY.md", "docs/DISTRIBUTED.md",
                   *sorted(str(p.relative_to(ROOT))
                           for p in (ROOT / "integer_ros" / "weights").glob("*.json")),
                   *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "config").glob("*.yaml"))]


@pytest.mark.parametrize("name", STATED_AS_FACTS)
def test_documents_state_what_is_without_work_history(name):
    hits = [line for line in (ROOT / name).read_text().splitlines() if HISTORY.search(line)]
    assert not hits, f"{name} names sessions, issues or one machine: {hits}"


WEIGHTS_JSON = sorted((ROOT / "integer_ros" / "weights").glob("*.json"))


def test_every_bundled_weights_file_has_its_provenance():
    from integer_ros.model.checkpoint import BUNDLED

    assert {p.stem for p in WEIGHTS_JSON} == {Path(f).stem for f in BUNDLED.values()}


@pytest.mark.parametrize("path", WEIGHTS_JSON, ids=lambda p: p.name)
def test_weights_provenance_is_data_that_matches_the_file(path):
    import hashlib
    import json

    meta = json.loads(path.read_text())
    for key in ("dataset", "command", "commit", "date", "selection"):
        assert meta[key], key
    digest = hashlib.sha256((ROOT / "integer_ros" / "weights" / meta["file"]).read_bytes())
    assert meta["sha256"] == digest.hexdigest()
    assert meta["checkpoint_id"] == meta["sha256"][:12]
    assert re.fullmatch(r"[0-9a-f]{40}", meta["commit"])
