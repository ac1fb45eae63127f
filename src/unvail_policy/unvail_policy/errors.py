"""Exceptions of ``unvail_policy``."""

from __future__ import annotations

from unvail_model.errors import UnvailError

__all__ = ["PolicyError", "CheckpointError"]


class PolicyError(UnvailError, ValueError):
    """A policy or feature set was asked for something it cannot do; the message says why."""


class CheckpointError(PolicyError):
    """A checkpoint is missing, corrupt, or does not fit the scenario; the message names the
    file and what mismatched."""
