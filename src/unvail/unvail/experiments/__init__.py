"""Experiments: running scenarios (``runner``), recording expert data sets (``record``),
closed-loop evaluation (``evaluate``), the DAgger collector (``collector``) and the whole
pipeline (``pipeline``); scenario files in ``scenarios``."""
