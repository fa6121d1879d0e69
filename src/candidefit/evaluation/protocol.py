"""The evaluation: every variant of the paper on synthetic, real and MUCT faces, one
:class:`FitRecord` per face and :class:`FitConfig` (a failed fit recorded, never dropped), summarised
by :func:`summarise`; the same results for any ``jobs`` (docs/research/code_notes.md defines the metrics)."""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from candidefit._version import versioned
from candidefit.errors import InputError, whole_number
from candidefit.evaluation.datafile import check_faces, fewer_faces
from candidefit.evaluation.identity import muct_identity
from candidefit.evaluation.muct_data import MUCT_SUBSETS, default_muct_path
from candidefit.evaluation.synthetic import SyntheticConfig, SyntheticGenerator, face_seeds
from candidefit.fit.fitter import Fitters
from candidefit.fit.fitting import fit_landmarks
from candidefit.fit.options import Experiment, FitOptions, get_method
from candidefit.fit.schemes import LandmarkScheme, get_scheme
from candidefit.fit.setup import prepare
from candidefit.fit.subsets import LAMBDA_C_DEFAULT, check_lambda_c
from candidefit.io.landmarks import read_landmarks
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.util.files import LANDMARK_MAX_BYTES, check_regular_file
from candidefit.util.jsonable import to_jsonable
from candidefit.util.paths import shared_dir
from candidefit.util.workers import check_jobs, map_in_workers, usable_cpus

__all__ = ["VARIANTS", "LAMBDA_T_SWEEP", "LAMBDA_C_SWEEP", "NOISE_SWEEP", "FitConfig", "FitRecord", "EvaluationConfig",
           "EvaluationResult", "RealFace", "real_faces", "fit_configs", "checked_variants", "evaluate_face",
           "run_evaluation", "summarise", "estimable_counts", "REAL_GROUPS"]

#: The paper's variants, in the issue's order.
VARIANTS = ("A6", "A6-WP", "A", "A-WP", "WP-S", "DLT", "DLT-S", "DLT-lambda", "DLT-S-lambda")
LAMBDA_T_SWEEP = (0.1, 1.0, 10.0, 100.0)
LAMBDA_C_SWEEP = (0.1, 0.2, 0.3, 0.5, 0.7, 0.9)
NOISE_SWEEP = (0.0, 0.5, 1.0, 2.0, 4.0)
LAMBDA_T_SWEEP_VARIANTS = ("DLT-S-lambda",)
LAMBDA_C_SWEEP_VARIANTS = ("DLT-S", "DLT-S-lambda")
NOISE_SWEEP_VARIANTS = ("A6-WP", "A-WP", "DLT-S", "DLT-S-lambda")
DATA_KINDS = ("synthetic", "real", "muct")
#: The groups of real faces, in report order.
REAL_GROUPS = ("annotated", "dlib")


# --- Configuration --------------------------------------------------------------------------------

@dataclass(frozen=True)
class FitConfig:
    """One fit per face: the variant and its settings (``lambda_t`` is None without a prior;
    ``noise_px`` is None on real data)."""

    variant: str
    lambda_t: float | None
    lambda_c: float
    noise_px: float | None

    @classmethod
    def make(cls, variant: str, lambda_t: float, lambda_c: float, noise_px: float | None) -> FitConfig:
        m = get_method(variant)
        return cls(m.name, float(lambda_t) if m.prior else None, float(lambda_c),
                   None if noise_px is None else float(noise_px))


