"""Tests of the muct68 scheme and candidefit.evaluation.muct_data: the table, the mirror mapping (checked
against the file's ``ir`` rows), the subsets and the skipping of bad rows."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

import candidefit
from candidefit.errors import InputError
from candidefit.evaluation.muct_data import (
    MUCT68_MIRROR,
    mirror_face,
    mirror_landmarks,
    paper_protocol_faces,
    parse_muct_name,
    read_muct,
    select_faces,
)
from candidefit.fit.schemes import MUCT68_NAMES, LandmarkScheme, get_scheme, muct68
from candidefit.model.lookup import load_model

MUCT = Path(__file__).resolve().parents[1].parent / "shared" / "muct" / "muct68.csv"
needs_muct = pytest.mark.skipif(not MUCT.is_file(), reason=f"MUCT landmarks {MUCT} not found")


@pytest.fixture(scope="module")
def muct():
    if not MUCT.is_file():
        pytest.skip(f"MUCT landmarks {MUCT} not found")
    return read_muct(MUCT)


# ------------------------------------------------------------------------------------------
# The scheme
# ------------------------------------------------------------------------------------------

def test_muct68_pairs_count_unique_and_contour_flags(model):
    s = muct68()
    assert s.n_points == 68 and len(s) == 47 and len(MUCT68_NAMES) == 68
    assert np.unique(s.point_indices).size == 47
    assert np.unique(s.vertex_indices).size == 47  # no vertex carries two points
    # the contour points are exactly the outline points 0-14 of the table: 9 of them
    assert s.point_indices[s.contour].tolist() == [0, 2, 4, 6, 7, 8, 10, 12, 14]
    assert not np.any(s.point_indices[~s.contour] < 15)
    used = set(model.used_vertices.tolist())
    assert set(s.vertex_indices.tolist()) <= used
    # no pupil, no point between the lips, no inner-brow top/bottom
    for p in (31, 36, 66, 17, 19, 23, 25):
        assert s.vertex_of(p) is None
    assert get_scheme("muct68") == s and get_scheme("MUCT") == s


def test_muct68_table_is_mirror_symmetric(model):
    """The mirror partner of each pair's point is paired with the vertex at the mirrored position
    (and, for a point between two vertices, with the mirrored segment at the same t)."""
    s = muct68()
    v = model.vertices
    X = s.pair_points(v)
    for k, (p, vi) in enumerate(zip(s.point_indices.tolist(), s.vertex_indices.tolist(), strict=True)):
        q = MUCT68_MIRROR[p]
        wq = s.vertex_of(q)
        assert wq is not None, f"point {p} is paired, its mirror {q} is not"
        np.testing.assert_allclose(v[wq], v[vi] * [-1, 1, 1], atol=1e-9)
        kq = int(np.flatnonzero(s.point_indices == q)[0])
        assert s.contour[kq] == s.contour[k] and s.edge_t[kq] == s.edge_t[k]
        np.testing.assert_allclose(v[s.edge_vertices[kq]], v[s.edge_vertices[k]] * [-1, 1, 1], atol=1e-9)
        np.testing.assert_allclose(X[kq], X[k] * [-1, 1, 1], atol=1e-9)


def test_muct68_edge_pairs():
    """Ten points lie between two vertices (docs/landmarks.md): the eye corners on the
    corner-to-corner line, the nostrils towards the alae, the lips' side points along the lip."""
    s = muct68()
    on_edge = {int(p): (int(a), int(b), float(t)) for p, a, b, t in
               zip(s.point_indices, s.vertex_indices, s.edge_vertices, s.edge_t, strict=True) if t}
    assert on_edge == {27: (53, 56, 0.20), 32: (20, 23, 0.20), 29: (56, 53, 0.18), 34: (23, 20, 0.18),
                       46: (76, 59, 0.35), 47: (75, 26, 0.35), 49: (80, 64, 0.15), 53: (79, 31, 0.15),
                       56: (85, 8, 0.27), 58: (86, 8, 0.27)}
    assert not np.any(s.edge_t[s.contour])  # the outline slides: its pairs stay at their vertices
    assert np.array_equal(s.edge_vertices[s.edge_t == 0], s.vertex_indices[s.edge_t == 0])
    # an edge pair's model point is no other pair's
    X = s.pair_points(load_model().vertices)
    d = np.linalg.norm(X[:, None] - X[None], axis=2) + np.eye(47)
    assert d[s.edge_t > 0].min() > 0.01


