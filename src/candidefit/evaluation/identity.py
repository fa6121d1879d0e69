"""A shared identity across images (issue 23): synthetic people with a known shape, and the MUCT
identity transfer (``identity_transfer`` of ``candidefit evaluate muct``; docs/research/identity.md)."""

from __future__ import annotations

import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Sequence

import numpy as np

from candidefit.evaluation.consistency import intraclass_correlation
from candidefit.evaluation.muct_data import MUCT_CAMERAS, MUCT_IMAGE_SIZE, MuctFace, read_muct, select_faces
from candidefit.evaluation.synthetic import SyntheticGenerator, face_seeds
from candidefit.fit.fitter import Fitter, Fitters
from candidefit.fit.person import PersonView
from candidefit.fit.schemes import muct68
from candidefit.util.workers import map_in_workers, usable_cpus

__all__ = ["VARIANTS", "synthetic_person", "identity_transfer", "identity_tables"]

#: The held-out view's fits compared: the joint shape of the other four views, the mean of their four
#: single-image shapes, one of them (mean over the four), the model's mean shape, the view's own fit.
VARIANTS = ("joint", "mean_of_four", "one_image", "mean_shape", "free")


def synthetic_person(generator: SyntheticGenerator, seed: int, n: int = 5, units=None):
    """``(s, views)``: ``n`` views ``(landmarks, image_size)`` of one synthetic face, the shape
    ``s`` of the first face drawn from ``seed`` (only its shape units ``units``, default all, the
    others 0) with the expression, pose, camera and noise of each of ``n`` more.

    >>> from candidefit.model.lookup import load_model
    >>> from candidefit.fit.schemes import get_scheme
    >>> model = load_model(); scheme = get_scheme("ibug68", model)
    >>> s, views = synthetic_person(SyntheticGenerator(model, scheme), seed=0, n=3)
    >>> len(views), views[0][0].shape, s.shape
    (3, (68, 2), (14,))
    """
    model, scheme = generator.model, generator.scheme
    faces = generator.faces(face_seeds(seed, n + 1))
    s = np.zeros(model.n_shape_units)
    keep = list(range(model.n_shape_units)) if units is None else list(units)
    s[keep] = faces[0].shape[keep]
    views = []
    for face in faces[1:]:
        clean = np.full((scheme.n_points, 2), np.nan)
        clean[scheme.point_indices] = face.camera.project(scheme.pair_points(model.deform(s, face.animation)))
        views.append((clean + face.noise_px * face.noise_pattern, face.image_size))
    return s, views


def _shots(faces: Sequence[MuctFace]) -> dict[tuple, dict[str, MuctFace]]:
    """The not mirrored faces by shot (subject, session, mark), those with all five cameras."""
    shots: dict[tuple, dict[str, MuctFace]] = defaultdict(dict)
    for face in faces:
        if not face.info.mirrored:
            shots[face.info.view[:3]][face.info.camera] = face
    return {k: v for k, v in sorted(shots.items()) if len(v) == len(MUCT_CAMERAS)}


def _summary(rows: list[dict]) -> dict:
    """Mean MSE of each variant over ``rows``, the faces, and the targets' bound."""
    out = {v: float(np.mean([r[v] for r in rows])) for v in VARIANTS}
    out["faces"] = len(rows)
    out["bound"] = out["free"] + 0.25 * (out["mean_shape"] - out["free"])
    out["gap_closed"] = (out["mean_shape"] - out["joint"]) / (out["mean_shape"] - out["free"])
    return out


def _shot_result(fitters: Fitters, task: tuple) -> tuple[list[dict], tuple | None, int]:
    """One shot's held-out rows, its ICC row ``(subject, joint shape of camera e, single camera-a
    shape)`` (None without camera e held out) and the views its joint fits left out; ``task``:
    ``(subject, by_camera, held)``."""
    subject, by_camera, held = task
    scheme = muct68()
    fitter_of: dict[str, Fitter] = {c: fitters.get(f.scheme(scheme)) for c, f in by_camera.items()}
    own = {c: fitter_of[c].fit(f.landmarks, image_size=MUCT_IMAGE_SIZE) for c, f in by_camera.items()}
    rows, icc_row, left_out = [], None, 0
    for c in held:
        others = [o for o in MUCT_CAMERAS if o != c]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            joint = fitter_of[c].fit_person([PersonView(by_camera[o].landmarks, MUCT_IMAGE_SIZE,
                                                        fitter_of[o].scheme, by_camera[o].name) for o in others])
        left_out += len(joint.left_out)
        if c == "e":
            icc_row = (subject, joint.shape, own["a"].parameters.s)

        def held_mse(shape, c=c) -> float:
            fit = fitter_of[c].fit(by_camera[c].landmarks, image_size=MUCT_IMAGE_SIZE, fixed_shape=shape)
            return fit.diagnostics.mse_px2

        shapes = np.array([own[o].parameters.s for o in others])
        rows.append({"face": by_camera[c].name, "camera": c, "joint": held_mse(joint.shape),
                     "mean_of_four": held_mse(shapes.mean(axis=0)),
                     "one_image": float(np.mean([held_mse(x) for x in shapes])),
                     "mean_shape": held_mse(np.zeros(len(joint.shape))), "free": own[c].diagnostics.mse_px2})
    return rows, icc_row, left_out