@dataclass(frozen=True)
class EvaluationConfig:
    """The experiment (defaults: the synthetic protocol): ``data`` synthetic, real or muct; the main
    table's ``noise_px``, ``lambda_t``, ``lambda_c``; ``images`` and ``detect`` (the ``dlib`` group) on
    real data; ``muct`` (the CSV), ``subset`` and ``faces`` (the first N) on MUCT."""

    data: str = "synthetic"
    trials: int = 200
    seed: int = 0
    noise_px: float = 1.0
    landmarks: str = "ibug68"
    lambda_t: float = 10.0
    lambda_c: float = LAMBDA_C_DEFAULT
    variants: tuple[str, ...] = VARIANTS
    jobs: int = 1
    images: Path | None = None
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    sweeps: bool = True
    lambda_t_sweep: tuple[float, ...] = LAMBDA_T_SWEEP
    lambda_c_sweep: tuple[float, ...] = LAMBDA_C_SWEEP
    noise_sweep: tuple[float, ...] = NOISE_SWEEP
    detect: bool = True
    muct: Path | None = None
    subset: str = "all"
    faces: int | None = None

    def validated(self) -> EvaluationConfig:
        """Refuse nonsensical options with one :class:`InputError` line naming the option."""
        if self.data not in DATA_KINDS:
            raise InputError(f"data must be synthetic, real or muct, got {self.data!r}", param="data")
        if self.data == "muct":
            return self._validated_muct()
        whole_number(self.trials, "trials")
        whole_number(self.seed, "seed", least=0)
        if self.landmarks not in ("ibug68", "all"):
            raise InputError(f"landmarks must be ibug68 or all, got {self.landmarks!r}", param="landmarks")
        if self.data == "real" and self.landmarks != "ibug68":
            raise InputError("landmarks all needs synthetic data (the .pts annotations have 68 points)",
                             param="landmarks")
        self._check_weights()
        check_jobs(self.jobs)  # the one check of jobs (candidefit.util.workers)
        names = checked_variants(self.variants)
        images = self.images
        if self.data == "real":
            images = Path(images) if images is not None else shared_dir() / "images"
            if not images.is_dir():
                raise InputError("images: not a directory", images, param="images")
        syn = replace(self.synthetic, noise_px=float(self.noise_px)).validated()
        return replace(self, variants=names, images=images, synthetic=syn,
                       lambda_t=float(self.lambda_t), lambda_c=float(self.lambda_c), noise_px=float(self.noise_px))

    def _check_weights(self) -> None:
        """λ_t, the noise, λ_c and the sweeps' values: one InputError naming the first bad one."""
        for name, v in [("lambda_t", self.lambda_t), ("noise_px", self.noise_px)] + [
                (sweep, x) for sweep in ("lambda_t_sweep", "noise_sweep") for x in getattr(self, sweep)]:
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v}", param=name)

        for name, v in (("lambda_c", self.lambda_c),) + tuple(("lambda_c_sweep", x) for x in self.lambda_c_sweep):
            try:
                check_lambda_c(v)  # the one check of λ_c, in (0, 1] as for fit and subsets
            except InputError as exc:
                raise InputError(exc.message.replace("lambda_c", name, 1), param=name) from None

    def _validated_muct(self) -> EvaluationConfig:
        """The MUCT options: scheme muct68, no sweeps, an existing file, a known subset."""
        if self.landmarks not in ("ibug68", "muct68"):  # ibug68: the option's default
            raise InputError(f"landmarks must be muct68 for MUCT data, got {self.landmarks}", param="landmarks")
        if self.subset not in MUCT_SUBSETS:
            raise InputError(f"subset must be one of {', '.join(MUCT_SUBSETS)}, got {self.subset!r}", param="subset")
        check_faces(self.faces)
        muct = Path(self.muct) if self.muct is not None else default_muct_path()
        try:  # the check every reader of a user's file makes: missing, a FIFO, a folder ... refused at once
            check_regular_file(muct, LANDMARK_MAX_BYTES, "MUCT landmark")
        except InputError as exc:
            raise InputError(f"muct: {exc.message}", muct, param="muct") from None
        # the options shared with the other data kinds (λ_t, λ_c, jobs, variants) are checked as usual
        checked = replace(self, data="synthetic", landmarks="ibug68", muct=None, images=None).validated()
        return replace(checked, data="muct", landmarks="muct68", muct=muct, sweeps=False, detect=False, images=None)

    def to_dict(self) -> dict:
        d = to_jsonable(asdict(self))  # tuples as lists, the synthetic ranges as a dict
        d.update({k: None if d[k] is None else str(d[k]) for k in ("images", "muct")})
        synthetic = d.pop("synthetic")  # last, as the reports have it
        d["synthetic"] = synthetic if self.data == "synthetic" else None
        return d


