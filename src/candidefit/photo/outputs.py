"""The output set of a fitted photo (:func:`write_outputs`) and the names of output sets
(:func:`output_name`, :func:`output_names`) in a folder checked first (:func:`check_output_dir`)."""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from candidefit._version import versioned
from candidefit.errors import InputError
from candidefit.io.fileset import FileSet, finish_killed_commits
from candidefit.model.candide import CandideModel
from candidefit.model.lookup import given_model
from candidefit.photo.imaging import draw_overlay, encode_image, line_thickness, mesh_edges
from candidefit.photo.openface import openface_columns, openface_csv, openface_row
from candidefit.photo.pipeline import FaceFit, ImageFit
from candidefit.util.atomic import TMP_PREFIX, cannot_write, remove_stale_temp_files, temp_path
from candidefit.util.signals import signals_deferred

__all__ = ["write_outputs", "openface_text", "overlay_image", "check_output_dir", "photo_set", "output_name",
           "output_names", "write_set_file", "MAX_NAME_BYTES", "OUTPUT_IMAGE_SUFFIXES", "is_output_image"]


def check_output_dir(path: str | Path) -> Path:
    """Create ``path`` if needed, check that files can be written into it, finish the commits killed
    runs left half done there and remove their temporary files; InputError naming the folder otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError("output folder is a file", path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with signals_deferred():
            os.unlink(temp_path(path, ".test"))
    except OSError as exc:
        raise InputError(f"cannot write into output folder: {exc.strerror or exc}", path) from None
    finish_killed_commits(path)
    remove_stale_temp_files(path)
    return path


#: Longest output name (bytes of the file-system encoding): file names stay below the usual
#: 255-byte limit with every suffix added (``_track.partial.parquet``, ``-2``, ``_face12.obj``).
MAX_NAME_BYTES = 200


def _fs_len(text: str) -> int:
    return len(os.fsencode(text))


def output_name(stem: str) -> tuple[str, str | None]:
    """The output name for an input of file stem ``stem``, and a note if it had to change: cut to
    :data:`MAX_NAME_BYTES` bytes plus ``-`` and 8 hex digits of its SHA-256, or given a leading
    ``_`` when it starts like candidefit's temporary files.

    >>> output_name("einstein")
    ('einstein', None)
    >>> output_name("x" * 300)[0][-9:]
    '-0d4e2ca9'
    """
    name, note = stem, None
    if _fs_len(name) > MAX_NAME_BYTES:
        while _fs_len(name) > MAX_NAME_BYTES - 9:  # whole characters cut
            name = name[:-1]
        name = f"{name}-{hashlib.sha256(os.fsencode(stem)).hexdigest()[:8]}"
        note = f"output name shortened to {name} (the file name is {_fs_len(stem)} bytes long)"
    if name.startswith(TMP_PREFIX):
        name = "_" + name
        note = f"outputs named {name} (the name of a candidefit temporary file)"
    return name, note


def output_names(stems: Sequence[str]) -> list[tuple[str, str | None]]:
    """Distinct output names (with a note when not the plain stem), in input order: later
    inputs of a stem get ``-2``, ``-3``, ...

    >>> [name for name, _ in output_names(["obama", "einstein", "obama"])]
    ['obama', 'einstein', 'obama-2']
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
    """Line width for one face: the image's default, but 1 px per 150 px of a smaller face's extent."""
    extent = float(np.ptp(landmarks, axis=0).max()) if len(landmarks) else 0.0
    return max(1, min(line_thickness(shape), int(round(extent / 150.0))))


def overlay_image(fit: ImageFit, model: CandideModel | None = None) -> np.ndarray:
    """A new BGR image: ``fit.image`` with every fitted face drawn (:func:`~candidefit.photo.imaging.draw_overlay`)."""
    out = fit.image
    if out is None:
        raise InputError("no image to draw the overlay on")
    for face in fit.faces:  # a few faces per image
        r = face.result
        edges = mesh_edges(model.triangles if model is not None else r.mesh.triangles)
        out = draw_overlay(out, r.camera.project(r.mesh.v_hat), edges, r.mesh.landmarks, r.mesh.projected_landmarks,
                           thickness=_face_thickness(out.shape, r.mesh.landmarks))
    return out


_PHOTO_FILES = r"(_overlay\.png|_face\d+\.(obj|ply|glb|off|stl|morph\.glb)|\.openface\.csv)"

