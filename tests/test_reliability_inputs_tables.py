"""Fuzzing the session tables (issue 10, "readers"): imu, detector, range, inclinometer,
truth/trajectory, truth/marker_passes and a reference pass's tables, as CSV and as Parquet.

The damage: a file cut at a random byte, random bits flipped, a cell replaced by junk
(``nan``, ``inf``, ``1e400``, text, an empty cell, an integer beyond float64's exact range,
...), rows swapped or duplicated (unsorted and duplicated timestamps), a column dropped or
renamed, a ragged row, a column in the wrong units, Parquet columns of every Arrow type.
The property (docs/session-format.md): ``read_session`` returns a session whose streams have
finite, strictly increasing times and finite data -- with a warning naming the column when
the magnitudes look like the wrong units -- or raises ``SessionError`` whose findings locate
every problem; never another exception, never the reader's "internal error" safety net.
"""

from __future__ import annotations

import csv
import datetime as dt
import decimal
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweepmap.conventions import STANDARD_GRAVITY
from sweepmap.io.session import SessionError, read_session, write_session
from sweepmap.types import (
    DetectorData,
    HeadConfig,
    ImuConfig,
    ImuData,
    InclinometerData,
    MarkerPasses,
    MarkerSpec,
    RangeData,
    RangeSensorConfig,
    Session,
    SessionConfig,
    Truth,
    TruthTrajectory,
)
from test_reliability_inputs_toml import FUZZ, read_outcome

TABLE_FILES = [
    "imu",
    "detector",
    "range",
    "inclinometer",
    "truth/trajectory",
    "truth/marker_passes",
    "reference/stand/imu",
]
#: Cell texts that do not belong in a numeric column (or only just do).
BAD_CELLS = [
    "nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e308", "", " ", "abc", "true",
    "0x10", "1,5", "9007199254740993", "-0", "NULL", "\uff11", "1e-400", "+", "--1", '"', "1 2",
]  # fmt: skip


def _session() -> Session:
    rng = np.random.default_rng(11)
    n, m = 80, 40
    t = np.arange(n, dtype=np.float64) * 0.01
    imu = ImuData(
        time=t,
        acc_i=rng.normal(0, 0.05, (n, 3)) + np.array([0.0, 0.0, 9.81]),
        gyro_i=rng.normal(0, 0.02, (n, 3)),
        mag_i=rng.normal(0, 0.2, (n, 3)) + np.array([20.0, 0.0, -40.0]),
        temperature=25 + rng.normal(0, 0.1, n),
    )
    td = np.arange(m, dtype=np.float64) * 0.02
    signal = np.asarray(rng.normal(size=m) * 1e-3 + 1j * rng.normal(size=m) * 1e-4, np.complex128)
    det = DetectorData(time=td, signal=signal)
    ranges = rng.uniform(0.05, 0.2, (m, 2))
    ranges[5, 0] = np.nan  # no return: allowed
    q = rng.normal(size=(n, 4))
    truth = Truth(
        trajectory=TruthTrajectory(
            t, rng.normal(size=(n, 3)), q / np.linalg.norm(q, axis=1)[:, None]
        ),
        marker_passes=MarkerPasses(
            time=np.array([0.2, 0.5]),
            marker_id=np.array(["M1", "M1"]),
            speed=np.array([0.4, -0.5]),
            height=np.array([0.05, 0.06]),
            lateral_offset=np.array([0.01, 0.0]),
        ),
    )
    sensors = tuple(
        RangeSensorConfig(np.array([x, 0.0, 0.05]), np.array([0.0, 0.0, -1.0])) for x in (0.1, -0.1)
    )
    return Session(
        path=None,
        config=SessionConfig(
            kind="survey", head=HeadConfig(), imu=ImuConfig(), range_sensors=sensors
        ),
        imu=imu,
        detector=det,
        range=RangeData(td, ranges),
        inclinometer=InclinometerData(td, rng.normal(0, 0.05, m), rng.normal(0, 0.05, m)),
        markers=(MarkerSpec("M1", "FeAlFeAl", 0.05, 0.0, 0.0),),
        references={
            "stand": Session(
                path=None,
                config=SessionConfig(kind="lab-stand", head=HeadConfig(), imu=ImuConfig()),
                imu=imu,
                detector=det,
            )
        },
        truth=truth,
    )


@pytest.fixture(scope="module")
def csv_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = write_session(_session(), tmp_path_factory.mktemp("tpl") / "s", table_format="csv")
    assert not read_session(root).findings  # the template is clean
    return root


