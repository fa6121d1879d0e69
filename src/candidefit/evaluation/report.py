"""The Markdown report, tables and PNG plots of ``candidefit evaluate`` (:func:`write_report`; the
paper's Fig. 4 ``boxplots.png`` and Fig. 5 ``per_face.png``, the sweeps, per group of real faces)."""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import fields
from functools import partial
from pathlib import Path

import numpy as np

from candidefit.evaluation.identity import identity_tables
from candidefit.evaluation.protocol import FitConfig, FitRecord
from candidefit.io.fileset import FileSet, listed_files
from candidefit.util.atomic import atomic_path, cannot_write
from candidefit.util.jsonable import to_jsonable
from candidefit.util.paths import shown_path
from candidefit.util.words import counted

__all__ = ["SWEEPS", "main_table", "markdown_table", "sweep_tables", "markdown_report", "plot_boxplots",
           "plot_sweep", "plot_per_face", "records_csv", "write_report", "muct_tables",
           "muct_markdown_report", "plot_muct_distributions", "plot_muct_cameras", "plot_muct_consistency",
           "table_csv", "commit_run", "check_run_folder", "TARGET_NAMES"]


#: The sweeps by name: the key of their values, the report's title, a log axis, the subset-count panel.
SWEEPS = {"lambda_t": ("lambda_t", "λ_t sweep", True, False), "lambda_c": ("lambda_c", "λ_c sweep", False, True),
          "noise": ("noise_px", "Noise sweep", False, False)}


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return "–"
    if x != 0 and (abs(x) < 10 ** -(digits - 1) or abs(x) >= 1e5):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}" if abs(x) >= 1 else f"{x:.{digits}f}".rstrip("0").rstrip(".") or "0"


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.3g}%"


#: The per-variant table's columns: (header, summary key, synthetic faces only).
_MAIN_COLUMNS = (("mse_px2", "mse_px2", False), ("×floor", "mse_to_noise_floor", True),
                 ("e_flip mean", "e_flip_mean", False), ("e_flip max", "e_flip_max", False),
                 ("faces flipped", "e_flip_trial_fraction", False), ("e_flipw mean", "e_flipw_mean", False),
                 ("AU", "estimated_animation_units", False), ("SU", "estimated_shape_units", False),
                 ("ms/fit", "time_ms_median", False), ("vertex_mse", "vertex_mse", True),
                 ("SU err", "shape_param_rmse", True), ("AU err", "animation_param_rmse", True))
#: A sweep table's columns after the variant, the swept value and the subsets.
_SWEEP_COLUMNS = (("mse_px2", "mse_px2", False), ("noise floor", "noise_floor", True),
                  ("e_flip mean", "e_flip_mean", False), ("faces flipped", "e_flip_trial_fraction", False),
                  ("vertex_mse", "vertex_mse", True))


def _columns(spec, synthetic: bool) -> tuple[list[str], list[str]]:
    """Headers and keys of the columns of ``spec`` shown for this data."""
    cols = [(h, k) for h, k, synthetic_only in spec if synthetic or not synthetic_only]
    return [h for h, _ in cols], [k for _, k in cols]


def _cells(s: dict, keys: Sequence[str]) -> list[str]:
    """The cells of ``keys`` of ``s``: a ``..._fraction`` in percent, else :func:`_fmt`."""
    return [_pct(s.get(k)) if k.endswith("_fraction") else _fmt(s.get(k)) for k in keys]


def _failed(s: dict) -> str:
    return f"{s['failed']}/{s['faces']}"


def main_table(summary: dict) -> tuple[list[str], list[list[str]]]:
    """Headers and rows (strings) of the per-variant table."""
    heads, keys = _columns(_MAIN_COLUMNS, summary["data"] == "synthetic")
    return (["variant", *heads, "failed"],
            [[v, *_cells(s, keys), _failed(s)] for v, s in summary["variants"].items()])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured Markdown table; a ``|`` inside a cell (``|yaw|``) is escaped, not a cell border."""
    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
    return "\n".join([line(headers), "|" + "---|" * len(headers), *map(line, rows)])


def _section(title: str, table: tuple[Sequence[str], Sequence[Sequence[str]]], *after: str) -> list[str]:
    """The Markdown lines of a ``## title`` heading, its table and the lines ``after``."""
    return [f"## {title}", "", markdown_table(*table), "", *after]


