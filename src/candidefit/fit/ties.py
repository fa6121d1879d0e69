"""Units a landmark scheme cannot tell apart, tied into one reported unit (docs/estimator.md, "Reported units").

Several of CANDIDE-3's 65 action units move the feature points of a scheme nearly the same way
(AUV6 Eyes closed, AUV7 Lid tightener, −AUV10 Upper lid raiser and FAP 19 + FAP 20, the two upper
lids, at iBUG's lid points: column correlations 0.95 to 0.98), so the fit splits one motion among
them arbitrarily.
:func:`unit_ties` finds them from the columns of ``A`` at the scheme's feature points; the
:class:`~candidefit.fit.fitter.Fitter` holds the tied units at 0, so that the named unit carries
the motion (``Experiment(untied_units=True)``: the paper's procedure, every estimable unit).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from candidefit.fit.schemes import LandmarkScheme, check_scheme_vertices
from candidefit.model.candide import CandideModel

__all__ = ["TIE_CORRELATION", "AUVS_KEPT", "UnitTies", "unit_ties"]

#: Units whose columns of ``A`` at the feature points (x, y of the points off the contour)
#: correlate at least this much (alone, or a left/right pair summed) are one motion for the scheme,
#: tied into the earlier AUV (a named unit).
TIE_CORRELATION = 0.9
#: Schemes whose AUVs are never tied, only their FAPs: tying AUV7 and AUV10 into AUV6 folds
#: MediaPipe's lids (docs/research/unit_semantics.md).
AUVS_KEPT = ("mediapipe468", "mediapipe478")
_SIDES = (("_l_", "_r_"), ("_lm", "_rm"))


@dataclass(frozen=True)
class UnitTies:
    """The ties of one model and scheme: ``tied[j] = (n, c)``: animation unit ``j`` is held at 0
    and its motion fitted by unit ``n`` (``c``: their columns' correlation, of the pair's sum for
    a left/right pair)."""

    scheme: str
    tied: dict[int, tuple[int, float]]

    def groups(self) -> dict[int, tuple[int, ...]]:
        """Named unit → the units tied into it."""
        out: dict[int, list[int]] = {}
        for j, (n, _) in self.tied.items():
            out.setdefault(n, []).append(j)
        return {n: tuple(js) for n, js in out.items()}


@lru_cache(maxsize=4)
def _partners(names: tuple[str, ...]) -> tuple[int | None, ...]:
    """Each unit's other-side unit of a left/right FAP pair (``close_t_l_eyelid`` ↔
    ``close_t_r_eyelid``), None where it has none."""
    tails = [n.split(" ", 1)[-1] for n in names]

    def partner(tail: str) -> int | None:
        for a, b in _SIDES:
            for x, y in ((a, b), (b, a)):
                if x in tail and tail.replace(x, y) in tails:
                    return tails.index(tail.replace(x, y))
        return None

    return tuple(partner(t) for t in tails)


@lru_cache(maxsize=16)
def unit_ties(model: CandideModel, scheme: LandmarkScheme) -> UnitTies:
    """The units of ``model`` that ``scheme``'s feature points cannot tell apart (see :class:`UnitTies`);
    none for a scheme with every used vertex (synthetic faces: a noise-free fit recovers every unit).

    >>> from candidefit.model.lookup import load_model
    >>> from candidefit.fit.schemes import ibug68
    >>> m = load_model()
    >>> ties = unit_ties(m, ibug68())
    >>> sorted(m.animation_unit_ids[j] for j in ties.groups()[m.animation_unit_index("AUV6")])
    ['AUV10', 'AUV7', 'FAP19', 'FAP20']
    """
    check_scheme_vertices(scheme, model)
    if set(model.used_vertices) <= set(scheme.vertex_indices.tolist()):
        return UnitTies(scheme.name, {})  # every vertex seen (synthetic faces): the camera tells them apart
    K = model.n_animation_units  # B: A at the feature points off the contour, x and y (2·P, K)
    B = scheme.without_contour().pair_rows(model.A).reshape(-1, 3, K)[:, :2, :].reshape(-1, K)
    names, ids = model.animation_unit_names, model.animation_unit_ids
    live = np.linalg.norm(B, axis=0) > 1e-9 * max(float(np.abs(B).max(initial=0.0)), 1e-300)  # B empty: all contour
    unit = B / np.where(live, np.linalg.norm(B, axis=0), 1.0)  # the columns' directions
    partners = _partners(tuple(names))
    kept: list[int] = []
    tied: dict[int, tuple[int, float]] = {}
    for j in map(int, np.flatnonzero(live)):  # model order: the AUVs first, AUV6 before AUV7 and AUV10
        k = partners[j]
        candidates = [B[:, j]] + ([B[:, j] + B[:, k]] if k is not None and live[k] else [])
        named = [n for n in kept if ids[n].startswith("AUV")]
        best = _best_cosine(candidates, unit[:, named], named)
        if abs(best[0]) >= TIE_CORRELATION and (scheme.name not in AUVS_KEPT or not ids[j].startswith("AUV")):
            tied[j] = (best[1], best[0])
        else:
            kept.append(j)
    return UnitTies(scheme.name, tied)


def _best_cosine(candidates: list[np.ndarray], directions: np.ndarray, named: list[int]) -> tuple[float, int]:
    """The cosine of largest magnitude between a candidate motion and a named unit's direction
    (a column of ``directions``), and that unit; the first such in (candidate, unit) order;
    ``(0.0, -1)`` without named units."""
    if not named:
        return 0.0, -1
    cos = np.concatenate([directions.T @ c / np.linalg.norm(c) for c in candidates])
    i = int(np.argmax(np.abs(cos)))
    return float(cos[i]), named[i % len(named)]
