"""candidefit.util."""
