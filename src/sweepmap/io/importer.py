"""Turn plain text tables (CSV or whitespace separated) into a session directory.

:func:`import_tables` reads one or more files, each with its own list of column names taken
from the session format (or ``"skip"``), merges them into the format's tables, and writes a
Parquet session with :func:`sweepmap.io.session.write_session`. Notes about what was done
(skipped header lines, interpolation, trimming, the findings of the written session) are issued
as :class:`ImportNotice` warnings; problems with the input raise :class:`ImportError_` naming
the file, the 1-based line and the column.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal, cast

import numpy as np

from sweepmap.conventions import (
    ACC_COLUMNS,
    DETECTOR_COLUMNS,
    GYRO_COLUMNS,
    INCLINOMETER_COLUMNS,
    MAG_COLUMNS,
    RANGE_PREFIX,
    SESSION_KINDS,
    TEMPERATURE,
    TIME,
)
from sweepmap.io.session import validate_session, write_session
from sweepmap.types import (
    DetectorData,
    Finding,
    FloatArray,
    HeadConfig,
    ImuConfig,
    ImuData,
    InclinometerData,
    RangeData,
    Session,
    SessionConfig,
)

__all__ = ["SAME_TIME_TOLERANCE", "SKIP", "ImportError_", "ImportNotice", "import_tables"]

#: Column name that drops a column.
SKIP: Final = "skip"
#: Two files share a time base when their time columns agree within this [s].
SAME_TIME_TOLERANCE: Final = 1e-9
_RANGE_RE: Final = re.compile(rf"^{RANGE_PREFIX}\d+$")
_CARRIER_RE: Final = re.compile(r"^(re|im)_\d+$")
_IMU_COLUMNS: Final = (*ACC_COLUMNS, *GYRO_COLUMNS, *MAG_COLUMNS, TEMPERATURE)
_NUMBER_START: Final = frozenset("0123456789+-.")


class ImportError_(ValueError):
    """An input file cannot be imported (the underscore avoids the builtin ``ImportError``).

    Attributes
    ----------
    file : Path or None
    line : int or None
        1-based line number in the file, as a text editor shows it.
    column : str or None
        The column name from the caller's list.
    findings : list of Finding
        When the written session failed validation: its findings (else empty).
    """

    def __init__(
        self,
        message: str,
        file: Path | None = None,
        line: int | None = None,
        column: str | None = None,
    ) -> None:
        where = []
        if file is not None:
            where.append(str(file))
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column!r}")
        text = f"{', '.join(where)}: {message}" if where else message
        super().__init__(text)
        self.file = file
        self.line = line
        self.column = column
        self.findings: list[Finding] = []


class ImportNotice(UserWarning):
    """Something :func:`import_tables` did that the user should know about."""


def _table_of(name: str) -> str | None:
    """The session table a column belongs to (None for time and skip)."""
    if name in (TIME, SKIP):
        return None
    if name in _IMU_COLUMNS:
        return "imu"
    if name in DETECTOR_COLUMNS or _CARRIER_RE.match(name):
        return "detector"
    if _RANGE_RE.match(name):
        return "range"
    if name in INCLINOMETER_COLUMNS:
        return "inclinometer"
    raise KeyError(name)


@dataclass
class _File:
    path: Path
    time: FloatArray
    columns: dict[str, FloatArray]


def _split(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return [f.strip() for f in line.split(delimiter)]


def _detect_delimiter(lines: Sequence[str]) -> str | None:
    sample = [ln for ln in lines[:50] if ln.strip() and not ln.lstrip().startswith("#")]
    for candidate in (",", ";", "\t"):
        hits = sum(candidate in ln for ln in sample)
        if sample and hits * 2 > len(sample):
            return None if candidate == "\t" else candidate
    return None


def _parse_cell(cell: str, name: str) -> float | None:
    if not cell:
        return np.nan if _RANGE_RE.match(name) else None
    try:
        return float(cell)
    except ValueError:
        return None


def _read_file(
    path: Path,
    names: Sequence[str],
    delimiter: str | None,
    skip_rows: int,
    rate_hz: float | None,
    time_scale: float,
) -> _File:
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")
    except UnicodeDecodeError as exc:
        raise ImportError_(f"not a text file ({exc})", path) from exc
    except OSError as exc:
        raise ImportError_(f"cannot read: {exc}", path) from exc
    lines = text.splitlines()
    delim = delimiter if delimiter is not None else _detect_delimiter(lines[skip_rows:])
    if delim is not None and delim.strip() == "":
        delim = None  # whitespace
    wanted = [(k, n) for k, n in enumerate(names) if n != SKIP]
    rows: list[list[float]] = []
    started = False
    headers: list[int] = []
    for number, line in enumerate(lines, start=1):
        if number <= skip_rows:
            continue
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = _split(stripped, delim)
        values: list[float] | None = None
        if len(fields) == len(names):
            parsed = [_parse_cell(fields[k], n) for k, n in wanted]
            if all(v is not None for v in parsed):
                values = cast(list[float], parsed)
        if values is not None:
            started = True
            rows.append(values)
            continue
        if not started and stripped[0] not in _NUMBER_START:
            headers.append(number)
            continue
        if len(fields) != len(names):
            raise ImportError_(
                f"{len(fields)} field{'' if len(fields) == 1 else 's'}, but {len(names)} column "
                "names were given "
                f"({', '.join(names)})",
                path,
                number,
            )
        for k, n in wanted:
            if _parse_cell(fields[k], n) is None:
                raise ImportError_(
                    f"not a number: {fields[k][:40]!r}"
                    + (" (empty cell)" if not fields[k] else ""),
                    path,
                    number,
                    n,
                )
    if headers:
        shown = ", ".join(map(str, headers[:5])) + (", ..." if len(headers) > 5 else "")
        warnings.warn(
            f"{path}: skipped {len(headers)} header line(s) starting with text (line {shown})",
            ImportNotice,
            stacklevel=3,
        )
    if not rows:
        raise ImportError_("no data lines", path)
    data = np.array(rows, dtype=np.float64)
    columns = {n: data[:, j] for j, (_, n) in enumerate(wanted)}
    if TIME in columns:
        time = columns.pop(TIME) * time_scale
        if rate_hz is not None:
            warnings.warn(
                f"{path}: has a time column; rate_hz={rate_hz} is not used for it",
                ImportNotice,
                stacklevel=3,
            )
    elif rate_hz is not None:
        time = np.arange(data.shape[0], dtype=np.float64) / rate_hz
    else:
        raise ImportError_(
            "no 'time' column: name one, or give rate_hz to number the rows", path
        )
    return _File(path=path, time=time, columns=columns)


def _same_base(a: FloatArray, b: FloatArray) -> bool:
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= SAME_TIME_TOLERANCE))


def _merge(table: str, files: list[_File]) -> tuple[FloatArray, dict[str, FloatArray]]:
    """One table's time and columns from the files that contribute to it.

    The reference time base is that of the first file holding acc_x (for imu) or the first
    contributing file; files on another time base are interpolated onto it linearly, after
    trimming the reference to the span they cover.
    """
    ref = files[0]
    if table == "imu":
        ref = next((f for f in files if "acc_x" in f.columns), ref)
    time = ref.time
    keep = np.ones(time.shape, dtype=bool)
    for f in files:
        if f is ref or _same_base(f.time, ref.time):
            continue
        if f.time.size < 2 or np.any(np.diff(f.time) <= 0):
            raise ImportError_(
                "time must increase to interpolate this file onto the time base of "
                f"{ref.path.name}",
                f.path,
                column=TIME,
            )
        keep &= (time >= f.time[0]) & (time <= f.time[-1])
    columns: dict[str, FloatArray] = {}
    for f in files:
        if f is ref or _same_base(f.time, ref.time):
            columns.update(f.columns)
            continue
        names = ", ".join(f.columns)
        warnings.warn(
            f"{f.path}: its times differ from {ref.path.name}'s; {names} interpolated linearly "
            f"onto the {ref.path.name} times",
            ImportNotice,
            stacklevel=3,
        )
        for name, values in f.columns.items():
            columns[name] = np.interp(time, f.time, values)
    dropped = int((~keep).sum())
    if dropped:
        if not keep.any():
            raise ImportError_(
                f"the files of the {table} table do not overlap in time", ref.path
            )
        warnings.warn(
            f"{table}: {dropped} row(s) of {ref.path.name} outside the time span of the other "
            "files dropped",
            ImportNotice,
            stacklevel=3,
        )
        time = time[keep]
        columns = {k: v[keep] for k, v in columns.items()}
    return time, columns


def import_tables(
    files: Sequence[Path | str],
    columns: Sequence[Sequence[str]],
    units: str,
    out: Path | str,
    kind: str = "calibration",
    rate_hz: float | None = None,
    time_scale: float = 1.0,
    delimiter: str | None = None,
    skip_rows: int = 0,
) -> Path:
    """Import plain text tables as a session directory (Parquet tables).

    Parameters
    ----------
    files : sequence of Path
        Text files, one row per sample; comma, semicolon, tab or whitespace separated.
    columns : sequence of sequence of str
        For each file, the name of each of its columns: a name of the session format
        (time, acc_x ... gyro_z, mag_x ... mag_z, temperature, re, im, re_<hz>, im_<hz>,
        range_<k>, pitch, roll) or ``"skip"``.
    units : {"si", "counts"}
        Written to ``[imu] units``; the numbers are not converted.
    out : Path
        New session directory (must not exist or be empty).
    kind : {"calibration", "survey", "lab-stand"}
    rate_hz : float, optional
        Sample rate for files without a time column (their rows are numbered from t = 0).
    time_scale : float
        Factor applied to time columns (e.g. 1e-3 for milliseconds).
    delimiter : str, optional
        Field separator; auto-detected when None (",", ";", tab, else whitespace).
    skip_rows : int
        Lines skipped unconditionally at the top of every file. After them, lines that are not
        data and start with non-numeric text are skipped as headers (with a notice); blank
        lines and lines starting with ``#`` are skipped anywhere.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ImportError_
        Bad arguments, unknown or repeated column names, a line with the wrong number of
        fields or a cell that is not a number (file, 1-based line, column), missing required
        columns.
        Also raised, with ``findings`` set, when the written session does not validate (it is
        left on disk for inspection).
    FileExistsError
        ``out`` is a non-empty directory.
    """
    paths = [Path(f) for f in files]
    if len(paths) != len(columns):
        raise ImportError_(
            f"{len(paths)} file(s) but {len(columns)} column list(s): give one list per file"
        )
    if not paths:
        raise ImportError_("no files given")
    if units not in ("si", "counts"):
        raise ImportError_(f"units must be 'si' or 'counts', not {units!r}")
    if kind not in SESSION_KINDS:
        raise ImportError_(f"kind must be one of {', '.join(SESSION_KINDS)}, not {kind!r}")
    if rate_hz is not None and not rate_hz > 0:
        raise ImportError_(f"rate_hz must be positive, not {rate_hz!r}")
    if not np.isfinite(time_scale) or time_scale <= 0:
        raise ImportError_(f"time_scale must be positive, not {time_scale!r}")
    if skip_rows < 0:
        raise ImportError_(f"skip_rows must be >= 0, not {skip_rows}")

    owner: dict[str, Path] = {}
    table_files: dict[str, list[int]] = {}
    for i, (path, names) in enumerate(zip(paths, columns, strict=True)):
        if not names:
            raise ImportError_("empty column list", path)
        if list(names).count(TIME) > 1:
            raise ImportError_("more than one 'time' column", path, column=TIME)
        for name in names:
            try:
                table = _table_of(name)
            except KeyError:
                raise ImportError_(
                    "unknown column name; use time, acc_x, acc_y, acc_z, gyro_x, gyro_y, "
                    "gyro_z, mag_x, mag_y, mag_z, temperature, re, im, re_<hz>, im_<hz>, "
                    "range_<k>, pitch, roll or skip",
                    path,
                    column=name,
                ) from None
            if table is None:
                continue
            if name in owner:
                raise ImportError_(
                    f"column given twice (also in {owner[name]})", path, column=name
                )
            owner[name] = path
            if i not in table_files.setdefault(table, []):
                table_files[table].append(i)

    missing = [c for c in (*ACC_COLUMNS, *GYRO_COLUMNS) if c not in owner]
    if missing:
        raise ImportError_(f"the imu table needs {', '.join(missing)}: no file provides them")
    mag = [c for c in MAG_COLUMNS if c in owner]
    if mag and len(mag) < 3:
        raise ImportError_("magnetometer columns come in threes: give mag_x, mag_y and mag_z")
    if kind in ("survey", "lab-stand") and not all(c in owner for c in DETECTOR_COLUMNS):
        raise ImportError_(f"a {kind!r} session needs the detector columns re and im")
    for name in list(owner):
        if _CARRIER_RE.match(name):
            other = ("im" if name.startswith("re") else "re") + name[2:]
            if other not in owner:
                raise ImportError_(f"carrier columns come in pairs: {other} missing", column=name)
    ranges = sorted(int(c[len(RANGE_PREFIX):]) for c in owner if _RANGE_RE.match(c))
    if ranges and ranges != list(range(len(ranges))):
        raise ImportError_("range columns must be range_0, range_1, ... without holes")

    parsed = []
    for path, names in zip(paths, columns, strict=True):  # a loop, not a comprehension: the
        # notices' stacklevel must point at the caller of import_tables
        parsed.append(_read_file(path, list(names), delimiter, skip_rows, rate_hz, time_scale))

    tables: dict[str, tuple[FloatArray, dict[str, FloatArray]]] = {}
    for table, indices in table_files.items():
        subset = [
            _File(parsed[i].path, parsed[i].time,
                  {k: v for k, v in parsed[i].columns.items() if _table_of(k) == table})
            for i in indices
        ]
        tables[table] = _merge(table, subset)

    t, c = tables["imu"]
    imu = ImuData(
        time=t,
        acc_i=np.column_stack([c[k] for k in ACC_COLUMNS]),
        gyro_i=np.column_stack([c[k] for k in GYRO_COLUMNS]),
        mag_i=np.column_stack([c[k] for k in MAG_COLUMNS]) if mag else None,
        temperature=c.get(TEMPERATURE),
    )
    detector = None
    if "detector" in tables:
        t, c = tables["detector"]
        if not all(k in c for k in DETECTOR_COLUMNS):
            raise ImportError_("detector columns given without both re and im")
        carriers = {
            float(k[3:]): c[k] + 1j * c["im" + k[2:]] for k in c if k.startswith("re_")
        }
        detector = DetectorData(time=t, signal=c["re"] + 1j * c["im"], carriers=carriers)
    range_data = None
    if "range" in tables:
        t, c = tables["range"]
        range_data = RangeData(
            time=t, ranges=np.column_stack([c[f"{RANGE_PREFIX}{k}"] for k in ranges])
        )
    inclinometer = None
    if "inclinometer" in tables:
        t, c = tables["inclinometer"]
        if not all(k in c for k in INCLINOMETER_COLUMNS):
            raise ImportError_("inclinometer columns need both pitch and roll")
        inclinometer = InclinometerData(time=t, pitch=c["pitch"], roll=c["roll"])

    config = SessionConfig(
        kind=kind,
        head=HeadConfig(),
        imu=ImuConfig(units=cast(Literal["si", "counts"], units)),
    )
    session = Session(
        path=None,
        config=config,
        imu=imu,
        detector=detector,
        range=range_data,
        inclinometer=inclinometer,
    )
    target = write_session(session, Path(out), table_format="parquet")
    findings = validate_session(target)
    for f in findings:
        if f.severity == "warning":
            warnings.warn(f"imported session: {f}", ImportNotice, stacklevel=2)
    if any(f.severity == "error" for f in findings):
        problem = ImportError_(
            f"the session written to {target} is not valid (kept for inspection):\n"
            + "\n".join(str(f) for f in findings if f.severity == "error"),
        )
        problem.findings = findings
        raise problem
    return target
