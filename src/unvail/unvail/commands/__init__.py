"""Sub-commands of the ``unvail`` CLI."""
