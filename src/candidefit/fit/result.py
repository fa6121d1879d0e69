"""The result of a fit and its JSON form.

Data flows one way: landmarks → :func:`candidefit.fit.fitting.fit_landmarks` → :class:`FitResult`
→ outputs (JSON, meshes, overlays, tables).

What an output should check: :attr:`FitResult.finite` (False: NaN/inf somewhere, the result is
not usable; a command should report the input as failed), :attr:`FitResult.pose_camera` (None:
no head pose, then :meth:`FitResult.pose_dict` is None and :meth:`FitResult.camera_vertices`
raises :class:`~candidefit.errors.FitError`; ``v_hat`` is the mesh in model coordinates), and
:attr:`FitResult.warnings` (codes in :data:`candidefit.fit.checks.WARNING_CODES`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from candidefit.errors import CandidefitError, FitError
from candidefit.fit.checks import FitWarning, numeric_warnings, pose_checks

__all__ = ["FitResult", "FitWarning"]


def _clean(x):
    """Make ``x`` JSON-able (NumPy to lists, non-finite floats to None)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted CANDIDE-3 face.

    Attributes
    ----------
    method : str
        The procedure (``DLT-S-lambda``, ``A6-WP``, …).
    camera : object
        The fitted camera (``ProjectiveCamera``, ``PinholeCamera`` or ``WeakPerspectiveCamera``
        from :mod:`candidefit.geometry`); ``camera.project(v)`` maps model vertices to pixels.
    shape, animation : ndarray
        All 14 shape and 65 animation parameters (zeros for those not estimated).
    shape_names, animation_names : tuple of str
    estimated_shape, estimated_animation : tuple of int
        Indices of the parameters that were estimated.
    non_estimable_shape, non_estimable_animation : tuple of int
        Indices of the parameters no feature-point vertex depends on.
    shape_subsets, animation_subsets : tuple of tuple of int
        The subsets ``U_k`` used (one subset of everything when subsets are off).
    landmarks : ndarray (M, 2)
        The feature points used (pixels).
    projected_landmarks : ndarray (M, 2)
        Their fitted model points, projected (pixels).
    landmark_indices : ndarray (M,)
        Index of each used feature point in the landmark scheme.
    e_flip : int
        Triangles turned by more than 90° from the neutral model.
    e_flipw : float
        Summed area of those triangles (model units²).
    mse_px2 : float
        The paper's MSE: mean squared 2D distance between feature points and projected model
        points (pixels²).
    reprojection_rmse_px : float
        ``sqrt(mse_px2)``.
    prior : float
        ``g(T̂)`` (Eq. 9) at the solution.
    cost_history : tuple of float
        Eq. 10 cost after each outer iteration. With the dynamic contour it can rise when
        contour points move to other outline edges; the result is the lowest-cost state.
    iterations : int
    converged : bool
        The fit met its tolerance and every value is finite.
    time_s : float
        Wall time of the fit.
    lambda_t, lambda_c : float
    lambda_t_effective : float
        The prior weight actually used (``λ_t`` scaled to the face size, see
        :func:`candidefit.fit.fitting.effective_lambda`).
    fit_warnings : tuple of FitWarning
        The warnings of the fit itself (see :attr:`warnings`, which adds the head pose's).
    v_hat : ndarray (N, 3)
        Deformed model ``v̂ = v̄ + S·s + A·a`` (model coordinates).
    triangles : ndarray (T, 3)
    model_points : ndarray (M, 3)
        The fitted model points of the feature points (vertices, or points on outline edges for
        dynamic contour points), model coordinates.
    image_size : (int, int) or None
    focal_length : float or None
        The focal length the user gave, if any (pixels).
    """

    method: str
    camera: object
    shape: np.ndarray
    animation: np.ndarray
    shape_names: tuple[str, ...]
    animation_names: tuple[str, ...]
    estimated_shape: tuple[int, ...]
    estimated_animation: tuple[int, ...]
    non_estimable_shape: tuple[int, ...]
    non_estimable_animation: tuple[int, ...]
    shape_subsets: tuple[tuple[int, ...], ...]
    animation_subsets: tuple[tuple[int, ...], ...]
    landmarks: np.ndarray
    projected_landmarks: np.ndarray
    landmark_indices: np.ndarray
    e_flip: int
    e_flipw: float
    mse_px2: float
    reprojection_rmse_px: float
    prior: float
    cost_history: tuple[float, ...]
    iterations: int
    converged: bool
    time_s: float
    lambda_t: float
    lambda_c: float
    lambda_t_effective: float
    v_hat: np.ndarray = field(repr=False)
    triangles: np.ndarray = field(repr=False)
    contour: str = "fixed"
    fit_warnings: tuple[FitWarning, ...] = ()
    model_points: np.ndarray | None = field(default=None, repr=False)
    image_size: tuple[int, int] | None = None
    focal_length: float | None = None

    # --- derived outputs ----------------------------------------------------------------------
    @cached_property
    def _pose(self) -> tuple:
        """(pose camera or None, why there is none, RuntimeWarning messages of the estimate)."""
        from candidefit.geometry.cameras import PinholeCamera
        from candidefit.geometry.estimation import estimate_pinhole

        if isinstance(self.camera, PinholeCamera):
            return self.camera, None, []
        if not self.finite:
            return None, "the fit is not finite", []
        if self.image_size is not None:
            w, h = self.image_size
            pp = ((w - 1) / 2.0, (h - 1) / 2.0)
            f = self.focal_length or float(max(w, h))
        else:  # no image: assume a face that fills about a quarter of the frame, centred
            pp = tuple(self.landmarks.mean(axis=0))
            f = self.focal_length or 4.0 * float(np.ptp(self.landmarks, axis=0).max())
        numeric: list[str] = []
        try:
            with numeric_warnings(numeric):
                cam = estimate_pinhole(self.model_points, self.landmarks, focal_length=f, principal_point=pp)
        except (CandidefitError, np.linalg.LinAlgError, ValueError) as exc:  # degenerate: no pose; the fit stands
            depth = float(np.ptp(self.model_points[:, 2]))
            return None, (f"a pinhole camera of focal length {f:.4g} px does not fit the fitted model points "
                          f"(depth extent {depth:.3g} model units; the neutral face's feature points span about 0.5): {exc}"), numeric
        return cam, None, numeric

    @property
    def pose_camera(self):
        """The calibrated pinhole camera that gives the head pose, or None.

        For a pinhole fit, the camera itself. Otherwise a rigid pinhole pose fitted to the fitted
        model points and the feature points (:func:`candidefit.geometry.estimation.estimate_pinhole`), with
        the given focal length, or ``max(width, height)`` of the image when none was given
        (about a 53° field of view), and the principal point at the image centre. A general
        projective camera's own RQ decomposition is no head pose: its 11 degrees of freedom
        absorb shape and can mirror depth (it is still in ``camera`` of :meth:`to_dict`).
        None when no pose can be found (:attr:`pose_error` says why; :attr:`warnings` has a
        ``no_head_pose`` entry).
        """
        return self._pose[0]

    @property
    def pose_error(self) -> str | None:
        """Why there is no head pose (None when there is one)."""
        return self._pose[1]

    @property
    def has_pose(self) -> bool:
        """Whether a head pose was found (:attr:`pose_camera` is not None)."""
        return self._pose[0] is not None

    def pose_dict(self) -> dict | None:
        """Head pose of :attr:`pose_camera` (yaw/pitch/roll degrees, rotation, translation,
        focal length), or None when there is no head pose."""
        cam = self.pose_camera
        return None if cam is None else cam.pose_dict()

    @cached_property
    def warnings(self) -> tuple[FitWarning, ...]:
        """Every warning: the fit's (:attr:`fit_warnings`) and the head pose's (``no_head_pose``,
        ``face_turned_away``), each a :class:`~candidefit.fit.checks.FitWarning` ``"code: message"``
        with a code of :data:`~candidefit.fit.checks.WARNING_CODES`. Estimates the head pose."""
        return tuple(self.fit_warnings) + tuple(pose_checks(self.pose_dict(), self.pose_error, self._pose[2]))

    @property
    def warning_codes(self) -> tuple[str, ...]:
        """The codes of :attr:`warnings`, in order."""
        return tuple(w.code for w in self.warnings)

    @cached_property
    def finite(self) -> bool:
        """Whether every value of the result (camera, parameters, mesh, projected points, errors)
        is finite. A result that is not has ``converged`` False and a ``non_finite`` warning, and
        must not be used (a command should report its input as failed)."""
        try:
            P = np.asarray(self.camera.matrix, dtype=float)
        except Exception:  # noqa: BLE001 - a camera that cannot form its matrix is not finite
            return False
        arrays = (P, self.shape, self.animation, self.v_hat, self.projected_landmarks,
                  [self.mse_px2, self.reprojection_rmse_px])
        return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)

    def shape_dict(self) -> dict[str, float]:
        """Shape parameters by unit name."""
        return {n: float(v) for n, v in zip(self.shape_names, self.shape)}

    def animation_dict(self) -> dict[str, float]:
        """Animation parameters by unit name."""
        return {n: float(v) for n, v in zip(self.animation_names, self.animation)}

    def projected_vertices(self) -> np.ndarray:
        """All model vertices projected to the image (N, 2), pixels."""
        return self.camera.project(self.v_hat)

    def camera_vertices(self) -> np.ndarray:
        """The deformed mesh in camera coordinates (N, 3): ``R·v̂ + t`` of the head pose's
        pinhole camera (:attr:`pose_camera`), in model units (OpenCV axes: x right, y down,
        z forward).

        Raises
        ------
        FitError
            When there is no head pose (:attr:`has_pose` False; :attr:`pose_error` says why).
            A caller writing meshes checks :attr:`has_pose` first and falls back to ``v_hat``
            (model coordinates) or skips the mesh.
        """
        cam = self.pose_camera
        if cam is None:
            raise FitError(f"no head pose, so no mesh in camera coordinates: {self.pose_error}")
        return self.v_hat @ cam.R.T + cam.t

    def to_dict(self) -> dict:
        """The JSON form (plain types only)."""
        cam = self.camera.to_dict()
        pose = self.pose_dict()
        d = {
            "method": self.method,
            "camera": cam,
            "pose": pose,
            "shape": self.shape_dict(),
            "animation": self.animation_dict(),
            "estimable": {
                "shape": [self.shape_names[i] for i in self.estimated_shape],
                "animation": [self.animation_names[i] for i in self.estimated_animation],
                "non_estimable_shape": [self.shape_names[i] for i in self.non_estimable_shape],
                "non_estimable_animation": [self.animation_names[i] for i in self.non_estimable_animation],
            },
            "subsets": {
                "shape": [[self.shape_names[i] for i in U] for U in self.shape_subsets],
                "animation": [[self.animation_names[i] for i in U] for U in self.animation_subsets],
            },
            "e_flip": int(self.e_flip),
            "e_flipw": float(self.e_flipw),
            "mse_px2": float(self.mse_px2),
            "reprojection_rmse_px": float(self.reprojection_rmse_px),
            "prior": float(self.prior),
            "landmark_indices": self.landmark_indices,
            "landmarks": self.landmarks,
            "projected_landmarks": self.projected_landmarks,
            "cost_history": list(self.cost_history),
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "time_s": float(self.time_s),
            "lambda_t": float(self.lambda_t),
            "lambda_t_effective": float(self.lambda_t_effective),
            "lambda_c": float(self.lambda_c),
            "contour": self.contour,
            "finite": self.finite,
            "warnings": [str(w) for w in self.warnings],
            "warning_codes": list(self.warning_codes),
        }
        return _clean(d)
