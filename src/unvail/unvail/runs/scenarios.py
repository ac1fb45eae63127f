"""Where the scenario parameter files are: the checkout's ``config/`` or the installed copy."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DEFAULT_CONFIG", "default_config"]

#: config/paper.yaml of the checkout (src/unvail/unvail/runs/ -> the repository root).
DEFAULT_CONFIG = Path(__file__).resolve().parents[4] / "config" / "paper.yaml"


def default_config() -> Path:
    """config/paper.yaml of the checkout, or the copy installed in share/unvail/config."""
    if DEFAULT_CONFIG.exists():
        return DEFAULT_CONFIG
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("unvail")) / "config" / "paper.yaml"
    except Exception:
        return DEFAULT_CONFIG
