"""Sweeps: the grid's cells (``sweep_cells``), where they run (``backends``: local processes or
Ray), the tables and statistics (``sweep``, ``stats``) and the report (``sweep_report``)."""