def sweep_tables(summary: dict) -> dict[str, tuple[list[str], list[list[str]]]]:
    """Tables of the λ_t, λ_c and noise sweeps, by sweep name."""
    heads, keys = _columns(_SWEEP_COLUMNS, summary["data"] == "synthetic")
    out = {}
    for name, (key, *_) in SWEEPS.items():
        per = summary.get("sweeps", {}).get(name)
        if per:
            out[name] = (["variant", key, "subsets (SU+AU)", *heads, "failed"],
                         [[v, _fmt(it[key]), _subsets(it), *_cells(it, keys), _failed(it)]
                          for v, items in per.items() for it in items])
    return out


def _subsets(s: dict) -> str:
    return "–" if s["shape_subsets"] is None else f"{s['shape_subsets']}+{s['animation_subsets']}"


# --- Plots ----------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, tight: bool = False) -> Path:
    """Write ``fig`` as a PNG (``tight``: its ``tight_layout`` first) and close it."""
    if tight:
        fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    _plt().close(fig)
    return Path(path)


def _main_records(records, summary):
    """Records of the main configuration per variant: {variant: [FitRecord in face order]}."""
    configs = {v: FitConfig.make(v, summary["lambda_t"], summary["lambda_c"], summary["noise_px"])
               for v in summary["variants"]}
    return {v: [r for r in records if r.config == c] for v, c in configs.items()}


def _groups(summary: dict) -> list:
    """The groups of real faces present (``[None]``: one pooled set, e.g. synthetic data)."""
    return list(summary.get("groups") or {}) or [None]


def _mse_eflip_boxes(plt, per: dict, figsize, note: str, **boxplot):
    """Box plots of MSE (log) and ``E_flip`` of the successful records of each label of ``per`` (label -> records)."""
    fig, axes = plt.subplots(1, 2, figsize=figsize)
    for ax, key, title in ((axes[0], "mse_px2", "MSE (px²)"), (axes[1], "e_flip", "E_flip (triangles)")):
        data = [[getattr(r, key) for r in recs if r.ok] or [np.nan] for recs in per.values()]
        ax.boxplot(data, tick_labels=list(per), showmeans=True, **boxplot)
        ax.set_title(title + note)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    return fig, axes


def plot_boxplots(records, summary: dict, path: Path) -> Path:
    """MSE and ``E_flip`` box plots per variant (the paper's Fig. 4), one box per group of real
    faces; failed fits are left out of the boxes and counted in the labels."""
    plt = _plt()
    main = _main_records(records, summary)
    groups = _groups(summary)
    per = {(v, g): [r for r in recs if g is None or r.group == g] for v, recs in main.items() for g in groups}
    labels = [v + ("" if g is None else f" [{g}]")
              + (f"\n({sum(not r.ok for r in per[v, g])} failed)" if any(not r.ok for r in per[v, g]) else "")
              for v, g in per]
    fig, axes = _mse_eflip_boxes(plt, dict(zip(labels, per.values(), strict=True)),
                                 (12 if len(groups) == 1 else 16, 4.2), "")
    for ax in axes:
        if len(groups) == 1:
            ax.tick_params(axis="x", rotation=45)
        else:
            plt.setp(ax.get_xticklabels(), rotation=60, ha="right", rotation_mode="anchor", fontsize=8)
    floor = next(iter(summary["variants"].values())).get("noise_floor")
    if floor:
        axes[0].axhline(floor, color="grey", ls="--", lw=1, label="noise floor")
        axes[0].legend()
    fig.suptitle(f"{summary['data']} faces: {summary['trials']}, landmarks {summary['landmarks']}")
    return _save(fig, path)


