"""The prior study: every prior of :data:`candidefit.fit.prior.PRIORS` over a ``λ_t`` sweep with
DLT-S-λ (and :data:`CONTINUATIONS`, :data:`SHAPE_RIDGE`), beside A6-WP and DLT, on MUCT and synthetic
faces; :func:`write_prior_study` writes the JSON, table and Pareto plot (docs/research/code_notes.md)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import whole_number
from candidefit.evaluation.consistency import mirror_unit_pairs, unmirrored_shapes
from candidefit.evaluation.muct_data import paper_protocol_faces, read_muct
from candidefit.evaluation.protocol import provenance
from candidefit.evaluation.report import _plt, _save, commit_run, markdown_table
from candidefit.evaluation.synthetic import (
    SyntheticConfig,
    SyntheticGenerator,
    face_seeds,
    max_displacement,
    vertex_mse,
)
from candidefit.fit.fitter import Fitters
from candidefit.fit.options import Experiment
from candidefit.fit.schemes import get_scheme, muct68
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.util.workers import check_jobs, map_in_workers

__all__ = ["StudyConfig", "PRIOR_SWEEPS", "CONTINUATIONS", "SHAPE_RIDGE", "SHAPE_RIDGE_SETTING", "REFERENCES",
           "study_configs", "identity_spread", "identity_icc", "run_prior_study", "study_table", "write_prior_study"]

#: The λ_t sweep of each prior (FitOptions.prior, λ_t values).
PRIOR_SWEEPS: dict[str, tuple[float, ...]] = {"normals": (1.0, 3.0, 5.0, 10.0, 20.0, 30.0),
                                              "normals-hinge": (2.0, 3.0, 5.0, 7.0, 10.0), "area-normals": (3.0, 10.0),
                                              "turn-hinge": (100.0, 300.0)}
#: λ_t continuations (prior, start λ_t, lambda_floor).
CONTINUATIONS: tuple[tuple[str, float, float], ...] = (("normals", 30.0, 3.0),)
#: The shape ridge (Experiment.lambda_s): (prior, λ_t, β, λ_s); the row with λ_s = 1500 is
#: SHAPE_RIDGE_SETTING.
SHAPE_RIDGE: tuple[tuple[str, float, float | None, float], ...] = (
    ("normals-hinge", 4.5, 10.0, 0.0), ("normals-hinge", 4.5, 10.0, 500.0),
    ("normals-hinge", 4.5, 10.0, 1500.0), ("normals-hinge", 4.5, 10.0, 3000.0),
    ("normals", 5.0, None, 1000.0),
)
#: A shape-ridge setting (``options`` and ``experiment`` of a Fitter) for a closer 2D fit with the shape
#: held steadier; not the default (docs/research/priors.md says why).
SHAPE_RIDGE_SETTING = {"options": {"prior": "normals-hinge", "lambda_t": 4.5},
                       "experiment": Experiment(lambda_s=1500.0, hinge_weight=10.0, untied_units=True)}
#: The reference methods, without a prior.
REFERENCES = ("A6-WP", "DLT")


@dataclass(frozen=True)
class StudyConfig:
    """One row of the study: a method, and for DLT-S-λ the prior, its weight, (for the λ_t
    continuation) the lowest weight ``lambda_floor``, the shape ridge's weight ``lambda_s`` and
    the hinge weight ``β`` of ``normals-hinge``."""

    label: str
    method: str
    prior: str | None = None
    lambda_t: float | None = None
    lambda_floor: float | None = None
    lambda_s: float = 0.0
    prior_hinge_weight: float | None = None

    def options(self) -> dict:
        """Keyword arguments of :meth:`~candidefit.fit.fitter.Fitters.fit_landmarks`: every prior option
        given, the units untied as ``evaluate muct`` fits them."""
        kw: dict[str, Any] = {"method": self.method, "experiment": Experiment(
            self.lambda_floor, self.lambda_s, self.prior_hinge_weight, untied_units=True)}
        if self.prior is not None:
            kw.update(prior=self.prior, lambda_t=self.lambda_t)
        return kw


def study_configs(sweeps: dict[str, Sequence[float]] | None = None) -> list[StudyConfig]:
    """The references, every prior over its λ_t sweep, the continuations, then the shape ridge."""
    chosen: Mapping[str, Sequence[float]] = PRIOR_SWEEPS if sweeps is None else sweeps
    out = [StudyConfig(m, m) for m in REFERENCES]
    for prior, lams in chosen.items():
        out += [StudyConfig(f"{prior} λ_t={lt:g}", "DLT-S-lambda", prior, float(lt)) for lt in lams]
    out += [StudyConfig(f"{prior} λ_t={lt:g}→{lf:g}", "DLT-S-lambda", prior, lt, lf) for prior, lt, lf in CONTINUATIONS]
    out += [StudyConfig(f"{prior} λ_t={lt:g}" + (f" β={b:g}" if prior == "normals-hinge" else "") + f" λ_s={ls:g}",
                        "DLT-S-lambda", prior, lt, lambda_s=ls, prior_hinge_weight=b)
            for prior, lt, b, ls in SHAPE_RIDGE]
    return out


def identity_spread(shapes: np.ndarray, subjects: Sequence, scale: np.ndarray | None = None) -> float:
    """``√(mean_subject Σ_j var_within(s_j) / Σ_j var_between(s̄_j))`` of the ``shapes`` (F, 14) by
    ``subjects``, each unit times ``scale`` if given: 0 when a subject's images give one shape, 1
    when they vary as much as the subjects do, NaN with fewer than two subjects."""
    S = np.asarray(shapes, dtype=float) * (1.0 if scale is None else np.asarray(scale))
    subj = np.asarray(subjects)
    names = sorted(set(subj.tolist()))
    if len(names) < 2:
        return float("nan")
    within = np.mean([np.sum(S[subj == s].var(axis=0)) for s in names])
    between = np.sum(np.array([S[subj == s].mean(axis=0) for s in names]).var(axis=0))
    return float(math.sqrt(within / between)) if between > 0 else float("nan")


def identity_icc(shapes: np.ndarray, subjects: Sequence) -> float:
    """Mean over the varying shape units of ``σ_b²/(σ_b² + σ_w²)`` (the variance of the subjects' means,
    the mean variance within a subject); NaN with fewer than two subjects."""
    S = np.asarray(shapes, dtype=float)
    subj = np.asarray(subjects)
    names = sorted(set(subj.tolist()))
    if len(names) < 2:
        return float("nan")
    within = np.mean([S[subj == s].var(axis=0) for s in names], axis=0)
    between = np.array([S[subj == s].mean(axis=0) for s in names]).var(axis=0)
    total = within + between
    ok = total > 0
    return float(np.mean(between[ok] / total[ok])) if ok.any() else float("nan")


# --- Running --------------------------------------------------------------------------------------

class _StudyWorker:
    """A study worker's ``state`` (:func:`~candidefit.util.workers.map_in_workers`): model, faces, Fitters, mirror."""

    def __init__(self, model: CandideModel, subject_step: int, trials: int, seed: int, muct_path, n_frontal: int):
        self.model = model
        self.muct = muct68()
        faces = read_muct(muct_path, scheme=self.muct, warn=lambda msg: None).faces  # skipped rows: not ours
        self.frontal = paper_protocol_faces(faces, n_frontal)
        keep = set(sorted({f.info.subject for f in faces})[::subject_step])
        self.cameras = [f for f in faces if f.info.subject in keep]
        self.ibug = get_scheme("ibug68", model)
        self.synthetic = SyntheticGenerator(model, self.ibug, SyntheticConfig()).faces(face_seeds(seed, trials))
        self.fitters = Fitters(model)
        self.mirror = mirror_unit_pairs(model)

    def fit_muct(self, face, kw):
        """The fit of one MUCT face with the options ``kw``, as the MUCT evaluation fits it: the
        sub-scheme of its available points, the others NaN (a 0,0 point would count in the face size)."""
        return self.fitters.fit_landmarks(face.landmarks, face.scheme(self.muct), self.model,
                                          image_size=face.image_size, **kw)


