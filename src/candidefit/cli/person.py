"""``candidefit fit IMAGE... --same-person``: the picked face of every photo is one person, fitted
with one shared shape (issue 23, :meth:`candidefit.fit.fitter.Fitter.fit_person`)."""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

from candidefit.cli.common import printable, stdout_line, warning_line
from candidefit.errors import InputError
from candidefit.util.words import counted

__all__ = ["check_same_person", "shared_shape", "parse_identity"]


def check_same_person(all_faces: bool, landmarks: Path | None) -> None:
    """Refuse what ``--same-person`` cannot use: several faces per photo, given landmarks (tests/test_person.py)."""
    if all_faces:
        raise InputError("--same-person fits one face per photo (the picked one), not --all-faces")
    if landmarks is not None:
        raise InputError("--same-person needs photos (IMAGE...), not --landmarks")


def shared_shape(photos: list[Path], detector, fit_kw: dict) -> dict | None:
    """The shape fitted jointly from the picked face of each photo (``fit_kw``: the keywords of
    :func:`candidefit.photo.pipeline.fit_image`), as ``{"shape", "shape_se"`` (by unit name),
    ``"undetermined"`` (short ids, as a face's), ``"photos", "used", "left_out"}`` (photo → why);
    a photo whose face is left out gets one warning line (one without a face, or that fails, is
    left out too: its own error is reported when it is fitted). None when no photo has a face."""
    from candidefit.fit.fitter import Fitter
    from candidefit.fit.person import PersonView
    from candidefit.photo.pipeline import fit_image

    views, faceless = [], {}
    for path in photos:
        try:
            res = fit_image(path, detector, **fit_kw)
        except Exception:  # noqa: BLE001 - reported against the photo when it is fitted
            res = None
        if res is None or not res.faces:
            faceless[str(path)] = "no face found" if res is not None else "its fit failed"
            continue
        face = res.faces[0]
        views.append(PersonView(face.landmarks, res.image_size, face.scheme, str(path)))
    if not views:
        return None
    fitter = Fitter(fit_kw["model"], views[0].scheme, fit_kw["options"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        person = fitter.fit_person(views)
    for w in caught:
        warning_line(printable(str(w.message)))
    from candidefit.fit.uncertainty import typical_ranges, undetermined

    se, model = person.shape_se, fit_kw["model"]
    names = model.shape_unit_names
    return {"shape": dict(zip(names, person.shape.tolist(), strict=True)),
            "shape_se": {n: float(x) if math.isfinite(x) else None  # NaN: a unit no photo estimates
                         for n, x in zip(names, se, strict=True)},
            "undetermined": [model.shape_unit_ids[i] for i in undetermined(se, typical_ranges(model)[:len(se)])],
            "photos": len(photos), "used": list(person.used),
            "left_out": {**faceless, **person.left_out}}


def parse_identity(value: str | None, settle_frames: int, share_shape: bool, model):
    """``track --identity``: ``(identity, settle_frames)`` for
    :func:`candidefit.photo.tracking.track_video` (``auto``; ``frames:N``: the joint fit of the
    first N frames; FILE: the shape of a ``fit`` JSON, held from the first frame), the settle
    frames None where none are used (FILE, ``--no-share-shape``); one warning line for a
    ``--settle-frames`` so ignored.

    >>> parse_identity("frames:5", 10, True, None)
    ('joint', 5)
    >>> parse_identity("auto", 10, True, None)
    ('auto', 10)
    """
    from candidefit.cli.options import ignored
    from candidefit.photo.tracking import SHAPE_SETTLE_FRAMES

    given = ["--settle-frames"] * (settle_frames != SHAPE_SETTLE_FRAMES)
    if not share_shape:
        if value is not None:
            raise InputError("--identity holds one shape: drop --no-share-shape")
        ignored(given, "--no-share-shape fixes no shape")
        return None, None
    if value is None or value == "auto":
        return value, settle_frames
    if value.startswith("frames:"):
        n = value.removeprefix("frames:")
        if not (n.isdigit() and int(n) >= 1):
            raise InputError(f"--identity frames:N needs a whole number N >= 1, got {value!r}")
        ignored(given, f"--identity {value} fixes the shape from the first {n} frames")
        return "joint", int(n)
    if not os.path.lexists(value):
        raise InputError("--identity must be auto, frames:N or a fit's JSON file: no such file", value)
    shape = _shape_file(Path(value), model)
    ignored(given, "--identity FILE holds its shape from the first frame")
    return shape, None


def _shape_file(path: Path, model):
    """The shape saved by ``candidefit fit`` (one face's ``NAME.json`` or ``same_person``), in model order."""
    import json

    import numpy as np

    from candidefit.fit.checks import SHAPE_UNIT_MAX
    from candidefit.util.files import read_regular_file

    try:
        d = json.loads(read_regular_file(path, 50_000_000, "--identity shape"))
    except InputError:
        raise
    except UnicodeDecodeError:  # a photo, ...: not text
        raise InputError("--identity: not a JSON shape file (a candidefit fit's NAME.json): not text", path) from None
    except (OSError, ValueError) as exc:  # not JSON
        raise InputError(f"--identity: not a JSON shape file (a candidefit fit's NAME.json): {exc}", path) from None
    missing = InputError(f"--identity: no {model.n_shape_units} shape parameters in it (a candidefit fit JSON)", path)
    if not isinstance(d, dict):
        raise missing
    shape = (d.get("same_person") or {}).get("shape")
    if shape is None and isinstance(d.get("images"), list):
        raise InputError(f"--identity: it holds the results of {len(d['images'])} photos; give one photo's "
                         "NAME.json (fit -o writes one per photo)", path)
    if shape is None:
        faces = d.get("faces") or [d]
        if isinstance(faces, list) and len(faces) > 1:
            raise InputError(f"--identity: it holds {len(faces)} faces; give a one-face fit JSON (fit without "
                             "--all-faces)", path)
        shape = faces[0].get("shape") if isinstance(faces[0], dict) else None
    _check_model(d, shape, model, path)
    if isinstance(shape, dict):
        shape = [shape.get(n) for n in model.shape_unit_names]
        null = [n for n, v in zip(model.shape_unit_names, shape, strict=True) if v is None]
        if null:
            raise InputError(f"--identity: shape unit {null[0]!r} is null in it", path)
    try:
        values = np.array(shape, dtype=float)
    except (TypeError, ValueError):
        values = np.zeros(0)
    if values.shape != (model.n_shape_units,) or not np.all(np.isfinite(values)):
        raise missing
    # units beyond their plausible range (as a fit's extreme_units): every frame is fitted with that face
    bad = [f"{model.shape_unit_ids[i]} = {v:+.2f}" for i, v in enumerate(values) if abs(v) > SHAPE_UNIT_MAX]
    if bad:
        warning_line(f"{path}: --identity: {', '.join(bad)} beyond the plausible |shape| <= {SHAPE_UNIT_MAX:g}; every "
                     "frame is fitted with this shape")
    return values


def _check_model(d: dict, shape, model, path: Path) -> None:
    """Refuse a fit JSON ``d`` of another model (its fingerprint or its shape's unit names)."""
    from candidefit.fit.result import check_same_model

    entries = d["images"] if isinstance(d.get("images"), list) else [d]
    for face in [f for e in entries if isinstance(e, dict) for f in (e.get("faces") or [e]) if isinstance(f, dict)]:
        check_same_model({"model_fingerprint": face.get("model_fingerprint")}, model, "--identity: a result", path)
    if isinstance(shape, dict):
        check_same_model({"shape": shape}, model, "--identity: a result", path)


def hold_shared_shape(job, photos: list[Path], fit_kw: dict, model, text: bool) -> None:
    """``fit --same-person``: the shared shape into ``job``'s JSON and held in ``fit_kw`` (from one
    photo's face only it is that photo's own fit, as :meth:`~candidefit.fit.fitter.Fitter.fit_person`'s
    one view: nothing held, every photo gets its plain ``fit``)."""
    import numpy as np

    from candidefit.photo.pipeline import FrameStart

    job.extra["same_person"] = person = shared_shape(photos, job.detector, {**fit_kw, "model": model})
    held = None if person is None or len(person["used"]) < 2 else np.array(list(person["shape"].values()))
    fit_kw["start"] = FrameStart(fixed_shape=held)
    if person is not None and text:
        stdout_line(f"same person: one shape from {len(person['used'])} of {counted(person['photos'], 'photo')}")
