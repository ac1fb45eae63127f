"""Running and judging scenarios: the in-process graph and the direct engine (``runner``),
expert data sets (``record``), closed-loop evaluation (``evaluate``), the DAgger collector
(``collector``) and human demonstrations (``demonstrate``)."""
