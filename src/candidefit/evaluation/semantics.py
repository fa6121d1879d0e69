"""Whether the action units mean what their names say (issue 22), ``candidefit evaluate semantics``:
each unit against its landmark correlate (:data:`UNIT_CORRELATES`) by Spearman's ρ within a person,
and the blinks (docs/research/unit_semantics.md has the method and the tables)."""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from candidefit.errors import InputError
from candidefit.evaluation.datafile import check_faces, fewer_faces
from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE, read_muct
from candidefit.evaluation.protocol import provenance
from candidefit.evaluation.report import commit_run, markdown_table
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import Experiment
from candidefit.fit.result import FitResult
from candidefit.fit.schemes import LandmarkScheme, get_scheme
from candidefit.fit.ties import unit_ties
from candidefit.model.candide import CandideModel
from candidefit.util.words import counted

__all__ = ["UNIT_CORRELATES", "NO_CORRELATE", "CLIPS", "face_points", "correlates", "missing_correlates",
           "spearman", "muct_semantics", "video_semantics", "blink_response", "run_semantics",
           "semantics_table", "write_semantics", "MIN_ABS_SPEARMAN"]

#: The target of issue 22: every reported unit with a correlate has the expected sign and at least this |ρ|.
MIN_ABS_SPEARMAN = 0.6
#: The clips of ``../shared/videos``.
CLIPS = ("single_face", "WolfgangLanger_Pexels")
#: A blink: the lid gap below this fraction of its median over the clip.
BLINK_FRACTION = 0.5

# CANDIDE-3 vertices of the correlates (model x to the face's left, y up): the scheme's points at them
_EYE = {"r": (53, 56), "l": (20, 23)}                  # eye corners (their mean: the eye centre)
_UPPER_LID = {"r": (54, 98, 106), "l": (21, 97, 105)}
_LOWER_LID = {"r": (55, 100, 108), "l": (22, 99, 107)}
_BROW = {"r": {"i": (50, 51), "m": (49,), "o": (48,)}, "l": {"i": (17, 18), "m": (16,), "o": (15,)}}
_CORNER = {"r": (64,), "l": (31,)}
_LIP_TOP, _LIP_BOTTOM, _INNER_TOP, _INNER_BOTTOM, _NOSE_BASE = (7,), (8,), (87,), (40,), (6,)
_NOSTRILS = ((112, 111), (59, 26), (76, 75))           # (right, left) wing pairs, the first the scheme has
_IRIS = {"r": (74,), "l": (72,)}                       # the eyeball vertices mediapipe478's iris points are at


def _mean(pts: dict[int, np.ndarray], vertices: Sequence[int]) -> np.ndarray | None:
    got = [pts[v] for v in vertices if v in pts]
    return np.mean(got, axis=0) if got else None


def _side(fn: Callable[[dict, str], float | None]) -> dict[str, Callable[[dict], float | None]]:
    """``fn`` per side (``_l``, ``_r``) and averaged over both sides."""
    def both(p):
        v = [x for x in (fn(p, "l"), fn(p, "r")) if x is not None]
        return float(np.mean(v)) if len(v) == 2 else None
    return {"": both, "_l": lambda p: fn(p, "l"), "_r": lambda p: fn(p, "r")}


def _dy(a: np.ndarray | None, b: np.ndarray | None) -> float | None:
    return None if a is None or b is None else float(a[1] - b[1])


def _lid_gap(p, s):
    return _dy(_mean(p, _UPPER_LID[s]), _mean(p, _LOWER_LID[s]))


def _brow(part: str):
    return lambda p, s: _dy(_mean(p, _BROW[s][part]), _mean(p, _EYE[s]))


def _corner_height(p, s):
    mid = _mean(p, _LIP_TOP + _LIP_BOTTOM)
    return _dy(_mean(p, _CORNER[s]), mid) if mid is not None and all(v in p for v in _LIP_TOP + _LIP_BOTTOM) else None


def _corner_out(p, s):
    c, n = _mean(p, _CORNER[s]), _mean(p, _NOSE_BASE)
    return None if c is None or n is None else float((c[0] - n[0]) * (1 if s == "l" else -1))


def _squeeze(p):
    a, b = _mean(p, _BROW["l"]["i"]), _mean(p, _BROW["r"]["i"])
    return None if a is None or b is None else float(a[0] - b[0])


