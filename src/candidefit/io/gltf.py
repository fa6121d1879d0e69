"""glTF 2.0 binary (``.glb``) export of a fitted face: the base ``v̄ + S·s``, one morph target per
animation unit so that ``base + Σ a_k target_k = v̂`` (Eq. 1), the head pose as the node transform and
for a track one keyframe per frame (docs/formats.md, "glTF"); :func:`read_glb` reads the files back.
Only this module imports pygltflib (``pip install 'candidefit[gltf]'``)."""

from __future__ import annotations

import math
import struct
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from candidefit.errors import InputError
from candidefit.geometry.rotations import R_FRONTAL, rotation_from_euler
from candidefit.io.mesh import MATERIAL_COLOR, outward_triangles, to_trimesh
from candidefit.model.candide import CandideModel
from candidefit.model.frame import R_HEAD
from candidefit.util.files import read_regular_file

__all__ = ["INSTALL_HINT", "GLB_MAX_BYTES", "HeadPose", "MorphAnimation", "PhotoView", "GlbContent", "glb_bytes",
           "track_animation", "track_glb_bytes", "read_glb"]

INSTALL_HINT = "pip install 'candidefit[gltf]'"

#: Largest ``.glb`` :func:`read_glb` reads (bytes).
GLB_MAX_BYTES = 256 * 1024 * 1024

_FLOAT, _UINT = 5126, 5125  # glTF component types
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pygltflib():
    try:
        import pygltflib
    except ImportError as exc:
        raise InputError(f"glTF export needs pygltflib ({exc}): {INSTALL_HINT}") from None
    return pygltflib