def checked_variants(variants: Sequence[str]) -> tuple[str, ...]:
    """The canonical names of ``variants``, each once (an unknown or no variant: one :class:`InputError`
    line naming ``variants``)."""
    if not variants:
        raise InputError("variants: give at least one variant", param="variants")
    names = []
    for variant in variants:
        try:
            names.append(get_method(variant).name)
        except InputError:
            raise InputError(f"variants: unknown variant {variant!r}; choose from {', '.join(VARIANTS)}",
                             param="variants") from None
    return tuple(dict.fromkeys(names))


def fit_configs(config: EvaluationConfig) -> list[FitConfig]:
    """Every distinct fit run per face: the main table, then the sweeps (duplicates removed)."""
    noise = config.noise_px if config.data == "synthetic" else None
    main = [FitConfig.make(v, config.lambda_t, config.lambda_c, noise) for v in config.variants]
    return list(dict.fromkeys(main + [c for *_, c in _sweep_points(config)]))


def _sweep_points(config: EvaluationConfig):
    """``(sweep, key, variant, value, FitConfig)`` per sweep point (noise: synthetic faces only; MUCT: none)."""
    if not config.sweeps or config.data == "muct":
        return
    main = {"lambda_t": config.lambda_t, "lambda_c": config.lambda_c,
            "noise_px": config.noise_px if config.data == "synthetic" else None}
    for sweep, key, variants in (("lambda_t", "lambda_t", LAMBDA_T_SWEEP_VARIANTS),
                                 ("lambda_c", "lambda_c", LAMBDA_C_SWEEP_VARIANTS),
                                 ("noise", "noise_px", NOISE_SWEEP_VARIANTS)):
        if main[key] is None:  # the noise sweep on real faces
            continue
        for v in variants:
            for x in getattr(config, f"{sweep}_sweep"):
                yield sweep, key, v, x, FitConfig.make(v, **{**main, key: x})


# --- Faces and records ----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class RealFace:
    """A real photograph's feature points: ``landmarks`` (n_points, 2) in scheme order (the members
    :func:`evaluate_face` asks of a face, as :class:`~candidefit.evaluation.synthetic.SyntheticFace`)."""

    name: str
    landmarks: np.ndarray
    image_size: tuple[int, int] | None
    group: str = "annotated"

    def landmarks_at(self, noise_px: float) -> np.ndarray:
        """The face's own points (a sweep's noise is added to synthetic faces only)."""
        return self.landmarks

    def fit_keywords(self) -> dict[str, Any]:
        """No fit option of its own: the defaults, as a user fits a photo."""
        return {}

    def truth_metrics(self, res, model: CandideModel, scheme: LandmarkScheme, landmarks: np.ndarray) -> dict:
        """None: a real face has no ground truth."""
        return {}


