"""Seeded synthetic faces with ground truth, for the evaluation: fold-free random shape and
expression (:func:`fold_free_limits`), a random pose before a pinhole camera, Gaussian pixel noise;
face ``i`` has the ``i``-th child of ``SeedSequence(seed)`` (steps: docs/research/code_notes.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit.contour import silhouette_points
from candidefit.fit.options import FitOptions
from candidefit.fit.prior import e_flip
from candidefit.fit.schemes import LandmarkScheme
from candidefit.fit.setup import FitSetup, prepare
from candidefit.geometry.alignment import similarity_align
from candidefit.model.candide import CandideModel

#: Where the synthetic jaw-line points are (SyntheticConfig.jaw).
JAW_MODES = ("silhouette", "vertices")

__all__ = ["JAW_MODES", "SyntheticConfig", "SyntheticFace", "max_displacement", "fold_free_limits", "face_seeds",
           "SyntheticGenerator", "generate_faces", "noise_floor", "vertex_mse"]


@dataclass(frozen=True)
class SyntheticConfig:
    """The ranges of the synthetic faces: displacements in model units (the head is about 2 tall), the
    pose half-widths in degrees, ``active_action_units`` per face (None: all), ``noise_px`` σ per
    coordinate; ``jaw``: the jaw points on the projected outline (``silhouette``) or at their vertices."""

    shape_amplitude: float = 0.1
    animation_amplitude: float = 0.1
    active_action_units: int | None = 6
    yaw_range: float = 30.0
    pitch_range: float = 20.0
    roll_range: float = 15.0
    distance_range: tuple[float, float] = (9.0, 11.0)
    offset_range: float = 0.5
    focal_length: float = 1000.0
    image_size: tuple[int, int] = (640, 480)
    noise_px: float = 1.0
    max_resample: int = 200
    jaw: str = "silhouette"

    def validated(self) -> SyntheticConfig:
        """Check the ranges; raise :class:`InputError` naming the bad one."""
        for name in ("shape_amplitude", "animation_amplitude", "yaw_range", "pitch_range",
                     "roll_range", "offset_range", "noise_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}")
        lo, hi = self.distance_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise InputError(f"distance_range must satisfy 0 < low <= high, got {self.distance_range}")
        if not (math.isfinite(self.focal_length) and self.focal_length > 0):
            raise InputError(f"focal_length must be positive, got {self.focal_length}")
        w, h = self.image_size
        if not (w > 0 and h > 0):
            raise InputError(f"image_size must be positive, got {w} x {h}")
        if self.active_action_units is not None and self.active_action_units < 0:
            raise InputError(f"active_action_units must be >= 0 or None, got {self.active_action_units}")
        if self.jaw not in JAW_MODES:
            raise InputError(f"jaw must be one of {', '.join(JAW_MODES)}, got {self.jaw!r}", param="jaw")
        if self.max_resample < 0:
            raise InputError(f"max_resample must be >= 0, got {self.max_resample}")
        return self


@dataclass(frozen=True, eq=False)
class SyntheticFace:
    """One synthetic face and its ground truth (parameters, pose in degrees, ``camera``, mesh ``v_true``);
    the points at σ are ``clean_points + σ·noise_pattern``; ``resamples``: folded draws thrown away."""

    index: int
    shape: np.ndarray
    animation: np.ndarray
    active_units: tuple[int, ...]
    yaw: float
    pitch: float
    roll: float
    camera: cams.PinholeCamera
    v_true: np.ndarray = field(repr=False)
    clean_points: np.ndarray = field(repr=False)
    noise_pattern: np.ndarray = field(repr=False)
    noise_px: float = 1.0
    image_size: tuple[int, int] = (640, 480)
    resamples: int = 0
    jaw: str = "vertices"

    @property
    def contour(self) -> str:
        """The fit's contour treatment that matches how the jaw points were made."""
        return "dynamic" if self.jaw == "silhouette" else "fixed"

    @property
    def landmarks(self) -> np.ndarray:
        """The noisy feature points at the face's own noise level (n_points, 2)."""
        return self.landmarks_at(self.noise_px)

    def landmarks_at(self, noise_px: float) -> np.ndarray:
        """The feature points with noise of standard deviation ``noise_px`` pixels."""
        return self.clean_points + float(noise_px) * self.noise_pattern

    @property
    def name(self) -> str:
        return f"synthetic-{self.index:04d}"

    group = "synthetic"

    def fit_keywords(self) -> dict[str, Any]:
        """The contour treatment that matches how the jaw points were made."""
        return {"contour": self.contour}

    def truth_metrics(self, res, model: CandideModel, scheme: LandmarkScheme, landmarks: np.ndarray) -> dict:
        """A fit ``res`` of ``landmarks`` against the truth: vertex MSE (and the mean face's), the parameter
        errors as vertex displacement, the noise floor of ``landmarks``."""
        used = model.used_vertices
        d_s, d_a = max_displacement(model.S, model.n_vertices), max_displacement(model.A, model.n_vertices)
        return {"vertex_mse": vertex_mse(res.mesh.v_hat[used], self.v_true[used]),
                "shape_param_rmse": float(np.sqrt(np.mean(((res.parameters.s - self.shape) * d_s) ** 2))),
                "animation_param_rmse": float(np.sqrt(np.mean(((res.parameters.a - self.animation) * d_a) ** 2))),
                "noise_floor": noise_floor(self, scheme, landmarks),
                "neutral_vertex_mse": vertex_mse(model.vertices[used], self.v_true[used])}


