"""The CANDIDE-3 model object and its deformation ``v̂ = v̄ + S·s + A·a`` (Eq. 1)."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from candidefit.errors import InputError

__all__ = ["CandideModel", "deform", "fingerprint_of", "lookup_unit"]


def fingerprint_of(arrays: Sequence[np.ndarray], texts: Sequence[tuple[str | None, ...] | None] = ()) -> str:
    """SHA-256 (64 hex digits) of arrays (as little-endian float64 with ``-0.0`` as ``0.0``, int64
    or bool) and tuples of names, each with its dtype and shape or length: equal content gives the
    same digest, other content (or the same numbers in another shape) another; ``None`` (no names)
    and ``None`` items hash apart from any string.

    >>> fingerprint_of([np.zeros(2)]) == fingerprint_of([-np.zeros(2)]) != fingerprint_of([np.zeros((1, 2))])
    True
    """
    h = hashlib.sha256()
    for part in arrays:
        arr = np.asarray(part)
        kind = {"f": "<f8", "i": "<i8", "u": "<i8", "b": "|b1"}[arr.dtype.kind]
        arr = np.ascontiguousarray(arr, dtype=kind)
        if kind == "<f8":
            arr = arr + 0.0  # -0.0 and 0.0 are the same number
        h.update(f"array {kind} {arr.shape}\n".encode())
        h.update(arr.tobytes())
    for names in texts:
        h.update(b"none\n" if names is None else f"names {len(names)}\n".encode())
        for item in names or ():
            h.update(b"\x00" if item is None else f"{len(item)}:{item}".encode(errors="surrogatepass"))
    return h.hexdigest()


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _unit_id(name: str) -> str:
    """Short identifier of an animation unit: ``AUV0``, ``FAP3`` (else its whole name)."""
    m = re.match(r"^(AUV|FAP)\s*(\d+)\b", name)
    return f"{m.group(1)}{m.group(2)}" if m else name


@dataclass(frozen=True, eq=False)
class CandideModel:
    """A CANDIDE-3 model: neutral ``vertices`` ``v̄`` (N, 3; model units, x to the face's left, y
    up, z toward the viewer), ``triangles`` (T, 3), the shape matrix ``S`` (``shape_units``, 3N x
    K_s) and animation matrix ``A`` (``animation_units``, 3N x K_a), rows interleaved by vertex
    (row ``3*i + d``: coordinate d of vertex i), the unit names in file order, their MPEG-4 FAP
    units (``MNS``; None), the file's default parameters, global motion and texture lines (kept
    for writing it back), and the ``path`` it was read from.

    >>> S, A = np.eye(6, 1), np.eye(6, 2, -3)  # S moves vertex 0 along x; A's 2nd unit vertex 1 along y
    >>> m = CandideModel(np.zeros((2, 3)), [], S, A, ("S0",), ("AUV0 a", "FAP3 b"), (None, None))
    >>> m.deform([1.0], [0.0, 2.0]).tolist(), m.animation_unit_ids
    ([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], ('AUV0', 'FAP3'))
    """

    vertices: np.ndarray
    triangles: np.ndarray
    shape_units: np.ndarray
    animation_units: np.ndarray
    shape_unit_names: tuple[str, ...]
    animation_unit_names: tuple[str, ...]
    animation_unit_fap_units: tuple[str | None, ...]
    shape_unit_fap_units: tuple[str | None, ...] = ()
    animation_parameters: np.ndarray | None = None
    shape_parameters: np.ndarray | None = None
    global_motion: np.ndarray = field(default_factory=lambda: np.array([[0.0] * 3, [1.0] * 3, [0.0] * 3]))
    texture: tuple[str, ...] = ()
    path: Path | None = None

    def __post_init__(self):
        for name in ("vertices", "shape_units", "animation_units", "global_motion"):
            object.__setattr__(self, name, _readonly(np.array(getattr(self, name), dtype=np.float64)))
        object.__setattr__(self, "triangles", _readonly(np.array(self.triangles, dtype=np.int64).reshape(-1, 3)))
        if not self.shape_unit_fap_units:
            object.__setattr__(self, "shape_unit_fap_units", (None,) * len(self.shape_unit_names))
        for name, k in (("animation_parameters", self.n_animation_units), ("shape_parameters", self.n_shape_units)):
            val = getattr(self, name)
            object.__setattr__(self, name, _readonly(np.zeros(k) if val is None else np.array(val, dtype=np.float64)))

    # --- sizes and names -------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_triangles(self) -> int:
        return self.triangles.shape[0]

    @property
    def n_shape_units(self) -> int:
        return self.shape_units.shape[1]

    @property
    def n_animation_units(self) -> int:
        return self.animation_units.shape[1]

    @property
    def v_bar(self) -> np.ndarray:
        """Neutral vertices ``v̄`` (N x 3); the paper's name for :attr:`vertices`."""
        return self.vertices

    @property
    def S(self) -> np.ndarray:  # noqa: N802 - the paper's name
        """Shape matrix ``S`` (3N x K_s)."""
        return self.shape_units

    @property
    def A(self) -> np.ndarray:  # noqa: N802 - the paper's name
        """Animation matrix ``A`` (3N x K_a)."""
        return self.animation_units

    @cached_property
    def basis(self) -> np.ndarray:
        """``[S A]`` (3N x (K_s + K_a)), the basis of Eq. 1 in all parameters ``p = [s; a]``
        (computed once per model, read-only)."""
        return _readonly(np.hstack([self.shape_units, self.animation_units]))

    @cached_property
    def used_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices that at least one triangle uses (104 of 113; computed
        once per model, read-only)."""
        return _readonly(np.unique(self.triangles))

    @cached_property
    def animation_unit_ids(self) -> tuple[str, ...]:
        """Short ids of the animation units (``AUV0`` … ``AUV10``, ``FAP3`` … ``FAP64``; computed
        once per model)."""
        return tuple(_unit_id(n) for n in self.animation_unit_names)

    @cached_property
    def shape_unit_ids(self) -> tuple[str, ...]:
        """Short ids of the shape units, ``SU0`` … ``SU13`` in file order (they carry no number of
        their own; computed once per model)."""
        return tuple(f"SU{k}" for k in range(len(self.shape_unit_names)))

    def animation_unit_index(self, name: str) -> int:
        """Index of an animation unit given its name or short id (``AUV11``, ``FAP 3``)."""
        return lookup_unit(name, self.animation_unit_names, self.animation_unit_ids, "animation unit", self.path)

    def shape_unit_index(self, name: str) -> int:
        """Index of a shape unit given its short id (``SU0``) or name (case and white space ignored)."""
        return lookup_unit(name, self.shape_unit_names, self.shape_unit_ids, "shape unit", self.path)

    # --- deformation -----------------------------------------------------------------------
    def deform(self, s=None, a=None) -> np.ndarray:
        """Deformed vertices ``v̂ = v̄ + S·s + A·a`` (Eq. 1); see :func:`deform`."""
        return deform(self, s, a)

    def summary(self) -> dict:
        """Plain-data summary (the ``candidefit info --json`` object)."""
        return {"model_path": None if self.path is None else str(self.path), "vertices": self.n_vertices,
                "used_vertices": int(self.used_vertices.size), "triangles": self.n_triangles,
                "shape_units": self.n_shape_units, "animation_units": self.n_animation_units,
                "shape_unit_names": list(self.shape_unit_names),
                "animation_unit_names": list(self.animation_unit_names),
                "animation_unit_ids": list(self.animation_unit_ids),
                "animation_unit_fap_units": list(self.animation_unit_fap_units)}

    @cached_property
    def fingerprint(self) -> str:
        """The model's identity (64 hex digits): SHA-256 over ``v̄``, the triangles, ``S``, ``A`` and
        the unit names (:func:`fingerprint_of`), not the :attr:`path` nor what the fit never uses
        (default parameters, global motion, texture, FAP units). ``==`` and ``hash`` are defined by
        it; :meth:`equals` compares every field."""
        return fingerprint_of((self.vertices, self.triangles, self.shape_units, self.animation_units),
                              (self.shape_unit_names, self.animation_unit_names))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CandideModel):
            return NotImplemented
        return self is other or self.fingerprint == other.fingerprint

    def __hash__(self) -> int:
        return int(self.fingerprint[:16], 16)

    def equals(self, other: CandideModel, atol: float = 0.0) -> bool:
        """True if ``other`` is a model with the same geometry, units, names, FAP units, default
        parameters and global motion (arrays within ``atol``); stricter than ``==``."""
        if not isinstance(other, CandideModel):
            return False
        arrays = ("vertices", "triangles", "shape_units", "animation_units", "animation_parameters",
                  "shape_parameters", "global_motion")
        for name in arrays:
            x, y = getattr(self, name), getattr(other, name)
            if x.shape != y.shape or not np.allclose(x, y, rtol=0.0, atol=atol):
                return False
        return (self.shape_unit_names == other.shape_unit_names
                and self.animation_unit_names == other.animation_unit_names
                and self.animation_unit_fap_units == other.animation_unit_fap_units)


def _norm(name: str) -> str:
    return re.sub(r"[\s,]+", " ", name).strip().lower()


def _plain(name: str, short_id: str) -> str:
    """A unit's name without its short id and parenthesis: ``AUV11 Jaw drop (AU26/27)`` -> ``jaw drop``."""
    name = re.sub(r"\s*\([^)]*\)\s*$", "", _norm(name))
    words = name.split(" ")
    for k in (1, 2):
        if "".join(words[:k]) == _norm(short_id).replace(" ", "") and len(words) > k:
            return " ".join(words[k:])
    return name