@dataclass(frozen=True)
class FitRecord:
    """The metrics of one fit of one face (None where not applicable or the fit failed)."""

    face: int
    face_name: str
    group: str
    variant: str
    lambda_t: float | None
    lambda_c: float
    noise_px: float | None
    ok: bool
    error: str | None = None
    mse_px2: float | None = None
    noise_floor: float | None = None
    e_flip: int | None = None
    e_flipw: float | None = None
    estimated_animation_units: int | None = None
    estimated_shape_units: int | None = None
    shape_subsets: int | None = None
    animation_subsets: int | None = None
    time_ms: float | None = None
    iterations: int | None = None
    converged: bool | None = None
    vertex_mse: float | None = None
    neutral_vertex_mse: float | None = None
    shape_param_rmse: float | None = None
    animation_param_rmse: float | None = None
    yaw: float | None = None
    pitch: float | None = None
    roll: float | None = None
    shape: tuple[float, ...] | None = field(default=None, repr=False)
    animation: tuple[float, ...] | None = field(default=None, repr=False)

    #: Fields too long for a CSV cell (the parameter vectors).
    VECTOR_FIELDS = ("shape", "animation")

    @property
    def config(self) -> FitConfig:
        return FitConfig(self.variant, self.lambda_t, self.lambda_c, self.noise_px)

    def to_dict(self) -> dict:
        return asdict(self)


def _params_of(res) -> dict:
    """Pose (degrees; NaN without one) and parameters of a fit, NaN for the units it did not estimate."""
    pose, p = res.pose, res.parameters
    yaw, pitch, roll = (math.nan,) * 3 if pose is None else (pose.yaw, pose.pitch, pose.roll)
    shape, anim = (np.where(np.isin(np.arange(x.size), list(est)), x, np.nan)
                   for x, est in ((p.s, p.estimated_shape), (p.a, p.estimated_animation)))
    return {"yaw": yaw, "pitch": pitch, "roll": roll, "shape": tuple(shape.tolist()), "animation": tuple(anim.tolist())}


def evaluate_face(face, configs: Sequence[FitConfig], model: CandideModel, scheme: LandmarkScheme,
                  index: int, fit: Callable = fit_landmarks, with_params: bool = False) -> list[FitRecord]:
    """Every configuration's record of one face (a fit that raises: a failed record with its message);
    ``with_params``: with the head pose and the parameters (MUCT)."""
    out = []
    for c in configs:
        base: dict[str, Any] = dict(face=index, face_name=face.name, group=face.group, variant=c.variant,
                                    lambda_t=c.lambda_t, lambda_c=c.lambda_c, noise_px=c.noise_px)
        landmarks = face.landmarks_at(c.noise_px)
        kw = face.fit_keywords() | ({} if c.lambda_t is None else {"lambda_t": c.lambda_t})
        t0 = time.perf_counter()
        try:
            res = fit(landmarks, scheme, model, image_size=face.image_size, method=c.variant,  # the paper's units
                      lambda_c=c.lambda_c, experiment=Experiment(untied_units=True), **kw)
            elapsed = time.perf_counter() - t0
            extra = _params_of(res) if with_params else {}
            extra.update(face.truth_metrics(res, model, scheme, landmarks))
            g, p = res.diagnostics, res.parameters
            rec = FitRecord(**base, ok=True, mse_px2=float(g.mse_px2), e_flip=int(g.e_flip), e_flipw=float(g.e_flipw),
                            estimated_animation_units=len(p.estimated_animation),
                            estimated_shape_units=len(p.estimated_shape), shape_subsets=len(p.shape_subsets),
                            animation_subsets=len(p.animation_subsets), time_ms=1000.0 * elapsed,
                            iterations=int(g.iterations), converged=bool(g.converged), **extra)
        except Exception as exc:  # noqa: BLE001 - every failure is counted, never dropped
            msg = f"{type(exc).__name__}: {exc}".splitlines()[0] if str(exc) else type(exc).__name__
            rec = FitRecord(**base, ok=False, error=msg, time_ms=1000.0 * (time.perf_counter() - t0))
        out.append(rec)
    return out


