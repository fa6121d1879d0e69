"""Consistency measures from the structure of MUCT (no ground truth): identity (ICC over subjects),
rig (the cameras' yaw and pitch differences) and mirror (a mirrored image gives the mirrored fit),
from the :class:`FitParams` rows of the MUCT evaluation."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["UnitMirror", "FitParams", "vertex_mirror_map", "mirror_unit_pairs", "mirror_parameters",
           "unmirrored_shapes", "side_key", "intraclass_correlation", "identity_consistency", "rig_consistency",
           "mirror_consistency"]

_FLIP_X = np.array([-1.0, 1.0, 1.0])


# --- The model's left/right structure -------------------------------------------------------------

def vertex_mirror_map(model, tol: float = 1e-6) -> np.ndarray:
    """The mirror partner of every vertex (the vertex at ``(−x, y, z)`` within ``tol``; among
    coincident ones, the one whose neighbours mirror the vertex's): ``m[i]``, ``i`` on the midline,
    −1 where none."""
    v = np.asarray(model.vertices, dtype=float)
    neighbours: list[set[int]] = [set() for _ in range(len(v))]
    for tri in np.asarray(model.triangles).tolist():
        for a in tri:
            neighbours[a].update(b for b in tri if b != a)

    def near(p: np.ndarray, q: np.ndarray) -> np.ndarray:  # (len(p), len(q)): within tol on every axis
        return np.all(np.abs(p[:, None, :] - q[None, :, :]) <= tol, axis=2)

    at_mirror = near(v * _FLIP_X, v)
    out = np.full(len(v), -1, dtype=np.int64)
    for i, row in enumerate(at_mirror):
        cand = np.flatnonzero(row)
        if cand.size == 1:
            out[i] = cand[0]
        elif cand.size > 1:  # coincident vertices: the one whose neighbours mirror i's, i itself on a tie
            mirrored = v[sorted(neighbours[i])] * _FLIP_X
            scores = [int(near(mirrored, v[sorted(neighbours[j])]).any(axis=1).sum()) for j in cand]
            best = max(scores)
            out[i] = i if i in cand and scores[cand.tolist().index(i)] == best else cand[scores.index(best)]
    return out


@dataclass(frozen=True)
class UnitMirror:
    """How the mirror image acts on the parameters, ``p′[partner[j]] = sign[j]·p[j]``: the partner
    units, their signs (−1 for a unit whose mirror is its negative) and the pairs by name."""

    shape_partner: tuple[int, ...]
    shape_sign: tuple[float, ...]
    animation_partner: tuple[int, ...]
    animation_sign: tuple[float, ...]
    shape_pairs: tuple[tuple[str, str], ...]
    animation_pairs: tuple[tuple[str, str], ...]

    def to_dict(self) -> dict:
        return {"shape_pairs": [list(p) for p in self.shape_pairs],
                "animation_pairs": [list(p) for p in self.animation_pairs],
                "negated_shape_units": [j for j, s in enumerate(self.shape_sign) if s < 0],
                "negated_animation_units": [j for j, s in enumerate(self.animation_sign) if s < 0]}


_SIDE = re.compile(r"(?<![a-z])(l|r|lm|rm|left|right)(?![a-z])", re.IGNORECASE)
_SWAP = {"l": "r", "r": "l", "lm": "rm", "rm": "lm", "left": "right", "right": "left"}
_UNIT_ID = re.compile(r"^(FAP\s*\d+|AUV\d+)\s+")


def _swap_sides(name: str) -> str:
    """``name`` with left and right exchanged (``raise_l_i_eyebrow`` -> ``raise_r_i_eyebrow``,
    ``lower_t_lip_lm`` -> ``lower_t_lip_rm``)."""
    def rep(m):
        w = m.group(1)
        s = _SWAP[w.lower()]
        return s.upper() if w.isupper() else s
    return _SIDE.sub(rep, name.replace("_", " _ ")).replace(" _ ", "_")


def side_key(name: str) -> str:
    """A unit's name without its id (``FAP 6``, ``AUV3``): what its mirror partner's name
    becomes under :func:`_swap_sides` (the FAP numbers of a left/right pair differ)."""
    return _UNIT_ID.sub("", name)


def _match_units(units: np.ndarray, vmap: np.ndarray, names: Sequence[str], rtol: float):
    """Partner and sign of every unit: the unit whose displacement field equals the mirror of
    its own (``D′[m(i)] = F·D[i]``), up to sign; units that move nothing pair by name."""
    n_v = vmap.size
    D = np.asarray(units, dtype=float).reshape(n_v, 3, -1)
    K = D.shape[2]
    valid = vmap >= 0
    M = np.zeros_like(D)
    M[vmap[valid]] = D[valid] * _FLIP_X[None, :, None]
    scale = np.abs(D).reshape(-1, K).max(axis=0)
    flat_d = D.reshape(-1, K)
    flat_m = M.reshape(-1, K)
    found: list[tuple[int, float]] = []  # (partner, sign) of each unit
    by_name = {side_key(n): j for j, n in enumerate(names)}
    for j in range(K):
        if scale[j] == 0:  # moves no vertex: by name, else itself
            found.append((by_name.get(_swap_sides(side_key(names[j])), j), 1.0))
            continue
        err_p = np.abs(flat_d - flat_m[:, j:j + 1]).max(axis=0) / scale[j]
        err_n = np.abs(flat_d + flat_m[:, j:j + 1]).max(axis=0) / scale[j]
        k_p, k_n = int(np.argmin(err_p)), int(np.argmin(err_n))
        if err_p[k_p] <= rtol and err_p[k_p] <= err_n[k_n]:
            found.append((k_p, 1.0))
        elif err_n[k_n] <= rtol:
            found.append((k_n, -1.0))
        else:
            found.append((-1, 0.0))
    return [k for k, _ in found], [s for _, s in found]


def mirror_unit_pairs(model, rtol: float = 1e-3) -> UnitMirror:
    """The left/right pairing of the shape and animation units: each unit's mirrored displacement
    field (:func:`vertex_mirror_map`) equals (up to ``rtol``, or negated) its partner's; a unit that
    moves no vertex is paired by name. ValueError if the model is not left-right symmetric."""
    vmap = vertex_mirror_map(model)
    out = {}
    for what, units, names in (("shape", model.S, model.shape_unit_names),
                               ("animation", model.A, model.animation_unit_names)):
        partner, sign = _match_units(units, vmap, names, rtol)
        lost = [names[j] for j, k in enumerate(partner) if k < 0]
        if lost:
            raise ValueError(f"{what} unit(s) without a mirror partner: {', '.join(lost)}")
        out[what] = (tuple(partner), tuple(sign), tuple((names[j], names[k]) for j, k in enumerate(partner) if j < k))
    return UnitMirror(out["shape"][0], out["shape"][1], out["animation"][0], out["animation"][1],
                      out["shape"][2], out["animation"][2])


def mirror_parameters(shape, animation, mirror: UnitMirror) -> tuple[np.ndarray, np.ndarray]:
    """The mirrored shape and animation parameters, ``p′[partner[j]] = sign[j]·p[j]`` (NaN stays NaN)."""
    out = []
    for p, partner, sign in ((shape, mirror.shape_partner, mirror.shape_sign),
                             (animation, mirror.animation_partner, mirror.animation_sign)):
        p = np.asarray(p, dtype=float)
        q = np.empty_like(p)
        q[..., list(partner)] = p * np.asarray(sign)
        out.append(q)
    return out[0], out[1]


def unmirrored_shapes(shapes, mirrored, mirror: UnitMirror) -> np.ndarray:
    """The shape parameters (F, K) with the rows of ``mirrored`` faces mirrored back."""
    S = np.array(shapes, dtype=float)
    flip = np.asarray(mirrored, dtype=bool)
    S[flip] = mirror_parameters(S[flip], np.zeros((int(flip.sum()), len(mirror.animation_partner))), mirror)[0]
    return S


# --- Per-fit parameters ---------------------------------------------------------------------------

@dataclass(frozen=True)
class FitParams:
    """One fit of one MUCT face as the measures need it: ``shape``/``animation`` NaN where not
    estimated, the pose (degrees) NaN when none; ``mark``: the shot letter of its name."""

    variant: str
    subject: int
    session: str
    camera: str
    mirrored: bool
    yaw: float
    pitch: float
    roll: float
    shape: tuple[float, ...]
    animation: tuple[float, ...]
    mark: str = "n"


# --- Identity -------------------------------------------------------------------------------------

def intraclass_correlation(values, groups) -> tuple[float | None, float | None]:
    """One-way random-effects ICC(1) and ``σ_w/σ_b`` of finite ``values`` by ``groups`` (ANOVA, unequal
    groups); ``(None, None)`` with fewer than 2 groups of 2 or no variance."""
    x = np.asarray(values, dtype=float)
    g = np.asarray(groups)
    ok = np.isfinite(x)
    x, g = x[ok], g[ok]
    labels, inv, counts = np.unique(g, return_inverse=True, return_counts=True)
    keep = counts[inv] >= 2  # a subject seen once says nothing about the within spread
    x, inv = x[keep], inv[keep]
    labels, inv, counts = np.unique(inv, return_inverse=True, return_counts=True)
    G, N = labels.size, x.size
    if G < 2:
        return None, None
    means = np.bincount(inv, weights=x) / counts
    grand = x.mean()
    ss_w = float(np.sum((x - means[inv]) ** 2))
    ss_b = float(np.sum(counts * (means - grand) ** 2))
    ms_w = ss_w / (N - G)
    ms_b = ss_b / (G - 1)
    n0 = (N - np.sum(counts ** 2) / N) / (G - 1)
    var_b = max(0.0, (ms_b - ms_w) / n0)
    var_w = ms_w
    if var_b + var_w <= 1e-300:
        return None, None
    icc = var_b / (var_b + var_w)
    ratio = float(np.sqrt(var_w / var_b)) if var_b > 0 else float("inf")
    return float(icc), ratio


def identity_consistency(rows: Sequence[FitParams], shape_names: Sequence[str],
                         mirror: UnitMirror | None = None) -> dict:
    """Per shape unit, the ICC over subjects and ``σ_w/σ_b`` (every face of a subject; mirrored
    faces mirrored back when ``mirror`` is given): ``icc_mean``, ``within_over_between_median``,
    ``units`` ({name: {"icc", "within_over_between", "faces"}}), ``subjects``."""
    if not rows:
        return {"icc_mean": None, "within_over_between_median": None, "units": {}, "subjects": 0}
    S = np.array([r.shape for r in rows], dtype=float)
    if mirror is not None:
        S = unmirrored_shapes(S, [r.mirrored for r in rows], mirror)
    subj = np.array([r.subject for r in rows])
    units = {}
    for j, name in enumerate(shape_names):
        icc, ratio = intraclass_correlation(S[:, j], subj)
        if icc is not None and ratio is not None:  # (None together: fewer than two subjects)
            units[name] = {"icc": icc, "within_over_between": ratio, "faces": int(np.isfinite(S[:, j]).sum())}
    return {"icc_mean": float(np.mean([u["icc"] for u in units.values()])) if units else None,
            "within_over_between_median": float(np.median([u["within_over_between"] for u in units.values()]))
            if units else None, "units": units, "subjects": int(np.unique(subj).size)}


# --- Rig ------------------------------------------------------------------------------------------

def rig_consistency(rows: Sequence[FitParams], reference: str = "a") -> dict:
    """Per camera pair (``a-b`` … ``a-e``), the yaw and pitch differences to camera ``reference``
    over the non-mirrored shots and their SD across shots: ``yaw_sd_deg``, ``pitch_sd_deg`` (means
    over the pairs) and ``pairs``."""
    shots: dict[tuple, dict[str, FitParams]] = {}
    for r in rows:
        if not r.mirrored:
            shots.setdefault((r.subject, r.session, r.mark), {})[r.camera] = r
    pairs = {}
    for c in sorted({c for s in shots.values() for c in s} - {reference}):
        pair: dict = {}
        for angle in ("yaw", "pitch"):
            d = np.array([getattr(s[c], angle) - getattr(s[reference], angle) for s in shots.values()
                          if reference in s and c in s], float)
            d = d[np.isfinite(d)]
            pair.setdefault("shots", int(d.size))  # the yaw's
            pair[f"{angle}_diff_mean_deg"] = float(d.mean()) if d.size else None
            pair[f"{angle}_diff_sd_deg"] = float(d.std(ddof=1)) if d.size > 1 else None
        pairs[f"{reference}-{c}"] = pair
    sds = {a: [x for p in pairs.values() if (x := p[f"{a}_diff_sd_deg"]) is not None] for a in ("yaw", "pitch")}
    return {**{f"{a}_sd_deg": float(np.mean(x)) if x else None for a, x in sds.items()}, "pairs": pairs}


# --- Mirror ---------------------------------------------------------------------------------------

def _median(x):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else None


def mirror_consistency(rows: Sequence[FitParams], mirror: UnitMirror, d_shape=None, d_animation=None) -> dict:
    """How far a mirrored face's fit is from the mirrored fit: per pair of copies ``|yaw + yaw′|``,
    ``|roll + roll′|``, ``|pitch − pitch′|`` (degrees) and the RMS of ``(mirror(p) − p′)·d_j`` over
    the units both estimate; returns ``faces`` and the medians (``yaw_deg_p90`` too)."""
    by: dict[tuple, dict[bool, FitParams]] = {}
    for r in rows:
        by.setdefault((r.subject, r.session, r.mark, r.camera), {})[r.mirrored] = r
    both = [(d[False], d[True]) for d in by.values() if False in d and True in d]
    if not both:
        return {"faces": 0, "yaw_deg_median": None, "yaw_deg_p90": None, "roll_deg_median": None,
                "pitch_deg_median": None, "shape_rms_median": None, "animation_rms_median": None}
    yaw = np.array([abs(a.yaw + b.yaw) for a, b in both])
    roll = np.array([abs(a.roll + b.roll) for a, b in both])
    pitch = np.array([abs(a.pitch - b.pitch) for a, b in both])
    S0, A0, S1, A1 = (np.array([getattr(pair[k], name) for pair in both], float)
                      for k in (0, 1) for name in ("shape", "animation"))
    Sm, Am = mirror_parameters(S0, A0, mirror)
    ds = np.ones(S0.shape[1]) if d_shape is None else np.asarray(d_shape, float)
    da = np.ones(A0.shape[1]) if d_animation is None else np.asarray(d_animation, float)

    def rms(P, Q, d):
        e = (P - Q) * d
        n = np.sum(np.isfinite(e), axis=1)
        s = np.nansum(e * e, axis=1)
        return np.where(n > 0, np.sqrt(s / np.maximum(n, 1)), np.nan)

    finite_yaw = yaw[np.isfinite(yaw)]
    return {"faces": len(both), "yaw_deg_median": _median(yaw),
            "yaw_deg_p90": float(np.percentile(finite_yaw, 90)) if finite_yaw.size else None,
            "yaw_within_1deg_fraction": float(np.mean(finite_yaw <= 1.0)) if finite_yaw.size else None,
            "roll_deg_median": _median(roll), "pitch_deg_median": _median(pitch),
            "shape_rms_median": _median(rms(Sm, S1, ds)), "animation_rms_median": _median(rms(Am, A1, da))}
