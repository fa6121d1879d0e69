"""``candidefit evaluate aflw2000``: head pose of every variant, eos and solvePnP against
AFLW2000-3D's ground truth (protocol and columns: docs/research/evaluation.md)."""

from __future__ import annotations

import json
import struct
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property, partial
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.evaluation.aflw_data import (
    AFLW_SETS,
    AflwFace,
    aflw_angles,
    aflw_pose_of_result,
    aflw_rotation,
    aflw_rotation_from_camera,
    angle_error_deg,
    camera_rotation_from_opengl,
    default_aflw_dir,
    geodesic_deg,
    protocol_faces,
    read_aflw,
)
from candidefit.evaluation.bench import eos_landmarks, eos_setup
from candidefit.evaluation.datafile import check_faces, fewer_faces
from candidefit.evaluation.detectors import installed_detectors
from candidefit.evaluation.protocol import VARIANTS, checked_variants, collecting, provenance, stat
from candidefit.fit.fitter import Fitters
from candidefit.geometry.rotations import axis_angle_from_euler, euler_from_rotation
from candidefit.model.candide import CandideModel
from candidefit.util.workers import check_jobs, map_in_workers, usable_cpus

__all__ = ["BASELINES", "YAW_BINS", "OVER_DEG", "AflwConfig", "PoseRecord", "sfm_ibug_points",
           "solvepnp_rotation", "available_baselines", "pose_metrics", "summarise_aflw", "run_aflw", "photo_poses"]

BASELINES = ("eos", "solvepnp")
#: |yaw| bins of the ground truth (degrees; the last also takes the few faces up to 99°).
YAW_BINS = ((0.0, 30.0), (30.0, 60.0), (60.0, 90.0))
#: An angle off by more than this (degrees) makes a face count in ``over_10deg_fraction``.
OVER_DEG = 10.0
#: solvePnP's restarts: head yaws (degrees, candidefit's convention) at the frontal pitch and roll.
PNP_RESTART_YAWS = (0.0, -40.0, 40.0, -75.0, 75.0)
#: What each baseline imports, and the install line that brings it.
_NEEDS = {"eos": ("eos", "pip install 'candidefit[eos]'"), "solvepnp": ("cv2", "pip install 'candidefit[image]'")}


@dataclass(frozen=True)
class AflwConfig:
    """The options of ``evaluate aflw2000``."""

    aflw: Path | None = None
    sets: tuple[str, ...] = AFLW_SETS
    faces: int | None = None
    variants: tuple[str, ...] = VARIANTS
    jobs: int = 1
    eos_dir: Path | None = None
    photos: bool = True

    def validated(self) -> AflwConfig:
        """Refuse a bad option with one :class:`InputError` line naming it."""
        bad = [s for s in self.sets if s not in AFLW_SETS]
        if bad or not self.sets:
            raise InputError(f"landmarks must be pt3d68, reannotated or both, got {','.join(self.sets)!r}",
                             param="landmarks")
        check_faces(self.faces)
        check_jobs(self.jobs)
        from candidefit.util.paths import shared_dir

        variants = checked_variants(self.variants)
        folder = Path(self.aflw) if self.aflw is not None else default_aflw_dir()
        if not folder.is_dir():  # before anything loads (the kernels' compile line, the model)
            raise InputError("aflw: not a directory", folder, param="aflw")
        return replace(self, aflw=folder,
                       eos_dir=Path(self.eos_dir) if self.eos_dir is not None else shared_dir() / "eos-sfm",
                       variants=variants, sets=tuple(dict.fromkeys(self.sets)))


@dataclass(frozen=True)
class PoseRecord:
    """One method's pose of one face in one landmark set: AFLW angles (degrees) of the estimate
    and of the truth, the geodesic error, CPU ms of fit + pose; ``error`` when there is none."""

    face: str
    yaw_gt: float
    pitch_gt: float
    roll_gt: float
    landmarks: str
    method: str
    ms: float
    yaw: float | None = None
    pitch: float | None = None
    roll: float | None = None
    geodesic_deg: float | None = None
    error: str | None = None
    #: candidefit's yaw/pitch/roll standard errors (degrees, its head frame) and ``pose_unreliable``
    se: tuple[float, float, float] | None = None
    warned: bool | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


