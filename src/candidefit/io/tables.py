"""The per-frame track table (docs/formats.md): its column names, long (the default file) and short
(stable ids such as ``yaw_deg``, ``SU0``, ``AUV11``), its reader, and the writers of tables of rows
(dicts keyed by column name): CSV always, Parquet beside it when pyarrow imports (None or NaN: an
empty CSV cell); the OpenFace CSV: :mod:`candidefit.photo.openface`."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from candidefit.errors import InputError
from candidefit.model.candide import CandideModel
from candidefit.util.atomic import cannot_write, write_file
from candidefit.util.files import read_regular_file

__all__ = ["BASE_COLUMNS", "long_columns", "short_column_names",
           "short_columns", "short_table", "TABLE_NAMINGS",
           "check_columns", "current_header",
           "LEGACY_SHORT_BASE_COLUMNS", "TRACK_TABLE_MAX_BYTES", "read_track_table",
           "csv_text", "have_pyarrow", "parquet_bytes", "write_table_files", "write_table"]

#: Largest track table :func:`read_track_table` reads (bytes).
TRACK_TABLE_MAX_BYTES = 512 * 1024 * 1024

#: Columns of the long table before the unit columns, in order.
BASE_COLUMNS = ("frame", "time_s", "face_found", "box_x0", "box_y0", "box_x1", "box_y1", "confidence",
                "yaw_deg", "pitch_deg", "roll_deg", "tx", "ty", "tz", "scale_or_focal",
                "e_flip", "e_flipw", "reprojection_rmse_px", "shape_fixed", "warm_start", "detected")

#: The short table's pose names of files written before issue 25 (the same values: degrees about the model's
#: x, y, z axes; the translation), read as the base columns they are (:func:`current_header`).
LEGACY_SHORT_BASE_COLUMNS = {"pose_Rx": "pitch_deg", "pose_Ry": "yaw_deg", "pose_Rz": "roll_deg",
                             "pose_Tx": "tx", "pose_Ty": "ty", "pose_Tz": "tz"}

#: The namings of the track table's columns (``track --columns``).
TABLE_NAMINGS = ("long", "short")


def long_columns(model: CandideModel) -> list[str]:
    """Column names of the long (default) table: :data:`BASE_COLUMNS`, then ``shape:<name>`` and
    ``animation:<name>`` per unit, in file order."""
    return (list(BASE_COLUMNS) + [f"shape:{n}" for n in model.shape_unit_names]
            + [f"animation:{n}" for n in model.animation_unit_names])


def short_column_names(model: CandideModel) -> dict[str, str]:
    """Long column name → short, for every column of :func:`long_columns` (base columns unchanged,
    the units their model ids ``SU0``, ``AUV11``, ...); InputError when two units share a short id."""
    names = {c: c for c in BASE_COLUMNS}
    names.update({f"shape:{n}": s for n, s in zip(model.shape_unit_names, model.shape_unit_ids, strict=True)})
    names.update({f"animation:{n}": s for n, s in zip(model.animation_unit_names, model.animation_unit_ids,
                                                      strict=True)})
    short = list(names.values())
    if len(set(short)) != len(short):
        dup = sorted({s for s in short if short.count(s) > 1})
        raise InputError(f"model units share the short ids {', '.join(dup)}", model.path)
    return names


def short_columns(model: CandideModel) -> list[str]:
    """Column names of the short per-frame table, in the order of :func:`long_columns`."""
    return list(short_column_names(model).values())


def short_table(model: CandideModel, rows: Sequence[Mapping[str, Any]]) -> tuple[list[dict], list[str]]:
    """The rows of a long table under the short names, and the short columns; the columns after the
    units (``<short id>_se``, ``warnings``), named alike in both namings, kept as they are."""
    names = dict(short_column_names(model))
    names.update({c: c for c in (rows[0] if rows else ()) if c not in names})
    return [{short: r.get(long) for long, short in names.items()} for r in rows], list(names.values())


def current_header(header: Sequence[str]) -> list[str]:
    """A track table's header with the short names of older files (``pose_Rx`` …,
    :data:`LEGACY_SHORT_BASE_COLUMNS`) renamed to today's (``pitch_deg`` …)."""
    return [LEGACY_SHORT_BASE_COLUMNS.get(c, c) for c in header]


def check_columns(columns: Sequence[str], model: CandideModel, path: str | Path | None = None) -> str:
    """The naming (``'long'`` or ``'short'``, the one with fewer columns missing; long on a tie) of a
    table's header; InputError naming ``path`` and the missing columns (the first five and how many)
    when it has neither."""
    have = set(columns)
    long_missing = [c for c in long_columns(model) if c not in have]
    short_missing = [c for c in short_columns(model) if c not in have]
    naming, missing = ("short", short_missing) if len(short_missing) < len(long_missing) else ("long", long_missing)
    if missing:
        shown = ", ".join(missing[:5]) + (f" … ({len(missing)} in all)" if len(missing) > 5 else "")
        raise InputError(f"not a candidefit track table of this model ({naming} names): missing columns {shown}", path)
    return naming


_BOOL_COLUMNS = ("face_found", "shape_fixed", "warm_start", "detected")
_INT_COLUMNS = ("frame",)


