"""Inputs of the viewer tests (tests/test_view.py, tests/test_browser.py) made without a face
detector: the fit of the shared ``einstein.pts`` landmarks as a ``fit -o`` result JSON, and a
track table of that face whose roll and jaw drop (AUV11) change by known steps per frame, and a
video whose frames are told apart by their tint.
Not a test module (pytest collects ``test_*.py`` only)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from candidefit.io.tables import write_table
from candidefit.model.candide import CandideModel
from candidefit.photo.pipeline import FaceFit, fit_image
from candidefit.photo.rows import frame_row, table_columns

#: ``einstein.jpg``'s size (width, height): the landmark fit's image size without reading it.
EINSTEIN_SIZE = (817, 1024)
#: The track table's roll step per frame (degrees) and jaw-drop step per frame.
ROLL_STEP_DEG = 4.0
JAW_STEP = 0.1


def einstein_face(shared: Path, model: CandideModel, with_image: bool = False) -> tuple[dict, FaceFit]:
    """The fit of ``einstein.pts`` (with the photo read when ``with_image``; needs OpenCV), as
    the ``fit -o`` JSON object and the face."""
    images = shared / "images"
    image = images / "einstein.jpg" if with_image else None
    fit = fit_image(image, landmarks=images / "einstein.pts", model=model,
                    image_size=None if with_image else EINSTEIN_SIZE)
    doc = fit.to_dict()
    if not with_image:
        doc["image"] = None
    return doc, fit.faces[0]


def write_result(shared: Path, model: CandideModel, folder: Path, with_image: bool = False) -> Path:
    """``folder/einstein.json``: a result as ``candidefit fit -o`` writes it (without the outputs)."""
    doc, _ = einstein_face(shared, model, with_image)
    path = folder / "einstein.json"
    path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return path


def track_rows(face: FaceFit, model: CandideModel, n: int = 6) -> list[dict]:
    """``n`` rows of the per-frame table of ``face``: frame ``k`` at ``k / 10`` s, its roll
    ``k * ROLL_STEP_DEG`` more than the fit's and its AUV11 ``k * JAW_STEP`` more."""
    jaw = model.animation_unit_index("AUV11")
    rows = []
    for k in range(n):
        a = np.array(face.result.parameters.a, dtype=float)
        a[jaw] += k * JAW_STEP
        row = frame_row(model, k, k / 10.0, face, animation=a)
        row["roll_deg"] += k * ROLL_STEP_DEG
        rows.append(row)
    return rows


def write_track(face: FaceFit, model: CandideModel, folder: Path, n: int = 6) -> Path:
    """``folder/clip_track.csv`` of :func:`track_rows` (long column names)."""
    path = folder / "clip_track.csv"
    write_table(track_rows(face, model, n), table_columns(model), path)
    return path


TINTS_BGR = ((0, 0, 255), (0, 255, 0), (255, 0, 0), (0, 255, 255), (255, 0, 255))


def tinted_clip(shared_dir: Path, folder: Path, n: int) -> Path:
    """``folder/clip.avi``: ``n`` frames of einstein.jpg, frame ``k`` half-blended with ``TINTS_BGR[k]``."""
    import cv2  # the tests that call this skip without OpenCV

    from videos import write_video

    photo = cv2.imread(str(shared_dir / "images" / "einstein.jpg"))[:, :816].astype(float)
    frames = [(0.5 * photo + 0.5 * np.array(TINTS_BGR[k], dtype=float)).astype(np.uint8) for k in range(n)]
    return write_video(frames, folder / "clip.avi")
