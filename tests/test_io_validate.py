"""Validation checks: every bad input gives a finding naming the right file, column and row."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweepmap.io.session import SessionError, read_session, validate_session
from sweepmap.io.validate import (
    check_finite,
    check_gaps,
    check_saturation,
    check_time,
    gap_rows,
)
from sweepmap.io.validate import validate_session as validate_session_alias
from sweepmap.types import Finding

Edit = Callable[[Path, Callable[[dict[str, list[str]]], None]], None]
Cells = dict[str, list[str]]


def errors(findings: list[Finding] | tuple[Finding, ...]) -> list[Finding]:
    return [f for f in findings if f.severity == "error"]


def warnings_(findings: list[Finding] | tuple[Finding, ...]) -> list[Finding]:
    return [f for f in findings if f.severity == "warning"]


def only(findings: list[Finding]) -> Finding:
    assert len(findings) == 1, "\n".join(map(str, findings))
    return findings[0]


def set_cell(column: str, row: int, text: str) -> Callable[[Cells], None]:
    def change(d: Cells) -> None:
        d[column][row] = text

    return change


def scale(columns: tuple[str, ...], factor: float) -> Callable[[Cells], None]:
    def change(d: Cells) -> None:
        for c in columns:
            d[c] = [repr(float(x) * factor) for x in d[c]]

    return change


ACC = ("acc_x", "acc_y", "acc_z")
GYRO = ("gyro_x", "gyro_y", "gyro_z")


# -- dtype and finiteness ----------------------------------------------------------------------
def test_strings_in_acc_x(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", set_cell("acc_x", 5, "abc"))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("imu.csv", "acc_x", 5)
    assert "'abc'" in f.message and "numbers" in f.message


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", ""])
def test_non_finite_time(io_tiny_session: Path, io_edit_csv: Edit, text: str) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", set_cell("time", 7, text))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("imu.csv", "time", 7)
    assert "finite" in f.message


def test_time_decreases(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", set_cell("time", 10, "0.085"))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("imu.csv", "time", 10)
    assert "decreases" in f.message and "0.09 -> 0.085" in f.message


def test_duplicated_timestamp(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "detector.csv", set_cell("time", 12, "0.22"))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("detector.csv", "time", 12)
    assert "duplicated" in f.message and "row 11" in f.message


@pytest.mark.parametrize("text", ["nan", "inf", ""])
def test_non_finite_data(io_tiny_session: Path, io_edit_csv: Edit, text: str) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", set_cell("gyro_y", 3, text))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("imu.csv", "gyro_y", 3)


def test_range_nan_is_no_return_but_inf_is_an_error(io_tiny_session: Path) -> None:
    p = io_tiny_session / "range.csv"
    p.write_text("time,range_0\n0.0,0.1\n0.1,nan\n0.2,\n0.3,0.12\n")
    s = read_session(io_tiny_session)
    assert s.range is not None
    assert np.isnan(s.range.ranges[1:3, 0]).all() and s.range.ranges.shape == (4, 1)
    p.write_text("time,range_0\n0.0,0.1\n0.1,nan\n0.2,inf\n0.3,0.12\n")
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("range.csv", "range_0", 2)


def test_boolean_column_in_parquet(io_tiny_session: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (io_tiny_session / "detector.csv").unlink()
    pq.write_table(
        pa.table({"time": [0.0, 0.1], "re": [True, False], "im": [0.0, 0.0]}),
        io_tiny_session / "detector.parquet",
    )
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column, f.row) == ("detector.parquet", "re", 0)


# -- gaps and saturation -----------------------------------------------------------------------
def test_gap_warning(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    def drop(d: Cells) -> None:
        for c in d:
            del d[c][50:60]

    io_edit_csv(io_tiny_session / "imu.csv", drop)
    s = read_session(io_tiny_session)
    f = only(warnings_(s.findings))
    assert (f.file, f.column, f.row) == ("imu.csv", "time", 50)
    assert "gap of 0.11 s" in f.message and "11.0 sample periods" in f.message


def test_one_sample_late_is_not_a_gap() -> None:
    t = np.arange(100) * 0.01
    t[40:] += 0.0099  # a step of 1.99 periods
    assert check_gaps(t, "f") == []
    t[40:] += 0.0002  # 2.01 periods
    assert [f.row for f in check_gaps(t, "f")] == [40]


def test_many_gaps_are_summarised() -> None:
    t = np.concatenate([np.arange(10) * 0.01 + k for k in range(12)])
    found = check_gaps(t, "f")
    assert len(found) == 6 and found[-1].row is None and "11 gaps" in found[-1].message
    assert gap_rows(t).tolist() == [10 * k for k in range(1, 12)]


def test_saturation_warning(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    def clip(d: Cells) -> None:
        for row in (20, 21, 22, 90, 91, 92):  # clipped twice
            d["acc_x"][row] = "0.5"
        for row in (30, 31):  # two at the minimum: not enough
            d["acc_y"][row] = "-0.5"
        for row in (40, 41, 42, 43):  # one short dwell on the top code: a chance peak
            d["acc_z"][row] = "99"

    io_edit_csv(io_tiny_session / "imu.csv", clip)
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column, f.row) == ("imu.csv", "acc_x", 20)
    assert "maximum 0.5" in f.message and "6 samples" in f.message and "2 such run" in f.message


def test_saturation_rules() -> None:
    """Two runs of >= 3 at an extreme, or one of >= 10, are a clip; one short dwell is not
    (a smooth peak of a quantised reading sat 6 samples on its top code in 2 of 20 simulated
    fault-free area scans)."""
    v = np.array([0.0, 1, 2, 3, 3, 3, 2, 3, 3, 3, 1, -1, -1, -1, -1, 0])
    found = check_saturation(v, "f", "c")
    assert [(f.row, "maximum" in f.message) for f in found] == [(3, True)]  # minimum: once
    assert check_saturation(np.array([0.0, 5, 5, 1, 5, 5]), "f", "c") == []  # runs of 2
    assert check_saturation(np.full(10, 9.81), "f", "c") == []  # constant: not reported
    long = np.concatenate([[1.0, 2.0], np.full(10, 4.0), [1.0]])
    assert [f.row for f in check_saturation(long, "f", "c")] == [2]
    assert check_saturation(np.concatenate([[1.0], np.full(9, 4.0), [1.0]]), "f", "c") == []
    w = np.array([np.nan, 4, 4, 4, 1.0, 4, 4, 4])
    assert [f.row for f in check_saturation(w, "f", "c")] == [1]


# -- units ---------------------------------------------------------------------------------------
def test_acc_in_g(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", scale(ACC, 1 / 9.81))
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column) == ("imu.csv", "acc_x, acc_y, acc_z")
    assert "in g" in f.message and "9.80665" in f.message


def test_acc_in_milli_g(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", scale(ACC, 1000 / 9.81))
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert "milli-g" in f.message


def test_gyro_in_deg_per_s(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    def sweep(d: Cells) -> None:
        t = np.array([float(x) for x in d["time"]])
        d["gyro_z"] = [repr(float(x)) for x in 90.0 * np.sin(2 * np.pi * t)]  # 90 deg/s peak

    io_edit_csv(io_tiny_session / "imu.csv", sweep)
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column) == ("imu.csv", "gyro_x, gyro_y, gyro_z")
    assert "deg/s" in f.message and "pi/180" in f.message


@pytest.mark.parametrize(
    ("field", "words"),
    [((0.2, 0.0, -0.4), "gauss"), ((20000.0, 0.0, -40000.0), "nT"), ((20.0, 0.0, -40.0), None),
     ((0.0, 0.0, 0.0), "reads zero")],
)
def test_mag_units(
    io_tiny_session: Path, io_edit_csv: Edit, field: tuple[float, ...], words: str | None
) -> None:
    def add(d: Cells) -> None:
        n = len(d["time"])
        rng = np.random.default_rng(3)
        for c, v in zip(("mag_x", "mag_y", "mag_z"), field, strict=True):
            d[c] = [repr(float(v * (1 + 0.01 * e))) for e in rng.standard_normal(n)]

    io_edit_csv(io_tiny_session / "imu.csv", add)
    found = warnings_(read_session(io_tiny_session).findings)
    if words is None:
        assert found == []
    else:
        f = only(found)
        assert (f.file, f.column) == ("imu.csv", "mag_x, mag_y, mag_z")
        assert words in f.message


def test_counts_skip_si_checks_and_ask_for_calibration(
    io_tiny_session: Path, io_edit_csv: Edit
) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", scale(ACC, 1 / 9.81))
    (io_tiny_session / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\n[imu]\nunits = "counts"\n'
    )
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column) == ("session.toml", "imu.units")
    assert "calibration is required" in f.message


def test_inclinometer_in_degrees(io_tiny_session: Path) -> None:
    (io_tiny_session / "inclinometer.csv").write_text(
        "time,pitch,roll\n0.0,0.05,1.0\n0.1,0.04,12.0\n0.2,0.03,11.0\n"
    )
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column, f.row) == ("inclinometer.csv", "roll", 1)
    assert "degrees" in f.message


# -- cross checks --------------------------------------------------------------------------------
def test_range_count_mismatch(io_tiny_session: Path) -> None:
    (io_tiny_session / "range.csv").write_text(
        "time,range_0,range_1\n0.0,0.1,0.2\n0.1,0.11,0.21\n"
    )
    (io_tiny_session / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\n'
        "[[range_sensor]]\nposition_m = [0.1, 0, 0]\ndirection = [0, 0, -1]\n"
    )
    s = read_session(io_tiny_session)
    f = only(warnings_(s.findings))
    assert f.file == "range.csv" and "2 range column(s) but 1 [[range_sensor]]" in f.message
    assert s.range is not None and s.range.ranges.shape == (2, 2)


def test_range_sensors_without_range_table(io_tiny_session: Path) -> None:
    (io_tiny_session / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\n'
        "[[range_sensor]]\nposition_m = [0.1, 0, 0]\ndirection = [0, 0, -1]\n"
    )
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column) == ("session.toml", "range_sensor")


def test_range_columns_without_holes(io_tiny_session: Path) -> None:
    (io_tiny_session / "range.csv").write_text("time,range_0,range_2\n0.0,0.1,0.2\n")
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column) == ("range.csv", "range_1")


def test_partial_magnetometer(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", lambda d: d.update(mag_x=d["acc_x"]))
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column) == ("imu.csv", "mag_y")


def test_carriers(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(
        io_tiny_session / "detector.csv",
        lambda d: d.update(re_3000=d["re"], im_3000=d["im"], re_12000=d["re"]),
    )
    f = only(errors(validate_session(io_tiny_session)))
    assert (f.file, f.column) == ("detector.csv", "re_12000")
    io_edit_csv(io_tiny_session / "detector.csv", lambda d: d.pop("re_12000"))
    s = read_session(io_tiny_session)
    assert s.detector is not None and list(s.detector.carriers) == [3000.0]
    np.testing.assert_array_equal(s.detector.carriers[3000.0], s.detector.signal)


def test_streams_must_overlap_in_time(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "detector.csv", scale(("time",), 1.0))

    def shift(d: Cells) -> None:
        d["time"] = [repr(float(x) + 1000.0) for x in d["time"]]

    io_edit_csv(io_tiny_session / "detector.csv", shift)
    f = only(warnings_(read_session(io_tiny_session).findings))
    assert (f.file, f.column) == ("detector.csv", "time") and "overlap" in f.message


def test_many_problems_are_all_reported(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", set_cell("acc_z", 4, "x"))
    io_edit_csv(io_tiny_session / "detector.csv", set_cell("im", 9, "nan"))
    with pytest.raises(SessionError) as info:
        read_session(io_tiny_session)
    where = {(f.file, f.column, f.row) for f in errors(info.value.findings)}
    assert where == {("imu.csv", "acc_z", 4), ("detector.csv", "im", 9)}
    assert validate_session_alias(io_tiny_session) == info.value.findings


# -- properties ----------------------------------------------------------------------------------
def first_decrease(t: list[float]) -> int | None:
    return next((i for i in range(1, len(t)) if t[i] < t[i - 1]), None)


def first_duplicate(t: list[float]) -> int | None:
    return next((i for i in range(1, len(t)) if t[i] in t[:i]), None)


times = st.lists(st.sampled_from([0.0, 0.01, 0.02, 0.5, 1.0, 2.5, -1.0]), min_size=0, max_size=30)


@settings(max_examples=300, deadline=None)
@given(t=times)
def test_check_time_names_the_first_bad_row(t: list[float]) -> None:
    found = check_time(np.array(t, dtype=np.float64), "imu.csv")
    by_kind = {("decreases" if "decreases" in f.message else "duplicated"): f for f in found}
    assert all(f.severity == "error" and f.column == "time" for f in found)
    assert len(by_kind) == len(found)
    dec, dup = first_decrease(t), first_duplicate(t)
    assert (by_kind["decreases"].row if "decreases" in by_kind else None) == dec
    assert (by_kind["duplicated"].row if "duplicated" in by_kind else None) == dup


@settings(max_examples=100, deadline=None)
@given(
    t=st.lists(st.floats(-1e9, 1e9), min_size=2, max_size=50, unique=True).map(sorted),
    bad=st.integers(0, 49),
    value=st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_sorted_unique_times_pass_and_non_finite_is_found(
    t: list[float], bad: int, value: float
) -> None:
    arr = np.array(t)
    assert check_time(arr, "f") == []
    bad %= len(t)
    arr[bad] = value
    (f,) = check_time(arr, "f")
    assert f.row == bad
    assert check_finite(arr, "f", "c")[0].row == bad


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(order=st.permutations(list(range(12))), dup=st.booleans())
def test_unsorted_time_in_a_file_is_located(
    tmp_path_factory: pytest.TempPathFactory, order: list[int], dup: bool
) -> None:
    root = tmp_path_factory.mktemp("s")
    (root / "session.toml").write_text('format = "sweepmap-session/1"\nkind = "calibration"\n')
    t = [k * 0.01 for k in order]
    if dup:
        t[-1] = t[0]
    rows = [f"{x!r},0,0,9.81,0,0,0" for x in t]
    (root / "imu.csv").write_text(
        "time,acc_x,acc_y,acc_z,gyro_x,gyro_y,gyro_z\n" + "\n".join(rows) + "\n"
    )
    expected = {r for r in (first_decrease(t), first_duplicate(t)) if r is not None}
    found = errors(validate_session(root))
    assert {f.row for f in found} == expected
    assert all((f.file, f.column) == ("imu.csv", "time") for f in found)