def folder_photos(folder: Path, warn: Callable[[str], None]) -> list[Path]:
    """The photos of ``folder`` sorted by name, not candidefit's own outputs; the other files (but each
    photo's ``.pts``, hidden files and ``README*``) named in one line to ``warn``."""
    from candidefit.photo.imaging import is_image_name, skipped_files_line
    from candidefit.photo.outputs import is_output_image

    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and not p.name.startswith(".") and not is_output_image(p.name))
    photos = [p for p in files if is_image_name(p.name)]
    used = set(photos) | {p.with_suffix(".pts") for p in photos}
    others = [p.name for p in files if p not in used and not p.name.upper().startswith("README")]
    note = skipped_files_line(folder, others, "not a photo or a photo's .pts")
    if note is not None:
        warn(note)
    return photos


def _real_detector(detector, warn):
    """The detector of :func:`real_faces` (``"auto"``: dlib's) and whether images can be read;
    None, with one warning line, when dlib or OpenCV is missing."""
    from importlib.util import find_spec

    from candidefit.photo.detect import INSTALL_HINT

    if detector == "auto":
        try:
            from candidefit.photo.detect import DlibDetector

            detector = DlibDetector()
        except InputError as exc:
            warn(f"dlib group skipped: {exc}")
            detector = None
    can_read = find_spec("cv2") is not None  # without OpenCV: annotations only, no image sizes
    if detector is not None and not can_read:
        warn(f"dlib group skipped: reading images needs OpenCV: {INSTALL_HINT}")
        detector = None
    return detector, can_read


def real_faces(images: Path, scheme: LandmarkScheme, detector="auto",
               warn: Callable[[str], None] | None = None) -> list[RealFace]:
    """The ``annotated`` faces of a folder's photos (each ``.pts``), then the ``dlib`` group (every face
    ``detector`` finds, "auto": dlib's, None: none); InputError for a malformed ``.pts`` or no annotation."""
    from candidefit.photo.detect import MIN_SCORE_DEFAULT, select_faces
    from candidefit.photo.imaging import read_image

    warn = warn if warn is not None else (lambda msg: warnings.warn(msg, stacklevel=3))
    detector, can_read = _real_detector(detector, warn)
    annotated, detected = [], []
    for img in folder_photos(Path(images), warn):
        pts = img.with_suffix(".pts")
        image = None
        if can_read:
            try:
                image = read_image(img)
            except InputError as exc:
                warn(f"skipping {img}: {exc.message}")
                continue
        size = None if image is None else (int(image.shape[1]), int(image.shape[0]))
        if pts.is_file():
            lm = read_landmarks(pts, n_points=scheme.n_points)
            annotated.append(RealFace(img.name, lm, size, "annotated"))
        if detector is not None and image is not None:
            try:
                found = select_faces(detector.detect(image), MIN_SCORE_DEFAULT, all_faces=True)
            except InputError as exc:
                warn(f"no dlib faces from {img}: {exc.message}")
                found = []
            detected += [RealFace(f"{img.name}#{k}", np.asarray(det.landmarks, dtype=float), size, "dlib")
                         for k, det in enumerate(found)]
    if not annotated:
        raise InputError("images: no annotated photo in the folder (an image with its .pts annotation beside it)",
                         images, param="images")
    return annotated + detected


# --- Running --------------------------------------------------------------------------------------

class _EvaluationWorker:
    """A worker's model, Fitters and the generator of its synthetic faces (made at the first one)."""

    def __init__(self, model: CandideModel, scheme: LandmarkScheme, synthetic: SyntheticConfig | None = None):
        self.model, self.scheme, self.synthetic = model, scheme, synthetic
        self.fitters = Fitters(model)

    @cached_property
    def generator(self) -> SyntheticGenerator:
        return SyntheticGenerator(self.model, self.scheme, self.synthetic)


def _run_task(worker: _EvaluationWorker, task) -> tuple[int, list[FitRecord]]:
    """``(index, records)`` of a task ``(kind, index, payload, scheme, configs)``."""
    kind, index, payload, scheme, configs = task
    face = worker.generator.face(payload, index) if kind == "synthetic" else payload
    return index, evaluate_face(face, configs, worker.model, scheme, index, fit=worker.fitters.fit_landmarks,
                                with_params=kind == "muct")


