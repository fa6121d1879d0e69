"""Can one standard-error formula cover the head angles of both AFLW2000-3D landmark sets?
(issue 21, item 3: the truth within ±1.96 SE for 90-98% of the faces.)

    .venv/bin/python docs/scripts/pose_se_frontier.py [--aflw ../shared/aflw2000] [--faces N]

Fits DLT-S-lambda (the default) to the protocol faces of both sets, splits each head-pose standard
error into its terms (the normal equations ``σ_NE``, the depth derivative ``∂θ/∂k``; see
:func:`candidefit.geometry.head_pose.head_pose`), prints the coverage of today's constants,
the residuals that set ``σ_NE`` per set (their size and roughness), and the constants ``(factor,
floor, depth SD)`` of a grid whose worst miss of the 90-98% band over the six coverages (2 sets x 3
angles) is smallest; then the same with a jackknife term added (the read-off repeated without each of the eight
non-contour feature groups, :data:`GROUPS`): ``(factor, jackknife factor, floor, depth SD)``; then per
angle, constants of its own.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from candidefit.evaluation.aflw import _head_angles_of
from candidefit.evaluation.aflw_data import (
    aflw_angles,
    aflw_pose_of_result,
    angle_error_deg,
    default_aflw_dir,
    protocol_faces,
    read_aflw,
)
from candidefit.fit.camera_step import R_HEAD, SE_DEPTH_SD, SE_FLOOR_DEG, SE_INFLATION
from candidefit.fit.fitter import Fitters
from candidefit.geometry.head_pose import head_pose
from candidefit.model.lookup import load_model

BAND = (90.0, 98.0)
#: The iBUG-68 point chains (jaw, brows, nose bridge and base, eyes and mouth closed) whose
#: neighbours' residual difference measures how rough (point by point independent) a residual is.
CHAINS = [range(0, 17), range(17, 22), range(22, 27), range(27, 31), range(31, 36), [*range(36, 42), 36],
          [*range(42, 48), 42], [*range(48, 60), 48], [*range(60, 68), 60]]
#: The non-contour iBUG-68 feature groups the jackknife leaves out one at a time: the brows, the
#: nose bridge and base, the eyes, the outer and inner lips.
GROUPS = [range(17, 22), range(22, 27), range(27, 31), range(31, 36), range(36, 42), range(42, 48),
          range(48, 60), range(60, 68)]


def roughness(residual: np.ndarray, points) -> float:
    """RMS of the difference of neighbouring points' residuals along :data:`CHAINS` (pixels)."""
    at = {int(p): i for i, p in enumerate(points)}
    pairs = [(at[a], at[b]) for ch in CHAINS for a, b in zip(list(ch)[:-1], list(ch)[1:], strict=True)
             if a in at and b in at]
    d = residual[[i for i, _ in pairs]] - residual[[j for _, j in pairs]]
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def jackknife(X: np.ndarray, x: np.ndarray, points: np.ndarray, f: float, pp) -> np.ndarray:
    """The jackknife standard error (degrees) of the read-off's angles over :data:`GROUPS`."""
    angles = np.array([head_pose(X[m], x[m], f, pp, frame=R_HEAD).angles
                       for g in GROUPS if (m := ~np.isin(points, list(g))).sum() >= 4])
    n = len(angles)
    return np.sqrt((n - 1) / n * np.sum((angles - angles.mean(axis=0)) ** 2, axis=0))


def face_terms(fitters: Fitters, face) -> list[tuple]:
    """Per landmark set: ``(set, |error|°, σ_NE°, |∂θ/∂k|°, fit RMSE px, read-off RMSE px, the fit
    residual's :func:`roughness` px, the :func:`jackknife` SE°)``."""
    out = []
    w, h = face.image_size
    f, pp = float(max(w, h)), ((w - 1) / 2.0, (h - 1) / 2.0)  # what the fit's head pose uses
    truth = _head_angles_of(face.pose.yaw, face.pose.pitch, face.pose.roll)
    for name, lm in face.landmarks.items():
        res = fitters.fit_landmarks(lm, "ibug68", image_size=face.image_size, method="DLT-S-lambda")
        X, x = res.mesh.rigid_points, res.mesh.landmarks
        keep = np.all(np.isfinite(X), axis=1)
        X, x, points = X[keep], x[keep], np.asarray(fitters.get().scheme.point_indices)[keep]
        ne = head_pose(X, x, f, pp, frame=R_HEAD).standard_errors
        dk = head_pose(X, x, f, pp, frame=R_HEAD, se_factor=0.0, depth_sd=1.0).standard_errors
        pose = head_pose(X, x, f, pp)
        cam = pose.camera  # the scaled-orthographic read-off lifted to depth f / s: x = s·R[:2]·X + t
        s = f / cam.t[2]
        fitted = s * (X @ cam.R[:2].T) + s * cam.t[:2] + np.asarray(pp)
        rig = float(np.sqrt(np.mean(np.sum((x - fitted) ** 2, axis=1))))
        err = angle_error_deg(_head_angles_of(*aflw_angles(aflw_pose_of_result(res))), truth)
        rough = roughness(res.mesh.landmarks - res.mesh.projected_landmarks, fitters.get().scheme.point_indices)
        out.append((name, np.abs(err), ne, dk, res.diagnostics.reprojection_rmse_px, rig, rough,
                    jackknife(X, x, points, f, pp)))
    return out


