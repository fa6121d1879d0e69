"""Exception types of candidefit.

Every problem with what a user gave us (a model file, a landmark file, an option, an image)
is raised as :class:`InputError`, which names the file and, where known, the line. The command
line prints it as one line (``candidefit: error: FILE:LINE: message``) and exits non-zero.

An error about an argument of a library function (``fit_landmarks(..., lambda_t=-1)``) names the
argument in its message and in :attr:`InputError.param`; a front end that calls the argument
something else (the command line's ``--lambda``) rewrites the message with
:meth:`InputError.with_param_name`.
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
    param : str, optional
        The argument (Python name, e.g. ``lambda_t``, ``landmarks``) the problem is in; the
        message names it as written here.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None,
                 param: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.param = param
        super().__init__(str(self))

    def with_param_name(self, name: str) -> InputError:
        """The same error with the argument called ``name`` (e.g. ``--lambda`` for
        ``lambda_t``): every whole-word occurrence of :attr:`param` in the message is replaced."""
        import re

        if not self.param:
            return self
        msg = re.sub(rf"(?<![\w-]){re.escape(self.param)}(?![\w-])", lambda _m: name, self.message)
        return type(self)(msg, self.path, self.line, self.param)

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path + (f":{self.line}" if self.line is not None else "") + ": "
        return where + self.message

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.message, self.path, self.line, self.param))


class FitError(CandidefitError, RuntimeError):
    """A fit could not be carried out (e.g. degenerate landmark geometry)."""
