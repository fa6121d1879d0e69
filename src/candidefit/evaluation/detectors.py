"""The photos of a folder through dlib (iBUG 68) and MediaPipe Face Mesh (478 points), as
``candidefit evaluate real --detector mediapipe`` prints it: faces found, time per stage,
the landmark error against the ``.pts`` annotation at the iBUG-equivalent points
(:func:`~candidefit.fit.schemes.shared_vertex_points`), and the DLT-S-lambda fit's RMSE and ``e_flip``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.evaluation.protocol import folder_photos, provenance
from candidefit.fit.schemes import LandmarkScheme, get_scheme, ibug68, shared_vertex_points
from candidefit.io.landmarks import read_landmarks
from candidefit.model.candide import CandideModel

__all__ = ["compare_detectors", "landmark_error", "installed_detectors"]


def installed_detectors(names, warn, left_out: str = "detector {} left out") -> dict:
    """The detectors of ``names`` that can be made, by name; ``warn``: ``"{left_out}: why"`` per other one."""
    from candidefit.photo.detectors import make_detector

    made = {}
    for name in names:
        try:
            made[name] = make_detector(name)
        except InputError as exc:
            warn(f"{left_out.format(name)}: {exc.message}")
    return made


def landmark_error(detected: np.ndarray, scheme: str | LandmarkScheme, annotation: np.ndarray) -> dict[str, float]:
    """``points`` (how many compared), ``median`` and ``mean`` distance of ``detected`` (in
    ``scheme``) to the iBUG-68 ``annotation`` at the iBUG-equivalent points, divided by the
    annotation's outer-eye-corner distance."""
    pi, pd = shared_vertex_points(ibug68(), get_scheme(scheme))
    iod = float(np.linalg.norm(annotation[36] - annotation[45]))
    err = np.linalg.norm(np.asarray(detected)[pd] - np.asarray(annotation)[pi], axis=1) / iod
    return {"points": int(len(pi)), "median": float(np.median(err)), "mean": float(np.mean(err))}


def compare_detectors(images: Path, model: CandideModel, detectors: tuple[str, ...] = ("dlib", "mediapipe"),
                      warn=None) -> dict[str, Any]:
    """Every photo of ``images`` through each of ``detectors`` (one not installed: left out, with a
    line to ``warn``), with its fit: ``rows`` (``image``, ``detector``, ``scheme``, ``faces``,
    ``detection_s``, ``landmarks_s``, ``fit_s``, ``landmark_error`` or None, ``rmse_px``,
    ``e_flip``) and ``detectors``."""
    from candidefit.photo.detectors import detector_scheme
    from candidefit.photo.imaging import read_image
    from candidefit.photo.pipeline import fit_image

    warn = warn if warn is not None else (lambda msg: None)
    made = installed_detectors(detectors, warn)
    photos = folder_photos(Path(images), warn)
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
    return {**provenance(model), "images": str(images), "detectors": list(made), "rows": rows}