@lru_cache(maxsize=8)
def _unit_keys(names: tuple[str, ...], ids: tuple[str, ...]) -> tuple[dict[str, int], dict[str, int]]:
    """:func:`lookup_unit`'s keys of a model's units (cached by the names themselves): each short id's
    and full name's normalised spelling without spaces (the first unit with it, ids before names),
    and each name alone (:func:`_plain`) that only one unit has."""
    exact: dict[str, int] = {}
    for seq in (ids, names):
        for i, n in enumerate(seq):
            exact.setdefault(_norm(n).replace(" ", ""), i)
    plain = [_plain(n, i) for n, i in zip(names, ids, strict=True)] if len(ids) == len(names) else []
    return exact, {p: i for i, p in enumerate(plain) if plain.count(p) == 1}


def lookup_unit(name, names, ids, what, path=None) -> int:
    """Index of the unit ``name`` (its short id such as ``AUV11`` / ``FAP 3``, its full name, or its
    name alone, ``Jaw drop``, where no other unit has it; case and spaces ignored) in ``ids`` or
    ``names``; InputError naming it (and ``path``) if none."""
    key = _norm(name)
    exact, plain = _unit_keys(tuple(names), tuple(ids))
    found = exact.get(key.replace(" ", ""), plain.get(key))
    if found is not None:
        return found
    raise InputError(f"unknown {what} {name!r} (the model has {len(names)} {what}s"
                     + (f": {', '.join(ids[:6])}{', ...' if len(ids) > 6 else ''})" if ids else ")"), path)