def coverage(err, ne, dk, jk, factor, floor, depth, jk_factor=0.0) -> np.ndarray:
    """Per angle, % of faces with ``|error| ≤ 1.96 SE`` for
    ``SE² = (factor·σ_NE)² + floor² + (depth·∂θ/∂k)² + (jk_factor·jackknife)²``."""
    se = np.sqrt((factor * ne) ** 2 + floor**2 + (depth * dk) ** 2 + (jk_factor * jk) ** 2)
    return 100.0 * np.mean(err <= 1.96 * se, axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aflw", type=Path, default=None)
    ap.add_argument("--faces", type=int, default=None)
    args = ap.parse_args()
    data = read_aflw(args.aflw or default_aflw_dir(), ("pt3d68", "reannotated"), print)
    fitters = Fitters(load_model())
    rows = [r for face in protocol_faces(data.faces, args.faces) for r in face_terms(fitters, face)]
    sets = {}
    for name in ("pt3d68", "reannotated"):
        rs = [r for r in rows if r[0] == name]
        sets[name] = tuple(np.array([r[i] for r in rs]) for i in range(1, 8))
        err, ne, dk, fit, rig, rough, jk = sets[name]
        print(f"{name}: {len(rs)} faces; median |error| {np.median(err, 0).round(2)}°, "
              f"σ_NE {np.median(ne, 0).round(2)}°; "
              f"median RMSE of the fit {np.median(fit):.2f} px, of the read-off {np.median(rig):.2f} px, "
              f"roughness of the fit's residual {np.median(rough):.2f} px, jackknife SE {np.median(jk, 0).round(2)}°")
        print(f"  Spearman ρ of |error| with σ_NE {_spearman(err, ne)}, with the jackknife SE {_spearman(err, jk)}")
        now = np.array(SE_INFLATION), np.array(SE_FLOOR_DEG), np.array(SE_DEPTH_SD)
        se_now = np.sqrt((now[0] * ne) ** 2 + now[1] ** 2 + (now[2] * dk) ** 2)
        print(f"  coverage now (per yaw, pitch, roll: ×{SE_INFLATION}, floor {SE_FLOOR_DEG}°, depth "
              f"{SE_DEPTH_SD}): {coverage(err, ne, dk, jk, *now).round(1)} %, "
              f"Spearman ρ of |error| with the SE {_spearman(err, se_now)}")
    grid = itertools.product(np.arange(0.5, 3.01, 0.1), np.arange(0.0, 3.01, 0.25), np.arange(0.0, 0.301, 0.025))
    _best(sets, [(*c, 0.0) for c in grid], "")
    grid = itertools.product(np.arange(0.0, 3.01, 0.25), np.arange(0.0, 3.01, 0.5), np.arange(0.0, 0.301, 0.05),
                             np.arange(0.0, 4.01, 0.25))
    _best(sets, list(grid), " with the jackknife")
    _best_per_angle(sets)


def _spearman(a: np.ndarray, b: np.ndarray) -> list[float]:
    return [round(float(spearmanr(a[:, i], b[:, i])[0]), 2) for i in range(3)]


def _best_per_angle(sets: dict) -> None:
    """Print, per angle, the ``(factor, floor, depth SD)`` of its own whose worse miss of :data:`BAND`
    over the two sets is smallest (the constants need not be shared between the angles)."""
    grid = list(itertools.product(np.arange(0.0, 4.01, 0.1), np.arange(0.0, 4.01, 0.25), np.arange(0.0, 0.401, 0.025)))
    for k, angle in enumerate(("yaw", "pitch", "roll")):
        scored = []
        for factor, floor, depth in grid:
            cov = np.array([coverage(*(t[:, k:k + 1] for t in sets[n][:3]), sets[n][6][:, k:k + 1], factor, floor,
                                     depth)[0] for n in sets])
            miss = max(float(np.max(cov - BAND[1])), float(np.max(BAND[0] - cov)))
            scored.append((miss, (factor, floor, depth), cov))
        miss, (factor, floor, depth), cov = min(scored, key=lambda t: t[0])
        print(f"{angle} alone: ×{factor:.1f}, floor {floor:.2f}°, depth {depth:.3f}: coverage pt3d68 {cov[0]:.1f}, "
              f"re-annotated {cov[1]:.1f} %; worst miss {miss:+.1f} points (< 0: inside the band)")


def _best(sets: dict, grid: list, what: str) -> None:
    """Print the grid point whose worst miss of :data:`BAND` over the six coverages is smallest."""
    scored = []
    for c in grid:
        cov = np.concatenate([coverage(*sets[n][:3], sets[n][6], *c) for n in sets])
        scored.append((max(float(np.max(cov - BAND[1])), float(np.max(BAND[0] - cov))), c, cov))
    miss, (factor, floor, depth, jk), cov = min(scored, key=lambda t: t[0])
    print(f"best grid point{what}: ×{factor:.2f}, floor {floor:.2f}°, depth {depth:.3f}, jackknife ×{jk:.2f}: "
          f"coverage pt3d68 {cov[:3].round(1)}, re-annotated {cov[3:].round(1)} %; "
          f"worst miss of {BAND} {miss:.1f} points")


if __name__ == "__main__":
    main()
