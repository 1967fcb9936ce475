"""Session directories: :func:`read_session`, :func:`write_session`, :func:`validate_session`.

The format is specified in ``docs/session-format.md``. Reading collects every problem as a
:class:`~sweepmap.types.Finding` (file, column, 0-based row, message) instead of stopping at the
first one; :func:`read_session` raises :class:`SessionError` carrying all of them when any is an
error, and otherwise returns the :class:`~sweepmap.types.Session` with the warnings in
``Session.findings``. No exception other than :class:`SessionError` escapes for bad input.
"""

from __future__ import annotations

import datetime as dt
import difflib
import math
import re
import shutil
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, cast

import numpy as np
import tomli_w

from sweepmap.conventions import (
    ACC_COLUMNS,
    DETECTOR_COLUMNS,
    GYRO_COLUMNS,
    INCLINOMETER_COLUMNS,
    MAG_COLUMNS,
    MARKER_PASS_COLUMNS,
    QUAT_COLUMNS,
    RANGE_PREFIX,
    SESSION_FORMAT,
    SESSION_KINDS,
    SITE_COLUMNS,
    TABLE_SUFFIXES,
    TABLES,
    TEMPERATURE,
    TIME,
    TRUTH_TRAJECTORY_COLUMNS,
    carrier_columns,
    range_column,
)
from sweepmap.io import validate as checks
from sweepmap.io.tables import (
    TABLE_FORMATS,
    TableError,
    column_as_float,
    column_as_str,
    find_table,
    read_table,
    write_table,
)
from sweepmap.io.tomlvalues import short as _short
from sweepmap.io.tomlvalues import too_long as _too_long
from sweepmap.types import (
    DetectorData,
    Finding,
    FloatArray,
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

__all__ = [
    "QUAT_NORM_TOLERANCE",
    "SessionError",
    "SessionLoader",
    "StreamInfo",
    "read_session",
    "validate_session",
    "write_session",
]

Severity = Literal["error", "warning"]

#: ``[imu] rotation`` is an error when its norm differs from 1 by more than this.
QUAT_NORM_TOLERANCE: Final = 0.01
#: Truth quaternions are an error when their norm differs from 1 by more than this.
TRUTH_QUAT_TOLERANCE: Final = 1e-6
#: ``[site] altitude_m`` bounds [m]: the gravity and geomagnetic models hold near the ground
#: (1e300 m overflows them).
ALTITUDE_BOUNDS_M: Final = (-11_000.0, 100_000.0)
#: Largest ``[head] diameter_m`` [m]: the head model cuts the windings into millimetre
#: segments, and a 2 m head already takes seconds to build.
MAX_HEAD_DIAMETER_M: Final = 2.0
SIDES: Final = ("+x", "-x", "+y", "-y")
CHORD_AXES: Final = ("x", "y")
HEAD_KINDS: Final = ("double-d",)
IMU_UNITS: Final = ("si", "counts")
#: Kinds whose sessions must have a detector table.
DETECTOR_REQUIRED_FOR: Final = ("survey", "lab-stand")
REFERENCE_KIND: Final = "lab-stand"

_TOP_KEYS: Final = ("format", "kind", "site", "head", "imu", "range_sensor", "calibration")
_SITE_KEYS: Final = ("latitude_deg", "longitude_deg", "altitude_m", "date", "azimuth_deg")
_HEAD_KEYS: Final = (
    "kind",
    "diameter_m",
    "tx_turns",
    "rx_turns",
    "frequency_hz",
    "tx_current_a",
    "gain",
    "phase_deg",
    "tx_side",
    "rx_side",
    "chord_axis",
    "overlap_m",
)
_IMU_KEYS: Final = ("units", "lever_arm_m", "rotation")
_RANGE_SENSOR_KEYS: Final = ("position_m", "direction")
_CALIBRATION_KEYS: Final = ("file",)
_MARKER_KEYS: Final = (
    "id",
    "code",
    "disc_diameter_m",
    "pitch_m",
    "easting",
    "northing",
    "depth_m",
    "axis_deg",
)
_TARGET_KEYS: Final = (
    "id",
    "kind",
    "material",
    "diameter_m",
    "easting",
    "northing",
    "depth_m",
    "threat",
)
_RANGE_RE: Final = re.compile(rf"^{RANGE_PREFIX}(\d+)$")
_CARRIER_RE: Final = re.compile(r"^(re|im)_(\d+)$")
_MISSING: Final = object()


class SessionError(ValueError):
    """A session that cannot be read; ``findings`` lists every problem found.

    ``str(error)`` is a heading line followed by each finding on its own line.

    Parameters
    ----------
    findings : sequence of Finding
        All findings (errors and warnings) of the session.
    path : Path or str, optional
        The session directory, for the heading.
    """

    def __init__(self, findings: Sequence[Finding], path: Path | str | None = None) -> None:
        self.findings: list[Finding] = list(findings)
        self.path = path
        super().__init__(self._text())

    def _text(self) -> str:
        n_err = sum(f.severity == "error" for f in self.findings)
        n_warn = len(self.findings) - n_err
        where = f"session {str(self.path)!r}" if self.path is not None else "session"
        head = f"{where} is not valid: {n_err} error(s), {n_warn} warning(s)"
        return "\n".join([head, *(str(f) for f in self.findings)])

    def __str__(self) -> str:
        return self._text()


@dataclass
class StreamInfo:
    """One table as read, even when it has errors (for :mod:`sweepmap.io.inspect`).

    Attributes
    ----------
    name : str
        Table name ("imu", "detector", "range", "inclinometer", "truth/trajectory", ...).
    file : str
        File, relative to the top session directory.
    rows : int
    columns : dict of str to (rows,) float
        The columns that converted to numbers (the format's columns only).
    ok : bool
        No error was found in this table.
    """

    name: str
    file: str
    rows: int
    columns: dict[str, FloatArray] = field(default_factory=dict)
    ok: bool = True


def _type_name(value: object) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"{type(value).__name__} {value!r}"


class _Section:
    """Typed access to one TOML table; problems go to the loader as findings."""

    def __init__(
        self,
        loader: SessionLoader,
        file: str,
        prefix: str,
        data: dict[str, Any],
        known: Sequence[str],
    ) -> None:
        self.loader = loader
        self.file = file
        self.prefix = prefix
        self.data = data
        self.known = known
        self.ok = True

    def key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> None:
        self.ok = False
        self.loader.add("error", self.file, message, self.key(key))

    def _get(self, key: str, default: object) -> object:
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            self.error(key, "required key missing")
        return _MISSING

    def number(
        self,
        key: str,
        default: object = _MISSING,
        *,
        positive: bool = False,
        nonzero: bool = False,
        bounds: tuple[float, float] | None = None,
    ) -> float | None:
        value = self._get(key, default)
        if value is _MISSING:
            return None if default is _MISSING else cast(float | None, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.error(key, f"must be a number, not {_type_name(value)}")
            return None
        if _too_long(value):
            self.error(key, "integer too large: TOML integers are 64-bit")
            return None
        x = float(value)
        if not math.isfinite(x):
            self.error(key, f"must be finite, not {x!r}")
        elif positive and x <= 0:
            self.error(key, f"must be positive, not {x!r}")
        elif nonzero and x == 0:
            self.error(key, "must not be zero")
        elif bounds is not None and not bounds[0] <= x <= bounds[1]:
            self.error(key, f"must be within [{bounds[0]:g}, {bounds[1]:g}], not {x!r}")
        else:
            return x
        return None

    def integer(self, key: str, default: object = _MISSING) -> int | None:
        value = self._get(key, default)
        if value is _MISSING:
            return None if default is _MISSING else cast(int | None, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.error(key, f"must be a whole number, not {_type_name(value)}")
            return None
        if _too_long(value):
            self.error(key, "integer too large: TOML integers are 64-bit")
            return None
        if value <= 0:
            self.error(key, f"must be positive, not {value}")
            return None
        return value

    def string(
        self, key: str, default: object = _MISSING, choices: Sequence[str] | None = None
    ) -> str | None:
        value = self._get(key, default)
        if value is _MISSING:
            return None if default is _MISSING else cast(str | None, default)
        if not isinstance(value, str):
            self.error(key, f"must be a string, not {_type_name(value)}")
            return None
        if choices is not None and value not in choices:
            options = ", ".join(repr(c) for c in choices)
            self.error(key, f"{value!r} is not one of {options}")
            return None
        return value

    def boolean(self, key: str, default: object = _MISSING) -> bool | None:
        value = self._get(key, default)
        if value is _MISSING:
            return None if default is _MISSING else cast(bool | None, default)
        if not isinstance(value, bool):
            self.error(key, f"must be true or false, not {_type_name(value)}")
            return None
        return value

    def vector(self, key: str, n: int, default: object = _MISSING) -> FloatArray | None:
        value = self._get(key, default)
        if value is _MISSING:
            if default is _MISSING:
                return None
            return np.array(default, dtype=np.float64)
        if (
            not isinstance(value, list)
            or len(value) != n
            or any(
                isinstance(v, bool) or not isinstance(v, int | float) or _too_long(v)
                for v in value
            )
        ):
            self.error(key, f"must be an array of {n} numbers, not {_type_name(value)}")
            return None
        arr = np.array(value, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            self.error(key, "must hold finite numbers")
            return None
        return arr

    def date(self, key: str) -> dt.date | None:
        value = self.data.get(key)
        if value is None:
            return None
        if isinstance(value, dt.datetime):
            return value.date()
        if isinstance(value, dt.date):
            return value
        if isinstance(value, str):
            try:
                return dt.date.fromisoformat(value)
            except ValueError:
                try:
                    return dt.datetime.fromisoformat(value).date()
                except ValueError:
                    pass
        self.error(key, f"must be a date (2024-05-31 or '2024-05-31'), not {_type_name(value)}")
        return None

    def table(self, key: str) -> dict[str, Any] | None:
        value = self.data.get(key)
        if value is None:
            return None
        if not isinstance(value, dict):
            self.error(key, f"must be a table [{self.key(key)}], not {_type_name(value)}")
            return None
        return value

    def tables(self, key: str) -> list[dict[str, Any]]:
        value = self.data.get(key)
        if value is None:
            return []
        if isinstance(value, dict):
            self.error(key, f"must be an array of tables: write [[{key}]], not [{key}]")
            return []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.error(key, f"must be an array of tables [[{key}]], not {_type_name(value)}")
            return []
        return value

    def warn_unknown(self) -> None:
        for key in self.data:
            if key in self.known:
                continue
            close = difflib.get_close_matches(key, self.known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            where = f"[{self.prefix}]" if self.prefix else "the top level"
            known = ", ".join(self.known)
            self.loader.add(
                "warning",
                self.file,
                f"unknown key {key!r} in {where}, ignored (a typo?{hint} known keys: {known})",
                self.key(key),
            )


class SessionLoader:
    """Reads one session directory, collecting findings; the engine of the public functions.

    After :meth:`run`, ``session`` is the :class:`Session` (None when there are errors),
    ``findings`` every finding (with those of reference sessions, their files prefixed by
    ``reference/NAME/``), and the other attributes whatever could be read, for inspection.

    Parameters
    ----------
    path : Path
        Session directory.
    prefix : str
        Prefix of file names in findings ("" for the top session).
    """

    def __init__(
        self, path: Path, prefix: str = "", _visited: frozenset[Path] = frozenset()
    ) -> None:
        self.path = Path(path)
        self.prefix = prefix
        self._visited = _visited
        self.findings: list[Finding] = []
        self.streams: dict[str, StreamInfo] = {}
        self.format: str | None = None
        self.kind: str | None = None
        self.site: SiteConfig | None = None
        self.head: HeadConfig | None = None
        self.imu_config: ImuConfig | None = None
        self.range_sensors: tuple[RangeSensorConfig, ...] | None = None
        self.calibration_file: str | None = None
        self.config: SessionConfig | None = None
        self.markers: tuple[MarkerSpec, ...] = ()
        self.references: dict[str, SessionLoader] = {}
        self.truth_present = False
        self.session: Session | None = None
        self._imu: ImuData | None = None
        self._detector: DetectorData | None = None
        self._range: RangeData | None = None
        self._inclinometer: InclinometerData | None = None
        self._truth: Truth | None = None

    # -- bookkeeping --------------------------------------------------------------------------
    def add(
        self,
        severity: Severity,
        file: str,
        message: str,
        column: str | None = None,
        row: int | None = None,
    ) -> None:
        """Record a finding; ``file`` is relative to this session directory."""
        self.findings.append(Finding(severity, self.prefix + file, message, column, row))

    def _extend(self, findings: Sequence[Finding]) -> None:
        for f in findings:
            self.findings.append(
                Finding(f.severity, self.prefix + f.file, f.message, f.column, f.row)
            )

    @property
    def has_errors(self) -> bool:
        """Whether any error-level finding was recorded."""
        return any(f.severity == "error" for f in self.findings)

    def _errors(self) -> int:
        return sum(f.severity == "error" for f in self.findings)

    # -- driver -------------------------------------------------------------------------------
    def run(self) -> None:
        """Read and check everything; sets ``session`` when no error was found."""
        root = self.path
        if not root.exists():
            self.add("error", str(root), "session directory does not exist")
            return
        if not root.is_dir():
            self.add(
                "error",
                str(root),
                "not a directory: a session is a directory holding session.toml and tables",
            )
            return
        with np.errstate(all="ignore"):  # junk input (1e308, inf) must not print warnings
            self._read_config()
            self._read_imu()
            self._read_detector()
            self._read_range()
            self._read_inclinometer()
            self._read_markers()
            self._read_references()
            self._read_truth()
            self._check_overlap()
        if not self.has_errors:
            self._build()

    # -- session.toml -------------------------------------------------------------------------
    def _load_toml(self, path: Path, file: str) -> dict[str, Any] | None:
        try:
            return tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            self.add("error", file, f"malformed TOML: {exc}")
        except UnicodeDecodeError as exc:
            self.add("error", file, f"not UTF-8 text: {exc}")
        except OSError as exc:
            self.add("error", file, f"cannot read: {exc}")
        return None

    def _read_config(self) -> None:
        file = "session.toml"
        path = self.path / file
        if not path.is_file():
            self.add(
                "error",
                file,
                f"missing: every session directory needs a session.toml with "
                f'format = "{SESSION_FORMAT}" and kind = one of {", ".join(SESSION_KINDS)}',
            )
            return
        doc = self._load_toml(path, file)
        if doc is None:
            return
        top = _Section(self, file, "", doc, _TOP_KEYS)
        fmt = top.string("format")
        if fmt is not None and fmt != SESSION_FORMAT:
            top.error("format", f"unsupported format {fmt!r}; this reader reads {SESSION_FORMAT!r}")
            fmt = None
        self.format = fmt
        self.kind = top.string("kind", choices=SESSION_KINDS)
        self.site = self._parse_site(top)
        self.head = self._parse_head(top)
        self.imu_config = self._parse_imu(top)
        self.range_sensors = self._parse_range_sensors(top)
        calib = top.table("calibration")
        if calib is not None:
            sec = _Section(self, file, "calibration", calib, _CALIBRATION_KEYS)
            self.calibration_file = sec.string("file")
            sec.warn_unknown()
            if self.calibration_file is not None:
                target = self.path / self.calibration_file
                if not target.is_file():
                    self.add(
                        "warning",
                        file,
                        f"calibration file {self.calibration_file!r} not found (relative to "
                        "the session directory)",
                        "calibration.file",
                    )
        top.warn_unknown()
        if (
            top.ok
            and self.kind is not None
            and self.head is not None
            and self.imu_config is not None
            and self.range_sensors is not None
        ):
            self.config = SessionConfig(
                kind=self.kind,
                head=self.head,
                imu=self.imu_config,
                range_sensors=self.range_sensors,
                site=self.site,
                calibration_file=self.calibration_file,
                format=SESSION_FORMAT,
            )

    def _parse_site(self, top: _Section) -> SiteConfig | None:
        data = top.table("site")
        if data is None:
            return None
        sec = _Section(self, top.file, "site", data, _SITE_KEYS)
        lat = sec.number("latitude_deg", bounds=(-90.0, 90.0))
        lon = sec.number("longitude_deg", bounds=(-180.0, 180.0))
        alt = sec.number("altitude_m", 0.0, bounds=ALTITUDE_BOUNDS_M)
        date = sec.date("date")
        azimuth = sec.number("azimuth_deg", 0.0)
        sec.warn_unknown()
        if not sec.ok or lat is None or lon is None or alt is None or azimuth is None:
            top.ok = False
            return None
        return SiteConfig(
            latitude=math.radians(lat),
            longitude=math.radians(lon),
            altitude_m=alt,
            date=date,
            azimuth=math.radians(azimuth),
        )

    def _parse_head(self, top: _Section) -> HeadConfig | None:
        d = HeadConfig()
        if "head" not in top.data:
            return d
        data = top.table("head")
        if data is None:
            return None
        sec = _Section(self, top.file, "head", data, _HEAD_KEYS)
        kind = sec.string("kind", d.kind, HEAD_KINDS)
        diameter = sec.number(
            "diameter_m", d.diameter_m, positive=True, bounds=(0.0, MAX_HEAD_DIAMETER_M)
        )
        tx_turns = sec.integer("tx_turns", d.tx_turns)
        rx_turns = sec.integer("rx_turns", d.rx_turns)
        frequency = sec.number("frequency_hz", d.frequency_hz, positive=True)
        current = sec.number("tx_current_a", d.tx_current_a, positive=True)
        gain = sec.number("gain", d.gain, nonzero=True)
        phase_deg = sec.number("phase_deg", math.degrees(d.phase))
        tx_side = sec.string("tx_side", d.tx_side, SIDES)
        rx_side = sec.string("rx_side", d.rx_side, SIDES)
        chord = sec.string("chord_axis", d.chord_axis, CHORD_AXES)
        overlap = sec.number("overlap_m", None)
        if tx_side is not None and rx_side is not None:
            if tx_side[1] != rx_side[1] or tx_side[0] == rx_side[0]:
                sec.error(
                    "rx_side",
                    f"tx_side {tx_side!r} and rx_side {rx_side!r} must be opposite halves of "
                    "one axis (e.g. '+y' and '-y')",
                )
            elif chord is not None and chord == tx_side[1]:
                sec.error(
                    "chord_axis",
                    f"the flat sides must lie along the other axis than the one splitting the "
                    f"halves ({tx_side!r}/{rx_side!r}), not {chord!r}",
                )
        sec.warn_unknown()
        values = (
            kind,
            diameter,
            tx_turns,
            rx_turns,
            frequency,
            current,
            gain,
            phase_deg,
            tx_side,
            rx_side,
            chord,
        )
        if not sec.ok or any(v is None for v in values):
            top.ok = False
            return None
        return HeadConfig(
            kind=cast(str, kind),
            diameter_m=cast(float, diameter),
            tx_turns=cast(int, tx_turns),
            rx_turns=cast(int, rx_turns),
            frequency_hz=cast(float, frequency),
            tx_current_a=cast(float, current),
            gain=cast(float, gain),
            phase=math.radians(cast(float, phase_deg)),
            tx_side=cast(str, tx_side),
            rx_side=cast(str, rx_side),
            chord_axis=cast(str, chord),
            overlap_m=overlap,
        )

    def _parse_imu(self, top: _Section) -> ImuConfig | None:
        if "imu" not in top.data:
            return ImuConfig()
        data = top.table("imu")
        if data is None:
            return None
        sec = _Section(self, top.file, "imu", data, _IMU_KEYS)
        units = sec.string("units", "si", IMU_UNITS)
        lever = sec.vector("lever_arm_m", 3, [0.0, 0.0, 0.0])
        quat = sec.vector("rotation", 4, [1.0, 0.0, 0.0, 0.0])
        if quat is not None:
            norm = float(np.linalg.norm(quat))
            if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
                sec.error(
                    "rotation",
                    f"quaternion norm is {norm:.6g}, not 1 (tolerance {QUAT_NORM_TOLERANCE:g}): "
                    "give a scalar-first unit quaternion [w, x, y, z] from IMU to body axes",
                )
                quat = None
            else:
                quat = quat / norm
        sec.warn_unknown()
        if not sec.ok or units is None or lever is None or quat is None:
            top.ok = False
            return None
        return ImuConfig(
            units=cast(Literal["si", "counts"], units), lever_arm_b=lever, quat_bi=quat
        )

    def _parse_range_sensors(self, top: _Section) -> tuple[RangeSensorConfig, ...] | None:
        ok_before = top.ok
        entries = top.tables("range_sensor")
        if top.ok != ok_before:
            return None
        sensors = []
        ok = True
        for i, entry in enumerate(entries):
            sec = _Section(self, top.file, f"range_sensor[{i}]", entry, _RANGE_SENSOR_KEYS)
            pos = sec.vector("position_m", 3)
            direction = sec.vector("direction", 3)
            if direction is not None:
                # scaled first: the norm of [1e308, 1e308, 0] overflows to inf
                longest = float(np.max(np.abs(direction)))
                if longest == 0.0:
                    sec.error("direction", "must not be the zero vector")
                    direction = None
                else:
                    direction = direction / longest
                    direction = direction / float(np.linalg.norm(direction))
            sec.warn_unknown()
            if not sec.ok or pos is None or direction is None:
                ok = False
                continue
            sensors.append(RangeSensorConfig(position_b=pos, direction_b=direction))
        if not ok:
            top.ok = False
            return None
        return tuple(sensors)

    # -- tables -------------------------------------------------------------------------------
    def _read_table(
        self,
        name: str,
        *,
        required: bool,
        required_columns: Sequence[str],
        optional_columns: Sequence[str] = (),
        pattern: re.Pattern[str] | None = None,
        nan_ok: bool = False,
        sorted_time: bool = True,
        gaps: bool = True,
        saturation: bool = True,
        string_columns: Sequence[str] = (),
        why_required: str = "",
        allow_empty: bool = False,
    ) -> tuple[StreamInfo | None, dict[str, np.ndarray]]:
        """Read table ``name`` (may contain a folder, "truth/trajectory") and run the checks.

        Returns the stream (None when absent or unreadable) and the string columns.
        """
        folder, _, stem = name.rpartition("/")
        directory = self.path / folder if folder else self.path
        files = find_table(directory, stem)
        if not files:
            if required:
                self.add(
                    "error",
                    f"{name}",
                    f"required table missing: neither {name}.parquet nor {name}.csv exists"
                    + why_required,
                )
            return None, {}
        if len(files) > 1:
            self.add(
                "error",
                f"{name}",
                f"both {name}.parquet and {name}.csv exist: keep only one so that it is clear "
                "which is read",
            )
            return None, {}
        path = files[0]
        file = f"{folder}/{path.name}" if folder else path.name
        errors_before = self._errors()
        try:
            table = read_table(path, string_columns)
        except TableError as exc:
            self.add("error", file, exc.message, exc.column, exc.row)
            return None, {}
        names = table.column_names
        info = StreamInfo(name=name, file=self.prefix + file, rows=table.num_rows)
        if table.num_rows == 0 and not allow_empty:
            self.add("error", file, "the table has no data rows")
        for col in required_columns:
            if col not in names:
                self.add(
                    "error",
                    file,
                    f"required column missing (the table has: {', '.join(names) or 'none'})",
                    col,
                )
        wanted = [c for c in required_columns if c in names]
        wanted += [c for c in optional_columns if c in names and c not in wanted]
        if pattern is not None:
            wanted += [c for c in names if pattern.match(c) and c not in wanted]
        strings: dict[str, np.ndarray] = {}
        for col in wanted:
            if col in string_columns:
                strings[col] = column_as_str(table, col)
                continue
            try:
                info.columns[col] = column_as_float(table, col)
            except TableError as exc:
                self.add("error", file, exc.message, exc.column or col, exc.row)
        time = info.columns.get(TIME)
        if time is not None:
            if sorted_time:
                found = checks.check_time(time, file)
                self._extend(found)
                if not found and gaps:
                    self._extend(checks.check_gaps(time, file))
            else:
                self._extend(checks.check_finite(time, file, TIME))
        for col, values in info.columns.items():
            if col == TIME:
                continue
            # NaN in range_<k> is no return; in mag_* a magnetometer reading that is missing
            nan_here = nan_ok or col.startswith("mag_")
            self._extend(checks.check_finite(values, file, col, allow_nan=nan_here))
            if saturation:
                self._extend(checks.check_saturation(values, file, col))
        info.ok = self._errors() == errors_before
        self.streams[name] = info
        return info, strings

    def _read_imu(self) -> None:
        info, _ = self._read_table(
            "imu",
            required=True,
            required_columns=TABLES["imu"],
            optional_columns=(*MAG_COLUMNS, TEMPERATURE),
        )
        if info is None:
            return
        cols = info.columns
        present = [c for c in MAG_COLUMNS if c in cols]
        if present and len(present) < 3:
            missing = [c for c in MAG_COLUMNS if c not in cols]
            self.add(
                "error",
                info.file[len(self.prefix) :],
                f"magnetometer columns come in threes: {', '.join(present)} present but "
                f"{', '.join(missing)} missing",
                missing[0],
            )
            info.ok = False

        def stack(names: Sequence[str]) -> FloatArray | None:
            if all(c in cols for c in names):
                return np.column_stack([cols[c] for c in names])
            return None

        acc, gyro, mag = stack(ACC_COLUMNS), stack(GYRO_COLUMNS), stack(MAG_COLUMNS)
        units = self.imu_config.units if self.imu_config is not None else None
        file = info.file[len(self.prefix) :]
        if units == "si":
            self._extend(checks.check_imu_units(acc, gyro, mag, file))
        elif units == "counts":
            self.add(
                "warning",
                "session.toml",
                f'[imu] units = "counts": {file} holds raw readings, not m/s^2 and rad/s; an '
                "IMU calibration is required before the data can be used",
                "imu.units",
            )
        if info.ok and acc is not None and gyro is not None:
            self._imu = ImuData(
                time=cols[TIME],
                acc_i=acc,
                gyro_i=gyro,
                mag_i=mag,
                temperature=cols.get(TEMPERATURE),
            )

    def _read_detector(self) -> None:
        required = self.kind in DETECTOR_REQUIRED_FOR
        info, _ = self._read_table(
            "detector",
            required=required,
            required_columns=TABLES["detector"],
            pattern=_CARRIER_RE,
            why_required=f" (sessions of kind {self.kind!r} need one)" if required else "",
        )
        if info is None:
            return
        file = info.file[len(self.prefix) :]
        cols = info.columns
        carriers: dict[float, np.ndarray] = {}
        seen: dict[str, set[str]] = {}
        for col in cols:
            m = _CARRIER_RE.match(col)
            if m:
                seen.setdefault(m.group(2), set()).add(m.group(1))
        for hz, parts in sorted(seen.items(), key=lambda kv: int(kv[0])):
            if parts != {"re", "im"}:
                have = next(iter(parts))
                other = "im" if have == "re" else "re"
                self.add(
                    "error",
                    file,
                    f"carrier columns come in pairs: {have}_{hz} has no {other}_{hz}",
                    f"{have}_{hz}",
                )
                info.ok = False
                continue
            carriers[float(hz)] = cols[f"re_{hz}"] + 1j * cols[f"im_{hz}"]
        if info.ok:
            self._detector = DetectorData(
                time=cols[TIME],
                signal=cols["re"] + 1j * cols["im"],
                carriers=carriers,
            )

    def _read_range(self) -> None:
        info, _ = self._read_table(
            "range",
            required=False,
            required_columns=TABLES["range"],
            pattern=_RANGE_RE,
            nan_ok=True,
        )
        n_sensors = len(self.range_sensors) if self.range_sensors is not None else None
        if info is None:
            if n_sensors:
                self.add(
                    "warning",
                    "session.toml",
                    f"{n_sensors} [[range_sensor]] entr{'y' if n_sensors == 1 else 'ies'} but "
                    "no range table (range.parquet / range.csv)",
                    "range_sensor",
                )
            return
        file = info.file[len(self.prefix) :]
        cols = info.columns
        indices = sorted(int(m.group(1)) for c in cols if (m := _RANGE_RE.match(c)))
        if not indices:
            self.add("error", file, "no range_<k> columns (range_0, range_1, ...)", None)
            info.ok = False
            return
        expected = list(range(len(indices)))
        if indices != expected:
            missing = sorted(set(range(max(indices) + 1)) - set(indices))
            self.add(
                "error",
                file,
                "range columns must be numbered range_0, range_1, ... without holes; missing "
                + ", ".join(range_column(k) for k in missing),
                range_column(missing[0]),
            )
            info.ok = False
        for k in indices:
            values = cols[range_column(k)]
            neg = np.flatnonzero(values < 0)
            if neg.size:
                self.add(
                    "warning",
                    file,
                    f"{neg.size} negative range(s), the first {float(values[neg[0]])!r}: distances "
                    "along the sensor direction are positive",
                    range_column(k),
                    int(neg[0]),
                )
        if n_sensors is not None:
            self._extend(checks.check_range_count(len(indices), n_sensors, file))
        if info.ok:
            ranges = np.column_stack([cols[range_column(k)] for k in indices])
            self._range = RangeData(time=cols[TIME], ranges=ranges)

    def _read_inclinometer(self) -> None:
        info, _ = self._read_table(
            "inclinometer", required=False, required_columns=TABLES["inclinometer"]
        )
        if info is None:
            return
        file = info.file[len(self.prefix) :]
        for col in INCLINOMETER_COLUMNS:
            if col in info.columns:
                self._extend(checks.check_inclinometer_units(info.columns[col], file, col))
        if info.ok:
            c = info.columns
            self._inclinometer = InclinometerData(time=c[TIME], pitch=c["pitch"], roll=c["roll"])

    def _check_overlap(self) -> None:
        imu = self.streams.get("imu")
        if imu is None or not imu.ok or TIME not in imu.columns or imu.rows == 0:
            return
        t0, t1 = float(imu.columns[TIME][0]), float(imu.columns[TIME][-1])
        for name in ("detector", "range", "inclinometer"):
            info = self.streams.get(name)
            if info is None or not info.ok or TIME not in info.columns or info.rows == 0:
                continue
            s0, s1 = float(info.columns[TIME][0]), float(info.columns[TIME][-1])
            if s1 < t0 or s0 > t1:
                self.add(
                    "warning",
                    info.file[len(self.prefix) :],
                    f"times {s0:.6g}..{s1:.6g} s do not overlap the imu's {t0:.6g}..{t1:.6g} s: "
                    "all streams share one time base; check the clocks",
                    TIME,
                )

    # -- markers.toml -------------------------------------------------------------------------
    def _read_markers(self) -> None:
        file = "markers.toml"
        path = self.path / file
        if not path.exists():
            return
        doc = self._load_toml(path, file)
        if doc is None:
            return
        top = _Section(self, file, "", doc, ("marker",))
        entries = top.tables("marker")
        top.warn_unknown()
        markers = []
        ids: dict[str, int] = {}
        for i, entry in enumerate(entries):
            sec = _Section(self, file, f"marker[{i}]", entry, _MARKER_KEYS)
            mid = sec.string("id")
            code = sec.string("code")
            disc = sec.number("disc_diameter_m", 0.0094, positive=True)
            pitch = sec.number("pitch_m", positive=True)
            east = sec.number("easting")
            north = sec.number("northing")
            depth = sec.number("depth_m", 0.0)
            axis = sec.number("axis_deg", 0.0)
            sec.warn_unknown()
            if mid is not None:
                if mid in ids:
                    sec.error("id", f"duplicated marker id {mid!r} (also marker[{ids[mid]}])")
                ids.setdefault(mid, i)
            values = (mid, code, disc, pitch, east, north, depth, axis)
            if not sec.ok or any(v is None for v in values):
                continue
            spec = MarkerSpec(
                id=cast(str, mid),
                code=cast(str, code),
                pitch_m=cast(float, pitch),
                easting=cast(float, east),
                northing=cast(float, north),
                disc_diameter_m=cast(float, disc),
                depth_m=cast(float, depth),
                axis=math.radians(cast(float, axis)),
            )
            try:
                if not spec.discs:
                    raise ValueError("empty code")
            except ValueError:
                sec.error(
                    "code",
                    f"{code!r} is not a sequence of Fe and Al discs (e.g. 'FeAlFeAl')",
                )
                continue
            markers.append(spec)
        self.markers = tuple(markers)

    # -- reference/ ---------------------------------------------------------------------------
    def _read_references(self) -> None:
        folder = self.path / "reference"
        if not folder.exists():
            return
        if not folder.is_dir():
            self.add("warning", "reference", "not a directory; ignored")
            return
        visited = self._visited | {self.path.resolve()}
        for child in sorted(folder.iterdir()):
            rel = f"reference/{child.name}"
            if not child.is_dir():
                self.add(
                    "warning",
                    rel,
                    "not a directory; ignored (each reference pass is a session directory "
                    "reference/NAME/)",
                )
                continue
            if child.resolve() in visited:
                self.add("error", rel, "reference loop: this directory is one of its parents")
                continue
            sub = SessionLoader(child, f"{self.prefix}{rel}/", visited)
            sub.run()
            self.findings.extend(sub.findings)
            if sub.kind is not None and sub.kind != REFERENCE_KIND:
                self.add(
                    "error",
                    f"{rel}/session.toml",
                    f"a reference pass must be recorded on a lab stand: kind = "
                    f"{REFERENCE_KIND!r}, not {sub.kind!r}",
                    "kind",
                )
            self.references[child.name] = sub

    # -- truth/ -------------------------------------------------------------------------------
    def _read_truth(self) -> None:
        folder = self.path / "truth"
        if not folder.exists():
            return
        if not folder.is_dir():
            self.add("error", "truth", "must be a directory (truth/trajectory, truth/targets.toml)")
            return
        self.truth_present = True
        info, _ = self._read_table(
            "truth/trajectory",
            required=True,
            required_columns=TRUTH_TRAJECTORY_COLUMNS,
            gaps=False,
            saturation=False,
            why_required=" (a truth/ directory must hold the trajectory)",
        )
        trajectory = None
        if info is not None:
            file = info.file[len(self.prefix) :]
            cols = info.columns
            if all(c in cols for c in QUAT_COLUMNS):
                quat = np.column_stack([cols[c] for c in QUAT_COLUMNS])
                norm = np.linalg.norm(quat, axis=1)
                bad = np.flatnonzero(np.abs(norm - 1.0) > TRUTH_QUAT_TOLERANCE)
                if bad.size:
                    self.add(
                        "error",
                        file,
                        f"{bad.size} quaternion(s) not of unit norm, the first with norm "
                        f"{float(norm[bad[0]])!r}",
                        "qw",
                        int(bad[0]),
                    )
                    info.ok = False
                if info.ok:
                    trajectory = TruthTrajectory(
                        time=cols[TIME],
                        position_n=np.column_stack([cols[c] for c in SITE_COLUMNS]),
                        quat_nb=quat,
                    )
        targets = self._read_targets(folder / "targets.toml", "truth/targets.toml")
        passes = self._read_marker_passes()
        errors = self._read_sensor_errors(folder / "sensor_errors.toml", "truth/sensor_errors.toml")
        if trajectory is not None and targets is not None:
            self._truth = Truth(
                trajectory=trajectory, targets=targets, marker_passes=passes, sensor_errors=errors
            )

    def _read_sensor_errors(self, path: Path, file: str) -> dict[str, FloatArray]:
        """truth/sensor_errors.toml: name = number or list of numbers (optional file)."""
        if not path.exists():
            return {}
        doc = self._load_toml(path, file)
        if doc is None:
            return {}
        out: dict[str, FloatArray] = {}
        for key, value in doc.items():
            values = value if isinstance(value, list) else [value]
            if not values or not all(
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and not _too_long(v)
                and math.isfinite(v)
                for v in values
            ):
                self.add(
                    "warning",
                    file,
                    f"{key} = {_short(value)} is not a finite number or a list of finite "
                    "numbers; ignored",
                    key,
                )
                continue
            out[key] = np.asarray(values, dtype=float)
        return out

    def _read_targets(self, path: Path, file: str) -> tuple[TruthTarget, ...] | None:
        if not path.exists():
            return ()
        doc = self._load_toml(path, file)
        if doc is None:
            return None
        top = _Section(self, file, "", doc, ("target",))
        entries = top.tables("target")
        top.warn_unknown()
        targets = []
        ok = top.ok
        for i, entry in enumerate(entries):
            sec = _Section(self, file, f"target[{i}]", entry, _TARGET_KEYS)
            tid = sec.string("id")
            kind = sec.string("kind")
            material = sec.string("material")
            diameter = sec.number("diameter_m", positive=True)
            east = sec.number("easting")
            north = sec.number("northing")
            depth = sec.number("depth_m")
            threat = sec.boolean("threat")
            sec.warn_unknown()
            values = (tid, kind, material, diameter, east, north, depth, threat)
            if not sec.ok or any(v is None for v in values):
                ok = False
                continue
            targets.append(
                TruthTarget(
                    id=cast(str, tid),
                    kind=cast(str, kind),
                    material=cast(str, material),
                    diameter_m=cast(float, diameter),
                    easting=cast(float, east),
                    northing=cast(float, north),
                    depth_m=cast(float, depth),
                    threat=cast(bool, threat),
                )
            )
        return tuple(targets) if ok else None

    def _read_marker_passes(self) -> MarkerPasses | None:
        info, strings = self._read_table(
            "truth/marker_passes",
            required=False,
            required_columns=MARKER_PASS_COLUMNS,
            sorted_time=False,
            saturation=False,
            string_columns=("marker_id",),
            allow_empty=True,
        )
        if info is None or not info.ok or "marker_id" not in strings:
            return None
        ids = strings["marker_id"]
        known = {m.id for m in self.markers}
        unknown = sorted(set(ids.tolist()) - known)
        if unknown:
            first = int(np.flatnonzero(ids == unknown[0])[0])
            self.add(
                "warning",
                info.file[len(self.prefix) :],
                f"marker id(s) not in markers.toml: {', '.join(map(repr, unknown))}",
                "marker_id",
                first,
            )
        c = info.columns
        return MarkerPasses(
            time=c[TIME],
            marker_id=ids,
            speed=c["speed"],
            height=c["height"],
            lateral_offset=c["lateral_offset"],
        )

    # -- assembly -----------------------------------------------------------------------------
    def _build(self) -> None:
        if self.config is None or self._imu is None:
            return
        refs = {}
        for name, sub in self.references.items():
            if sub.session is None:
                return
            refs[name] = sub.session
        if self.truth_present and self._truth is None:
            return
        self.session = Session(
            path=self.path,
            config=self.config,
            imu=self._imu,
            detector=self._detector,
            range=self._range,
            inclinometer=self._inclinometer,
            markers=self.markers,
            references=refs,
            truth=self._truth,
            findings=tuple(self.findings),
        )


def _internal_error(path: Path | str, exc: BaseException) -> Finding:
    return Finding(
        "error",
        str(path),
        f"internal error while reading the session ({type(exc).__name__}: {exc}); "
        "please report it with the session attached",
    )


def read_session(path: str | Path, strict: bool = False) -> Session:
    """Read a session directory.

    Parameters
    ----------
    path : str or Path
        The session directory (holding session.toml).
    strict : bool
        Also refuse sessions with warnings.

    Returns
    -------
    Session
        With the warnings in ``Session.findings``.

    Raises
    ------
    SessionError
        When any finding is an error (or, with ``strict``, any finding at all); its
        ``findings`` lists them all, each naming the file, the column and the 0-based row.
    """
    loader = SessionLoader(Path(path))
    try:
        loader.run()
    except Exception as exc:  # a bug, not bad input: still report it as a finding
        raise SessionError([*loader.findings, _internal_error(path, exc)], path) from exc
    if loader.session is None or loader.has_errors or (strict and loader.findings):
        if not loader.findings:  # pragma: no cover - defensive
            loader.findings.append(Finding("error", str(path), "the session could not be read"))
        raise SessionError(loader.findings, path)
    return loader.session


def validate_session(path: str | Path) -> list[Finding]:
    """Every finding (errors and warnings) for the session at ``path``; never raises.

    Parameters
    ----------
    path : str or Path
        The session directory.

    Returns
    -------
    list of Finding
        Empty for a clean session.
    """
    loader = SessionLoader(Path(path))
    try:
        loader.run()
    except Exception as exc:
        return [*loader.findings, _internal_error(path, exc)]
    return list(loader.findings)


# -- writer -----------------------------------------------------------------------------------
_OWNED_FILES: Final = ("session.toml", "markers.toml")
_OWNED_DIRS: Final = ("truth", "reference")


_NUMBER_ARRAY: Final = re.compile(r"\[\n((?:[ \t]+[-+0-9.eEinfa]+,\n)+)\]")


def _dumps(doc: dict[str, Any]) -> str:
    """TOML text of ``doc`` (tomli_w), with arrays of numbers kept on one line."""

    def one_line(m: re.Match[str]) -> str:
        items = [x.strip().rstrip(",") for x in m.group(1).splitlines()]
        return "[" + ", ".join(items) + "]"

    return _NUMBER_ARRAY.sub(one_line, tomli_w.dumps(doc))


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def _check_rows(name: str, time: FloatArray, **arrays: np.ndarray | None) -> None:
    n = np.asarray(time).shape
    if len(n) != 1:
        raise ValueError(f"{name}.time must be 1-D, got shape {n}")
    for key, arr in arrays.items():
        if arr is not None and np.asarray(arr).shape[0] != n[0]:
            raise ValueError(
                f"{name}.{key} has {np.asarray(arr).shape[0]} rows but {name}.time has {n[0]}"
            )


def _config_document(config: SessionConfig) -> dict[str, Any]:
    doc: dict[str, Any] = {"format": SESSION_FORMAT, "kind": config.kind}
    if config.site is not None:
        s = config.site
        site: dict[str, Any] = {
            "latitude_deg": math.degrees(s.latitude),
            "longitude_deg": math.degrees(s.longitude),
            "altitude_m": float(s.altitude_m),
            "azimuth_deg": math.degrees(s.azimuth),
        }
        if s.date is not None:
            site["date"] = s.date
        doc["site"] = site
    h = config.head
    head: dict[str, Any] = {
        "kind": h.kind,
        "diameter_m": float(h.diameter_m),
        "tx_turns": int(h.tx_turns),
        "rx_turns": int(h.rx_turns),
        "frequency_hz": float(h.frequency_hz),
        "tx_current_a": float(h.tx_current_a),
        "gain": float(h.gain),
        "phase_deg": math.degrees(h.phase),
        "tx_side": h.tx_side,
        "rx_side": h.rx_side,
        "chord_axis": h.chord_axis,
    }
    if h.overlap_m is not None:
        head["overlap_m"] = float(h.overlap_m)
    doc["head"] = head
    doc["imu"] = {
        "units": config.imu.units,
        "lever_arm_m": _floats(config.imu.lever_arm_b),
        "rotation": _floats(config.imu.quat_bi),
    }
    if config.range_sensors:
        doc["range_sensor"] = [
            {"position_m": _floats(r.position_b), "direction": _floats(r.direction_b)}
            for r in config.range_sensors
        ]
    if config.calibration_file is not None:
        doc["calibration"] = {"file": str(config.calibration_file)}
    return doc


def _prepare_directory(path: Path, overwrite: bool) -> None:
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{path} exists and is not a directory")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"{path} exists and is not empty; choose a new directory or pass overwrite=True"
            )
        for name in _OWNED_FILES:
            (path / name).unlink(missing_ok=True)
        for table in (*TABLES, *("truth/" + t for t in ("trajectory", "marker_passes"))):
            for suffix in TABLE_SUFFIXES:
                (path / f"{table}{suffix}").unlink(missing_ok=True)
        for name in _OWNED_DIRS:
            if (path / name).is_dir():
                shutil.rmtree(path / name)
    path.mkdir(parents=True, exist_ok=True)


def write_session(
    session: Session,
    path: str | Path,
    table_format: str = "parquet",
    overwrite: bool = False,
) -> Path:
    """Write a session directory that :func:`read_session` reads back to equal arrays.

    Parameters
    ----------
    session : Session
    path : str or Path
        Target directory; created if absent.
    table_format : {"parquet", "csv"}
        Format of the tables (truth/marker_passes is always CSV, as the format names it).
    overwrite : bool
        Allow writing into an existing non-empty directory. The files and folders the format
        owns (session.toml, markers.toml, every table under both suffixes, truth/, reference/)
        are removed first; other files are left alone.

    Returns
    -------
    Path
        The session directory.

    Raises
    ------
    FileExistsError
        ``path`` is a non-empty directory and ``overwrite`` is False, or is a file.
    ValueError
        Unknown ``table_format``, inconsistent array lengths, or a bad reference name.
    """
    if table_format not in TABLE_FORMATS:
        raise ValueError(f"table_format must be one of {TABLE_FORMATS}, not {table_format!r}")
    for name in session.references:
        if not name or name in (".", "..") or "/" in name or "\\" in name:
            raise ValueError(f"reference name {name!r} cannot be a directory name")
    imu = session.imu
    _check_rows(
        "imu",
        imu.time,
        acc_i=imu.acc_i,
        gyro_i=imu.gyro_i,
        mag_i=imu.mag_i,
        temperature=imu.temperature,
    )
    out = Path(path)
    _prepare_directory(out, overwrite)
    (out / "session.toml").write_text(_dumps(_config_document(session.config)), encoding="utf-8")

    imu_cols: dict[str, np.ndarray] = {TIME: imu.time}
    for k, c in enumerate(ACC_COLUMNS):
        imu_cols[c] = imu.acc_i[:, k]
    for k, c in enumerate(GYRO_COLUMNS):
        imu_cols[c] = imu.gyro_i[:, k]
    if imu.mag_i is not None:
        for k, c in enumerate(MAG_COLUMNS):
            imu_cols[c] = imu.mag_i[:, k]
    if imu.temperature is not None:
        imu_cols[TEMPERATURE] = imu.temperature
    write_table(out, "imu", imu_cols, table_format)

    det = session.detector
    if det is not None:
        _check_rows(
            "detector",
            det.time,
            signal=det.signal,
            **{f"carriers[{f}]": v for f, v in det.carriers.items()},
        )
        det_cols: dict[str, np.ndarray] = {
            TIME: det.time,
            DETECTOR_COLUMNS[0]: np.real(det.signal),
            DETECTOR_COLUMNS[1]: np.imag(det.signal),
        }
        for freq, values in sorted(det.carriers.items()):
            re_name, im_name = carrier_columns(freq)
            if re_name in det_cols:
                raise ValueError(f"two carriers round to the same column {re_name!r}")
            det_cols[re_name] = np.real(values)
            det_cols[im_name] = np.imag(values)
        write_table(out, "detector", det_cols, table_format)

    rng = session.range
    if rng is not None:
        ranges = np.asarray(rng.ranges, dtype=np.float64).reshape(len(rng.time), -1)
        range_cols: dict[str, np.ndarray] = {TIME: rng.time}
        for k in range(ranges.shape[1]):
            range_cols[range_column(k)] = ranges[:, k]
        write_table(out, "range", range_cols, table_format)

    inc = session.inclinometer
    if inc is not None:
        _check_rows("inclinometer", inc.time, pitch=inc.pitch, roll=inc.roll)
        write_table(
            out,
            "inclinometer",
            {TIME: inc.time, "pitch": inc.pitch, "roll": inc.roll},
            table_format,
        )

    if session.markers:
        doc = {
            "marker": [
                {
                    "id": m.id,
                    "code": m.code,
                    "disc_diameter_m": float(m.disc_diameter_m),
                    "pitch_m": float(m.pitch_m),
                    "easting": float(m.easting),
                    "northing": float(m.northing),
                    "depth_m": float(m.depth_m),
                    "axis_deg": math.degrees(m.axis),
                }
                for m in session.markers
            ]
        }
        (out / "markers.toml").write_text(_dumps(doc), encoding="utf-8")

    if session.truth is not None:
        _write_truth(session.truth, out / "truth", table_format)

    for name, ref in session.references.items():
        write_session(ref, out / "reference" / name, table_format, overwrite=False)
    return out


def _write_truth(truth: Truth, folder: Path, table_format: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    tr = truth.trajectory
    _check_rows("truth.trajectory", tr.time, position_n=tr.position_n, quat_nb=tr.quat_nb)
    cols: dict[str, np.ndarray] = {TIME: tr.time}
    for k, c in enumerate(SITE_COLUMNS):
        cols[c] = tr.position_n[:, k]
    for k, c in enumerate(QUAT_COLUMNS):
        cols[c] = tr.quat_nb[:, k]
    write_table(folder, "trajectory", cols, table_format)
    if truth.targets:
        doc = {
            "target": [
                {
                    "id": t.id,
                    "kind": t.kind,
                    "material": t.material,
                    "diameter_m": float(t.diameter_m),
                    "easting": float(t.easting),
                    "northing": float(t.northing),
                    "depth_m": float(t.depth_m),
                    "threat": bool(t.threat),
                }
                for t in truth.targets
            ]
        }
        (folder / "targets.toml").write_text(_dumps(doc), encoding="utf-8")
    if truth.sensor_errors:
        doc_errors = {k: [float(v) for v in np.ravel(a)] for k, a in truth.sensor_errors.items()}
        (folder / "sensor_errors.toml").write_text(_dumps(doc_errors), encoding="utf-8")
    mp = truth.marker_passes
    if mp is not None:
        _check_rows(
            "truth.marker_passes",
            mp.time,
            marker_id=mp.marker_id,
            speed=mp.speed,
            height=mp.height,
            lateral_offset=mp.lateral_offset,
        )
        write_table(
            folder,
            "marker_passes",
            {
                TIME: mp.time,
                "marker_id": np.asarray(mp.marker_id, dtype=np.str_),
                "speed": mp.speed,
                "height": mp.height,
                "lateral_offset": mp.lateral_offset,
            },
            "csv",
        )