def _mse_fold_free(name: str, results) -> dict:
    return {f"{name}_mse": float(np.mean([r.diagnostics.mse_px2 for r in results])),
            f"{name}_fold_free": float(np.mean([r.diagnostics.e_flip == 0 for r in results]))}


def _run_config(d: _StudyWorker, config: StudyConfig) -> dict:
    """The measures (module docstring) of one configuration, on the worker's faces."""
    model, kw = d.model, config.options()
    t0 = time.perf_counter()
    frontal = [d.fit_muct(f, kw) for f in d.frontal]
    cams = [d.fit_muct(f, kw) for f in d.cameras]
    syn = [d.fitters.fit_landmarks(f.landmarks, d.ibug, model, image_size=f.image_size, contour=f.contour, **kw)
           for f in d.synthetic]
    used = model.used_vertices
    ds = max_displacement(model.S, model.n_vertices)
    shapes = unmirrored_shapes([r.parameters.s for r in cams], [f.info.mirrored for f in d.cameras], d.mirror)
    subjects = [f.info.subject for f in d.cameras]
    return {**asdict(config), "frontal_mse_per_face": [r.diagnostics.mse_px2 for r in frontal],
            **_mse_fold_free("frontal", frontal),
            "frontal_e_flip_mean": float(np.mean([r.diagnostics.e_flip for r in frontal])),
            **_mse_fold_free("cameras", cams),
            "identity_spread": identity_spread(shapes, subjects, ds), "identity_icc": identity_icc(shapes, subjects),
            **_mse_fold_free("synthetic", syn), "vertex_mse": float(np.mean(
                [vertex_mse(r.mesh.v_hat[used], f.v_true[used]) for f, r in zip(d.synthetic, syn, strict=True)])),
            "time_ms_median": 1000.0 * float(np.median([r.diagnostics.time_s for r in frontal + cams])),
            "wall_s": time.perf_counter() - t0}


