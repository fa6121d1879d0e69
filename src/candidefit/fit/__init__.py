"""candidefit.fit."""
