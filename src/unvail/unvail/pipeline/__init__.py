"""The step graph of ``unvail demo`` and ``unvail reproduce``: steps and their runner
(``steps``), the settings (``config``), the plans (``pipeline_steps``, ``grid_steps``), the
learner for every load (``generalist``) and the run of it all (``pipeline``)."""
