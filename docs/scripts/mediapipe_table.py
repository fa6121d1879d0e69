"""Rebuild the MediaPipe Face Mesh -> CANDIDE-3 correspondence table (schemes mediapipe468/478).

Reads MediaPipe's canonical face model (``../shared/mediapipe/face_model_with_iris.obj``, 478
vertices = Face Mesh landmarks 0-477, Apache 2.0) and CANDIDE-3's neutral shape, aligns the
first to the second, and pairs the vertices region by region (docs/landmarks.md, "The
mediapipe478 table"):

1. Alignment: a similarity (Umeyama) on nine anatomical anchors (eye corners, mouth corners,
   nose tip, subnasale, chin), then a per-axis scale and shift by least squares on the same
   anchors (CANDIDE-3's face is narrower and flatter than the canonical one).
2. Pairs by region, one to one (the assignment of least summed 3D distance,
   :func:`scipy.optimize.linear_sum_assignment`): a CANDIDE-3 vertex is paired only with a Face
   Mesh point of the same anatomical structure -- outer upper lip, outer lower lip, inner upper
   lip, inner lower lip, each eye's lid margin and corners, each brow, each iris (the eyeball
   vertices that FAP 23-30 move), the jaw outline -- and the other vertices with the Face Mesh
   points outside those structures. The nine anchors are fixed pairs.
3. Pairs farther apart than :data:`MAX_DISTANCE` (in CANDIDE-3 inter-ocular distances) are
   dropped: they have no counterpart (scalp, temples, the back of the jaw).

Prints the Python table for ``candidefit.fit.schemes`` (``--python``), the Markdown table of
docs/landmarks.md (``--markdown``) and writes the overlay picture (``--figure PNG``).

    .venv/bin/python docs/scripts/mediapipe_table.py --python --markdown \
        --figure docs/images/mediapipe_candide3.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from candidefit import load_model

SHARED = Path(__file__).resolve().parents[3] / "shared" / "mediapipe"

#: Farthest pair kept, in CANDIDE-3 inter-ocular distances (outer eye corners 53-20).
MAX_DISTANCE = 0.12
#: The same for the jaw outline's (contour) pairs, which slide along the silhouette anyway.
MAX_CONTOUR_DISTANCE = 0.2

#: (Face Mesh point, CANDIDE-3 vertex): the alignment's anchors, also fixed pairs.
ANCHORS = ((33, 53), (133, 56), (362, 23), (263, 20), (61, 64), (291, 31), (1, 5), (2, 6), (152, 10))

#: (Face Mesh iris point, eyeball vertex). CANDIDE-3's eyeball is a square of four vertices
#: around the iris (right eye 69 outer-top, 70 outer-bottom, 73 inner-top, 74 inner-bottom; left
#: eye 67, 68, 71, 72 likewise) that FAP 23-30 move together; Face Mesh's iris is its centre
#: (468, 473) and four points on its rim (469/476 nose side, 470/475 top, 471/474 temple side,
#: 472/477 bottom). No iris point is a corner, and the rim is about 1.3 times the square's
#: half-diagonal: every table with two or more iris pairs per eye that was tried on the four
#: photos of ../shared/images (40 of them, docs/landmarks.md) scaled the square into the lids
#: and folded a lid triangle on the turned faces (einstein.jpg, image_0010.png). One pair per eye folds none: the rim's nose-side
#: point (never under a lid in a frontal view) with the square's inner-bottom vertex, the choice
#: of the ten unfolded ones whose gaze readings on the four photos are smallest (mean |FAP 23-26|
#: 0.004). The gaze then follows the iris, the pupil size is left to the prior.
#: candidefit.fit.schemes places these two pairs on the square's inner edge at the iris centre's
#: height (``_MEDIAPIPE_EDGES``, issue 22: at the vertex itself the square was lifted into the lids).
IRIS_PAIRS = ((469, 74), (476, 72))
#: CANDIDE-3's eyeball vertices: paired with iris points only.
EYEBALL = (67, 68, 69, 70, 71, 72, 73, 74)

# Face Mesh structures (mediapipe.solutions.face_mesh_connections, split into rows) and the
# CANDIDE-3 vertices of the same structure (by what the animation units move: FAP 4-13 and
# 51-60 name the lip vertices, AUV6/AUV7 and FAP 19-22 the lid margins, FAP 23-30 the
# eyeballs, FAP 31-38 the brows, FAP 3/14/15 the jaw). "Right" is the subject's right (x < 0).
REGIONS: dict[str, tuple[tuple[int, ...], tuple[int, ...], bool]] = {
    # name: (Face Mesh points, CANDIDE-3 vertices, contour)
    "outer upper lip": ((61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291), (64, 80, 66, 7, 33, 79, 31), False),
    "outer lower lip": ((146, 91, 181, 84, 17, 314, 405, 321, 375), (86, 8, 85), False),
    "inner upper lip": ((78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308), (89, 82, 87, 81, 88), False),
    "inner lower lip": ((95, 88, 178, 87, 14, 317, 402, 318, 324), (84, 40, 83), False),
    "right eye": ((33, 246, 161, 160, 159, 158, 157, 173, 133, 155, 154, 153, 145, 144, 163, 7),
                  (53, 98, 54, 106, 56, 108, 55, 100), False),
    "left eye": ((263, 466, 388, 387, 386, 385, 384, 398, 362, 382, 381, 380, 374, 373, 390, 249),
                 (20, 97, 21, 105, 23, 107, 22, 99), False),
    "right brow": ((70, 63, 105, 66, 107, 46, 53, 52, 65, 55), (48, 49, 50, 51), False),
    "left brow": ((300, 293, 334, 296, 336, 276, 283, 282, 295, 285), (15, 16, 17, 18), False),
    "jaw outline": ((162, 127, 234, 93, 132, 58, 172, 136, 150, 149, 176, 148, 152, 377, 400, 378, 379, 365,
                     397, 288, 361, 323, 454, 356, 389),
                    (62, 61, 63, 65, 10, 32, 30, 28, 29), True),
}


def read_obj(path: Path) -> np.ndarray:
    """The ``v x y z`` rows of an OBJ file, shape (N, 3)."""
    return np.array([[float(x) for x in line.split()[1:4]] for line in path.read_text().splitlines()
                     if line.startswith("v ")])


def align(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """``points`` mapped onto CANDIDE-3 by a similarity on :data:`ANCHORS` (Umeyama 1991, Eq. 40-42)
    followed by a per-axis scale and shift fitted to the same anchors by least squares."""
    src = points[[p for p, _ in ANCHORS]]
    dst = vertices[[v for _, v in ANCHORS]]
    ms, md = src.mean(0), dst.mean(0)
    u, s, vt = np.linalg.svd((dst - md).T @ (src - ms))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(s) @ d) / ((src - ms) ** 2).sum()
    moved = (points - ms) @ rot.T * scale + md
    a = moved[[p for p, _ in ANCHORS]]
    for axis in range(3):  # x = k a + c per axis
        k, c = np.polyfit(a[:, axis], dst[:, axis], 1)
        moved[:, axis] = k * moved[:, axis] + c
    return moved


def pair(points: np.ndarray, vertices: np.ndarray, used: np.ndarray,
         iod: float) -> list[tuple[int, int, bool, str, float]]:
    """(point, vertex, contour, region, distance in inter-ocular distances), sorted by point."""
    fixed = dict((v, p) for p, v in ANCHORS)
    pairs: list[tuple[int, int, bool, str, float]] = []
    taken_p: set[int] = set()
    taken_v: set[int] = set()
    regions = dict(REGIONS)
    region_points = {p for pts, _, _ in regions.values() for p in pts}
    region_vertices = {v for _, vs, _ in regions.values() for v in vs} | set(EYEBALL)
    rest_v = tuple(int(v) for v in used if v not in region_vertices)
    rest_p = tuple(p for p in range(468) if p not in region_points)  # no iris point
    regions["other"] = (rest_p, rest_v, False)
    for p, v in IRIS_PAIRS:
        pairs.append((p, v, False, "iris", float(np.linalg.norm(points[p] - vertices[v]) / iod)))
        taken_p.add(p)
        taken_v.add(v)
    for name, (pts, verts, contour) in regions.items():
        for v in verts:
            if v in fixed:
                p = fixed[v]
                dims = slice(0, 2) if contour else slice(0, 3)
                d = float(np.linalg.norm(points[p, dims] - vertices[v, dims]) / iod)
                pairs.append((p, v, contour, "anchor", d))
                taken_p.add(p)
                taken_v.add(v)
        pts_l = [p for p in pts if p not in taken_p]
        verts_l = [v for v in verts if v not in taken_v]
        # the outline is where the face's silhouette is in a frontal view: matched in (x, y)
        dims = slice(0, 2) if contour else slice(0, 3)
        cost = np.linalg.norm(vertices[verts_l][:, None, dims] - points[pts_l][None, :, dims], axis=2) / iod
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols, strict=True):
            if cost[r, c] <= (MAX_CONTOUR_DISTANCE if contour else MAX_DISTANCE):
                pairs.append((pts_l[c], verts_l[r], contour, name, float(cost[r, c])))
                taken_p.add(pts_l[c])
                taken_v.add(verts_l[r])
    return sorted(pairs)


def figure(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, pairs, path: Path) -> None:
    """Front view of both meshes overlaid, each pair joined by a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 9.5), dpi=110)
    ax.scatter(points[:468, 0], points[:468, 1], s=3, c="#9aa", label="Face Mesh (468 + 10 iris points)")
    ax.scatter(points[468:, 0], points[468:, 1], s=6, c="#39c")
    for t in triangles:
        tri = vertices[np.r_[t, t[0]]]
        ax.plot(tri[:, 0], tri[:, 1], lw=0.4, c="#d77")
    for p, v, contour, _, _ in pairs:
        ax.plot([points[p, 0], vertices[v, 0]], [points[p, 1], vertices[v, 1]], lw=1.2,
                c="#c60" if contour else "#060")
    ax.plot([], [], c="#d77", lw=0.8, label="CANDIDE-3 mesh")
    ax.plot([], [], c="#060", lw=1.2, label="pair (Face Mesh point - vertex)")
    ax.plot([], [], c="#c60", lw=1.2, label="contour pair (jaw outline)")
    ax.set_aspect("equal")
    ax.set_title(f"MediaPipe canonical face aligned to CANDIDE-3: {len(pairs)} pairs (mediapipe478)")
    ax.legend(loc="lower left", fontsize=8)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="store_true", help="print the table for fit/schemes.py")
    ap.add_argument("--markdown", action="store_true", help="print the table for docs/landmarks.md")
    ap.add_argument("--figure", type=Path, help="write the overlay picture (PNG)")
    args = ap.parse_args()
    model = load_model()
    vertices = np.asarray(model.vertices, dtype=float)
    iod = float(np.linalg.norm(vertices[53] - vertices[20]))
    points = align(read_obj(SHARED / "face_model_with_iris.obj"), vertices)
    pairs = pair(points, vertices, np.asarray(model.used_vertices), iod)
    print(f"{len(pairs)} pairs ({sum(p >= 468 for p, *_ in pairs)} iris, {sum(c for _, _, c, _, _ in pairs)} "
          f"contour); distance median {np.median([d for *_, d in pairs]):.3f}, max {max(d for *_, d in pairs):.3f} "
          f"inter-ocular distances; unpaired vertices: "
          f"{sorted(set(map(int, model.used_vertices)) - {v for _, v, *_ in pairs})}")
    if args.python:
        print("_MEDIAPIPE_PAIRS: tuple[tuple[int, int], ...] = (")
        line = "   "
        for p, v, *_ in pairs:
            item = f" ({p}, {v}),"
            if len(line) + len(item) > 100:
                print(line)
                line = "   "
            line += item
        print(line)
        print(")")
        print("_MEDIAPIPE_CONTOUR = (" + ", ".join(str(p) for p, _, c, _, _ in pairs if c) + ")")
    if args.markdown:
        print("| Face Mesh point | vertex | region (why) | d |")
        print("| --- | --- | --- | --- |")
        for p, v, contour, region, d in pairs:
            print(f"| {p} | {v} | {region}{' (contour)' if contour else ''} | {d:.3f} |")
    if args.figure:
        figure(points, vertices, np.asarray(model.triangles), pairs, args.figure)


if __name__ == "__main__":
    main()