def run_prior_study(model: CandideModel | None = None, configs: Sequence[StudyConfig] | None = None,
                    subject_step: int = 8, trials: int = 100, seed: int = 0, jobs: int = 1,
                    muct_path=None, progress: Callable[[int, int], None] | None = None, frontal: int = 104) -> dict:
    """Run every configuration (default :func:`study_configs`) on the three sets of faces, ``jobs``
    configurations at a time: ``rows`` (the measures per configuration, with
    ``frontal_below_a6_wp``), the set sizes and the settings."""
    jobs = check_jobs(jobs)
    subject_step, trials = whole_number(subject_step, "subject_step"), whole_number(trials, "trials")
    model = given_model(model)
    configs = list(configs) if configs is not None else study_configs()
    t0 = time.perf_counter()
    data = _StudyWorker(model, subject_step, trials, seed, muct_path, frontal)
    # one configuration per chunk: a configuration is hundreds of fits, and the progress goes by them
    rows: list[Any] = map_in_workers(_run_config, configs, min(jobs, len(configs)), state=data, chunk_size=1,
                                     progress=progress, what="a prior study")
    ref = next((r for r in rows if r["method"] == "A6-WP"), None)
    for r in rows:
        r["frontal_below_a6_wp"] = None if ref is None else float(np.mean(
            np.array(r["frontal_mse_per_face"]) < np.array(ref["frontal_mse_per_face"])))
    return {**provenance(model), "rows": rows, "frontal_faces": len(data.frontal), "camera_faces": len(data.cameras),
            "camera_subjects": len({f.info.subject for f in data.cameras}),
            "synthetic_faces": trials, "seed": seed, "subject_step": subject_step,
            "wall_time_s": time.perf_counter() - t0}


# --- Output ---------------------------------------------------------------------------------------

def study_table(study: dict) -> str:
    """The study as a Markdown table, one row per configuration."""
    headers = ["configuration", "frontal MSE px²", "below A6-WP", "fold-free frontal", "fold-free all cameras",
               "identity spread", "identity ICC", "synthetic vertex_mse", "synthetic fold-free", "ms/fit"]
    rows = [[r["label"], f"{r['frontal_mse']:.2f}",
             "" if r["frontal_below_a6_wp"] is None else f"{100 * r['frontal_below_a6_wp']:.1f}%",
             f"{100 * r['frontal_fold_free']:.1f}%", f"{100 * r['cameras_fold_free']:.2f}%",
             f"{r['identity_spread']:.3f}", f"{r['identity_icc']:.3f}", f"{r['vertex_mse']:.3e}",
             f"{100 * r['synthetic_fold_free']:.1f}%", f"{r['time_ms_median']:.1f}"] for r in study["rows"]]
    return markdown_table(headers, rows) + "\n"