@dataclass(frozen=True)
class HeadPose:
    """A head pose: model to OpenCV camera coordinates, ``X_cam = scale · R X + t`` (``t`` in model units)."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    def node_transform(self) -> tuple[list[float], list[float], list[float]]:
        """The glTF node's ``rotation`` (unit quaternion x, y, z, w), ``translation`` and ``scale``
        of ``world = F (scale · R X + t)``, ``F = diag(1, -1, -1)``."""
        q = Rotation.from_matrix(R_FRONTAL @ np.asarray(self.rotation, dtype=float)).as_quat()
        t = R_FRONTAL @ np.asarray(self.translation, dtype=float)
        return [float(v) for v in q], [float(v) for v in t], [float(self.scale)] * 3


@dataclass(frozen=True)
class PhotoView:
    """The photo's camera: ``focal_length`` pixels over a ``width`` x ``height`` image, a glTF
    perspective camera at the origin (the principal point at the image centre: glTF has no offset)."""

    focal_length: float
    width: int
    height: int

    def perspective(self) -> dict[str, float]:
        """glTF ``perspective``: ``yfov = 2·atan(height / (2·focal_length))`` (radians),
        ``aspectRatio = width / height``, ``znear`` 0.01 model units, no ``zfar``."""
        return {"yfov": 2.0 * math.atan(self.height / (2.0 * self.focal_length)),
                "aspectRatio": self.width / self.height, "znear": 0.01}


@dataclass(frozen=True)
class MorphAnimation:
    """Keyframes of a track, one per frame: ``times`` (F,) seconds, strictly increasing;
    ``weights`` (F, K) the animation parameters; ``poses`` one HeadPose per frame (None: the node
    does not move)."""

    times: np.ndarray
    weights: np.ndarray
    poses: Sequence[HeadPose] | None = None


def _vector(values: Any, n: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.size != n:
        raise InputError(f"{name} must have {n} values (one per unit of the model), got {arr.size}", param=name)
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values", param=name)
    return arr


class _Blob:
    """The binary chunk and the buffer views and accessors pointing into it."""

    def __init__(self, lib):
        self.lib = lib
        self.data = bytearray()
        self.views: list = []
        self.accessors: list = []

    def add(self, arr: np.ndarray, accessor_type: str, target: int | None = None, minmax: bool = False) -> int:
        """Append ``arr`` (float32, or uint32 indices) and return its accessor's index."""
        component = _UINT if arr.dtype.kind in "ui" else _FLOAT
        arr = np.ascontiguousarray(arr, dtype="<u4" if component == _UINT else "<f4")
        self.data.extend(b"\x00" * (-len(self.data) % 4))
        self.views.append(self.lib.BufferView(buffer=0, byteOffset=len(self.data), byteLength=arr.nbytes,
                                              target=target))
        self.data.extend(arr.tobytes())
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[accessor_type]
        flat = arr.reshape(-1, width)
        acc = self.lib.Accessor(bufferView=len(self.views) - 1, componentType=component, count=flat.shape[0],
                                type=accessor_type)
        if minmax:
            acc.min = [float(v) for v in flat.min(axis=0)]
            acc.max = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _continuous_quaternions(quats: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions are in one hemisphere (shortest interpolation)."""
    flips = np.where(np.einsum("ij,ij->i", quats[1:], quats[:-1]) < 0.0, -1.0, 1.0)
    return quats * np.cumprod(np.concatenate([[1.0], flips]))[:, None]


def glb_bytes(model: CandideModel, shape: Any, animation: Any, pose: HeadPose | None = None,
              track: MorphAnimation | None = None, extras: Mapping[str, Any] | None = None,
              view: PhotoView | None = None, uv: Any = None) -> bytes:
    """The ``.glb`` of a face: base ``v̄ + S·s``, the animation units as morph targets, weights ``a``
    (Eq. 1), ``pose`` as the node transform (None: model coordinates), a ``track``'s keyframes,
    ``extras`` in ``asset.extras.candidefit``, ``view``, the photo's camera, as a second node, and
    ``uv`` (N, 2; glTF's origin top left) as ``TEXCOORD_0``.

    Raises InputError: parameters of the wrong length or not finite, keyframes that do not fit (naming
    the argument), pygltflib not installed."""
    lib = _pygltflib()
    s = _vector(shape, model.n_shape_units, "shape")
    a = _vector(animation, model.n_animation_units, "animation")
    n, k_a = model.n_vertices, model.n_animation_units
    base = model.deform(s, None)
    triangles = outward_triangles(model.triangles, base)
    blob = _Blob(lib)
    position = blob.add(base, "VEC3", _ARRAY_BUFFER, minmax=True)
    normal = blob.add(to_trimesh(base, triangles).vertex_normals, "VEC3", _ARRAY_BUFFER)
    indices = blob.add(triangles.astype(np.uint32).ravel(), "SCALAR", _ELEMENT_ARRAY_BUFFER)
    displacements = np.asarray(model.A, dtype=float).T.reshape(k_a, n, 3)
    targets = [lib.Attributes(POSITION=blob.add(d, "VEC3", _ARRAY_BUFFER, minmax=True)) for d in displacements]
    material = lib.Material(name="face", doubleSided=True, pbrMetallicRoughness=lib.PbrMetallicRoughness(
        baseColorFactor=[c / 255 for c in MATERIAL_COLOR], metallicFactor=0.0, roughnessFactor=0.8))
    attributes = lib.Attributes(POSITION=position, NORMAL=normal)
    if uv is not None:
        attributes.TEXCOORD_0 = blob.add(_vector(uv, 2 * n, "uv"), "VEC2", _ARRAY_BUFFER)
    primitive = lib.Primitive(attributes=attributes, indices=indices, mode=4, targets=targets, material=0)
    mesh = lib.Mesh(name="candide3", primitives=[primitive], weights=[float(v) for v in a],
                    extras={"targetNames": list(model.animation_unit_ids),
                            "unitNames": list(model.animation_unit_names)})
    node = lib.Node(name="head", mesh=0)
    if pose is not None:
        node.rotation, node.translation, node.scale = pose.node_transform()
    animations = [] if track is None else [_animation(lib, blob, track, k_a)]
    info = {"model_fingerprint": model.fingerprint, "shape": [float(v) for v in s],
            "shape_unit_names": list(model.shape_unit_names), "animation_unit_ids": list(model.animation_unit_ids),
            **dict(extras or {})}
    nodes, cameras = [node], []
    if view is not None:
        cameras.append(lib.Camera(name="photo", type="perspective", perspective=lib.Perspective(**view.perspective())))
        nodes.append(lib.Node(name="photo camera", camera=0))
    gltf = lib.GLTF2(asset=lib.Asset(version="2.0", generator="candidefit", extras={"candidefit": info}),
                     scene=0, scenes=[lib.Scene(nodes=list(range(len(nodes))))], nodes=nodes, meshes=[mesh],
                     materials=[material],
                     cameras=cameras, accessors=blob.accessors, bufferViews=blob.views, animations=animations,
                     buffers=[lib.Buffer(byteLength=len(blob.data))])
    gltf.set_binary_blob(bytes(blob.data))
    return b"".join(gltf.save_to_bytes())


def _animation(lib, blob: _Blob, track: MorphAnimation, k_a: int):
    """The glTF animation of ``track``: morph weights, and the node's rotation and translation."""
    times = np.asarray(track.times, dtype=float).ravel()
    weights = np.asarray(track.weights, dtype=float)
    if times.size == 0:
        raise InputError("track has no frames", param="track")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise InputError("track times must be finite and strictly increasing", param="track")
    if weights.shape != (times.size, k_a) or not np.all(np.isfinite(weights)):
        raise InputError(f"track weights must be finite, {times.size} x {k_a}, got shape {weights.shape}",
                         param="track")
    t_acc = blob.add(times, "SCALAR", minmax=True)
    samplers = [lib.AnimationSampler(input=t_acc, output=blob.add(weights.ravel(), "SCALAR"), interpolation="LINEAR")]
    channels = [lib.AnimationChannel(sampler=0, target=lib.AnimationChannelTarget(node=0, path="weights"))]
    if track.poses is not None:
        if len(track.poses) != times.size:
            raise InputError(f"track has {len(track.poses)} poses for {times.size} frames", param="track")
        trs = [p.node_transform() for p in track.poses]
        quats = _continuous_quaternions(np.array([r for r, _, _ in trs]))
        for path, values, kind in (("rotation", quats, "VEC4"), ("translation", np.array([t for _, t, _ in trs]),
                                                                 "VEC3")):
            samplers.append(lib.AnimationSampler(input=t_acc, output=blob.add(values, kind), interpolation="LINEAR"))
            channels.append(lib.AnimationChannel(sampler=len(samplers) - 1,
                                                 target=lib.AnimationChannelTarget(node=0, path=path)))
    return lib.Animation(name="track", samplers=samplers, channels=channels)


def _cell(value: Any) -> float:
    if value is None or value == "":
        return math.nan
    return float(value)


def _held(values: np.ndarray) -> np.ndarray:
    """Each row of ``values`` (F, D) with a non-finite entry replaced by the last finite row
    before it (the first finite row before that one)."""
    good = np.all(np.isfinite(values), axis=1)
    last = np.maximum.accumulate(np.where(good, np.arange(len(values)), -1))
    return values[np.where(last < 0, int(np.argmax(good)), last)]


def track_animation(model: CandideModel, rows: Sequence[Mapping[str, Any]],
                    shape: Any = None) -> tuple[np.ndarray, MorphAnimation]:
    """The shape and keyframes of a track table (rows keyed by the long column names,
    :func:`candidefit.io.tables.long_columns`): one keyframe per row at its ``time_s``; a frame
    without a face (or head pose) holds the last values (the first frame's before it); the pose from
    the head angles (``rotation_from_euler(...) @ R_HEAD.T``) and ``tx``/``ty``/``tz``; ``shape``
    default the median over the frames with a face.

    Raises InputError: no rows, no frame with a face, or rows lacking a column (naming ``rows``)."""
    if not rows:
        raise InputError("the track has no frames", param="rows")
    columns = ["time_s", *(f"animation:{n}" for n in model.animation_unit_names),
               "yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", *(f"shape:{n}" for n in model.shape_unit_names)]
    try:
        table = np.array([[_cell(r[c]) for c in columns] for r in rows])
    except KeyError as exc:
        raise InputError(f"the track rows lack the column {exc.args[0]!r}", param="rows") from None
    times, weights, pose, shapes = np.split(table, np.cumsum([1, model.n_animation_units, 6]), axis=1)
    times = times[:, 0]
    if not np.any(np.all(np.isfinite(weights), axis=1)):
        raise InputError("no frame of the track has a face", param="rows")
    if shape is None:
        found = np.all(np.isfinite(shapes), axis=1)
        shape = np.median(shapes[found], axis=0)
    poses = None
    if np.any(np.all(np.isfinite(pose), axis=1)):
        held = _held(pose)
        R = rotation_from_euler(held[:, 0], held[:, 1], held[:, 2]) @ R_HEAD.T  # head angles (model.frame)
        poses = [HeadPose(R[k], held[k, 3:]) for k in range(len(rows))]
    return np.asarray(shape, dtype=float), MorphAnimation(times, _held(weights), poses)


def track_glb_bytes(model: CandideModel, rows: Sequence[Mapping[str, Any]], shape: Any = None,
                    extras: Mapping[str, Any] | None = None) -> bytes:
    """The ``.glb`` of a track: :func:`track_animation`'s shape as the base, the first keyframe
    as the default weights and node transform, and the animation."""
    s, track = track_animation(model, rows, shape)
    pose = None if track.poses is None else track.poses[0]
    return glb_bytes(model, s, track.weights[0], pose, track, extras)


@dataclass(frozen=True)
class GlbContent:
    """What :func:`read_glb` reads back from a ``.glb`` of :func:`glb_bytes`: ``base`` (N, 3),
    ``triangles`` (T, 3), ``targets`` (K, N, 3) and their names, default ``weights`` (K,); the node's
    ``rotation`` (quaternion x, y, z, w), ``translation``, ``scale`` (None where it has none); the
    animation's ``times`` and ``frame_*`` keyframes; ``extras`` (``asset.extras.candidefit``); the
    photo ``camera``'s perspective, the ``normals`` and the ``material``, if any."""

    base: np.ndarray
    triangles: np.ndarray
    targets: np.ndarray
    target_names: list
    unit_names: list
    weights: np.ndarray
    rotation: np.ndarray | None
    translation: np.ndarray | None
    scale: np.ndarray | None
    times: np.ndarray | None = None
    frame_weights: np.ndarray | None = None
    frame_rotations: np.ndarray | None = None
    frame_translations: np.ndarray | None = None
    n_animations: int = 0
    extras: dict = field(default_factory=dict)
    camera: dict | None = None
    normals: np.ndarray | None = None
    material: dict | None = None

    def vertices(self, weights: Any = None) -> np.ndarray:
        """Model-coordinate vertices ``base + Σ_k w_k target_k`` (Eq. 1; default: :attr:`weights`)."""
        w = self.weights if weights is None else np.asarray(weights, dtype=float)
        return self.base + np.tensordot(w, self.targets, axes=1)

    def world_vertices(self, weights: Any = None, frame: int | None = None) -> np.ndarray:
        """:meth:`vertices` under the node's transform (``frame``: the animation's keyframe)."""
        if frame is not None:
            assert self.frame_weights is not None
            v = self.vertices(self.frame_weights[frame])
            q = None if self.frame_rotations is None else self.frame_rotations[frame]
            t = None if self.frame_translations is None else self.frame_translations[frame]
        else:
            v, q, t = self.vertices(weights), self.rotation, self.translation
        if self.scale is not None:
            v = v * self.scale
        if q is not None:
            v = Rotation.from_quat(q).apply(v)
        return v if t is None else v + t


def read_glb(source: str | Path | bytes) -> GlbContent:
    """Read back a ``.glb`` of :func:`glb_bytes` (a file or its bytes; its first mesh, node and animation).

    Raises InputError: not a glTF binary of this kind (naming the file and what is missing)."""
    lib = _pygltflib()
    where = None if isinstance(source, bytes | bytearray) else Path(source)
    data = bytes(source) if where is None else read_regular_file(where, GLB_MAX_BYTES, "glTF")  # type: ignore[arg-type]
    if data[:4] != b"glTF" or len(data) < 12:
        raise InputError("not a glTF binary (.glb)", where)
    version = struct.unpack("<I", data[4:8])[0]
    if version != 2:
        raise InputError(f"glTF binary version {version}, not 2", where)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pygltflib's notes on odd chunks: the checks below decide
            gltf = lib.GLTF2.load_from_bytes(data)
        blob = gltf.binary_blob()

        def arr(index: int) -> np.ndarray:
            acc = gltf.accessors[index]
            view = gltf.bufferViews[acc.bufferView]
            width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]
            dtype = "<u4" if acc.componentType == _UINT else "<f4"
            start = (view.byteOffset or 0) + (acc.byteOffset or 0)
            out = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
            return out.reshape(acc.count, width).astype(np.int64 if dtype == "<u4" else np.float64)

        mesh, node = gltf.meshes[0], gltf.nodes[0]
        prim = mesh.primitives[0]
        extras = dict(mesh.extras or {})
        content: dict[str, Any] = dict(
            base=arr(prim.attributes.POSITION), triangles=arr(prim.indices).reshape(-1, 3),
            targets=np.array([arr(t["POSITION"] if isinstance(t, Mapping) else t.POSITION)  # read back: dicts
                              for t in prim.targets]),
            target_names=list(extras.get("targetNames", [])), unit_names=list(extras.get("unitNames", [])),
            weights=np.asarray(mesh.weights or [0.0] * len(prim.targets), dtype=float),
            rotation=None if node.rotation is None else np.asarray(node.rotation, dtype=float),
            translation=None if node.translation is None else np.asarray(node.translation, dtype=float),
            scale=None if node.scale is None else np.asarray(node.scale, dtype=float),
            n_animations=len(gltf.animations or []),
            camera=(None if not gltf.cameras else
                    {k: getattr(gltf.cameras[0].perspective, k) for k in ("yfov", "aspectRatio", "znear")}),
            extras=dict((gltf.asset.extras or {}).get("candidefit", {})),
            normals=None if prim.attributes.NORMAL is None else arr(prim.attributes.NORMAL))
        if prim.material is not None:
            mat = gltf.materials[prim.material]
            content["material"] = {"name": mat.name, "doubleSided": bool(mat.doubleSided),
                                   "baseColorFactor": list(mat.pbrMetallicRoughness.baseColorFactor)}
        if gltf.animations:
            anim = gltf.animations[0]
            for ch in anim.channels:
                sampler = anim.samplers[ch.sampler]
                content["times"] = arr(sampler.input).ravel()
                values = arr(sampler.output)
                key = {"weights": "frame_weights", "rotation": "frame_rotations",
                       "translation": "frame_translations"}[ch.target.path]
                content[key] = values.reshape(content["times"].size, -1)
    except (IndexError, KeyError, TypeError, ValueError, AttributeError, struct.error) as exc:
        raise InputError(f"not a candidefit glTF binary: {exc}", where) from None
    return GlbContent(**content)
