"""The errors of bag writing and reading (one branch of ``unvail_model.errors.UnvailError``)."""

from __future__ import annotations

from unvail_model.errors import UnvailError

__all__ = ["BagError", "BagExistsError", "BagReadError", "BagContentError"]


class BagError(UnvailError):
    """A bag cannot be written or read; the message names the bag and the problem."""


class BagExistsError(BagError, FileExistsError):
    """The bag path exists already; bags are never overwritten."""


class BagReadError(BagError):
    """A bag file cannot be read: missing, truncated, corrupt, or not MCAP."""


class BagContentError(BagError):
    """A bag reads, but does not hold what a data set needs (topics, layout, scenario)."""