def _nose_width(p):
    for r, left in _NOSTRILS:
        if r in p and left in p:
            return float(p[left][0] - p[r][0])
    return None


def _gaze(axis: int):
    """The iris point's offset from the eye centre along model x (0: to the face's left) or y (1: up)."""
    def gaze(p, s):
        i, e = _mean(p, _IRIS[s]), _mean(p, _EYE[s])
        return None if i is None or e is None else float(i[axis] - e[axis])
    return gaze


def _make_correlates() -> dict[str, Callable[[dict], float | None]]:
    out: dict[str, Callable[[dict], float | None]] = {}
    for name, fn in (("lid_gap", _lid_gap), ("inner_brow_to_eye", _brow("i")), ("mid_brow_to_eye", _brow("m")),
                     ("outer_brow_to_eye", _brow("o")), ("lip_corner_height", _corner_height),
                     ("lip_corner_out", _corner_out), ("gaze_x", _gaze(0)), ("gaze_y", _gaze(1))):
        out.update({name + k: f for k, f in _side(fn).items()})
    out["brow_to_eye"] = lambda p: _dy(_mean(p, _BROW["l"]["i"] + _BROW["l"]["m"] + _BROW["r"]["i"]
                                             + _BROW["r"]["m"]), _mean(p, _EYE["l"] + _EYE["r"]))
    out["mouth_opening"] = lambda p: _dy(_mean(p, _INNER_TOP), _mean(p, _INNER_BOTTOM))
    out["mouth_width"] = lambda p: _dy(*[None if x is None else x[::-1] for x in
                                         (_mean(p, _CORNER["l"]), _mean(p, _CORNER["r"]))])
    out["outer_lip_height"] = lambda p: _dy(_mean(p, _LIP_TOP), _mean(p, _LIP_BOTTOM))
    out["upper_lip_to_nose"] = lambda p: _dy(_mean(p, _NOSE_BASE), _mean(p, _LIP_TOP))
    out["lower_lip_to_nose"] = lambda p: _dy(_mean(p, _NOSE_BASE), _mean(p, _LIP_BOTTOM))
    out["nose_to_eyes"] = lambda p: _dy(_mean(p, _EYE["l"] + _EYE["r"]), _mean(p, _NOSE_BASE))
    out["brow_squeeze"] = _squeeze
    out["nose_width"] = _nose_width
    return out


_CORRELATES = _make_correlates()

