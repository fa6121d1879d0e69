"""The result of a fit (:class:`FitResult`: the camera, :class:`FitParameters`,
:class:`FitDiagnostics`, :class:`FitMesh`, the head pose, the warnings), its meshes and its JSON form.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.camera_step import FitPose
from candidefit.fit.checks import FitWarning, finite_values, unit_checks
from candidefit.fit.options import FitOptions
from candidefit.geometry.cameras import Camera, camera_from_dict
from candidefit.geometry.rotations import R_FRONTAL
from candidefit.io import mesh as mesh_io
from candidefit.model.candide import CandideModel, lookup_unit
from candidefit.util.atomic import write_file
from candidefit.util.jsonable import to_jsonable
from candidefit.util.words import counted

__all__ = ["FitResult", "FitParameters", "FitDiagnostics", "FitMesh", "FitPose", "FitWarning", "MESH_FRAMES",
           "check_same_model", "to_jsonable"]

#: The frames of the mesh files: y up (default; OpenGL's and glTF's axes), OpenCV's camera.
MESH_FRAMES = ("y-up", "camera")

#: The file type :meth:`FitResult.export` writes as glTF with the units as morph targets.
MORPH_GLB = "morph.glb"


@dataclass(frozen=True, eq=False)
class FitParameters:
    """The fitted ``s`` (shape) and ``a`` (animation) of ``v̂ = v̄ + S·s + A·a`` (Eq. 1).

    Indexable by unit name or short id (``parameters["AUV11"]``, ``parameters["Jaw drop"]``,
    ``parameters["FAP 3"]``, ``parameters["SU0"]``, case and white space ignored). ``estimated_*``
    and ``non_estimable_*`` are unit indices (estimated; not estimated: not estimable, not the method's, or tied),
    ``*_subsets`` the subsets ``U_k`` used,
    ``model_fingerprint`` the fitted model's (None when not known); ``se`` the standard error of
    every unit ``[s, a]`` (NaN: not estimated; None: not known; :mod:`candidefit.fit.uncertainty`),
    ``undetermined`` the short ids of the units whose standard error exceeds their typical range.
    """

    s: np.ndarray
    a: np.ndarray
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
    se: np.ndarray | None = field(default=None, repr=False)
    undetermined: tuple[str, ...] = ()

    @classmethod
    def for_model(cls, model: CandideModel, s: Any, a: Any, **indices: Any) -> FitParameters:
        """The parameters ``s``, ``a`` of ``model`` (names and ids taken from it); ``indices``:
        the other fields (``estimated_*``, ``non_estimable_*``, ``*_subsets``, ``se``, ``undetermined``)."""
        return cls(np.asarray(s, dtype=float), np.asarray(a, dtype=float), model.shape_unit_names,
                   model.animation_unit_names, model.shape_unit_ids, model.animation_unit_ids, **indices,
                   model_fingerprint=model.fingerprint)

    def __getitem__(self, key: str) -> float:
        """The value of an animation unit (``a_i``) or shape unit (``s_i``) by name or short id.

        Raises
        ------
        KeyError
            When ``key`` is neither (the message names it).
        """
        return float(np.concatenate([self.s, self.a])[self._position(key)])

    def standard_error(self, key: str) -> float:
        """The standard error of a unit by name or short id, as ``parameters[key]`` takes it (NaN:
        not estimated, or not known); KeyError as ``parameters[key]``."""
        k = self._position(key)
        return math.nan if self.se is None else float(self.se[k])

    def _position(self, key: str) -> int:
        """The position of the unit ``key`` (name or short id) in ``[s, a]``; KeyError if none."""
        if not isinstance(key, str):
            raise KeyError(f"parameter keys are unit names or short ids (str), got {key!r}")
        for offset, names, ids, what in ((len(self.s), self.animation_names, self.animation_ids, "animation unit"),
                                         (0, self.shape_names, self.shape_ids, "shape unit")):
            try:
                return offset + lookup_unit(key, names, ids, what)
            except InputError:
                pass
        raise KeyError(f"unknown parameter {key!r}: a short id ({self.shape_ids[0]} … {self.shape_ids[-1]} for "
                       f"the shape units, {', '.join(self.animation_ids[:3])}, … for the animation units) or "
                       "a unit's name")

    def __contains__(self, key: object) -> bool:
        try:
            self[key]  # type: ignore[index]
        except KeyError:
            return False
        return True

    @property
    def standard_errors(self) -> dict[str, float]:
        """The standard error of every unit by short id (NaN: not estimated; empty: not known; by name:
        :meth:`standard_error`)."""
        if self.se is None:
            return {}
        return {k: float(v) for k, v in zip(self.shape_ids + self.animation_ids, self.se, strict=True)}

    def shape_dict(self) -> dict[str, float]:
        """Shape parameters by unit name."""
        return {n: float(v) for n, v in zip(self.shape_names, self.s, strict=True)}

    def animation_dict(self) -> dict[str, float]:
        """Animation parameters by unit name."""
        return {n: float(v) for n, v in zip(self.animation_names, self.a, strict=True)}


@dataclass(frozen=True, eq=False)
class FitDiagnostics:
    """How well and how the fit went, and the settings it ran with.

    ``mse_px2`` is the paper's MSE (mean squared 2D distance between the feature points and the
    projected model points, pixels²), ``reprojection_rmse_px`` its root; ``e_flip`` the triangles
    turned by more than 90° from the neutral model and ``e_flipw`` their summed area; ``prior``
    ``g(T̂)`` (Eq. 9); ``cost_history`` the Eq. 10 cost per outer iteration (the dynamic contour
    may raise it; the result is the lowest-cost state); ``converged``: met its tolerance and every
    value finite; ``lambda_t_effective`` the prior weight used (``λ_t`` scaled to the face,
    :func:`candidefit.fit.fitting.effective_lambda`); ``contour`` ``"fixed"`` or ``"dynamic"``.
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


