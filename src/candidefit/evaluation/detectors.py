"""The photos of a folder through both detectors: dlib (iBUG 68) and MediaPipe Face Mesh (478 points).

``candidefit evaluate --data real --detector mediapipe`` prints this comparison: for every photo
and detector, the faces found, the time per stage (face detection, landmarks, fit), the landmark
error against the photo's ``.pts`` annotation where there is one (at the iBUG-equivalent points:
the points of the two schemes paired with the same CANDIDE-3 vertex,
:func:`candidefit.fit.schemes.shared_vertex_points`), and the fit's reprojection RMSE and
``e_flip`` (DLT-S-lambda, the chosen face).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.schemes import get_scheme, ibug68, shared_vertex_points
from candidefit.model.candide import CandideModel

__all__ = ["compare_detectors", "landmark_error"]


def landmark_error(detected: np.ndarray, scheme: str, annotation: np.ndarray) -> dict[str, float]:
    """Error of detected landmarks against an iBUG-68 annotation at the iBUG-equivalent points.

    Parameters
    ----------
    detected : ndarray, shape (n_points, 2)
        The detection's landmarks in ``scheme``.
    scheme : str
        The detection's scheme (``'ibug68'``, ``'mediapipe478'``, ...).
    annotation : ndarray, shape (68, 2)
        The iBUG-68 annotation (pixels).

    Returns
    -------
    dict
        ``points`` (how many compared), ``median`` and ``mean`` distance divided by the
        annotation's outer-eye-corner distance (points 36-45).
    """
    pi, pd = shared_vertex_points(ibug68(), get_scheme(scheme))
    iod = float(np.linalg.norm(annotation[36] - annotation[45]))
    err = np.linalg.norm(np.asarray(detected)[pd] - np.asarray(annotation)[pi], axis=1) / iod
    return {"points": int(len(pi)), "median": float(np.median(err)), "mean": float(np.mean(err))}


def compare_detectors(images: Path, model: CandideModel, detectors: tuple[str, ...] = ("dlib", "mediapipe"),
                      warn=None) -> dict[str, Any]:
    """Every photo of ``images`` through each detector, with its fit (module docstring).

    Parameters
    ----------
    images : Path
        Folder of photos (``.pts`` annotations beside some).
    model : CandideModel
    detectors : tuple of str
        Names for :func:`candidefit.photo.detectors.make_detector`.
    warn : callable(str), optional
        Receives a line for a detector that is not installed (it is then left out).

    Returns
    -------
    dict
        ``rows``: one per photo and detector (``image``, ``detector``, ``scheme``, ``faces``,
        ``detection_s``, ``landmarks_s``, ``fit_s``, ``landmark_error`` or None,
        ``rmse_px``, ``e_flip``); ``detectors``: the names used.
    """
    from candidefit.evaluation.protocol import folder_photos
    from candidefit.io.landmarks import read_landmarks
    from candidefit.photo.detectors import detector_scheme, make_detector
    from candidefit.photo.imaging import read_image
    from candidefit.photo.pipeline import fit_image

    made = {}
    for name in detectors:
        try:
            made[name] = make_detector(name)
        except InputError as exc:
            if warn is not None:
                warn(f"detector {name} left out: {exc}")
    photos = folder_photos(Path(images), warn if warn is not None else (lambda msg: None))
    if not photos:
        raise InputError("no photo in the folder", images)
    rows = []
    for path in photos:  # a few photos
        img = read_image(path)
        pts = path.with_suffix(".pts")
        ann = read_landmarks(pts, n_points=68) if pts.is_file() else None
        for name, det in made.items():
            t = time.perf_counter()
            res = fit_image(img, det, model=model)
            total = time.perf_counter() - t
            row: dict[str, Any] = {"image": path.name, "detector": name, "scheme": detector_scheme(name),
                                   "faces": res.n_detected, "landmark_error": None, "rmse_px": None,
                                   "e_flip": None, "total_s": total}
            row.update({f"{k}_s": res.timing.get(k) for k in ("detection", "landmarks", "fit")})
            if res.faces:
                face = res.faces[0]
                row.update(rmse_px=face.result.diagnostics.reprojection_rmse_px, e_flip=face.result.diagnostics.e_flip)
                if ann is not None:
                    row["landmark_error"] = landmark_error(face.landmarks, face.scheme, ann)
            rows.append(row)
    return {"images": str(images), "detectors": list(made), "rows": rows}
