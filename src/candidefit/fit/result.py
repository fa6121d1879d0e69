"""The result of a fit, in groups, and its JSON form.

Data flows one way: landmarks → :func:`candidefit.fit.fitting.fit_landmarks` → :class:`FitResult`
→ outputs (JSON, meshes, overlays, tables).

A :class:`FitResult` holds the fitted ``camera`` (a :class:`~candidefit.geometry.cameras.Camera`)
and three groups: :attr:`FitResult.parameters` (:class:`FitParameters`: ``s``, ``a``, which were
estimated, the subsets ``U_k``; addressable by unit name or short id, ``result.parameters["AUV11"]``),
:attr:`FitResult.diagnostics` (:class:`FitDiagnostics`: errors, ``e_flip``, ``g(T̂)``, how the fit
went, the settings) and :attr:`FitResult.mesh` (:class:`FitMesh`: ``v̂``, the feature points and
their fitted model points); :attr:`FitResult.options` are the options it was fitted with.
``result.shape``, ``result.animation``, ``result.mse_px2``, ``result.reprojection_rmse_px``,
``result.e_flip``, ``result.e_flipw`` and ``result.converged`` are read-only shortcuts into the
groups.

What an output should check: :attr:`FitResult.finite` (False: NaN/inf somewhere, the result is
not usable; a command should report the input as failed), :attr:`FitResult.has_pose` (False: no
head pose, then :meth:`FitResult.estimate_head_pose` raises :class:`~candidefit.errors.FitError`
saying why, :meth:`FitResult.pose_dict` is None and :meth:`FitResult.camera_vertices` raises;
``mesh.v_hat`` is the mesh in model coordinates), and :attr:`FitResult.warnings` (codes in
:data:`candidefit.fit.checks.WARNING_CODES`).

The mesh of a result is :meth:`FitResult.to_trimesh` and is written by :meth:`FitResult.export`
(OBJ, PLY, GLB, OFF or STL, atomically, through :mod:`candidefit.io.mesh`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from candidefit.errors import CandidefitError, FitError, InputError
from candidefit.fit.checks import WARNING_CODES, FitWarning, numeric_warnings, pose_checks
from candidefit.fit.head_frame import DEPTH_SD, FRONTAL_TILT_DEG, R_HEAD, SE_FLOOR_DEG, SE_INFLATION, head_angles
from candidefit.fit.options import FitOptions
from candidefit.geometry.cameras import Camera, PinholeCamera, camera_from_dict
from candidefit.geometry.head_pose import head_pose
from candidefit.geometry.rotations import R_FRONTAL
from candidefit.io import mesh as mesh_io
from candidefit.model.candide import CandideModel, lookup_unit
from candidefit.util.jsonable import to_jsonable

__all__ = ["FitResult", "FitParameters", "FitDiagnostics", "FitMesh", "FitWarning", "MESH_FRAMES", "to_jsonable"]

#: The frames of the mesh files (:meth:`FitResult.mesh_vertices`): y up (default), OpenCV's camera.
MESH_FRAMES = ("y-up", "camera")

#: The warning codes of the head pose (:func:`candidefit.fit.checks.pose_checks`); its
#: ``numerical_warning`` messages start with :data:`_POSE_NUMERIC_PREFIX`.
_POSE_CODES = ("no_head_pose", "face_turned_away", "pose_unreliable")
_POSE_NUMERIC_PREFIX = "head pose: "


# ----------------------------------------------------------------------------------------------
# the groups
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FitParameters:
    """The fitted parameters ``s`` and ``a`` of ``v̂ = v̄ + S·s + A·a`` (Eq. 1), and which were estimated.

    Indexable by unit name or short id: ``parameters["AUV11"]``, ``parameters["FAP3"]``,
    ``parameters["Head height"]`` (case and white space ignored, as
    :meth:`~candidefit.model.candide.CandideModel.animation_unit_index`).

    Attributes
    ----------
    shape, animation : ndarray
        All 14 shape and 65 animation parameters (zeros for those not estimated).
    shape_names, animation_names : tuple of str
        The model's unit names, in order.
    shape_ids, animation_ids : tuple of str
        The model's short unit ids (``AUV11``, ``FAP3``; a shape unit's id is its name).
    estimated_shape, estimated_animation : tuple of int
        Indices of the parameters that were estimated.
    non_estimable_shape, non_estimable_animation : tuple of int
        Indices of the parameters no feature-point vertex depends on.
    shape_subsets, animation_subsets : tuple of tuple of int
        The subsets ``U_k`` used (one subset of everything when subsets are off).
    model_fingerprint : str or None
        :attr:`CandideModel.fingerprint <candidefit.model.candide.CandideModel.fingerprint>` of
        the model fitted (None when not known).
    """

    shape: np.ndarray
    animation: np.ndarray
    shape_names: tuple[str, ...]
    animation_names: tuple[str, ...]
    shape_ids: tuple[str, ...]
    animation_ids: tuple[str, ...]
    estimated_shape: tuple[int, ...] = ()
    estimated_animation: tuple[int, ...] = ()
    non_estimable_shape: tuple[int, ...] = ()
    non_estimable_animation: tuple[int, ...] = ()
    shape_subsets: tuple[tuple[int, ...], ...] = ()
    animation_subsets: tuple[tuple[int, ...], ...] = ()
    model_fingerprint: str | None = None

    @classmethod
    def for_model(cls, model: CandideModel, shape: Any, animation: Any, **indices: Any) -> FitParameters:
        """The parameters ``s`` (shape) and ``a`` (animation) of Eq. 1 for ``model``, names and ids
        taken from it.

        Parameters
        ----------
        model : CandideModel
        shape, animation : array_like
            ``model.n_shape_units`` and ``model.n_animation_units`` values.
        **indices
            ``estimated_shape``, ``estimated_animation``, ``non_estimable_shape``,
            ``non_estimable_animation``, ``shape_subsets``, ``animation_subsets`` (see the class).

        Returns
        -------
        FitParameters
        """
        return cls(np.asarray(shape, dtype=float), np.asarray(animation, dtype=float),
                   model.shape_unit_names, model.animation_unit_names,
                   model.shape_unit_ids, model.animation_unit_ids, **indices,
                   model_fingerprint=model.fingerprint)

    def shape_index(self, key: str) -> int:
        """Index of the shape unit named ``key`` (name or short id, case and spaces ignored).

        Raises
        ------
        InputError
            When no shape unit has that name (the message names ``key``).
        """
        return lookup_unit(key, self.shape_names, self.shape_ids, "shape unit")

    def animation_index(self, key: str) -> int:
        """Index of the animation unit named ``key`` (``AUV11``, ``FAP 3`` or its full name).

        Raises
        ------
        InputError
            When no animation unit has that name (the message names ``key``).
        """
        return lookup_unit(key, self.animation_names, self.animation_ids, "animation unit")

    def __getitem__(self, key: str) -> float:
        """The value of the unit ``key``: an animation unit (``a_i``) or a shape unit (``s_i``)
        by name or short id.

        Raises
        ------
        KeyError
            When ``key`` is neither (the message names it).
        """
        if not isinstance(key, str):
            raise KeyError(f"parameter keys are unit names or short ids (str), got {key!r}")
        try:
            return float(self.animation[self.animation_index(key)])
        except InputError:
            pass
        try:
            return float(self.shape[self.shape_index(key)])
        except InputError:
            raise KeyError(f"unknown parameter {key!r}: neither an animation unit (ids "
                           f"{', '.join(self.animation_ids[:4])}, ...) nor a shape unit "
                           f"({', '.join(self.shape_ids[:2])}, ...)") from None

    def __contains__(self, key: object) -> bool:
        try:
            self[key]  # type: ignore[index]
        except KeyError:
            return False
        return True

    def shape_dict(self) -> dict[str, float]:
        """Shape parameters by unit name."""
        return {n: float(v) for n, v in zip(self.shape_names, self.shape, strict=True)}

    def animation_dict(self) -> dict[str, float]:
        """Animation parameters by unit name."""
        return {n: float(v) for n, v in zip(self.animation_names, self.animation, strict=True)}


@dataclass(frozen=True, eq=False)
class FitDiagnostics:
    """How well and how the fit went, and the settings it ran with.

    Attributes
    ----------
    mse_px2 : float
        The paper's MSE: mean squared 2D distance between feature points and projected model
        points (pixels²).
    reprojection_rmse_px : float
        ``sqrt(mse_px2)``.
    e_flip : int
        Triangles turned by more than 90° from the neutral model.
    e_flipw : float
        Summed area of those triangles (model units²).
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
    contour : str
        ``"fixed"`` or ``"dynamic"``.
    fit_warnings : tuple of FitWarning
        The warnings of the fit itself (:attr:`FitResult.warnings` adds the head pose's).
    """

    mse_px2: float
    reprojection_rmse_px: float
    e_flip: int
    e_flipw: float
    prior: float
    cost_history: tuple[float, ...]
    iterations: int
    converged: bool
    time_s: float
    lambda_t: float
    lambda_t_effective: float
    lambda_c: float
    contour: str = "fixed"
    fit_warnings: tuple[FitWarning, ...] = ()


@dataclass(frozen=True, eq=False)
class FitMesh:
    """The fitted mesh and the feature points it was fitted to.

    Attributes
    ----------
    v_hat : ndarray (N, 3)
        Deformed model ``v̂ = v̄ + S·s + A·a`` (Eq. 1, model coordinates).
    triangles : ndarray (T, 3)
    model_points : ndarray (M, 3) or None
        The fitted model points of the feature points (vertices, or points on outline edges for
        dynamic contour points), model coordinates.
    landmarks : ndarray (M, 2)
        The feature points used (pixels).
    projected_landmarks : ndarray (M, 2)
        Their fitted model points, projected (pixels).
    landmark_indices : ndarray (M,)
        Index of each used feature point in the landmark scheme.
    rigid_points : ndarray (M, 3) or None
        The head pose's points: the fitted face without expression (``v̄ + S·s``) at each feature
        point, NaN on the contour points (left out of the pose); None when not known (then the
        pose uses ``model_points``).
    """

    v_hat: np.ndarray = field(repr=False)
    triangles: np.ndarray = field(repr=False)
    model_points: np.ndarray | None = field(repr=False)
    landmarks: np.ndarray = field(repr=False)
    projected_landmarks: np.ndarray = field(repr=False)
    landmark_indices: np.ndarray = field(repr=False)
    rigid_points: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class _HeadPose:
    """The outcome of :meth:`FitResult.estimate_head_pose`: the pose camera or why there is none,
    and the RuntimeWarning messages of the estimate."""

    camera: PinholeCamera | None
    error: str | None
    numeric: tuple[str, ...] = ()
    #: yaw/pitch/roll standard errors (degrees) of the head pose, when it has them
    standard_errors: tuple[float, float, float] | None = None
    #: the anisotropy of the head pose's affine camera (:mod:`candidefit.geometry.head_pose`)
    anisotropy: float | None = None


# ----------------------------------------------------------------------------------------------
# the result
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted CANDIDE-3 face.

    Attributes
    ----------
    method : str
        The procedure (``DLT-S-lambda``, ``A6-WP``, …).
    camera : Camera
        The fitted camera (a :class:`~candidefit.geometry.cameras.Camera`: projective, pinhole or
        weak perspective); ``camera.project(v)`` maps model vertices to pixels.
    parameters : FitParameters
        ``s``, ``a``, which were estimated, the subsets ``U_k``.
    diagnostics : FitDiagnostics
        Errors, ``e_flip``, ``g(T̂)``, iterations, settings, the fit's warnings.
    mesh : FitMesh
        ``v̂``, triangles, the feature points and their fitted model points.
    image_size : (int, int) or None
        The image's ``(width, height)``, if known.
    focal_length : float or None
        The focal length the user gave, if any (pixels).
    options : FitOptions or None
        The options the fit ran with (validated; None for a result reloaded from a file written
        before they were recorded).
    """

    method: str
    camera: Camera
    parameters: FitParameters
    diagnostics: FitDiagnostics
    mesh: FitMesh
    image_size: tuple[int, int] | None = None
    focal_length: float | None = None
    options: FitOptions | None = None
    #: filled by the first :meth:`estimate_head_pose` (this object's own memo, not a module cache)
    _head_pose: _HeadPose | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        # the solver's last iterate may hold its rotation vector past π: the result's is |rvec| <= π
        object.__setattr__(self, "camera", self.camera.normalized())

    # --- shortcuts into the groups ------------------------------------------------------------
    @property
    def shape(self) -> np.ndarray:
        """``parameters.shape``: all shape parameters ``s``."""
        return self.parameters.shape

    @property
    def animation(self) -> np.ndarray:
        """``parameters.animation``: all animation parameters ``a``."""
        return self.parameters.animation

    @property
    def mse_px2(self) -> float:
        """``diagnostics.mse_px2``: the paper's MSE (pixels²)."""
        return self.diagnostics.mse_px2

    @property
    def reprojection_rmse_px(self) -> float:
        """``diagnostics.reprojection_rmse_px``: ``sqrt(mse_px2)``."""
        return self.diagnostics.reprojection_rmse_px

    @property
    def e_flip(self) -> int:
        """``diagnostics.e_flip``: triangles turned by more than 90°."""
        return self.diagnostics.e_flip

    @property
    def e_flipw(self) -> float:
        """``diagnostics.e_flipw``: their summed area."""
        return self.diagnostics.e_flipw

    @property
    def converged(self) -> bool:
        """``diagnostics.converged``."""
        return self.diagnostics.converged

    # --- head pose ----------------------------------------------------------------------------
    def _pose_state(self) -> _HeadPose:
        """The head-pose outcome, computed on the first call and kept on this object."""
        if self._head_pose is None:
            object.__setattr__(self, "_head_pose", self._compute_head_pose())
        return self._head_pose  # type: ignore[return-value]

    def _compute_head_pose(self) -> _HeadPose:
        """The head pose from ``mesh.rigid_points`` (their finite rows), else from all fitted
        model points (:func:`head_pose_state`)."""
        X, x = self.mesh.rigid_points, self.mesh.landmarks
        if X is None:
            X = self.mesh.model_points
            if X is None:
                return _HeadPose(None, "the result has no fitted model points")
        keep = np.all(np.isfinite(X), axis=1)
        return head_pose_state(self, X[keep], x[keep])

    def with_head_pose(self) -> FitResult:
        """This result with its head pose computed now (once); returns ``self``.
        :class:`~candidefit.fit.fitter.Fitter` calls it where it makes the result, so reading
        the pose or :attr:`warnings` later computes nothing."""
        self._pose_state()
        return self

    def estimate_head_pose(self) -> PinholeCamera:
        """The calibrated pinhole camera that gives the head pose.

        For a pinhole fit, the camera itself. Otherwise the scaled-orthographic pose of
        ``mesh.rigid_points`` (the fitted face without expression at the non-contour feature
        points; closed form, :func:`candidefit.geometry.head_pose.head_pose`) lifted to a
        pinhole camera with the given focal length, or ``max(width, height)`` of the image when
        none was given, and the principal point at the image centre. A general projective
        camera's own RQ decomposition is no head pose: its 11 degrees of freedom absorb shape and
        can mirror depth (it is still in ``camera`` of :meth:`to_dict`).

        The pose is computed once per result, by :class:`~candidefit.fit.fitter.Fitter` where it
        makes the result (:meth:`with_head_pose`; a result built otherwise computes it on first
        use): the outcome (camera or failure) is kept on this object, and :attr:`has_pose`,
        :attr:`pose_camera`, :attr:`pose_error`, :meth:`pose_dict`, :attr:`warnings` and
        :meth:`to_dict` use it.

        Returns
        -------
        PinholeCamera

        Raises
        ------
        FitError
            When there is no head pose: the fit is not finite, or the pose raised a
            :class:`~candidefit.errors.CandidefitError` or ``numpy.linalg.LinAlgError`` (e.g.
            coplanar rigid points; the message says which and why; :attr:`warnings` has a
            ``no_head_pose`` entry).
        """
        state = self._pose_state()
        if state.camera is None:
            raise FitError(f"no head pose: {state.error}")
        return state.camera

    @property
    def pose_camera(self) -> PinholeCamera | None:
        """The head pose's camera (:meth:`estimate_head_pose`, run once), or None when there is none."""
        return self._pose_state().camera

    @property
    def pose_error(self) -> str | None:
        """Why there is no head pose (None when there is one); runs :meth:`estimate_head_pose` once."""
        return self._pose_state().error

    @property
    def has_pose(self) -> bool:
        """Whether a head pose was found; runs :meth:`estimate_head_pose` once."""
        return self._pose_state().camera is not None

    def pose_dict(self) -> dict | None:
        """Head pose of :attr:`pose_camera`, or None when there is no head pose; made once, with the
        result (each call returns a copy).

        ``rotation``, ``rvec``, ``translation`` and ``focal_length`` are the camera's (model
        frame); ``yaw``, ``pitch``, ``roll`` (degrees) are the head frame's
        (:data:`candidefit.fit.head_frame.R_HEAD`, CANDIDE-3's frontal direction turned by
        ``frontal_tilt_deg`` about x); ``standard_errors`` their standard errors (degrees; None
        when the pose has none, e.g. a pinhole fit's own camera)."""
        return copy.deepcopy(self._pose)

    @cached_property
    def _pose(self) -> dict | None:
        """The head pose's dict, made once (for :meth:`pose_dict` and :attr:`warnings`)."""
        state = self._pose_state()
        cam = state.camera
        if cam is None:
            return None
        d = cam.pose_dict()
        d["yaw"], d["pitch"], d["roll"] = (float(v) for v in head_angles(cam.R))
        d["frontal_tilt_deg"] = FRONTAL_TILT_DEG
        se = state.standard_errors
        d["standard_errors"] = None if se is None else dict(zip(("yaw", "pitch", "roll"), map(float, se), strict=True))
        d["anisotropy"] = state.anisotropy
        return d

    @cached_property
    def warnings(self) -> tuple[FitWarning, ...]:
        """Every warning: the fit's (``diagnostics.fit_warnings``) and the head pose's
        (``no_head_pose``, ``face_turned_away``), each a :class:`~candidefit.fit.checks.FitWarning`
        ``"code: message"`` with a code of :data:`~candidefit.fit.checks.WARNING_CODES`.
        Runs :meth:`estimate_head_pose` once."""
        state = self._pose_state()
        return tuple(self.diagnostics.fit_warnings) + tuple(pose_checks(self._pose, state.error,
                                                                        list(state.numeric)))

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
        arrays = (P, self.shape, self.animation, self.mesh.v_hat, self.mesh.projected_landmarks,
                  [self.mse_px2, self.reprojection_rmse_px])
        return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)

    # --- derived outputs ----------------------------------------------------------------------
    def shape_dict(self) -> dict[str, float]:
        """Shape parameters by unit name."""
        return self.parameters.shape_dict()

    def animation_dict(self) -> dict[str, float]:
        """Animation parameters by unit name."""
        return self.parameters.animation_dict()

    def projected_vertices(self) -> np.ndarray:
        """All model vertices projected to the image (N, 2), pixels."""
        return self.camera.project(self.mesh.v_hat)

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
        return self.mesh.v_hat @ cam.R.T + cam.t

    def mesh_vertices(self, frame: str = "y-up") -> np.ndarray:
        """The mesh as written to files (N, 3), in model units. With a head pose, in ``frame``:
        ``"y-up"`` (default) the camera's frame with y up, x right, z toward the viewer (the camera
        at the origin looking down −z; OpenGL's and glTF's axes, what Blender, three.js and other
        y-up tools show upright): :meth:`camera_vertices` times ``diag(1, −1, −1)``;
        ``"camera"``: :meth:`camera_vertices` (OpenCV: x right, y down, z forward). Without a head
        pose, ``mesh.v_hat`` in model coordinates (y up, z toward the viewer) in either frame.
        Runs :meth:`estimate_head_pose` once.

        Raises
        ------
        InputError
            ``frame`` is not one of :data:`MESH_FRAMES` (``param="frame"``).
        """
        if frame not in MESH_FRAMES:
            raise InputError(f"frame must be one of {', '.join(MESH_FRAMES)}, got {frame!r}", param="frame")
        if not self.has_pose:
            return self.mesh.v_hat
        v = self.camera_vertices()
        return v if frame == "camera" else v @ R_FRONTAL

    def texture_coordinates(self) -> np.ndarray:
        """Texture coordinates (N, 2) of the mesh's vertices, origin at the bottom left (OBJ's
        rule): where each vertex projects in the photo, ``u = (x + 0.5) / w``,
        ``v = 1 − (y + 0.5) / h``, when the image size is known (the photo is the mesh's texture);
        else the frontal view of ``v̂`` (model x, y) scaled to [0, 1] over its extent. CANDIDE-3's
        ``.wfm`` holds no texture coordinates (its texture section is empty)."""
        if self.image_size is not None:
            w, h = self.image_size
            x = self.projected_vertices()
            return np.column_stack([(x[:, 0] + 0.5) / w, 1.0 - (x[:, 1] + 0.5) / h])
        xy = self.mesh.v_hat[:, :2]
        lo, span = xy.min(axis=0), np.ptp(xy, axis=0)
        return (xy - lo) / np.where(span > 0, span, 1.0)

    def _mesh_arrays(self, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices, triangles, uv)`` of the mesh files: :meth:`mesh_vertices` in ``frame``, the
        triangles wound outwards (:func:`candidefit.io.mesh.outward_triangles`), the
        :meth:`texture_coordinates`."""
        v = self.mesh_vertices(frame)
        return v, mesh_io.outward_triangles(self.mesh.triangles, self.mesh.v_hat), self.texture_coordinates()

    def to_trimesh(self, vertex_colors=None, frame: str = "y-up"):
        """The fitted mesh ``v̂`` (Eq. 1) as a :class:`trimesh.Trimesh`, vertex order kept, with
        vertex normals and texture coordinates (:meth:`texture_coordinates`; vertex colours
        instead when given), the triangles wound outwards.

        Parameters
        ----------
        vertex_colors : array_like, shape (N, 3) or (N, 4), optional
        frame : {"y-up", "camera"}
            The axes of a mesh with a head pose (:meth:`mesh_vertices`).

        Returns
        -------
        trimesh.Trimesh
            In the head pose's ``frame`` when the result has a head pose, else in model
            coordinates (:meth:`mesh_vertices`; estimates the head pose once per result).

        Raises
        ------
        InputError
            If the mesh is not finite or ``frame`` unknown.
        """
        v, t, uv = self._mesh_arrays(frame)
        return mesh_io.to_trimesh(v, t, vertex_colors, uv)

    def mesh_bytes(self, file_type: str, path=None, vertex_colors=None, frame: str = "y-up") -> bytes:
        """The fitted mesh (:meth:`to_trimesh`'s) encoded as ``file_type`` (one of
        :data:`candidefit.io.mesh.MESH_FILE_TYPES`; ``path`` is named by the errors)."""
        v, t, uv = self._mesh_arrays(frame)
        return mesh_io.mesh_bytes(v, t, file_type, vertex_colors, path, uv)

    def export(self, path, file_type: str | None = None, vertex_colors=None, frame: str = "y-up"):
        """Write the fitted mesh to ``path`` (OBJ, PLY, GLB, OFF or STL by suffix), atomically.

        The mesh is the one ``candidefit fit`` writes (:meth:`to_trimesh`): in the y-up frame
        (default) or the camera frame when there is a head pose, else model coordinates
        (:meth:`mesh_vertices`), with normals and texture coordinates (docs/formats.md, "Meshes").

        Parameters
        ----------
        path : str or Path
        file_type : str, optional
            Overrides the type taken from ``path``'s suffix.
        vertex_colors : array_like, optional
        frame : {"y-up", "camera"}

        Returns
        -------
        Path
            ``path``.

        Raises
        ------
        InputError
            Unknown file type (naming ``path``) or frame, a non-finite mesh, or the file cannot be
            written.
        """
        v, t, uv = self._mesh_arrays(frame)
        return mesh_io.export_mesh(v, t, path, file_type, vertex_colors, uv)

    # --- glTF with the units as morph targets (candidefit.io.gltf) -----------------------------
    def gltf_bytes(self, model: CandideModel | None = None) -> bytes:
        """The result as glTF 2.0 binary: base ``v̄ + S·s``, the animation units as morph targets
        with the weights ``a`` (Eq. 1), the head pose as the node transform and the photo's
        camera (:func:`candidefit.io.gltf.glb_bytes`; no head pose: the identity, model
        coordinates, no camera).

        Parameters
        ----------
        model : CandideModel, optional
            The model the result was fitted with (default
            :func:`candidefit.model.lookup.load_model`).

        Returns
        -------
        bytes

        Raises
        ------
        InputError
            ``model`` is not the result's (other unit names, or ``v̂`` is not its Eq. 1), a
            non-finite result, pygltflib not installed.
        """
        from candidefit.io import gltf

        if model is None:
            from candidefit.model.lookup import load_model

            model = load_model()
        p = self.parameters
        if (p.shape_names != model.shape_unit_names or p.animation_names != model.animation_unit_names
                or self.mesh.v_hat.shape != model.vertices.shape
                or not np.allclose(self.mesh.v_hat, model.deform(self.shape, self.animation), rtol=0.0, atol=1e-6)):
            raise InputError("the result is not of this model (its units or mesh differ)", model.path, param="model")
        cam = self.pose_camera
        pose = None if cam is None else gltf.HeadPose(cam.R, cam.t)
        view = (None if cam is None or self.image_size is None
                else gltf.PhotoView(cam.focal_length, *self.image_size))
        return gltf.glb_bytes(model, self.shape, self.animation, pose,
                              extras={"method": self.method, "e_flip": int(self.e_flip),
                                      "reprojection_rmse_px": float(self.reprojection_rmse_px)}, view=view)

    def to_gltf(self, path, model: CandideModel | None = None):
        """Write :meth:`gltf_bytes` to ``path`` (``.glb``) atomically; returns ``path`` as a Path."""
        from candidefit.io.gltf import save_glb

        return save_glb(path, self.gltf_bytes(model))

    # --- JSON ---------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON form (plain types only; non-finite values are None)."""
        p, g, m = self.parameters, self.diagnostics, self.mesh
        d = {
            "model_fingerprint": p.model_fingerprint,
            "method": self.method,
            "camera": self.camera.to_dict(),
            "pose": self.pose_dict(),
            "shape": self.shape_dict(),
            "animation": self.animation_dict(),
            "estimable": {
                "shape": [p.shape_names[i] for i in p.estimated_shape],
                "animation": [p.animation_names[i] for i in p.estimated_animation],
                "non_estimable_shape": [p.shape_names[i] for i in p.non_estimable_shape],
                "non_estimable_animation": [p.animation_names[i] for i in p.non_estimable_animation],
            },
            "subsets": {
                "shape": [[p.shape_names[i] for i in U] for U in p.shape_subsets],
                "animation": [[p.animation_names[i] for i in U] for U in p.animation_subsets],
            },
            "e_flip": int(g.e_flip),
            "e_flipw": float(g.e_flipw),
            "mse_px2": float(g.mse_px2),
            "reprojection_rmse_px": float(g.reprojection_rmse_px),
            "prior": float(g.prior),
            "landmark_indices": m.landmark_indices,
            "landmarks": m.landmarks,
            "projected_landmarks": m.projected_landmarks,
            "cost_history": list(g.cost_history),
            "iterations": int(g.iterations),
            "converged": bool(g.converged),
            "time_s": float(g.time_s),
            "lambda_t": float(g.lambda_t),
            "lambda_t_effective": float(g.lambda_t_effective),
            "lambda_c": float(g.lambda_c),
            "contour": g.contour,
            "finite": self.finite,
            "warnings": [str(w) for w in self.warnings],
            "warning_codes": list(self.warning_codes),
            # additions for from_dict
            "model_points": m.model_points,
            "image_size": None if self.image_size is None else list(self.image_size),
            "focal_length": self.focal_length,
            "options": None if self.options is None else self.options.to_dict(),
        }
        return to_jsonable(d)

    @classmethod
    def from_dict(cls, d: Mapping, model: CandideModel | None = None, face: int = 0) -> FitResult:
        """Reload a result from its JSON form: :meth:`to_dict`, or a ``NAME.json`` of ``candidefit fit``.

        The parameters, camera (:func:`~candidefit.geometry.cameras.camera_from_dict`),
        diagnostics, feature points, head pose, warnings and ``options``
        (:meth:`FitOptions.from_dict <candidefit.fit.options.FitOptions.from_dict>`; None when
        ``d`` has none, as files written before they were recorded) come from ``d``; the mesh ``v̂`` is
        rebuilt from ``model`` (Eq. 1, :meth:`~candidefit.model.candide.CandideModel.deform`). A
        ``model_fingerprint`` in ``d`` must be ``model``'s (files written before it was recorded
        have none and are accepted).
        ``None`` (a non-finite value in JSON) becomes NaN. ``from_dict(r.to_dict()).to_dict()``
        equals ``r.to_dict()``.

        Parameters
        ----------
        d : mapping
            A result's JSON object, or a file's object with a ``faces`` list (then face ``face``).
        model : CandideModel, optional
            The model the result was fitted with (default:
            :func:`candidefit.model.lookup.load_model`); its unit names must be those of ``d``.
        face : int
            Which face of a ``faces`` list.

        Returns
        -------
        FitResult

        Raises
        ------
        InputError
            On a missing key, a bad value, a face index out of range, a ``model_fingerprint``
            or units that are not the model's (the message names the key).
        """
        d = _face_dict(d, face)
        if model is None:
            from candidefit.model.lookup import load_model

            model = load_model()
        try:
            return _result_from_dict(cls, d, model)
        except KeyError as exc:
            raise InputError(f"the result lacks the key {exc.args[0]!r}", param="d") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"bad value in the result: {exc}", param="d") from None


