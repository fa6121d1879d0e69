"""Tables, the Markdown report and the plots of ``candidefit evaluate aflw2000``
(:func:`write_aflw_report`; through :mod:`candidefit.evaluation.report`'s helpers)."""

from __future__ import annotations

from dataclasses import fields
from functools import partial
from pathlib import Path

import numpy as np

from candidefit.evaluation.aflw import PoseRecord
from candidefit.evaluation.aflw_data import angle_error_deg
from candidefit.evaluation.report import (
    _cells,
    _fmt,
    _images,
    _pct,
    _plt,
    _save,
    _section,
    _title,
    commit_run,
    table_csv,
)
from candidefit.util.words import counted

__all__ = ["aflw_tables", "photo_table", "photo_title", "uncertainty_table", "aflw_markdown_report",
           "plot_aflw_geodesic", "plot_aflw_bins", "plot_aflw_pitch", "write_aflw_report"]

#: The methods of the headline table and the pitch-error plot.
KEY_METHODS = ("DLT-S-lambda", "A6-WP", "eos", "solvepnp")


def _entries(block: dict) -> dict:
    """Every method of a landmark set's block, variants then baselines, by name."""
    return {**block["methods"], **block["baselines"]}


def _row(name: str, m: dict, bins) -> list[str]:
    return ([name, *_cells(m, ("yaw_mae_deg", "pitch_mae_deg", "roll_mae_deg", "mae_deg", "geodesic_median_deg",
                               "geodesic_p95_deg", "over_10deg_fraction", "pitch_bias_frontal_deg"))]
            + [_fmt(m["bins"][b]["mae_deg"]) for b in bins]
            + [_fmt(m["ms_per_face"]), f"{m['no_pose']}/{m['faces']}"])


def aflw_tables(summary: dict) -> dict[str, tuple[list[str], list[list[str]]]]:
    """One table per landmark set (every method and baseline), by title."""
    bins = summary["yaw_bins"]
    headers = (["method", "yaw MAE°", "pitch MAE°", "roll MAE°", "mean MAE°", "geodesic median°", "p95°",
                "> 10°", "pitch bias° |yaw|<30"] + [f"MAE° |yaw| {b}" for b in bins] + ["CPU ms/face", "no pose"])
    out = {}
    for s, block in summary["sets"].items():
        faces = [m["bins"][b]["faces"] for m in list(_entries(block).values())[:1] for b in bins]
        title = (f"AFLW2000-3D, landmarks {s}: {counted(summary['faces'], 'face')}"
                 + (f" (|yaw| bins {', '.join(f'{b}: {n}' for b, n in zip(bins, faces, strict=True))})" if faces
                    else ""))
        out[title] = (headers, [_row(name, m, bins) for name, m in _entries(block).items()])
    return out


def before_table(summary: dict) -> tuple[list[str], list[list[str]]]:
    """The headline: mean MAE, geodesic median and > 10° per landmark set of :data:`KEY_METHODS`."""
    sets = list(summary["sets"])
    headers = ["method"] + [f"{h} ({s})" for s in sets for h in ("mean MAE°", "geodesic median°", "> 10°",
                                                                   "pitch bias°")] + ["CPU ms/face"]
    keys = ("mae_deg", "geodesic_median_deg", "over_10deg_fraction", "pitch_bias_frontal_deg")
    found = {n: [m for s in sets if (m := _entries(summary["sets"][s]).get(n)) is not None] for n in KEY_METHODS}
    return headers, [[name, *(x for m in ms for x in _cells(m, keys)), _fmt(ms[0]["ms_per_face"])]
                     for name, ms in found.items() if len(ms) == len(sets)]  # a method of every set


def uncertainty_table(summary: dict) -> tuple[list[str], list[list[str]]]:
    """Per candidefit method and landmark set: ``se_coverage`` (yaw / pitch / roll) and ``warned``."""
    headers = ["method", "landmarks", "truth within ±1.96 SE (yaw / pitch / roll)",
               "warned, off by > 10°", "warned, others"]
    return headers, [[name, s, " / ".join(_pct(m["se_coverage"][a]) for a in ("yaw", "pitch", "roll")),
                      "{over_10deg}/{over_10deg_faces}".format(**m["warned"]),
                      "{good}/{good_faces}".format(**m["warned"])]
                     for s, block in summary["sets"].items() for name, m in block["methods"].items()
                     if "se_coverage" in m]


