"""Exceptions of the UnVAIL model."""

from __future__ import annotations

__all__ = ["UnvailError", "ConfigError"]


class UnvailError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(UnvailError, ValueError):
    """A scenario parameter is invalid; the message names it, its value and what is allowed."""
