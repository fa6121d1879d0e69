"""candidefit.io."""