def max_displacement(units: np.ndarray, n_vertices: int) -> np.ndarray:
    """``max_i ‖U_{i,:,j}‖`` of each unit of ``units`` (3N, K) (``S`` or ``A``): model units per
    unit of parameter (CANDIDE-3: FAP units 1.0, AUVs 0.03-0.28, shape units 0.05-0.2)."""
    return np.linalg.norm(np.asarray(units).reshape(n_vertices, 3, -1), axis=1).max(axis=0)


def fold_free_limits(model: CandideModel, which: str, amplitude: float, steps: int = 100) -> np.ndarray:
    """``[L⁺, L⁻]`` per unit (K, 2): the largest displacement (≤ ``amplitude``, on a grid of
    ``steps``) each unit alone can cause in either direction without folding the mesh (0 if the
    first step folds)."""
    M = model.S if which == "shape" else model.A
    n = model.n_vertices
    d = max_displacement(M, n)
    t = amplitude * np.arange(1, steps + 1) / steps  # (G,)
    out = np.zeros((M.shape[1], 2))
    for j in range(M.shape[1]):
        if d[j] <= 0:
            continue
        unit = M[:, j].reshape(n, 3) / d[j]
        for col, sign in enumerate((1.0, -1.0)):
            V = model.vertices[None] + (sign * t)[:, None, None] * unit[None]
            flips = np.asarray(e_flip(V, model.vertices, model.triangles)) > 0
            first = int(np.argmax(flips)) if flips.any() else steps
            out[j, col] = 0.0 if first == 0 else t[first - 1]
    out.setflags(write=False)
    return out


def face_seeds(seed: int, n: int) -> list[np.random.SeedSequence]:
    """One independent :class:`numpy.random.SeedSequence` per face, from the run's seed."""
    if n < 0:
        raise InputError(f"number of faces must be >= 0, got {n}")
    return np.random.SeedSequence(int(seed)).spawn(int(n))


