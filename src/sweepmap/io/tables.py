"""Read and write one session table, Parquet or CSV, with pyarrow (no pandas).

A table is a file ``NAME.parquet`` or ``NAME.csv`` (one header row, comma separated). Reading
never lets a pyarrow exception escape: every problem becomes a :class:`TableError` carrying the
0-based data row and the column when they are known, which the session reader turns into a
:class:`~sweepmap.types.Finding`.

Floats are written so that float64 values round-trip exactly: Parquet stores the binary value,
and pyarrow's CSV writer prints the shortest decimal string that reads back to the same double
(``nan``, ``inf`` and ``-inf`` included).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from numpy.typing import ArrayLike

from sweepmap.conventions import TABLE_SUFFIXES
from sweepmap.types import FloatArray

TABLE_FORMATS: Final = ("parquet", "csv")

__all__ = [
    "TABLE_FORMATS",
    "TableError",
    "column_as_float",
    "column_as_str",
    "find_table",
    "read_table",
    "write_table",
]


class TableError(Exception):
    """A table could not be read, or one of its columns is not what the format asks for.

    Parameters
    ----------
    message : str
        What is wrong, in words meant for the person who made the file.
    column : str, optional
        The column concerned, if any.
    row : int, optional
        The 0-based data row (header excluded), if known.
    """

    def __init__(self, message: str, column: str | None = None, row: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.column = column
        self.row = row


def find_table(directory: Path, name: str) -> list[Path]:
    """The files that hold table ``name`` in ``directory``: ``NAME.parquet`` and/or ``NAME.csv``.

    Parameters
    ----------
    directory : Path
        Folder to look in.
    name : str
        Table name without suffix, e.g. ``"imu"``.

    Returns
    -------
    list of Path
        Existing files, in the order of :data:`sweepmap.conventions.TABLE_SUFFIXES`; empty when
        the table is absent, two entries when it is ambiguous.
    """
    return [p for suffix in TABLE_SUFFIXES if (p := directory / f"{name}{suffix}").is_file()]


def _csv_header(path: Path) -> list[str]:
    with path.open(newline="", encoding="utf-8-sig", errors="replace") as fh:
        for row in csv.reader(fh):
            return row
    return []


def _first_ragged_row(path: Path) -> tuple[int, int, int] | None:
    """(0-based data row, expected fields, found fields) of the first row of the wrong width."""
    with path.open(newline="", encoding="utf-8-sig", errors="replace") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return None
        for i, row in enumerate(reader):
            if len(row) != len(header):
                return i, len(header), len(row)
    return None


def read_table(path: Path, string_columns: Sequence[str] = ()) -> pa.Table:
    """Read one table file.

    Parameters
    ----------
    path : Path
        ``*.parquet`` or ``*.csv``.
    string_columns : sequence of str
        Columns to keep as text (CSV: not type-inferred, so ``"007"`` stays ``"007"``).

    Returns
    -------
    pyarrow.Table

    Raises
    ------
    TableError
        Unreadable or malformed file, ragged CSV row (with its row), duplicated column names.
    """
    suffix = path.suffix.lower()
    try:
        if suffix == ".parquet":
            table = pq.read_table(path)
        elif suffix == ".csv":
            table = _read_csv(path, string_columns)
        else:
            raise TableError(f"unknown table suffix {path.suffix!r}; use .parquet or .csv")
    except TableError:
        raise
    except (pa.ArrowException, OSError, ValueError, UnicodeError) as exc:
        raise TableError(f"cannot read the table: {exc}") from exc
    try:
        raw = table.column_names
    except UnicodeError as exc:
        raise TableError(f"column names are not UTF-8 text: {exc}") from exc
    names = [n.strip() for n in raw]
    if names != raw:
        table = table.rename_columns(names)
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise TableError(f"duplicated column names: {', '.join(dupes)}", column=dupes[0])
    return table


def _read_csv(path: Path, string_columns: Sequence[str]) -> pa.Table:
    header = _csv_header(path)
    wanted = set(string_columns)
    types: dict[str, pa.DataType] = {c: pa.string() for c in header if c.strip() in wanted}
    convert = pacsv.ConvertOptions(column_types=types)
    try:
        return pacsv.read_csv(path, convert_options=convert)
    except pa.ArrowInvalid as exc:
        text = str(exc)
        if "Expected" in text and "columns" in text:
            ragged = _first_ragged_row(path)
            if ragged is not None:
                row, want, got = ragged
                raise TableError(
                    f"row has {got} fields but the header has {want}", row=row
                ) from exc
        if "conversion error" not in text:
            raise
    # A later block contradicted the types inferred from the first one: read every column as
    # text and let column_as_float find the offending row.
    convert = pacsv.ConvertOptions(column_types={c: pa.string() for c in header})
    return pacsv.read_csv(path, convert_options=convert)


def column_as_float(table: pa.Table, name: str) -> FloatArray:
    """Column ``name`` as float64; empty cells and nulls become NaN.

    Integer, floating, decimal and all-null columns convert directly. Text columns convert
    when every cell parses as a number (blank cells give NaN).

    Raises
    ------
    TableError
        The column is not numeric; ``row`` is the first cell that is not a number.
    """
    col = table.column(name)
    kind = col.type
    if (
        pa.types.is_integer(kind)
        or pa.types.is_floating(kind)
        or pa.types.is_decimal(kind)
        or pa.types.is_null(kind)
    ):
        # not Arrow's safe cast: it refuses integers beyond 2**53 (nanosecond stamps), which
        # the format reads as the nearest float64
        as_float = pc.cast(col, pa.float64(), safe=False)
        if as_float.null_count:
            as_float = pc.fill_null(as_float, np.nan)
        return np.asarray(as_float.to_numpy(), dtype=np.float64)
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        cells = col.to_pylist()
        out = np.empty(len(cells), dtype=np.float64)
        for i, cell in enumerate(cells):
            if cell is None or not cell.strip():
                out[i] = np.nan
                continue
            try:
                out[i] = float(cell)
            except ValueError:
                raise TableError(
                    f"non-numeric value {cell[:40]!r}: the column must hold numbers",
                    column=name,
                    row=i,
                ) from None
        return out
    if pa.types.is_boolean(kind):
        raise TableError("true/false values: the column must hold numbers", column=name, row=0)
    raise TableError(f"column of type {kind}: the column must hold numbers", column=name)


def column_as_str(table: pa.Table, name: str) -> np.ndarray:
    """Column ``name`` as a numpy unicode array (nulls become empty strings)."""
    cells = table.column(name).to_pylist()
    return np.array(["" if c is None else str(c) for c in cells], dtype=np.str_)


def write_table(
    directory: Path,
    name: str,
    columns: Mapping[str, ArrayLike],
    table_format: str = "parquet",
) -> Path:
    """Write one table ``directory / NAME.<format>``.

    Parameters
    ----------
    directory : Path
        Existing folder.
    name : str
        Table name without suffix.
    columns : mapping of str to array-like
        Column name -> 1-D values of equal length (numbers as float64, text kept as text).
    table_format : {"parquet", "csv"}

    Returns
    -------
    Path
        The file written.
    """
    if table_format not in TABLE_FORMATS:
        raise ValueError(f"table_format must be one of {TABLE_FORMATS}, not {table_format!r}")
    arrays: dict[str, pa.Array] = {}
    lengths = set()
    for key, values in columns.items():
        arr = np.asarray(values)
        if arr.ndim != 1:
            raise ValueError(f"table {name}: column {key!r} must be 1-D, got shape {arr.shape}")
        lengths.add(arr.shape[0])
        if arr.dtype.kind in "USO":
            arrays[key] = pa.array([str(v) for v in arr], type=pa.string())
        else:
            arrays[key] = pa.array(arr.astype(np.float64, copy=False), type=pa.float64())
    if len(lengths) > 1:
        raise ValueError(f"table {name}: columns have different lengths {sorted(lengths)}")
    table = pa.table(arrays)
    path = directory / f"{name}.{table_format}"
    if table_format == "parquet":
        pq.write_table(table, path)
    else:
        pacsv.write_csv(table, path, pacsv.WriteOptions(quoting_style="needed"))
    return path
