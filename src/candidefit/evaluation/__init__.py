"""candidefit.evaluation.protocol."""