class SyntheticGenerator:
    """Draws the synthetic faces of one model, scheme and configuration, vectorised over faces; a face
    depends only on its seed, not on its batch. InputError naming the field for bad ranges."""

    #: Faces drawn together (bounds the (B, N, 3) arrays of the fold test).
    chunk_size = 64

    def __init__(self, model: CandideModel, scheme: LandmarkScheme, config: SyntheticConfig | None = None):
        self.model = model
        self.scheme = scheme
        self.config = config = (config or SyntheticConfig()).validated()
        n = model.n_vertices
        d_s = max_displacement(model.S, n)
        d_a = max_displacement(model.A, n)
        lim_s = fold_free_limits(model, "shape", config.shape_amplitude)
        lim_a = fold_free_limits(model, "animation", config.animation_amplitude)
        # U(−m⁻_j, m⁺_j) / d_j (steps 1-2): the bounds and divisors of every draw
        self._s_low, self._s_high, self._s_div = -lim_s[:, 1], lim_s[:, 0], np.maximum(d_s, 1e-12)
        self._a_low, self._a_high, self._a_div = -lim_a[:, 1], lim_a[:, 0], np.maximum(d_a, 1e-12)
        ka = model.n_animation_units
        self._n_active = ka if config.active_action_units is None else min(int(config.active_action_units), ka)
        self._used = np.asarray(model.used_vertices)
        # jaw="silhouette": the fit's dynamic-contour setup and the feature points it moves
        self._contour: tuple[FitSetup, np.ndarray] | None = None
        if config.jaw == "silhouette":
            setup = prepare(model, scheme, FitOptions(method="DLT", contour="dynamic"))
            candidates = setup.contour_candidates
            assert candidates is not None  # prepare sets them for contour="dynamic"
            idx = candidates[0]
            if idx.size:
                self._contour = (setup, setup.point_indices[idx])

    def _draw_parameters(self, rng: np.random.Generator):
        """One draw of ``s`` and ``a`` (steps 1-2) from the face's stream."""
        s = rng.uniform(self._s_low, self._s_high) / self._s_div
        active = np.sort(rng.choice(self.model.n_animation_units, size=self._n_active, replace=False))
        a = np.zeros(self.model.n_animation_units)
        a[active] = rng.uniform(self._a_low[active], self._a_high[active]) / self._a_div[active]
        return s, a, tuple(int(i) for i in active)

    def _true_meshes(self, rngs: list) -> list:
        """Steps 1-3 for every stream: ``(s, a, active, v̂, resamples)`` per face, drawing again
        (from the same stream) the faces whose mesh folds, round by round."""
        model = self.model
        out: list = [None] * len(rngs)
        pending = list(range(len(rngs)))
        for resamples in range(self.config.max_resample + 1):
            draws = [self._draw_parameters(rngs[i]) for i in pending]
            meshes = [model.deform(s, a) for s, a, _ in draws]
            ok = np.asarray(e_flip(np.stack(meshes), model.vertices, model.triangles)) == 0
            for i, (s, a, active), v, good in zip(pending, draws, meshes, ok, strict=True):
                if good:
                    out[i] = (s, a, active, v, resamples)
            pending = [i for i, good in zip(pending, ok, strict=True) if not good]
            if not pending:
                return out
        cfg = self.config
        raise InputError(f"no fold-free synthetic face in {cfg.max_resample + 1} draws: "
                         f"lower the amplitudes (shape {cfg.shape_amplitude}, animation "
                         f"{cfg.animation_amplitude}) or the number of active action units")

    def faces(self, seeds, first_index: int = 0) -> list[SyntheticFace]:
        """One face per seed (e.g. :func:`face_seeds`), indexed from ``first_index``; InputError when
        no fold-free mesh is found in ``max_resample + 1`` draws."""
        seeds = list(seeds)
        out: list[SyntheticFace] = []
        for start in range(0, len(seeds), self.chunk_size):
            out.extend(self._batch(seeds[start:start + self.chunk_size], first_index + start))
        return out

    def face(self, seed, index: int = 0) -> SyntheticFace:
        """Draw one face from ``seed`` (int, SeedSequence or Generator)."""
        return self._batch([seed], index)[0]

    def _batch(self, seeds: list, first_index: int) -> list[SyntheticFace]:
        cfg, scheme = self.config, self.scheme
        rngs = [s if isinstance(s, np.random.Generator) else np.random.default_rng(s) for s in seeds]
        if not rngs:
            return []
        meshes = self._true_meshes(rngs)
        poses = []
        for rng in rngs:  # step 4, from each stream after its accepted draw
            yaw, pitch, roll = (float(rng.uniform(-r, r)) for r in (cfg.yaw_range, cfg.pitch_range, cfg.roll_range))
            dist = float(rng.uniform(*cfg.distance_range))
            off = rng.uniform(-cfg.offset_range, cfg.offset_range, 2)
            poses.append((yaw, pitch, roll, dist, off))
        yaws, pitches, rolls = (np.array([p[j] for p in poses]) for j in range(3))
        rvecs = cams.axis_angle_from_euler(yaws, pitches, rolls)  # (B, 3), one call for the batch
        w, h = cfg.image_size
        out = []
        for k, (rng, (s, a, active, v, resamples), (yaw, pitch, roll, dist, off)) in enumerate(
                zip(rngs, meshes, poses, strict=True)):
            camera = cams.PinholeCamera.for_image(rvecs[k], [off[0], off[1], dist], cfg.focal_length, w, h)
            clean = np.full((scheme.n_points, 2), np.nan)
            clean[scheme.point_indices] = camera.project(scheme.pair_points(v))
            if self._contour is not None:
                clean = self._silhouette_jaw(*self._contour, camera, np.concatenate([s, a]), v, clean)
            pattern = np.zeros((scheme.n_points, 2))
            pattern[scheme.point_indices] = rng.standard_normal((scheme.point_indices.size, 2))
            for arr in (s, a, v, clean, pattern):
                arr.setflags(write=False)
            out.append(SyntheticFace(index=first_index + k, shape=s, animation=a, active_units=active, yaw=yaw,
                                     pitch=pitch, roll=roll, camera=camera, v_true=v, clean_points=clean,
                                     noise_pattern=pattern, noise_px=float(cfg.noise_px),
                                     image_size=(int(w), int(h)), resamples=resamples, jaw=cfg.jaw))
        return out

    def _silhouette_jaw(self, setup: FitSetup, points: np.ndarray, camera, p: np.ndarray, v: np.ndarray,
                        clean: np.ndarray) -> np.ndarray:
        """``clean`` with the contour feature points ``points`` moved onto the projected outline
        of the face ``v`` (step 5, :func:`candidefit.fit.contour.silhouette_points`)."""
        centre = camera.project(v[self._used].mean(axis=0)[None])[0]
        out = clean.copy()
        out[points] = silhouette_points(setup, camera, p, centre)
        return out


