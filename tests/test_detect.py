"""Tests of candidefit.photo.detect on the real photos in ../shared/images (dlib backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dlib")
cv2 = pytest.importorskip("cv2")

from candidefit.errors import InputError  # noqa: E402
from candidefit.io.landmarks import inter_ocular_distance, read_landmarks  # noqa: E402
from candidefit.photo import detect  # noqa: E402
from candidefit.photo.detect import (  # noqa: E402
    BoxLandmarker,
    Detection,
    DlibDetector,
    LandmarkDetector,
    box_iou,
    select_by_overlap,
)
from protocols import protocol_mismatches  # noqa: E402


def read_pts(path: Path) -> np.ndarray:
    """The 68 annotated points of an iBUG .pts file."""
    return read_landmarks(path, n_points=68)


@pytest.fixture(scope="module")
def detector() -> DlibDetector:
    return DlibDetector()


@pytest.fixture(scope="module")
def images(shared_dir):
    folder = shared_dir / "images"
    names = ("einstein.jpg", "image_0010.png", "obama.jpg", "biden.jpg")
    return {name: cv2.imread(str(folder / name)) for name in names}


@pytest.fixture(scope="module")
def detections(detector, images):
    """Default detections of every shared photo, computed once (about 0.5-1.1 s per photo)."""
    return {name: detector.detect(img) for name, img in images.items()}


def test_detector_satisfies_protocol(detector):
    """The detector's methods have the protocols' parameters (isinstance against a
    runtime-checkable protocol looks for the names only)."""
    assert protocol_mismatches(detector, LandmarkDetector) == []
    assert protocol_mismatches(detector, BoxLandmarker) == []


# Mean landmark error of dlib vs the iBUG annotation, in units of the inter-ocular distance
# (outer eye corners 36-45), measured: einstein.jpg 0.074, image_0010.png 0.028.
@pytest.mark.slow
@pytest.mark.parametrize("name, bound", [("einstein.jpg", 0.10), ("image_0010.png", 0.05)])
def test_landmarks_match_annotation(shared_dir, detections, name, bound):
    ref = read_pts(shared_dir / "images" / (Path(name).stem + ".pts"))
    det = select_by_overlap(detections[name], ref)
    assert det is not None and det.scheme == "ibug68" and det.landmarks.shape == (68, 2)
    iod = inter_ocular_distance(ref)
    err = np.linalg.norm(det.landmarks - ref, axis=1) / iod
    assert err.mean() < bound
    assert np.median(err) < bound


def test_einstein_default_finds_both_faces_and_largest_is_the_annotated_one(shared_dir, detections):
    """The HOG scan at upsampling 1 alone finds only the small second face; 'auto' finds both."""
    dets = detections["einstein.jpg"]
    ref = read_pts(shared_dir / "images" / "einstein.pts")
    assert len(dets) == 2
    annotated = select_by_overlap(dets, ref)
    assert max(dets, key=lambda d: d.area) is annotated
    assert dets[0] is annotated  # list is largest first
    assert box_iou(np.array(annotated.box), detect.landmarks_box(ref))[0, 0] > 0.5
    other = dets[1]
    assert box_iou(np.array(other.box), np.array(annotated.box))[0, 0] == 0.0
    assert other.area < annotated.area / 2


@pytest.mark.parametrize("name", ["obama.jpg", "biden.jpg"])
def test_one_face_each(detections, images, name):
    dets = detections[name]
    assert len(dets) == 1
    d = dets[0]
    h, w = images[name].shape[:2]
    assert d.confidence > 0
    assert 0 <= d.box[0] < d.box[2] <= w and 0 <= d.box[1] < d.box[3] <= h
    # landmarks sit in the face box (allowing for the chin below it)
    x0, y0, x1, y1 = d.box
    pad = 0.25 * (x1 - x0)
    assert np.all((d.landmarks[:, 0] > x0 - pad) & (d.landmarks[:, 0] < x1 + pad))
    assert np.all((d.landmarks[:, 1] > y0 - pad) & (d.landmarks[:, 1] < y1 + pad))
    # anatomy: eyes above the nose tip, above the mouth; the face's right eye (36) on the image left
    assert d.landmarks[36, 0] < d.landmarks[45, 0]
    assert d.landmarks[[36, 45], 1].max() < d.landmarks[30, 1] < d.landmarks[[51, 57], 1].min()


@pytest.mark.parametrize("kind", ["uniform", "noise"])
def test_no_face(detector, kind):
    rng = np.random.default_rng(3)
    img = (np.full((240, 320, 3), 128, np.uint8) if kind == "uniform"
           else rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))
    assert detector.detect(img) == []


@pytest.mark.slow
def test_explicit_upsample_and_grey(images):
    img = images["obama.jpg"]
    single = DlibDetector(upsample=0).detect(img)
    assert len(single) == 1
    grey = DlibDetector(upsample=0).detect(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert len(grey) == 1 and box_iou(np.array(grey[0].box), np.array(single[0].box))[0, 0] > 0.8


@pytest.mark.slow
def test_einstein_upsample_one_alone_misses_the_annotated_face(shared_dir, images):
    """Documents why 'auto' merges scans: dlib at upsampling 1 only finds the small face."""
    ref = read_pts(shared_dir / "images" / "einstein.pts")
    dets = DlibDetector(upsample=1).detect(images["einstein.jpg"])
    assert select_by_overlap(dets, ref) is None


def test_cnn_detector_small_image(images):
    small = cv2.resize(images["obama.jpg"], (228, 284), interpolation=cv2.INTER_AREA)  # ~0.4 s for the CNN
    dets = DlibDetector(cnn=True, upsample=0).detect(small)
    assert len(dets) == 1
    assert dets[0].landmarks.shape == (68, 2) and dets[0].confidence > 0


_TINY_SCANS = """
import gc, sys
import numpy as np, cv2
from candidefit.photo.detect import DlibDetector
img = cv2.resize(cv2.imread(sys.argv[1]), (228, 284), interpolation=cv2.INTER_AREA)
found = []
for _ in range(4):
    for shape in ((5, 5, 3), (9, 9, 3), (200, 9, 3), (1, 1, 3)):
        for d in (DlibDetector(), DlibDetector(cnn=True), DlibDetector(cnn=True, upsample=(0, 1)),
                  DlibDetector(cnn=True, detect_scale=0.25)):
            assert d.detect(np.zeros(shape, np.uint8)) == []
    gc.collect()
    found.append(len(DlibDetector(cnn=True, upsample=0).detect(img)))
