"""Tools for developing candidefit (not used by the library): :mod:`~candidefit.devtools.layers`
checks that every import follows the layer order. Nothing in the package imports this."""
