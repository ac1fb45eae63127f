"""The mypy configuration (``make typecheck``, a step of ``make test``) covers every package.

mypy itself runs from the Makefile, not here: a whole-program run takes a minute. These checks
are fast and catch a package that was added under src/ but not to [tool.mypy].
"""

from __future__ import annotations

import tomllib
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def _mypy() -> dict:
    return tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["mypy"]


def _packages() -> set[str]:
    """Every ``src/<pkg>/<pkg>`` that is a Python package."""
    return {p.parent.name for p in (REPO_ROOT / "src").glob("*/*/__init__.py")
            if p.parent.name == p.parent.parent.name}


def test_mypy_checks_every_package_strictly() -> None:
    cfg = _mypy()
    packages = _packages()
    assert packages, "no src/<pkg>/<pkg>/__init__.py found"
    files = set(cfg["files"])
    missing = sorted(f"src/{p}/{p}" for p in packages if f"src/{p}/{p}" not in files)
    assert not missing, f"add {missing} to [tool.mypy].files in pyproject.toml"
    roots = set(cfg["mypy_path"])
    missing = sorted(f"src/{p}" for p in packages if f"src/{p}" not in roots)
    assert not missing, f"add {missing} to [tool.mypy].mypy_path in pyproject.toml"
    stale = sorted(f for f in files if not (REPO_ROOT / f / "__init__.py").is_file())
    assert not stale, f"[tool.mypy].files names folders that are not packages: {stale}"
    assert cfg["strict"] is True


def test_mypy_overrides_never_silence_our_own_code() -> None:
    """Relaxations are for dependencies only: no override names one of our modules, and the
    untyped-call exclusions name rclpy or one of our rclpy Node subclasses."""
    packages = _packages()
    for override in _mypy().get("overrides", []):
        modules = override["module"]
        for module in [modules] if isinstance(modules, str) else modules:
            assert module.split(".")[0] not in packages, (
                f"[[tool.mypy.overrides]] relaxes our own module {module}; fix its types")
    for name in _mypy().get("untyped_calls_exclude", []):
        top, _, rest = name.partition(".")
        assert name == "rclpy" or (top in packages and rest.endswith("Node")), (
            f"untyped_calls_exclude: {name} is neither rclpy nor an rclpy Node subclass")