def photo_set(out_dir: str | Path, stem: str, inputs: dict[str, Any]) -> FileSet:
    """The output set ``stem`` of a photo in ``out_dir`` that must not replace ``inputs`` (parameter name ->
    path; ``check_owned()`` refuses that before the photo is fitted)."""
    return FileSet(out_dir, f"{stem}.json", owned=_owned_by(stem, _PHOTO_FILES), inputs=inputs)


#: The ends of the image files candidefit writes (``NAME_overlay.png``): a folder of photos that
#: also holds outputs skips them as inputs (``evaluate real --images DIR``).
OUTPUT_IMAGE_SUFFIXES = ("_overlay.png",)


def is_output_image(name: str | os.PathLike) -> bool:
    """Whether the file name is one of candidefit's own images (:data:`OUTPUT_IMAGE_SUFFIXES`).

    >>> is_output_image("ovl/obama_overlay.png"), is_output_image("obama.png")
    (True, False)
    """
    return os.fspath(name).endswith(OUTPUT_IMAGE_SUFFIXES)


def write_outputs(fit: ImageFit, out_dir: str | Path, name: str | None = None,
                  model: CandideModel | None = None, meshes: Sequence[str] = ("obj", "ply"),
                  overlay: bool = True, gltf: bool = False, extra: dict[str, Any] | None = None,
                  mesh_frame: str = "y-up", openface: bool = False) -> dict[str, Any]:
    """Write ``NAME.json``, ``NAME_overlay.png``, ``NAME_face{k}.obj`` / ``.ply`` (with ``gltf``
    ``NAME_face{k}.morph.glb``, with ``openface`` ``NAME.openface.csv``: :func:`openface_text`) as
    one set, the JSON last (:class:`candidefit.io.fileset.FileSet`; on failure nothing of it is
    left and the earlier set stays). InputError, nothing written, when it would replace the photo
    or a file candidefit did not write.

    ``name``: default the image's stem (``'landmarks'`` without one); ``model``: the overlay's
    triangles and the glTF model; ``meshes``: the types per face with a head pose, axes
    ``mesh_frame`` (``'y-up'`` or ``'camera'``); ``extra``: keys added to the JSON. Returns the JSON
    object written (``candidefit_version``, ``fit.to_dict()``, ``outputs``).
    """
    out_dir = check_output_dir(out_dir)
    stem = name or (output_name(Path(fit.source).stem)[0] if fit.source else "landmarks")
    outputs: dict[str, Any] = {"name": stem, "json": str(out_dir / f"{stem}.json"), "overlay": None,
                               "meshes": [], "mesh_frame": mesh_frame}
    with photo_set(out_dir, stem, {"image": fit.source}) as files:
        if overlay and fit.image is not None:
            png = encode_image(overlay_image(fit, model), ".png", out_dir / f"{stem}_overlay.png")
            outputs["overlay"] = write_set_file(files, f"{stem}_overlay.png", png)
        if openface:
            text = openface_text(fit, given_model(model))
            outputs["openface"] = write_set_file(files, f"{stem}.openface.csv", text.encode("utf-8"))
        gltf_model = given_model(model) if gltf else None
        if gltf:
            outputs["gltf"] = []
        for k, face in enumerate(fit.faces):
            r, base = face.result, f"{stem}_face{k}"
            if gltf_model is not None:
                r.export(files.temp(f"{base}.morph.glb"), "morph.glb", model=gltf_model)
                outputs["gltf"].append(str(out_dir / f"{base}.morph.glb"))
            if r.pose is not None:  # no head pose, no camera frame: no mesh (the JSON's warnings say why)
                for ext in meshes:
                    r.export(files.temp(f"{base}.{ext}"), ext, frame=mesh_frame)
                    outputs["meshes"].append(str(out_dir / f"{base}.{ext}"))
        d = versioned({**fit.to_dict(), **(extra or {})})
        outputs["files"] = files.listing()
        d["outputs"] = outputs
        files.commit(d)
    return d


def openface_text(fit: ImageFit, model: CandideModel) -> str:
    """OpenFace 2.0's CSV of a photo: one row per face (``face_id`` its index), or one failed row."""
    columns = openface_columns(fit.faces[0].scheme.name if fit.faces else "ibug68")
    faces: list[FaceFit | None] = list(fit.faces) or [None]
    return openface_csv([openface_row(model, columns, 0, 0.0, f, face_id=k) for k, f in enumerate(faces)], columns)


def write_set_file(files: FileSet, fname: str, data: bytes) -> str:
    """Write ``data`` as ``fname`` of the set ``files``; its final path (InputError naming the file if not)."""
    try:
        files.temp(fname).write_bytes(data)
    except OSError as exc:
        raise cannot_write(files.folder / fname, exc) from None
    return str(files.folder / fname)