def test_a_fit_reaches_points_between_vertices(model):
    """Feature points made at the table's model points of a deformed mesh (a fit to a MUCT
    face, projected by its camera) are fitted back to sub-pixel error with the edge pairs, and
    the result's model points are those segment points; with every pair at its vertex, not."""
    from candidefit.fit.fitting import fit_landmarks

    s = muct68()
    face = next(f for f in read_muct(MUCT, s).faces if f.name == "i000qa-fn") if MUCT.is_file() else None
    if face is None:
        pytest.skip("MUCT landmarks not found")
    fixed = dict(image_size=(480, 640), contour="fixed")
    ref = fit_landmarks(face.landmarks, s, model, method="DLT-S-lambda", **fixed)
    lm = np.full((68, 2), np.nan)
    lm[s.point_indices] = ref.camera.project(s.pair_points(ref.mesh.v_hat))
    lm = np.nan_to_num(lm)
    for method in ("DLT", "A"):
        res = fit_landmarks(lm, s, model, method=method, **fixed)
        plain = LandmarkScheme(s.name, 68, s.point_indices, s.vertex_indices, s.contour, s.point_names)
        worse = fit_landmarks(lm, plain, model, method=method, **fixed)
        np.testing.assert_allclose(res.mesh.model_points, s.pair_points(res.mesh.v_hat), atol=1e-9)
        # (A: Ahlberg's linearised orthographic fit)
        assert worse.diagnostics.mse_px2 > 1.5 * res.diagnostics.mse_px2, method
    assert fit_landmarks(lm, s, model, method="DLT", **fixed).diagnostics.mse_px2 < 0.05


def test_restricted_drops_unavailable_pairs():
    s = muct68()
    ok = np.ones(68, bool)
    assert s.restricted(ok) is s
    ok[[9, 13, 27, 31]] = False  # 9, 13, 31 are unpaired: only 27's pair goes
    r = s.restricted(ok)
    assert len(r) == 46 and r.vertex_of(27) is None and r.vertex_of(29) == 56 and r.name == "muct68"
    with pytest.raises(InputError):
        s.restricted(ok[:10])


# ------------------------------------------------------------------------------------------
# Names, mirror, subsets
# ------------------------------------------------------------------------------------------

def test_parse_muct_name():
    n = parse_muct_name("ir012sc-mg")
    assert (n.mirrored, n.subject, n.session, n.camera, n.gender, n.glasses) == (True, 12, "s", "c", "m", True)
    assert parse_muct_name("i000qa-fn").mirrored is False
    for bad in ("i00qa-fn", "x000qa-fn", "i000pa-fn", "i000qf-fn", "i000qa-fx", "i000qa"):
        assert parse_muct_name(bad) is None


def test_mirror_mapping_is_an_involution():
    m = np.array(MUCT68_MIRROR)
    assert sorted(m.tolist()) == list(range(68))
    assert np.array_equal(m[m], np.arange(68))
    assert [k for k in range(68) if m[k] == k] == [7, 41, 51, 57, 61, 64, 66, 67]


def test_mirror_of_a_face_is_its_ir_row(muct):
    """mirror_landmarks(i-face) gives the file's ir-face, point by point (0.1 px rounding)."""
    by = {f.name: f for f in muct.faces}
    pairs = [(f, by["ir" + f.name[1:]]) for f in muct.faces if not f.info.mirrored]
    assert len(pairs) == 2500
    worst = 0.0
    for f, g in pairs:
        m = mirror_landmarks(f.landmarks)
        assert np.array_equal(np.isnan(m), np.isnan(g.landmarks))
        worst = max(worst, float(np.nanmax(np.abs(m - g.landmarks))))
    assert worst <= 0.1 + 1e-9
    # twice mirrored is the face itself
    f = pairs[0][0]
    np.testing.assert_allclose(mirror_landmarks(mirror_landmarks(f.landmarks)), f.landmarks)


