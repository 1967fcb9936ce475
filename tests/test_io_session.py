"""Session reader and writer: configuration parsing, findings, round trips."""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sweepmap.io.session import SessionError, read_session, validate_session, write_session
from sweepmap.io.tables import column_as_float, column_as_str, read_table, write_table
from sweepmap.types import (
    DetectorData,
    Finding,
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
    SiteConfig,
    Truth,
    TruthTarget,
    TruthTrajectory,
)

Edit = Callable[[Path, Callable[[dict[str, list[str]]], None]], None]


def errors(findings: list[Finding] | tuple[Finding, ...]) -> list[Finding]:
    return [f for f in findings if f.severity == "error"]


def warnings_(findings: list[Finding] | tuple[Finding, ...]) -> list[Finding]:
    return [f for f in findings if f.severity == "warning"]


def the_error(path: Path) -> Finding:
    """The single error of the session at ``path`` (read_session must raise)."""
    with pytest.raises(SessionError) as info:
        read_session(path)
    errs = errors(info.value.findings)
    assert len(errs) == 1, "\n".join(map(str, errs))
    return errs[0]


def set_toml(root: Path, text: str) -> None:
    (root / "session.toml").write_text(text)


BASE = 'format = "sweepmap-session/1"\nkind = "survey"\n'


# -- the tiny session ------------------------------------------------------------------------
def test_tiny_session_reads_clean(io_tiny_session: Path) -> None:
    s = read_session(io_tiny_session, strict=True)
    assert s.path == io_tiny_session
    assert s.config.kind == "survey"
    assert s.config.head == HeadConfig()
    assert s.imu.acc_i.shape == (200, 3)
    assert s.imu.gyro_i.shape == (200, 3)
    assert s.imu.mag_i is None and s.imu.temperature is None
    assert s.detector is not None and s.detector.signal.dtype == np.complex128
    assert s.detector.time.shape == (100,)
    assert s.findings == ()
    assert validate_session(io_tiny_session) == []


# -- directory and session.toml -----------------------------------------------------------------
def test_missing_directory(tmp_path: Path) -> None:
    f = the_error(tmp_path / "nope")
    assert f.file == str(tmp_path / "nope")
    assert "does not exist" in f.message


def test_not_a_directory(tmp_path: Path) -> None:
    p = tmp_path / "file"
    p.write_text("x")
    assert "not a directory" in the_error(p).message


def test_missing_session_toml(io_tiny_session: Path) -> None:
    (io_tiny_session / "session.toml").unlink()
    f = the_error(io_tiny_session)
    assert f.file == "session.toml" and "missing" in f.message


def test_malformed_toml(io_tiny_session: Path) -> None:
    set_toml(io_tiny_session, BASE + "[head\ndiameter_m = 0.3\n")
    f = the_error(io_tiny_session)
    assert f.file == "session.toml" and "malformed TOML" in f.message
    assert "line 3" in f.message


def test_wrong_format_string(io_tiny_session: Path) -> None:
    set_toml(io_tiny_session, 'format = "sweepmap-session/2"\nkind = "survey"\n')
    f = the_error(io_tiny_session)
    assert (f.file, f.column) == ("session.toml", "format")
    assert "sweepmap-session/1" in f.message


def test_missing_format_and_unknown_kind(io_tiny_session: Path) -> None:
    set_toml(io_tiny_session, 'kind = "surveying"\n')
    with pytest.raises(SessionError) as info:
        read_session(io_tiny_session)
    cols = {f.column for f in errors(info.value.findings)}
    assert cols == {"format", "kind"}
    kind = next(f for f in info.value.findings if f.column == "kind")
    assert "'surveying'" in kind.message and "'survey'" in kind.message


def test_unknown_keys_are_warnings_with_suggestions(io_tiny_session: Path) -> None:
    set_toml(io_tiny_session, BASE + "colour = 1\n[head]\ndiameter = 0.3\n[imu]\nunit = 'si'\n")
    s = read_session(io_tiny_session)
    cols = {f.column: f for f in warnings_(s.findings)}
    assert set(cols) == {"colour", "head.diameter", "imu.unit"}
    assert "did you mean 'diameter_m'" in cols["head.diameter"].message
    assert "did you mean 'units'" in cols["imu.unit"].message
    with pytest.raises(SessionError):
        read_session(io_tiny_session, strict=True)