def _special(row: dict) -> bool:
    """A row off a prior's plain λ_t sweep: a continuation, a shape ridge or a set hinge weight."""
    return (row["lambda_floor"] is not None or bool(row.get("lambda_s")) or row.get("prior_hinge_weight") is not None)


def _plot(study: dict, path: Path) -> Path:
    plt = _plt()
    rows = study["rows"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    priors = list(dict.fromkeys(r["prior"] for r in rows if r["prior"] is not None))
    panels = (("cameras_fold_free", "fold-free fraction, all MUCT cameras"),
              ("vertex_mse", "synthetic vertex_mse (model units²)"),
              ("identity_spread", "identity spread (lower: more consistent)"))
    for ax, (key, label) in zip(axes, panels, strict=True):
        for prior in priors:
            pts = [r for r in rows if r["prior"] == prior and not _special(r)]
            ax.plot([r["frontal_mse"] for r in pts], [r[key] for r in pts], "o-", label=prior)
            for r in pts:
                ax.annotate(f"{r['lambda_t']:g}", (r["frontal_mse"], r[key]), fontsize=7,
                            textcoords="offset points", xytext=(3, 3))
        ridge = [r for r in rows if _special(r) and r["lambda_floor"] is None]
        if ridge:
            ax.plot([r["frontal_mse"] for r in ridge], [r[key] for r in ridge], "D--", color="k", mfc="none",
                    label="shape ridge (labels: λ_s)")
            for r in ridge:
                ax.annotate(f"{r['lambda_s']:g}", (r["frontal_mse"], r[key]), fontsize=7,
                            textcoords="offset points", xytext=(3, -9))
        for r in rows:
            if r["lambda_floor"] is not None:
                ax.plot([r["frontal_mse"]], [r[key]], "ks", ms=6, mfc="none")
                ax.annotate(r["label"], (r["frontal_mse"], r[key]), fontsize=7, textcoords="offset points",
                            xytext=(4, 4))
            if r["prior"] is None:
                ax.plot([r["frontal_mse"]], [r[key]], "kx" if r["method"] == "DLT" else "k^", ms=8)
                ax.annotate(r["label"], (r["frontal_mse"], r[key]), fontsize=8, textcoords="offset points",
                            xytext=(4, -10))
        ax.set_xlabel("mean MSE, 104 frontal MUCT faces (px²)")
        ax.set_ylabel(label)
        if key == "vertex_mse":
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(title="prior (labels: λ_t)")
    fig.suptitle("Topology priors over λ_t (DLT-S-λ): landmark error against folds, 3D error and identity consistency")
    return _save(fig, path, tight=True)


def write_prior_study(study: dict, out_dir, command: str | None = None) -> list[Path]:
    """Write ``prior_study.md``, (with matplotlib) ``prior_pareto.png`` and ``prior_study.json`` into
    ``out_dir`` as one set (:func:`candidefit.evaluation.report.commit_run`); returns the paths written."""
    from importlib.util import find_spec

    md = ["# Prior study", ""]
    if command:
        md += [f"`{command}`", ""]
    md += [f"{study['frontal_faces']} frontal MUCT faces (the paper's protocol); all cameras: "
           f"{study['camera_faces']} faces of {study['camera_subjects']} subjects (every "
           f"{study['subject_step']}th); {study['synthetic_faces']} synthetic faces (seed {study['seed']}, "
           "1 px noise, jaw points on the silhouette, dynamic contour). Every fit uses the dynamic contour.", "",
           study_table(study)]
    figures = {"prior_pareto": partial(_plot, study)} if find_spec("matplotlib") is not None else {}
    return commit_run(out_dir, "prior_study.json", study, figures, lambda plots: {"prior_study.md": "\n".join(
        md + [line for name in plots for line in (f"![Pareto plot]({plots[name]})", "")])})