#: Unit short id → (its correlate, the sign its name says): "Eyes closed" closes the lid gap (−).
UNIT_CORRELATES: dict[str, tuple[str, int]] = {
    "AUV0": ("upper_lip_to_nose", -1), "AUV11": ("mouth_opening", +1), "AUV2": ("mouth_width", +1),
    "AUV3": ("brow_to_eye", -1), "AUV14": ("lip_corner_height", -1), "AUV5": ("outer_brow_to_eye", +1),
    "AUV6": ("lid_gap", -1), "AUV7": ("lid_gap", -1), "AUV8": ("nose_to_eyes", -1),
    "AUV9": ("outer_lip_height", -1), "AUV10": ("lid_gap", +1),
    "FAP3": ("mouth_opening", +1), "FAP4": ("upper_lip_to_nose", +1), "FAP5": ("lower_lip_to_nose", -1),
    "FAP6": ("lip_corner_out_l", +1), "FAP7": ("lip_corner_out_r", +1),
    "FAP8": ("upper_lip_to_nose", +1), "FAP9": ("upper_lip_to_nose", +1),
    "FAP10": ("lower_lip_to_nose", -1), "FAP11": ("lower_lip_to_nose", -1),
    "FAP12": ("lip_corner_height_l", +1), "FAP13": ("lip_corner_height_r", +1),
    "FAP23": ("gaze_x_l", +1), "FAP24": ("gaze_x_r", +1), "FAP25": ("gaze_y_l", -1), "FAP26": ("gaze_y_r", -1),
    "FAP19": ("lid_gap_l", -1), "FAP20": ("lid_gap_r", -1), "FAP21": ("lid_gap_l", -1), "FAP22": ("lid_gap_r", -1),
    "FAP31": ("inner_brow_to_eye_l", +1), "FAP32": ("inner_brow_to_eye_r", +1),
    "FAP33": ("mid_brow_to_eye_l", +1), "FAP34": ("mid_brow_to_eye_r", +1),
    "FAP35": ("outer_brow_to_eye_l", +1), "FAP36": ("outer_brow_to_eye_r", +1),
    "FAP37": ("brow_squeeze", -1), "FAP38": ("brow_squeeze", -1),
    "FAP51": ("upper_lip_to_nose", +1), "FAP52": ("lower_lip_to_nose", -1),
    "FAP53": ("lip_corner_out_l", +1), "FAP54": ("lip_corner_out_r", +1),
    "FAP55": ("upper_lip_to_nose", +1), "FAP56": ("upper_lip_to_nose", +1),
    "FAP57": ("lower_lip_to_nose", -1), "FAP58": ("lower_lip_to_nose", -1),
    "FAP59": ("lip_corner_height_l", +1), "FAP60": ("lip_corner_height_r", +1),
    "FAP61": ("nose_width", +1), "FAP62": ("nose_width", +1), "FAP63": ("nose_to_eyes", -1),
}
_DEPTH = "moves along the line of sight: 2D landmarks do not measure it"
#: Units without a landmark correlate, with why.
NO_CORRELATE: dict[str, str] = {
    "FAP14": _DEPTH, "FAP16": _DEPTH, "FAP17": _DEPTH, "FAP27": _DEPTH, "FAP28": _DEPTH,
    "FAP39": _DEPTH, "FAP40": _DEPTH,
    "FAP15": "sideways jaw: the chin is a contour point, which slides with the head pose",
    "FAP18": "chin depression: the chin is a contour point, which slides with the head pose",
    **{f"FAP{k}": "pupil dilation: mediapipe478's iris ring is the iris, not the pupil's rim" for k in (29, 30)},
    **{f"FAP{k}": "cheek lift: no landmark on the cheeks" for k in (41, 42)},
    "FAP64": "nose bend: its direction (left or right) is not fixed by the name",
}


def face_points(landmarks: np.ndarray, scheme: LandmarkScheme, result: FitResult) -> dict[int, np.ndarray]:
    """CANDIDE-3 vertex → its landmark in the face's own frame (model x, y through the fitted
    camera's local linear map at the face), in units of the inter-ocular distance; {} when the
    scheme has no point at either eye's corners."""
    lm = np.asarray(landmarks, dtype=float)
    at = {int(v): lm[int(i)] for i, v in zip(scheme.point_indices, scheme.vertex_indices, strict=True)
          if np.isfinite(lm[int(i)]).all()}
    c = np.mean(result.mesh.v_hat, axis=0)
    h = 1e-3 * float(np.ptp(result.mesh.v_hat[:, 1]))
    steps = result.camera.project(np.array([c, c + [h, 0, 0], c + [0, h, 0]]))
    J = (steps[1:] - steps[0]).T / h
    if not np.isfinite(J).all() or abs(np.linalg.det(J)) < 1e-12:
        return {}
    inv = np.linalg.inv(J)
    pts = {v: inv @ (p - steps[0]) for v, p in at.items()}
    eyes = [_mean(pts, _EYE[s]) for s in "lr"]
    if eyes[0] is None or eyes[1] is None:
        return {}
    iod = float(np.linalg.norm(eyes[0] - eyes[1]))
    return {v: p / iod for v, p in pts.items()} if iod > 0 else {}


def correlates(points: dict[int, np.ndarray]) -> dict[str, float]:
    """Every correlate these points measure (:func:`face_points`), by name (the others left out).

    >>> import numpy as np
    >>> pts = {54: np.array([0.0, 0.1]), 55: np.array([0.0, -0.1]), 21: np.array([1.0, 0.12]),
    ...        22: np.array([1.0, -0.1])}
    >>> round(correlates(pts)["lid_gap"], 3)
    0.21
    """
    return {name: v for name, fn in _CORRELATES.items() if (v := fn(points)) is not None and math.isfinite(v)}