@pytest.fixture(scope="module")
def parquet_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = write_session(_session(), tmp_path_factory.mktemp("tpl") / "p", table_format="parquet")
    assert not read_session(root).findings
    return root


def _copy(template: Path, tmp: pytest.TempPathFactory) -> Path:
    return Path(shutil.copytree(template, tmp.mktemp("case") / "s"))


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


def _write_rows(path: Path, rows: list[list[str]]) -> None:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    path.write_text(buf.getvalue())


@st.composite
def damaged_csv(draw: st.DrawFn, rows: list[list[str]], raw: bytes) -> bytes:
    """The CSV table (``rows``, header first; ``raw`` its bytes), damaged one way."""
    how = draw(
        st.sampled_from(
            ["cut", "flip", "cell", "cell", "swap", "duplicate", "drop", "rename", "ragged",
             "header-only", "shuffle", "reverse"]
        )
    )  # fmt: skip
    if how == "cut":
        return raw[: draw(st.integers(0, len(raw) - 1))]
    if how == "flip":
        data = bytearray(raw)
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(data)
    out = [list(r) for r in rows]
    header, body = out[0], out[1:]
    i = draw(st.integers(0, len(body) - 1))
    j = draw(st.integers(0, len(header) - 1))
    if how == "cell":
        for _ in range(draw(st.integers(1, 3))):
            body[draw(st.integers(0, len(body) - 1))][j] = draw(st.sampled_from(BAD_CELLS))
    elif how == "swap":  # time goes backwards once
        k = draw(st.integers(0, len(body) - 1))
        body[i], body[k] = body[k], body[i]
    elif how == "duplicate":  # a repeated timestamp
        body.insert(i, list(body[i]))
    elif how == "drop":
        for r in out:
            del r[j]
    elif how == "rename":
        header[j] = draw(st.sampled_from(["", "time", "Time", "acc_x ", " re", "range_7", "x"]))
    elif how == "ragged":
        body[i] = [*body[i], "1.0"] if draw(st.booleans()) else body[i][:-1]
    elif how == "header-only":
        body = []
    elif how == "shuffle":
        body = draw(st.permutations(body))
    else:
        body = body[::-1]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header, *body])
    return buf.getvalue().encode()


@FUZZ
@given(data=st.data(), table=st.sampled_from(TABLE_FILES))
def test_csv_tables_damaged(
    csv_session: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, table: str
) -> None:
    root = _copy(csv_session, tmp_path_factory)
    path = root / f"{table}.csv"
    path.write_bytes(data.draw(damaged_csv(_rows(path), path.read_bytes())))
    read_outcome(root)


@FUZZ
@given(data=st.data(), table=st.sampled_from([t for t in TABLE_FILES if "passes" not in t]))
def test_parquet_tables_cut_or_flipped(
    parquet_session: Path, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, table: str
) -> None:
    """Parquet has its own checksums and footer; any damage is a finding, never a crash."""
    root = _copy(parquet_session, tmp_path_factory)
    path = root / f"{table}.parquet"
    raw = bytearray(path.read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 8))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
    path.write_bytes(bytes(raw))
    read_outcome(root)


# -- Parquet columns of every type ------------------------------------------------------------
def _replace_column(path: Path, name: str, array: pa.Array) -> None:
    t = pq.read_table(path)
    pq.write_table(t.set_column(t.column_names.index(name), name, array), path)


N_IMU = 80
WEIRD_COLUMNS = {
    "int64 beyond 2**53": pa.array(2**62 + np.arange(N_IMU, dtype=np.int64)),
    "uint64 beyond 2**63": pa.array(2**63 + np.arange(N_IMU, dtype=np.uint64) * 1024),
    "float16": pa.array(np.arange(N_IMU, dtype=np.float16) * 0.01),
    "float32": pa.array(np.arange(N_IMU, dtype=np.float32) * 0.01),
    "nulls": pa.array([None if k == 7 else k * 0.01 for k in range(N_IMU)], pa.float64()),
    "all nulls": pa.nulls(N_IMU),
    "boolean": pa.array([k % 2 == 0 for k in range(N_IMU)]),
    "strings": pa.array([str(k * 0.01) for k in range(N_IMU)]),
    "text": pa.array(["x"] * N_IMU),
    "timestamp": pa.array([dt.datetime(2026, 1, 1) + dt.timedelta(seconds=k)
                           for k in range(N_IMU)]),
    "decimal": pa.array([decimal.Decimal(k) / 100 for k in range(N_IMU)], pa.decimal128(10, 2)),
    "huge decimal": pa.array([decimal.Decimal(10) ** 70 * k for k in range(N_IMU)],
                             pa.decimal256(76, 0)),
    "list": pa.array([[k * 0.01] for k in range(N_IMU)]),
    "dictionary": pa.array([str(k) for k in range(N_IMU)]).dictionary_encode(),
    "binary": pa.array([b"\xff\x00"] * N_IMU),
}  # fmt: skip


