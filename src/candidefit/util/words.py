"""Counts in words, for the lines a command prints (``1 face``, ``2 faces``)."""

from __future__ import annotations

__all__ = ["counted"]


def counted(n: int, word: str, plural: str | None = None) -> str:
    """``n`` and ``word``, the noun in the plural unless ``n`` is 1 (``plural``, default ``word + 's'``).

    >>> counted(1, "face"), counted(0, "unit"), counted(2, "more failure"), counted(3, "CPU", "CPUs")
    ('1 face', '0 units', '2 more failures', '3 CPUs')
    """
    return f"{n} {word if n == 1 else plural or word + 's'}"