# --- Baselines -------------------------------------------------------------------------------------

def _jaw_vertices(v: np.ndarray, contour: Sequence[int], chin: int) -> list[int]:
    """Eight vertices for iBUG jaw points 1-8 (or 17-10): one half of the outline from eye height to
    the chin, the nearest contour vertex at equal steps of its frontal arc length."""
    eye_y = v[contour, 1].max() - 0.25 * np.ptp(v[contour, 1])
    path = [c for c in contour if v[c, 1] <= eye_y] + [chin]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(v[path, :2], axis=0), axis=1))])
    picks = [int(np.argmin(np.abs(arc[:-1] - a))) for a in np.linspace(0.0, arc[-1], 9)[:8]]
    return [path[k] for k in picks]


def sfm_ibug_points(eos_dir: Path) -> np.ndarray:
    """The 68 iBUG points (68, 3, mm) of the Surrey Face Model's mean shape, read without eos (NaN: the
    inner mouth corners 61, 65, which have no vertex); InputError naming a missing or malformed file."""
    eos_dir = Path(eos_dir)
    try:
        mean = _sfm_mean(eos_dir / "sfm_shape_3448.bin")
        mapping = {int(k): int(v) for k, v in tomllib.loads((eos_dir / "ibug_to_sfm.txt").read_text(
            encoding="utf-8"))["landmark_mappings"].items()}
        contour = json.loads((eos_dir / "sfm_model_contours.json").read_text())["model_contour"]
        chin = mapping[9]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"the Surrey Face Model files cannot be read: {exc}", eos_dir) from None
    out = np.full((68, 3), np.nan)
    for k in range(68):
        if k + 1 in mapping:
            out[k] = mean[mapping[k + 1]]
    out[0:8] = mean[_jaw_vertices(mean, contour["right_contour"], chin)]
    out[16:8:-1] = mean[_jaw_vertices(mean, contour["left_contour"], chin)]
    return out


def _sfm_mean(path: Path) -> np.ndarray:
    """The mean shape (N, 3) of eos's binary Surrey Face Model file (a uint32 version, the mean's rows
    and columns as int32, float32 values); ValueError when it is not one."""
    data = path.read_bytes()
    if len(data) < 12:
        raise ValueError(f"{path}: too short for a Surrey Face Model file")
    _, rows, cols = struct.unpack_from("<Iii", data)
    if cols != 1 or rows <= 0 or rows % 3 or len(data) < 12 + 4 * rows:
        raise ValueError(f"{path}: not a Surrey Face Model file (eos's binary form)")
    return np.frombuffer(data, "<f4", rows, 12).astype(np.float64).reshape(-1, 3)


