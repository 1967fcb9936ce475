"""Fuzzing every TOML reader (issue 10, "readers"): session.toml, markers.toml, truth/targets.toml,
truth/sensor_errors.toml, calibration files, scenario files, the process configuration and the
target library.

Each test starts from a valid document, damages it the way files get damaged -- a value of
the wrong type (string for a number, table for an array, ...), a missing or an extra key,
huge values (1e308, 10**400, ``1e400`` which TOML reads as inf), NaN and inf, an element of an
array replaced, a file cut at a random byte, random bits flipped -- and asserts the one
property every reader promises: it either returns an object that satisfies the invariants of
its type (finite where required, positive where required, the right shapes), or raises its
module's documented error with a message that names the file. Any other exception (KeyError,
TypeError, OverflowError, tomllib.TOMLDecodeError, ...) fails the test, and so does a numpy
RuntimeWarning (an overflow or an invalid operation on junk input).
"""

from __future__ import annotations

import copy
import datetime as dt
import math
import os
import shutil
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.model import (
    Calibration,
    InclinometerCorrection,
    NoiseParameters,
    TriadCalibration,
)
from sweepmap.io.session import SessionError, read_session, write_session
from sweepmap.pipeline_config import ConfigError, ProcessConfig, load_process_config
from sweepmap.sim.scenario import Scenario, ScenarioError, load_scenario
from sweepmap.targets.library import Library, LibraryError, load_library
from sweepmap.types import (
    DetectorData,
    HeadConfig,
    ImuConfig,
    ImuData,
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

#: Examples per fuzz test: 60 keeps the file fast; ``SWEEPMAP_FUZZ_EXAMPLES=2000`` fuzzes deeper.
EXAMPLES = int(os.environ.get("SWEEPMAP_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

Path_ = tuple[str | int, ...]

# -- damaging a TOML document ------------------------------------------------------------------
_TEXT = st.text(st.characters(exclude_categories=["Cs"]), max_size=8)
#: Values that do not belong where they are put: every TOML type, and the numbers that break
#: arithmetic (10**400 is a valid TOML integer that no float can hold).
BAD_VALUES: st.SearchStrategy[Any] = st.one_of(
    _TEXT,
    st.sampled_from([0, -1, 1, 3, 2**63 - 1, -(2**63), 10**400, -(10**400)]),
    st.sampled_from(
        [math.nan, -math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, 0.0, 1e-300, -2.5]
    ),
    st.booleans(),
    st.just([]),
    st.lists(st.one_of(st.integers(-3, 3), _TEXT, st.floats(), st.booleans()), max_size=5),
    st.lists(st.dictionaries(st.sampled_from("ab"), st.integers(0, 2), max_size=1), max_size=2),
    st.dictionaries(st.sampled_from(["a", "kind", "x"]), st.integers(-2, 2), max_size=2),
    st.sampled_from(
        [dt.date(2024, 1, 31), dt.datetime(2024, 1, 31, 12, 0), dt.time(1, 2, 3), "2024-13-45"]
    ),
)


def _paths(node: Any, prefix: Path_ = ()) -> Iterator[Path_]:
    """Every key path in a TOML document (tables, arrays and their elements, leaves)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _tables(node: Any, prefix: Path_ = ()) -> Iterator[Path_]:
    if isinstance(node, dict):
        yield prefix
        for k, v in node.items():
            yield from _tables(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _tables(v, (*prefix, i))


def _at(doc: Any, path: Path_) -> Any:
    for p in path:
        doc = doc[p]
    return doc


@st.composite
def damaged_document(draw: st.DrawFn, doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with one to three values replaced, keys deleted or unknown keys added."""
    out = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(out))
        op = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
        if op == "add" or not paths:
            table = _at(out, draw(st.sampled_from(list(_tables(out)))))
            key = draw(st.sampled_from(["colour", "diameter", "x", "Kind", "rate_Hz"]))
            table[key] = copy.deepcopy(draw(BAD_VALUES))  # never alias a drawn object
            continue
        path = draw(st.sampled_from(paths))
        parent = _at(out, path[:-1])
        if op == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = copy.deepcopy(draw(BAD_VALUES))
    return out


@st.composite
def damaged_text(draw: st.DrawFn, doc: dict[str, Any]) -> bytes:
    """The TOML text of ``doc``, damaged as a document or as bytes (cut, bits flipped, a
    number written ``1e400``, a line of garbage)."""
    how = draw(
        st.sampled_from(["document", "document", "document", "cut", "flip", "1e400", "line"])
    )
    if how == "document":
        return tomli_w.dumps(draw(damaged_document(doc))).encode()
    data = bytearray(tomli_w.dumps(doc).encode())
    if how == "cut":
        return bytes(data[: draw(st.integers(0, len(data)))])
    if how == "flip":
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(data)
    lines = bytes(data).split(b"\n")
    if how == "1e400":
        numeric = [
            i
            for i, ln in enumerate(lines)
            if b" = " in ln and ln.split(b" = ")[1][:1] in b"-0123456789"
        ]
        if numeric:
            i = draw(st.sampled_from(numeric))
            big = draw(st.sampled_from([b"1e400", b"-1e400"]))
            lines[i] = lines[i].split(b" = ")[0] + b" = " + big
        return b"\n".join(lines)
    i = draw(st.integers(0, len(lines)))
    garbage = draw(
        st.sampled_from([b"[", b"x = ", b"= 1", b"[[head]]", b"a = [1, 2", b"\x00", b"\xff"])
    )
    return b"\n".join([*lines[:i], garbage, *lines[i:]])


def _finite(x: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


def _unit(v: Any, tol: float) -> bool:
    return abs(float(np.linalg.norm(np.asarray(v, float))) - 1.0) <= tol


def outcome(read: Callable[[], Any], error: type[Exception], label: str) -> Any:
    """``read()``; None when it raised ``error`` naming ``label``; anything else propagates.

    numpy's RuntimeWarnings become errors: junk input must not compute junk quietly.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            return read()
        except error as exc:
            text = str(exc)
            assert label in text, f"the message does not name {label!r}: {text}"
            assert "Traceback" not in text
            return None


# -- session directories -----------------------------------------------------------------------
def _session() -> Session:
    rng = np.random.default_rng(3)
    n = 60
    t = np.arange(n, dtype=np.float64) * 0.01
    imu = ImuData(
        time=t,
        acc_i=rng.normal(0, 0.05, (n, 3)) + np.array([0.0, 0.0, 9.81]),
        gyro_i=rng.normal(0, 0.01, (n, 3)),
        mag_i=rng.normal(0, 0.1, (n, 3)) + np.array([20.0, 0.0, -40.0]),
    )
    m = 30
    tm = np.arange(m, dtype=np.float64) * 0.02
    signal = np.asarray(rng.normal(size=m) * 1e-3, dtype=np.complex128)
    det = DetectorData(time=tm, signal=signal)
    rng_data = RangeData(time=tm, ranges=rng.uniform(0.05, 0.2, (m, 1)))
    config = SessionConfig(
        kind="survey",
        head=HeadConfig(overlap_m=0.05),
        imu=ImuConfig(lever_arm_b=np.array([0.1, 0.0, 0.05])),
        range_sensors=(RangeSensorConfig(np.array([0.1, 0, 0.05]), np.array([0.0, 0, -1])),),
        site=SiteConfig(math.radians(50.0), math.radians(14.0), 250.0, dt.date(2026, 6, 1)),
    )
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    truth = Truth(
        trajectory=TruthTrajectory(t, rng.normal(size=(n, 3)), q),
        targets=(TruthTarget("T1", "sphere", "steel", 0.02, 0.1, 0.2, 0.05, True),),
        sensor_errors={"accelerometer_bias": np.array([0.01, -0.02, 0.03])},
    )
    ref = Session(
        path=None,
        config=SessionConfig(kind="lab-stand", head=HeadConfig(), imu=ImuConfig()),
        imu=imu,
        detector=det,
    )
    return Session(
        path=None,
        config=config,
        imu=imu,
        detector=det,
        range=rng_data,
        markers=(MarkerSpec("M1", "FeAlFeAl", 0.05, -0.5, 0.0, axis=0.1),),
        references={"stand": ref},
        truth=truth,
    )


@pytest.fixture(scope="module")
def template_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A valid survey session with every TOML file of the format (CSV tables)."""
    root = write_session(_session(), tmp_path_factory.mktemp("tpl") / "s", table_format="csv")
    read_session(root)  # the template itself is valid
    return root


SESSION_TOML_FILES = [
    "session.toml",
    "markers.toml",
    "truth/targets.toml",
    "truth/sensor_errors.toml",
    "reference/stand/session.toml",
]


def assert_valid_session(s: Session) -> None:
    """The invariants of a :class:`Session` the reader promises (docs/session-format.md)."""
    cfg = s.config
    assert cfg.kind in ("survey", "calibration", "lab-stand")
    h = cfg.head
    for v in (h.diameter_m, h.frequency_hz, h.tx_current_a):
        assert math.isfinite(v) and v > 0
    assert math.isfinite(h.gain) and h.gain != 0 and math.isfinite(h.phase)
    assert isinstance(h.tx_turns, int) and h.tx_turns > 0 and isinstance(h.rx_turns, int)
    assert h.overlap_m is None or math.isfinite(h.overlap_m)
    assert _finite(cfg.imu.lever_arm_b) and cfg.imu.lever_arm_b.shape == (3,)
    assert cfg.imu.quat_bi.shape == (4,) and _unit(cfg.imu.quat_bi, 1e-12)
    for rs in cfg.range_sensors:
        assert _finite(rs.position_b) and _unit(rs.direction_b, 1e-12)
    if cfg.site is not None:
        assert abs(cfg.site.latitude) <= math.pi / 2 and abs(cfg.site.longitude) <= math.pi
        assert math.isfinite(cfg.site.altitude_m) and math.isfinite(cfg.site.azimuth)
    for stream in (s.imu, s.detector, s.range, s.inclinometer):
        if stream is None:
            continue
        t = stream.time
        assert t.ndim == 1 and t.size > 0 and _finite(t) and np.all(np.diff(t) > 0)
    n = s.imu.time.size
    assert s.imu.acc_i.shape == (n, 3) and _finite(s.imu.acc_i) and _finite(s.imu.gyro_i)
    # NaN in mag_* is a missing magnetometer reading (a dropout); inf never is
    assert s.imu.mag_i is None or (
        s.imu.mag_i.shape == (n, 3) and not np.any(np.isinf(s.imu.mag_i))
    )
    if s.detector is not None:
        assert _finite(s.detector.signal.view(float))
    if s.range is not None:
        assert not np.any(np.isinf(s.range.ranges))
    for mk in s.markers:
        assert mk.pitch_m > 0 and mk.disc_diameter_m > 0 and len(mk.discs) > 0
        assert _finite([mk.easting, mk.northing, mk.depth_m, mk.axis])
    if s.truth is not None:
        tr = s.truth.trajectory
        assert _finite(tr.position_n) and np.all(np.diff(tr.time) > 0)
        assert np.all(np.abs(np.linalg.norm(tr.quat_nb, axis=1) - 1) <= 1e-6)
        for tg in s.truth.targets:
            assert tg.diameter_m > 0 and _finite([tg.easting, tg.northing, tg.depth_m])
            assert isinstance(tg.threat, bool)
        for name, values in s.truth.sensor_errors.items():
            assert isinstance(name, str) and values.ndim == 1 and _finite(values)
    for ref in s.references.values():
        assert ref.config.kind == "lab-stand"
        assert_valid_session(ref)


def read_outcome(root: Path) -> Session | None:
    """read_session: a valid session, or a SessionError whose findings locate every problem
    (never an internal error: that is a bug caught by the reader's safety net)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            s = read_session(root)
        except SessionError as exc:
            assert exc.findings and any(f.severity == "error" for f in exc.findings)
            for f in exc.findings:
                assert "internal error" not in f.message, str(exc)
                assert f.file and f.message
            return None
    assert_valid_session(s)
    for f in s.findings:
        assert f.severity == "warning" and "internal error" not in f.message
    return s


def _copy(template: Path, tmp: pytest.TempPathFactory) -> Path:
    return Path(shutil.copytree(template, tmp.mktemp("case") / "s"))


@FUZZ
@given(data=st.data(), file=st.sampled_from(SESSION_TOML_FILES))
def test_session_toml_files_damaged(
    template_session: Path,
    tmp_path_factory: pytest.TempPathFactory,
    data: st.DataObject,
    file: str,
) -> None:
    """Every TOML file of a session, damaged: a valid Session or a SessionError locating it."""
    import tomllib

    root = _copy(template_session, tmp_path_factory)
    doc = tomllib.loads((root / file).read_text())
    (root / file).write_bytes(data.draw(damaged_text(doc)))
    read_outcome(root)


@pytest.mark.parametrize(
    ("text", "column", "words"),
    [
        (
            "[head]\ntx_turns = 100000000000000000000000000000000000000000000000000000000000000"
            "00000000000000000000000000000000000000000000000000000000000000000000000000000000"
            "00000000000000000000000000000000000000000000000000000000000000000000000000000000"
            "00000000000000000000000000000000000000000000000000000000000000000000000000000000"
            "0000000000000000\n",
            "head.tx_turns",
            "too large",
        ),
        ("[head]\ndiameter_m = 1" + "0" * 400 + "\n", "head.diameter_m", "too large"),
        ("[head]\nfrequency_hz = 1e400\n", "head.frequency_hz", "finite"),
        ("[site]\nlatitude_deg = nan\nlongitude_deg = 0\n", "site.latitude_deg", "finite"),
        ("[imu]\nrotation = [1, 0, 0, 1e400]\n", "imu.rotation", "finite"),
        (
            "[site]\nlatitude_deg = 50\nlongitude_deg = 14\naltitude_m = 1e300\n",
            "site.altitude_m",
            "within",
        ),
        ("[head]\ndiameter_m = 1e6\n", "head.diameter_m", "within"),
        (
            "[[range_sensor]]\nposition_m = [0, 0, 0]\ndirection = [1e308, 1e308, 0]\n",
            "range_sensor[0].direction",
            "",
        ),
    ],
)
def test_session_toml_huge_and_non_finite_numbers(
    io_tiny_session: Path, text: str, column: str, words: str
) -> None:
    """10**400 (a valid TOML integer no float holds), 1e400 (TOML reads inf) and nan are
    errors at their key -- or, for a direction of huge but finite numbers, it is normalised
    without overflowing."""
    (io_tiny_session / "session.toml").write_text(
        'format = "sweepmap-session/1"\nkind = "survey"\n' + text
    )
    s = read_outcome(io_tiny_session)
    if column.startswith("range_sensor"):
        assert s is not None  # a finite direction is valid however long it is
        np.testing.assert_allclose(s.config.range_sensors[0].direction_b, [0.5**0.5, 0.5**0.5, 0])
        return
    with pytest.raises(SessionError) as info:
        read_session(io_tiny_session)
    (f,) = [f for f in info.value.findings if f.severity == "error"]
    assert (f.file, f.column) == ("session.toml", column)
    assert words in f.message


def test_session_toml_not_utf8(io_tiny_session: Path) -> None:
    text = b'format = "sweepmap-session/1"\nkind = "\xe9"\n'  # Latin-1, not UTF-8
    (io_tiny_session / "session.toml").write_bytes(text)
    with pytest.raises(SessionError) as info:
        read_session(io_tiny_session)
    (f,) = info.value.findings
    assert f.file == "session.toml" and "not UTF-8 text" in f.message


def test_sensor_errors_that_are_not_finite_numbers_are_ignored_with_a_warning(
    io_tiny_session: Path,
) -> None:
    """truth/sensor_errors.toml is for information: a NaN, an inf (1e400), a 10**400 or a
    string entry is dropped with a warning naming it (docs/session-format.md); the rest is
    read."""
    truth = io_tiny_session / "truth"
    truth.mkdir()
    (truth / "trajectory.csv").write_text(
        "time,easting,northing,upward,qw,qx,qy,qz\n0,0,0,0.1,1,0,0,0\n0.1,0,0,0.1,1,0,0,0\n"
    )
    (truth / "sensor_errors.toml").write_text(
        f"gyroscope_bias = [0.001, 0.002, 0.003]\naccelerometer_bias = [nan, 0, 0]\n"
        f"accelerometer_scale = 1e400\nmagnetometer_bias = {HUGE_INT}\nx = 'text'\n"
    )
    s = read_outcome(io_tiny_session)
    assert s is not None and s.truth is not None
    assert list(s.truth.sensor_errors) == ["gyroscope_bias"]
    ignored = {f.column for f in s.findings if f.file == "truth/sensor_errors.toml"}
    assert ignored == {"accelerometer_bias", "accelerometer_scale", "magnetometer_bias", "x"}


# -- calibration files --------------------------------------------------------------------------
def _calibration() -> Calibration:
    rng = np.random.default_rng(0)

    def triad(units: str) -> TriadCalibration:
        return TriadCalibration(
            bias=rng.normal(0, 0.1, 3),
            scale=1 + rng.normal(0, 0.01, 3),
            misalignment=rng.normal(0, 1e-3, 3),
            units=units,
            bias_sd=np.full(3, 1e-3),
            static_intervals=36,
            rmse_before=0.3,
            rmse_after=0.002,
            method="lm",
            iterations=3,
            reference=9.81,
        )

    return Calibration(
        "adis16405 #1",
        dt.datetime(2026, 12, 14, 19, 0, tzinfo=dt.UTC),
        "cal",
        "si",
        triad("m/s^2"),
        triad("rad/s"),
        triad("uT"),
        NoiseParameters(np.full(3, 5e-3), np.full(3, 2e-3), np.full(3, 9e-4), np.full(3, 1e-4)),
        InclinometerCorrection(
            np.array([0, 1.0, 0]), np.array([0, 1.0, 0]), np.zeros(10), np.zeros(10)
        ),
    )


@pytest.fixture(scope="module")
def calibration_doc(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    import tomllib

    path = write_calibration(_calibration(), tmp_path_factory.mktemp("cal") / "c.toml")
    return tomllib.loads(path.read_text())


def assert_valid_calibration(c: Calibration) -> None:
    assert isinstance(c.sensor, str) and isinstance(c.source, str)
    assert c.raw_units in ("si", "counts") and isinstance(c.created, dt.datetime)
    for name in ("accelerometer", "gyroscope", "magnetometer"):
        t = getattr(c, name)
        if t is None:
            continue
        for v in (t.bias, t.scale, t.misalignment):
            assert v.shape == (3,) and _finite(v)
        assert np.all(t.scale != 0) and _finite(t.matrix)
        assert t.alignment.shape == (4,) and _unit(t.alignment, 1e-6)
        for v in (t.bias_sd, t.scale_sd, t.misalignment_sd):  # NaN = unknown, never inf
            assert v.shape == (3,) and not np.any(np.isinf(v))
        assert isinstance(t.static_intervals, int) and t.static_intervals >= 0
        assert isinstance(t.iterations, int) and t.iterations >= 0
        assert isinstance(t.units, str) and isinstance(t.method, str)
        for v in (t.rmse_before, t.rmse_after, t.reference):
            assert not math.isinf(v)
    if c.noise is not None:
        n = c.noise
        for v in (
            n.acc_noise_density,
            n.acc_bias_instability,
            n.gyro_noise_density,
            n.gyro_bias_instability,
            n.mag_noise_density,
        ):
            assert v.shape == (3,) and not np.any(np.isinf(v)) and not np.any(v < 0)
    if c.inclinometer is not None:
        i = c.inclinometer
        assert i.pitch_transfer.shape == (3,) and _finite(i.pitch_transfer)
        assert i.roll_cross_axis.shape == (10,) and _finite(i.roll_cross_axis)


@FUZZ
@given(data=st.data())
def test_calibration_file_damaged(
    calibration_doc: dict[str, Any],
    tmp_path_factory: pytest.TempPathFactory,
    data: st.DataObject,
) -> None:
    path = tmp_path_factory.mktemp("c") / "cal.toml"
    path.write_bytes(data.draw(damaged_text(calibration_doc)))
    cal = outcome(lambda: read_calibration(path), CalibrationFileError, str(path))
    if cal is not None:
        assert_valid_calibration(cal)


def test_calibration_file_not_a_file(tmp_path: Path) -> None:
    """A directory or an unreadable path is a CalibrationFileError, not an OSError."""
    with pytest.raises(CalibrationFileError, match="cannot read"):
        read_calibration(tmp_path)


# -- scenario files ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scenario_doc() -> dict[str, Any]:
    import tomllib
    from importlib import resources

    doc = tomllib.loads(resources.files("sweepmap.presets").joinpath("pinpoint.toml").read_text())
    # every section the reader parses, so that each can be damaged
    doc["head"] = {"diameter_m": 0.28, "tx_turns": 17, "phase_deg": 5.0}
    doc["detector"] = {"rate_hz": 50.0, "carriers_hz": [4000.0]}
    doc["range"] = {"noise_m": 0.002}
    doc["inclinometer"] = {"enabled": True, "range_deg": 8.0}
    doc["range_sensor"] = [{"position_m": [0.12, 0.0, 0.05], "direction": [0.0, 0.0, -1.0]}]
    return doc


def assert_valid_scenario(sc: Scenario) -> None:
    assert isinstance(sc.name, str) and sc.kind in ("survey", "calibration", "lab-stand")
    assert math.isfinite(sc.duration_s) and sc.duration_s > 0 and isinstance(sc.seed, int)
    site = sc.site
    assert _finite([site.latitude, site.longitude, site.altitude_m, site.azimuth])
    assert site.date is None or isinstance(site.date, dt.date)
    h = sc.head
    for v in (h.diameter_m, h.frequency_hz, h.tx_current_a):
        assert isinstance(v, float) and math.isfinite(v) and v > 0
    assert isinstance(h.gain, float) and math.isfinite(h.gain) and h.gain != 0
    assert isinstance(h.phase, float) and math.isfinite(h.phase)
    assert isinstance(h.tx_turns, int) and h.tx_turns > 0
    assert isinstance(h.rx_turns, int) and h.rx_turns > 0
    assert h.tx_side in ("+x", "-x", "+y", "-y") and h.chord_axis in ("x", "y")
    for sim in (sc.imu, sc.detector, sc.range, sc.inclinometer):
        for name, value in vars(sim).items():
            if isinstance(value, float):
                assert math.isfinite(value), name
    assert sc.imu.rate_hz > 0 and sc.detector.rate_hz > 0 and sc.range.rate_hz > 0
    for rs in sc.range_sensors:
        assert rs.position_b.shape == (3,) and _finite(rs.position_b)
        assert _unit(rs.direction_b, 1e-9)
    for mk in sc.markers:
        assert isinstance(mk.id, str) and len(mk.discs) > 0 and mk.pitch_m > 0
        assert _finite([mk.easting, mk.northing, mk.depth_m, mk.axis])
    for tg in sc.targets:
        assert isinstance(tg.id, str) and isinstance(tg.threat, bool)
        assert tg.diameter_m > 0 and _finite([tg.easting, tg.northing, tg.depth_m, tg.tilt])
    rt = sc.random_targets
    assert isinstance(rt.count, int) and rt.count >= 0 and 0 <= rt.threat_fraction <= 1
    assert isinstance(sc.motion, dict) and isinstance(sc.reference_passes, tuple)
    assert all(isinstance(r, dict) for r in sc.reference_passes)


@FUZZ
@given(data=st.data())
def test_scenario_file_damaged(
    scenario_doc: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    path = tmp_path_factory.mktemp("sc") / "scenario.toml"
    path.write_bytes(data.draw(damaged_text(scenario_doc)))
    sc = outcome(lambda: load_scenario(path), ScenarioError, str(path))
    if sc is not None:
        assert_valid_scenario(sc)


# -- the process configuration -----------------------------------------------------------------
@pytest.fixture(scope="module")
def config_doc() -> dict[str, Any]:
    import tomllib

    from sweepmap.pipeline_config import default_config_toml

    return tomllib.loads(default_config_toml())


def assert_valid_config(cfg: ProcessConfig) -> None:
    """Every field has its declared type and every float is finite."""
    from dataclasses import fields

    def check(v: Any, where: str) -> None:
        if isinstance(v, float):
            assert math.isfinite(v), where
        elif isinstance(v, tuple):
            for x in v:
                check(x, where)

    for section in fields(cfg):
        obj = getattr(cfg, section.name)
        for f in fields(obj):
            check(getattr(obj, f.name), f"{section.name}.{f.name}")


@FUZZ
@given(data=st.data())
def test_process_config_damaged(
    config_doc: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    path = tmp_path_factory.mktemp("cfg") / "config.toml"
    path.write_bytes(data.draw(damaged_text(config_doc)))
    cfg = outcome(lambda: load_process_config(path), ConfigError, str(path))
    if cfg is not None:
        assert_valid_config(cfg)


# -- the target library ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def library_doc() -> dict[str, Any]:
    import tomllib
    from importlib import resources

    text = resources.files("sweepmap.targets").joinpath("library.toml").read_text()
    doc = tomllib.loads(text)
    return {"item": doc["item"][:4]}  # a composite and three single-part items


def assert_valid_library(lib: Library) -> None:
    names = lib.names
    assert len(set(names)) == len(names)
    for item in lib:
        assert isinstance(item.name, str) and item.name and isinstance(item.threat, bool)
        assert 0 < item.scale[0] <= item.scale[1] and math.isfinite(item.scale[1])
        assert 0 <= item.tilt[0] <= item.tilt[1] <= math.pi + 1e-12
        assert math.isfinite(item.weight) and item.weight > 0
        for part in item.parts:
            assert math.isfinite(part.diameter_m) and part.diameter_m > 0
            assert math.isfinite(part.offset_m)
        for s in item.scale:  # the physics of both ends of the size range is a number
            assert _finite(item.moment_tensor(8000.0, s).view(float))


@FUZZ
@given(data=st.data())
def test_target_library_damaged(
    library_doc: dict[str, Any], tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    path = tmp_path_factory.mktemp("lib") / "items.toml"
    path.write_bytes(data.draw(damaged_text(library_doc)))
    lib = outcome(lambda: load_library(path), LibraryError, str(path))
    if lib is not None:
        assert_valid_library(lib)


# -- the same bad numbers in every reader, deterministically ------------------------------------
HUGE_INT = "1" + "0" * 400  # a valid TOML integer (tomllib reads it) that overflows a float


def _calibration_text(tmp: Path, key: str, value: str) -> Path:
    """A calibration file whose ``[accelerometer] key`` is the TOML text ``value``."""
    import tomllib

    path = write_calibration(_calibration(), tmp / "c.toml")
    doc = tomllib.loads(path.read_text())
    doc["accelerometer"][key] = "@VALUE@"
    path.write_text(tomli_w.dumps(doc).replace('"@VALUE@"', value))
    return path


READER_CASES: list[tuple[str, Callable[[Path], Path], str]] = [
    ("calibration", lambda t: _calibration_text(t, "static_intervals", HUGE_INT), "whole number"),
    ("calibration", lambda t: _calibration_text(t, "rmse_after", "1e400"), "finite"),
    ("calibration", lambda t: _calibration_text(t, "iterations", "2.5"), "whole number"),
    ("calibration", lambda t: _calibration_text(t, "bias", '"123"'), "list of numbers"),
    ("calibration", lambda t: _calibration_text(t, "bias_sdd", "[1, 2, 3]"), "unknown"),
    ("calibration", lambda t: _calibration_text(t, "alignment", "[nan, nan, nan, nan]"), "finite"),
    ("scenario", lambda t: _write(t, f"[imu]\nrate_hz = {HUGE_INT}\n"), "rate_hz"),
    ("scenario", lambda t: _write(t, "[imu]\nrate_hz = -100.0\n"), "0 < rate_hz"),
    ("scenario", lambda t: _write(t, "[detector]\nbits = 13.7\n"), "bits"),
    (
        "scenario",
        lambda t: _write(t, '[[target]]\neasting = 0\nnorthing = 0\nthreat = "no"\n'),
        "threat",
    ),
    ("scenario", lambda t: _write(t, 'seed = "1"\n'), "seed"),
    ("scenario", lambda t: _write(t, "site = 5\n"), "site"),
    ("scenario", lambda t: _write(t, "[head]\ntx_turns = 0\n"), "tx_turns"),
    ("scenario", lambda t: _write(t, '[head]\ntx_side = "+x"\n'), "opposite"),
    ("scenario", lambda t: _write(t, '[random_targets]\nregion_m = "0123"\n'), "region_m"),
    (
        "scenario",
        lambda t: _write(t, "[detector]\ndrift_correlation_s = 0.0\n"),
        "drift_correlation_s",
    ),
    ("scenario", lambda t: _write(t, "duration_s = 0.4\n[imu]\nrate_hz = 2.0\n"), "needs 2 to"),
    ("scenario", lambda t: _write(t, "[soil]\ntau_max = 0.0\n"), "tau_min < tau_max"),
    ("scenario", lambda t: _write(t, "[site]\naltitude_m = 1e300\n"), "altitude_m"),
    ("scenario", lambda t: _write(t, "[head]\ndiameter_m = 1e300\n"), "diameter_m"),
    ("scenario", lambda t: _write(t, "[head]\nfrequency_hz = 5e-324\n"), "frequency_hz"),
    ("scenario", lambda t: _write(t, "[head]\ndiameter_m = 1e-9\n"), "0.01 to 2 m"),
    ("scenario", lambda t: _write(t, "[range]\ndropout_per_s = 1e9\n"), "event rate"),
    ("scenario", lambda t: _write(t, "[imu]\ndrift_ppm = 1e9\n"), "clock drift"),
    (
        "scenario",
        lambda t: _write(t, "[random_targets]\nregion_m = [1e300, 0, 0, 1]\n"),
        "min <= max",
    ),
    ("config", lambda t: _write(t, f"[imaging]\nspacing = {HUGE_INT}\n"), "too large"),
    ("config", lambda t: _write(t, "[imaging]\nspacing = 1e400\n"), "finite"),
    (
        "library",
        lambda t: _write(
            t,
            f"[[item]]\nname = 'x'\nthreat = false\nkind = 'sphere'\n"
            f"material = 'steel'\ndiameter_m = {HUGE_INT}\n",
        ),
        "diameter_m",
    ),
    (
        "library",
        lambda t: _write(
            t,
            "[[item]]\nname = 'x'\nthreat = false\nkind = ['sphere']\n"
            "material = 'steel'\ndiameter_m = 0.01\n",
        ),
        "kind",
    ),
    (
        "library",
        lambda t: _write(
            t,
            "[[item]]\nname = 'x'\nthreat = false\nkind = 'sphere'\n"
            "material = 'steel'\ndiameter_m = 0.01\nweight = inf\n",
        ),
        "weight",
    ),
    ("library", lambda t: _write(t, "\xff\xfe", binary=True), "cannot read"),
]


@pytest.mark.parametrize(
    ("reader", "make", "words"), READER_CASES, ids=[f"{r}: {w}" for r, _, w in READER_CASES]
)
def test_every_reader_names_bad_numbers_and_types(
    tmp_path: Path, reader: str, make: Callable[[Path], Path], words: str
) -> None:
    """Huge integers, 1e400 (inf), truncating floats, strings for arrays, wrong types: the
    reader's own error, naming the file and the key."""
    path = make(tmp_path)
    readers: dict[str, tuple[Callable[[Path], object], type[Exception]]] = {
        "calibration": (read_calibration, CalibrationFileError),
        "scenario": (load_scenario, ScenarioError),
        "config": (load_process_config, ConfigError),
        "library": (load_library, LibraryError),
    }
    read, error = readers[reader]
    with pytest.raises(error) as info:
        read(path)
    assert str(path) in str(info.value) and words in str(info.value)


def _write(tmp: Path, text: str, binary: bool = False) -> Path:
    path = tmp / "file.toml"
    if binary:
        path.write_bytes(text.encode("latin-1"))
    else:
        path.write_text(text)
    return path


def test_scenario_carriers_are_read_as_documented(tmp_path: Path) -> None:
    """docs/simulator.md: ``[detector] carriers_hz = [...]`` (any number of positive
    frequencies; the empty default used to refuse every list)."""
    text = "base = 'pinpoint'\n[detector]\ncarriers_hz = [1021, 4085.0]\n"
    sc = load_scenario(_write(tmp_path, text))
    assert sc.detector.carriers_hz == (1021.0, 4085.0)
    with pytest.raises(ScenarioError, match="carriers_hz"):
        load_scenario(_write(tmp_path, "[detector]\ncarriers_hz = [-5.0]\n"))


@pytest.mark.parametrize("base", ["1" + "0" * 400, "x" * 300 + ".toml"])
def test_a_base_name_too_long_for_the_file_system_is_a_clear_error(
    tmp_path: Path, base: str
) -> None:
    # GIVEN a scenario whose base is a name no file system accepts (found by hypothesis in
    # test_simulate_damaged_scenarios: OSError 36 escaped from Path.exists)
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps({"base": base, "duration_s": 0.3}))
    # WHEN it is loaded THEN the error says that it is neither a file nor a preset
    with pytest.raises(ScenarioError, match="presets"):
        load_scenario(path)
