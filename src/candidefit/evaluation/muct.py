"""The summary of ``candidefit evaluate muct`` (:func:`summarise_muct`): the paper's
protocol beside the paper, every face, every camera, distributions, consistency and the targets."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np

from candidefit.errors import InputError
from candidefit.evaluation.consistency import (
    FitParams,
    identity_consistency,
    mirror_consistency,
    mirror_unit_pairs,
    rig_consistency,
)
from candidefit.evaluation.muct_data import MUCT_CAMERAS, PAPER_PROTOCOL_FACES, MuctName, parse_muct_name
from candidefit.evaluation.protocol import _pct_lower, estimable_counts, stat
from candidefit.evaluation.synthetic import max_displacement

__all__ = ["PAPER_MUCT", "TARGETS", "summarise_muct", "muct_targets", "variant_stats", "fit_params"]

#: The paper's MUCT figures (Grasshof et al. 2015, Sec. 4): 104 frontal faces, 49 points.
PAPER_MUCT: dict[str, Any] = {"faces": 104, "points": 49, "estimable_animation_units": 38, "animation_units": 65,
                              "estimable_shape_units": 12, "shape_units": 14,
                              "mse_px2": {"A6-WP": 98.95, "DLT-S-lambda": 9.42},
                              "e_flip_mean": {"A6-WP": 19.68, "DLT-S-lambda": 1.05}}
#: The issue's targets for the default estimator on MUCT.
TARGETS = {"fold_free_all": 0.995, "fold_free_camera": 0.995, "fold_free_frontal": 1.0, "mse_frontal_vs_dlt": 2.0,
           "mse_below_a6_wp_faces": 0.95, "mirror_yaw_deg_median": 1.0, "seconds_5000_faces_9_variants_jobs2": 300.0}
DEFAULT_VARIANT = "DLT-S-lambda"
WORST_FACES = 5
_P90 = partial(np.percentile, q=90)


def _mode(values) -> int | None:
    """The most frequent of the values given (the least of those tied)."""
    vals = [v for v in values if v is not None]
    return int(min(statistics.multimode(vals))) if vals else None


def variant_stats(recs: Sequence) -> dict:
    """MSE and ``e_flip`` of one variant's records: mean, median, 90th percentile, the fraction
    of faces folded, the worst faces by name, the estimated units (the most frequent count: a
    face with unavailable points can estimate fewer)."""
    ok = [r for r in recs if r.ok]
    mse = np.array([r.mse_px2 for r in ok], float)
    flips = np.array([r.e_flip for r in ok], float)
    worst = sorted(ok, key=lambda r: (-r.mse_px2, r.face_name))[:WORST_FACES]
    most_folded = sorted((r for r in ok if r.e_flip > 0), key=lambda r: (-r.e_flip, -r.mse_px2, r.face_name))
    return {"faces": len(recs), "failed": len(recs) - len(ok), "errors": sorted({r.error for r in recs if not r.ok}),
            "mse_px2": stat(np.mean, mse), "mse_px2_median": stat(np.median, mse), "mse_px2_p90": stat(_P90, mse),
            "e_flip_mean": stat(np.mean, flips), "e_flip_median": stat(np.median, flips),
            "e_flip_p90": stat(_P90, flips), "e_flip_max": int(flips.max()) if flips.size else None,
            "e_flip_trial_fraction": stat(np.mean, flips > 0), "fold_free_fraction": stat(np.mean, flips == 0),
            "worst_mse_faces": [{"name": r.face_name, "mse_px2": r.mse_px2, "e_flip": r.e_flip} for r in worst],
            "most_folded_faces": [{"name": r.face_name, "e_flip": r.e_flip, "mse_px2": r.mse_px2}
                                  for r in most_folded[:WORST_FACES]],
            "estimated_animation_units": _mode([r.estimated_animation_units for r in ok]),
            "estimated_shape_units": _mode([r.estimated_shape_units for r in ok]),
            "no_pose": int(sum(r.yaw is not None and not np.isfinite(r.yaw) for r in ok)),
            "time_ms_median": stat(np.median, [r.time_ms for r in ok]),
            "converged_fraction": stat(np.mean, [bool(r.converged) for r in ok])}


def _parts(face_name: str) -> MuctName:
    """The parts of a record's MUCT face name (the reader accepts no other names)."""
    info = parse_muct_name(face_name)
    if info is None:
        raise InputError(f"records: {face_name!r} is not a MUCT face name (iSSSLC-GX)", param="records")
    return info


