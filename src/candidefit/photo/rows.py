"""The rows of the per-frame track table (:func:`frame_row`, columns :func:`table_columns`), with
the pose and fit columns the batch dataset shares (:func:`result_columns`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from candidefit.fit.prior import e_flip, e_flipw
from candidefit.io.tables import long_columns
from candidefit.model.candide import CandideModel

if TYPE_CHECKING:
    from candidefit.photo.pipeline import FaceFit

__all__ = ["frame_row", "result_columns", "RESULT_COLUMNS", "POSE_SE_COLUMNS", "table_columns", "se_columns",
           "warning_codes", "frame_warnings"]


def table_columns(model: CandideModel) -> list[str]:
    """Column names of the per-frame table, in order (:func:`candidefit.io.tables.long_columns`,
    then :data:`POSE_SE_COLUMNS` and :func:`se_columns`, then ``warnings``: :func:`warning_codes`)."""
    return long_columns(model) + list(POSE_SE_COLUMNS) + se_columns(model) + ["warnings"]


def warning_codes(result) -> str:
    """The codes of a result's sanity-check warnings, each once, joined by ``"; "`` as the batch
    dataset's ``warnings`` column has them (``""``: none; :mod:`candidefit.fit.checks`)."""
    return "; ".join(dict.fromkeys(w.code for w in result.warnings))


def frame_warnings(rows) -> dict[str, list[int]]:
    """The frames of per-frame ``rows`` (:func:`frame_row`) by warning code, the codes sorted.

    >>> frame_warnings([{"frame": 0, "warnings": ""}, {"frame": 1, "warnings": "mesh_folded; pose_unreliable"},
    ...                 {"frame": 2, "warnings": "pose_unreliable"}])
    {'mesh_folded': [1], 'pose_unreliable': [1, 2]}
    """
    by_code: dict[str, list[int]] = {}
    for r in rows:
        for code in filter(None, (r.get("warnings") or "").split("; ")):
            by_code.setdefault(code, []).append(int(r["frame"]))
    return dict(sorted(by_code.items()))


def se_columns(model: CandideModel) -> list[str]:
    """The standard-error columns of the units, ``<short id>_se`` (``SU0_se``, ``AUV11_se``, ...;
    :attr:`candidefit.fit.result.FitParameters.standard_errors`), in file order.

    >>> from candidefit.model.lookup import load_model
    >>> se_columns(load_model())[:2], se_columns(load_model())[14]
    (['SU0_se', 'SU1_se'], 'AUV0_se')
    """
    return [f"{i}_se" for i in tuple(model.shape_unit_ids) + tuple(model.animation_unit_ids)]


#: The columns of :func:`result_columns`, in table order.
RESULT_COLUMNS = ("yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", "scale_or_focal", "e_flip", "e_flipw",
                  "reprojection_rmse_px")
#: The head pose's standard-error columns (degrees; :attr:`candidefit.fit.camera_step.FitPose.standard_errors`).
POSE_SE_COLUMNS = ("yaw_deg_se", "pitch_deg_se", "roll_deg_se")


def result_columns(result, model: CandideModel | None = None) -> dict[str, Any]:
    """The head-pose and fit columns of one result (:data:`RESULT_COLUMNS`; degrees about the model's
    axes, the pose camera's translation; NaN without a head pose) and the pose's standard errors
    (:data:`POSE_SE_COLUMNS`), with ``model`` also its units' (:func:`se_columns`; NaN: not
    estimated or not known).
    """
    se = {}
    if model is not None:
        values = result.parameters.se if result.parameters.se is not None else [math.nan] * len(se_columns(model))
        se = {c: float(v) for c, v in zip(se_columns(model), values, strict=True)}
    pose = result.pose.to_dict() if result.pose is not None else {}
    t = [float(v) for v in np.asarray(pose.get("translation", [np.nan] * 3), dtype=float).ravel()]
    pose_se = pose.get("standard_errors") or {}
    return {"yaw_deg": _nan_float(pose.get("yaw")), "pitch_deg": _nan_float(pose.get("pitch")),
            "roll_deg": _nan_float(pose.get("roll")), "tx": t[0], "ty": t[1], "tz": t[2],
            "scale_or_focal": _nan_float(pose.get("scale", pose.get("focal_length"))),
            "e_flip": int(result.diagnostics.e_flip), "e_flipw": float(result.diagnostics.e_flipw),
            "reprojection_rmse_px": float(result.diagnostics.reprojection_rmse_px),
            **{c: _nan_float(pose_se.get(c.split("_")[0])) for c in POSE_SE_COLUMNS}, **se}


def _nan_float(value) -> float:
    return math.nan if value is None else float(value)


def frame_row(model: CandideModel, frame: int, time_s: float, face: FaceFit | None, animation: np.ndarray | None = None,
              shape_fixed: bool = False, warm_start: bool = False, detected: bool = True) -> dict[str, Any]:
    """One row of the per-frame table (NaN without a face); ``animation`` overrides the result's
    actions (smoothed: ``e_flip`` is then the smoothed mesh's); ``shape_fixed``: the fit held the
    shared shape; ``warm_start``: the warm-started fit was kept (both False without a face: no fit);
    ``detected``: the frame was scanned by the face detector.

    >>> from candidefit.model.lookup import load_model
    >>> row = frame_row(load_model(), 4, 0.4, None, shape_fixed=True, warm_start=True)
    >>> row["face_found"], row["shape_fixed"], row["warm_start"], row["detected"], row["e_flip"]
    (False, False, False, True, None)
    """
    fitted = face is not None
    row: dict[str, Any] = dict.fromkeys(table_columns(model), float("nan"))
    row.update(frame=int(frame), time_s=round(float(time_s), 6), face_found=fitted,
               shape_fixed=fitted and bool(shape_fixed), warm_start=fitted and bool(warm_start),
               detected=bool(detected),
               warnings="" if face is None else warning_codes(face.result))
    if face is None:
        row["e_flip"] = None
        return row
    r = face.result
    row.update(box_x0=face.box[0], box_y0=face.box[1], box_x1=face.box[2], box_y1=face.box[3],
               confidence=np.nan if face.confidence is None else face.confidence, **result_columns(r, model))
    s = r.parameters.s
    a = r.parameters.a if animation is None else animation
    if animation is not None:  # the folds of the mesh the row describes (smoothed actions)
        v = model.deform(s, a)
        row.update(e_flip=int(e_flip(v, model.vertices, model.triangles)),
                   e_flipw=float(e_flipw(v, model.vertices, model.triangles)))
    row.update({f"shape:{n}": float(v) for n, v in zip(model.shape_unit_names, s, strict=True)})
    row.update({f"animation:{n}": float(v) for n, v in zip(model.animation_unit_names, a, strict=True)})
    return row
