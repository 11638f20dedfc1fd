"""docs/ARCHITECTURE.md lists every module of the package once, and nothing that is gone."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "integer_ros"


def _modules() -> set[str]:
    return {str(p.relative_to(PKG)) for p in PKG.rglob("*.py") if p.name != "__init__.py"}


def _listed() -> list[str]:
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    return re.findall(r"^\| `([\w/]+\.py)` \|", text, flags=re.M)


def test_every_module_is_listed_once():
    listed = _listed()
    assert len(listed) > 50  # the table was parsed
    assert sorted(set(listed)) == sorted(listed), "a module is listed twice"
    missing = _modules() - set(listed)
    assert not missing, f"not in docs/ARCHITECTURE.md: {sorted(missing)}"


def test_no_listed_module_is_gone():
    gone = set(_listed()) - _modules()
    assert not gone, f"docs/ARCHITECTURE.md lists modules that do not exist: {sorted(gone)}"


def test_every_package_folder_has_a_docstring():
    for init in PKG.rglob("__init__.py"):
        first = init.read_text().lstrip()
        assert first.startswith('"""') and len(first) > 10, f"{init} has no docstring"
