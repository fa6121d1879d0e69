"""Landmark schemes as CSV files: :func:`read_scheme_csv` reads one (``get_scheme(path)``,
``--scheme FILE``), :func:`write_scheme_csv` writes any :class:`~candidefit.fit.schemes.LandmarkScheme`
in that form."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from candidefit.errors import InputError
from candidefit.fit.schemes import IBUG68_NAMES, LandmarkScheme
from candidefit.util.text import _csv_rows, _int_cell, _number, _read_text, _show

__all__ = ["read_scheme_csv", "scheme_csv_text", "write_scheme_csv"]

#: The header's names of the point and vertex columns (the second: the older iBUG table's).
_POINT_COLS = ("point", "ibug68_index_0based")
_VERTEX_COLS = ("vertex", "candide3_vertex")
_TRUE = {"1", "true", "yes", "y", "t"}
_FALSE = {"0", "false", "no", "n", "f", ""}
#: The optional columns besides ``contour``: a pair's second vertex and its weight ``t``
#: (:attr:`LandmarkScheme.edge_vertices`, :attr:`LandmarkScheme.edge_t`) and the point's name.
_EDGE_VERTEX_COL, _EDGE_T_COL, _NAME_COL = "edge_vertex", "edge_t", "name"


def _scheme_header(cells: list[str], path: Path, lineno: int) -> tuple[list[str], bool]:
    """The column names of a scheme CSV file (the point and vertex columns named ``point`` and
    ``vertex``) and whether the point column is the iBUG table's; InputError naming the file and
    line if either is missing, or only one of ``edge_vertex`` and ``edge_t`` is given."""
    header = [c.lower() for c in cells]
    pc = next((header.index(c) for c in _POINT_COLS if c in header), None)
    vc = next((header.index(c) for c in _VERTEX_COLS if c in header), None)
    if pc is None or vc is None:
        raise InputError("scheme CSV header must name the columns 'point,vertex' "
                         f"(optionally ',contour,edge_vertex,edge_t,name'), found {_show(','.join(cells))}",
                         path, lineno)
    if (_EDGE_VERTEX_COL in header) != (_EDGE_T_COL in header):
        raise InputError("scheme CSV header must name both 'edge_vertex' and 'edge_t' (the second vertex of a "
                         f"pair and its weight t) or neither, found {_show(','.join(cells))}", path, lineno)
    ibug = header[pc] == "ibug68_index_0based"
    header[pc], header[vc] = "point", "vertex"
    return header, ibug


def _csv_vertex(cell: str, what: str, n_vertices: int, used: set, path: Path, lineno: int) -> int:
    """A vertex cell as a vertex the model's triangles use; InputError naming the file and line."""
    v = _int_cell(cell, what, path, lineno)
    if not 0 <= v < n_vertices:
        raise InputError(f"{what} {v} out of range 0..{n_vertices - 1}", path, lineno)
    if v not in used:
        raise InputError(f"{what} {v} is used by no triangle of the model (a duplicate position); "
                         "pair the point with the vertex the mesh uses", path, lineno)
    return v


def _csv_edge(row: dict, v: int, contour: bool, n_vertices: int, used: set, path: Path,
              lineno: int) -> tuple[int, float]:
    """The second vertex and weight ``t`` of a pair (``(v, 0.0)``: at its vertex, both cells
    empty or absent); InputError naming the file and line for one cell without the other, an
    unknown vertex, a second vertex equal to the first, ``t`` outside [0, 1], or a contour pair off
    its vertex."""
    ec, tc = row.get(_EDGE_VERTEX_COL, ""), row.get(_EDGE_T_COL, "")
    if not ec and not tc:
        return v, 0.0
    if not ec or not tc:
        raise InputError("edge_vertex and edge_t must both be given (a point between two vertices) "
                         "or both be empty (a point at its vertex)", path, lineno)
    v2 = _csv_vertex(ec, "edge_vertex", n_vertices, used, path, lineno)
    if v2 == v:
        raise InputError(f"edge_vertex {v2} is the pair's vertex itself; give another vertex (or leave "
                         "edge_vertex and edge_t empty)", path, lineno)
    t = _number(tc, path, lineno, "edge_t")
    if not 0.0 <= t <= 1.0:
        raise InputError(f"edge_t must be in [0, 1] (0: at the vertex, 1: at edge_vertex), found {_show(tc)}",
                         path, lineno)
    if contour and t != 0.0:
        raise InputError("a contour point must sit at its vertex (edge_t 0): the dynamic contour moves it "
                         "along the outline", path, lineno)
    return v2, t


