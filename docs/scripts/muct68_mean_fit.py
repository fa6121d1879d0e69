"""Draw ``docs/images/muct68_mean_fit.png``: the mean of the 500 frontal MUCT faces and the
CANDIDE-3 mesh fitted to it with the ``muct68`` table (docs/landmarks.md, "The muct68 table").

The frontal faces (camera ``a``, not mirrored: ``select_faces(..., "frontal")``) of
``../shared/muct/muct68.csv`` are similarity-aligned (Umeyama, on each face's available points)
to their plain mean, twice (generalised Procrustes), and averaged point by point. DLT-S-λ (the
default options) is fitted to that mean face with the ``muct68`` scheme. Drawn in the image's
pixels (y down): the fitted mesh (grey), the mean MUCT points (blue, MUCT index), each pair's
fitted model point (red, with its vertex number; ``a/b`` for a point between the vertices
``a`` and ``b``, at ``(1 − t)·v_a + t·v_b``), and each point joined to its model point (green).

    .venv/bin/python docs/scripts/muct68_mean_fit.py [--muct FILE] [--out docs/images/muct68_mean_fit.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from candidefit import load_model
from candidefit.evaluation.muct_data import MUCT_IMAGE_SIZE, default_muct_path, read_muct, select_faces
from candidefit.fit.fitter import Fitter
from candidefit.fit.schemes import muct68
from candidefit.geometry.alignment import similarity_align
from candidefit.photo.imaging import mesh_edges

ROOT = Path(__file__).resolve().parents[2]


def mean_frontal_face(muct: Path) -> tuple[np.ndarray, int]:
    """The similarity-aligned mean (68, 2) of the frontal MUCT faces, and how many there are."""
    faces = select_faces(read_muct(muct).faces, "frontal")
    stack = np.stack([f.landmarks for f in faces])  # (F, 68, 2), NaN where unavailable
    ref = np.nanmean(stack, axis=0)
    for _ in range(2):  # align every face to the current mean, then average again
        aligned = np.full_like(stack, np.nan)
        for k, f in enumerate(stack):
            ok = np.isfinite(f).all(axis=1) & np.isfinite(ref).all(axis=1)
            pad = np.zeros((int(ok.sum()), 1))
            aligned[k, ok] = similarity_align(np.hstack([f[ok], pad]), np.hstack([ref[ok], pad]))[:, :2]
        ref = np.nanmean(aligned, axis=0)
    return ref, len(faces)


def draw(out: Path, muct: Path) -> Path:
    """Fit the mean frontal face and write the picture to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model, scheme = load_model(), muct68()
    mean, n = mean_frontal_face(muct)
    result = Fitter(model, scheme).fit(mean, image_size=MUCT_IMAGE_SIZE)
    v2d = result.camera.project(result.mesh.v_hat)
    pairs = result.camera.project(scheme.pair_points(result.mesh.v_hat))  # (P, 2), in scheme order

    fig, ax = plt.subplots(figsize=(6.5, 9.4))
    for a, b in mesh_edges(model.triangles):
        ax.plot(*v2d[[a, b]].T, color="0.75", lw=0.6, zorder=1)
    for (p, v, v_b, t), xy in zip(zip(scheme.point_indices, scheme.vertex_indices, scheme.edge_vertices,
                                      scheme.edge_t, strict=True), pairs, strict=True):
        ax.plot(*np.stack([mean[p], xy]).T, color="green", lw=1.2, zorder=2)
        ax.plot(*xy, "o", color="red", ms=3, zorder=3)
        ax.annotate(f"{v}/{v_b}" if t else f"{v}", xy, xytext=(-3, -9), textcoords="offset points",
                    fontsize=6, color="red")
    ok = np.isfinite(mean).all(axis=1)
    ax.plot(*mean[ok].T, "o", color="blue", ms=3, zorder=4)
    for p in np.flatnonzero(ok):
        ax.annotate(str(p), mean[p], xytext=(3, 3), textcoords="offset points", fontsize=7, color="blue")
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_title(f"muct68: mean of the {n} frontal MUCT faces (blue, MUCT index) and the fitted CANDIDE-3\n"
                 f"({result.method}; grey mesh; red: model points with vertex numbers, a/b between two;\n"
                 "green: point to its model point)", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--muct", type=Path, default=None, help="MUCT landmark table (default ../shared/muct/muct68.csv)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images" / "muct68_mean_fit.png")
    args = ap.parse_args()
    print(draw(args.out, args.muct or default_muct_path()))


if __name__ == "__main__":
    main()
