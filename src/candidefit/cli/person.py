"""``candidefit fit IMAGE... --same-person``: the picked face of every photo is one person, fitted
with one shared shape (issue 23, :meth:`candidefit.fit.fitter.Fitter.fit_person`)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

from candidefit.cli.common import printable, warning_line
from candidefit.errors import InputError

__all__ = ["check_same_person", "shared_shape"]


def check_same_person(all_faces: bool, landmarks: Path | None) -> None:
    """Refuse what ``--same-person`` cannot use: several faces per photo, given landmarks.

    >>> check_same_person(False, None)
    >>> check_same_person(True, None)
    Traceback (most recent call last):
    ...
    candidefit.errors.InputError: --same-person fits one face per photo (the picked one), not --all-faces
    """
    if all_faces:
        raise InputError("--same-person fits one face per photo (the picked one), not --all-faces")
    if landmarks is not None:
        raise InputError("--same-person needs photos (IMAGE...), not --landmarks")


def shared_shape(photos: list[Path], detector, fit_kw: dict) -> dict | None:
    """The shape fitted jointly from the picked face of each photo (``fit_kw``: the keywords of
    :func:`candidefit.photo.pipeline.fit_image`), as ``{"shape", "shape_se", "photos", "used",
    "left_out"}``; a photo without a face, or whose face is left out, gets one warning line.
    None when no photo has a face (each photo's own error is reported when it is fitted)."""
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.person import PersonView
    from candidefit.photo.pipeline import fit_image

    views = []
    for path in photos:
        try:
            res = fit_image(path, detector, **fit_kw)
        except Exception:  # noqa: BLE001 - reported against the photo when it is fitted
            res = None
        if res is None or not res.faces:
            warning_line(printable(f"{path}: no face to share the shape with"))
            continue
        face = res.faces[0]
        views.append(PersonView(face.landmarks, res.image_size, face.scheme, str(path)))
    if not views:
        return None
    fitter = Fitter(fit_kw["model"], views[0].scheme, fit_kw["options"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        person = fitter.fit_person(views)
    for w in caught:
        warning_line(printable(str(w.message)))
    se = [float(x) if math.isfinite(x) else None for x in person.shape_se]  # NaN: a unit no photo estimates
    return {"shape": person.shape.tolist(), "shape_se": se, "photos": len(photos), "used": list(person.used),
            "left_out": person.left_out}