def photo_title(photos: dict) -> str:
    """The photo path's heading, what it ran: ``The photo path (DLT-S-λ): 3 of the 9 images, through dlib
    and mediapipe`` (all of them: ``9 images``)."""
    n, found = photos["images"], photos.get("images_in_folder", photos["images"])
    count = f"{n} of the {found} images" if n < found else counted(n, "image")
    return f"The photo path (DLT-S-λ): {count}, through {' and '.join(photos['detectors']) or 'no detector'}"


def photo_table(photos: dict) -> tuple[list[str], list[list[str]]]:
    """The photo path's table: per image and detector the angles (the ``.mat``'s) and the error."""
    rows = [[r["image"], r["detector"]] + [f"{_fmt(r.get(a))} ({_fmt(r[f'{a}_gt'])})" for a in ("yaw", "pitch", "roll")]
            + [_fmt(r.get("geodesic_deg")) if "error" not in r else r["error"]] for r in photos["rows"]]
    return ["image", "detector", "yaw° (.mat)", "pitch° (.mat)", "roll° (.mat)", "geodesic error°"], rows


def _set_panels(summary: dict, **kw):
    """A figure of one panel per landmark set: ``(figure, [(axes, set name)])``."""
    sets = list(summary["sets"])
    fig, axes = _plt().subplots(1, len(sets), figsize=(7 * len(sets), 4.4), squeeze=False, **kw)
    for ax in axes[0]:
        ax.grid(alpha=0.3)
    return fig, list(zip(axes[0], sets, strict=True))


def plot_aflw_geodesic(records, summary: dict, path: Path) -> Path:
    """Box plots (whiskers 5-95 %) of the geodesic error per method, one panel per landmark set."""
    names = list(_entries(next(iter(summary["sets"].values()))))
    fig, panels = _set_panels(summary)
    for ax, s in panels:
        data = [[r.geodesic_deg for r in records if r.landmarks == s and r.method == n and r.ok] or [np.nan]
                for n in names]
        ax.boxplot(data, tick_labels=names, showmeans=True, whis=(5, 95), flierprops={"markersize": 2})
        ax.set_yscale("log")
        ax.set_title(f"geodesic error (°), landmarks {s}")
        ax.tick_params(axis="x", rotation=45)
    return _save(fig, path, tight=True)


def plot_aflw_bins(summary: dict, path: Path) -> Path:
    """Mean MAE of yaw, pitch and roll per |yaw| bin, one line per method, one panel per set."""
    bins = summary["yaw_bins"]
    fig, panels = _set_panels(summary, sharey=True)
    for ax, s in panels:
        for name, m in _entries(summary["sets"][s]).items():
            ys = [np.nan if m["bins"][b]["mae_deg"] is None else m["bins"][b]["mae_deg"] for b in bins]
            ax.plot(bins, ys, "o-" if name in KEY_METHODS else ".--", lw=2 if name in KEY_METHODS else 0.8,
                    label=name)
        ax.set_title(f"mean MAE (°) per |yaw| bin, landmarks {s}")
        ax.set_xlabel("|yaw| of the ground truth (°)")
    panels[-1][0].legend(fontsize=7, ncol=2)
    return _save(fig, path, tight=True)


def plot_aflw_pitch(records, summary: dict, path: Path) -> Path:
    """Signed pitch error against the true yaw of :data:`KEY_METHODS`, one panel per set."""
    fig, panels = _set_panels(summary, sharey=True)
    for ax, s in panels:
        for name in KEY_METHODS:
            recs = [r for r in records if r.landmarks == s and r.method == name and r.ok]
            err = angle_error_deg([r.pitch for r in recs], [r.pitch_gt for r in recs])
            ax.scatter([r.yaw_gt for r in recs], err, s=3, alpha=0.5, label=name)
        ax.axhline(0.0, color="grey", lw=1)
        ax.set_ylim(-45, 45)
        ax.set_title(f"pitch error (°, estimate − truth), landmarks {s}")
        ax.set_xlabel("yaw of the ground truth (°)")
    panels[-1][0].legend(fontsize=8, markerscale=3)
    return _save(fig, path, tight=True)