def test_mirror_face_and_a_wrong_ir_row_warns(muct, tmp_path):
    by = {f.name: f for f in muct.faces}
    f = by["i000qb-fn"]
    g = mirror_face(f)
    assert g.name == "ir000qb-fn" and g.info.mirrored and mirror_face(g).name == f.name
    np.testing.assert_allclose(g.landmarks, by["ir000qb-fn"].landmarks, atol=0.1 + 1e-9)
    good = _good_row("i000qa-fn")
    xy = np.array(good[2:], float).reshape(68, 2)
    mirrored = mirror_landmarks(xy)
    wrong = mirrored.copy()
    wrong[5] += 3.0
    rows = [good, ["ir000qa-fn", "0"] + [f"{v:.1f}" for v in mirrored.ravel()],
            ["i002qa-mn", "0"] + good[2:], ["ir002qa-mn", "0"] + [f"{v:.1f}" for v in wrong.ravel()]]
    lines = []
    data = read_muct(_write(tmp_path, rows), warn=lines.append)
    assert len(data.faces) == 4 and data.skipped == ()
    assert len(lines) == 1 and ":5: ir002qa-mn is not the mirror of i002qa-mn (line 4)" in lines[0]


def test_subsets_and_paper_protocol(muct):
    assert len(muct.faces) == 5000 and muct.skipped == ()
    frontal = select_faces(muct.faces, "frontal")
    assert len(frontal) == 500 and all(f.info.camera == "a" and not f.info.mirrored for f in frontal)
    first = select_faces(muct.faces, "all", 4)
    assert [f.name for f in first] == ["i000qa-fn", "ir000qa-fn", "i000qb-fn", "ir000qb-fn"]
    paper = paper_protocol_faces(muct.faces)
    assert len(paper) == 104 and len({f.info.subject for f in paper}) == 104
    assert all(f.available.all() and f.info.camera == "a" and not f.info.mirrored for f in paper)
    assert paper[0].name == "i000qa-fn"
    with pytest.raises(InputError):
        select_faces(muct.faces, "profile")


def test_unavailable_points_are_nan(muct):
    f = next(f for f in muct.faces if not f.available.all())
    with MUCT.open() as fh:
        row = list(csv.reader(fh))[f.line - 1]
    assert row[0] == f.name
    xy = np.array(row[2:], dtype=float).reshape(68, 2)
    assert np.array_equal(~f.available, np.all(xy == 0, axis=1))


# ------------------------------------------------------------------------------------------
# Bad input: one warning line naming file and line, the face skipped and counted
# ------------------------------------------------------------------------------------------

def _write(tmp_path, rows, header=None):
    header = header or ["name", "tag"] + [f"{c}{k:02d}" for k in range(68) for c in "xy"]
    p = tmp_path / "muct.csv"
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return p


def _good_row(name="i000qa-fn"):
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(150, 330, 68), rng.uniform(250, 500, 68)])
    return [name, "0"] + [f"{v:.1f}" for v in xy.ravel()]


@pytest.mark.parametrize("mutate, reason", [
    (lambda r: r[:-1], "137 columns, the header has 138"),
    (lambda r: r[:5] + ["abc"] + r[6:], "y01 'abc' is not a number"),
    (lambda r: ["face-0001"] + r[1:], "does not follow the MUCT naming"),
    (lambda r: r[:2] + ["0"] * 124 + r[126:], "only 5 of the 47 points"),
    (lambda r: r[:2] + ["999", "20"] + r[4:], "lies outside the 480 x 640 image"),
])
def test_bad_row_is_skipped_with_one_warning(tmp_path, mutate, reason):
    good, other = _good_row("i000qa-fn"), _good_row("i002qa-mn")
    path = _write(tmp_path, [good, mutate(other)])
    lines = []
    data = read_muct(path, warn=lines.append)
    assert [f.name for f in data.faces] == ["i000qa-fn"]
    assert len(data.skipped) == 1 and len(lines) == 1
    assert lines[0].startswith(f"{path}:3: skipping row") and reason in lines[0]
    assert data.skipped[0].line == 3