def _pose_focal(result: FitResult, landmarks: np.ndarray) -> tuple[float, tuple[float, float]]:
    """Focal length and principal point of the head pose's pinhole camera: the given focal length,
    or ``max(width, height)`` of the image (about a 53° field of view) with the principal point
    at its centre; without an image a face that fills about a quarter of the frame, centred."""
    if result.image_size is not None:
        w, h = result.image_size
        return result.focal_length or float(max(w, h)), ((w - 1) / 2.0, (h - 1) / 2.0)
    pp = tuple(float(v) for v in landmarks.mean(axis=0))
    return result.focal_length or 4.0 * float(np.ptp(landmarks, axis=0).max()), pp  # type: ignore[return-value]


def head_pose_state(result: FitResult, X: np.ndarray, landmarks: np.ndarray) -> _HeadPose:
    """The head pose of ``result``: its own camera when that is a calibrated pinhole camera, else
    the scaled-orthographic pose of the rigid points ``X`` (M, 3) seen at ``landmarks`` (M, 2)
    with standard errors (:func:`candidefit.geometry.head_pose.head_pose`), or why there is none."""
    own = result.camera.pose_camera()  # a calibrated pinhole camera is its own pose
    if own is not None:
        return _HeadPose(own, None)
    if not result.finite:
        return _HeadPose(None, "the fit is not finite")
    f, pp = _pose_focal(result, landmarks)
    numeric: list[str] = []
    try:
        with numeric_warnings(numeric):
            pose = head_pose(X, landmarks, f, pp, frame=R_HEAD, se_factor=SE_INFLATION, se_floor_deg=SE_FLOOR_DEG,
                             depth_sd=DEPTH_SD)
    except (CandidefitError, np.linalg.LinAlgError) as exc:  # degenerate: no pose; the fit stands
        depth = float(np.ptp(X[:, 2])) if len(X) else 0.0
        return _HeadPose(None, (f"no scaled-orthographic pose fits the {len(X)} rigid model points (depth "
                                f"extent {depth:.3g} model units; the neutral face's feature points span about "
                                f"0.5): {exc}"), tuple(numeric))
    if not (np.all(np.isfinite(pose.standard_errors)) and np.all(np.isfinite(pose.camera.t))):
        return _HeadPose(None, f"the scaled-orthographic pose of the {len(X)} rigid model points is not finite",
                         tuple(numeric))
    yaw, pitch, roll = (float(v) for v in pose.standard_errors)
    return _HeadPose(pose.camera, None, tuple(numeric), (yaw, pitch, roll), pose.anisotropy)