def generate_faces(model: CandideModel, scheme: LandmarkScheme, n: int, seed: int = 0,
                   config: SyntheticConfig | None = None) -> list[SyntheticFace]:
    """Draw ``n`` faces, face ``i`` from the ``i``-th child of ``SeedSequence(seed)``
    (:meth:`SyntheticGenerator.faces`)."""
    seeds = face_seeds(seed, n)
    if not seeds:  # as before: no face, nothing checked
        return []
    return SyntheticGenerator(model, scheme, config).faces(seeds)


def vertex_mse(v_hat: np.ndarray, v_true: np.ndarray) -> float:
    """Mean squared 3D distance of the vertices ``v_hat`` to ``v_true`` (both (N, 3)) after the
    least-squares similarity alignment of ``v_hat`` to ``v_true`` (model units²)."""
    aligned = similarity_align(v_hat, v_true)
    return float(np.mean(np.sum((aligned - v_true) ** 2, axis=1)))


def noise_floor(face: SyntheticFace, scheme: LandmarkScheme, landmarks: np.ndarray) -> float:
    """MSE (pixels², the paper's measure) of the *true* model against ``landmarks``: what fitting
    with the true parameters and camera gives, ``mean_i ‖v′_i(true) − f_i‖²`` (about ``2σ²``)."""
    idx = scheme.point_indices
    d = face.clean_points[idx] - np.asarray(landmarks)[idx]
    return float(np.mean(np.sum(d * d, axis=1)))
