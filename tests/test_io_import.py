"""Importing plain text tables as sessions, including the real Xsens and imucal recordings."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from sweepmap.io.importer import ImportError_, ImportNotice, import_tables
from sweepmap.io.session import read_session

ACC = ["time", "acc_x", "acc_y", "acc_z"]
GYRO = ["time", "gyro_x", "gyro_y", "gyro_z"]
IMU = ["time", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]


def write_rows(path: Path, rows: np.ndarray, sep: str = " ", header: str | None = None) -> Path:
    lines = [header] if header is not None else []
    lines += [sep.join(repr(float(x)) for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def imu_rows(n: int = 50, rate: float = 100.0) -> np.ndarray:
    t = np.arange(n) / rate
    rng = np.random.default_rng(0)
    acc = rng.normal(size=(n, 3)) * 0.01 + [0.0, 0.0, 9.81]
    gyro = rng.normal(size=(n, 3)) * 0.01
    return np.column_stack([t, acc, gyro])


# -- real recordings ---------------------------------------------------------------------------
def test_xsens_recording(io_shared_data: Path, tmp_path: Path) -> None:
    folder = io_shared_data / "imu_tk-xsens"
    acc, gyro = folder / "xsens_acc.mat", folder / "xsens_gyro.mat"
    if not (acc.is_file() and gyro.is_file()):
        pytest.skip(f"Xsens recording not found: {acc} and {gyro} (imu_tk test data)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = import_tables([acc, gyro], [ACC, GYRO], units="counts", out=tmp_path / "xsens")
    s = read_session(out)
    n = s.imu.time.size
    rate = 1.0 / np.median(np.diff(s.imu.time))
    duration = s.imu.time[-1] - s.imu.time[0]
    assert n == 51175
    assert rate == pytest.approx(100.0, rel=1e-3)
    assert duration == pytest.approx(511.688, abs=0.01)
    assert s.config.imu.units == "counts" and s.config.kind == "calibration"
    assert s.detector is None
    # same time base: merged row-wise, no interpolation
    assert not any("interpolated" in str(w.message) for w in caught)
    # raw 16-bit counts, zero near 32768
    assert 20000 < np.median(s.imu.acc_i) < 45000 and s.imu.gyro_i.max() <= 65535
    np.testing.assert_array_equal(s.imu.acc_i[0], [33108.0, 33329.0, 36429.0])
    np.testing.assert_array_equal(s.imu.gyro_i[0], [32786.0, 32429.0, 32499.0])
    (note,) = s.findings
    assert note.column == "imu.units" and "calibration is required" in note.message


def test_imucal_recordings(io_shared_data: Path, tmp_path: Path) -> None:
    folder = io_shared_data / "imucal-example"
    ferraris = folder / "example_ferraris_session.csv"
    annotated = folder / "annotated_session.csv"
    if not (ferraris.is_file() and annotated.is_file()):
        pytest.skip(f"imucal example data not found in {folder}")
    with pytest.warns(ImportNotice) as caught:
        out = import_tables(
            [ferraris],
            [["skip", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z"]],
            units="si",
            out=tmp_path / "ferraris",
            rate_hz=102.4,
        )
    messages = [str(w.message) for w in caught]
    assert any("skipped 1 header line" in m for m in messages)
    assert any("deg/s" in m for m in messages)  # imucal logs the gyroscope in deg/s
    s = read_session(out)
    assert s.imu.time.size == 10376
    assert 1.0 / np.median(np.diff(s.imu.time)) == pytest.approx(102.4)
    assert 9.0 < np.median(np.linalg.norm(s.imu.acc_i, axis=1)) < 10.5
    # the first column of annotated_session.csv is text (the part name): skipped
    with pytest.warns(ImportNotice):
        out = import_tables(
            [annotated],
            [["skip", "skip", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]],
            units="counts",
            out=tmp_path / "annotated",
            rate_hz=204.8,
        )
    s = read_session(out)
    assert s.imu.time.size == 9414
    np.testing.assert_array_equal(s.imu.acc_i[0], [-2052.0, -28.0, -73.0])


# -- formats ------------------------------------------------------------------------------------
@pytest.mark.parametrize("sep", [" ", "\t", ",", ";", "  ,  "])
def test_delimiters_are_detected(tmp_path: Path, sep: str) -> None:
    rows = imu_rows()
    f = write_rows(tmp_path / "imu.txt", rows, sep)
    s = read_session(import_tables([f], [IMU], units="si", out=tmp_path / "s"), strict=True)
    np.testing.assert_array_equal(s.imu.time, rows[:, 0])
    np.testing.assert_array_equal(s.imu.acc_i, rows[:, 1:4])
    np.testing.assert_array_equal(s.imu.gyro_i, rows[:, 4:7])


def test_headers_comments_and_skip_rows(tmp_path: Path) -> None:
    rows = imu_rows(20)
    f = write_rows(tmp_path / "imu.csv", rows, ",", header="t,ax,ay,az,gx,gy,gz")
    data = f.read_text().splitlines()
    data.insert(5, "# a comment in the data")
    f.write_text("42 garbage line\n# a comment\n\nrecorded 2024\n" + "\n".join(data) + "\n")
    with pytest.warns(ImportNotice, match=r"skipped 2 header line\(s\) .*\(line 4, 5\)"):
        out = import_tables([f], [IMU], units="si", out=tmp_path / "s", skip_rows=1)
    assert read_session(out).imu.time.size == 20
    with pytest.raises(ImportError_) as info:
        import_tables([f], [IMU], units="si", out=tmp_path / "s2")
    assert info.value.line == 1 and info.value.file == f  # starts with a digit: not a header
    assert "1 field, but 7" in str(info.value) and str(f) in str(info.value)


def test_column_count_mismatch(tmp_path: Path) -> None:
    f = write_rows(tmp_path / "imu.txt", imu_rows(10))
    lines = f.read_text().splitlines()
    lines[6] += " 1.0"
    f.write_text("\n".join(lines))
    with pytest.raises(ImportError_) as info:
        import_tables([f], [IMU], units="si", out=tmp_path / "s")
    assert (info.value.file, info.value.line) == (f, 7)
    assert "8 fields, but 7 column names were given" in str(info.value)
    assert not (tmp_path / "s").exists()


def test_non_numeric_cell(tmp_path: Path) -> None:
    f = write_rows(tmp_path / "imu.csv", imu_rows(10), ",")
    lines = f.read_text().splitlines()
    cells = lines[4].split(",")
    cells[5] = "n/a"
    lines[4] = ",".join(cells)
    f.write_text("\n".join(lines))
    with pytest.raises(ImportError_) as info:
        import_tables([f], [IMU], units="si", out=tmp_path / "s")
    assert (info.value.file, info.value.line, info.value.column) == (f, 5, "gyro_y")
    assert "'n/a'" in str(info.value)


def test_unknown_and_repeated_columns(tmp_path: Path) -> None:
    f = write_rows(tmp_path / "imu.txt", imu_rows(5))
    with pytest.raises(ImportError_) as info:
        import_tables([f], [[*IMU[:-1], "gyro_w"]], units="si", out=tmp_path / "s")
    assert info.value.column == "gyro_w" and "unknown column name" in str(info.value)
    with pytest.raises(ImportError_, match="given twice"):
        import_tables([f, f], [IMU, IMU], units="si", out=tmp_path / "s")
    with pytest.raises(ImportError_, match="gyro_x, gyro_y, gyro_z"):
        import_tables([f], [[*ACC, "skip", "skip", "skip"]], units="si", out=tmp_path / "s")
    with pytest.raises(ImportError_, match="column list"):
        import_tables([f], [IMU, IMU], units="si", out=tmp_path / "s")
    with pytest.raises(ImportError_, match="units"):
        import_tables([f], [IMU], units="g", out=tmp_path / "s")
    with pytest.raises(ImportError_, match="detector"):
        import_tables([f], [IMU], units="si", out=tmp_path / "s", kind="survey")


def test_different_time_bases_are_interpolated(tmp_path: Path) -> None:
    t_acc = np.arange(0.0, 1.0, 0.01)
    t_gyro = np.arange(-0.005, 0.9, 0.02)  # other rate, ends early
    acc = np.column_stack([t_acc, t_acc, 2 * t_acc, 9.81 + 0 * t_acc])
    gyro = np.column_stack([t_gyro, 3 * t_gyro, -t_gyro, 0.5 + 0 * t_gyro])
    fa = write_rows(tmp_path / "acc.txt", acc)
    fg = write_rows(tmp_path / "gyro.txt", gyro)
    with pytest.warns(ImportNotice) as caught:
        out = import_tables([fa, fg], [ACC, GYRO], units="si", out=tmp_path / "s")
    messages = " | ".join(str(w.message) for w in caught)
    assert "interpolated linearly" in messages and "dropped" in messages
    s = read_session(out)
    t = s.imu.time
    assert t[0] == 0.0 and t[-1] <= t_gyro[-1]
    np.testing.assert_allclose(s.imu.gyro_i, np.column_stack([3 * t, -t, 0.5 + 0 * t]))
    np.testing.assert_array_equal(s.imu.acc_i[:, 0], t)


def test_rate_and_time_scale_and_other_streams(tmp_path: Path) -> None:
    rows = imu_rows(30)
    no_time = write_rows(tmp_path / "imu.txt", rows[:, 1:])
    ms = rows.copy()
    ms[:, 0] *= 1000.0
    det = np.column_stack([ms[:, 0], 1e-3 * np.ones(30), -1e-3 * np.ones(30), 0.1 + ms[:, 0] / 1e5])
    fd = write_rows(tmp_path / "det.txt", det)
    with pytest.warns(ImportNotice) as caught:
        out = import_tables(
            [no_time, fd],
            [IMU[1:], ["time", "re", "im", "range_0"]],
            units="si",
            out=tmp_path / "s",
            kind="survey",
            rate_hz=100.0,
            time_scale=1e-3,
        )
    messages = " | ".join(str(w.message) for w in caught)
    assert "rate_hz=100.0 is not used" in messages and "[[range_sensor]]" in messages
    s = read_session(out)
    np.testing.assert_allclose(s.imu.time, np.arange(30) / 100.0)
    assert s.detector is not None and s.range is not None
    np.testing.assert_allclose(s.detector.time, np.arange(30) / 100.0)
    np.testing.assert_array_equal(s.detector.signal, (1 - 1j) * 1e-3 * np.ones(30))
    assert s.range.ranges.shape == (30, 1)
    with pytest.raises(ImportError_, match="rate_hz"):
        import_tables([no_time], [IMU[1:]], units="si", out=tmp_path / "s2")


def test_out_must_be_new(tmp_path: Path) -> None:
    f = write_rows(tmp_path / "imu.txt", imu_rows(5))
    out = tmp_path / "s"
    out.mkdir()
    (out / "x").write_text("")
    with pytest.raises(FileExistsError):
        import_tables([f], [IMU], units="si", out=out)


def test_invalid_result_is_reported_and_kept(tmp_path: Path) -> None:
    rows = imu_rows(10)
    rows[6, 0] = rows[5, 0]  # duplicated timestamp
    f = write_rows(tmp_path / "imu.txt", rows)
    with pytest.raises(ImportError_) as info:
        import_tables([f], [IMU], units="si", out=tmp_path / "s")
    (bad,) = info.value.findings
    assert (bad.file, bad.column, bad.row) == ("imu.parquet", "time", 6)
    assert "duplicated" in str(info.value) and (tmp_path / "s" / "session.toml").exists()