# ----------------------------------------------------------------------------------------------
# from_dict helpers
# ----------------------------------------------------------------------------------------------

def _face_dict(d: Any, face: int) -> Mapping:
    if not isinstance(d, Mapping):
        raise InputError(f"d must be a mapping (a result's JSON object), got {type(d).__name__}", param="d")
    if "faces" not in d:
        return d
    faces = d["faces"]
    if not isinstance(faces, list) or not -len(faces) <= face < len(faces):
        n = len(faces) if isinstance(faces, list) else 0
        raise InputError(f"face {face} asked for, but the result has {n} face(s)", param="face")
    return faces[face]


def _floats(values: Any, shape: tuple | None = None, name: str = "") -> np.ndarray:
    """JSON numbers (None = NaN) as a float array of the given shape."""
    a = np.array(values if values is not None else [], dtype=object)
    a = np.where(a == None, np.nan, a).astype(float)  # noqa: E711 - elementwise None test
    if shape is not None and a.shape != shape and not (a.size == 0 and 0 in shape):
        raise InputError(f"{name} must have shape {shape}, got {a.shape}", param="d")
    return a.reshape(shape) if shape is not None else a


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


def _by_name(values: Mapping, names: tuple[str, ...], what: str) -> np.ndarray:
    if tuple(values) != tuple(names):
        raise InputError(f"the result's {what} units are not the model's ({len(values)} given, the model has "
                         f"{len(names)}; pass the model it was fitted with)", param="model")
    return _floats(list(values.values()), (len(names),), what)