def deform(model: CandideModel, s=None, a=None) -> np.ndarray:
    """Deformed vertices ``v̂ = v̄ + S·s + A·a`` (Eq. 1 of Grasshof et al.): (N, 3), or (B, N, 3)
    when ``s`` (K_s,) or ``a`` (K_a,) is a batch (B, K) (one matrix product); None: zeros."""
    parts = []
    for x, k, what in ((s, model.n_shape_units, "s"), (a, model.n_animation_units, "a")):
        x = np.zeros(k) if x is None else np.asarray(x, dtype=np.float64)
        if x.shape[-1] != k or x.ndim > 2:
            raise InputError(f"{what} must have shape ({k},) or (B, {k}), got {x.shape}", param=what)
        parts.append(x)
    # one product with [S A] (the fit's own v̂: the same digits as its solver's basis)
    if parts[0].ndim == parts[1].ndim == 1:  # the fit's case (per fit): no broadcasting
        offset = model.basis @ np.concatenate(parts)  # (3N,)
    else:
        batch = np.broadcast_shapes(parts[0].shape[:-1], parts[1].shape[:-1])
        offset = np.concatenate([np.broadcast_to(x, batch + x.shape[-1:]) for x in parts], axis=-1) @ model.basis.T
    return model.vertices + offset.reshape(offset.shape[:-1] + (model.n_vertices, 3))