def _scheme_row(row: dict, n_vertices: int, used: set, path: Path,
                lineno: int) -> tuple[int, bool, tuple[int, int, float] | None]:
    """One data row of a scheme CSV (column name -> cell): its point, contour flag and
    ``(vertex, edge_vertex, t)`` (None: a point without a vertex); InputError naming the file and line."""
    p = _int_cell(row["point"], "point", path, lineno)
    if p < 0:
        raise InputError(f"negative point index {p}", path, lineno)
    flag = row.get("contour", "")
    if flag.lower() not in _TRUE | _FALSE:
        raise InputError(f"contour must be 0 or 1 (true/false), found {_show(flag)}", path, lineno)
    c = flag.lower() in _TRUE
    if not row["vertex"]:  # a point without a vertex: its name and the point count only
        if c or row.get(_EDGE_VERTEX_COL) or row.get(_EDGE_T_COL):
            raise InputError("a point without a vertex cannot be a contour point or have an edge_vertex",
                             path, lineno)
        return p, c, None
    v = _csv_vertex(row["vertex"], "vertex", n_vertices, used, path, lineno)
    return p, c, (v, *_csv_edge(row, v, c, n_vertices, used, path, lineno))


def read_scheme_csv(path, model=None) -> LandmarkScheme:
    """Read a scheme from a CSV file with header ``point,vertex[,contour][,edge_vertex,edge_t][,name]``
    (or ``ibug68_index_0based,candide3_vertex``; :func:`write_scheme_csv` writes it).

    ``#`` lines and blank lines are skipped; ``contour`` is 0/1 (true/false, yes/no);
    ``edge_vertex`` and ``edge_t`` (both or neither) put a pair at ``(1 − t)·v[vertex] +
    t·v[edge_vertex]``; an empty ``vertex`` is a point without a vertex. ``model`` (default: the
    default model) checks the vertices; the scheme has ``max(point) + 1`` points (68 for the
    ``ibug68_...`` header) and is named after the file's stem.

    Raises
    ------
    InputError
        Naming the file and line, for any bad cell, row or header.
    """
    path = Path(path)
    text = _read_text(path, "scheme")
    if model is None:
        from candidefit.model.lookup import load_model

        model = load_model()
    used = set(np.asarray(model.used_vertices).tolist())
    rows = iter(_csv_rows(text, path))
    first = next(rows, None)
    if first is None:
        raise InputError("empty scheme file", path)
    given = [c.strip() for c in first[1]]
    header, ibug = _scheme_header(given, path, first[0])
    pairs: list[tuple] = []  # (point, vertex, contour, edge_vertex, t)
    names: dict[int, str] = {}
    seen: dict[int, int] = {}  # point -> the line it is on
    for lineno, cells in rows:
        if len(cells) != len(header):
            raise InputError(f"expected {len(header)} columns ({','.join(given).lower()}), found {len(cells)}",
                             path, lineno)
        row = dict(zip(header, (c.strip() for c in cells), strict=True))
        p, c, pair = _scheme_row(row, model.n_vertices, used, path, lineno)
        if p in seen:
            raise InputError(f"point {p} listed twice (first on line {seen[p]})", path, lineno)
        seen[p] = lineno
        if _NAME_COL in row:
            names[p] = row[_NAME_COL]
        if pair is not None:
            pairs.append((p, pair[0], c, pair[1], pair[2]))
    if not pairs:
        raise InputError("scheme file has a header but no pairs", path)
    top = max(seen)
    n_points = 68 if ibug and top < 68 else top + 1
    point_names: tuple[str, ...] | None = None
    if _NAME_COL in header:
        point_names = tuple(names.get(k, "") for k in range(n_points))
    elif n_points == 68 and ibug:
        point_names = IBUG68_NAMES
    points, vertices, contour, v2, t = zip(*pairs, strict=True)
    return LandmarkScheme(path.stem, n_points, points, vertices, contour, point_names, v2, t)


def scheme_csv_text(scheme: LandmarkScheme) -> str:
    """The scheme as CSV text ``point,vertex,contour,edge_vertex,edge_t,name`` that
    :func:`read_scheme_csv` reads back to an equal scheme (from a file ``{scheme.name}.csv``): the
    pairs in order, then the points without a vertex (empty ``vertex``).
    """
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["point", "vertex", "contour", _EDGE_VERTEX_COL, _EDGE_T_COL, _NAME_COL])
    names = scheme.point_names or ("",) * scheme.n_points

    for p, v, c, v2, t in zip(scheme.point_indices.tolist(), scheme.vertex_indices.tolist(), scheme.contour.tolist(),
                              scheme.edge_vertices.tolist(), scheme.edge_t.tolist(), strict=True):
        w.writerow([p, v, int(c), v2 if t else "", repr(float(t)) if t else "", names[p]])
    paired = set(scheme.point_indices.tolist())
    for p in range(scheme.n_points):
        if p not in paired:
            w.writerow([p, "", 0, "", "", names[p]])
    return out.getvalue()


def write_scheme_csv(scheme: LandmarkScheme, path) -> Path:
    """Write :func:`scheme_csv_text` to ``path`` atomically and return it; InputError naming the
    file when it cannot be written.
    """
    from candidefit.util.atomic import write_file

    return write_file(path, scheme_csv_text(scheme))
