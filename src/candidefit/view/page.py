"""The viewer page: one self-contained HTML file; :func:`page_data` is the JSON it embeds (the
model's ``v̄``, triangles and the sparse columns of ``S`` and ``A``, so that the page computes
Eq. 1 as the sliders move, and per frame ``s``, ``a``, the projection, the head rotation,
``e_flip`` and the error)."""

from __future__ import annotations

import base64
import hashlib
import json
import re
from contextlib import suppress
from html import escape
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from candidefit._version import __version__
from candidefit.errors import InputError
from candidefit.io.fileset import check_not_input
from candidefit.model.candide import CandideModel
from candidefit.view.scene import Scene, ViewFrame

__all__ = ["page_data", "render_page", "check_page_target", "sparse_columns", "MESH_COLOR", "DIGITS"]

#: The mesh's line colour on the page (RGB); the browser test looks for it.
MESH_COLOR = (0, 229, 255)
#: Significant digits of the numbers embedded in the page.
DIGITS = 7


def _round(values: Any) -> list:
    """``values`` as a flat list of floats of :data:`DIGITS` significant digits (JSON-able)."""
    return [float(f"{x:.{DIGITS}g}") for x in np.asarray(values, dtype=float).ravel()]


def sparse_columns(M: np.ndarray) -> list[list[float]]:
    """The columns of a unit matrix ``M`` (3N × K: ``S`` or ``A``) as ``[row, value, ...]`` lists of
    their non-zero entries (the compact form of Eq. 1's ``S·s`` the page multiplies).

    >>> sparse_columns(np.array([[0.0, 1.0], [2.0, 0.0], [0.0, 0.5]]))
    [[1, 2.0], [0, 1.0, 2, 0.5]]
    """
    out = []
    for col in np.asarray(M, dtype=float).T:
        rows = np.flatnonzero(col)
        out.append([v for r in rows for v in (int(r), float(f"{col[r]:.{DIGITS}g}"))])
    return out


def _jpeg_url(jpeg: bytes) -> str:
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


def _frame_data(frame: ViewFrame, scale: float) -> dict[str, Any]:
    P = None if frame.projection is None else np.diag([scale, scale, 1.0]) @ frame.projection
    return {"label": frame.label, "time_s": frame.time_s, "image": frame.image,
            "s": _round(frame.shape), "a": _round(frame.animation),
            "P": None if P is None else _round(P), "R": _round(frame.rotation),
            "pose_deg": None if frame.pose_deg is None else [round(float(x), 3) for x in frame.pose_deg],
            "e_flip": frame.e_flip, "error_px": None if frame.error_px is None else float(f"{frame.error_px:.4g}"),
            "undetermined": list(frame.undetermined)}


def page_data(scene: Scene, model: CandideModel) -> dict[str, Any]:
    """The JSON object the page embeds: ``title``, ``kind``, ``model``, ``image``, ``frame_images``,
    ``image_size``, ``frames``, ``notes``, ``mesh_color``."""
    bg = scene.background
    scale = 1.0 if bg is None else bg.scale
    size = [bg.width, bg.height] if bg is not None else None if scene.image_size is None else list(scene.image_size)
    image = None if bg is None else {"src": _jpeg_url(bg.jpeg), "width": bg.width, "height": bg.height}
    images = scene.frame_images
    frame_images = [] if images is None else [{"src": _jpeg_url(j), "frame": k}
                                              for j, k in zip(images.jpegs, images.video_frames, strict=True)]
    return {
        "title": scene.title,
        "kind": scene.kind,
        "model": {
            "fingerprint": model.fingerprint,
            "v_bar": _round(model.v_bar),
            "triangles": [int(i) for i in np.asarray(model.triangles).ravel()],
            "shape": {"names": list(model.shape_unit_names), "ids": [f"SU{k}" for k in range(model.n_shape_units)],
                      "columns": sparse_columns(model.S)},
            "animation": {"names": list(model.animation_unit_names), "ids": list(model.animation_unit_ids),
                          "columns": sparse_columns(model.A)},
        },
        "image": image,
        "frame_images": frame_images,
        "image_size": size,
        "frames": [_frame_data(f, scale) for f in scene.frames],
        "notes": list(scene.notes),
        "mesh_color": list(MESH_COLOR),
    }


def _asset(name: str) -> str:
    return resources.files("candidefit.view").joinpath(name).read_text(encoding="utf-8")


#: Characters written as ``\\uXXXX`` escapes in the embedded JSON: ``<``, ``>`` and ``&`` (so that
#: no ``</script>`` or ``<!--`` can end or change the script element) and the line separators
#: U+2028 / U+2029; the text stays JSON (``JSON.parse`` reads the escapes back).
_SCRIPT_ESCAPES = {ord(c): f"\\u{ord(c):04x}" for c in "<>&\u2028\u2029"}


def _script_json(obj: Any) -> str:
    """``obj`` as JSON safe inside ``<script type="application/json">`` (:data:`_SCRIPT_ESCAPES`)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).translate(_SCRIPT_ESCAPES)


def render_page(scene: Scene, model: CandideModel) -> str:
    """The self-contained HTML page of ``scene`` (no network needed to open it), with its own
    digest (:func:`_page_digest`) in its generator tag."""
    values = {"TITLE": escape(f"{scene.title} - candidefit view"), "VERSION": escape(__version__),
              "CSS": _asset("viewer.css"), "JS": _asset("viewer.js").replace("</", "<\\/"),
              "DATA": _script_json(page_data(scene, model))}
    page = re.sub(r"\{\{(\w+)\}\}", lambda m: values[m.group(1)], _asset("viewer.html"))
    return page.replace(_NO_DIGEST, f'data-sha256="{_page_digest(page.encode())}"', 1)


#: How a page :func:`render_page` wrote begins (after ``<!DOCTYPE html>``): the one file a page replaces.
_PAGE_MARK = b'<meta name="generator" content="candidefit '
_NO_DIGEST = 'data-sha256=""'
_DIGEST = re.compile(rb'data-sha256="([0-9a-f]{64})"')


def _page_digest(page: bytes) -> str:
    """The sha256 of a page with its digest attribute empty (``data-sha256=""``)."""
    return hashlib.sha256(_DIGEST.sub(_NO_DIGEST.encode(), page, count=1)).hexdigest()


def _edited(page: bytes) -> bool:
    """Whether a page changed since :func:`render_page` made it (False: one without a digest)."""
    found = _DIGEST.search(page, 0, 1024)
    return found is not None and found.group(1).decode() != _page_digest(page)


def check_page_target(path: str | Path, inputs: dict[str, str | Path | None]) -> None:
    """InputError when a page written to ``path`` would replace one of ``inputs`` (parameter name ->
    path) or an existing file that is not an earlier page of candidefit."""
    check_not_input(path, inputs)
    with suppress(OSError), open(path, "rb") as f:  # none there (a folder, unreadable: the write says why)
        head = f.read(1024)
        if _PAGE_MARK not in head:
            raise InputError("not a page candidefit wrote, and the page would replace it: remove it or write the "
                             "page elsewhere", path)
        if _edited(head + f.read()):
            raise InputError("changed since candidefit wrote it, and the page would replace it: remove it or write "
                             "the page elsewhere", path)

