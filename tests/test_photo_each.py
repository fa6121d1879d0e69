"""candidefit.photo.each.fit_each: one outcome per input (the fit, ``then``'s value or the error),
the others going on; an interruption is not caught."""

from __future__ import annotations

import pytest

pytest.importorskip("cv2", reason="fit_each reads photos: OpenCV ('detect' extra)")

from candidefit.errors import InputError  # noqa: E402
from candidefit.photo.each import fit_each  # noqa: E402
from candidefit.photo.pipeline import ImageFit  # noqa: E402


def test_each_input_gives_its_fit_or_its_error(shared_dir, model, tmp_path):
    photo, pts = shared_dir / "images" / "einstein.jpg", shared_dir / "images" / "einstein.pts"
    missing = tmp_path / "missing.jpg"
    out = list(fit_each([photo, missing, photo], landmarks=pts, model=model, method="A6-WP"))
    assert [p for p, _ in out] == [photo, missing, photo]
    assert isinstance(out[0][1], ImageFit) and len(out[0][1].faces) == 1 and out[0][1].faces[0].result.finite
    assert isinstance(out[1][1], InputError) and str(out[1][1]) == f"{missing}: image file not found"
    assert out[2][1].faces[0].result.diagnostics.reprojection_rmse_px == \
        out[0][1].faces[0].result.diagnostics.reprojection_rmse_px


def test_then_runs_on_each_fit_and_its_errors_are_the_inputs(shared_dir, model):
    photo, pts = shared_dir / "images" / "einstein.jpg", shared_dir / "images" / "einstein.pts"
    seen = []

    def then(k, fit):
        seen.append(k)
        if k == 1:
            raise InputError("cannot write", "out.json")
        return len(fit.faces)

    out = [o for _, o in fit_each([photo, photo, photo], then=then, landmarks=pts, model=model, method="A6-WP")]
    assert seen == [0, 1, 2] and out[0] == out[2] == 1 and str(out[1]) == "out.json: cannot write"


def test_an_interruption_is_not_an_outcome(shared_dir, model):
    def then(k, fit):
        raise KeyboardInterrupt

    photo, pts = shared_dir / "images" / "einstein.jpg", shared_dir / "images" / "einstein.pts"
    with pytest.raises(KeyboardInterrupt):
        list(fit_each([photo, photo], then=then, landmarks=pts, model=model, method="A6-WP"))