def test_duplicate_name_is_skipped(tmp_path):
    path = _write(tmp_path, [_good_row(), _good_row()])
    lines = []
    data = read_muct(path, warn=lines.append)
    assert len(data.faces) == 1 and len(lines) == 1 and "already given on line 2" in lines[0]


def test_header_without_a_column_is_an_input_error(tmp_path):
    header = ["name", "tag"] + [f"{c}{k:02d}" for k in range(68) for c in "xy"]
    header.remove("x10")
    path = _write(tmp_path, [_good_row()[:-1]], header=header)
    with pytest.raises(InputError, match=r"muct.csv:1: MUCT header lacks the column\(s\) x10"):
        read_muct(path)


def test_no_usable_face_is_an_input_error(tmp_path):
    path = _write(tmp_path, [["bad-name"] + _good_row()[1:]])
    with pytest.raises(InputError, match="no usable face"):
        read_muct(path, warn=lambda m: None)
    with pytest.raises(InputError, match="MUCT landmark file not found"):
        read_muct(tmp_path / "nope.csv")


# ------------------------------------------------------------------------------------------
# candidefit evaluate muct
# ------------------------------------------------------------------------------------------

SMALL = ["i000qa-fn", "ir000qa-fn", "i000qb-fn", "i000ra-fn", "i000rb-fn",
         "i002qa-mn", "ir002qa-mn", "i002qb-mn", "i002ra-mn", "i002rb-mn"]


def _small_file(tmp_path, extra_rows=()):
    """10 real MUCT rows (2 subjects x 2 sessions, cameras a and b, 2 mirrors), plus extras."""
    if not MUCT.is_file():
        pytest.skip(f"MUCT landmarks {MUCT} not found")
    with MUCT.open(newline="") as fh:
        rows = list(csv.reader(fh))
    by = {r[0]: r for r in rows[1:]}
    path = tmp_path / "small.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(rows[0])
        w.writerows([by[n] for n in SMALL])
        w.writerows(extra_rows)
    return path, by


def test_cli_small_muct_run_gives_the_keys_with_sane_values(tmp_path, capsys):
    from candidefit.cli.app import app

    _, by = _small_file(tmp_path)
    path, _ = _small_file(tmp_path, [["i004qa-mn", "0"] + by["i004qa-mn"][2:-1] + ["x"]])
    app(args=["evaluate", "muct", "--muct", str(path), "--jobs", "1", "--json"], standalone_mode=False)
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    warn = [ln for ln in cap.err.splitlines() if ln.startswith("candidefit: warning: ")]
    assert len(warn) == 1 and f"{path}:12: skipping row (i004qa-mn)" in warn[0] and "y67 'x'" in warn[0]
    assert d["faces"] == 10 and d["skipped"] == 1 and d["failed"] == 0 and d["fits"] == 90
    assert set(d["variants"]) == {"A6", "A6-WP", "A", "A-WP", "WP-S", "DLT", "DLT-S", "DLT-lambda", "DLT-S-lambda"}
    for v, s in d["variants"].items():
        for key in ("mse_px2", "mse_px2_median", "e_flip_mean", "e_flip_trial_fraction", "identity_icc",
                    "rig_yaw_sd_deg", "mirror_yaw_deg_median"):
            assert key in s, (v, key)
        assert 0.5 < s["mse_px2"] < 60 and s["mse_px2_median"] <= s["mse_px2_p90"]
        assert 0 <= s["e_flip_trial_fraction"] <= 1 and s["e_flip_mean"] >= 0
        assert s["identity_icc"] is None or -1e-9 <= s["identity_icc"] <= 1 + 1e-9
        assert 0 <= s["rig_yaw_sd_deg"] < 20
        assert 0 <= s["mirror_yaw_deg_median"] < 5  # the same face mirrored: the same |yaw|
    ours = d["variants"]["DLT-S-lambda"]
    assert ours["e_flip_trial_fraction"] == 0.0 and ours["estimated_animation_units"] == 48
    assert ours["identity_icc"] is not None
    assert ours["mirror_yaw_deg_median"] < 1.0  # the mirror target, on these faces
    pp = d["paper_protocol"]
    assert pp["faces"] == 2 and pp["face_names"] == ["i000qa-fn", "i002qa-mn"]
    assert pp["variants"]["A6-WP"]["paper_mse_px2"] == 98.95 and pp["estimable"]["animation_units"] == 48
    assert pp["reduction"]["paper_mse_reduction_pct"] == pytest.approx(90.48, abs=0.01)
    assert set(d["cameras"]) == {"a", "b"} and d["frontal"]["faces"] == 4
    assert d["targets"]["fold_free_all"]["met"] is True
    assert d["targets"]["time_5000_faces_9_variants_jobs2"]["met"] is None  # not the full run
    rig = d["consistency"]["DLT-S-lambda"]["rig"]["pairs"]["a-b"]
    assert rig["shots"] == 4 and 5 < abs(rig["yaw_diff_mean_deg"]) < 60  # camera b is to the side


