"""Exception types of candidefit.

Every problem with what a user gave us (a model file, a landmark file, an option, an image)
is raised as :class:`InputError`, which names the file and, where known, the line. The command
line prints it as one line (``candidefit: error: FILE:LINE: message``) and exits non-zero.

An error about an argument of a library function (``fit_landmarks(..., lambda_t=-1)``) names the
argument in :attr:`InputError.param` and as the first word of its message; a front end that calls
the argument something else (the command line's ``--lambda``) shows :meth:`InputError.named`.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["CandidefitError", "InputError", "FitError", "whole_number"]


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
        message starts with it where it names it.

    >>> str(InputError("bad header", "face.pts", 3))
    'face.pts:3: bad header'
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None,
                 param: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.param = param
        super().__init__(str(self))

    def named(self, name: str) -> InputError:
        """The same error with its argument called ``name`` (e.g. ``--lambda`` for ``lambda_t``):
        the message's first word, when it is :attr:`param` (a message naming its argument starts
        with it); other messages are kept as they are.

        >>> err = InputError("lambda_t must be >= 0, got -1", param="lambda_t")
        >>> str(err.named("--lambda"))
        '--lambda must be >= 0, got -1'
        >>> str(InputError("images: not a directory", "/x", param="images").named("--images"))
        '/x: --images: not a directory'
        """
        p = self.param or ""
        if not p or not self.message.startswith(p) or self.message[len(p):len(p) + 1] not in ("", " ", ":"):
            return self
        return type(self)(name + self.message[len(p):], self.path, self.line, self.param)

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path + (f":{self.line}" if self.line is not None else "") + ": "
        return where + self.message

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.message, self.path, self.line, self.param))


class FitError(CandidefitError, RuntimeError):
    """A fit could not be carried out (e.g. degenerate landmark geometry)."""


def whole_number(value, param: str, least: int = 1) -> int:
    """``value`` as an int if it is a whole number >= ``least`` (a NumPy integer too, not a bool);
    else the one InputError of a bad count, naming ``param``.

    >>> whole_number(3, "faces")
    3
    >>> whole_number(0, "faces")
    Traceback (most recent call last):
    ...
    candidefit.errors.InputError: faces must be a whole number >= 1, got 0
    """
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        raise InputError(f"{param} must be a whole number >= {least}, got {value!r}", param=param)
    return int(value)