def test_head_defaults_degrees_and_types(io_tiny_session: Path) -> None:
    set_toml(
        io_tiny_session,
        BASE + "[head]\nphase_deg = 90.0\nfrequency_hz = 10000\noverlap_m = 0.05\n",
    )
    h = read_session(io_tiny_session).config.head
    assert h.phase == pytest.approx(math.pi / 2)
    assert h.frequency_hz == 10000.0 and isinstance(h.frequency_hz, float)
    assert h.overlap_m == 0.05
    assert (h.diameter_m, h.tx_turns, h.rx_turns) == (0.28, 17, 190)


@pytest.mark.parametrize(
    ("body", "column", "words"),
    [
        ("[head]\ndiameter_m = 'big'\n", "head.diameter_m", "number"),
        ("[head]\ndiameter_m = -0.2\n", "head.diameter_m", "positive"),
        ("[head]\ntx_turns = 17.5\n", "head.tx_turns", "whole number"),
        ("[head]\ntx_side = 'up'\n", "head.tx_side", "not one of"),
        ("[head]\ntx_side = '-y'\n", "head.rx_side", "opposite"),
        ("[head]\nkind = 'mono'\n", "head.kind", "not one of"),
        ("[imu]\nunits = 'g'\n", "imu.units", "not one of"),
        ("[imu]\nlever_arm_m = [0.1, 0.2]\n", "imu.lever_arm_m", "3 numbers"),
        ("[imu]\nrotation = [1.0, 1.0, 0.0, 0.0]\n", "imu.rotation", "norm"),
        ("[site]\nlongitude_deg = 10.0\n", "site.latitude_deg", "missing"),
        ("[site]\nlatitude_deg = 95.0\nlongitude_deg = 1.0\n", "site.latitude_deg", "within"),
        ("[site]\nlatitude_deg = 1.0\nlongitude_deg = 1.0\ndate = 'May'\n", "site.date", "date"),
        ("[[range_sensor]]\nposition_m = [0, 0, 0]\ndirection = [0, 0, 0]\n",
         "range_sensor[0].direction", "zero"),
        ("[range_sensor]\nposition_m = [0, 0, 0]\n", "range_sensor", "[[range_sensor]]"),
        ("head = 3\n", "head", "table"),
    ],
)
def test_bad_config_values(io_tiny_session: Path, body: str, column: str, words: str) -> None:
    set_toml(io_tiny_session, BASE + body)
    f = the_error(io_tiny_session)
    assert (f.file, f.column) == ("session.toml", column)
    assert words in f.message


def test_imu_rotation_is_normalised_and_site_in_radians(io_tiny_session: Path) -> None:
    set_toml(
        io_tiny_session,
        BASE
        + "[site]\nlatitude_deg = 45.0\nlongitude_deg = -90.0\ndate = 2024-05-31\n"
        + "azimuth_deg = 180.0\n"
        + "[imu]\nrotation = [0.7071, 0.0, 0.0, 0.7071]\nlever_arm_m = [0.1, 0, -0.05]\n"
        + "[[range_sensor]]\nposition_m = [0.1, 0.0, 0.0]\ndirection = [0, 0, -2]\n",
    )
    cfg = read_session(io_tiny_session).config
    assert np.linalg.norm(cfg.imu.quat_bi) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(cfg.imu.lever_arm_b, [0.1, 0.0, -0.05])
    assert cfg.site is not None
    assert cfg.site.latitude == pytest.approx(math.pi / 4)
    assert cfg.site.longitude == pytest.approx(-math.pi / 2)
    assert cfg.site.azimuth == pytest.approx(math.pi)
    assert cfg.site.date == dt.date(2024, 5, 31)
    np.testing.assert_array_equal(cfg.range_sensors[0].direction_b, [0.0, 0.0, -1.0])


def test_site_date_as_string(io_tiny_session: Path) -> None:
    set_toml(
        io_tiny_session,
        BASE + "[site]\nlatitude_deg = 1.0\nlongitude_deg = 2.0\ndate = '2023-01-02'\n",
    )
    site = read_session(io_tiny_session).config.site
    assert site is not None and site.date == dt.date(2023, 1, 2)