@dataclass(frozen=True, eq=False)
class FitMesh:
    """The fitted mesh and the feature points it was fitted to.

    ``v_hat`` (N, 3) is ``v̄ + S·s + A·a`` (Eq. 1, model coordinates); ``model_points`` (M, 3) the
    fitted model points of the feature points (vertices, or points on outline edges for dynamic
    contour points); ``landmarks`` (M, 2) the feature points used and ``projected_landmarks``
    (M, 2) their fitted model points projected (pixels); ``landmark_indices`` (M,) their indices
    in the landmark scheme; ``rigid_points`` (M, 3) the face without expression (``v̄ + S·s``) at
    each feature point, NaN on the contour (the head pose's points; None: not known).
    """

    v_hat: np.ndarray = field(repr=False)
    triangles: np.ndarray = field(repr=False)
    model_points: np.ndarray | None = field(repr=False)
    landmarks: np.ndarray = field(repr=False)
    projected_landmarks: np.ndarray = field(repr=False)
    landmark_indices: np.ndarray = field(repr=False)
    rigid_points: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class FitResult:
    """A fitted CANDIDE-3 face.

    ``method`` is the procedure (``DLT-S-lambda``, ``A6-WP``, …); ``camera`` the fitted
    :class:`~candidefit.geometry.cameras.Camera` (``camera.project(v)``: model to pixels);
    ``pose`` the head pose (:func:`candidefit.fit.camera_step.with_head_pose` computes it once,
    where the :class:`~candidefit.fit.fitter.Fitter` makes the result; None: none, see
    ``warnings``); ``warnings`` every :class:`~candidefit.fit.checks.FitWarning` (``w.code``);
    ``image_size`` ``(width, height)`` and ``focal_length`` (pixels) as given, if known;
    ``options`` the validated options of the fit (None for a file written before they were recorded).
    """

    method: str
    camera: Camera
    parameters: FitParameters
    diagnostics: FitDiagnostics
    mesh: FitMesh
    pose: FitPose | None = None
    warnings: tuple[FitWarning, ...] = ()
    image_size: tuple[int, int] | None = None
    focal_length: float | None = None
    options: FitOptions | None = None

    def __post_init__(self):
        # the solver's last iterate may hold its rotation vector past π: the result's is |rvec| <= π
        object.__setattr__(self, "camera", self.camera.normalized())
        object.__setattr__(self, "warnings", tuple(self.warnings))

    @cached_property
    def finite(self) -> bool:
        """Whether every value (camera, parameters, mesh, projected points, errors) is finite; a
        result that is not has a ``non_finite`` warning and must not be used."""
        g = self.diagnostics
        return finite_values(self.camera, self.parameters.s, self.parameters.a, self.mesh.v_hat,
                             self.mesh.projected_landmarks, [g.mse_px2, g.reprojection_rmse_px])

    # --- meshes -------------------------------------------------------------------------------
    def _mesh_arrays(self, frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices, triangles, uv)`` of the mesh files: with a head pose the mesh in camera
        coordinates, ``frame`` ``"camera"`` (OpenCV) or ``"y-up"`` (times ``diag(1, −1, −1)``),
        else ``v̂`` (model coordinates); the triangles wound outwards; the uv of where each vertex
        projects in the photo (origin bottom left), else of the frontal view."""
        if frame not in MESH_FRAMES:
            raise InputError(f"frame must be one of {', '.join(MESH_FRAMES)}, got {frame!r}", param="frame")
        v = self.mesh.v_hat
        if self.pose is not None:
            v = self.pose.to_camera(v)
            v = v if frame == "camera" else v @ R_FRONTAL
        if self.image_size is not None:
            w, h = self.image_size
            x = self.camera.project(self.mesh.v_hat)
            uv = np.column_stack([(x[:, 0] + 0.5) / w, 1.0 - (x[:, 1] + 0.5) / h])
        else:
            xy = self.mesh.v_hat[:, :2]
            lo, span = xy.min(axis=0), np.ptp(xy, axis=0)
            uv = (xy - lo) / np.where(span > 0, span, 1.0)
        return v, mesh_io.outward_triangles(self.mesh.triangles, self.mesh.v_hat), uv

    def to_trimesh(self, vertex_colors=None, frame: str = "y-up"):
        """The mesh of the files (see :meth:`export`) as a :class:`trimesh.Trimesh`, vertex order
        kept, with normals and texture coordinates (vertex colours instead when given).

        Raises
        ------
        InputError
            A non-finite mesh or an unknown ``frame``.
        """
        v, t, uv = self._mesh_arrays(frame)
        return mesh_io.to_trimesh(v, t, vertex_colors, uv)

    def export(self, path, file_type: str | None = None, *, frame: str = "y-up", vertex_colors=None,
               model: CandideModel | None = None) -> Path:
        """Write the fitted mesh to ``path`` atomically, the format by its suffix (or ``file_type``),
        making the folders it lacks (as every writer: :func:`candidefit.util.atomic.write_file`).

        ``.obj``, ``.ply``, ``.glb``, ``.off``, ``.stl``: the mesh in the head pose's ``frame``
        (``"y-up"``: x right, y up, z toward the viewer; ``"camera"``: OpenCV's), model
        coordinates without a head pose, with normals and texture coordinates (docs/formats.md,
        "Meshes"). ``.morph.glb``: glTF with the base ``v̄ + S·s``, the animation units as morph
        targets weighted by ``a``, the head pose as the node transform and the photo's camera
        (:func:`candidefit.io.gltf.glb_bytes`; ``model`` default
        :func:`candidefit.model.lookup.load_model`, it must be the result's).

        Raises
        ------
        InputError
            Unknown file type (naming ``path``) or frame, a non-finite mesh, another model, no
            pygltflib, or the file (or a folder it lacks) cannot be written (naming ``path``).
        """
        if file_type == MORPH_GLB or (file_type is None and str(path).lower().endswith("." + MORPH_GLB)):
            return write_file(path, self._glb_bytes(model))
        if Path(path).is_dir():
            raise InputError(f"is a folder; give a mesh file name (face.obj, face.{MORPH_GLB} ...)", path, param="path")
        try:
            mesh_io.mesh_file_type(path, file_type)
        except InputError as exc:  # the mesh formats and this method's own one
            raise InputError(f"{exc.message}, .{MORPH_GLB}", path, param="path" if file_type is None else "file_type") \
                from None
        v, t, uv = self._mesh_arrays(frame)
        return mesh_io.export_mesh(v, t, path, file_type, vertex_colors, uv)

    def _glb_bytes(self, model: CandideModel | None) -> bytes:
        from candidefit.io import gltf
        from candidefit.model.lookup import given_model

        model = given_model(model)
        p = self.parameters
        if (p.shape_names != model.shape_unit_names or p.animation_names != model.animation_unit_names
                or self.mesh.v_hat.shape != model.vertices.shape
                or not np.allclose(self.mesh.v_hat, model.deform(p.s, p.a), rtol=0.0, atol=1e-6)):
            raise InputError("the result is not of this model (its units or mesh differ)", model.path, param="model")
        cam = None if self.pose is None else self.pose.camera
        view = None if cam is None or self.image_size is None else gltf.PhotoView(cam.focal_length, *self.image_size)
        g = self.diagnostics
        return gltf.glb_bytes(model, p.s, p.a, None if cam is None else gltf.HeadPose(cam.R, cam.t),
                              extras={"method": self.method, "e_flip": int(g.e_flip),
                                      "reprojection_rmse_px": float(g.reprojection_rmse_px)}, view=view,
                              uv=self._mesh_arrays("y-up")[2] * [1.0, -1.0] + [0.0, 1.0])  # glTF's v runs down

    # --- JSON ---------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON form (plain types only; non-finite values are None)."""
        p, g, m = self.parameters, self.diagnostics, self.mesh

        def names(all_names: tuple[str, ...], idx: Any) -> list[str]:
            return [all_names[i] for i in idx]

        return to_jsonable({
            "model_fingerprint": p.model_fingerprint, "method": self.method, "camera": self.camera.to_dict(),
            "pose": None if self.pose is None else self.pose.to_dict(),
            "shape": p.shape_dict(), "animation": p.animation_dict(),
            "standard_errors": None if p.se is None else {
                "shape": dict(zip(p.shape_names, p.se[:len(p.s)], strict=True)),
                "animation": dict(zip(p.animation_names, p.se[len(p.s):], strict=True))},
            "undetermined": list(p.undetermined),
            "estimable": {"shape": names(p.shape_names, p.estimated_shape),
                          "animation": names(p.animation_names, p.estimated_animation),
                          "non_estimable_shape": names(p.shape_names, p.non_estimable_shape),
                          "non_estimable_animation": names(p.animation_names, p.non_estimable_animation)},
            "subsets": {"shape": [names(p.shape_names, U) for U in p.shape_subsets],
                        "animation": [names(p.animation_names, U) for U in p.animation_subsets]},
            **asdict(g), "landmark_indices": m.landmark_indices, "landmarks": m.landmarks,
            "projected_landmarks": m.projected_landmarks, "finite": self.finite,
            "warnings": [str(w) for w in self.warnings], "warning_codes": [w.code for w in self.warnings],
            # additions for from_dict
            "model_points": m.model_points, "image_size": None if self.image_size is None else list(self.image_size),
            "focal_length": self.focal_length, "options": None if self.options is None else self.options.to_dict(),
        })

    @classmethod
    def from_dict(cls, d: Mapping, model: CandideModel | None = None, face: int | None = None) -> FitResult:
        """Reload a result from :meth:`to_dict`, or face ``face`` of a ``NAME.json`` of ``candidefit fit``
        (None: its one face; an error if it has several).

        The mesh ``v̂`` is rebuilt from ``model`` (default :func:`candidefit.model.lookup.load_model`;
        its units and fingerprint must be the file's), ``None`` (a non-finite value) becomes NaN;
        ``from_dict(r.to_dict()).to_dict() == r.to_dict()``. Values a fit would warn about get its
        warning if the file lacks it (``non_finite``; ``extreme_units``, e.g. a unit of 1e300).

        Raises
        ------
        InputError
            A missing key, a bad value, a face index out of range or not given for several faces,
            another model (naming the key).
        """
        from candidefit.model.lookup import given_model

        d, model = _face_dict(d, face), given_model(model)
        try:
            return _result_from_dict(cls, d, model)
        except KeyError as exc:
            raise InputError(f"the result lacks the key {exc.args[0]!r}", param="d") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"bad value in the result: {exc}", param="d") from None


# --- from_dict helpers ------------------------------------------------------------------------

def _face_dict(d: Any, face: int | None) -> Mapping:
    if not isinstance(d, Mapping):
        raise InputError(f"d must be a mapping (a result's JSON object), got {type(d).__name__}", param="d")
    if "faces" not in d:
        if "images" in d or "video" in d:
            raise InputError("several photos' results ({'images': [...]}): pass one of its images" if "images" in d
                             else "a track's manifest: its frames' results are in its table (read_track_table)",
                             param="d")
        return d
    faces = d["faces"]
    n = len(faces) if isinstance(faces, list) else 0
    if face is None and n > 1:
        raise InputError(f"the result has {n} faces: say which with face=0 to {n - 1}", param="face")
    if not -n <= (face or 0) < n:
        raise InputError(f"face {face or 0} asked for, but the result has {counted(n, 'face')}", param="face")
    return faces[face or 0]


def _floats(values: Any, shape: tuple | None = None, name: str = "") -> np.ndarray:
    """JSON numbers (None = NaN) as a float array of the given shape."""
    a = np.array(values if values is not None else [], dtype=object)
    try:
        a = np.where(a == None, np.nan, a).astype(float)  # noqa: E711 - elementwise None test
    except (TypeError, ValueError) as exc:
        raise InputError(f"bad value in the result's {name}: {exc}", param="d") from None
    if shape is not None and a.shape != shape and not (a.size == 0 and 0 in shape):
        raise InputError(f"{name} must have shape {shape}, got {a.shape}", param="d")
    return a.reshape(shape) if shape is not None else a


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


#: How the JSON values of :class:`FitDiagnostics` are read (the others by :func:`_float`).
_DIAGNOSTIC_TYPES: dict[str, Any] = {"e_flip": int, "iterations": int, "converged": bool, "contour": str,
                                     "cost_history": lambda v: tuple(_float(c) for c in v)}


def _by_name(values: Mapping, names: tuple[str, ...], what: str) -> np.ndarray:
    if tuple(values) != tuple(names):
        raise InputError(f"the result's {what} units are not the model's ({len(values)} given, the model has "
                         f"{len(names)}; pass the model it was fitted with)", param="model")
    return _floats(list(values.values()), (len(names),), what)


def check_same_model(result: FitResult | Mapping, model: CandideModel, what: str = "a result",
                     path: str | Path | None = None) -> None:
    """InputError (``param='model'``, naming ``path``) unless ``result`` (a FitResult, or a face of
    its JSON form) is a fit of ``model``: its ``model_fingerprint`` (if known) is the model's and its
    shape and animation units are the model's, in order; ``what`` starts the message.

    >>> from candidefit.model.lookup import load_model
    >>> check_same_model({"model_fingerprint": "0" * 64}, load_model())
    Traceback (most recent call last):
    ...
    candidefit.errors.InputError: a result of another model (fingerprint 000000000000, the model's is ...)
    """
    if isinstance(result, FitResult):
        p = result.parameters
        result = {"model_fingerprint": p.model_fingerprint, "shape": dict.fromkeys(p.shape_names),
                  "animation": dict.fromkeys(p.animation_names)}
    fp, own = result.get("model_fingerprint"), model.fingerprint[:12]
    if fp is not None and fp != model.fingerprint:
        raise InputError(f"{what} of another model (fingerprint {str(fp)[:12]}, the model's is {own})", path,
                         param="model")
    for key, names in (("shape", model.shape_unit_names), ("animation", model.animation_unit_names)):
        units = result.get(key, {})
        if not isinstance(units, Mapping):
            raise InputError(f"not a candidefit result: {key!r} is not an object of unit values", path, param="d")
        if key in result and tuple(units) != tuple(names):
            missing = [n for n in names if n not in units]
            it = f"lacks the {key} unit {missing[0]!r}" if missing else f"has other {key} units"
            raise InputError(f"{what} of another model: it {it} ({len(units)} {key} units, the model "
                             f"(fingerprint {own}) has {len(names)})", path, param="model")


def _parameters(d: Mapping, model: CandideModel) -> FitParameters:
    check_same_model(d, model, "the result")
    idx_s, idx_a = model.shape_unit_index, model.animation_unit_index
    est, sub, se = d["estimable"], d["subsets"], d.get("standard_errors")
    if se is not None:
        se = np.concatenate([_by_name(se["shape"], model.shape_unit_names, "standard_errors shape"),
                             _by_name(se["animation"], model.animation_unit_names, "standard_errors animation")])
    return FitParameters.for_model(
        model, _by_name(d["shape"], model.shape_unit_names, "shape"),
        _by_name(d["animation"], model.animation_unit_names, "animation"),
        estimated_shape=tuple(idx_s(n) for n in est["shape"]),
        estimated_animation=tuple(idx_a(n) for n in est["animation"]),
        non_estimable_shape=tuple(idx_s(n) for n in est["non_estimable_shape"]),
        non_estimable_animation=tuple(idx_a(n) for n in est["non_estimable_animation"]),
        shape_subsets=tuple(tuple(idx_s(n) for n in U) for U in sub["shape"]),
        animation_subsets=tuple(tuple(idx_a(n) for n in U) for U in sub["animation"]),
        se=se, undetermined=tuple(_unit_id(str(u), model) for u in d.get("undetermined", ())))


def _unit_id(unit: str, model: CandideModel) -> str:
    """The short id of a unit given by short id or name (a file of before shape units had
    short ids names them)."""
    for ids, index in ((model.animation_unit_ids, model.animation_unit_index),
                       (model.shape_unit_ids, model.shape_unit_index)):
        try:
            return ids[index(unit)]
        except InputError:
            pass
    raise InputError(f"unknown unit {unit!r} in undetermined", param="d")


def _result_from_dict(cls: type[FitResult], d: Mapping, model: CandideModel) -> FitResult:
    parameters = _parameters(d, model)
    diagnostics = FitDiagnostics(**{f.name: _DIAGNOSTIC_TYPES.get(f.name, _float)(d[f.name])
                                    for f in fields(FitDiagnostics)})
    landmarks = _floats(d["landmarks"], None, "landmarks").reshape(-1, 2)
    n = len(landmarks)
    points = d.get("model_points")
    mesh = FitMesh(
        v_hat=model.deform(parameters.s, parameters.a), triangles=model.triangles,
        model_points=None if points is None else _floats(points, (n, 3), "model_points"),
        landmarks=landmarks, projected_landmarks=_floats(d["projected_landmarks"], (n, 2), "projected_landmarks"),
        landmark_indices=np.asarray(d["landmark_indices"], dtype=np.int64).reshape(n))
    size, focal, options, pose = d.get("image_size"), d.get("focal_length"), d.get("options"), d["pose"]
    try:
        camera = camera_from_dict(d["camera"])
    except InputError as exc:
        raise InputError(f"the result's camera: {exc.message}", param="d") from None
    result = cls(str(d["method"]), camera, parameters, diagnostics, mesh,
                 pose=None if pose is None else FitPose.from_dict(pose),
                 warnings=tuple(FitWarning(*str(w).partition(": ")[::2]) for w in d["warnings"]),
                 image_size=None if size is None else (int(size[0]), int(size[1])),
                 focal_length=None if focal is None else float(focal),
                 options=None if options is None else FitOptions.from_dict(options))
    codes = {w.code for w in result.warnings}  # the fit's own checks of what the file holds, if it lacks them
    skip = not result.finite or bool(codes & {"extreme_units", "non_finite"})  # as a fit: checked when finite
    added = [] if skip else unit_checks(np.concatenate([parameters.s, parameters.a]), model)
    if not (result.finite or "non_finite" in codes):
        added.append(FitWarning("non_finite", "the result's camera, parameters or projected points contain NaN or "
                                "infinite values (null in the file); the result is not usable"))
    return replace(result, warnings=(*result.warnings, *added)) if added else result