def _muct_tasks(config: EvaluationConfig, scheme: LandmarkScheme, configs, warn) -> tuple[list, dict]:
    """The MUCT faces as tasks (each with its sub-scheme) and the data's ``info`` for the summary."""
    from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE, paper_protocol_faces, read_muct, select_faces

    min_pairs = max(6 if get_method(v).camera == "projective" else 4 for v in config.variants)
    data = read_muct(config.muct, scheme, min_pairs=min_pairs, warn=warn)
    faces = select_faces(data.faces, config.subset, config.faces)
    chosen = {f.name for f in faces}
    protocol = [f.name for f in paper_protocol_faces(data.faces) if f.name in chosen]
    tasks = [("muct", i, RealFace(f.name, f.landmarks, MUCT_IMAGE_SIZE, f.info.camera),
              f.scheme(scheme), configs) for i, f in enumerate(faces)]
    # faces with the same available points share one prepared setup: run them together
    tasks.sort(key=lambda t: (len(t[3]), tuple(t[3].point_indices.tolist()), t[1]))
    info = {"path": str(data.path), "skipped": [str(s) for s in data.skipped], "protocol": protocol,
            "rows": len(data.faces) + len(data.skipped)}
    return tasks, info


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children (the workers), s."""
    return sum(os.times()[:4])


def _load_average() -> float | None:
    """The 1-minute load average (None where the system has none)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def provenance(model: CandideModel) -> dict:
    """What made a run, at the top of its JSON: ``candidefit_version`` and the model's ``model_fingerprint``."""
    return versioned({"model_fingerprint": model.fingerprint})


def collecting(warn: Callable[[str], None] | None) -> tuple[list[str], Callable[[str], None]]:
    """A list of warning lines and a function that appends a line to it and passes it on to ``warn``."""
    lines: list[str] = []

    def collect(msg: str) -> None:
        lines.append(msg)
        if warn is not None:
            warn(msg)
    return lines, collect


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """Records of a run (ordered by face, then configuration) and their summary."""

    config: EvaluationConfig
    records: tuple[FitRecord, ...]
    summary: dict


def run_evaluation(config: EvaluationConfig, model: CandideModel | None = None,
                   progress: Callable[..., None] | None = None, detector="auto",
                   warn: Callable[[str], None] | None = None) -> EvaluationResult:
    """Run the experiment: ``progress(done, total)`` per face (MUCT: then ``progress(done, total,
    "identity transfer")`` per shot); ``detector``: the ``dlib`` group's; ``warn``: each warning line."""
    t0 = time.perf_counter()
    cpu0, load0 = _cpu_seconds(), _load_average()
    config = config.validated()
    model = given_model(model)
    scheme = get_scheme(config.landmarks, model)
    configs = fit_configs(config)
    warnings_, _warn = collecting(warn)
    muct_info = None
    tasks: list[tuple]
    if config.data == "synthetic":
        tasks = [("synthetic", i, ss, scheme, configs)
                 for i, ss in enumerate(face_seeds(config.seed, config.trials))]
    elif config.data == "muct":
        tasks, muct_info = _muct_tasks(config, scheme, configs, _warn)
        where = f"subset {config.subset} of {muct_info['path']}"
        config = replace(config, faces=fewer_faces(config.faces, len(tasks), where, _warn))
    else:
        assert config.images is not None  # validated() sets it for real data
        faces = real_faces(config.images, scheme, detector if config.detect else None, _warn)
        tasks = [("real", i, f, scheme, configs) for i, f in enumerate(faces)]
    total = len(tasks)
    worker = _EvaluationWorker(model, scheme, config.synthetic)
    # one face per chunk: a face's task is tens of fits, and the progress goes face by face
    done = map_in_workers(_run_task, tasks, min(config.jobs, total, usable_cpus()), state=worker,
                          chunk_size=1, progress=progress, warm_up=True)
    results: dict[int, list[FitRecord]] = dict(done)
    records = tuple(r for i in sorted(results) for r in results[i])
    if muct_info is not None:
        from candidefit.evaluation.muct import muct_targets, summarise_muct

        summary = summarise_muct(records, config, model, muct_info)
        identity_progress = None if progress is None else (lambda d, t: progress(d, t, "identity transfer"))
        summary["identity_transfer"] = muct_identity(config, model, identity_progress)  # issue 23
    else:
        summary = summarise(records, config, model)
    summary["warnings"] = warnings_
    summary["wall_time_s"] = time.perf_counter() - t0
    if muct_info is not None:  # the machine may be shared: the CPU time of this process and its workers, the load
        summary.update(cpu_time_s=_cpu_seconds() - cpu0, load_average={"start": load0, "end": _load_average()})
        summary["targets"] = muct_targets(summary, records)
    return EvaluationResult(config, records, {**provenance(model), **summary})