def test_too_few_points_depends_on_the_variants(tmp_path, model):
    """A face with 5 paired points can be fitted by a weak-perspective variant, not by DLT."""
    from candidefit.evaluation.protocol import EvaluationConfig, run_evaluation

    path, by = _small_file(tmp_path)
    row = by["i004qa-mn"]
    xy = np.array(row[2:], dtype=float).reshape(68, 2)
    keep = [27, 29, 48, 54, 41]  # eye corners, mouth corners, nose base
    xy[[k for k in range(68) if k not in keep]] = 0
    with path.open("a", newline="") as fh:
        csv.writer(fh).writerow(row[:2] + [f"{v:g}" for v in xy.ravel()])
    warned = []
    r = run_evaluation(EvaluationConfig(data="muct", muct=path, variants=("A6-WP",), subset="frontal"),
                       model, warn=warned.append)
    assert r.summary["faces"] == 5 and r.summary["skipped"] == 0 and warned == []
    r = run_evaluation(EvaluationConfig(data="muct", muct=path, variants=("A6-WP", "DLT"), subset="frontal"),
                       model, warn=warned.append)
    assert r.summary["faces"] == 4 and r.summary["skipped"] == 1
    assert len(warned) == 1 and "only 5 of the 47 points" in warned[0] and "at least 6" in warned[0]


def test_more_faces_asked_than_there_are_is_one_warning_and_records_the_count_used(tmp_path, model):
    """``faces=6`` on the 4 frontal faces of the small file: the 4 are evaluated, one warning line
    says so, and the config records 4; ``faces=4`` and ``faces=3`` warn nothing."""
    from candidefit.evaluation.protocol import EvaluationConfig, run_evaluation

    path, _ = _small_file(tmp_path)
    for asked, used in ((6, 4), (4, 4), (3, 3)):
        warned: list[str] = []
        r = run_evaluation(EvaluationConfig(data="muct", muct=path, variants=("A6-WP",), subset="frontal",
                                            faces=asked), model, warn=warned.append)
        assert r.summary["faces"] == used and r.summary["config"]["faces"] == used and r.config.faces == used
        expect = [f"faces: only 4 in subset frontal of {path} (6 asked); all 4 are evaluated"] if asked > used else []
        assert warned == expect and r.summary["warnings"] == expect
        made_by = (r.summary["candidefit_version"], r.summary["model_fingerprint"])
        assert made_by == (candidefit.__version__, model.fingerprint)


