"""The output set of a fitted photo (:func:`write_outputs`: ``NAME_overlay.png``, the meshes
``NAME_face{k}.*``, then ``NAME.json``) and the names of output sets: distinct and short
enough (:func:`output_name`, :func:`output_names`), in a folder checked first
(:func:`check_output_dir`). The files of one input are written under temporary names and
committed together with their JSON manifest last (:class:`candidefit.io.fileset.FileSet`).
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.io.fileset import FileSet
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import load_model
from candidefit.photo.pipeline import ImageFit
from candidefit.util.atomic import (
    TMP_PREFIX,
    cannot_write,
    remove_stale_temp_files,
    temp_path,
)
from candidefit.util.signals import signals_deferred

__all__ = [
    "write_outputs",
    "overlay_image",
    "check_output_dir",
    "output_name",
    "output_names",
    "MAX_NAME_BYTES",
    "OUTPUT_IMAGE_SUFFIXES",
]



def check_output_dir(path: str | Path) -> Path:
    """Create ``path`` if needed, make sure files can be written into it, and remove the
    temporary files earlier runs killed there left (:func:`candidefit.util.atomic.remove_stale_temp_files`).

    Raises
    ------
    InputError
        Naming the folder, if it is a file or cannot be created or written into.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError("output folder is a file", path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with signals_deferred():
            os.unlink(temp_path(path, ".test"))
    except OSError as exc:
        raise InputError(f"cannot write into output folder: {exc.strerror or exc}", path) from None
    remove_stale_temp_files(path)
    return path


#: Longest output name (bytes of the file-system encoding): file names stay below the usual
#: 255-byte limit with every suffix added (``_track.partial.parquet``, ``-2``, ``_face12.obj``).
MAX_NAME_BYTES = 200


def _fs_len(text: str) -> int:
    return len(os.fsencode(text))


def output_name(stem: str) -> tuple[str, str | None]:
    """The output name for an input of file stem ``stem``, and a note if it had to change.

    A stem longer than :data:`MAX_NAME_BYTES` bytes is cut and given ``-`` and 8 hex digits of
    its SHA-256 (so different long stems stay different); one that starts like candidefit's
    temporary files (``.candidefit-tmp-``) gets a leading ``_``.

    Returns
    -------
    (str, str or None)
    """
    name, note = stem, None
    if _fs_len(name) > MAX_NAME_BYTES:
        digest = hashlib.sha256(os.fsencode(stem)).hexdigest()[:8]
        cut = ""
        for ch in stem:  # keep whole characters
            if _fs_len(cut + ch) > MAX_NAME_BYTES - 9:
                break
            cut += ch
        name = f"{cut}-{digest}"
        note = f"output name shortened to {name} (the file name is {_fs_len(stem)} bytes long)"
    if name.startswith(TMP_PREFIX):
        name = "_" + name
        note = f"outputs named {name} (the name of a candidefit temporary file)"
    return name, note


def output_names(stems: Sequence[str]) -> list[tuple[str, str | None]]:
    """Distinct output names for inputs of the given stems, deterministic in input order.

    The first input of a stem keeps it (shortened by :func:`output_name` if too long); later
    ones get ``-2``, ``-3``, ... (``a/obama.jpg``, ``b/obama.jpg`` -> ``obama``, ``obama-2``).

    Returns
    -------
    list of (str, str or None)
        The name of each input, and a note when it is not the plain stem.
    """
    taken: set[str] = set()
    out = []
    for stem in stems:  # one per input
        base, note = output_name(stem)
        name, k = base, 1
        while name in taken:
            k += 1
            name = f"{base}-{k}"
        if name != base:
            note = f"outputs named {name} (an earlier input has the name {base})"
        taken.add(name)
        out.append((name, note))
    return out


def _owned_by(name: str, pattern: str) -> Callable[[str], bool]:
    """Which file names belong to the output set of ``name`` (``pattern``: the suffixes)."""
    rx = re.compile(re.escape(name) + pattern)
    return lambda n: rx.fullmatch(n) is not None


def _face_thickness(shape, landmarks: np.ndarray) -> int:
    """Line width for one face: the image's default, but thinner on small faces (1 px per
    150 px of the feature points' extent), so that the marks do not hide a small face."""
    from candidefit.photo.imaging import line_thickness

    extent = float(np.ptp(landmarks, axis=0).max()) if len(landmarks) else 0.0
    return max(1, min(line_thickness(shape), int(round(extent / 150.0))))


def overlay_image(fit: ImageFit, model: CandideModel | None = None, image: np.ndarray | None = None,
                  thickness: int | None = None) -> np.ndarray:
    """The image with every fitted face drawn: wireframe, landmarks (dots), fitted positions (crosses).

    Parameters
    ----------
    fit : ImageFit
    model : CandideModel, optional
        Source of the triangles (default: those of the first result).
    image : ndarray, optional
        Draw on this image instead of ``fit.image``.

    Returns
    -------
    ndarray
        A new BGR image.
    """
    from candidefit.photo.imaging import draw_overlay, mesh_edges

    out = fit.image if image is None else image
    if out is None:
        raise InputError("no image to draw the overlay on")
    for face in fit.faces:  # a few faces per image
        r = face.result
        edges = mesh_edges(model.triangles if model is not None else r.mesh.triangles)
        t = thickness if thickness is not None else _face_thickness(out.shape, r.mesh.landmarks)
        out = draw_overlay(out, r.camera.project(r.mesh.v_hat), edges, r.mesh.landmarks, r.mesh.projected_landmarks,
                           thickness=t)
    return out


_PHOTO_FILES = r"(_overlay\.png|_face\d+\.(obj|ply|glb|off|stl|morph\.glb))"

#: The ends of the image files candidefit writes (``NAME_overlay.png``): a folder of photos that
#: also holds outputs skips them as inputs (``evaluate --data real --images DIR``).
OUTPUT_IMAGE_SUFFIXES = ("_overlay.png",)


def write_outputs(fit: ImageFit, out_dir: str | Path, name: str | None = None,
                  model: CandideModel | None = None, meshes: Sequence[str] = ("obj", "ply"),
                  overlay: bool = True, gltf: bool = False, extra: dict[str, Any] | None = None,
                  mesh_frame: str = "y-up") -> dict[str, Any]:
    """Write ``NAME.json``, ``NAME_overlay.png`` and ``NAME_face{k}.obj`` / ``.ply`` as one set
    (and ``NAME_face{k}.morph.glb`` with ``gltf``).

    The files are written under temporary names and committed together, ``NAME.json`` last
    (:class:`candidefit.io.fileset.FileSet`): files of an earlier result of the same name that
    this one does not have (``NAME_face1.*`` of an earlier ``--all-faces`` run) are removed in
    the same commit, and if anything fails (or the run is interrupted) no file of this set is
    left and the earlier set stays as it was.

    Parameters
    ----------
    fit : ImageFit
    out_dir : str or Path
        Created if missing (:func:`check_output_dir` also checks it can be written into).
    name : str, optional
        File stem; default the image file's stem (``'landmarks'`` without an image file).
    model : CandideModel, optional
        Triangles for the overlay (default: the result's; the meshes are the result's own,
        :meth:`candidefit.fit.result.FitResult.export`).
    meshes : sequence of str
        Mesh file types per face (:meth:`FitResult.export`: the head pose's frame
        ``mesh_frame``, normals, texture coordinates); a face without a head pose gets none (its
        JSON warnings say why).
    overlay : bool
        Write the overlay (skipped when there is no image).
    gltf : bool
        Write ``NAME_face{k}.morph.glb`` per face: the units as morph targets, the head pose as
        the node transform (:meth:`candidefit.fit.result.FitResult.export` of ``.morph.glb``; ``model``
        default :func:`candidefit.model.lookup.load_model`), also for a face without a head pose
        (then in model coordinates).
    extra : dict, optional
        Keys added to the JSON object (the command line's ``detector``, ``scheme``, ``notes``).
    mesh_frame : {"y-up", "camera"}
        The axes of the meshes (:meth:`FitResult.export`): y up (default) or OpenCV's
        camera frame.

    Returns
    -------
    dict
        The JSON object written: ``fit.to_dict()`` plus ``outputs``: ``name``, ``json``,
        ``overlay``, ``meshes`` (paths), ``mesh_frame``, ``gltf`` (paths, only with ``gltf``) and ``files``
        (``name``, ``bytes``, ``sha256`` of every file of the set but the JSON).

    Raises
    ------
    InputError
        A file cannot be written (naming it); nothing of this set is left.
    """
    from candidefit.photo.imaging import encode_image

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output folder: {exc.strerror or exc}", out_dir) from None
    stem = name or (output_name(Path(fit.source).stem)[0] if fit.source else "landmarks")
    outputs: dict[str, Any] = {"name": stem, "json": str(out_dir / f"{stem}.json"), "overlay": None,
                               "meshes": [], "mesh_frame": mesh_frame}
    gltf_model = (model if model is not None else load_model()) if gltf else None
    if gltf_model is not None:
        outputs["gltf"] = []
    with FileSet(out_dir, f"{stem}.json", owned=_owned_by(stem, _PHOTO_FILES)) as files:
        if overlay and fit.image is not None:
            fname = f"{stem}_overlay.png"
            _write_bytes(files.temp(fname), encode_image(overlay_image(fit, model), ".png", out_dir / fname),
                         out_dir / fname)
            outputs["overlay"] = str(out_dir / fname)
        for k, face in enumerate(fit.faces):
            r = face.result
            if gltf_model is not None:
                fname = f"{stem}_face{k}.morph.glb"
                r.export(files.temp(fname), "morph.glb", model=gltf_model)
                outputs["gltf"].append(str(out_dir / fname))
            if r.pose is None:  # no head pose, no camera frame: no mesh (the JSON's warnings say why)
                continue
            for ext in meshes:
                fname = f"{stem}_face{k}.{ext}"
                r.export(files.temp(fname), ext, frame=mesh_frame)
                outputs["meshes"].append(str(out_dir / fname))
        d = {**fit.to_dict(), **(extra or {})}
        outputs["files"] = files.listing()
        d["outputs"] = outputs
        files.commit(d)
    return d


def _write_bytes(tmp: Path, data: bytes, shown_as: Path) -> None:
    try:
        tmp.write_bytes(data)
    except OSError as exc:
        raise cannot_write(shown_as, exc) from None