def _protocol_lines(summary: dict) -> list[str]:
    lines = [f"- data `{summary['aflw']}`: rows {', '.join(f'{k} {v}' for k, v in summary['rows'].items())}; "
             f"{summary['skipped']} skipped",
             f"- {counted(summary['faces'], 'face')}: `in_eval_range_99 == 1`, without the `fit_all3` rows; "
             "landmark sets "
             + ", ".join(f"`{s}`" for s in summary["landmarks"]),
             "- every variant (`FitResult.pose`, image size 450 × 450) and the baselines on the same "
             "landmarks in the same run: eos `fit_shape_and_pose` (Surrey Face Model with its 6 expression "
             "blendshapes, contour fitting, 5 iterations) and OpenCV `solvePnP` (iterative) with the Surrey Face "
             "Model mean shape's iBUG points (66: no vertex for the inner mouth corners), focal length = image "
             "width, restarted from a few yaws when the plain call puts the face behind the camera",
             "- each rotation converted to AFLW's matrix (`R_aflw = diag(1, −1, −1) · R_camera`, "
             "candidefit.evaluation.aflw_data) and compared there: angle errors of AFLW's own Euler triple "
             "(wrapped), geodesic error between the matrices",
             f"- wall time {summary.get('wall_time_s', float('nan')):.0f} s with {counted(summary['jobs'], 'job')}; "
             "CPU ms per face is the median CPU time of fit + pose (eos: its fit; solvePnP: its calls)"]
    return lines + [f"- warning: {w}" for w in summary.get("warnings") or []]


def aflw_markdown_report(summary: dict, plots: dict[str, str] | None = None, command: str | None = None) -> str:
    """The Markdown report of an AFLW run (``plots``: name -> relative PNG path)."""
    plots = plots or {}
    parts = _title("AFLW2000-3D head pose", command) + [*_protocol_lines(summary), ""]
    parts += _section("Headline", before_table(summary))
    for title, table in aflw_tables(summary).items():
        parts += _section(title, table)
    parts += ["Columns: MAE the mean absolute error of AFLW's yaw, pitch and roll (degrees), `mean MAE` their "
              "mean; geodesic the angle of the rotation between estimate and truth (median, 95th percentile); "
              "`> 10°` the fraction of faces with any of the three angles off by more than 10°; pitch bias the "
              "mean signed pitch error (estimate − truth, AFLW's sign: > 0 chin up) of the faces with |yaw| < "
              "30°; `no pose` faces without a head pose (left out of the errors).", ""]
    if (unc := uncertainty_table(summary))[1]:
        parts += _section("Standard errors and `pose_unreliable`", unc,
                          "Coverage in candidefit's head angles (its frame, which the standard errors describe); "
                          "warned: faces carrying `pose_unreliable`, among those with an angle off by > 10° and "
                          "among the others.", "")
    parts += _images(plots, {"geodesic": "geodesic error per method", "yaw_bins": "MAE per |yaw| bin",
                             "pitch_error": "pitch error against yaw"})
    if (photos := summary.get("photos")) and photos["rows"]:
        parts += _section(photo_title(photos), photo_table(photos), "; ".join(
            f"{d}: {v['posed']}/{v['images']} posed, mean MAE {_fmt(v['mae_deg'])}°, geodesic median "
            f"{_fmt(v['geodesic_median_deg'])}°" for d, v in photos["detectors"].items()), "")
    return "\n".join(parts)


def write_aflw_report(summary: dict, records, out_dir: str | Path, command: str | None = None) -> list[Path]:
    """Write report.md, results.json, records.csv (the standard errors in three columns ``se_yaw``,
    ``se_pitch``, ``se_roll``) and the three plots into ``out_dir`` (created if missing)."""
    figures = {"geodesic": partial(plot_aflw_geodesic, records, summary), "yaw_bins": partial(plot_aflw_bins, summary),
               "pitch_error": partial(plot_aflw_pitch, records, summary)}
    names = [f.name for f in fields(PoseRecord) if f.name != "se"]
    text = table_csv(names + ["se_yaw", "se_pitch", "se_roll"],
                     ([getattr(r, n) for n in names] + list(r.se or ("", "", "")) for r in records))
    return commit_run(out_dir, "results.json", summary, figures, lambda plots: {
        "report.md": aflw_markdown_report(summary, plots, command), "records.csv": text})