def test_the_identity_transfer_is_a_progress_phase_of_its_own(tmp_path, model):
    """With the three other cameras of shot i000q the small file holds one whole shot: after the
    faces' progress, the identity transfer's own (issue 23 ran it unreported after "100%")."""
    from candidefit.evaluation.protocol import EvaluationConfig, run_evaluation

    _, by = _small_file(tmp_path)
    path, _ = _small_file(tmp_path, [by[f"i000q{c}-fn"] for c in "cde"])
    calls: list[tuple] = []
    r = run_evaluation(EvaluationConfig(data="muct", muct=path, variants=("A6-WP",)), model,
                       lambda *args: calls.append(args))
    assert calls == [(k, 13) for k in range(1, 14)] + [(1, 1, "identity transfer")]
    assert r.summary["identity_transfer"]["shots"] == 1 and r.summary["identity_transfer"]["overall"]["faces"] == 5


def test_muct_options_are_checked(tmp_path):
    from candidefit.cli.common import cli_message
    from candidefit.evaluation.protocol import EvaluationConfig

    # the library names the Python argument; the command line's message names the flag
    with pytest.raises(InputError, match="^.*none.csv: muct: MUCT landmark file not found$") as exc:
        EvaluationConfig(data="muct", muct=tmp_path / "none.csv").validated()
    assert exc.value.param == "muct"
    assert cli_message(exc.value).endswith("none.csv: --muct: MUCT landmark file not found")
    if hasattr(os, "mkfifo"):  # the check of every reader: a FIFO is named as one, not as missing
        os.mkfifo(tmp_path / "pipe.csv")
        with pytest.raises(InputError) as exc:
            EvaluationConfig(data="muct", muct=tmp_path / "pipe.csv").validated()
        assert cli_message(exc.value) == (f"{tmp_path / 'pipe.csv'}: --muct: is a FIFO (named pipe), "
                                          "not a MUCT landmark file")
    with pytest.raises(InputError, match="^subset must be one of") as exc:
        EvaluationConfig(data="muct", subset="side").validated()
    assert cli_message(exc.value).startswith("--subset must be one of")
    with pytest.raises(InputError, match="^faces must be a whole number") as exc:
        EvaluationConfig(data="muct", faces=0).validated()
    assert cli_message(exc.value) == "--faces must be a whole number >= 1, got 0"
    with pytest.raises(InputError, match="^landmarks must be muct68 for MUCT data, got all$") as exc:
        EvaluationConfig(data="muct", landmarks="all").validated()
    assert cli_message(exc.value) == "--landmarks must be muct68 for MUCT data, got all"
    if MUCT.is_file():
        c = EvaluationConfig(data="muct", muct=MUCT).validated()
        assert c.landmarks == "muct68" and not c.sweeps


def test_muct_report_files(tmp_path, model):
    pytest.importorskip("matplotlib")
    from candidefit.evaluation.protocol import EvaluationConfig, run_evaluation
    from candidefit.evaluation.report import write_report

    path, _ = _small_file(tmp_path)
    r = run_evaluation(EvaluationConfig(data="muct", muct=path, variants=("A6-WP", "DLT-S-lambda")), model)
    written = write_report(r, tmp_path / "out")
    assert {p.name for p in written} == {"distributions.png", "cameras.png", "consistency.png", "report.md",
                                         "results.json", "records.csv"}
    md = (tmp_path / "out" / "report.md").read_text()
    assert "Paper protocol: 2 frontal faces" in md and "98.95" in md and "Rig consistency" in md
    assert "## Targets (DLT-S-lambda)" in md and "time_5000" not in md  # the time target is the full run's
    assert not {"issue", "MISSED"} & set(md.split())
    with (tmp_path / "out" / "records.csv").open() as fh:
        rec = list(csv.DictReader(fh))
    assert len(rec) == 20 and "yaw" in rec[0] and "shape" not in rec[0]


def test_output_without_matplotlib_is_refused_before_the_run(tmp_path, monkeypatch):
    import importlib.util

    from candidefit.cli.app import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a))
    path, _ = _small_file(tmp_path)
    rc = main(["evaluate", "muct", "--muct", str(path), "-o", str(tmp_path / "out")])
    assert rc == 2 and not (tmp_path / "out").exists()
