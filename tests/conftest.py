"""Shared pytest fixtures: the shipped CANDIDE-3 model, the shared data directory and batch in this process."""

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


@pytest.fixture(scope="module")
def dask_env():
    """Skip without the batch extra (the core-only environment)."""
    for module in ("distributed", "pyarrow", "pandas", "psutil"):
        pytest.importorskip(module)


@pytest.fixture
def in_process(dask_env, monkeypatch):
    """``batch`` with its units fitted in this process instead of on a cluster (the run's own
    planning, checks, manifest and partition writing; only the Dask part replaced): the tests of
    the dataset's rules need no cluster start-up. Returns the list of units fitted."""
    import candidefit.batch.runner as runner
    from candidefit.batch.work import run_unit
    from candidefit.util.atomic import write_file

    fitted: list = []

    def run_units(job, todo, summary, done, total):
        for u in todo:
            write_file(job.out / u.key, run_unit(u, job.config, job.model))
            fitted.append(u)
            done += u.n_items
        return done

    monkeypatch.setattr(runner, "_run_units", run_units)
    return fitted