def _split_warnings(strings: list) -> tuple[tuple[FitWarning, ...], _HeadPose | None, tuple[str, ...]]:
    """The fit's warnings, the head pose's failure (or None) and its numeric messages, from
    ``to_dict()["warnings"]`` (the fit's first, then the head pose's)."""
    warns = []
    for s in strings:
        code, _, message = str(s).partition(": ")
        if code not in WARNING_CODES:
            raise InputError(f"unknown warning code {code!r} in warnings", param="d")
        warns.append(FitWarning(code, message))

    def is_pose(w: FitWarning) -> bool:
        return w.code in _POSE_CODES or (w.code == "numerical_warning"
                                         and w.message.startswith(_POSE_NUMERIC_PREFIX))

    k = len(warns)
    while k > 0 and is_pose(warns[k - 1]):
        k -= 1
    pose = warns[k:]
    numeric = tuple(m for w in pose if w.code == "numerical_warning"
                    for m in w.message[len(_POSE_NUMERIC_PREFIX):].split("; "))
    failed = next((_HeadPose(None, w.message, numeric) for w in pose if w.code == "no_head_pose"), None)
    return tuple(warns[:k]), failed, numeric


def _saved_pose(pose: Mapping, numeric: tuple[str, ...]) -> _HeadPose:
    """The head pose of a saved result's ``pose`` (its camera, standard errors, anisotropy)."""
    se = pose.get("standard_errors")
    aniso = pose.get("anisotropy")
    return _HeadPose(camera_from_dict(pose), None, numeric,  # type: ignore[arg-type]
                     None if se is None else (_float(se["yaw"]), _float(se["pitch"]), _float(se["roll"])),
                     None if aniso is None else _float(aniso))