def fit_params(records: Sequence) -> list[FitParams]:
    """The consistency rows of the successful records (names parsed)."""
    return [FitParams(r.variant, n.subject, n.session, n.camera, n.mirrored, float(r.yaw), float(r.pitch),
                      float(r.roll), r.shape, r.animation, n.mark)
            for r in records if r.ok and r.shape is not None for n in [_parts(r.face_name)]]


def _block(records, variants) -> dict:
    return {"faces": len({r.face for r in records}),
            "variants": {v: variant_stats([r for r in records if r.variant == v]) for v in variants}}


def _paper_protocol(records, variants, protocol: set[str], estimable: dict) -> dict:
    """The 104-face table: ours (mean MSE, mean e_flip, AU/SU per variant) beside the paper's."""
    recs = [r for r in records if r.face_name in protocol]
    block = _block(recs, variants)
    keys = ("mse_px2", "mse_px2_median", "e_flip_mean", "e_flip_trial_fraction", "estimated_animation_units",
            "estimated_shape_units", "failed")
    table = {v: {**{k: s[k] for k in keys}, "paper_mse_px2": PAPER_MUCT["mse_px2"].get(v),
                 "paper_e_flip_mean": PAPER_MUCT["e_flip_mean"].get(v)} for v, s in block["variants"].items()}
    out = {"faces": block["faces"], "face_names": sorted({r.face_name for r in recs}), "selection": (
        f"the first {PAPER_PROTOCOL_FACES} subjects by number with a camera-a, not mirrored face with all "
        "68 points available; of each, the face of its first session letter"),
        "variants": table, "estimable": estimable, "paper": PAPER_MUCT}
    a, b = block["variants"].get("A6-WP"), block["variants"].get(DEFAULT_VARIANT)
    if a and b:
        out["reduction"] = {"mse_px2": [a["mse_px2"], b["mse_px2"]],
                            "mse_reduction_pct": _pct_lower(a["mse_px2"], b["mse_px2"]),
                            "e_flip_mean": [a["e_flip_mean"], b["e_flip_mean"]],
                            "e_flip_reduction_pct": _pct_lower(a["e_flip_mean"], b["e_flip_mean"]),
                            "paper_mse_reduction_pct": _pct_lower(98.95, 9.42),
                            "paper_e_flip_reduction_pct": _pct_lower(19.68, 1.05)}
    return out


