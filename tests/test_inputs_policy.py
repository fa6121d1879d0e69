"""One image-input policy for every command (:data:`candidefit.photo.imaging.IMAGE_SUFFIXES`): the
formats OpenCV reads are photos for ``fit``, ``batch`` and ``evaluate real`` alike; the files a
folder holds that are not read are named once (one line, count and examples); ``evaluate real``
keeps the detections ``fit --all-faces`` keeps (the minimum score)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from candidefit.batch.plan import plan_units
from candidefit.batch.units import PhotoChunk
from candidefit.batch.work import BatchConfig
from candidefit.evaluation.protocol import folder_photos, real_faces
from candidefit.fit.schemes import get_scheme
from candidefit.photo.imaging import IMAGE_SUFFIXES, is_image_name, read_image, skipped_files_line

cv2 = pytest.importorskip("cv2")


def _image(shape=(64, 48, 3)) -> np.ndarray:
    return (np.random.default_rng(0).random(shape) * 255).astype(np.uint8)


def test_every_image_suffix_is_a_format_opencv_reads(tmp_path):
    """One file of each ending, written by OpenCV (grey for PBM/PGM), is read by read_image."""
    for suffix in IMAGE_SUFFIXES:
        gray = suffix in (".pbm", ".pgm")
        img = _image((64, 48) if gray else (64, 48, 3))
        ok, buf = cv2.imencode(suffix, img)
        assert ok, suffix
        path = tmp_path / f"x{suffix}"
        path.write_bytes(buf.tobytes())
        assert read_image(path).shape == (64, 48, 3), suffix
    assert is_image_name("A.PPM") and is_image_name("a.jpe") and not is_image_name("a.pts")


def _ppm_folder(tmp_path) -> Path:
    folder = tmp_path / "photos"
    folder.mkdir()
    cv2.imwrite(str(folder / "face.ppm"), _image())
    (folder / "face.mat").write_text("not landmarks")  # (AFLW's, beside its photos)
    (folder / "notes.txt").write_text("x")
    (folder / ".hidden").write_text("x")
    return folder


def test_batch_plans_a_ppm_photo_and_names_the_skipped_files_once(tmp_path):
    folder = _ppm_folder(tmp_path)
    warned: list[str] = []
    one = plan_units([folder / "face.ppm"], BatchConfig(), warned.append)
    assert [type(u) for u in one] == [PhotoChunk] and one[0].files == (str(folder / "face.ppm"),)
    assert warned == []
    units = plan_units([folder], BatchConfig(), warned.append)
    assert [type(u) for u in units] == [PhotoChunk] and units[0].files == (str(folder / "face.ppm"),)
    assert warned == [f"{folder}: skipped 2 files (not a photo, video or landmark file by its "
                      "extension, or candidefit's NAME_overlay.png): face.mat, notes.txt"]


def test_batch_skips_candidefits_own_overlays_in_a_folder(tmp_path):
    """A folder where ``fit`` wrote its outputs: ``face_overlay.png`` is not fitted as a photo (no
    duplicate row), it is named in the one skipped line, as ``evaluate real`` skips it."""
    folder = _ppm_folder(tmp_path)
    cv2.imwrite(str(folder / "face_overlay.png"), _image())
    warned: list[str] = []
    units = plan_units([folder], BatchConfig(), warned.append)
    assert [u.files for u in units] == [(str(folder / "face.ppm"),)]
    assert warned == [f"{folder}: skipped 3 files (not a photo, video or landmark file by its "
                      "extension, or candidefit's NAME_overlay.png): face.mat, face_overlay.png, notes.txt"]
    assert folder_photos(folder, warned.append) == [folder / "face.ppm"]


def test_skipped_line_counts_and_shows_three_examples():
    assert skipped_files_line("d", [], "why") is None
    assert skipped_files_line("d", ["a"], "why") == "d: skipped 1 file (why): a"
    assert skipped_files_line("d", list("abcde"), "why") == "d: skipped 5 files (why): a, b, c, …"


def test_evaluate_real_reads_a_ppm_photo_and_its_pts(tmp_path, shared_dir):
    """The shared annotated photo as PPM, its .pts beside it: an ``annotated`` face; the other
    files named in one line (not candidefit's own overlay, nor README.md)."""
    folder = tmp_path / "real"
    folder.mkdir()
    img = read_image(shared_dir / "images" / "einstein.jpg")
    cv2.imwrite(str(folder / "einstein.ppm"), img)
    (folder / "einstein.pts").write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    cv2.imwrite(str(folder / "einstein_overlay.png"), _image())
    (folder / "README.md").write_text("x")  # a data folder's README: left out without a word
    (folder / "notes.txt").write_text("x")
    warned: list[str] = []
    faces = real_faces(folder, get_scheme("ibug68"), detector=None, warn=warned.append)
    assert [(f.name, f.group, f.image_size) for f in faces] == [("einstein.ppm", "annotated",
                                                                 (img.shape[1], img.shape[0]))]
    assert warned == [f"{folder}: skipped 1 file (not a photo or a photo's .pts): notes.txt"]
    assert folder_photos(folder, warned.append) == [folder / "einstein.ppm"]


class _Scored:
    """A detector that finds three boxes of the given scores in every photo."""

    def __init__(self, scores):
        self.scores = scores

    def detect(self, image):
        from candidefit.photo.detect import Detection

        out = []
        for k, s in enumerate(self.scores):
            lm = np.column_stack([np.linspace(10, 30, 68) + 40 * k, np.linspace(10, 30, 68)])
            out.append(Detection((10 + 40 * k, 10, 30 + 40 * k + k, 30 + k), lm, confidence=s))
        return out


def test_evaluate_real_keeps_only_the_detections_fit_keeps(tmp_path, shared_dir):
    """A 0.02 detection (below fit's minimum score 0.05) is no face of the ``dlib`` group."""
    folder = tmp_path / "real"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), _image())
    (folder / "a.pts").write_bytes((shared_dir / "images" / "einstein.pts").read_bytes())
    faces = real_faces(folder, get_scheme("ibug68"), detector=_Scored([0.02, 0.12, 1.5]), warn=lambda m: None)
    dlib = [f for f in faces if f.group == "dlib"]
    assert len(dlib) == 2
    assert [f.name for f in dlib] == ["a.png#0", "a.png#1"]
