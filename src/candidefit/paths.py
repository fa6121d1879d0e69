"""Where the shared data lies: ``../shared`` beside the repository checkout."""

from __future__ import annotations

from pathlib import Path

__all__ = ["shared_dir"]


def shared_dir() -> Path:
    """``../shared`` relative to the repository root (``src/candidefit/paths.py`` → root is
    ``parents[2]``): the model, the landmark table, the demo photos and the eos files."""
    return Path(__file__).resolve().parents[2].parent / "shared"
