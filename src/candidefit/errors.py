"""Exception types of candidefit.

Every problem with what a user gave us (a model file, a landmark file, an option, an image)
is raised as :class:`InputError`, which names the file and, where known, the line. The command
line prints it as one line (``candidefit: error: FILE:LINE: message``) and exits non-zero.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["CandidefitError", "InputError", "FitError"]


class CandidefitError(Exception):
    """Base class of all errors raised on purpose by candidefit."""


class InputError(CandidefitError, ValueError):
    """Bad user input: a malformed file, an impossible option, unusable landmarks.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    path : str or Path, optional
        The file the problem is in.
    line : int, optional
        1-based line number in ``path``.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path + (f":{self.line}" if self.line is not None else "") + ": "
        return where + self.message

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.message, self.path, self.line))


class FitError(CandidefitError, RuntimeError):
    """A fit could not be carried out (e.g. degenerate landmark geometry)."""
