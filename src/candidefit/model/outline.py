"""The jaw-line outline of CANDIDE-3: the mesh edges a sliding jaw-line (contour) landmark may
lie on (:mod:`candidefit.fit.contour` matches each to the nearest point of the projected outline).
The constants are in model units (the neutral face spans about -1 to 1 in y, the eyes near
y = 0.4, the mouth at y = -0.46)."""

from __future__ import annotations

import numpy as np

from candidefit.model.candide import CandideModel

__all__ = ["EYE_LINE_Y", "MOUTH_HALF_WIDTH", "MOUTH_LINE_Y", "jaw_outline_edges"]

#: Outline edges lie below this height (both vertices): below the eyes.
EYE_LINE_Y = 0.35
#: Interior edges count only outside the mouth's x-range ``|x| ≤ MOUTH_HALF_WIDTH`` (at least one
#: vertex beyond it): the lips and the mouth opening are not silhouette.
MOUTH_HALF_WIDTH = 0.3
#: Height of the lips' contact line, whose boundary edges are not outline.
MOUTH_LINE_Y = -0.461
#: Tolerance (model units) of the comparison with ``MOUTH_LINE_Y``.
_Y_TOL = 1e-6


def jaw_outline_edges(model: CandideModel) -> np.ndarray:
    """Edges (E, 2; sorted vertex pairs, in lexicographic order) on which a jaw-line landmark may
    slide: both vertices of the neutral mesh below ``EYE_LINE_Y`` (the lower face), and a boundary
    edge (the chin and jaw silhouette of a frontal face) not on the lips' contact line
    ``y = MOUTH_LINE_Y``, or a vertex beyond ``|x| = MOUTH_HALF_WIDTH`` (the cheek and jaw edges
    that become the silhouette of a turned face)."""
    T = model.triangles
    E = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    u, counts = np.unique(E, axis=0, return_counts=True)
    y = model.vertices[u, 1]  # (E, 2)
    x = model.vertices[u, 0]
    low = np.all(y < EYE_LINE_Y, axis=1)
    beside_mouth = np.abs(x).max(axis=1) > MOUTH_HALF_WIDTH
    on_mouth_line = np.all(np.abs(y - MOUTH_LINE_Y) < _Y_TOL, axis=1)
    boundary = (counts == 1) & ~on_mouth_line
    return u[low & (boundary | beside_mouth)]