def missing_correlates(scheme: LandmarkScheme) -> dict[str, str]:
    """The correlates ``scheme`` cannot measure, each with one line why.

    >>> from candidefit.fit.schemes import LandmarkScheme
    >>> s = LandmarkScheme("mouth", 2, [0, 1], [87, 40])
    >>> missing_correlates(s)["lid_gap"]
    'mouth has no landmark at the eye corners (no inter-ocular distance)'
    """
    have = {int(v): np.zeros(2) for v in scheme.vertex_indices}
    if not all(any(v in have for v in _EYE[s]) for s in "lr"):
        return {n: f"{scheme.name} has no landmark at the eye corners (no inter-ocular distance)"
                for n in _CORRELATES}
    got = correlates(have)
    return {n: f"{scheme.name} has no landmark at the CANDIDE-3 vertices it needs" for n in _CORRELATES
            if n not in got}


def spearman(x: ArrayLike, y: ArrayLike) -> float | None:
    """Spearman's rank correlation of the finite pairs (None with fewer than 5 or a constant side).

    >>> round(spearman([1, 2, 3, 4, 5], [2, 4, 5, 9, 10]), 6)
    1.0
    """
    from scipy.stats import rankdata

    u, v = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(u) & np.isfinite(v)
    if ok.sum() < 5 or np.ptp(u[ok]) == 0 or np.ptp(v[ok]) == 0:
        return None
    return float(np.corrcoef(rankdata(u[ok]), rankdata(v[ok]))[0, 1])


def _unit_rows(model: CandideModel, units: np.ndarray, corr: list[dict], reported: list[str],
               groups: np.ndarray | None = None) -> dict[str, dict]:
    """``units.ID`` of the JSON: correlate, expected sign, Spearman (within ``groups``: centred on their means)."""
    ids = model.animation_unit_ids
    out: dict[str, dict] = {}
    for uid in reported:
        if uid in NO_CORRELATE or uid not in UNIT_CORRELATES:
            out[uid] = {"correlate": None, "why": NO_CORRELATE.get(uid, "no landmark correlate defined")}
            continue
        name, sign = UNIT_CORRELATES[uid]
        x = units[:, ids.index(uid)].astype(float)
        y = np.array([c.get(name, math.nan) for c in corr])
        if groups is not None:
            x, y = _centred(x, groups), _centred(y, groups)
        rho = spearman(x, y)
        out[uid] = {"correlate": name, "expected_sign": sign, "spearman": rho, "frames": int(np.isfinite(y).sum()),
                    "meets_target": rho is not None and rho * sign >= MIN_ABS_SPEARMAN}
    return out


def _reported(model: CandideModel, results: Sequence[FitResult]) -> list[str]:
    """The short ids of the action units any of ``results`` estimated, in the model's order."""
    return [model.animation_unit_ids[j] for j in sorted(set().union(*(r.parameters.estimated_animation
                                                                       for r in results)))]


def _centred(v: np.ndarray, groups: np.ndarray) -> np.ndarray:
    out = np.full_like(v, np.nan)
    for g in np.unique(groups):
        m = (groups == g) & np.isfinite(v)
        if m.sum() >= 2:
            out[m] = v[m] - v[m].mean()
    return out


def _muct_fits(model: CandideModel, faces, scheme: LandmarkScheme, untied: bool, progress,
               reported: Experiment | None = None) -> list[FitResult]:
    """Every MUCT face fitted on its own sub-scheme, as the paper (``untied``) or as reported (``reported``)."""
    fitters = Fitters(model)
    experiment = Experiment(untied_units=True) if untied else reported or Experiment()
    out = []
    for k, f in enumerate(faces):
        out.append(fitters.get(f.scheme(scheme), experiment=experiment).fit(f.landmarks, MUCT_IMAGE_SIZE))
        if progress is not None and k % 50 == 0:
            progress(k + (0 if untied else len(faces)), 2 * len(faces))
    return out


