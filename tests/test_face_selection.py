"""Face selection by evidence: the detector's score and the box size (candidefit.photo.detect.select_faces,
``--min-score``), on synthetic detections, the shared photos and a composed decoy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from candidefit.errors import InputError
from candidefit.io.landmarks import read_landmarks
from candidefit.photo.detect import (
    MIN_SCORE_DEFAULT,
    SCORE_MARGIN,
    Detection,
    box_iou,
    landmarks_box,
    select_faces,
)
from candidefit.photo.pipeline import FaceSearch, fit_image


def _det(x0: float, size: float, score: float) -> Detection:
    lm = np.column_stack([np.linspace(x0, x0 + size, 68), np.linspace(0, size, 68)])
    return Detection((x0, 0.0, x0 + size, size), lm, "ibug68", score)


def test_min_score_drops_weak_detections_also_for_all_faces():
    seat, face = _det(0, 300, 0.02), _det(400, 100, 1.5)
    assert select_faces([seat, face]) == [face]
    assert select_faces([seat, face], all_faces=True) == [face]
    assert select_faces([seat]) == []
    assert select_faces([seat], min_score=0.0) == [seat]
    assert select_faces([]) == []
    with pytest.raises(InputError, match="^min_score must be a finite number, got nan$") as exc:
        select_faces([face], min_score=float("nan"))
    assert exc.value.param == "min_score"


def test_a_detection_without_a_score_counts_as_min_score():
    """MediaPipe's mesh where its full-range detector sees no face scores NaN: kept, ranked as min_score."""
    unscored, weak, strong = _det(0, 300, float("nan")), _det(400, 100, 0.02), _det(600, 80, 1.5)
    assert select_faces([unscored, weak]) == [unscored]
    assert select_faces([unscored, strong]) == [strong]  # 0.05 is more than SCORE_MARGIN below 1.5
    assert select_faces([unscored, _det(600, 80, 0.9)]) == [unscored]  # within the margin: the larger box
    assert select_faces([unscored], min_score=0.8) == [unscored]


def test_score_overrules_size_only_for_much_weaker_evidence():
    # the audit's emblem: a larger box scoring 0.12 beside a face scoring 1.53
    emblem, face = _det(0, 250, 0.12), _det(300, 120, 1.53)
    assert emblem.area > face.area  # the old rule (the largest box) picked the emblem
    assert select_faces([emblem, face]) == [face]
    assert select_faces([emblem, face], all_faces=True) == [face, emblem]  # the pick first
    # einstein.jpg: the tilted main face (87 px, 0.072) beside a seated man (53 px, 0.934)
    main, seated = _det(362, 87, 0.072), _det(135, 53, 0.934)
    assert select_faces([seated, main]) == [main]
    assert 0.934 - 0.072 < SCORE_MARGIN < 1.53 - 0.12
    # three faces of similar evidence: the largest first, then by size
    a, b, c = _det(0, 50, 1.0), _det(100, 80, 1.2), _det(200, 60, 0.9)
    assert select_faces([a, b, c], all_faces=True) == [b, c, a]


# --------------------------------------------------------------------------- with dlib

#: Faces in each shared photo (einstein.jpg: Einstein at the lectern and a seated man).
REAL_FACES = {"einstein.jpg": 2, "image_0010.png": 1, "obama.jpg": 1, "biden.jpg": 1}


@pytest.fixture(scope="module")
def detector():
    pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from candidefit.photo.detect import DlibDetector

    return DlibDetector()


@pytest.mark.slow
def test_every_real_face_is_found_with_the_default_threshold(shared_dir, detector, model):
    import cv2

    for name, n in REAL_FACES.items():
        img = cv2.imread(str(shared_dir / "images" / name))
        dets = detector.detect(img)
        assert len(dets) == n, name
        assert all(d.confidence >= MIN_SCORE_DEFAULT for d in dets), [d.confidence for d in dets]
        assert len(select_faces(dets, all_faces=True)) == n
        pick = select_faces(dets)[0]
        pts = shared_dir / "images" / name.replace(".jpg", ".pts").replace(".png", ".pts")
        if pts.is_file():  # the default pick is the annotated face
            ref = landmarks_box(read_landmarks(pts))
            assert box_iou(np.array([pick.box]), ref)[0, 0] > 0.5, name