def muct_targets(summary: dict, records) -> dict:
    """Each target of the issue for DLT-S-λ once ``wall_time_s`` is in ``summary``: the figure, the
    bound, met or not (None: not measurable here)."""
    out: dict[str, Any] = {}
    v = summary["variants"].get(DEFAULT_VARIANT)
    if v is None:
        return out

    def target(name, value, bound_key, at_most=False):
        bound = TARGETS[bound_key]
        met = None if value is None else bool(value <= bound if at_most else value >= bound)
        out[name] = {"value": value, "bound": bound, "met": met}

    target("fold_free_all", v["fold_free_fraction"], "fold_free_all")
    cams = {c: b["variants"][DEFAULT_VARIANT]["fold_free_fraction"] for c, b in summary["cameras"].items()}
    target("fold_free_every_camera", min((x for x in cams.values() if x is not None), default=None), "fold_free_camera")
    out["fold_free_every_camera"]["per_camera"] = cams
    fr = summary["frontal"]["variants"].get(DEFAULT_VARIANT, {}) if summary["frontal"]["faces"] else {}
    target("fold_free_frontal", fr.get("fold_free_fraction"), "fold_free_frontal")
    dlt = summary["frontal"]["variants"].get("DLT", {}) if summary["frontal"]["faces"] else {}
    ratio = (fr["mse_px2"] / dlt["mse_px2"]) if fr.get("mse_px2") and dlt.get("mse_px2") else None
    target("mse_frontal_vs_dlt", ratio, "mse_frontal_vs_dlt", at_most=True)
    a, b = ({r.face_name: r.mse_px2 for r in records if r.variant == v and r.ok} for v in ("A6-WP", DEFAULT_VARIANT))
    frac = stat(np.mean, [b[n] < a[n] for n in b if n in a])
    target("mse_below_a6_wp_faces", frac, "mse_below_a6_wp_faces")
    icc = {k: summary["variants"].get(k, {}).get("identity_icc") for k in (DEFAULT_VARIANT, "A6-WP", "DLT")}
    known = all(x is not None for x in icc.values())
    out["identity_icc_above_a6_wp_and_dlt"] = {"value": icc, "bound": "greater than A6-WP and DLT", "met": bool(
        icc[DEFAULT_VARIANT] > icc["A6-WP"] and icc[DEFAULT_VARIANT] > icc["DLT"]) if known else None}
    target("mirror_yaw_deg_median", v.get("mirror_yaw_deg_median"), "mirror_yaw_deg_median", at_most=True)
    full = summary["faces"] >= 5000 and len(summary["variants"]) >= 9 and summary["jobs"] == 2
    t = summary.get("wall_time_s")
    out["time_5000_faces_9_variants_jobs2"] = {
        "value": t, "bound": TARGETS["seconds_5000_faces_9_variants_jobs2"],
        "met": None if not full or t is None else bool(t < TARGETS["seconds_5000_faces_9_variants_jobs2"])}
    return out


def summarise_muct(records: Sequence, config, model, info: dict) -> dict:
    """The JSON object of ``candidefit evaluate muct`` from the ``records`` (with pose and parameters)
    and the data's ``info`` (``path``, ``skipped``, ``protocol``: the paper-protocol faces, ``rows``)."""
    variants = list(config.variants)
    block = _block(records, variants)
    names = {r.face_name: _parts(r.face_name) for r in records}
    frontal_names = {n for n, i in names.items() if i.camera == "a" and not i.mirrored}
    cameras = {c: _block(recs, variants) for c in MUCT_CAMERAS
               if (recs := [r for r in records if names[r.face_name].camera == c])}
    mirror = mirror_unit_pairs(model)
    d_s = max_displacement(model.S, model.n_vertices)
    d_a = max_displacement(model.A, model.n_vertices)
    params = fit_params(records)
    consistency = {}
    for v in variants:
        rows = [p for p in params if p.variant == v]
        ident = identity_consistency(rows, model.shape_unit_names, mirror)
        rig = rig_consistency(rows)
        mir = mirror_consistency(rows, mirror, d_s, d_a)
        consistency[v] = {"identity": ident, "rig": rig, "mirror": mir}
        block["variants"][v].update(
            identity_icc=ident["icc_mean"], identity_within_over_between=ident["within_over_between_median"],
            rig_yaw_sd_deg=rig["yaw_sd_deg"], rig_pitch_sd_deg=rig["pitch_sd_deg"],
            **{f"mirror_{k}": mir[k] for k in ("yaw_deg_median", "roll_deg_median", "pitch_deg_median",
                                                "shape_rms_median")})
    estimable = estimable_counts(model, schemes=("muct68",), lambda_c=config.lambda_c)["muct68"]
    frontal = _block([r for r in records if r.face_name in frontal_names], variants)
    return {"data": "muct", "muct": info["path"], "subset": config.subset, "landmarks": "muct68",
            "lambda_t": config.lambda_t, "lambda_c": config.lambda_c, "jobs": config.jobs,
            "config": config.to_dict(), "faces": block["faces"], "rows": info["rows"],
            "skipped": len(info["skipped"]), "skipped_rows": list(info["skipped"]), "fits": len(records),
            "failed": int(sum(not r.ok for r in records)), "variants": block["variants"],
            "paper_protocol": _paper_protocol(records, variants, set(info["protocol"]), estimable),
            "frontal": frontal, "cameras": cameras, "consistency": consistency, "mirror_units": mirror.to_dict(),
            "estimable": {"muct68": estimable}}