# -- tables ------------------------------------------------------------------------------------
def test_missing_imu_table(io_tiny_session: Path) -> None:
    (io_tiny_session / "imu.csv").unlink()
    f = the_error(io_tiny_session)
    assert f.file == "imu" and "neither imu.parquet nor imu.csv" in f.message


def test_detector_required_for_survey_not_for_calibration(io_tiny_session: Path) -> None:
    (io_tiny_session / "detector.csv").unlink()
    f = the_error(io_tiny_session)
    assert f.file == "detector" and "'survey'" in f.message
    set_toml(io_tiny_session, 'format = "sweepmap-session/1"\nkind = "calibration"\n')
    assert read_session(io_tiny_session).detector is None


def test_missing_required_column(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", lambda d: d.pop("gyro_y"))
    f = the_error(io_tiny_session)
    assert (f.file, f.column, f.row) == ("imu.csv", "gyro_y", None)
    assert "required column missing" in f.message


def test_extra_columns_are_ignored(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    io_edit_csv(io_tiny_session / "imu.csv", lambda d: d.update(note=["x"] * len(d["time"])))
    assert read_session(io_tiny_session, strict=True).imu.acc_i.shape == (200, 3)


def test_both_suffixes_is_an_error(io_tiny_session: Path) -> None:
    (io_tiny_session / "imu.parquet").write_bytes(b"")
    f = the_error(io_tiny_session)
    assert f.file == "imu" and "both" in f.message


def test_corrupt_parquet_is_a_finding(io_tiny_session: Path) -> None:
    (io_tiny_session / "detector.csv").unlink()
    (io_tiny_session / "detector.parquet").write_bytes(b"not parquet at all")
    f = the_error(io_tiny_session)
    assert f.file == "detector.parquet" and "cannot read" in f.message


def test_ragged_csv_row_is_located(io_tiny_session: Path) -> None:
    p = io_tiny_session / "detector.csv"
    lines = p.read_text().splitlines()
    lines[1 + 17] += ",0.5"  # data row 17
    p.write_text("\n".join(lines) + "\n")
    f = the_error(io_tiny_session)
    assert (f.file, f.row) == ("detector.csv", 17)
    assert "4 fields" in f.message


def test_empty_table(io_tiny_session: Path) -> None:
    (io_tiny_session / "detector.csv").write_text("time,re,im\n")
    f = the_error(io_tiny_session)
    assert f.file == "detector.csv" and "no data rows" in f.message


def test_csv_error_past_the_first_block(tmp_path: Path) -> None:
    # pyarrow infers types on the first block; a bad cell far down must still be located.
    n = 300_000
    text = "time,a\n" + "".join(f"{i},{i}\n" for i in range(n - 1)) + f"{n - 1},oops\n"
    p = tmp_path / "big.csv"
    p.write_text(text)
    table = read_table(p)
    with pytest.raises(Exception) as info:
        column_as_float(table, "a")
    assert getattr(info.value, "row", None) == n - 1


# -- references, markers, truth ------------------------------------------------------------------
def test_reference_must_be_lab_stand_and_findings_are_prefixed(
    io_tiny_session: Path, tmp_path: Path
) -> None:
    import shutil

    ref = io_tiny_session / "reference" / "stand"
    shutil.copytree(io_tiny_session, tmp_path / "copy")
    shutil.copytree(tmp_path / "copy", ref)
    f = the_error(io_tiny_session)
    assert (f.file, f.column) == ("reference/stand/session.toml", "kind")
    set_toml(ref, 'format = "sweepmap-session/1"\nkind = "lab-stand"\ncolor = 1\n')
    s = read_session(io_tiny_session)
    assert set(s.references) == {"stand"}
    assert s.references["stand"].config.kind == "lab-stand"
    assert [w.file for w in s.findings] == ["reference/stand/session.toml"]


def test_markers_toml(io_tiny_session: Path) -> None:
    (io_tiny_session / "markers.toml").write_text(
        "[[marker]]\nid = 'M1'\ncode = 'FeAlFeAl'\npitch_m = 0.02\neasting = 1.0\n"
        "northing = 2.0\naxis_deg = 90.0\n"
        "[[marker]]\nid = 'M2'\ncode = 'AlFe'\npitch_m = 0.03\neasting = 0\nnorthing = 0\n"
        "depth_m = 0.01\ndisc_diameter_m = 0.01\n"
    )
    m1, m2 = read_session(io_tiny_session).markers
    assert m1 == MarkerSpec("M1", "FeAlFeAl", 0.02, 1.0, 2.0, 0.0094, 0.0, math.radians(90.0))
    assert (m2.depth_m, m2.disc_diameter_m, m2.axis) == (0.01, 0.01, 0.0)


@pytest.mark.parametrize(
    ("body", "column", "words"),
    [
        ("id = 'A'\ncode = 'FeCu'\npitch_m = 0.02\neasting = 0\nnorthing = 0\n",
         "marker[0].code", "Fe and Al"),
        ("id = 3\ncode = 'FeAl'\npitch_m = 0.02\neasting = 0\nnorthing = 0\n",
         "marker[0].id", "string"),
        ("id = 'A'\ncode = 'FeAl'\neasting = 0\nnorthing = 0\n", "marker[0].pitch_m", "missing"),
    ],
)
def test_bad_markers(io_tiny_session: Path, body: str, column: str, words: str) -> None:
    (io_tiny_session / "markers.toml").write_text("[[marker]]\n" + body)
    f = the_error(io_tiny_session)
    assert (f.file, f.column) == ("markers.toml", column)
    assert words in f.message


def test_duplicate_marker_id(io_tiny_session: Path) -> None:
    entry = "[[marker]]\nid = 'A'\ncode = 'FeAl'\npitch_m = 0.02\neasting = 0\nnorthing = 0\n"
    (io_tiny_session / "markers.toml").write_text(entry + entry)
    f = the_error(io_tiny_session)
    assert (f.file, f.column) == ("markers.toml", "marker[1].id")


def test_truth_needs_a_trajectory(io_tiny_session: Path) -> None:
    (io_tiny_session / "truth").mkdir()
    f = the_error(io_tiny_session)
    assert f.file == "truth/trajectory"


def test_truth_quaternion_norm(io_tiny_session: Path) -> None:
    (io_tiny_session / "truth").mkdir()
    (io_tiny_session / "truth" / "trajectory.csv").write_text(
        "time,easting,northing,upward,qw,qx,qy,qz\n0,0,0,0.1,1,0,0,0\n0.1,0,0,0.1,1,0.1,0,0\n"
    )
    f = the_error(io_tiny_session)
    assert (f.file, f.column, f.row) == ("truth/trajectory.csv", "qw", 1)


# -- writer ------------------------------------------------------------------------------------
def full_session(rng: np.random.Generator) -> Session:
    """Every part of the format, with awkward floats."""
    n, m, k = 120, 60, 30
    t = np.cumsum(rng.uniform(0.009, 0.011, n))
    imu = ImuData(
        time=t,
        acc_i=rng.normal(size=(n, 3)) + np.array([0, 0, 9.81]),
        gyro_i=rng.normal(size=(n, 3)) * 0.1,
        mag_i=rng.normal(size=(n, 3)) + np.array([20.0, 0.0, -40.0]),
        temperature=25.0 + rng.normal(size=n) / 3.0,
    )
    td = t[0] + np.arange(m) * 0.02
    detector = DetectorData(
        time=td,
        signal=rng.normal(size=m) * 1e-3 + 1j * rng.normal(size=m) * 1e-7,
        carriers={3000.0: rng.normal(size=m) + 1j * rng.normal(size=m), 12000.0: np.ones(m) * 1j},
    )
    ranges = rng.uniform(0.05, 0.3, size=(k, 2))
    ranges[3, 1] = np.nan
    rng_data = RangeData(time=t[0] + np.arange(k) * 0.04, ranges=ranges)
    incl = InclinometerData(
        time=t[0] + np.arange(k) * 0.04, pitch=rng.normal(size=k) * 0.1, roll=rng.normal(size=k)
    )
    config = SessionConfig(
        kind="survey",
        head=HeadConfig(diameter_m=0.3, tx_turns=20, phase=0.1234, gain=123.4, overlap_m=0.05),
        imu=ImuConfig(
            units="si",
            lever_arm_b=np.array([0.1, -0.02, 0.3]),
            quat_bi=np.array([0.5, 0.5, 0.5, 0.5]),
        ),
        range_sensors=(
            RangeSensorConfig(np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])),
            RangeSensorConfig(np.array([-0.1, 0.0, 0.0]), np.array([0.6, 0.0, -0.8])),
        ),
        site=SiteConfig(math.radians(52.1), math.radians(5.2), 12.5, dt.date(2024, 5, 1), 0.01),
        calibration_file="cal.toml",
    )
    trajectory = TruthTrajectory(
        time=t,
        position_n=rng.normal(size=(n, 3)),
        quat_nb=(q := rng.normal(size=(n, 4))) / np.linalg.norm(q, axis=1, keepdims=True),
    )
    markers = (MarkerSpec("007", "FeAlFeAl", 0.02, 1.5, -2.0, axis=0.3),)
    truth = Truth(
        trajectory=trajectory,
        targets=(TruthTarget("t1", "mine", "steel", 0.05, 1.0, 2.0, 0.1, True),),
        marker_passes=MarkerPasses(
            time=np.array([0.5, 0.7]),
            marker_id=np.array(["007", "007"]),
            speed=np.array([0.5, 0.6]),
            height=np.array([0.05, 0.06]),
            lateral_offset=np.array([0.0, -0.01]),
        ),
    )
    ref = Session(
        path=None,
        config=SessionConfig(kind="lab-stand", head=HeadConfig(), imu=ImuConfig()),
        imu=imu,
        detector=detector,
        truth=Truth(trajectory=trajectory),
    )
    return Session(
        path=None,
        config=config,
        imu=imu,
        detector=detector,
        range=rng_data,
        inclinometer=incl,
        markers=markers,
        references={"stand-a": ref},
        truth=truth,
    )


