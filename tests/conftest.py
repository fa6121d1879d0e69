"""Shared pytest fixtures: the shipped CANDIDE-3 model and the shared data directory."""

from __future__ import annotations

from pathlib import Path

import pytest

from candidefit.model.candide import CandideModel
from candidefit.model.lookup import load_model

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


@pytest.fixture(scope="module")
def fast_detector():
    """One dlib detector (``upsample=0``), built once and returned by every ``DlibDetector(...)``
    call while the module's tests run, so that forked command runs (``forked_cli``) skip the
    few seconds of loading dlib's models."""
    pytest.importorskip("dlib")
    pytest.importorskip("cv2")
    import candidefit.photo.detect as detect

    det = detect.DlibDetector(upsample=0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(detect, "DlibDetector", lambda *a, **k: det)
        yield det