def _parse_cell(column: str, text: str, path: Path, line: int) -> Any:
    """A cell of a track table as :func:`candidefit.photo.rows.frame_row` made it."""
    if column == "warnings":
        return text
    try:
        if column in _BOOL_COLUMNS:
            if column == "detected" and text in ("1", "0"):  # as older tables wrote it
                return text == "1"
            if text not in ("True", "False"):
                raise ValueError
            return text == "True"
        if column in _INT_COLUMNS:
            return int(text)
        if column == "e_flip":
            return None if text == "" else int(text)
        return math.nan if text == "" else float(text)
    except ValueError:
        shown = text if len(text) <= 40 else text[:40] + "…"
        raise InputError(f"column {column}: bad value {shown!r}", path, line) from None


def _table_cells(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The header and the non-blank rows ``(line, cells)`` of a track table; a Parquet table's rows
    numbered from 1, its cells as CSV text."""
    data = read_regular_file(path, TRACK_TABLE_MAX_BYTES, "track table")
    if data[:4] == b"PAR1" or path.suffix.lower() == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise InputError("reading a Parquet track table needs pyarrow: pip install 'candidefit[parquet]' "
                             "(or view the NAME_track.csv beside it)", path) from None
        try:
            table = pq.read_table(pa.BufferReader(data))
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise InputError(f"not a Parquet table: {str(exc).splitlines()[0] if str(exc) else exc}", path) from None
        columns = [table.column(k).to_pylist() for k in range(table.num_columns)]
        return [str(c) for c in table.column_names], [
            (k + 1, ["" if v is None else str(v) for v in cells]) for k, cells in enumerate(zip(*columns, strict=True))]
    try:
        rows = list(csv.reader(io.StringIO(data.decode("utf-8-sig"))))
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", path) from None
    except csv.Error as exc:
        raise InputError(f"not a CSV table: {exc}", path) from None
    if not rows:
        raise InputError("not a candidefit track table: the file is empty", path)
    return rows[0], [(k + 2, r) for k, r in enumerate(rows[1:]) if any(c.strip() for c in r)]


def read_track_table(path: str | Path, model: CandideModel, broken: list[int] | None = None) -> list[dict[str, Any]]:
    """Read a track table (CSV, or Parquet with pyarrow; long or short names) back into rows keyed by
    the long names, valued as :func:`candidefit.photo.rows.frame_row` makes them (the ``_se`` and
    ``warnings`` columns where the table has them); InputError naming the file (and line) for anything
    malformed or of another model.

    broken: when a list, a row that is ragged, holds a cell that is not a value of its column or a
    face without its units is read as far as it can be and its line (Parquet: row number) appended."""
    path = Path(path)
    header, body = _table_cells(path)
    header = current_header([h.strip() for h in header])
    naming = check_columns(header, model, path)
    long_of = {short: long for long, short in short_column_names(model).items()} if naming == "short" else {}
    columns = long_columns(model) + [c for c in header if c.endswith("_se") or c == "warnings"]  # newer tables
    names = [long_of.get(c, c) for c in header]
    units = columns[len(BASE_COLUMNS):len(BASE_COLUMNS) + model.n_shape_units + model.n_animation_units]
    rows: list[dict[str, Any]] = []
    for line, cells in body:
        bad = len(cells) != len(header)
        if bad and broken is None:
            raise InputError(f"{len(cells)} cells for {len(header)} columns", path, line)
        text, row = dict(zip(names, cells, strict=False)), {}
        for c in columns:
            try:
                row[c] = _parse_cell(c, text.get(c, ""), path, line)
            except InputError:
                if broken is None:
                    raise
                row[c], bad = None if c in ("frame", "e_flip", *_BOOL_COLUMNS) else math.nan, True
        if broken is not None and (bad or row["face_found"] and any(not math.isfinite(row[u]) for u in units)):
            broken.append(line)
        rows.append(row)
    return rows


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v) for k, v in row.items()})
    return buf.getvalue()


def have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def parquet_bytes(rows: Sequence[dict], columns: Sequence[str], schema=None) -> bytes:
    """The rows as a Parquet file's bytes, one column each of ``columns`` (a row's missing key:
    null), of the Arrow ``schema`` if given (else the types pyarrow infers)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pydict({c: [r.get(c) for r in rows] for c in columns}, schema=schema), sink)
    return sink.getvalue().to_pybytes()


def write_table_files(rows: Sequence[dict], columns: Sequence[str], csv_path: Path,
                       parquet_path: Path | None, shown_as: Path) -> None:
    """Write the table straight into the given (temporary) files."""
    try:
        csv_path.write_text(csv_text(rows, columns), encoding="utf-8")
        if parquet_path is not None:
            parquet_path.write_bytes(parquet_bytes(rows, columns))  # pyarrow takes no non-UTF-8 file name
    except OSError as exc:
        raise cannot_write(shown_as, exc) from None


def write_table(rows: Sequence[dict], columns: Sequence[str], path: str | Path) -> list[Path]:
    """Write the per-frame table as CSV at ``path`` (and Parquet beside it when pyarrow imports), each
    atomically; the files written."""
    written = [write_file(path, csv_text(rows, columns))]
    if have_pyarrow():
        written.append(write_file(written[0].with_suffix(".parquet"), parquet_bytes(rows, columns)))
    return written