print(found)
"""


def test_tiny_images_leave_the_cnn_detector_working(shared_dir):
    """dlib's CNN on an image smaller than its filters (5x5, 9x9, 200x9) broke the process's heap: the
    next scans found no face and the process aborted later; such scans are skipped (no face)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _TINY_SCANS, str(shared_dir / "images" / "obama.jpg")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[1, 1, 1, 1]"


def test_bad_options_and_images():
    with pytest.raises(InputError, match="upsample"):
        DlibDetector(upsample=-1)
    with pytest.raises(InputError, match="upsample"):
        DlibDetector(upsample=1.5)
    det = DlibDetector(upsample=0)
    with pytest.raises(InputError):
        det.detect(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(InputError):
        det.detect(np.zeros((10, 10, 2), np.uint8))


def test_missing_models_package_message(monkeypatch):
    monkeypatch.setattr(detect.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(InputError, match=r"pip install 'candidefit\[detect\]'"):
        DlibDetector()


# --------------------------------------------------------------------------- pure helpers


def _det(box, conf=1.0):
    return Detection(box=box, landmarks=np.zeros((68, 2)), confidence=conf)


def test_detection_holds_floats_and_its_own_landmarks():
    lm = np.arange(136, dtype=float).reshape(68, 2)
    d = Detection(box=(1, 2, 30, 40), landmarks=lm, confidence=0.5)
    assert d.box == (1.0, 2.0, 30.0, 40.0) and d.scheme == "ibug68" and d.confidence == 0.5
    assert all(type(v) is float for v in d.box) and np.array_equal(d.landmarks, lm)
    assert not d.landmarks.flags.writeable
    lm[0, 0] = 99  # the detection holds its own copy
    assert d.landmarks[0, 0] == 0
    with pytest.raises(InputError):
        Detection(box=(0, 0, 1, 1), landmarks=np.zeros((5, 2)))
    with pytest.raises(InputError):
        Detection(box=(5, 0, 1, 1), landmarks=np.zeros((68, 2)))


def test_area_and_overlap_selection():
    a, b, c = _det((0, 0, 10, 10)), _det((100, 100, 150, 150)), _det((20, 0, 40, 20))
    assert (a.area, b.area, c.area) == (100.0, 2500.0, 400.0)
    ref = np.array([[22.0, 2.0], [38.0, 18.0], [30.0, 10.0]])
    assert select_by_overlap([a, b, c], ref) is c
    assert select_by_overlap([a, b], ref) is None  # no overlap at all
    assert select_by_overlap([], ref) is None


def test_box_iou_values():
    iou = box_iou(np.array([[0, 0, 10, 10], [0, 0, 0, 0]]), np.array([[5, 0, 15, 10], [0, 0, 10, 10]]))
    assert np.allclose(iou, [[50 / 150, 1.0], [0.0, 0.0]])


def test_nms_keeps_best_of_overlapping():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], dtype=float)
    keep = detect._nms(boxes, np.array([0.5, 0.9, 0.1]), 0.3)
    assert keep.tolist() == [1, 2]
