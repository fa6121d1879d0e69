"""Seeded synthetic faces with ground truth, for the evaluation (issue #4).

A face is drawn as follows (all ranges are fields of :class:`SyntheticConfig`):

1. **Shape.** Every shape unit ``j`` gets ``s_j = U(−m⁻_j, m⁺_j) / d_j`` where ``d_j`` is the
   unit's largest vertex displacement per unit value (:func:`max_displacement`) and
   ``m^±_j = min(shape_amplitude, L^±_j)``: no shape unit moves any vertex by more than
   ``shape_amplitude`` model units (the head is about 2 units tall), nor further (in either
   direction) than the displacement ``L^±_j`` at which that unit *alone* first folds the mesh
   (:func:`fold_free_limits`). Several CANDIDE-3 units fold tiny eye and lip triangles almost
   at once (e.g. "Eyes, height" at +0.001 units, AUV6 "eyes closed" at 0.003), so without
   this cap almost every draw folds.
2. **Expression.** ``active_action_units`` action units, chosen at random among all 65, get
   ``a_j = U(−m⁻_j, m⁺_j) / d_j`` with ``m^±_j = min(animation_amplitude, L^±_j)``; the others
   stay 0 (real expressions move a few units, not all). ``None`` activates all of them.
3. **No folds.** The true mesh ``v̂ = v̄ + S·s + A·a`` (Eq. 1) must not fold: a draw whose
   ``E_flip`` (triangles turned by more than 90°) is not zero is thrown away and drawn again
   from the same random stream, at most ``max_resample`` times. The number of redraws is
   kept in :attr:`SyntheticFace.resamples`.
4. **Pose and camera.** Yaw, pitch and roll uniform in ``±yaw_range``, ``±pitch_range``,
   ``±roll_range`` degrees; the head at distance ``U(distance_range)`` model units and shifted
   sideways by ``U(±offset_range)`` units in x and y; a pinhole camera with focal length
   ``focal_length`` pixels and the principal point at the centre of an ``image_size`` image.
   With the defaults (f = 1000 px, distance 9-11) a face is about 200 px tall.
5. **Feature points.** The true vertices of the landmark scheme's pairs, projected (rows of
   points without a vertex are NaN), plus independent Gaussian noise of standard deviation
   ``noise_px`` pixels in x and y. With ``jaw="silhouette"`` (default) the jaw-line (contour)
   points are not their vertices but lie on the projected outline of the true face, as on a
   photo: each is moved outwards, along the ray from the projected face centre (the mean of
   the used vertices) through its vertex, to where that ray leaves the projected outline
   (:func:`candidefit.fit.contour.silhouette_points`, on the same outline edges as the fit's
   dynamic contour); ``jaw="vertices"`` keeps the fixed vertices (the paper's protocol). The
   noise is stored as a unit-variance pattern so the same face can be re-noised at any level
   (:meth:`SyntheticFace.landmarks_at`).

Every face has its own seed: :func:`generate_faces` spawns one child of
``numpy.random.SeedSequence(seed)`` per face, so face ``i`` is the same whatever else is drawn
and however the faces are distributed over processes. :class:`SyntheticGenerator` draws many
faces at once (what they share computed once, the fold tests and head rotations of a batch in
one go); each face is the one :func:`generate_face` draws from the same seed, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from candidefit import geometry as cams
from candidefit.errors import InputError
from candidefit.fit.prior import e_flip, triangle_normals
from candidefit.fit.schemes import LandmarkScheme
from candidefit.model.candide import CandideModel

if TYPE_CHECKING:
    from candidefit.fit.setup import FitSetup

#: Where the synthetic jaw-line points are (SyntheticConfig.jaw).
JAW_MODES = ("silhouette", "vertices")

__all__ = [
    "JAW_MODES",
    "SyntheticConfig",
    "SyntheticFace",
    "max_displacement",
    "fold_free_limits",
    "face_seeds",
    "SyntheticGenerator",
    "generate_face",
    "generate_faces",
    "noise_floor",
]


@dataclass(frozen=True)
class SyntheticConfig:
    """The documented ranges of the synthetic faces (see the module docstring).

    Attributes
    ----------
    shape_amplitude : float
        Largest vertex displacement (model units) any one shape unit may cause.
    animation_amplitude : float
        Largest vertex displacement (model units) any one action unit may cause.
    active_action_units : int or None
        Number of action units active per face (chosen at random); None: all.
    yaw_range, pitch_range, roll_range : float
        Half-widths of the uniform head-pose ranges, degrees.
    distance_range : (float, float)
        Camera-to-head distance range, model units.
    offset_range : float
        Half-width of the uniform sideways (x, y) head offset, model units.
    focal_length : float
        Pinhole focal length, pixels.
    image_size : (int, int)
        Width and height, pixels; the principal point is the image centre.
    noise_px : float
        Standard deviation of the Gaussian pixel noise (per coordinate).
    max_resample : int
        Redraws allowed for a folded true mesh before giving up.
    jaw : {'silhouette', 'vertices'}
        Where the jaw-line feature points are: on the projected outline of the face (default)
        or at their fixed vertices.
    """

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
        def finite_nonneg(name):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}")

        for name in ("shape_amplitude", "animation_amplitude", "yaw_range", "pitch_range",
                     "roll_range", "offset_range", "noise_px"):
            finite_nonneg(name)
        if self.noise_px < 0:
            raise InputError(f"noise_px must be >= 0 pixels, got {self.noise_px}", param="noise_px")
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

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True, eq=False)
class SyntheticFace:
    """One synthetic face and its ground truth.

    Attributes
    ----------
    index : int
        Position in the generated batch.
    shape, animation : ndarray (14,), (65,)
        True parameters ``s`` and ``a``.
    active_units : tuple of int
        Indices of the action units that are non-zero.
    yaw, pitch, roll : float
        True head pose, degrees.
    camera : PinholeCamera
        The true camera (pose and intrinsics).
    v_true : ndarray (N, 3)
        True deformed model ``v̄ + S·s + A·a`` (model coordinates).
    clean_points : ndarray (n_points, 2)
        Projected true feature-point vertices in scheme order (NaN rows: no vertex).
    noise_pattern : ndarray (n_points, 2)
        Standard-normal noise; the feature points at noise σ are ``clean_points + σ·pattern``.
    noise_px : float
        The face's default noise level σ.
    resamples : int
        Folded draws that were thrown away before this one.
    jaw : {'silhouette', 'vertices'}
        Where the jaw-line points were put (:class:`SyntheticConfig`); a fit of a silhouette
        face should use ``contour="dynamic"``, of a vertices face ``contour="fixed"``.
    """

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


def max_displacement(units: np.ndarray, n_vertices: int) -> np.ndarray:
    """Largest displacement of any vertex per unit value of each unit: ``max_i ‖U_{i,:,j}‖``.

    Parameters
    ----------
    units : ndarray (3N, K)
        ``S`` or ``A`` (rows interleaved by vertex).

    Returns
    -------
    ndarray (K,)
        Model units per unit of parameter (CANDIDE-3: FAP units 1.0, AUVs 0.03-0.28, shape
        units 0.05-0.2).
    """
    return np.linalg.norm(np.asarray(units).reshape(n_vertices, 3, -1), axis=1).max(axis=0)


def fold_free_limits(model: CandideModel, which: str, amplitude: float, steps: int = 100) -> np.ndarray:
    """Per unit and direction, the largest displacement (≤ ``amplitude``) the unit alone can
    cause without folding the mesh (``E_flip = 0``), on a grid of ``steps`` values.

    Parameters
    ----------
    amplitude : float
        Largest displacement considered (model units).
    steps : int
        Grid resolution: displacements ``amplitude·k/steps``, k = 1..steps.

    Returns
    -------
    ndarray (K, 2)
        ``[L⁺, L⁻]`` per unit: fold-free displacement towards positive and negative values
        (the grid value before the first fold; 0 if the first step already folds).

    Notes
    -----
    Computed afresh on every call (``2·K·steps`` fold tests, a few tenths of a second for
    CANDIDE-3's shape and animation units together); :class:`SyntheticGenerator` computes
    them once, when it is made.
    """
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
    """Draws the synthetic faces of one model, landmark scheme and configuration (steps 1-5 of
    the module docstring), vectorised over faces.

    Everything the faces share is computed once, when the generator is made: the unit
    displacements ``d_j``, the fold-free limits ``L^±_j``, the neutral triangle normals
    ``n(T̄_k)`` of ``E_flip``, the used vertices and, for ``jaw="silhouette"``, the fit's
    dynamic-contour setup. :meth:`faces` then draws a batch: each face from its own random
    stream, in the same order as :func:`generate_face` always has (parameters and their
    redraws, pose and camera, noise), so a face does not depend on the batch it is drawn in;
    the fold test of each round of draws and the head rotations are computed for the whole
    batch at once.

    Parameters
    ----------
    scheme : LandmarkScheme
        Which vertices become feature points, in which order.

    Raises
    ------
    InputError
        Bad ranges (naming the field).
    """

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
        # the fold test's triangles (a degenerate neutral one, n(T̄_k) = 0, never flips) and their
        # neutral normals, by component
        n_bar = triangle_normals(model.vertices, model.triangles)
        keep = np.any(n_bar != 0.0, axis=1)
        self._tri = tuple(np.ascontiguousarray(model.triangles[keep, j]) for j in range(3))
        self._n_bar = tuple(np.ascontiguousarray(n_bar[keep, j]) for j in range(3))
        self._used = np.asarray(model.used_vertices)
        # jaw="silhouette": the fit's dynamic-contour setup and the feature points it moves
        self._contour: tuple[FitSetup, np.ndarray] | None = None
        if config.jaw == "silhouette":
            from candidefit.fit.options import FitOptions
            from candidefit.fit.setup import prepare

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

    def _fold_free(self, v_hat: np.ndarray) -> np.ndarray:
        """``E_flip(v̂) = 0`` (step 3) for a batch of meshes (B, N, 3): bool (B,).

        A triangle is flipped when ``n(T̂_k)·n(T̄_k) < 0`` (:func:`candidefit.fit.prior.e_flip`),
        which has the sign of ``c_k·n(T̄_k)`` with ``c_k = e1 × e2`` the unnormalised normal;
        that is tested here, with the neutral normals computed once. A mesh with a triangle
        where ``|c_k·n(T̄_k)|`` is within rounding of 0 (``≤ 1e-9·‖e1‖₁‖e2‖₁``) is decided by
        ``e_flip`` itself, so the outcome is always ``e_flip``'s."""
        i0, i1, i2 = self._tri
        p0 = v_hat[:, i0]
        e1, e2 = v_hat[:, i1] - p0, v_hat[:, i2] - p0  # (B, T, 3)
        ax, ay, az = np.moveaxis(e1, -1, 0)
        bx, by, bz = np.moveaxis(e2, -1, 0)
        nx, ny, nz = self._n_bar
        dots = (ay * bz - az * by) * nx + (az * bx - ax * bz) * ny + (ax * by - ay * bx) * nz  # (B, T)
        free = ~np.any(dots < 0.0, axis=-1)
        scale = np.sum(np.abs(e1), axis=-1) * np.sum(np.abs(e2), axis=-1)
        for b in np.flatnonzero(np.any(np.abs(dots) <= 1e-9 * scale, axis=-1)):
            free[b] = e_flip(v_hat[b], self.model.vertices, self.model.triangles) == 0
        return free

    def _true_meshes(self, rngs: list) -> list:
        """Steps 1-3 for every stream: ``(s, a, active, v̂, resamples)`` per face, drawing again
        (from the same stream) the faces whose mesh folds, round by round."""
        model = self.model
        out: list = [None] * len(rngs)
        pending = list(range(len(rngs)))
        for resamples in range(self.config.max_resample + 1):
            draws = [self._draw_parameters(rngs[i]) for i in pending]
            meshes = [model.deform(s, a) for s, a, _ in draws]
            ok = self._fold_free(np.stack(meshes))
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
        """Draw one face per seed.

        Parameters
        ----------
        seeds : sequence of int, SeedSequence or Generator
            The faces' random streams (e.g. :func:`face_seeds`).
        first_index : int
            :attr:`SyntheticFace.index` of the first face; the others follow.

        Raises
        ------
        InputError
            No fold-free mesh in ``max_resample + 1`` draws (amplitudes too large).
        """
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
            yaw, pitch, roll = (float(rng.uniform(-r, r)) for r in (cfg.yaw_range, cfg.pitch_range,
                                                                   cfg.roll_range))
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
        from candidefit.fit.contour import silhouette_points

        centre = camera.project(v[self._used].mean(axis=0)[None])[0]
        out = clean.copy()
        out[points] = silhouette_points(setup, camera, p, centre)
        return out


def generate_face(model: CandideModel, scheme: LandmarkScheme, seed, config: SyntheticConfig | None = None,
                  index: int = 0) -> SyntheticFace:
    """Draw one synthetic face (steps 1-5 of the module docstring).

    Parameters
    ----------
    scheme : LandmarkScheme
        Which vertices become feature points, in which order.
    seed : int, SeedSequence or Generator
        The face's random stream.
    index : int
        Stored in the face (its position in a batch).

    Raises
    ------
    InputError
        Bad ranges, or no fold-free mesh in ``max_resample + 1`` draws (amplitudes too large).

    Notes
    -----
    Each call makes a new :class:`SyntheticGenerator`, so it recomputes what all faces share
    (the fold-free limits :func:`fold_free_limits` and, for ``jaw="silhouette"``, the contour
    setup): about half a second, against a few milliseconds for the face itself. To draw many
    faces, hold one :class:`SyntheticGenerator` (:meth:`SyntheticGenerator.face`,
    :meth:`SyntheticGenerator.faces`) or call :func:`generate_faces`; the faces are the same,
    bit for bit.
    """
    return SyntheticGenerator(model, scheme, config).face(seed, index)


def generate_faces(model: CandideModel, scheme: LandmarkScheme, n: int, seed: int = 0,
                   config: SyntheticConfig | None = None) -> list[SyntheticFace]:
    """Draw ``n`` faces, face ``i`` from the ``i``-th child of ``SeedSequence(seed)``
    (:meth:`SyntheticGenerator.faces`: each face as :func:`generate_face` draws it)."""
    seeds = face_seeds(seed, n)
    if not seeds:  # as before: no face, nothing checked
        return []
    return SyntheticGenerator(model, scheme, config).faces(seeds)


def noise_floor(face: SyntheticFace, scheme: LandmarkScheme, landmarks: np.ndarray) -> float:
    """MSE (pixels², the paper's measure) of the *true* model against ``landmarks``: what fitting
    with the true parameters and camera gives, ``mean_i ‖v′_i(true) − f_i‖²`` (about ``2σ²``)."""
    idx = scheme.point_indices
    d = face.clean_points[idx] - np.asarray(landmarks)[idx]
    return float(np.mean(np.sum(d * d, axis=1)))