# --- Summaries ------------------------------------------------------------------------------------

def stat(fn: Callable, values) -> float | None:
    """``fn`` of ``values`` as a float; None without values or for a non-finite result."""
    x = np.asarray(values, dtype=float)
    y = float(fn(x)) if x.size else math.nan
    return y if math.isfinite(y) else None


def _stats(recs: Sequence[FitRecord], synthetic: bool) -> dict:
    ok = [r for r in recs if r.ok]
    mse = [r.mse_px2 for r in ok]
    flips = np.array([r.e_flip for r in ok], dtype=float)
    flipw = [r.e_flipw for r in ok]
    first = ok[0] if ok else None
    d: dict[str, Any] = {
        "faces": len(recs), "failed": len(recs) - len(ok),
        "errors": sorted({r.error for r in recs if not r.ok and r.error is not None}),  # failed: has one
        "mse_px2": stat(np.mean, mse), "mse_px2_median": stat(np.median, mse), "e_flip_mean": stat(np.mean, flips),
        "e_flip_max": None if not ok else int(flips.max()), "e_flip_trial_fraction": stat(np.mean, flips > 0),
        "e_flipw_mean": stat(np.mean, flipw), "e_flipw_max": stat(np.max, flipw),
        "e_flipw_trial_fraction": stat(np.mean, np.array(flipw) > 0),
        **{k: getattr(first, k, None) for k in ("estimated_animation_units", "estimated_shape_units", "shape_subsets",
                                                "animation_subsets")},
        "time_ms_median": stat(np.median, [r.time_ms for r in ok]),
        "converged_fraction": stat(np.mean, [bool(r.converged) for r in ok])}
    if synthetic:
        d["noise_floor"] = stat(np.mean, [r.noise_floor for r in ok])
        d["mse_to_noise_floor"] = (d["mse_px2"] / d["noise_floor"]) if ok and d["noise_floor"] else None
        d["vertex_mse"] = stat(np.mean, [r.vertex_mse for r in ok])
        d["vertex_mse_median"] = stat(np.median, [r.vertex_mse for r in ok])
        for k in ("neutral_vertex_mse", "shape_param_rmse", "animation_param_rmse"):
            d[k] = stat(np.mean, [getattr(r, k) for r in ok])
    return d


def estimable_counts(model: CandideModel, schemes=("ibug68", "ibug49", "all"),
                     lambda_c: float = LAMBDA_C_DEFAULT) -> dict:
    """Estimable action/shape units and the number of subsets per landmark scheme."""
    out = {}
    for name in schemes:
        setup = prepare(model, get_scheme(name, model), FitOptions(method="DLT-S-lambda", lambda_c=lambda_c))
        out[name] = {"pairs": int(setup.vertex_indices.size), "animation_units": len(setup.animation_split.estimable),
                     "shape_units": len(setup.shape_split.estimable),
                     "animation_subsets": len(setup.animation_split.subsets),
                     "shape_subsets": len(setup.shape_split.subsets)}
    return out