def compose_decoy(shared_dir) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A grey 720x420 image: image_0010's face (150 px) on the right, and on the left a copy of
    obama.jpg's head enlarged to 300 px, blurred (σ = 14 px) and at half contrast -- face-like
    enough for dlib to detect (score ~0.2, box ~220 px), far weaker than the face (~2.2).
    Returns the image and the real face's region."""
    cv2 = pytest.importorskip("cv2")
    canvas = np.full((420, 720, 3), 128, np.uint8)
    real = cv2.imread(str(shared_dir / "images" / "image_0010.png"))[120:560, 520:930]
    canvas[130:291, 540:690] = cv2.resize(real, (150, 161), interpolation=cv2.INTER_AREA)
    head = cv2.imread(str(shared_dir / "images" / "obama.jpg"))[100:460, 330:670]
    head = cv2.resize(head, (300, round(300 * head.shape[0] / head.shape[1])), interpolation=cv2.INTER_AREA)
    head = cv2.GaussianBlur(head, (0, 0), 14)
    head = np.clip(128 + 0.5 * (head.astype(float) - 128), 0, 255).astype(np.uint8)
    canvas[5:5 + head.shape[0], 20:20 + head.shape[1]] = head
    return canvas, (540.0, 130.0, 690.0, 291.0)


@pytest.mark.slow
def test_default_pick_is_the_real_face_not_the_larger_decoy(shared_dir, detector, model):
    img, real_region = compose_decoy(shared_dir)
    dets = detector.detect(img)
    assert len(dets) == 2
    decoy = max(dets, key=lambda d: d.area)
    face = next(d for d in dets if d is not decoy)
    assert box_iou(np.array([face.box]), np.array(real_region))[0, 0] > 0.3
    assert decoy.area > 2 * face.area  # the decoy's box is larger ...
    assert MIN_SCORE_DEFAULT <= decoy.confidence < face.confidence - SCORE_MARGIN  # ... its evidence weak
    fit = fit_image(img, detector, model=model)
    assert fit.n_detected == 2 and len(fit.faces) == 1
    assert fit.faces[0].box == face.box and fit.faces[0].confidence == pytest.approx(face.confidence)
    both = fit_image(img, detector, model=model, search=FaceSearch(all_faces=True))
    assert [f.box for f in both.faces] == [face.box, decoy.box]
    # a threshold above the decoy's score drops it from --all-faces too
    strict = fit_image(img, detector, model=model, search=FaceSearch(all_faces=True, min_score=decoy.confidence + 0.01))
    assert [f.box for f in strict.faces] == [face.box]


@pytest.mark.slow
def test_cli_fit_prints_and_stores_the_detector_score(shared_dir, tmp_path):
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("dlib")
    from typer.testing import CliRunner

    from candidefit.cli.app import app
    img, _ = compose_decoy(shared_dir)
    path = tmp_path / "decoy.png"
    cv2.imwrite(str(path), img)
    r = CliRunner().invoke(app, ["fit", str(path), "-o", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    line = next(s for s in r.stdout.splitlines() if s.strip().startswith("face 0:"))
    score = float(line.split("score ")[1].split()[0])
    assert score > 2 * SCORE_MARGIN
    doc = json.loads((tmp_path / "out" / "decoy.json").read_text())
    assert doc["n_detected"] == 2 and len(doc["faces"]) == 1
    assert doc["faces"][0]["confidence"] == pytest.approx(score, abs=0.005)
    # nothing reaches the threshold: exit 2 with one line naming the file and the count
    r = CliRunner().invoke(app, ["fit", str(path), "-o", str(tmp_path / "out"), "--min-score", "5"])
    assert r.exit_code == 2
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("candidefit: error:")]
    assert len(errors) == 1 and "decoy.png" in errors[0] and "2 below it" in errors[0]