def assert_same_data(a: Session, b: Session) -> None:
    eq = np.testing.assert_array_equal
    eq(a.imu.time, b.imu.time)
    eq(a.imu.acc_i, b.imu.acc_i)
    eq(a.imu.gyro_i, b.imu.gyro_i)
    assert (a.imu.mag_i is None) == (b.imu.mag_i is None)
    if a.imu.mag_i is not None:
        eq(a.imu.mag_i, b.imu.mag_i)
        eq(a.imu.temperature, b.imu.temperature)
    assert (a.detector is None) == (b.detector is None)
    if a.detector is not None and b.detector is not None:
        eq(a.detector.time, b.detector.time)
        eq(a.detector.signal, b.detector.signal)
        assert a.detector.carriers.keys() == b.detector.carriers.keys()
        for f, v in a.detector.carriers.items():
            eq(v, b.detector.carriers[f])
    if a.range is not None:
        assert b.range is not None
        eq(a.range.time, b.range.time)
        eq(a.range.ranges, b.range.ranges)  # NaN == NaN for assert_array_equal
    if a.inclinometer is not None:
        assert b.inclinometer is not None
        eq(a.inclinometer.pitch, b.inclinometer.pitch)
        eq(a.inclinometer.roll, b.inclinometer.roll)
    assert a.markers == b.markers or all(
        x.id == y.id and x.code == y.code and math.isclose(x.axis, y.axis)
        for x, y in zip(a.markers, b.markers, strict=True)
    )
    if a.truth is not None:
        assert b.truth is not None
        eq(a.truth.trajectory.time, b.truth.trajectory.time)
        eq(a.truth.trajectory.position_n, b.truth.trajectory.position_n)
        eq(a.truth.trajectory.quat_nb, b.truth.trajectory.quat_nb)
        assert a.truth.targets == b.truth.targets
        if a.truth.marker_passes is not None:
            assert b.truth.marker_passes is not None
            eq(a.truth.marker_passes.marker_id, b.truth.marker_passes.marker_id)
            eq(a.truth.marker_passes.speed, b.truth.marker_passes.speed)
    assert a.references.keys() == b.references.keys()
    for name in a.references:
        assert_same_data(a.references[name], b.references[name])


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_round_trip_everything(tmp_path: Path, fmt: str) -> None:
    original = full_session(np.random.default_rng(7))
    out = write_session(original, tmp_path / "s", table_format=fmt)
    (out / "cal.toml").write_text("")
    back = read_session(out, strict=True)
    assert_same_data(original, back)
    c0, c1 = original.config, back.config
    assert c1.kind == c0.kind and c1.calibration_file == "cal.toml"
    assert c1.head.phase == pytest.approx(c0.head.phase, rel=1e-15)
    assert c1.head.gain == c0.head.gain and c1.head.overlap_m == c0.head.overlap_m
    np.testing.assert_allclose(c1.imu.quat_bi, c0.imu.quat_bi, rtol=1e-15)
    np.testing.assert_array_equal(c1.imu.lever_arm_b, c0.imu.lever_arm_b)
    assert len(c1.range_sensors) == 2
    np.testing.assert_allclose(c1.range_sensors[1].direction_b, [0.6, 0.0, -0.8], rtol=1e-15)
    assert c0.site is not None and c1.site is not None
    assert c1.site.latitude == pytest.approx(c0.site.latitude, rel=1e-15)
    assert c1.site.date == c0.site.date
    assert back.references["stand-a"].config.kind == "lab-stand"
    suffix = f".{fmt}"
    names = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert names == sorted(
        [
            "cal.toml", "session.toml", "markers.toml", f"imu{suffix}", f"detector{suffix}",
            f"range{suffix}", f"inclinometer{suffix}", f"truth/trajectory{suffix}",
            "truth/targets.toml", "truth/marker_passes.csv",
            "reference/stand-a/session.toml", f"reference/stand-a/imu{suffix}",
            f"reference/stand-a/detector{suffix}", f"reference/stand-a/truth/trajectory{suffix}",
        ]
    )