def _pct_lower(a, b):
    """How much lower ``b`` is than ``a``, in percent of ``a``."""
    if a is None or b is None or a == 0:
        return None
    return 100.0 * (a - b) / a


def _block(records: Sequence[FitRecord], config: EvaluationConfig) -> dict:
    """Main table, sweeps and comparison of a set of records (all faces, or one group)."""
    synthetic = config.data == "synthetic"
    noise = config.noise_px if synthetic else None

    def at_config(c: FitConfig) -> list:
        return [r for r in records if r.config == c]

    def at(v: str) -> list:
        return at_config(FitConfig.make(v, config.lambda_t, config.lambda_c, noise))

    main = {v: _stats(at(v), synthetic) for v in config.variants}
    sweeps: dict = {}
    for sweep, key, v, x, c in _sweep_points(config):
        sweeps.setdefault(sweep, {}).setdefault(v, []).append({key: x, **_stats(at_config(c), synthetic)})
    return {"faces": [r.face_name for r in at(records[0].variant)] if records else [], "variants": main,
            "sweeps": sweeps, "comparison": _comparison(main, at, synthetic)}


def summarise(records: Sequence[FitRecord], config: EvaluationConfig, model: CandideModel) -> dict:
    """The JSON object of ``candidefit evaluate synthetic --json`` (docs/evaluation.md): ``variants``, ``sweeps``
    and ``comparison`` over all faces, on real data also per group in ``groups``."""
    synthetic = config.data == "synthetic"
    block = _block(records, config)
    out = {"data": config.data, "trials": len({r.face for r in records}), "seed": config.seed,
           "landmarks": config.landmarks, "noise_px": config.noise_px if synthetic else None,
           "lambda_t": config.lambda_t, "lambda_c": config.lambda_c, "jobs": config.jobs, "config": config.to_dict(),
           "faces": block["faces"], "variants": block["variants"], "failed": int(sum(not r.ok for r in records)),
           "fits": len(records), "estimable": estimable_counts(model, lambda_c=config.lambda_c),
           "sweeps": block["sweeps"], "comparison": block["comparison"]}
    if not synthetic:
        present = [g for g in REAL_GROUPS if any(r.group == g for r in records)]
        present += sorted({r.group for r in records} - set(present))
        out["groups"] = {g: _block([r for r in records if r.group == g], config) for g in present}
    return out


def _comparison(main: dict, at: Callable[[str], list], synthetic: bool) -> dict:
    """DLT-S-λ vs A6-WP (``at(variant)``: its main records); on synthetic faces the lowest ``vertex_mse``."""
    out: dict = {}
    if "DLT-S-lambda" in main and "A6-WP" in main:
        ours, base = main["DLT-S-lambda"], main["A6-WP"]
        a, b = ({r.face: r for r in at(v)} for v in ("A6-WP", "DLT-S-lambda"))
        both = [i for i in a if i in b and a[i].ok and b[i].ok]
        out["dlt_s_lambda_vs_a6_wp"] = {
            "mse_reduction_pct": _pct_lower(base["mse_px2"], ours["mse_px2"]),
            "e_flip_reduction_pct": _pct_lower(base["e_flip_mean"], ours["e_flip_mean"]),
            "mse_lower_on_faces": int(sum(b[i].mse_px2 < a[i].mse_px2 for i in both)),
            "e_flip_lower_or_equal_on_faces": int(sum(b[i].e_flip <= a[i].e_flip for i in both)),
            "faces_compared": len(both),
            "paper": {"mse": [98.95, 9.42], "e_flip": [19.68, 1.05]},
        }
    if synthetic:
        vm = {v: s.get("vertex_mse") for v, s in main.items() if s.get("vertex_mse") is not None}
        out["lowest_vertex_mse"] = min(vm, key=lambda v: vm[v]) if vm else None
    return out
