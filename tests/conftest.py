"""Shared pytest fixtures: the shipped CANDIDE-3 model and the shared data directory."""

from __future__ import annotations

from pathlib import Path

import pytest

from candidefit.model import CandideModel, load_model

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = REPO_ROOT.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` beside the repository (model, landmark map, images); read it in place."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"shared data directory {SHARED_DIR} not found")
    return SHARED_DIR


@pytest.fixture(scope="session")
def model_path(shared_dir: Path) -> Path:
    """The shipped ``candide3.wfm``."""
    return shared_dir / "candide3" / "candide3.wfm"


@pytest.fixture(scope="session")
def model(model_path: Path) -> CandideModel:
    """The shipped CANDIDE-3 model (read once per test session)."""
    return load_model(model_path)
