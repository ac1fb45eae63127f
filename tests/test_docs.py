"""The README stays a front page and the docs point at things that exist: the README is at most
``README_MAX_LINES`` lines, every ``docs/`` page and figure it or a page names is there, and
every dotted module path (``unvail.runs.runner``, ``unvail_bs.faults``) named in the README,
``docs/`` or ``benchmarks/`` is a module of ``src/`` (a room that moved leaves no stale path).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 200
PACKAGES = ("unvail_model", "unvail_ros", "unvail_policy", "unvail_ue", "unvail_bs",
            "unvail_uav", "unvail_teleop", "unvail")
_DOTTED = re.compile(r"\b(" + "|".join(PACKAGES) + r")((?:\.[a-z_][a-z0-9_]*)+)")


def _texts() -> dict[Path, str]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "benchmarks").glob("*.py"))]
    return {f: f.read_text(encoding="utf-8") for f in files}


def _names(init: Path) -> set[str]:
    """The names a package's ``__init__.py`` defines or imports."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(init.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names}
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            out.add(node.id)
    return out


def _is_module_or_attribute(package: str, parts: list[str]) -> bool:
    """Whether ``package.parts...`` names a module of src/ that exists (the rest being names
    inside it, ``unvail.runs.runner.run_scenario``), or a name of a package's ``__init__``."""
    path = ROOT / "src" / package / package
    for name in parts:
        if (path / name / "__init__.py").is_file():
            path = path / name
            continue
        return (path / f"{name}.py").is_file() or name in _names(path / "__init__.py")
    return True


def test_the_readme_is_a_front_page() -> None:
    lines = (ROOT / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, (
        f"README.md has {lines} lines (> {README_MAX_LINES}): move details to docs/usage.md, "
        "measurements to docs/results.md or docs/speed.md")


def test_every_page_and_figure_named_exists() -> None:
    missing = []
    for f, text in _texts().items():
        for name in re.findall(r"docs/([A-Za-z0-9_/.-]+\.(?:md|png))", text):
            if not (ROOT / "docs" / name).is_file():
                missing.append(f"{f.relative_to(ROOT)}: docs/{name}")
        if f.parent.name == "docs":
            for name in re.findall(r"\]\(((?!https?:)[A-Za-z0-9_/.-]+\.(?:md|png))\)", text):
                if not (f.parent / name).is_file():
                    missing.append(f"{f.relative_to(ROOT)}: link {name}")
    assert not missing, "named but not there:\n" + "\n".join(missing)


def test_every_module_path_named_exists() -> None:
    stale = []
    for f, text in _texts().items():
        for m in _DOTTED.finditer(text):
            parts = m.group(2).strip(".").split(".")
            if parts[-1] in ("py", "md", "yaml", "json", "csv", "npz", "rviz"):
                continue   # a file name, not a module path
            if m.group(1) == "unvail" and len(parts) == 1:
                continue   # a bag's custom_data key (unvail.scenario), not a module
            line = text[text.rfind("\n", 0, m.start()) + 1:text.find("\n", m.end())]
            if "# a revision before" in line or "before the rooms" in line:
                continue   # benchmarks/ab.py runs older revisions too
            if not _is_module_or_attribute(m.group(1), parts):
                stale.append(f"{f.relative_to(ROOT)}: {m.group(0)}")
    assert not stale, "module paths that are not in src/ (moved or renamed?):\n" + "\n".join(
        sorted(set(stale)))


def test_the_module_check_sees_a_stale_path() -> None:
    assert _is_module_or_attribute("unvail", ["runs", "runner", "run_scenario"])
    assert not _is_module_or_attribute("unvail", ["experiments", "runner"])