def muct_semantics(model: CandideModel, faces: int | None = None,
                   progress: Callable[[int, int | None], None] | None = None, muct=None,
                   experiment: Experiment | None = None, warn: Callable[[str], None] = lambda line: None) -> dict:
    """The units against their correlates on the MUCT faces within each subject, as the paper fits them
    (``fitted``) and as reported (``reported``, with the research settings ``experiment``)."""
    check_faces(faces)
    scheme = get_scheme("muct68", model)
    data = read_muct(muct, scheme, warn=warn)
    fewer_faces(faces, len(data.faces), "the MUCT table", warn)
    chosen = data.faces[:faces] if faces is not None else data.faces
    subjects = np.array([f.info.subject for f in chosen])
    out: dict = {"faces": len(chosen), "skipped": len(data.skipped), "subjects": int(np.unique(subjects).size),
                 "scheme": "muct68"}
    for key, untied in (("fitted", True), ("reported", False)):
        results = _muct_fits(model, chosen, scheme, untied, progress, experiment)
        corr = [correlates(face_points(f.landmarks, f.scheme(scheme), r)) for f, r in zip(chosen, results, strict=True)]
        out[key] = _unit_rows(model, np.array([r.parameters.a for r in results]), corr, _reported(model, results),
                              subjects)
        out[key + "_fit"] = {"mean_mse_px2": float(np.mean([r.diagnostics.mse_px2 for r in results])),
                             "fold_free_pct": 100.0 * float(np.mean([r.diagnostics.e_flip == 0 for r in results]))}
    return out


def _clip_rows(clip: str, detector: str, model: CandideModel, progress=None, experiment=None) -> list:
    """``(landmarks, result)`` of every frame of ``clip`` tracked with ``detector`` (None: no face)."""
    from candidefit.photo.detectors import make_detector
    from candidefit.photo.tracking import TrackOptions, track_video
    from candidefit.util.paths import shared_dir

    rows: list = []
    with tempfile.TemporaryDirectory() as tmp:
        track_video(shared_dir() / "videos" / f"{clip}.mp4", make_detector(detector, tracking=True), tmp,
                    model=model, track=TrackOptions(write_video=False), progress=progress, experiment=experiment,
                    on_frame=lambda i, face: rows.append(None if face is None else (face.landmarks, face.result)))
    return rows


def _episodes(blink: np.ndarray, bridge: int = 2) -> list[tuple[int, int]]:
    """The runs of blink frames, runs less than ``bridge`` + 1 frames apart merged: ``(first, last)``."""
    idx = np.flatnonzero(blink)
    cut = np.flatnonzero(np.diff(idx) > bridge + 1)  # the last blink frame of each run but the last
    return list(zip(np.r_[idx[:1], idx[cut + 1]].tolist(), np.r_[idx[cut], idx[-1:]].tolist(), strict=True))


def _lag(gap: np.ndarray, closed: np.ndarray, lo: int, hi: int, max_lag: int = 3) -> int | None:
    """The shift (frames) by which ``closed`` best follows −``gap`` on frames ``lo..hi`` (> 0: behind)."""
    best, lag = -math.inf, None
    for k in range(-max_lag, max_lag + 1):
        t = np.arange(max(lo, -k, 0), min(hi, gap.size - 1 - k, gap.size - 1) + 1)
        ok = np.isfinite(gap[t]) & np.isfinite(closed[t + k])
        if ok.sum() >= 3 and np.ptp(gap[t][ok]) > 0 and np.ptp(closed[t + k][ok]) > 0:
            c = float(np.corrcoef(-gap[t][ok], closed[t + k][ok])[0, 1])
            if c > best:
                best, lag = c, k
    return lag


def blink_response(lid_gap: np.ndarray, closed: np.ndarray, window: int = 5) -> dict:
    """The eyes-closed reading ``closed`` on the blink frames (``lid_gap`` below half its median)
    against its neighbours: the median of up to ``window`` non-blink frames before and after each
    episode (blink runs at most 2 frames apart); the blink frames where it rose, and the lag
    (frames) by which it follows the lid gap around each episode (cross-correlation, ±3 frames).

    >>> import numpy as np
    >>> gap = np.array([1.0, 1, 1, 0.3, 0.2, 1, 1, 1])
    >>> r = blink_response(gap, -gap)
    >>> r["raised"], r["lags"]
    (2, [0])
    """
    gap, closed = np.asarray(lid_gap, dtype=float), np.asarray(closed, dtype=float)
    known = np.isfinite(gap)
    blink = np.zeros(gap.size, dtype=bool)
    if known.any():  # a clip whose frames measure no lid gap (no face, no eye points) has no blink
        blink[known] = gap[known] < BLINK_FRACTION * np.median(gap[known])
    raised, lags = 0, []
    episodes = _episodes(blink)
    for a, b in episodes:
        before = [k for k in range(a - 1, max(a - 1 - window, -1), -1) if not blink[k]]
        after = [k for k in range(b + 1, min(b + 1 + window, gap.size)) if not blink[k]]
        ref = closed[before + after]
        ref = ref[np.isfinite(ref)]
        run = [k for k in range(a, b + 1) if blink[k]]
        if ref.size:
            raised += int(np.sum(closed[run] > np.median(ref)))
        lags.append(_lag(gap, closed, a - window, b + window))
    n = int(blink.sum())
    shifts = [abs(x) for x in lags if x is not None]
    return {"blink_frames": n, "raised": raised, "raised_pct": 100.0 * raised / n if n else None,
            "episodes": [list(e) for e in episodes], "lags": lags, "max_abs_lag": max(shifts, default=None)}


