"""The package version, in one place (``pyproject.toml`` reads it from here)."""

__version__ = "0.1.0"


def versioned(d: dict) -> dict:
    """``d`` with ``candidefit_version`` first: the release that made a JSON object.

    >>> list(versioned({"faces": []}))
    ['candidefit_version', 'faces']
    """
    return {"candidefit_version": __version__, **d}
