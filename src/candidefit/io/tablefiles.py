"""Writing tables of rows (dicts keyed by column name): CSV always, Parquet beside it when pyarrow
imports (None or NaN: an empty CSV cell)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

from candidefit.util.atomic import cannot_write, write_file

__all__ = ["csv_text", "have_pyarrow", "parquet_bytes", "write_table_files", "write_table"]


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
    path = write_file(path, csv_text(rows, columns))
    written = [path]
    if not have_pyarrow():
        return written
    pq_path = path.with_suffix(".parquet")
    written.append(write_file(pq_path, parquet_bytes(rows, columns)))
    return written
