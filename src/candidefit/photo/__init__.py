"""candidefit.photo."""