def identity_transfer(faces: Sequence[MuctFace], fitters: Fitters | None = None, held: Sequence[str] = MUCT_CAMERAS,
                      progress: Callable[[int, int], None] | None = None, jobs: int = 1) -> dict:
    """Each camera of a MUCT shot held out in turn: its MSE with a shape held (:data:`VARIANTS`), the
    joint one of the other four views (:meth:`~candidefit.fit.fitter.Fitter.fit_person`) first:
    ``per_camera``, ``overall``, ``targets`` (camera e), ``icc``, ``shots`` and ``left_out``
    (docs/research/identity.md)."""
    shots = _shots(faces)
    tasks = [(subject, by_camera, tuple(held)) for (subject, _, _), by_camera in shots.items()]
    done = map_in_workers(_shot_result, tasks, min(jobs, usable_cpus()), state=fitters or Fitters(),
                          chunk_size=1, progress=progress, what="an identity transfer")
    rows = [row for shot_rows, _, _ in done for row in shot_rows]
    per_camera = {c: _summary(rs) for c in held if (rs := [r for r in rows if r["camera"] == c])}
    out = {"shots": len(shots), "left_out": sum(n for _, _, n in done), "per_camera": per_camera,
           "overall": _summary(rows) if rows else {}, "icc": _icc([r for _, r, _ in done if r is not None])}
    if "e" in per_camera:
        e = per_camera["e"]
        out["targets"] = {"joint_within_quarter_gap": bool(e["joint"] <= e["bound"]),
                          "joint_below_mean_of_four": bool(e["joint"] < e["mean_of_four"])}
    return out


def _icc(rows: list[tuple[int, np.ndarray, np.ndarray]]) -> dict:
    """Mean ICC over the shape units of the joint and the single camera-a shapes, subjects as groups."""
    if not rows:
        return {"joint": None, "single_a": None, "subjects": 0}
    subjects = np.array([r[0] for r in rows])
    out: dict = {}
    for name, k in (("joint", 1), ("single_a", 2)):
        S = np.array([r[k] for r in rows])
        iccs = [icc for j in range(S.shape[1]) if np.ptp(S[:, j]) > 0
                for icc in [intraclass_correlation(S[:, j], subjects)[0]] if icc is not None]
        out[name] = float(np.mean(iccs)) if iccs else None
    _, counts = np.unique(subjects, return_counts=True)
    out["subjects"] = int(np.sum(counts >= 2))
    return out


def identity_tables(summary: dict) -> dict[str, tuple[list[str], list[list[str]]]]:
    """The identity-transfer tables by title: the held-out view's mean MSE px² per camera and
    overall; the ICC of the shapes over a subject's sessions."""
    title = "identity transfer: the held-out view's MSE px² with a shape held"
    headers = ["held-out camera", "faces", *VARIANTS, "bound (free + ¼ gap)", "gap closed"]
    rows = [[name, str(s["faces"]), *(f"{s[v]:.3g}" for v in VARIANTS), f"{s['bound']:.3g}",
             f"{100 * s['gap_closed']:.0f}%"]
            for name, s in [*summary["per_camera"].items(), ("all", summary["overall"])]]
    icc = summary["icc"]
    shown = ["–" if icc[k] is None else f"{icc[k]:.3f}" for k in ("joint", "single_a")]
    return {title: (headers, rows),
            "identity transfer: ICC of the shapes over a subject's sessions": (
                ["shape", "mean ICC over the shape units", "subjects with several sessions"],
                [["joint, cameras a–d", shown[0], str(icc["subjects"])],
                 ["single image, camera a", shown[1], str(icc["subjects"])]])}


def muct_identity(config, model=None, progress: Callable[[int, int], None] | None = None) -> dict:
    """:func:`identity_transfer` of the faces of a MUCT evaluation (``config``: its validated
    :class:`~candidefit.evaluation.protocol.EvaluationConfig`: the file, subset, face count and
    jobs), fitted with the default options; its ``wall_time_s`` added."""
    t0 = time.perf_counter()
    data = read_muct(config.muct, warn=lambda line: None)  # the evaluation has reported the skipped rows
    out = identity_transfer(select_faces(data.faces, config.subset, config.faces), Fitters(model),
                            progress=progress, jobs=config.jobs)
    out["wall_time_s"] = time.perf_counter() - t0
    return out