def test_session_toml_is_readable_text(tmp_path: Path) -> None:
    out = write_session(full_session(np.random.default_rng(1)), tmp_path / "s")
    text = (out / "session.toml").read_text()
    assert "rotation = [0.5, 0.5, 0.5, 0.5]" in text
    assert "phase_deg = " in text and "latitude_deg = 52.1" in text
    assert "date = 2024-05-01" in text


def test_writer_refuses_non_empty_directory(tmp_path: Path, io_tiny_session: Path) -> None:
    s = read_session(io_tiny_session)
    out = tmp_path / "target"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_session(s, out)
    write_session(s, out, table_format="parquet", overwrite=True)
    write_session(s, out, table_format="csv", overwrite=True)
    assert not (out / "imu.parquet").exists() and (out / "imu.csv").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert_same_data(s, read_session(out))
    with pytest.raises(ValueError, match="table_format"):
        write_session(s, tmp_path / "x", table_format="xlsx")


def test_session_error_lists_each_finding_on_its_own_line(io_tiny_session: Path) -> None:
    set_toml(io_tiny_session, 'format = "x"\nkind = "y"\n')
    with pytest.raises(SessionError) as info:
        read_session(io_tiny_session)
    lines = str(info.value).splitlines()
    assert len(lines) == 1 + len(info.value.findings)
    assert lines[1:] == [str(f) for f in info.value.findings]
    assert isinstance(info.value, ValueError)