def plot_sweep(summary: dict, name: str, path: Path) -> Path:
    """One sweep of :data:`SWEEPS` against its values: MSE (with the noise floor), mean ``E_flip``,
    the fraction of faces with a flip, vertex MSE on synthetic faces (and the number of subsets)."""
    key, _, xlog, with_subsets = SWEEPS[name]
    plt = _plt()
    groups = _groups(summary)
    if groups == [None]:
        per = summary["sweeps"][name]
    else:  # one line per variant and group
        per = {f"{v} ({g})": items for g in groups for v, items in summary["groups"][g]["sweeps"].get(name, {}).items()}
    synthetic = summary["data"] == "synthetic"
    n = 3 + (1 if synthetic else 0) + (1 if with_subsets else 0)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.4))
    free = iter(axes)
    if with_subsets:
        ax = next(free)
        items = next(iter(per.values()))
        ax.plot([it[key] for it in items], [(it["shape_subsets"] or 0) + (it["animation_subsets"] or 0)
                                            for it in items], "o-k")
        ax.set_title("number of subsets (SU + AU)")
    panels = [("mse_px2", "MSE (px²)"), ("e_flip_mean", "mean E_flip"), ("e_flip_trial_fraction", "faces with a flip")]
    if synthetic:
        panels.append(("vertex_mse", "vertex MSE (model units²)"))
    for (metric, title), ax in zip(panels, free, strict=True):
        for v, items in per.items():
            ax.plot([it[key] for it in items], np.array([it[metric] for it in items], float), "o-", label=v)
        items = next(iter(per.values()))
        if metric == "mse_px2" and synthetic and name == "noise":
            ax.plot([it[key] for it in items], [it.get("noise_floor") for it in items], "k--", lw=1,
                    label="noise floor")
        elif metric == "mse_px2" and synthetic and items[0].get("noise_floor"):
            ax.axhline(items[0]["noise_floor"], color="grey", ls="--", lw=1, label="noise floor")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if xlog:
            ax.set_xscale("log")
    for ax in axes:
        ax.set_xlabel(key.replace("_px", " (px)").replace("lambda_t", "λ_t").replace("lambda_c", "λ_c"))
    axes[-1].legend(fontsize=8)
    return _save(fig, path, tight=True)