def clip_semantics(rows: list, model: CandideModel, scheme_name: str) -> dict:
    """The units against their correlates across the frames of one tracked clip, and its blinks."""
    scheme = get_scheme(scheme_name, model)
    found = [(lm, r) for lm, r in (x for x in rows if x is not None)]
    if not found:
        return {"frames": len(rows), "with_face": 0, "scheme": scheme_name, "units": {},
                "blinks": blink_response(np.full(len(rows), np.nan), np.full(len(rows), np.nan)),
                "why": "no face in any frame: every correlate left out"}
    corr = [correlates(face_points(lm, scheme, r)) for lm, r in found]
    units = np.array([r.parameters.a for _, r in found])
    reported = _reported(model, [r for _, r in found])
    gap = np.array([c.get("lid_gap", math.nan) for c in corr])
    closed = units[:, model.animation_unit_ids.index("AUV6")]
    return {"frames": len(rows), "with_face": len(found), "scheme": scheme_name,
            "units": _unit_rows(model, units, corr, reported),
            "blinks": blink_response(gap, closed)}


def video_semantics(model: CandideModel, clips: Sequence[str] = CLIPS,
                    detectors: Sequence[str] = ("dlib", "mediapipe"),
                    warn: Callable[[str], None] | None = None,
                    progress: Callable[[int, int | None], None] | None = None,
                    experiment: Experiment | None = None) -> dict:
    """:func:`clip_semantics` of every clip with every detector (a detector not installed: one warning,
    left out); ``progress(frames, None)``: the frames tracked so far, of every clip; ``experiment``:
    research settings of the tracking fits."""
    from candidefit.photo.detectors import detector_scheme

    out: dict = {}
    done = 0
    for det in detectors:
        for clip in clips:
            try:
                rows = _clip_rows(clip, det, model, None if progress is None else
                                  lambda k, _n, at=done: progress(at + k, None), experiment)
                done += len(rows)
            except InputError as exc:
                if warn is not None:
                    warn(f"{clip} with {det} left out: {str(exc).removesuffix('; nothing written')}")
                continue
            out[f"{clip}/{det}"] = clip_semantics(rows, model, detector_scheme(det))
    return out


def _by_unit(sets: dict[str, dict]) -> dict[str, dict]:
    """``units.ID`` of the summary: the correlate, its expected sign and the Spearman ρ per data set."""
    out: dict[str, dict] = {}
    for name, rows in sets.items():
        for uid, row in rows.items():
            u = out.setdefault(uid, {"correlate": row.get("correlate"), "expected_sign": row.get("expected_sign"),
                                     "spearman": {}, "meets_target": {}})
            if row.get("correlate") is None:
                u["why"] = row["why"]
                continue
            u["spearman"][name] = row["spearman"]
            u["meets_target"][name] = row["meets_target"]
    return out