def test_validate_session_never_raises(tmp_path: Path) -> None:
    assert errors(validate_session(tmp_path / "missing"))
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "session.toml").write_bytes(b"\xff\xfe\x00garbage")
    (tmp_path / "junk" / "imu.csv").write_bytes(b"\x00\x01\x02")
    assert errors(validate_session(tmp_path / "junk"))


# -- tables: property tests ------------------------------------------------------------------
floats64 = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    values=hnp.arrays(np.float64, st.integers(1, 40), elements=floats64),
    text=st.lists(st.text(min_size=0, max_size=8), min_size=1, max_size=1),
    fmt=st.sampled_from(["parquet", "csv"]),
)
def test_tables_round_trip_exactly(
    tmp_path_factory: pytest.TempPathFactory, values: np.ndarray, text: list[str], fmt: str
) -> None:
    folder = tmp_path_factory.mktemp("t")
    labels = np.array((text * len(values))[: len(values)], dtype=np.str_)
    labels = np.char.replace(np.char.replace(labels, "\r", " "), "\n", " ")
    path = write_table(folder, "x", {"v": values, "label": labels}, fmt)
    table = read_table(path, string_columns=("label",))
    back = column_as_float(table, "v")
    np.testing.assert_array_equal(back, values)
    real = ~np.isnan(values)
    assert np.array_equal(np.signbit(back[real]), np.signbit(values[real]))
    if fmt == "parquet" or all(s.strip() == s for s in labels):
        np.testing.assert_array_equal(column_as_str(table, "label"), labels)


