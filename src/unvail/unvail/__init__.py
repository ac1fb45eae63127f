"""UnVAIL command line, in-process runner, recorder node, bags, data sets, evaluation, report."""