def run_semantics(model: CandideModel, faces: int | None = None, clips: Sequence[str] = CLIPS,
                  detectors: Sequence[str] = ("dlib", "mediapipe"), warn: Callable[[str], None] | None = None,
                  progress: Callable[[int, int | None], None] | None = None,
                  experiment: Experiment | None = None) -> dict:
    """``evaluate semantics``: :func:`muct_semantics` (``faces``: the first N), :func:`video_semantics`,
    the per-unit table ``units`` (reported units), the ties of each scheme and the units without a
    correlate; ``experiment``: research settings of the reported fits (docs/scripts/unit_preference.py)."""
    from candidefit.photo.imaging import count_video_frames
    from candidefit.util.paths import shared_dir

    t0 = time.perf_counter()
    frames = len(detectors) * sum(count_video_frames(shared_dir() / "videos" / f"{c}.mp4") for c in clips) \
        if progress is not None else 0
    fits = [0]  # one count on the bar: the MUCT fits, then the frames tracked

    def muct_step(k: int, n: int | None) -> None:
        fits[0] = n or 0
        progress(k, fits[0] + frames)  # type: ignore[misc]

    muct = muct_semantics(model, faces, None if progress is None else muct_step, experiment=experiment,
                          warn=warn or (lambda line: None))
    videos = video_semantics(model, clips, detectors, warn, None if progress is None else
                             lambda k, _n: progress(fits[0] + k, fits[0] + frames), experiment)
    sets = {"muct": muct["reported"], **{k: v["units"] for k, v in videos.items()}}
    ties = {}
    for name in ("ibug68", "ibug49", "muct68", "mediapipe468", "mediapipe478"):
        t = unit_ties(model, get_scheme(name, model))
        ids = model.animation_unit_ids
        ties[name] = {ids[n]: [{"unit": ids[j], "correlation": round(t.tied[j][1], 3)} for j in js]
                      for n, js in t.groups().items()}
    return {**provenance(model), "units": _by_unit(sets), "muct": muct, "videos": videos, "ties": ties,
            "no_correlate": NO_CORRELATE,
            "aflw2000": "left out: one photo per person, so there is no within-person reference",
            "target_abs_spearman": MIN_ABS_SPEARMAN, "wall_time_s": time.perf_counter() - t0}


def _num(v, fmt: str = "+.2f") -> str:
    return "–" if v is None else format(v, fmt)


def semantics_table(summary: dict) -> str:
    """The Markdown tables of :func:`run_semantics`: ρ per unit and data set (``*``: right sign and
    |ρ| ≥ 0.6; MUCT beside the paper's procedure), the blinks, the ties and the units without a correlate."""
    sets = ["muct"] + list(summary["videos"])
    fitted = summary["muct"]["fitted"]
    units = [[uid, u["correlate"], "+" if u["expected_sign"] > 0 else "−",
              *(_num(u["spearman"].get(s)) + ("*" if u["meets_target"].get(s) else "") for s in sets),
              _num(fitted.get(uid, {}).get("spearman"))] for uid, u in summary["units"].items() if u["correlate"]]
    blinks = [[k, b["blink_frames"], b["raised"], _num(b["raised_pct"], ".1f"),
               ", ".join("–" if x is None else str(x) for x in b["lags"])]
              for k, b in ((k, v["blinks"]) for k, v in summary["videos"].items())]
    m = summary["muct"]
    paper, rep = m["fitted_fit"], m["reported_fit"]
    ties = [[scheme, n, ", ".join(f"{j['unit']} ({j['correlation']:+.2f})" for j in js)]
            for scheme, groups in summary["ties"].items() for n, js in groups.items()]
    return "\n\n".join([
        markdown_table(["unit", "correlate", "sign", *sets, "MUCT, paper's fit"], units),
        markdown_table(["clip / detector", "blink frames", "raised", "%", "lags (frames)"], blinks),
        f"MUCT ({counted(m['faces'], 'face')}, {m['subjects']} subjects): mean MSE {paper['mean_mse_px2']:.3f} px² "
        f"(paper's fit) → {rep['mean_mse_px2']:.3f} (reported), fold-free {paper['fold_free_pct']:.2f}% → "
        f"{rep['fold_free_pct']:.2f}%",
        markdown_table(["scheme", "named unit", "tied units (column correlation)"], ties),
        markdown_table(["unit", "no landmark correlate: why"], list(summary["no_correlate"].items()))]) + "\n"


def write_semantics(summary: dict, out_dir: str | Path, command: str | None = None) -> list[Path]:
    """Write report.md and results.json of :func:`run_semantics` into ``out_dir``."""
    head = "# Unit semantics\n\n" + (f"`{command}`\n\n" if command else "")
    return commit_run(out_dir, "results.json", summary, {},
                      lambda plots: {"report.md": head + semantics_table(summary)})