@pytest.mark.parametrize("column", ["time", "acc_x"])
@pytest.mark.parametrize("kind", sorted(WEIRD_COLUMNS))
def test_parquet_columns_of_every_type(
    parquet_session: Path, tmp_path_factory: pytest.TempPathFactory, kind: str, column: str
) -> None:
    """Integers become float64 (rounded to the nearest, as documented: no Arrow overflow
    error), numeric text and decimals convert, nulls are NaN (an error in ``time``), and every
    other type is an error naming the column."""
    root = _copy(parquet_session, tmp_path_factory)
    _replace_column(root / "imu.parquet", column, WEIRD_COLUMNS[kind])
    s = read_outcome(root)
    if s is None:
        with pytest.raises(SessionError) as info:
            read_session(root)
        errors = [f for f in info.value.findings if f.severity == "error"]
        assert any(f.file == "imu.parquet" for f in errors), str(info.value)
        assert any(f.column == column for f in errors if f.file == "imu.parquet"), str(info.value)
    else:
        assert kind in ("int64 beyond 2**53", "uint64 beyond 2**63", "float16", "float32",
                        "strings", "decimal", "huge decimal")  # fmt: skip


# -- unsorted / duplicated times and wrong units, deterministically located --------------------
@pytest.mark.parametrize("table", ["imu", "detector", "range", "inclinometer", "truth/trajectory"])
@pytest.mark.parametrize("how", ["swap", "duplicate"])
def test_unsorted_and_duplicated_times_are_located(
    csv_session: Path, tmp_path_factory: pytest.TempPathFactory, table: str, how: str
) -> None:
    root = _copy(csv_session, tmp_path_factory)
    path = root / f"{table}.csv"
    rows = _rows(path)
    if how == "swap":
        rows[11], rows[12] = rows[12], rows[11]  # data rows 10 and 11
    else:
        rows.insert(12, list(rows[11]))  # data row 11 repeats row 10
    _write_rows(path, rows)
    with pytest.raises(SessionError) as info:
        read_session(root)
    errors = [f for f in info.value.findings if f.severity == "error"]
    assert [(f.file, f.column, f.row) for f in errors] == [(f"{table}.csv", "time", 11)]
    assert ("decreases" if how == "swap" else "duplicated") in errors[0].message


@pytest.mark.parametrize(
    ("columns", "factor", "words"),
    [
        (("acc_x", "acc_y", "acc_z"), 1 / STANDARD_GRAVITY, "9.80665"),  # logged in g
        (("acc_x", "acc_y", "acc_z"), 1000 / STANDARD_GRAVITY, "milli-g"),  # in mg
        (("gyro_x", "gyro_y", "gyro_z"), 180 / math.pi * 40, "deg/s"),  # a fast sweep in deg/s
        (("mag_x", "mag_y", "mag_z"), 0.01, "gauss"),  # in gauss
        (("mag_x", "mag_y", "mag_z"), 1000.0, "nT"),  # in nT
    ],
)
@given(noise=st.floats(0.0, 0.02))
@settings(max_examples=5, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
def test_wrong_units_are_warned_about_by_column(
    csv_session: Path,
    tmp_path_factory: pytest.TempPathFactory,
    columns: tuple[str, ...],
    factor: float,
    words: str,
    noise: float,
) -> None:
    """Data in g, mg, deg/s, gauss or nT reads (the numbers are the file's) with a warning on
    those columns that says which unit it looks like and what to multiply by."""
    root = _copy(csv_session, tmp_path_factory)
    path = root / "imu.csv"
    rows = _rows(path)
    idx = [rows[0].index(c) for c in columns]
    rng = np.random.default_rng(0)
    for r in rows[1:]:
        for k in idx:
            value = float(r[k])
            if columns[0].startswith("gyro"):
                value = value + rng.normal(1.0, 0.1)  # |gyro| about 1.7 rad/s before scaling
            r[k] = repr((value + noise * rng.normal()) * factor)
    _write_rows(path, rows)
    s = read_outcome(root)
    assert s is not None
    hits = [f for f in s.findings if f.column == ", ".join(columns) and f.file == "imu.csv"]
    assert len(hits) == 1 and words in hits[0].message, [str(f) for f in s.findings]