def _check_fingerprint(d: Mapping, model: CandideModel) -> None:
    """Refuse a result whose ``model_fingerprint`` (when it has one) is not ``model``'s."""
    fp = d.get("model_fingerprint")
    if fp is not None and fp != model.fingerprint:
        raise InputError(f"the result's model_fingerprint {str(fp)[:12]}... is not the model's "
                         f"({model.fingerprint[:12]}...): pass the model it was fitted with", param="model")


def _result_from_dict(cls: type[FitResult], d: Mapping, model: CandideModel) -> FitResult:
    _check_fingerprint(d, model)
    idx_s, idx_a = model.shape_unit_index, model.animation_unit_index
    est, sub = d["estimable"], d["subsets"]
    shape = _by_name(d["shape"], model.shape_unit_names, "shape")
    animation = _by_name(d["animation"], model.animation_unit_names, "animation")
    parameters = FitParameters.for_model(
        model, shape, animation,
        estimated_shape=tuple(idx_s(n) for n in est["shape"]),
        estimated_animation=tuple(idx_a(n) for n in est["animation"]),
        non_estimable_shape=tuple(idx_s(n) for n in est["non_estimable_shape"]),
        non_estimable_animation=tuple(idx_a(n) for n in est["non_estimable_animation"]),
        shape_subsets=tuple(tuple(idx_s(n) for n in U) for U in sub["shape"]),
        animation_subsets=tuple(tuple(idx_a(n) for n in U) for U in sub["animation"]))
    fit_warnings, failed, numeric = _split_warnings(d["warnings"])
    diagnostics = FitDiagnostics(
        mse_px2=_float(d["mse_px2"]), reprojection_rmse_px=_float(d["reprojection_rmse_px"]),
        e_flip=int(d["e_flip"]), e_flipw=_float(d["e_flipw"]), prior=_float(d["prior"]),
        cost_history=tuple(_float(c) for c in d["cost_history"]), iterations=int(d["iterations"]),
        converged=bool(d["converged"]), time_s=_float(d["time_s"]), lambda_t=_float(d["lambda_t"]),
        lambda_t_effective=_float(d["lambda_t_effective"]), lambda_c=_float(d["lambda_c"]),
        contour=str(d["contour"]), fit_warnings=fit_warnings)
    landmarks = _floats(d["landmarks"], None, "landmarks").reshape(-1, 2)
    n = len(landmarks)
    points = d.get("model_points")
    mesh = FitMesh(
        v_hat=model.deform(shape, animation), triangles=model.triangles,
        model_points=None if points is None else _floats(points, (n, 3), "model_points"),
        landmarks=landmarks, projected_landmarks=_floats(d["projected_landmarks"], (n, 2), "projected_landmarks"),
        landmark_indices=np.asarray(d["landmark_indices"], dtype=np.int64).reshape(n))
    size = d.get("image_size")
    focal = d.get("focal_length")
    options = d.get("options")  # None in files written before the options were recorded
    result = cls(str(d["method"]), camera_from_dict(d["camera"]), parameters, diagnostics, mesh,
                 image_size=None if size is None else (int(size[0]), int(size[1])),
                 focal_length=None if focal is None else float(focal),
                 options=None if options is None else FitOptions.from_dict(options))
    pose = d["pose"]
    state = failed if pose is None else _saved_pose(pose, numeric)
    if state is None:  # no pose and no no_head_pose warning: an older file; say so
        state = _HeadPose(None, "no head pose in the saved result", numeric)
    object.__setattr__(result, "_head_pose", state)
    return result
