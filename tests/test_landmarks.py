"""Tests of candidefit.fit.schemes: schemes, scheme CSV files, landmark readers and writer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from candidefit.errors import InputError
from candidefit.fit.scheme_csv import read_scheme_csv, scheme_csv_text, write_scheme_csv
from candidefit.fit.schemes import (
    IBUG49_FROM_IBUG68,
    IBUG68_NAMES,
    SCHEME_NAMES,
    LandmarkScheme,
    all_vertices,
    get_scheme,
    ibug49,
    ibug68,
    muct68,
)
from candidefit.io.landmarks import (
    format_pts,
    inter_ocular_distance,
    read_landmarks,
    write_pts,
)
from candidefit.model.lookup import load_model

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
IMAGES = SHARED / "images"
SHARED_TABLE = SHARED / "landmarks" / "ibug68_to_candide3.csv"


@pytest.fixture(scope="module")
def model():
    return load_model()


# ------------------------------------------------------------------------------------------
# schemes
# ------------------------------------------------------------------------------------------

def test_ibug68_counts():
    s = ibug68()
    assert s.n_points == 68 and len(s) == 50 and s.n_pairs == 50
    assert int(s.contour.sum()) == 9
    np.testing.assert_array_equal(s.point_indices[s.contour], [0, 2, 4, 7, 8, 9, 12, 14, 16])
    assert len(s.point_names) == 68 and s.point_names[36] == "right eye outer corner"
    assert len(set(s.vertex_indices.tolist())) == 50  # no vertex used twice


def test_ibug68_vertices_used_and_in_range(model):
    s = ibug68()
    assert s.vertex_indices.min() >= 0 and s.vertex_indices.max() < model.n_vertices
    assert np.isin(s.vertex_indices, model.used_vertices).all()


def test_ibug68_left_right_symmetry(model):
    s, V = ibug68(), model.vertices
    x = {p: V[v, 0] for p, v in zip(s.point_indices.tolist(), s.vertex_indices.tolist(), strict=True)}
    assert x[36] < 0 < x[45]  # outer eye corners: subject's right eye has negative model x
    assert x[39] < 0 < x[42] and x[48] < 0 < x[54] and x[17] < 0 < x[26] and x[0] < 0 < x[16]
    # every pair of mirror points maps to a mirror pair of vertices (CANDIDE-3 is symmetric)
    mirror = {0: 16, 2: 14, 4: 12, 7: 9, 17: 26, 19: 24, 21: 22, 31: 35, 36: 45, 37: 44, 38: 43,
              39: 42, 40: 47, 41: 46, 48: 54, 49: 53, 50: 52, 59: 55, 60: 64, 61: 63, 67: 65}
    for a, b in mirror.items():
        va, vb = V[s.vertex_of(a)], V[s.vertex_of(b)]
        np.testing.assert_allclose(va * [-1, 1, 1], vb, atol=1e-9, err_msg=f"points {a}, {b}")
        assert va[0] < 0, f"point {a} is on the subject's right"
    for p in (8, 28, 30, 33, 51, 57, 62, 66):  # midline points
        assert V[s.vertex_of(p), 0] == 0.0


def test_ibug68_semantics(model):
    """Vertical order and the eyelid/lip vertices the animation units move."""
    s, V, A = ibug68(), model.vertices, model.A.reshape(model.n_vertices, 3, -1)
    y = lambda p: V[s.vertex_of(p), 1]  # noqa: E731
    assert y(19) > y(37) > y(36) > y(41) > y(30) > y(33) > y(51) > y(62) >= y(66) > y(57) > y(8)
    assert V[s.vertex_of(30), 2] == V[:, 2].max()  # nose tip is the frontmost vertex
    # upper-lid points move down and lower-lid points up with "Eyes closed" (lid margins)
    k = model.animation_unit_index("AUV6")
    for p in (37, 38, 43, 44):
        assert A[s.vertex_of(p), 1, k] < 0
    for p in (40, 41, 46, 47):
        assert A[s.vertex_of(p), 1, k] > 0
    # lower inner lip moves with jaw drop, upper inner lip does not
    k = model.animation_unit_index("AUV11")
    for p in (65, 66, 67):
        assert A[s.vertex_of(p), 1, k] < 0
    for p in (61, 62, 63):
        assert A[s.vertex_of(p), 1, k] == 0


def test_ibug49():
    s = ibug49()
    assert s.n_points == 49 and len(s) == 39 and not s.contour.any()
    assert len(IBUG49_FROM_IBUG68) == 49 and 60 not in IBUG49_FROM_IBUG68 and 64 not in IBUG49_FROM_IBUG68
    full = ibug68()
    for p49, v in zip(s.point_indices.tolist(), s.vertex_indices.tolist(), strict=True):
        assert full.vertex_of(IBUG49_FROM_IBUG68[p49]) == v
    assert s.point_names[0] == IBUG68_NAMES[17]
    lm68 = np.arange(68 * 2, dtype=float).reshape(68, 2)
    f49, v49 = lm68[list(IBUG49_FROM_IBUG68)][s.point_indices], s.vertex_indices
    inner = full.without_contour()
    f68, v68 = lm68[inner.point_indices], inner.vertex_indices
    keep = ~np.isin(v68, [88, 89])
    np.testing.assert_array_equal(f49, f68[keep])
    np.testing.assert_array_equal(v49, v68[keep])


def test_all_vertices(model):
    s = all_vertices(model)
    assert s.n_points == 104 == len(s) and not s.contour.any()
    np.testing.assert_array_equal(s.vertex_indices, model.used_vertices)
    np.testing.assert_array_equal(s.point_indices, np.arange(104))
    assert get_scheme("all", model) == s


def test_without_contour():
    s = ibug68()
    nc = s.without_contour()
    assert len(nc) == 41 and not nc.contour.any() and nc.n_points == 68
    np.testing.assert_array_equal(nc.point_indices, s.point_indices[~s.contour])


def test_edge_pairs_interpolate_points_and_unit_rows(model, tmp_path):
    """A pair between two vertices: its model point is (1 − t)·v_a + t·v_b, its unit rows the same
    mix, and it survives restricted / without_contour / a CSV file; t = 0 is the plain vertex pair."""
    s = LandmarkScheme("e", 4, [0, 1, 2, 3], [62, 53, 85, 10], [True, False, False, True],
                       edge_vertices=[62, 56, 8, 10], edge_t=[0.0, 0.25, 0.5, 0.0])
    assert s.has_edge_pairs and s.edge_t.tolist() == [0.0, 0.25, 0.5, 0.0]
    v = model.vertices
    X = s.pair_points(v)
    np.testing.assert_allclose(X[1], 0.75 * v[53] + 0.25 * v[56])
    np.testing.assert_allclose(X[2], 0.5 * (v[85] + v[8]))
    np.testing.assert_array_equal(X[[0, 3]], v[[62, 10]])
    p = np.random.default_rng(1).normal(size=model.A.shape[1])
    moved = (v.ravel() + model.A @ p).reshape(-1, 3)
    np.testing.assert_allclose((s.pair_rows(model.A) @ p).reshape(-1, 3), s.pair_points(moved) - X, atol=1e-12)
    r = s.restricted(np.array([True, True, False, True]))
    assert r.edge_vertices.tolist() == [62, 56, 10] and r.edge_t.tolist() == [0.0, 0.25, 0.0]
    assert s.without_contour().edge_t.tolist() == [0.25, 0.5]
    (tmp_path / "e.csv").write_text(scheme_csv_text(s))
    back = read_scheme_csv(tmp_path / "e.csv", model)  # the same pairs (its names: empty, not None)
    assert back.edge_vertices.tolist() == s.edge_vertices.tolist() and back.edge_t.tolist() == s.edge_t.tolist()
    assert back.contour.tolist() == s.contour.tolist() and back.vertex_indices.tolist() == s.vertex_indices.tolist()
    plain = LandmarkScheme("e", 4, [0, 1, 2, 3], [62, 53, 85, 10], [True, False, False, True])
    assert s != plain and not plain.has_edge_pairs and plain.edge_vertices.tolist() == [62, 53, 85, 10]
    # all weights 0: the same scheme (and fingerprint) as the plain one
    assert LandmarkScheme("e", 4, [0, 1, 2, 3], [62, 53, 85, 10], [True, False, False, True],
                          edge_vertices=[62, 56, 8, 10], edge_t=np.zeros(4)) == plain


@pytest.mark.parametrize("kw, match", [
    (dict(edge_vertices=[1, 2]), "together"),
    (dict(edge_vertices=[1, 2], edge_t=[0.0, 1.5]), r"edge_t must be in \[0, 1\]"),
    (dict(edge_vertices=[1, 2], edge_t=[0.5, 0.0]), "contour pair must sit at its vertex"),
    (dict(edge_vertices=[1], edge_t=[0.5]), "one entry per pair"),
    (dict(edge_vertices=[-1, 2], edge_t=[0.0, 0.5]), "negative edge vertex"),
])
def test_edge_pair_errors_name_the_scheme(kw, match):
    with pytest.raises(ValueError, match=match) as exc:
        LandmarkScheme("bad", 2, [0, 1], [5, 6], [True, False], **kw)
    assert "'bad'" in str(exc.value)


def test_get_scheme_names():
    assert get_scheme("ibug68") == ibug68()
    assert get_scheme("IBUG49") == ibug49()
    with pytest.raises(InputError, match="^scheme must be one of ibug68, .* got 'ibug70'$") as exc:
        get_scheme("ibug70")
    assert exc.value.param == "scheme"
    for bad in (None, 68.0):  # not a name nor a path
        with pytest.raises(InputError, match="^scheme must be a scheme name") as exc:
            get_scheme(bad)
        assert exc.value.param == "scheme"


def test_a_bad_scheme_file_names_the_file_and_the_scheme_argument(tmp_path):
    bad = tmp_path / "s.csv"
    bad.write_text("point,vertex\n0,x\n")
    with pytest.raises(InputError) as exc:
        get_scheme(bad)
    assert exc.value.param == "scheme" and exc.value.path == str(bad) and exc.value.line == 2
    with pytest.raises(InputError) as exc:
        get_scheme(tmp_path / "missing.csv")
    assert exc.value.param == "scheme" and exc.value.path == str(tmp_path / "missing.csv")


def test_get_scheme_shared_csv(model):
    s = get_scheme(SHARED_TABLE, model)
    assert s.n_points == 68 and len(s) == 46
    assert s.vertex_of(31) == 59 and ibug68().vertex_of(31) == 112  # the uncorrected table


def _write(tmp_path, name, text, mode="w"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, newline="")
    return p


def test_scheme_csv_contour_column(tmp_path, model):
    p = _write(tmp_path, "mine.csv", "# my scheme\npoint,vertex,contour\n0,62,1\n36,53,0\n45,20,false\n")
    s = get_scheme(str(p), model)
    assert s.name == "mine" and s.n_points == 46 and len(s) == 3
    np.testing.assert_array_equal(s.contour, [True, False, False])


@pytest.mark.parametrize("text, line, match", [
    ("point,vertex\n1,2\n3,x\n", 3, "not an integer"),
    ("point,vertex\n1,2\n3,113\n", 3, "out of range"),
    ("point,vertex\n1,2\n3,-1\n", 3, "out of range"),
    ("point,vertex\n1,2\n2,3\n\n1,5\n", 5, "listed twice"),
    ("point,vertex\n1,2,3\n", 2, "expected 2 columns"),
    ("point,vertex\n1,4\n", 2, "used by no triangle"),
    ("point,vertex,contour\n1,2,maybe\n", 2, "contour"),
    ("a,b\n1,2\n", 1, "header"),
    ("point,vertex\n-1,2\n", 2, "negative"),
])
def test_scheme_csv_errors(tmp_path, model, text, line, match):
    p = _write(tmp_path, "bad.csv", text)
    with pytest.raises(InputError, match=match) as ei:
        get_scheme(p, model)
    assert ei.value.path == str(p) and ei.value.line == line
    assert str(ei.value).startswith(f"{p}:{line}: ")


def test_muct68_round_trips_through_a_scheme_csv_with_its_ten_edge_pairs(tmp_path, model):
    """write_scheme_csv -> --scheme FILE: the same scheme (name, points, pairs, contour, names, the
    ten pairs between two vertices with their exact t)."""
    s = muct68()
    assert int(np.count_nonzero(s.edge_t)) == 10
    path = write_scheme_csv(s, tmp_path / "muct68.csv")
    back = get_scheme(str(path), model)
    assert back == s and back.fingerprint == s.fingerprint
    np.testing.assert_array_equal(back.edge_vertices, s.edge_vertices)
    np.testing.assert_array_equal(back.edge_t, s.edge_t)  # exact: edge_t written with all its digits
    rows = path.read_text().splitlines()
    assert rows[0] == "point,vertex,contour,edge_vertex,edge_t,name"
    assert "46,76,0,59,0.35,left nostril" in rows and len(rows) == 1 + 68  # 47 pairs, 21 points without a vertex
    # the pairs' points land where the built-in puts them
    np.testing.assert_allclose(back.pair_points(model.vertices), s.pair_points(model.vertices), rtol=0, atol=0)


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_every_built_in_scheme_round_trips_through_csv(tmp_path, model, name):
    s = get_scheme(name, model)
    (tmp_path / f"{s.name}.csv").write_text(scheme_csv_text(s))
    assert read_scheme_csv(tmp_path / f"{s.name}.csv", model) == s


def test_scheme_csv_edge_columns(tmp_path, model):
    """A hand-written file with the optional columns: a pair between two vertices, one at its
    vertex (both cells empty), a named point without a vertex."""
    p = _write(tmp_path, "mine.csv", "point,vertex,edge_vertex,edge_t,name\n0,53,56,0.25,corner\n"
                                     "1,20,,,other\n3,,,,tip\n")
    s = get_scheme(p, model)
    assert (s.n_points, len(s), s.point_names) == (4, 2, ("corner", "other", "", "tip"))
    assert s.edge_vertices.tolist() == [56, 20] and s.edge_t.tolist() == [0.25, 0.0]


@pytest.mark.parametrize("text, line, match", [
    ("point,vertex,edge_vertex,edge_t\n1,53,56,1.5\n", 2, r"edge_t must be in \[0, 1\]"),
    ("point,vertex,edge_vertex,edge_t\n1,53,56,-0.1\n", 2, r"edge_t must be in \[0, 1\]"),
    ("point,vertex,edge_vertex,edge_t\n0,20,,\n1,53,56,x\n", 3, "edge_t 'x' is not a number"),
    ("point,vertex,edge_vertex,edge_t\n1,53,113,0.5\n", 2, "edge_vertex 113 out of range"),
    ("point,vertex,edge_vertex,edge_t\n1,53,4,0.5\n", 2, "edge_vertex 4 is used by no triangle"),
    ("point,vertex,edge_vertex,edge_t\n1,53,53,0.5\n", 2, "edge_vertex 53 is the pair's vertex itself"),
    ("point,vertex,edge_vertex,edge_t\n1,53,56,\n", 2, "must both be given"),
    ("point,vertex,contour,edge_vertex,edge_t\n1,62,1,61,0.5\n", 2, "contour point must sit at its vertex"),
    ("point,vertex,contour,edge_vertex,edge_t\n1,,0,61,0.5\n", 2, "without a vertex"),
    ("point,vertex,edge_vertex\n1,53,56\n", 1, "both 'edge_vertex' and 'edge_t'"),
])
def test_scheme_csv_edge_errors_name_file_and_line(tmp_path, model, text, line, match):
    p = _write(tmp_path, "bad.csv", text)
    with pytest.raises(InputError, match=match) as ei:
        get_scheme(p, model)
    assert ei.value.path == str(p) and ei.value.line == line
    assert str(ei.value).startswith(f"{p}:{line}: ") and "\n" not in str(ei.value)


def test_scheme_csv_missing_and_empty(tmp_path, model):
    with pytest.raises(InputError, match="not found"):
        get_scheme(tmp_path / "nope.csv", model)
    with pytest.raises(InputError, match="empty"):
        get_scheme(_write(tmp_path, "e.csv", ""), model)
    with pytest.raises(InputError, match="no pairs"):
        get_scheme(_write(tmp_path, "h.csv", "point,vertex\n"), model)


# ------------------------------------------------------------------------------------------
# landmark files
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["einstein.pts", "image_0010.pts"])
def test_shared_pts(name):
    lm = read_landmarks(IMAGES / name, n_points=68)
    assert lm.shape == (68, 2) and lm.dtype == np.float64 and np.isfinite(lm).all()
    # outer eye corners well apart; subject's right eye (36) is left of the left eye (45) in the image
    assert lm[36, 0] < lm[45, 0] and inter_ocular_distance(lm) > 20


def test_einstein_first_point():
    lm = read_landmarks(IMAGES / "einstein.pts")
    np.testing.assert_allclose(lm[0], [357.417253, 308.455774])
    np.testing.assert_allclose(lm[-1], [400.650249, 350.577847])


def test_inter_ocular_distance():
    lm = np.zeros((68, 2))
    lm[36], lm[45] = [10, 20], [13, 24]
    assert inter_ocular_distance(lm) == 5.0
    np.testing.assert_allclose(inter_ocular_distance(np.stack([lm, 2 * lm])), [5.0, 10.0])
    with pytest.raises(InputError):
        inter_ocular_distance(np.zeros((49, 2)))


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 80), st.just(2)), elements=finite))
def test_pts_round_trip(tmp_path_factory, lm):
    p = tmp_path_factory.mktemp("rt") / "x.pts"
    write_pts(p, lm)
    np.testing.assert_array_equal(read_landmarks(p, n_points=len(lm)), lm)
    assert not [q for q in p.parent.iterdir() if q.name != "x.pts"]  # no temporary left behind


def test_write_pts_rejects_bad_arrays(tmp_path):
    for bad in (np.zeros((3, 3)), np.array([[0.0, np.nan]]), np.zeros((0, 2))):
        with pytest.raises(InputError):
            write_pts(tmp_path / "b.pts", bad)
    assert not list(tmp_path.iterdir())


def test_pts_lenient_whitespace_crlf(tmp_path):
    p = _write(tmp_path, "a.pts", "version:1\r\n  n_points:   3 \r\n\r\n{\r\n 1  2\r\n3\t4\r\n5 6 \r\n}\r\n\r\n")
    np.testing.assert_array_equal(read_landmarks(p), [[1, 2], [3, 4], [5, 6]])


def test_csv_variants(tmp_path):
    want = [[1.5, 2.0], [3.0, 4.0], [5.0, 6.0]]
    for text in ("1.5,2\n3,4\n5,6\n", "x,y\n1.5,2\n3,4\n5,6\n", "index,x,y\n2,5,6\n0,1.5,2\n1,3,4\n",
                 "2,5,6\r\n0,1.5,2\r\n1,3,4\r\n", "# c\n\nx, y\n1.5, 2\n3, 4\n5, 6\n"):
        np.testing.assert_array_equal(read_landmarks(_write(tmp_path, "a.csv", text)), want)


def test_json_variants(tmp_path):
    want = [[1.5, 2.0], [3.0, 4.0]]
    for obj in (want, {"landmarks": want}, {"points": want, "image": "x.jpg"}):
        p = _write(tmp_path, "a.json", json.dumps(obj, indent=1))
        np.testing.assert_array_equal(read_landmarks(p, n_points=2), want)


PTS_OK = "version: 1\nn_points: 3\n{\n1 2\n3 4\n5 6\n}\n"


@pytest.mark.parametrize("name, text, line, match", [
    ("a.pts", "version: 1\nn_points: 3\n1 2\n3 4\n5 6\n}\n", 3, "missing '{'"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\n3 4\n5 6\n", 6, "missing '}'"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", 6, "n_points: 3"),
    ("a.pts", "version: 1\nn_points: 2\n{\n1 2\n3 4\n5 6\n}\n", 6, "more points"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\n3 x\n5 6\n}\n", 5, "not a number"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\n3 nan\n5 6\n}\n", 5, "not finite"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\ninf 4\n5 6\n}\n", 5, "not finite"),
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\n3 4 7\n5 6\n}\n", 5, "3 fields"),
    ("a.pts", "version: 1\nn_points: three\n{\n}\n", 2, "not an integer"),
    ("a.pts", "version: 1\n{\n1 2\n}\n", 2, "missing 'n_points:'"),
    ("a.pts", PTS_OK + "7 8\n", 8, "after the closing"),
    ("a.pts", "", 1, "empty"),
    ("a.pts", "  \n\n", 1, "empty"),
    ("a.pts", b"version: 1\nn_points: 1\n{\n\x00\x01\x02\n}\n", 4, "binary"),
    ("a.pts", b"\x89PNG\r\n\x1a\n\xff\xfe", 1, "binary|UTF-8"),
    ("a.csv", "1,2\n3,4,5\n", 2, "columns"),
    ("a.csv", "x,y\n1,2\n3\n", 3, "columns"),
    ("a.csv", "x,y\n1,2\n3,abc\n", 3, "not a number"),
    ("a.csv", "1,2\nNaN,4\n", 2, "not finite"),
    ("a.csv", "1,2\n-inf,4\n", 2, "not finite"),
    ("a.csv", "index,x,y\n0,1,2\n0,3,4\n", 3, "listed twice"),
    ("a.csv", "index,x,y\n0,1,2\n5,3,4\n", 3, r"^.*a\.csv:3: point index 1 missing: 2 points have the indices "
                                             r"0\.\.1 \(0-based\), but this line has 5$"),
    ("a.csv", "index,x,y\n1,1,2\n2,3,4\n", 3, r"point index 0 missing: .* but this line has 2 \(1-based indices\? "
     r"number them from 0\)$"),  # 1-based
    ("a.csv", "x,y\n", 1, "no points"),
    ("a.csv", "1\n2\n", 1, "columns"),
    ("a.csv", "611.284152;272.773913\n", 1, r"^.*a\.csv:1: landmark CSV rows must be comma-separated, found "
                                          r"numbers separated by ';': '611\.284152;272\.773913'$"),
    ("a.csv", "# tabs\n1\t2\n3\t4\n", 2, r"comma-separated, found numbers separated by '\\t'"),
    ("a.json", "[[1, 2],\n [3, 4],\n [5]]", 3, r"must be \[x, y\]"),
    ("a.json", "[[1, 2],\n [3, \"4\"]]", 2, "not a number"),
    ("a.json", "[[1, 2],\n [NaN, 4]]", 2, "not finite"),
    ("a.json", "[[1, 2],\n [Infinity, 4]]", 2, "not finite"),
    ("a.json", "[[1, 2],\n [3, true]]", 2, "not a number"),
    ("a.json", "[[1, 2],\n [3, 4]\n", 3, "invalid JSON"),
    ("a.json", "{\"image\": 1,\n \"landmarks\": [\n  [1, 2],\n  [3, 4, 5, 6]]}", 4, r"must be \[x, y\]"),
    ("a.json", "{\"image\": 1}", 1, "no 'landmarks'"),
    ("a.json", "\n{\"points\": 3}", 2, "JSON list"),
    ("a.json", "[]", 1, "empty landmark list"),
])
def test_malformed_files(tmp_path, name, text, line, match):
    p = _write(tmp_path, name, text)
    with pytest.raises(InputError, match=match) as ei:
        read_landmarks(p)
    assert ei.value.path == str(p)
    assert ei.value.line == line, str(ei.value)


@pytest.mark.parametrize("name, text, line", [
    ("a.pts", PTS_OK, 2),
    ("a.csv", "x,y\n1,2\n3,4\n5,6\n", 4),
    ("a.json", "[[1, 2],\n [3, 4],\n [5, 6]]", 3),
])
def test_n_points_mismatch(tmp_path, name, text, line):
    p = _write(tmp_path, name, text)
    assert read_landmarks(p, n_points=3).shape == (3, 2)
    with pytest.raises(InputError, match="expected 68 landmarks, the file has 3") as ei:
        read_landmarks(p, n_points=68)
    assert ei.value.path == str(p) and ei.value.line == line
    with pytest.raises(InputError, match="expected 2 landmarks") as ei:
        read_landmarks(p, n_points=2)
    assert ei.value.line is not None


def test_unknown_extension_and_missing_file(tmp_path):
    p = _write(tmp_path, "a.txt", PTS_OK)
    with pytest.raises(InputError, match="unknown landmark file type '.txt'") as ei:
        read_landmarks(p)
    assert ei.value.path == str(p)
    with pytest.raises(InputError, match="landmark file not found") as ei:
        read_landmarks(tmp_path / "missing.pts")
    assert ei.value.path == str(tmp_path / "missing.pts")
    with pytest.raises(InputError, match="directory"):
        read_landmarks(_mkdir(tmp_path / "d.pts"))


def _mkdir(p):
    p.mkdir()
    return p


def test_format_pts_text():
    assert format_pts([[1.0, 2.5]]) == "version: 1\nn_points: 1\n{\n1.0 2.5\n}\n"


def _variant(model, path, n=None, triangles=None, n_units=None):
    """A valid model file that is not CANDIDE-3: fewer vertices, other triangles, fewer units."""
    from candidefit.model.candide import CandideModel
    from candidefit.model.wfm import read_wfm, write_wfm

    n = model.n_vertices if n is None else n
    tri = model.triangles[np.all(model.triangles < n, axis=1)] if triangles is None else triangles
    k = model.n_animation_units if n_units is None else n_units
    m = CandideModel(model.vertices[:n], tri, model.shape_units[: 3 * n], model.animation_units[: 3 * n, :k],
                     model.shape_unit_names, model.animation_unit_names[:k], model.animation_unit_fap_units[:k])
    return read_wfm(write_wfm(m, path))


def test_a_model_without_the_schemes_vertices_is_refused_naming_the_file(model, tmp_path):
    small = _variant(model, tmp_path / "small.wfm", n=100)
    with pytest.raises(InputError, match="the model has 100 vertices, but landmark scheme 'ibug68' pairs "
                                         r"point \d+ with vertex 1\d\d") as ei:
        get_scheme("ibug68", small)
    assert ei.value.path == str(tmp_path / "small.wfm")
    assert len(get_scheme("all", small)) == small.used_vertices.size  # its own vertices are fine
    bare = _variant(model, tmp_path / "bare.wfm", triangles=np.zeros((0, 3), int))
    with pytest.raises(InputError, match="which no triangle of the model uses") as ei:
        get_scheme("ibug49", bare)
    assert ei.value.path == str(tmp_path / "bare.wfm")
    with pytest.raises(InputError, match="no triangles"):
        get_scheme("all", bare)


def test_unknown_unit_names_the_model_file(model, tmp_path):
    few = _variant(model, tmp_path / "few.wfm", n_units=3)
    with pytest.raises(InputError, match=r"unknown animation unit 'AUV3' \(the model has 3 animation units") as ei:
        few.animation_unit_index("AUV3")
    assert ei.value.path == str(tmp_path / "few.wfm")


def test_a_csv_missing_an_index_names_it(tmp_path):
    """``index,x,y`` without index 30 (67 rows, 0-66 but 30): the message is the missing index,
    not only that 67 is out of range (a new user's report: ``idx_gap.csv:68: point index 67 out of
    range 0..66``)."""
    rows = [f"{j},{j}.5,{2 * j}" for j in range(68) if j != 30]
    p = _write(tmp_path, "idx_gap.csv", "index,x,y\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError) as ei:
        read_landmarks(p)
    assert str(ei.value) == (f"{p}:68: point index 30 missing: 67 points have the indices 0..66 (0-based), but this "
                             "line has 67")
    many = [f"{j},1,2" for j in range(10, 20)]
    p = _write(tmp_path, "many.csv", "index,x,y\n" + "\n".join(many) + "\n")
    with pytest.raises(InputError, match=r"many\.csv:2: point indices 0, 1, 2, 3, 4, \.\.\. missing: 10 points have "
                                         r"the indices 0\.\.9 \(0-based\), but this line has 10$"):
        read_landmarks(p)


@pytest.mark.parametrize("text, expected", [
    ("idx,x,y\n1,3,4\n0,1,2\n", [[1, 2], [3, 4]]),  # an index column of another name, first: by position
    ("id,x,y\n1,3,4\n0,1,2\n", [[1, 2], [3, 4]]),
    ("x,y,z\n3,4,9\n1,2,8\n", [[3, 4], [1, 2]]),  # z is ignored
    ("n,px,py\n1,3,4\n0,1,2\n", [[1, 2], [3, 4]]),  # no x, y names: index, x, y by position
])
def test_csv_header_columns(tmp_path, text, expected):
    np.testing.assert_array_equal(read_landmarks(_write(tmp_path, "a.csv", text)), expected)


@pytest.mark.parametrize("text, line, match", [
    ("x,y,landmark\n3,4,1\n1,2,0\n", 1, "column 'landmark' is not x, y, z or the point index"),
    ("id,x,y,score\n1,3,4,0.9\n0,1,2,0.8\n", 1, "column 'score' is not x, y, z"),
    ("1.5x,2\n3,4\n5,6\n", 1, "coordinate '1.5x' is not a number"),  # a typo in the first row: data, not a header
])
def test_csv_header_errors_name_the_line(tmp_path, text, line, match):
    """A column that could reorder the points, or a first row with a number in it, is never
    taken silently as a header (it had dropped the row or ignored an index column)."""
    p = _write(tmp_path, "a.csv", text)
    with pytest.raises(InputError, match=match) as ei:
        read_landmarks(p)
    assert ei.value.line == line and ei.value.path == str(p)


@pytest.mark.parametrize("items, expected", [
    ([{"index": 1, "x": 3, "y": 4}, {"index": 0, "x": 1, "y": 2}], [[1, 2], [3, 4]]),  # by index
    ([{"x": 3, "y": 4, "z": 1}, {"x": 1, "y": 2, "z": 0}], [[3, 4], [1, 2]]),  # z ignored
])
def test_json_landmark_objects_are_ordered_by_their_index(tmp_path, items, expected):
    np.testing.assert_array_equal(read_landmarks(_write(tmp_path, "a.json", json.dumps(items))), expected)


@pytest.mark.parametrize("items, match", [
    ([{"x": 3, "y": 4, "foo": 1}, {"x": 1, "y": 2}], "landmark 0: key 'foo' is not x, y, z or the point index"),
    ([{"id": 1, "x": 3, "y": 4}, [1, 2]], "landmark 1 has no point index, other landmarks have one"),
    ([{"index": 1.5, "x": 3, "y": 4}], "landmark 0: point index 1.5 is not a whole number"),
])
def test_json_landmark_objects_with_keys_that_could_reorder_them_are_refused(tmp_path, items, match):
    """An index key was ignored (the points taken in list order); now used, or refused if unknown."""
    with pytest.raises(InputError, match=match):
        read_landmarks(_write(tmp_path, "a.json", json.dumps(items)))


@pytest.mark.parametrize("name, text", [
    ("a.pts", "version: 1\nn_points: 3\n{\n1 2\nnan nan\n5 6\n}\n"),
    ("a.csv", "x,y\n1,2\nNaN,NaN\n5,6\n"),
    ("a.csv", "2,5,6\n0,1,2\n1,nan,nan\n"),
    ("a.json", "[[1, 2], [null, null], [5, 6]]"),
    ("a.json", '{"landmarks": [{"x": 1, "y": 2}, {"x": NaN, "y": NaN}, {"x": 5, "y": 6}]}'),
])
def test_a_point_nan_nan_is_a_missing_point(tmp_path, name, text):
    """A point whose both coordinates are NaN (JSON null) is read as missing (NaN), as a fit takes
    it; one NaN coordinate alone is refused (test_read_errors_name_the_line)."""
    got = read_landmarks(_write(tmp_path, name, text))
    np.testing.assert_array_equal(got, [[1, 2], [np.nan, np.nan], [5, 6]])
    write_pts(tmp_path / "back.pts", got)  # written as "nan nan", read back the same
    np.testing.assert_array_equal(read_landmarks(tmp_path / "back.pts"), got)


def test_a_candidefit_face_object_gives_all_its_landmarks(tmp_path):
    """A face of NAME.json (``all_landmarks``: the detector's 68, ``landmarks``: the 50 used) read as
    a landmark file gives all 68; the whole NAME.json says which key to give."""
    face = {"landmarks": [[1.0, 2.0]] * 50, "all_landmarks": [[float(k), 2.0] for k in range(68)]}
    got = read_landmarks(_write(tmp_path, "face.json", json.dumps(face)))
    assert got.shape == (68, 2) and got[67, 0] == 67
    with pytest.raises(InputError, match=r"no 'landmarks' or 'points' list \(a candidefit fit: give one face's "
                                         r"'all_landmarks'\)"):
        read_landmarks(_write(tmp_path, "fit.json", json.dumps({"faces": [face]})))


def test_json_points_with_z_are_read_as_a_csv_with_z_is(tmp_path):
    """[x, y, z] lists (MediaPipe's exports) as {x, y, z} objects and an x,y,z CSV: z ignored."""
    want = [[1.0, 2.0], [3.0, 4.0]]
    np.testing.assert_array_equal(read_landmarks(_write(tmp_path, "a.json", "[[1, 2, 0.5], [3, 4, -1]]")), want)
    np.testing.assert_array_equal(read_landmarks(_write(tmp_path, "b.csv", "x,y,z\n1,2,0.5\n3,4,-1\n")), want)
    with pytest.raises(InputError, match=r"landmark 1 must be \[x, y\] \(or \[x, y, z\]\), found \[3, 4, 5, 6\]"):
        read_landmarks(_write(tmp_path, "c.json", "[[1, 2], [3, 4, 5, 6]]"))