# -- inspect ------------------------------------------------------------------------------------
def test_inspect_report_and_rendering(io_tiny_session: Path, io_edit_csv: Edit) -> None:
    import io

    from rich.console import Console

    from sweepmap.io.inspect import inspect_session, render_inspect

    report = inspect_session(io_tiny_session)
    assert report.ok and report.kind == "survey" and report.imu_units == "si"
    imu, det = report.streams
    assert (imu.name, imu.file, imu.rows, imu.gaps) == ("imu", "imu.csv", 200, 0)
    assert imu.start == 0.0 and imu.end == pytest.approx(1.99)
    assert imu.duration_s == pytest.approx(1.99) and imu.rate_hz == pytest.approx(100.0)
    assert det.rate_hz == pytest.approx(50.0)
    lo, hi = imu.ranges["acc_z"]
    assert 9.7 < lo < 9.81 < hi < 9.9

    io_edit_csv(io_tiny_session / "imu.csv", lambda d: d["acc_x"].__setitem__(5, "abc"))
    (io_tiny_session / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\ncolour = 1\n'
    )
    report = inspect_session(io_tiny_session)
    assert not report.ok and len(report.errors) == 1 and len(report.warnings) == 1
    assert "acc_x" not in report.streams[0].ranges and report.streams[0].rows == 200
    buffer = io.StringIO()
    render_inspect(report, Console(file=buffer, width=200, color_system=None))
    text = buffer.getvalue()
    assert "1 error(s), 1 warning(s)" in text
    assert "error: imu.csv, column 'acc_x', row 5" in text
    assert "warning: session.toml, column 'colour'" in text
    assert "detector.csv" in text and "Value ranges" in text
    assert inspect_session(io_tiny_session / "absent").errors


finite64 = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(
    max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=hnp.arrays(np.float64, st.tuples(st.integers(2, 30), st.just(6)), elements=finite64),
    steps=hnp.arrays(np.float64, 30, elements=st.floats(1e-6, 1e3)),
    fmt=st.sampled_from(["parquet", "csv"]),
)
def test_random_sessions_round_trip(
    tmp_path_factory: pytest.TempPathFactory, data: np.ndarray, steps: np.ndarray, fmt: str
) -> None:
    n = data.shape[0]
    time = np.cumsum(steps[:n]) - 1.0
    session = Session(
        path=None,
        config=SessionConfig(kind="calibration", head=HeadConfig(), imu=ImuConfig()),
        imu=ImuData(time=time, acc_i=data[:, :3], gyro_i=data[:, 3:]),
        detector=None,
    )
    out = write_session(session, tmp_path_factory.mktemp("r") / "s", table_format=fmt)
    back = read_session(out)  # magnitudes may draw unit or saturation warnings, not errors
    assert_same_data(session, back)


def test_empty_marker_passes_are_allowed(io_tiny_session: Path) -> None:
    truth = io_tiny_session / "truth"
    truth.mkdir()
    (truth / "trajectory.csv").write_text(
        "time,easting,northing,upward,qw,qx,qy,qz\n0,0,0,0.1,1,0,0,0\n0.1,0,0,0.1,1,0,0,0\n"
    )
    (truth / "marker_passes.csv").write_text("time,marker_id,speed,height,lateral_offset\n")
    s = read_session(io_tiny_session, strict=True)
    assert s.truth is not None and s.truth.marker_passes is not None
    assert s.truth.marker_passes.time.shape == (0,) and s.truth.targets == ()
