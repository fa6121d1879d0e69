"""Defects a seventh new-user trial (a data scientist reading the outputs in pandas) found: each
test failed before its fix."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


def test_batch_read_gives_one_dtype_whether_or_not_a_row_failed(in_process, shared_dir, model, tmp_path):
    """A batch with a failed input: ``converged`` is pandas' nullable boolean (it was object True/None,
    so ``df[df.converged]`` raised), ``e_flip`` Int32 (it was float), and a video frame's ``time_s``
    is rounded to 1 µs as the track table's (it was full precision: a merge on it matched few frames)."""
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit import batch
    from candidefit.batch.work import BatchConfig
    from videos import write_video

    folder = tmp_path / "annotated"
    folder.mkdir()
    shutil.copy(shared_dir / "images" / "einstein.jpg", folder)
    pts = Path(shutil.copy(shared_dir / "images" / "einstein.pts", folder))
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    img = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))
    video = write_video([img, img], tmp_path / "clip.avi", fps=30)
    out = tmp_path / "out"
    batch.run([pts, broken, video], out, BatchConfig(), model=model, hooks=batch.BatchHooks(warn=lambda _m: None))
    df = batch.read(out)
    assert (str(df.converged.dtype), str(df.e_flip.dtype), str(df.face.dtype)) == ("boolean", "Int32", "Int32")
    assert len(df[df.converged]) == 3 and df[~df.converged.fillna(True)].empty  # no ValueError / TypeError
    assert df.error.notna().sum() == 1 and df.converged.isna().sum() == 1
    assert df[df.source == str(video)].time_s.tolist() == [0.0, 0.033333]
