"""Errors of the separate-process system (launcher, DDS hygiene)."""

from __future__ import annotations

from unvail_model.errors import UnvailError

__all__ = ["LaunchError"]


class LaunchError(UnvailError):
    """The separate-process graph cannot be started (bad option, no executables, no free
    domain)."""
