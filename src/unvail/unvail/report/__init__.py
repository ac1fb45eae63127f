"""Report: ``report.md`` and figures of an evaluation (``report``), and the one formatter of
tables and numbers for the terminal and the markdown (``tables``)."""
