"""What a fit precomputes once per model, scheme and method (:class:`FitSetup`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from candidefit.fit.camera_step import with_head_pose
from candidefit.fit.contour import ContourCandidates, _contour_candidates
from candidefit.fit.kernels import TriangleColumns, triangle_columns, vertex_columns
from candidefit.fit.options import A6_UNITS, FitOptions, Method, get_method
from candidefit.fit.prior import TopologyPrior
from candidefit.fit.result import FitDiagnostics, FitMesh, FitParameters, FitResult
from candidefit.fit.schemes import LandmarkScheme, check_scheme_vertices
from candidefit.fit.subsets import SubsetSplit, split_parameters
from candidefit.fit.uncertainty import typical_ranges, undetermined
from candidefit.model.candide import CandideModel
from candidefit.model.outline import jaw_outline_edges

if TYPE_CHECKING:
    from candidefit.fit.procedures import FitState

__all__ = [
    "FitSetup",
    "prepare",
    "block_columns",
]


@dataclass(frozen=True, eq=False)
class FitSetup:
    """What a fit needs that depends only on the model, the scheme and the options (made once per
    Fitter by :func:`prepare`): the basis ``[S | A]`` per vertex (N, 3, K), the ``blocks`` of
    parameters estimated together (``block_local``: as positions in ``free``), the scheme's pairs
    after the contour treatment, the jaw ``outline_edges``, ``ridge_scale`` ``d_j²`` (the largest
    squared vertex displacement of each free parameter, the ridges' unit), and the kernels'
    precomputation (keyword-only fields); :meth:`result` makes a fit's :class:`FitResult`.
    """

    model: CandideModel
    scheme: LandmarkScheme
    method: Method
    basis: np.ndarray
    prior: TopologyPrior
    shape_split: SubsetSplit
    animation_split: SubsetSplit
    blocks: tuple[np.ndarray, ...]
    free: np.ndarray
    point_indices: np.ndarray
    vertex_indices: np.ndarray
    contour: np.ndarray
    outline_edges: np.ndarray
    block_local: tuple[np.ndarray, ...] = ()
    free_triangles: np.ndarray = field(kw_only=True)
    contour_candidates: ContourCandidates = field(kw_only=True)
    free_basis: np.ndarray = field(kw_only=True)
    spans_3d: bool = True
    prior_columns: TriangleColumns = field(kw_only=True)
    basis_columns: tuple[np.ndarray, np.ndarray] = field(kw_only=True)
    free_basis_columns: tuple[np.ndarray, np.ndarray] = field(kw_only=True)
    outline_columns: tuple[np.ndarray, np.ndarray] = field(kw_only=True)
    ridge_scale: np.ndarray = field(kw_only=True)
    block_columns: dict = field(kw_only=True, default_factory=dict)
    edge_vertices: np.ndarray = field(kw_only=True)
    edge_t: np.ndarray = field(kw_only=True)
    options: FitOptions = field(kw_only=True)

    def columns(self, nc: int, block: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:attr:`block_local` (or only its block ``block``) with ``nc`` camera columns first in
        every block, shifted by ``nc``, flattened: ``(cols, ptr)`` (:func:`block_columns`); made
        once per ``nc`` and block."""
        key = (nc, block)
        if key not in self.block_columns:
            blocks = self.block_local if block is None else (self.block_local[block],)
            self.block_columns[key] = block_columns(blocks, nc)
        return self.block_columns[key]

    @property
    def n_shape(self) -> int:
        return self.model.n_shape_units

    @cached_property
    def mean_points_basis(self) -> np.ndarray:
        """An orthonormal basis (P, 3) of the centred mean-shape points of the pairs: ``f − f̄``
        minus its projection on it is the residual of the best affine camera of the mean face
        (:func:`candidefit.fit.checks.outlier_checks`); made once per setup."""
        X = self.scheme.pair_points(self.model.vertices)
        return np.linalg.qr(X - X.mean(axis=0))[0]

    @property
    def non_estimable_animation(self) -> tuple[int, ...]:
        """Animation units not estimated (not estimable, or not among the method's units)."""
        est = set(self.animation_split.estimable)
        return tuple(i for i in range(self.model.n_animation_units) if i not in est)

    @cached_property
    def free_mask(self) -> np.ndarray:
        """Whether each parameter ``[s, a]`` is estimated (a mask over ``free``'s range)."""
        return np.isin(np.arange(self.basis.shape[2]), self.free)

    @cached_property
    def _result_parts(self) -> tuple[str, dict, np.ndarray]:
        """The results' method name, subsets of the units and the units' typical ranges
        (:func:`candidefit.fit.uncertainty.typical_ranges`), made once per setup."""
        ks, kind, method = self.n_shape, self.options.camera_kind, self.method
        name = method.name if self.options.camera in (None, method.camera) else f"{method.name}[{kind}]"
        indices = dict(
            estimated_shape=tuple(int(i) for i in self.free if i < ks),
            estimated_animation=tuple(int(i) - ks for i in self.free if i >= ks),
            non_estimable_shape=self.shape_split.non_estimable,
            non_estimable_animation=self.non_estimable_animation,
            shape_subsets=self.shape_split.subsets,
            animation_subsets=self.animation_split.subsets)
        return name, indices, typical_ranges(self.model)

    def result(self, f: np.ndarray, out: FitState) -> FitResult:
        """The :class:`FitResult` of a fit of the feature points ``f`` (n, 2; ``landmarks[point_indices]``)
        that measured ``out`` (``Fitter._solve``)."""
        ks, p, mse, se, model, options = self.n_shape, out.p, out.mse, out.standard_errors, self.model, self.options
        name, indices, ranges = self._result_parts
        ids = model.shape_unit_ids + model.animation_unit_ids
        lost = () if se is None else tuple(ids[i] for i in undetermined(se, ranges))
        parameters = FitParameters.for_model(model, p[:ks].copy(), p[ks:].copy(), **indices, se=se,
                                             undetermined=lost)
        diagnostics = FitDiagnostics(
            mse_px2=mse, reprojection_rmse_px=math.sqrt(mse) if mse >= 0 else math.nan,
            e_flip=out.e_flip, e_flipw=out.e_flipw, prior=out.prior, cost_history=tuple(out.history),
            iterations=out.iterations, converged=out.converged, time_s=out.time_s,
            lambda_t=options.lambda_t if self.method.prior else 0.0, lambda_t_effective=out.lambda_used,
            lambda_c=options.lambda_c, contour=options.contour)
        # the head pose's points: v̄ + S·s (Eq. 1 with a = 0) at each feature point, NaN on the
        # contour points (docs/estimator.md, "Head pose")
        rigid = self.scheme.pair_points(model.deform(p[:ks]))
        rigid[self.contour] = np.nan
        mesh = FitMesh(v_hat=model.deform(p[:ks], p[ks:]), triangles=model.triangles,  # Eq. 1
                       model_points=out.model_points, landmarks=f, projected_landmarks=out.projected,
                       landmark_indices=self.point_indices.copy(), rigid_points=rigid)
        result = FitResult(method=name, camera=out.camera, parameters=parameters, diagnostics=diagnostics,
                           mesh=mesh, warnings=out.warnings, image_size=out.image_size,
                           focal_length=options.focal_length, options=options)
        return with_head_pose(result)


def prepare(model: CandideModel, scheme: LandmarkScheme, options: FitOptions,
            fix_shape: bool = False, excluded_a: tuple[int, ...] = ()) -> FitSetup:
    """Precompute the :class:`FitSetup` of a model, scheme and the options' method, subsets and
    contour (``fix_shape``: the shape held; ``excluded_a``: animation units held at 0); InputError
    naming the model file when the scheme needs a vertex it lacks.
    """
    method = get_method(options.method)
    check_scheme_vertices(scheme, model)
    if options.contour == "exclude":
        scheme = scheme.without_contour()
    pi, vi, contour = scheme.point_indices, scheme.vertex_indices, scheme.contour
    allowed_a = None
    if method.action_units == "a6":
        allowed_a = [model.animation_unit_index(u) for u in A6_UNITS]
    elif excluded_a:
        allowed_a = [j for j in range(model.n_animation_units) if j not in excluded_a]
    # subsets from the fixed correspondence (contour points included at their nominal vertices)
    sh = split_parameters(model.S, vi, model.shape_unit_names, options.lambda_c,
                          M_I=scheme.pair_rows(model.S))
    an = split_parameters(model.A, vi, model.animation_unit_names, options.lambda_c,
                          allowed=allowed_a, M_I=scheme.pair_rows(model.A))
    ks = model.n_shape_units
    est_s = np.array(sh.estimable, dtype=np.int64)
    est_a = np.array(an.estimable, dtype=np.int64) + ks
    if fix_shape:
        est_s = est_s[:0]
    candidates: list[np.ndarray]  # the blocks before the empty ones are dropped
    if method.subsets:
        candidates = ([] if fix_shape else [np.array(U) for U in sh.subsets]) + [np.array(U) + ks for U in an.subsets]
    else:  # one block; Ahlberg's (joint, linear) then the action parameters with the shape fixed
        candidates = [np.concatenate([est_s, est_a])] + ([est_a] if method.procedure != "alternating" else [])
        sh = replace(sh, subsets=(sh.estimable,) if sh.estimable else ())
        an = replace(an, subsets=(an.estimable,) if an.estimable else ())
    blocks = tuple(b.astype(np.int64) for b in candidates if b.size)
    free = np.unique(np.concatenate(blocks)) if blocks else np.zeros(0, dtype=np.int64)
    basis_mat = model.basis
    basis = basis_mat.reshape(model.n_vertices, 3, -1)
    prior = TopologyPrior.from_basis(model.vertices, model.triangles, basis_mat)
    moved = np.any(prior.de1[free] != 0, axis=(0, 2)) | np.any(prior.de2[free] != 0, axis=(0, 2))
    tri_free = np.flatnonzero(moved)
    outline = jaw_outline_edges(model)
    on_outline = _contour_candidates(model, basis, outline, vi, contour)
    free_basis = np.ascontiguousarray(basis[:, :, free])
    X = scheme.pair_points(model.vertices)  # 3D: the smallest singular value above 1e-6 of the largest
    sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False) if len(X) >= 4 else np.zeros(3)
    return FitSetup(model, scheme, method, basis, prior, sh, an, blocks, free, pi, vi,
                    contour, outline,
                    block_local=tuple(np.searchsorted(free, U) for U in blocks),
                    contour_candidates=on_outline,
                    free_basis=free_basis,
                    spans_3d=bool(sv[2] > 1e-6 * sv[0]),
                    free_triangles=tri_free,
                    prior_columns=triangle_columns(prior.de1, prior.de2, free, tri_free),
                    basis_columns=vertex_columns(basis), free_basis_columns=vertex_columns(free_basis),
                    outline_columns=vertex_columns(on_outline[5]),
                    ridge_scale=np.max(np.sum(free_basis ** 2, axis=1), axis=0),
                    edge_vertices=scheme.edge_vertices, edge_t=scheme.edge_t, options=options)


def block_columns(blocks, nc: int) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of columns as :func:`candidefit.fit.kernels.block_gauss_seidel` takes them: the
    ``nc`` camera columns and then ``nc + b`` for each block ``b``, concatenated (``cols``), block
    ``k`` being ``cols[ptr[k]:ptr[k + 1]]``.
    """
    parts = [np.concatenate([np.arange(nc), nc + np.asarray(b, dtype=np.int64)]) for b in blocks]
    ptr = np.zeros(len(parts) + 1, dtype=np.int64)
    np.cumsum([p.size for p in parts], out=ptr[1:])
    cols = np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)
    return cols, ptr
