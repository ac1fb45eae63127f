"""The project's version, in a module of its own so that any module of the package can read it
without importing the package's ``__init__`` (which imports the engine, and so everything)."""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.1.0"  # keep equal to <version> in every src/*/package.xml (tested)