def plot_per_face(records, summary: dict, path: Path, variants=("A-WP", "DLT-S", "DLT-S-lambda")) -> Path:
    """Per-face MSE and ``E_flip`` of A-WP, DLT-S and DLT-S-λ (the paper's Fig. 5), faces in
    order of DLT-S-λ's MSE."""
    plt = _plt()
    per = _main_records(records, summary)
    variants = [v for v in variants if v in per]
    ref = per.get("DLT-S-lambda") or per[variants[0]]
    order = np.argsort([r.mse_px2 if r.ok else np.inf for r in ref], kind="stable")
    named = len(order) <= 40  # few faces (real data): name each one
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.8 if named else 6), sharex=True)
    for v in variants:
        recs = per[v]
        for ax, key in zip(axes, ("mse_px2", "e_flip"), strict=True):
            ys = np.array([getattr(recs[i], key) if recs[i].ok else np.nan for i in order], dtype=float)
            ax.plot(np.arange(len(order)), ys, ".-", lw=0.8, ms=3, label=v)
    axes[0].set_ylabel("MSE (px²)")
    axes[0].set_yscale("log")
    axes[1].set_ylabel("E_flip")
    axes[1].set_xlabel("face (sorted by DLT-S-λ MSE)")
    if named:
        axes[1].set_xticks(np.arange(len(order)))
        axes[1].set_xticklabels([f"{ref[i].face_name}" + ("" if ref[i].group in ("synthetic", "annotated")
                                                          else f" ({ref[i].group})") for i in order],
                                rotation=45, ha="right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path, tight=True)


# --- Files ----------------------------------------------------------------------------------------

def table_csv(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """CSV text of ``header`` and ``rows`` (None: an empty cell)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(["" if v is None else v for v in row] for row in rows)
    return buf.getvalue()


def records_csv(records) -> str:
    """All records as CSV text (one row per face and fit configuration)."""
    names = [f.name for f in fields(FitRecord) if f.name not in FitRecord.VECTOR_FIELDS]
    return table_csv(names, ([getattr(r, n) for n in names] for r in records))


#: The names of a run's files other than its JSON (a commit removes only these of the previous set).
_RUN_FILES = re.compile(r"(report|prior_study)\.md|records\.csv|\w+\.png")


def _run_set(folder: Path, manifest: str):
    return FileSet(folder, manifest, owned=lambda name: _RUN_FILES.fullmatch(name) is not None,
                   marks=("candidefit_version", "model_fingerprint"))


def check_run_folder(out_dir: str | Path, manifest: str = "results.json", report: str = "report.md") -> None:
    """Refuse before any work what :func:`commit_run` would refuse after it (InputError naming the file)."""
    folder = Path(out_dir)
    if folder.is_dir():
        with _run_set(folder, manifest) as files:  # the manifest checked (and read) here, and once below
            listed = listed_files(folder / manifest) or {}
            for name in {report, *listed}:
                files.check(name, listed)


def commit_run(out_dir: str | Path, manifest: str, summary: dict, figures: Mapping[str, Callable[[Path], Path]],
               texts: Callable[[dict[str, str]], dict[str, str]]) -> list[Path]:
    """Write a run's files into ``out_dir`` as one :class:`~candidefit.io.fileset.FileSet`: each figure
    ``NAME.png`` (``figures``: name -> plot of a path), ``texts(plots)`` (file name -> text), the JSON
    ``manifest`` last; the previous set's files this one lacks are removed. Returns the paths written."""
    from candidefit.photo.outputs import write_set_file

    folder = Path(out_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise cannot_write(folder, exc) from None
    with _run_set(folder, manifest) as files:
        for name, draw in figures.items():
            draw(files.temp(f"{name}.png"))
        for name, text in texts({name: f"{name}.png" for name in figures}).items():
            write_set_file(files, name, shown_path(text).encode("utf-8"))  # undecodable names escaped
        listing = files.listing()
        files.commit({**to_jsonable(summary), "outputs": {"files": listing}})
    return [folder / f["name"] for f in listing] + [folder / manifest]


def _images(plots: dict[str, str], labels: dict[str, str]) -> list[str]:
    """The Markdown lines of the plots drawn, ``labels``: name -> alt text."""
    return [line for key, label in labels.items() if key in plots for line in (f"![{label}]({plots[key]})", "")]


def _protocol(summary: dict) -> str:
    cfg = summary["config"]
    lines = [f"- data: **{summary['data']}**, {summary['trials']} faces, seed {summary['seed']}, "
             f"landmark scheme `{summary['landmarks']}`",
             f"- λ_t = {summary['lambda_t']:g} (variants with the prior), λ_c = {summary['lambda_c']:g}"]
    if summary["data"] == "synthetic":
        syn = cfg["synthetic"]
        active = "all" if syn["active_action_units"] is None else syn["active_action_units"]
        lines += [f"- pixel noise σ = {summary['noise_px']:g} px (Gaussian, per coordinate)",
                  f"- shape: every unit, at most {syn['shape_amplitude']:g} model units of vertex displacement; "
                  f"expression: {active} random action units, at most {syn['animation_amplitude']:g} units; "
                  "each unit also capped where it alone would fold the mesh; folded true meshes redrawn",
                  f"- pose: yaw ±{syn['yaw_range']:g}°, pitch ±{syn['pitch_range']:g}°, roll ±{syn['roll_range']:g}°, "
                  f"distance {syn['distance_range'][0]:g}–{syn['distance_range'][1]:g} units, "
                  f"offset ±{syn['offset_range']:g}; "
                  f"pinhole f = {syn['focal_length']:g} px, image {syn['image_size'][0]}×{syn['image_size'][1]}"]
    else:
        lines.append(f"- images: `{cfg['images']}`")
        for g, block in (summary.get("groups") or {}).items():
            what = {"annotated": "the `.pts` annotation beside an image",
                    "dlib": "every face dlib detects, its 68 landmarks"}.get(g, g)
            lines.append(f"- group `{g}` ({what}): {len(block['faces'])} faces: {', '.join(block['faces'])}")
    lines += [f"- warning: {w}" for w in summary.get("warnings") or []]
    lines.append(f"- {summary['fits']} fits, {summary['failed']} failed, wall time "
                 f"{summary.get('wall_time_s', float('nan')):.1f} s with {counted(summary['jobs'], 'job')}")
    return "\n".join(lines)


def _title(what: str, command: str | None) -> list[str]:
    """A report's title, the command (if given) and the Protocol heading, as Markdown lines."""
    return [f"# candidefit evaluation: {what}", ""] + (["```", command, "```", ""] if command else []) + [
        "## Protocol", ""]


def markdown_report(summary: dict, plots: dict[str, str] | None = None, command: str | None = None) -> str:
    """The Markdown report of a run (``plots``: name -> relative PNG path)."""
    plots = plots or {}
    parts = _title(f"{summary['data']} faces", command) + [_protocol(summary), ""]
    groups = _groups(summary)
    blocks = [(None, summary)] if groups == [None] else [(g, {**summary, **summary["groups"][g]}) for g in groups]
    for g, block in blocks:
        parts += _section("Variants" + ("" if g is None else f": group `{g}` ({len(block['faces'])} faces)"),
                          main_table(block), *_comparison_lines(block))
    parts += ["Columns: `mse_px2` the paper's MSE (mean over faces); `×floor` its ratio to the noise "
              "floor (the true model's MSE against the noisy points); `faces flipped` the fraction of "
              "faces with `E_flip > 0`; AU/SU estimated action/shape units; `vertex_mse` mean squared 3D "
              "error of all used vertices after a similarity alignment (model units²); SU/AU err the "
              "RMS parameter error as vertex displacement (model units).", ""]
    neutral = next((v.get("neutral_vertex_mse") for v in summary["variants"].values()
                    if v.get("neutral_vertex_mse") is not None), None)
    if neutral is not None:
        parts += [f"Reference: the undeformed mean face has `vertex_mse` {_fmt(neutral)} "
                  "(estimating nothing); a fit must go below it to have helped the mesh.", ""]
    parts += _images(plots, {"boxplots": "MSE and E_flip per variant", "per_face": "per-face MSE and E_flip"})
    if est := summary.get("estimable"):
        rows = [[k, str(v["pairs"]), str(v["animation_units"]), str(v["shape_units"]), _subsets(v)]
                for k, v in est.items()]
        parts += _section("Estimable parameters", (["scheme", "pairs", "action units", "shape units",
                          "subsets (SU+AU)"], rows), "(paper, 49 MUCT points: 38 action units, 12 shape units)", "")
    for name, (_, title, *_) in SWEEPS.items():
        tables = [(g, sweep_tables(block).get(name)) for g, block in blocks]
        if not any(t for _, t in tables):
            continue
        parts += [f"## {title}", ""]
        for g, t in tables:
            if t:
                parts += ([] if g is None else [f"Group `{g}`:", ""]) + [markdown_table(*t), ""]
        if name in plots:
            parts += [f"![{title}]({plots[name]})", ""]
    return "\n".join(parts)


def _comparison_lines(block: dict) -> list[str]:
    """The paper's headline comparison DLT-S-λ against A6-WP, as Markdown lines."""
    comp = block.get("comparison", {}).get("dlt_s_lambda_vs_a6_wp")
    if not comp:
        return []
    base, ours = block["variants"]["A6-WP"], block["variants"]["DLT-S-lambda"]
    return ["**DLT-S-λ against A6-WP:**", "", f"- MSE {_fmt(base['mse_px2'])} → {_fmt(ours['mse_px2'])} px² "
            f"({_fmt(comp['mse_reduction_pct'])}% lower; paper 98.95 → 9.42, 90.5% lower)",
            f"- mean E_flip {_fmt(base['e_flip_mean'])} → {_fmt(ours['e_flip_mean'])} "
            f"({_fmt(comp['e_flip_reduction_pct'])}% lower; paper 19.68 → 1.05, 94.7% lower)",
            f"- DLT-S-λ's MSE below A6-WP's on {comp['mse_lower_on_faces']} of " f"{comp['faces_compared']} faces", ""]


def write_report(result, out_dir: str | Path, command: str | None = None) -> list[Path]:
    """Write the report's files into ``out_dir`` (``command``: quoted in the report); their paths."""
    s, recs = result.summary, result.records
    figures: dict[str, Callable[[Path], Path]]
    if s.get("data") == "muct":
        report = muct_markdown_report
        figures = {"distributions": partial(plot_muct_distributions, recs, s)}
        if s["cameras"]:
            figures["cameras"] = partial(plot_muct_cameras, s)
        figures["consistency"] = partial(plot_muct_consistency, s)
    else:
        report = markdown_report
        figures = {"boxplots": partial(plot_boxplots, recs, s)}
        if any(v in s["variants"] for v in ("A-WP", "DLT-S", "DLT-S-lambda")):
            figures["per_face"] = partial(plot_per_face, recs, s)
        figures.update({name: partial(plot_sweep, s, name) for name in SWEEPS if s.get("sweeps", {}).get(name)})
    return commit_run(out_dir, "results.json", s, figures, lambda plots: {
        "report.md": report(s, plots, command), "records.csv": records_csv(recs)})


# --- MUCT (candidefit evaluate muct) --------------------------------------------------------------

def muct_tables(summary: dict) -> dict[str, tuple[list[str], list[list[str]]]]:
    """The MUCT tables by title: the paper's protocol beside the paper, all faces (distribution
    and consistency), the frontal faces, MSE and folded faces per camera, the targets."""
    out = {}
    pp = summary["paper_protocol"]
    rows = [[v, _fmt(s["mse_px2"]), _paper(s["paper_mse_px2"]), _fmt(s["e_flip_mean"]), _paper(s["paper_e_flip_mean"]),
             *_cells(s, ("e_flip_trial_fraction", "estimated_animation_units", "estimated_shape_units")),
             f"{s['failed']}/{pp['faces']}"] for v, s in pp["variants"].items()]
    est = pp["estimable"]
    rows.append(["(estimable, muct68)", "", "", "", "", "", f"{est['animation_units']} (paper 38)",
                 f"{est['shape_units']} (paper 12)", ""])
    out[f"paper protocol: {counted(pp['faces'], 'frontal face')} (paper: 104)"] = (
        ["variant", "MSE px²", "paper", "mean e_flip", "paper", "faces folded", "AU", "SU", "failed"], rows)
    keys = ("mse_px2", "mse_px2_median", "mse_px2_p90", "e_flip_mean", "e_flip_p90", "e_flip_trial_fraction",
            "identity_icc", "identity_within_over_between", "rig_yaw_sd_deg", "rig_pitch_sd_deg",
            "mirror_yaw_deg_median", "time_ms_median")
    out[f"all {counted(summary['faces'], 'face')} ({summary['subset']})"] = (
        ["variant", "MSE mean", "median", "p90", "e_flip mean", "p90", "folded", "ICC", "σw/σb",
         "rig yaw SD°", "rig pitch SD°", "mirror Δyaw° median", "ms/fit", "failed"],
        [[v, *_cells(s, keys), _failed(s)] for v, s in summary["variants"].items()])
    fr = summary["frontal"]
    if fr["faces"] and fr["faces"] != summary["faces"]:
        out[f"frontal: {counted(fr['faces'], 'face')} (camera a, not mirrored)"] = (
            ["variant", "MSE mean", "median", "p90", "e_flip mean", "folded", "failed"],
            [[v, *_cells(s, ("mse_px2", "mse_px2_median", "mse_px2_p90", "e_flip_mean", "e_flip_trial_fraction")),
              _failed(s)] for v, s in fr["variants"].items()])
    cams = summary["cameras"]
    if cams:
        heads = ["variant"] + [f"{c} ({b['faces']})" for c, b in cams.items()]
        for title, cell in (("MSE px² per camera (mean / median; faces)",
                             lambda s: f"{_fmt(s['mse_px2'])} / {_fmt(s['mse_px2_median'])}"),
                            ("faces folded per camera (fraction / mean e_flip)",
                             lambda s: f"{_pct(s['e_flip_trial_fraction'])} / {_fmt(s['e_flip_mean'])}")):
            out[title] = (heads, [[v] + [cell(cams[c]["variants"][v]) for c in cams] for v in summary["variants"]])
    if tg := summary.get("targets"):  # the time target is of the full run only (5000 faces, 9 variants, 2 jobs)
        out["targets (DLT-S-lambda)"] = (["target", "value", "bound", ""], [
            [TARGET_NAMES.get(k, k), _target_cell(k, t["value"]), _target_cell(k, t["bound"]),
             "–" if t["met"] is None else ("met" if t["met"] else "missed")] for k, t in tg.items()
            if not (k.startswith("time_") and t["met"] is None)])
    if (it := summary.get("identity_transfer")) and it.get("overall"):
        out.update(identity_tables(it))
    return out


#: The MUCT targets (the keys of the JSON's ``targets``) as their table names them.
TARGET_NAMES = {"fold_free_all": "fold-free faces, all", "fold_free_every_camera": "fold-free faces, worst camera",
                "fold_free_frontal": "fold-free frontal faces", "mse_frontal_vs_dlt": "frontal MSE over DLT's",
                "mse_below_a6_wp_faces": "faces with MSE below A6-WP's",
                "identity_icc_above_a6_wp_and_dlt": "identity ICC above A6-WP's and DLT's",
                "mirror_yaw_deg_median": "mirror Δyaw° median",
                "time_5000_faces_9_variants_jobs2": "time of 5,000 faces × 9 variants, 2 jobs"}


def _paper(x) -> str:
    return "–" if x is None else f"{x:g}"


def _target_cell(key: str, x) -> str:
    """A value or bound of the MUCT target ``key`` as its table shows it."""
    if isinstance(x, dict):
        return ", ".join(f"{a} {_fmt(b)}" for a, b in x.items())
    if isinstance(x, str) or x is None:
        return "–" if x is None else x
    if key.startswith(("fold_free", "mse_below")):  # fractions of faces, to 0.01 %
        return f"{100 * x:.2f}%"
    return f"{x:.0f} s" if key.startswith("time") else _fmt(x)


def plot_muct_distributions(records, summary: dict, path: Path) -> Path:
    """MSE (log) and ``e_flip`` box plots per variant over every MUCT face."""
    plt = _plt()
    per = {v: [r for r in records if r.variant == v] for v in summary["variants"]}
    fig, axes = _mse_eflip_boxes(plt, per, (13, 4.4), ", whiskers 5-95%", whis=(5, 95), flierprops={"markersize": 2})
    for ax in axes:
        ax.tick_params(axis="x", rotation=45)
    fig.suptitle(f"MUCT: {summary['faces']} faces ({summary['subset']}), scheme muct68")
    return _save(fig, path)


def plot_muct_cameras(summary: dict, path: Path) -> Path:
    """Per camera and variant: median MSE and the fraction of faces folded."""
    plt = _plt()
    cams = summary["cameras"]
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.4))
    xs = np.arange(len(cams))
    for v in summary["variants"]:
        for ax, key, scale in ((axes[0], "mse_px2_median", 1), (axes[1], "e_flip_trial_fraction", 100)):
            ax.plot(xs, scale * np.array([cams[c]["variants"][v][key] for c in cams], float), marker="o", label=v)
    for ax, title in ((axes[0], "median MSE (px²)"), (axes[1], "faces folded (%)")):
        ax.set_xticks(xs, [f"camera {c}" for c in cams])
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[1].legend(fontsize=7, ncol=2)
    fig.suptitle("MUCT per camera (a frontal; each camera with its mirrored copies)")
    return _save(fig, path)


def plot_muct_consistency(summary: dict, path: Path) -> Path:
    """Identity ICC, rig yaw SD per camera pair and mirror yaw disagreement, per variant."""
    plt = _plt()
    variants = list(summary["variants"])
    cons = summary["consistency"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    xs = np.arange(len(variants))
    axes[0].bar(xs, np.array([summary["variants"][v]["identity_icc"] for v in variants], float))
    axes[0].set_title("identity: mean ICC of the shape units (higher = better)")
    axes[0].set_ylim(0, 1)
    pairs = sorted({p for v in variants for p in cons[v]["rig"]["pairs"]})
    w = 0.8 / max(len(pairs), 1)
    for k, pname in enumerate(pairs):
        sd = np.array([cons[v]["rig"]["pairs"].get(pname, {}).get("yaw_diff_sd_deg") for v in variants], float)
        axes[1].bar(xs + (k - (len(pairs) - 1) / 2) * w, sd, w, label=pname)
    axes[1].set_title("rig: SD of yaw(camera) − yaw(a) over subjects (°)")
    if pairs:
        axes[1].legend(fontsize=7)
    my = [summary["variants"][v]["mirror_yaw_deg_median"] for v in variants]
    axes[2].bar(xs, [np.nan if x is None else max(x, 1e-6) for x in my])
    axes[2].set_yscale("log")
    axes[2].axhline(1.0, color="grey", ls="--", lw=1)
    axes[2].set_title("mirror: median |yaw + yaw(mirror)| (°)")
    for ax in axes:
        ax.set_xticks(xs, variants, rotation=45, ha="right")
        ax.grid(alpha=0.3)
    return _save(fig, path)


def _load_line(summary: dict) -> str:
    """How busy the machine was: CPU time of the run and the load average, if recorded."""
    cpu, load = summary.get("cpu_time_s"), summary.get("load_average") or {}
    out = "" if cpu is None else f"; CPU time {cpu:.0f} s (this process and its workers)"
    if load.get("start") is not None:
        out += (f"; 1-minute load average {_fmt(load['start'])} at the start, {_fmt(load.get('end'))} at the end")
    return out


def muct_markdown_report(summary: dict, plots: dict[str, str] | None = None, command: str | None = None) -> str:
    """The Markdown report of a MUCT run."""
    plots = plots or {}
    pp = summary["paper_protocol"]
    parts = _title("MUCT faces", command) + [
              f"- file `{summary['muct']}`: {summary['rows']} rows, {summary['skipped']} skipped, "
              f"{counted(summary['faces'], 'face')} run (subset `{summary['subset']}`)",
              "- scheme `muct68` (docs/landmarks.md); each face fitted with the pairs of its available "
              "points only (a point at 0,0 is left out); images 480 × 640; contour `dynamic`",
              f"- λ_t = {summary['lambda_t']:g}, λ_c = {summary['lambda_c']:g} (the current defaults)",
              f"- paper protocol: {pp['selection']}",
              f"- {summary['fits']} fits, {summary['failed']} failed, wall time "
              f"{summary.get('wall_time_s', float('nan')):.1f} s with {counted(summary['jobs'], 'job')}"
              + _load_line(summary)]
    parts += [f"- skipped: {w}" for w in summary["skipped_rows"]]
    parts.append("")
    for title, table in muct_tables(summary).items():
        parts += _section(title[0].upper() + title[1:], table)
        if title.startswith("paper protocol") and pp.get("reduction"):
            red = pp["reduction"]
            parts += [f"A6-WP → DLT-S-λ: MSE {_fmt(red['mse_px2'][0])} → {_fmt(red['mse_px2'][1])} px² "
                      f"({_fmt(red['mse_reduction_pct'])}% lower; paper 98.95 → 9.42, "
                      f"{_fmt(red['paper_mse_reduction_pct'])}% lower), mean e_flip {_fmt(red['e_flip_mean'][0])} → "
                      f"{_fmt(red['e_flip_mean'][1])} (paper 19.68 → 1.05).", ""]
    parts += ["Columns: MSE the paper's mean squared landmark error (px²) per face, its mean, median and "
              "90th percentile; `folded` the fraction of faces with e_flip > 0; ICC the mean over the shape "
              "units of the intraclass correlation over subjects (between-subject variance over total), "
              "σw/σb the median within-subject spread relative to the spread across subjects; rig SD the "
              "standard deviation over subjects and sessions of yaw (pitch) of camera b-e minus camera a, "
              "mean over the four pairs; mirror Δyaw the median over face/mirror pairs of the absolute "
              "yaw + yaw′ (a face's yaw and its mirror's should cancel).", ""]
    parts += _images(plots, {"distributions": "MSE and e_flip per variant", "cameras": "per camera",
                             "consistency": "consistency measures"})
    d = summary["variants"].get("DLT-S-lambda")
    if d:
        parts += ["## Worst faces (DLT-S-lambda)", "",
                  "By MSE: " + ", ".join(f"`{w['name']}` {_fmt(w['mse_px2'])} px² (e_flip {w['e_flip']})"
                                         for w in d["worst_mse_faces"]), "",
                  "Folded: " + (", ".join(f"`{w['name']}` e_flip {w['e_flip']}" for w in d["most_folded_faces"])
                                or "none"), ""]
    cons = summary["consistency"].get("DLT-S-lambda")
    if cons:
        if rows := [[k, *_cells(p, ("shots", "yaw_diff_mean_deg", "yaw_diff_sd_deg", "pitch_diff_mean_deg",
                                    "pitch_diff_sd_deg"))] for k, p in cons["rig"]["pairs"].items()]:
            parts += _section("Rig consistency (DLT-S-lambda)",
                              (["cameras", "shots", "yaw diff mean°", "SD°", "pitch diff mean°", "SD°"], rows))
        if rows := [[n, *_cells(u, ("icc", "within_over_between", "faces"))]
                    for n, u in cons["identity"]["units"].items()]:
            parts += _section("Identity consistency per shape unit (DLT-S-lambda)",
                              (["shape unit", "ICC", "σw/σb", "faces"], rows))
        m = cons["mirror"]
        parts += ["## Mirror consistency (DLT-S-lambda)", "",
                  f"{m['faces']} face/mirror pairs: median |yaw + yaw′| {_fmt(m['yaw_deg_median'])}° "
                  f"(90th percentile {_fmt(m['yaw_deg_p90'])}°), |roll + roll′| {_fmt(m['roll_deg_median'])}°, "
                  f"|pitch − pitch′| {_fmt(m['pitch_deg_median'])}°; parameter disagreement (RMS, as vertex "
                  f"displacement in model units) shape {_fmt(m['shape_rms_median'])}, animation "
                  f"{_fmt(m['animation_rms_median'])}. Left/right unit pairs: "
                  + ", ".join(f"{a} ↔ {b}" for a, b in summary["mirror_units"]["animation_pairs"]), ""]
    return "\n".join(parts)
