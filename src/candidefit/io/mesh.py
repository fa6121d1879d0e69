"""Mesh I/O: CANDIDE-3 vertices and triangles as a :class:`trimesh.Trimesh`, and mesh files (a fit's
mesh: :meth:`candidefit.fit.result.FitResult.export`); vertex ``i`` of a written file is vertex ``i``
of the model (unused ones kept). What each format keeps: docs/research/code_notes.md; ``.gltf`` is
refused (trimesh writes its buffers as separate files, not atomically: use ``.glb``)."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.util.atomic import write_file
from candidefit.util.files import check_regular_file

__all__ = ["MESH_FILE_TYPES", "MATERIAL_COLOR", "to_trimesh", "export_mesh", "read_mesh", "mesh_file_type",
           "outward_triangles"]

#: File types :func:`export_mesh` writes (the lower-case suffix without the dot).
MESH_FILE_TYPES = ("obj", "ply", "glb", "off", "stl")

_EXPORT_OPTIONS: dict[str, dict[str, Any]] = {"obj": {"include_normals": True, "include_texture": True, "digits": 10},
                                              "ply": {"encoding": "binary"}}

#: RGBA (0..255) of the material of a mesh with texture coordinates (a neutral skin tone).
MATERIAL_COLOR = (224, 172, 150, 255)


def _check_arrays(vertices, triangles, vertex_colors):
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.number):
        raise InputError(f"vertices must be an (N, 3) array of numbers, got shape {v.shape}")
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        raise InputError(f"vertices contain {np.count_nonzero(~np.isfinite(v))} NaN or infinite values")
    t = np.asarray(triangles)
    if t.size == 0:
        t = t.reshape(0, 3)
    if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.number):
        raise InputError(f"triangles must be a (T, 3) array of vertex indices, got shape {t.shape}")
    if not np.issubdtype(t.dtype, np.integer):
        if not np.all(np.isfinite(t)) or np.any(t != np.round(t)):
            raise InputError("triangles must hold whole vertex indices")
    t = t.astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= len(v)):
        raise InputError(f"triangles name vertex indices outside 0..{len(v) - 1} " f"(found {t.min()}..{t.max()})")
    c = None
    if vertex_colors is not None:
        c = np.asarray(vertex_colors)
        if c.ndim != 2 or c.shape[0] != len(v) or c.shape[1] not in (3, 4):
            raise InputError(f"vertex_colors must be an (N, 3) or (N, 4) array with N = {len(v)}, "
                             f"got shape {c.shape}")
    return v, t, c


@functools.lru_cache(maxsize=4)
def _consistent_winding(faces: bytes, n_vertices: int) -> np.ndarray:
    """Triangles (given as int64 bytes) wound consistently across their shared edges
    (:func:`trimesh.repair.fix_winding`), read-only."""
    import trimesh

    t = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    mesh = trimesh.Trimesh(vertices=np.zeros((n_vertices, 3)), faces=t.copy(), process=False, validate=False)
    trimesh.repair.fix_winding(mesh)
    out = np.array(mesh.faces, dtype=np.int64)
    out.setflags(write=False)
    return out


def outward_triangles(triangles, model_vertices) -> np.ndarray:
    """The triangles (T, 3) wound counter-clockwise seen from outside the face (the OBJ and glTF
    rule): consistently across shared edges, their area-weighted normals summing toward +z of
    ``model_vertices`` (N, 3; model coordinates: z out of the face). Triangles keep their order and
    vertices."""
    v, t, _ = _check_arrays(model_vertices, triangles, None)
    t = _consistent_winding(t.tobytes(), len(v)).copy()
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    if float(np.cross(b - a, c - a)[:, 2].sum()) < 0:
        t = t[:, ::-1].copy()
    return t


def _unit_normals(mesh) -> np.ndarray:
    """The mesh's vertex normals; a vertex no triangle uses takes the nearest used vertex's."""
    n = np.array(mesh.vertex_normals, dtype=float)
    used = np.zeros(len(n), dtype=bool)
    used[mesh.faces.ravel()] = True
    if used.any() and not used.all():
        v = mesh.vertices
        d = np.linalg.norm(v[~used, None, :] - v[None, used, :], axis=2)
        n[~used] = n[used][np.argmin(d, axis=1)]
    return n


def to_trimesh(vertices, triangles, vertex_colors=None, uv=None):
    """A :class:`trimesh.Trimesh` of vertices (N, 3) and triangles (T, 3), built with
    ``process=False`` (no vertex merged, reordered or dropped), with unit vertex normals, the
    ``vertex_colors`` (N, 3|4; uint8 or floats 0..1) or else the texture coordinates ``uv`` (N, 2;
    origin bottom left) with a double-sided material of :data:`MATERIAL_COLOR`.

    Raises InputError: wrong shapes, a vertex or uv not finite, or a triangle naming a missing vertex."""
    import trimesh

    v, t, c = _check_arrays(vertices, triangles, vertex_colors)
    mesh = trimesh.Trimesh(vertices=v, faces=t, vertex_colors=c, process=False, validate=False)
    if uv is not None and c is None:
        uv = np.asarray(uv, dtype=float)
        if uv.shape != (len(v), 2) or not np.all(np.isfinite(uv)):
            raise InputError(f"uv must be a finite ({len(v)}, 2) array, got shape {uv.shape}", param="uv")
        material = trimesh.visual.material.PBRMaterial(name="face", baseColorFactor=MATERIAL_COLOR, doubleSided=True)
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    mesh.vertex_normals = _unit_normals(mesh)  # type: ignore[method-assign]  # trimesh: a settable property
    return mesh


def mesh_file_type(path: str | Path | None, file_type: str | None = None) -> str:
    """The lower-case mesh file type (``"obj"``): ``file_type`` (with or without a dot, any case)
    if given, else ``path``'s suffix.

    Raises InputError: the type is not one of :data:`MESH_FILE_TYPES` (naming ``path``).

    >>> mesh_file_type("face.OBJ"), mesh_file_type(None, ".Ply")
    ('obj', 'ply')
    """
    if file_type is None:
        if path is None:
            raise InputError("mesh_file_type needs a path or a file_type", param="file_type")
        file_type = Path(path).suffix
    ft = file_type.lower().lstrip(".")
    if ft not in MESH_FILE_TYPES:
        shown = f"'.{ft}'" if ft else "(no suffix)"
        hint = " (write .glb instead: a single file)" if ft == "gltf" else ""
        raise InputError(f"unknown mesh file type {shown}{hint}; use one of "
                         + ", ".join("." + t for t in MESH_FILE_TYPES), path)
    return ft


def export_mesh(vertices, triangles, path: str | Path, file_type: str | None = None,
                vertex_colors=None, uv=None) -> Path:
    """Write a mesh file (OBJ, PLY, GLB, OFF or STL by ``path``'s suffix, or ``file_type``)
    atomically (:func:`candidefit.util.atomic.write_file`); the arrays as :func:`to_trimesh`'s.
    Returns ``path``.

    Raises InputError: unknown file type (naming ``path``), bad arrays, or the file cannot be written."""
    path = Path(path)
    ft = mesh_file_type(path, file_type)
    data = to_trimesh(vertices, triangles, vertex_colors, uv).export(file_type=ft, **_EXPORT_OPTIONS.get(ft, {}))
    if ft == "obj":  # one file: no reference to a material library that is not written
        data = "".join(ln for ln in data.splitlines(keepends=True) if not ln.startswith(("mtllib ", "usemtl ")))
    return write_file(path, data.encode("utf-8") if isinstance(data, str) else bytes(data))


def read_mesh(path: str | Path):
    """Read a mesh file written by :func:`export_mesh` (or any file trimesh reads) as a
    :class:`trimesh.Trimesh`, the vertices in file order, unreferenced ones included.

    Raises InputError: the file is missing or trimesh cannot read it as a triangle mesh."""
    import trimesh

    path = check_regular_file(path, None, "mesh")
    ft = path.suffix.lower().lstrip(".")
    # keep every vertex in file order: trimesh drops unreferenced OBJ vertices without
    # maintain_order, and re-indexes the vertices of a PLY with texture coordinates without fix_texture=False
    kwargs: dict[str, Any] = {"obj": {"maintain_order": True}, "ply": {"fix_texture": False}}.get(ft, {})
    try:
        with warnings.catch_warnings():  # trimesh's NumPy chatter on texture coordinates without a material
            warnings.simplefilter("ignore", RuntimeWarning)
            mesh = trimesh.load(path, process=False, force="mesh", **kwargs)
    except Exception as exc:  # trimesh raises many kinds on malformed files
        raise InputError(f"cannot read mesh: {exc}", path) from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError("not a triangle mesh", path)
    return mesh