def _pnp_solution(cv2, X, x, K, guess=None):
    """``(R, reprojection rms)`` of one solvePnP call, None when it fails or puts a point behind the camera."""
    try:
        if guess is None:
            ok, rv, tv = cv2.solvePnP(X, x, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        else:
            ok, rv, tv = cv2.solvePnP(X, x, K, None, guess[0].copy(), guess[1].copy(), True,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
    except cv2.error:
        return None
    R = cv2.Rodrigues(rv)[0]
    if not ok or np.any((X @ R.T)[:, 2] + tv[2, 0] <= 0):
        return None
    proj = cv2.projectPoints(X, rv, tv, K, None)[0].reshape(-1, 2)
    return R, float(np.sqrt(np.mean(np.sum((proj - x) ** 2, axis=1))))


def solvepnp_rotation(points3d: np.ndarray, landmarks: np.ndarray, image_size) -> np.ndarray | None:
    """The camera rotation of OpenCV's iterative ``solvePnP`` of the finite ``points3d`` to ``landmarks``
    (focal length = image width); a face behind the camera: the best restart of
    :data:`PNP_RESTART_YAWS` in front, None when there is none."""
    import cv2

    use = np.all(np.isfinite(points3d), axis=1) & np.all(np.isfinite(landmarks), axis=1)
    X = np.ascontiguousarray(points3d[use], dtype=np.float64)
    x = np.ascontiguousarray(landmarks[use], dtype=np.float64)
    w, h = image_size
    K = np.array([[float(w), 0.0, (w - 1) / 2.0], [0.0, float(w), (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    plain = _pnp_solution(cv2, X, x, K)
    if plain is not None:
        return plain[0]
    z = K[0, 0] * np.ptp(X[:, 0]) / max(float(np.ptp(x[:, 0])), 1.0)
    c = (x.mean(axis=0) - K[:2, 2]) * z / K[0, 0]
    t0 = np.array([[c[0]], [c[1]], [z]])
    found = [s for s in (_pnp_solution(cv2, X, x, K, (axis_angle_from_euler(yaw, 0.0, 0.0).reshape(3, 1), t0))
                         for yaw in PNP_RESTART_YAWS) if s is not None]
    return min(found, key=lambda s: s[1])[0] if found else None


# --- Running ---------------------------------------------------------------------------------------

class _AflwWorker:
    """A worker's model, Fitters, eos objects and SFM points (made at the first face: eos's do not pickle)."""

    def __init__(self, model: CandideModel, variants, baselines, eos_dir: Path):
        self.model, self.variants, self.baselines, self.eos_dir = model, tuple(variants), tuple(baselines), eos_dir
        self.fitters = Fitters(model)

    @cached_property
    def eos(self):
        return eos_setup(self.eos_dir)

    @cached_property
    def sfm(self) -> np.ndarray:
        return sfm_ibug_points(self.eos_dir)


def _timed(fn) -> tuple[Any, float, str | None]:
    """``(fn() or None, CPU ms, error message or None)``."""
    t0 = time.process_time()
    try:
        out, err = fn(), None
    except Exception as exc:  # noqa: BLE001 - every failure is counted, never dropped
        out, err = None, f"{type(exc).__name__}: {exc}".splitlines()[0]
    return out, 1000.0 * (time.process_time() - t0), err


def _eos_pose(worker: _AflwWorker, landmarks, size):
    eos, morph, mapper, *contours = worker.eos
    _, rp, _, _ = eos.fitting.fit_shape_and_pose(morph, eos_landmarks(eos, landmarks), mapper, int(size[0]),
                                                 int(size[1]), *contours)
    return aflw_rotation_from_camera(camera_rotation_from_opengl(np.asarray(rp.get_modelview())[:3, :3]))


def _pnp_pose(worker: _AflwWorker, landmarks, size):
    R = solvepnp_rotation(worker.sfm, landmarks, size)
    return None if R is None else aflw_rotation_from_camera(R)


def _record(face: AflwFace, set_name: str, method: str, R, ms: float, err, res=None) -> PoseRecord:
    """The record of AFLW rotation ``R`` (None: ``err``); of a fit ``res`` with its standard errors."""
    p = face.pose
    rec = PoseRecord(p.id, p.yaw, p.pitch, p.roll, set_name, method, ms)
    if R is None or not np.all(np.isfinite(R)):
        return replace(rec, error=err or ("no head pose" if R is None else "the head pose is not finite"))
    yaw, pitch, roll = aflw_angles(R)
    rec = replace(rec, yaw=yaw, pitch=pitch, roll=roll, geodesic_deg=geodesic_deg(R, p.rotation))
    if res is None:
        return rec
    return replace(rec, se=res.pose.standard_errors, warned=any(w.code == "pose_unreliable" for w in res.warnings))


def _face_records(worker: _AflwWorker, face: AflwFace) -> list[PoseRecord]:
    """Every set × method of one face."""
    size = face.image_size
    out = []
    for s, lm in face.landmarks.items():
        for v in worker.variants:
            res, ms, err = _timed(lambda v=v, lm=lm: worker.fitters.fit_landmarks(lm, "ibug68", image_size=size,
                                                                                method=v))
            out.append(_record(face, s, v, None if res is None else aflw_pose_of_result(res), ms, err, res))
        for name, pose in (("eos", _eos_pose), ("solvepnp", _pnp_pose)):
            if name in worker.baselines:
                out.append(_record(face, s, name, *_timed(lambda lm=lm, pose=pose: pose(worker, lm, size))))
    return out


def available_baselines(eos_dir: Path, warn: Callable[[str], None]) -> tuple[str, ...]:
    """The baselines that can run; one warning line per one left out naming what it needs."""
    from importlib.util import find_spec

    sfm = _sfm_problem(eos_dir)
    out = []
    for name in BASELINES:
        module, extra = _NEEDS[name]
        if find_spec(module) is None:
            warn(f"baseline {name} left out: it needs {module}: {extra}")
        elif sfm:
            warn(f"baseline {name} left out: {sfm}")
        else:
            out.append(name)
    return tuple(out)


def _sfm_problem(eos_dir: Path) -> str | None:
    """Why the Surrey Face Model files in ``eos_dir`` cannot serve the baselines (None: they can)."""
    if not (Path(eos_dir) / "sfm_shape_3448.bin").is_file():
        return f"no Surrey Face Model in {eos_dir} (sfm_shape_3448.bin)"
    try:
        sfm_ibug_points(eos_dir)
    except InputError as exc:
        return str(exc)
    return None


# --- Metrics ---------------------------------------------------------------------------------------

def _errors(recs: Sequence[PoseRecord]) -> dict[str, np.ndarray]:
    ok = [r for r in recs if r.ok]
    return {**{a: angle_error_deg([getattr(r, a) for r in ok], [getattr(r, f"{a}_gt") for r in ok])
               for a in ("yaw", "pitch", "roll")}, "geodesic": np.array([r.geodesic_deg for r in ok], float),
            "abs_yaw_gt": np.abs(np.array([r.yaw_gt for r in ok], float))}


def _error_stats(e: dict[str, np.ndarray]) -> dict:
    mae = {a: stat(np.mean, np.abs(e[a])) for a in ("yaw", "pitch", "roll")}
    worst = np.max(np.abs(np.stack([e["yaw"], e["pitch"], e["roll"]])), axis=0)
    return {"faces": int(e["geodesic"].size), **{f"{a}_mae_deg": m for a, m in mae.items()},
            "mae_deg": stat(np.mean, list(mae.values())), "geodesic_median_deg": stat(np.median, e["geodesic"]),
            "geodesic_p95_deg": stat(partial(np.percentile, q=95), e["geodesic"]),
            "over_10deg_fraction": stat(np.mean, worst > OVER_DEG), "pitch_bias_deg": stat(np.mean, e["pitch"])}


def _bin_key(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}"


def pose_metrics(recs: Sequence[PoseRecord]) -> dict:
    """The measures of one method in one landmark set, also per |yaw| bin (docs/research/evaluation.md)."""
    e = _errors(recs)
    out = _error_stats(e)
    out.pop("pitch_bias_deg")
    out.update(pitch_bias_frontal_deg=stat(np.mean, e["pitch"][e["abs_yaw_gt"] < YAW_BINS[0][1]]), faces=len(recs),
               no_pose=int(sum(not r.ok for r in recs)), errors=sorted({r.error for r in recs if r.error})[:5], bins={})
    for k, (lo, hi) in enumerate(YAW_BINS):  # the last bin also takes |yaw| >= its end
        sel = (e["abs_yaw_gt"] >= lo) & ((e["abs_yaw_gt"] < hi) | (k == len(YAW_BINS) - 1))
        out["bins"][_bin_key(lo, hi)] = _error_stats({a: v[sel] for a, v in e.items()})
    out["ms_per_face"] = stat(np.median, [r.ms for r in recs])
    out.update(_uncertainty_stats([r for r in recs if r.ok]))
    return out


def _head_angles_of(yaw, pitch, roll) -> np.ndarray:
    """candidefit's head angles (yaw, pitch, roll; its head frame) of an AFLW rotation's angles."""
    return np.array(euler_from_rotation(aflw_rotation_from_camera(aflw_rotation(yaw, pitch, roll))))


def _uncertainty_stats(ok: Sequence[PoseRecord]) -> dict:
    """``se_coverage`` (per angle: truth within ±1.96 SE, in candidefit's head frame) and ``warned``
    (``pose_unreliable`` among the faces off by > 10° and the others); empty for a baseline."""
    out: dict = {}
    with_se = [r for r in ok if r.se is not None]
    if with_se:
        err = np.array([angle_error_deg(_head_angles_of(r.yaw, r.pitch, r.roll),
                                        _head_angles_of(r.yaw_gt, r.pitch_gt, r.roll_gt)) for r in with_se])
        inside = np.abs(err) <= 1.96 * np.array([r.se for r in with_se])
        out["se_coverage"] = dict(zip(("yaw", "pitch", "roll"), map(float, inside.mean(axis=0)), strict=True))
    flagged = [r for r in ok if r.warned is not None]
    if flagged:
        off = np.max(np.abs(angle_error_deg([[r.yaw, r.pitch, r.roll] for r in flagged],
                                            [[r.yaw_gt, r.pitch_gt, r.roll_gt] for r in flagged])), axis=1) > OVER_DEG
        warned = np.array([bool(r.warned) for r in flagged])
        out["warned"] = {"over_10deg": int(np.sum(warned & off)), "over_10deg_faces": int(np.sum(off)),
                         "good": int(np.sum(warned & ~off)), "good_faces": int(np.sum(~off))}
    return out


def summarise_aflw(records: Sequence[PoseRecord], config: AflwConfig, baselines, info: dict) -> dict:
    """The JSON object of ``evaluate aflw2000 --json``."""
    sets = {}
    for s in config.sets:
        recs = [r for r in records if r.landmarks == s]
        sets[s] = {"methods": {v: pose_metrics([r for r in recs if r.method == v]) for v in config.variants},
                   "baselines": {b: pose_metrics([r for r in recs if r.method == b]) for b in baselines}}
    return {"data": "aflw2000", "aflw": str(config.aflw), "faces": info["faces"], "landmarks": list(config.sets),
            "rows": info["rows"], "skipped": len(info["skipped"]), "skipped_rows": info["skipped"],
            "jobs": config.jobs, "variants": list(config.variants), "baselines": list(baselines),
            "yaw_bins": [_bin_key(lo, hi) for lo, hi in YAW_BINS], "sets": sets}


def run_aflw(config: AflwConfig, model: CandideModel, progress=None,
             warn: Callable[[str], None] | None = None) -> tuple[dict, list[PoseRecord]]:
    """``(summary, records)``; InputError for a bad option or a missing or malformed AFLW file."""
    config = config.validated()
    warnings_, _warn = collecting(warn)
    t0 = time.perf_counter()
    assert config.aflw is not None and config.eos_dir is not None  # validated() sets them
    data = read_aflw(config.aflw, config.sets, _warn)
    faces = protocol_faces(data.faces, config.faces)
    fewer_faces(config.faces, len(faces), f"the protocol faces of {config.aflw}", _warn)
    baselines = available_baselines(config.eos_dir, _warn)
    state = _AflwWorker(model, config.variants, baselines, config.eos_dir)
    done = map_in_workers(_face_records, faces, min(config.jobs, len(faces), usable_cpus()), state=state,
                          progress=progress, what="the AFLW evaluation", warm_up=True)
    records = [r for recs in done for r in recs]
    info = {"faces": len(faces), "rows": data.rows, "skipped": [str(s) for s in data.skipped]}
    summary = summarise_aflw(records, config, baselines, info)
    summary["photos"] = photo_poses(config.aflw / "images", model, _warn, config.faces) if config.photos else None
    summary["warnings"] = warnings_
    summary["wall_time_s"] = time.perf_counter() - t0
    return {**provenance(model), **summary}, records


# --- The photo path: the nine images with their .mat pose ------------------------------------------

def _mat_pose(path: Path) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` in degrees of a ``.mat`` file's ``Pose_Para`` (pitch, yaw, roll in radians)."""
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        pp = np.asarray(loadmat(str(path))["Pose_Para"], float).ravel()[:3]
    except (OSError, ValueError, KeyError, TypeError, MatReadError) as exc:
        raise InputError(f"no Pose_Para in the .mat file: {exc}", path) from None
    if pp.size < 3 or not np.isfinite(pp).all():
        raise InputError(f"Pose_Para must start with three finite angles (pitch, yaw, roll), got {pp.tolist()}", path)
    pitch, yaw, roll = np.degrees(pp)
    return float(yaw), float(pitch), float(roll)


def _photo_row(image: Path, truth: tuple[float, float, float], detector_name: str, detector, model,
               warn: Callable[[str], None]) -> dict:
    from candidefit.photo.pipeline import fit_image

    yaw_gt, pitch_gt, roll_gt = truth
    row: dict = {"image": image.name, "detector": detector_name, "yaw_gt": yaw_gt, "pitch_gt": pitch_gt,
                 "roll_gt": roll_gt}
    try:
        fit = fit_image(str(image), detector, model=model)
    except InputError as exc:  # this image's row says why; the others go on
        warn(f"photo path ({detector_name}): {exc}")
        return row | {"error": exc.message}
    R = aflw_pose_of_result(fit.faces[0].result) if fit.faces else None
    if R is None:
        return row | {"error": "no face" if not fit.faces else "no head pose"}
    yaw, pitch, roll = aflw_angles(R)
    return row | {"yaw": yaw, "pitch": pitch, "roll": roll,
                  "geodesic_deg": geodesic_deg(R, aflw_rotation(yaw_gt, pitch_gt, roll_gt))}


def _photo_truths(folder: Path, warn: Callable[[str], None]) -> dict[Path, tuple[float, float, float]]:
    """Each ``.jpg`` of ``folder`` with a readable ``.mat`` beside it, and its pose."""
    truths = {}
    for image in sorted(p for p in Path(folder).glob("*.jpg") if p.with_suffix(".mat").is_file()):
        try:
            truths[image] = _mat_pose(image.with_suffix(".mat"))
        except InputError as exc:
            warn(f"photo path: skipping {image.name}: {exc}")
    return truths


def photo_poses(folder: Path, model: CandideModel, warn: Callable[[str], None],
                faces: int | None = None) -> dict | None:
    """The images of ``folder`` with a ``.mat`` pose (the first ``faces`` by name, if given: ``images`` of
    ``images_in_folder``) through ``fit_image`` with dlib and MediaPipe: per image and detector the angles
    and geodesic error, per detector the MAE and median; a detector not installed or a bad ``.mat``: left
    out with one warning line; no image: None."""
    found = _photo_truths(folder, warn)
    if not found:
        warn(f"photo path left out: {folder}: " + ("no .jpg with its .mat" if folder.is_dir() else "no such folder"))
        return None
    truths = dict(list(found.items())[:faces])
    detectors = installed_detectors(("dlib", "mediapipe"), warn, "photo path: {} left out")
    rows = [_photo_row(p, truth, name, det, model, warn)
            for name, det in detectors.items() for p, truth in truths.items()]
    per = {}
    for name in detectors:
        ok = [r for r in rows if r["detector"] == name and "error" not in r]
        err = {a: angle_error_deg([r[a] for r in ok], [r[f"{a}_gt"] for r in ok]) for a in ("yaw", "pitch", "roll")}
        per[name] = {"images": sum(r["detector"] == name for r in rows), "posed": len(ok),
                     "mae_deg": stat(np.mean, [np.mean(np.abs(v)) for v in err.values()]) if ok else None,
                     "geodesic_median_deg": stat(np.median, [r["geodesic_deg"] for r in ok])}
    return {"folder": str(folder), "images": len(truths), "images_in_folder": len(found), "detectors": per,
            "rows": rows}
