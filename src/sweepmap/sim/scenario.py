"""Scenario files: what to simulate (``sweepmap simulate SCENARIO``).

A scenario is a TOML file; presets ship in ``sweepmap/presets`` and are named by their stem
(``pinpoint``, ``area-scan``, ``calibration``, ``lab-stand``). Every key has a default, so a
scenario file only says what differs; a file may start from a preset with ``base = "NAME"``.
Lengths in metres, angles in degrees (``*_deg``), times in seconds. See docs/simulator.md.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sweepmap.conventions import DEG
from sweepmap.io.tomlvalues import is_number as _is_number
from sweepmap.io.tomlvalues import short as _short
from sweepmap.physics.soil import SoilModel
from sweepmap.types import HeadConfig, MarkerSpec, RangeSensorConfig, SiteConfig

if TYPE_CHECKING:  # sweepmap.sim.faults imports this module
    from sweepmap.sim.faults import FaultSpec

PRESET_PACKAGE = "sweepmap.presets"


class ScenarioError(ValueError):
    """A scenario file that cannot be simulated; the message names the file and the key."""


@dataclass(frozen=True)
class ImuSim:
    preset: str = "adis16405"
    device_seed: int = 1
    rate_hz: float = 100.0
    drift_ppm: float = 0.0
    jitter_s: float = 0.0
    lever_arm_m: tuple[float, float, float] = (-0.06, 0.0, 0.045)
    rotation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    earth_rate: bool = True
    magnetometer: bool = True
    temperature_c: float = 25.0


@dataclass(frozen=True)
class DetectorSim:
    enabled: bool = True
    rate_hz: float = 50.0
    drift_ppm: float = 20.0
    jitter_s: float = 0.0002
    latency_s: float = 0.004
    noise_v: float = 0.01
    drift_v: float = 0.03
    drift_correlation_s: float = 30.0
    full_scale_v: float = 5.0
    bits: int = 14
    #: extra carriers [Hz] of a multi-tone detector (``re_<hz>``, ``im_<hz>`` columns), each
    #: with the head's ``tx_current_a`` and this detector's noise, drift and ADC
    carriers_hz: tuple[float, ...] = ()


@dataclass(frozen=True)
class RangeSim:
    enabled: bool = True
    rate_hz: float = 50.0
    drift_ppm: float = -15.0
    jitter_s: float = 0.0002
    noise_m: float = 0.002
    min_m: float = 0.03
    max_m: float = 0.60
    dropout_per_s: float = 0.2
    dropout_mean_s: float = 0.15
    vegetation_fraction: float = 0.05
    vegetation_height_m: float = 0.04


@dataclass(frozen=True)
class InclinometerSim:
    """A dual-axis electrolytic inclinometer on the head (thesis section 5.2.3: EZ-TILT-2000-008,
    +-8 deg, 12-bit, 40 ms response, < 0.02 deg repeatability, sampled at 14 Hz).

    ``transfer`` applies the inverse of the thesis' 2nd-order transfer corrections (eqs. 4-5)
    and ``cross_axis`` its 3rd-order cross-axis deviations (eqs. 7-8), so that those equations
    are the device's truth; ``null_sd_deg`` is the turn-on null-angle scatter (0.05 deg RMSE
    over 20 power-ups in the thesis)."""

    enabled: bool = False
    rate_hz: float = 14.0
    drift_ppm: float = 30.0
    jitter_s: float = 0.0005
    noise_deg: float = 0.02
    range_deg: float = 8.0
    resolution_deg: float = 16.0 / 4096
    response_s: float = 0.04
    transfer: bool = True
    cross_axis: bool = True
    null_sd_deg: float = 0.05


@dataclass(frozen=True)
class TargetSpec:
    """One buried object; ``kind`` is an object kind of :mod:`sweepmap.physics.objects` or a
    composite such as ``ap-mine-low-metal``. ``tilt``/``azimuth`` [rad] orient its axis."""

    id: str
    kind: str
    material: str
    diameter_m: float
    easting: float
    northing: float
    depth_m: float
    threat: bool = False
    tilt: float = 0.0
    azimuth: float = 0.0


@dataclass(frozen=True)
class RandomTargets:
    """Targets drawn per seed: ``count`` items in a box, a mix of threats and clutter."""

    count: int = 0
    region_m: tuple[float, float, float, float] = (-0.2, 0.2, -0.1, 0.1)
    depth_m: tuple[float, float] = (0.01, 0.10)
    threat_fraction: float = 0.2


@dataclass(frozen=True)
class Scenario:
    """Everything the simulator needs, in SI units and radians."""

    name: str
    kind: str = "survey"
    duration_s: float = 60.0
    seed: int = 0
    site: SiteConfig = field(
        default_factory=lambda: SiteConfig(
            50.0755 * DEG, 14.4378 * DEG, 250.0, dt.date(2026, 6, 1), 0.0
        )
    )
    head: HeadConfig = field(default_factory=HeadConfig)
    imu: ImuSim = field(default_factory=ImuSim)
    detector: DetectorSim = field(default_factory=DetectorSim)
    range: RangeSim = field(default_factory=RangeSim)
    inclinometer: InclinometerSim = field(default_factory=InclinometerSim)
    range_sensors: tuple[RangeSensorConfig, ...] = field(
        default_factory=lambda: (
            RangeSensorConfig(np.array([0.12, 0.0, 0.05]), np.array([0.0, 0.0, -1.0])),
            RangeSensorConfig(np.array([-0.12, 0.0, 0.05]), np.array([0.0, 0.0, -1.0])),
        )
    )
    soil: SoilModel | None = field(default_factory=SoilModel)
    motion: dict[str, Any] = field(default_factory=lambda: {"pattern": "pinpoint"})
    markers: tuple[MarkerSpec, ...] = ()
    targets: tuple[TargetSpec, ...] = ()
    random_targets: RandomTargets = field(default_factory=RandomTargets)
    reference_passes: tuple[dict[str, Any], ...] = ()
    #: injected sensor and marker faults (``[[fault]]``, :mod:`sweepmap.sim.faults`)
    faults: tuple[FaultSpec, ...] = ()


def preset_names() -> list[str]:
    """Names of the scenario presets that ship with the package."""
    return sorted(
        p.name[:-5] for p in resources.files(PRESET_PACKAGE).iterdir() if p.name.endswith(".toml")
    )


def _exists(path: Path, *, file: bool = False) -> bool:
    """``path.exists()`` (``is_file()`` with ``file``), false for a name the file system
    refuses (too long, for one)."""
    try:
        return path.is_file() if file else path.exists()
    except OSError:
        return False


def _load_toml(source: str | Path) -> tuple[dict[str, Any], str]:
    path = Path(source)
    if path.suffix == ".toml" or _exists(path):
        if not _exists(path, file=True):
            raise ScenarioError(
                f"{path}: no such scenario file (presets: {', '.join(preset_names())})"
            )
        try:
            text, label = path.read_text(encoding="utf-8"), str(path)
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{path}: not UTF-8 text: {exc}") from None
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read the file ({exc.strerror})") from None
    else:
        name = str(source)
        if name not in preset_names():
            raise ScenarioError(
                f"{name!r} is neither a scenario file nor a preset "
                f"(presets: {', '.join(preset_names())})"
            )
        text, label = resources.files(PRESET_PACKAGE).joinpath(f"{name}.toml").read_text(), name
    try:
        return tomllib.loads(text), label
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: not valid TOML: {exc}") from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


#: Highest sample rate the simulator takes [Hz], and most samples of one stream.
MAX_RATE_HZ = 1e6
MAX_SAMPLES = 50_000_000
#: The simulated sensors' sections: their numbers are magnitudes (noise, rates, times),
#: never negative, except these
_SENSOR_SECTIONS = ("imu", "detector", "range", "inclinometer")
_SIGNED = frozenset({"drift_ppm", "temperature_c", "latency_s"})
#: ... and these must be positive (the simulator divides by them)
_POSITIVE = frozenset(
    {"drift_correlation_s", "dropout_mean_s", "full_scale_v", "resolution_deg", "range_deg"}
)
#: Bounds that keep the physics computable: a head larger than 2 m takes minutes to model
#: (its windings are cut into millimetre segments), the Earth models hold near the ground.
MAX_HEAD_DIAMETER_M = 2.0
MIN_HEAD_DIAMETER_M = 0.01  # below, the null of the double-D is not found
#: Most random targets (each is a full forward model at every detector sample).
MAX_RANDOM_TARGETS = 1000
#: Largest clock drift [ppm]: 10 %; a million ppm would stop the clock.
MAX_DRIFT_PPM = 1e5
#: Most random events (range dropouts) per second.
MAX_EVENTS_PER_S = 1e3
HEAD_FREQUENCY_HZ = (1.0, 1e7)
ALTITUDE_M = (-11_000.0, 100_000.0)


def _fill(cls: type, table: dict[str, Any], label: str, section: str) -> Any:
    """Dataclass ``cls`` from a TOML table, with clear errors for unknown keys and bad types."""
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ScenarioError(
            f"{label}: [{section}] has unknown key(s) {unknown}; known: {sorted(known)}"
        )
    defaults = cls()
    values: dict[str, Any] = {}
    for key, value in table.items():
        default = getattr(defaults, key)
        try:
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise TypeError
                values[key] = value
            elif isinstance(default, int):  # a whole number: 2.5 must not become 2
                if not _is_number(value) or not isinstance(value, int) or value < 0:
                    raise TypeError
                if key == "bits" and not 1 <= value <= 64:
                    raise ValueError
                values[key] = value
            elif isinstance(default, float):
                if not _is_number(value) or not math.isfinite(value):
                    raise TypeError
                values[key] = float(value)
                if key.endswith("rate_hz") and not 0 < values[key] <= MAX_RATE_HZ:
                    raise ValueError
                if section in _SENSOR_SECTIONS and key not in _SIGNED and values[key] < 0:
                    raise ValueError
                if section in _SENSOR_SECTIONS and key in _POSITIVE and values[key] <= 0:
                    raise ValueError
                if key == "drift_ppm" and abs(values[key]) > MAX_DRIFT_PPM:
                    raise ValueError
                if key.endswith("_per_s") and values[key] > MAX_EVENTS_PER_S:
                    raise ValueError
            elif isinstance(default, tuple):
                if not isinstance(value, list) or not all(
                    _is_number(v) and math.isfinite(v) for v in value
                ):
                    raise TypeError
                values[key] = tuple(float(v) for v in value)
                # an empty default (carriers_hz) takes any number of positive values
                if len(default) == 0 and not all(v > 0 for v in values[key]):
                    raise ValueError
                if len(default) and len(values[key]) != len(default):
                    raise TypeError
            else:
                if not isinstance(value, str):
                    raise TypeError
                values[key] = value
        except (TypeError, ValueError):
            raise ScenarioError(
                f"{label}: [{section}] {key} = {_short(value)} is not a valid "
                + (
                    f"list of {len(default) or 'positive'} numbers"
                    if isinstance(default, tuple)
                    else f"rate (0 < rate_hz <= {MAX_RATE_HZ:g})"
                    if key.endswith("rate_hz")
                    else f"clock drift (|drift_ppm| <= {MAX_DRIFT_PPM:g})"
                    if key == "drift_ppm"
                    else f"event rate (0 to {MAX_EVENTS_PER_S:g} per s)"
                    if key.endswith("_per_s")
                    else "positive number"
                    if section in _SENSOR_SECTIONS and key in _POSITIVE
                    else "non-negative number"
                    if section in _SENSOR_SECTIONS and isinstance(default, float)
                    else "whole number >= 0"
                    if isinstance(default, int) and not isinstance(default, bool)
                    else type(default).__name__
                )
            ) from None
    return replace(defaults, **values)


def _number(
    table: dict[str, Any], key: str, label: str, where: str, default: float | None = None
) -> float:
    if key not in table:
        if default is None:
            raise ScenarioError(f"{label}: {where} is missing {key!r}")
        return default
    value = table[key]
    if not _is_number(value) or not math.isfinite(value):
        raise ScenarioError(f"{label}: {where} {key} = {_short(value)} is not a finite number")
    return float(value)


def _table(data: dict[str, Any], key: str, label: str) -> dict[str, Any]:
    """``data[key]`` as a table ({} when absent)."""
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ScenarioError(f"{label}: {key} must be a table [{key}], not {_short(value)}")
    return value


def _tables(data: dict[str, Any], key: str, label: str) -> list[dict[str, Any]]:
    """``data[key]`` as an array of tables ([] when absent)."""
    value = data.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ScenarioError(
            f"{label}: {key} must be an array of tables [[{key}]], not {_short(value)}"
        )
    return value


def _whole(
    table: dict[str, Any], key: str, label: str, where: str, default: int, minimum: int = 0
) -> int:
    value = table.get(key, default)
    if not _is_number(value) or not isinstance(value, int) or value < minimum:
        raise ScenarioError(
            f"{label}: {where} {key} = {_short(value)} is not a whole number >= {minimum}"
        )
    return value


def _numbers(
    table: dict[str, Any], key: str, n: int, label: str, where: str, default: tuple[float, ...]
) -> Any:
    value = table.get(key, default)
    ok = isinstance(value, list | tuple) and all(_is_number(v) for v in value)
    out = tuple(float(v) for v in value) if ok else ()
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ScenarioError(
            f"{label}: {where} {key} = {_short(value)} is not a list of {n} finite numbers"
        )
    return out


def parse_marker(entry: dict[str, Any], label: str, index: int) -> MarkerSpec:
    """MarkerSpec from a ``[[marker]]`` table (the markers.toml schema)."""
    where = f"[[marker]] #{index}"
    if not isinstance(entry, dict):
        raise ScenarioError(f"{label}: {where} is not a table (write [[marker]])")
    if not isinstance(entry.get("id"), str) or not isinstance(entry.get("code"), str):
        raise ScenarioError(f"{label}: {where} needs 'id' and 'code' (strings)")
    spec = MarkerSpec(
        id=entry["id"],
        code=entry["code"],
        pitch_m=_number(entry, "pitch_m", label, where, 0.05),
        easting=_number(entry, "easting", label, where),
        northing=_number(entry, "northing", label, where),
        disc_diameter_m=_number(entry, "disc_diameter_m", label, where, 0.0094),
        depth_m=_number(entry, "depth_m", label, where, 0.0),
        axis=_number(entry, "axis_deg", label, where, 0.0) * DEG,
    )
    try:
        if not spec.discs:
            raise ValueError(f"marker {spec.id!r}: the code is empty")
    except ValueError as exc:
        raise ScenarioError(f"{label}: {where}: {exc}") from None
    if spec.pitch_m <= 0 or spec.disc_diameter_m <= 0:
        raise ScenarioError(f"{label}: {where}: pitch_m and disc_diameter_m must be positive")
    return spec


_SIDES = ("+x", "-x", "+y", "-y")


def _head(table: dict[str, Any], label: str) -> HeadConfig:
    """HeadConfig from ``[head]`` (the session.toml keys; ``phase_deg`` in degrees), with the
    session reader's rules: positive sizes, whole positive turns, opposite halves."""
    table = dict(table)
    if "phase_deg" in table:
        table["phase"] = _number(table, "phase_deg", label, "[head]") * DEG
        del table["phase_deg"]
    overlap = table.pop("overlap_m", None)
    head = _fill(HeadConfig, table, label, "head")
    if overlap is not None:
        overlap_m = _number({"overlap_m": overlap}, "overlap_m", label, "[head]")
        head = replace(head, overlap_m=overlap_m)
    for key in ("diameter_m", "frequency_hz", "tx_current_a", "tx_turns", "rx_turns"):
        if getattr(head, key) <= 0:
            raise ScenarioError(f"{label}: [head] {key} must be positive")
    if not MIN_HEAD_DIAMETER_M <= head.diameter_m <= MAX_HEAD_DIAMETER_M:
        raise ScenarioError(
            f"{label}: [head] diameter_m = {head.diameter_m:g} m; the simulator models heads "
            f"of {MIN_HEAD_DIAMETER_M:g} to {MAX_HEAD_DIAMETER_M:g} m"
        )
    if not HEAD_FREQUENCY_HZ[0] <= head.frequency_hz <= HEAD_FREQUENCY_HZ[1]:
        raise ScenarioError(
            f"{label}: [head] frequency_hz = {head.frequency_hz:g} Hz is outside "
            f"{HEAD_FREQUENCY_HZ[0]:g}..{HEAD_FREQUENCY_HZ[1]:g} Hz"
        )
    if head.gain == 0 or head.kind != "double-d":
        raise ScenarioError(f"{label}: [head] needs kind = 'double-d' and a non-zero gain")
    tx, rx, chord = head.tx_side, head.rx_side, head.chord_axis
    if tx not in _SIDES or rx not in _SIDES or tx[1] != rx[1] or tx[0] == rx[0]:
        raise ScenarioError(
            f"{label}: [head] tx_side {tx!r} and rx_side {rx!r} must be opposite halves of "
            "one axis ('+y' and '-y')"
        )
    if chord not in ("x", "y") or chord == tx[1]:
        raise ScenarioError(f"{label}: [head] chord_axis {chord!r} must be the other axis")
    return head


def _range_sensor(entry: dict[str, Any], label: str, index: int) -> RangeSensorConfig:
    where = f"[[range_sensor]] #{index}"
    position = _numbers(entry, "position_m", 3, label, where, ())
    direction = np.asarray(_numbers(entry, "direction", 3, label, where, ()))
    longest = float(np.max(np.abs(direction)))
    if longest == 0.0:
        raise ScenarioError(f"{label}: {where} direction must not be the zero vector")
    direction = direction / longest  # scaled first: the norm of [1e308, 1e308, 0] overflows
    return RangeSensorConfig(np.asarray(position), direction / np.linalg.norm(direction))


def _target(t: dict[str, Any], label: str, index: int) -> TargetSpec:
    where = f"[[target]] #{index}"
    text = {}
    for key, default in (("id", f"T{index + 1}"), ("kind", "sphere"), ("material", "chrome-steel")):
        text[key] = t.get(key, default)
        if not isinstance(text[key], str):
            raise ScenarioError(f"{label}: {where} {key} = {_short(text[key])} is not a string")
    threat = t.get("threat", False)
    if not isinstance(threat, bool):
        raise ScenarioError(f"{label}: {where} threat = {_short(threat)} is not true/false")
    spec = TargetSpec(
        id=text["id"],
        kind=text["kind"],
        material=text["material"],
        diameter_m=_number(t, "diameter_m", label, where, 0.01),
        easting=_number(t, "easting", label, where),
        northing=_number(t, "northing", label, where),
        depth_m=_number(t, "depth_m", label, where, 0.05),
        threat=threat,
        tilt=_number(t, "tilt_deg", label, where, 0.0) * DEG,
        azimuth=_number(t, "azimuth_deg", label, where, 0.0) * DEG,
    )
    if spec.diameter_m <= 0:
        raise ScenarioError(f"{label}: {where} diameter_m must be positive")
    return spec


def _soil(table: dict[str, Any], label: str) -> SoilModel | None:
    table = dict(_table({"soil": table}, "soil", label))
    enabled = table.pop("enabled", True)
    if not isinstance(enabled, bool):
        raise ScenarioError(f"{label}: [soil] enabled = {enabled!r} is not true/false")
    if "seed" in table:
        raise ScenarioError(f"{label}: [soil] takes its seed from the scenario's seed")
    if not enabled:
        return None
    soil = _fill(SoilModel, table, label, "soil")
    if not 0 < soil.tau_min < soil.tau_max:
        raise ScenarioError(f"{label}: [soil] needs 0 < tau_min < tau_max")
    if min(soil.correlation_length_m, soil.roughness_length_m) < 1e-3:
        raise ScenarioError(
            f"{label}: [soil] correlation_length_m and roughness_length_m must be >= 1 mm"
        )
    if min(soil.heterogeneity_sd, soil.roughness_sd_m) < 0:
        raise ScenarioError(f"{label}: [soil] heterogeneity_sd and roughness_sd_m must be >= 0")
    return soil


def _faults(entries: Any, label: str, markers: tuple[MarkerSpec, ...]) -> tuple[FaultSpec, ...]:
    from sweepmap.sim.faults import parse_fault, validate_faults

    if not isinstance(entries, list):
        raise ScenarioError(f"{label}: 'fault' must be an array of tables (write [[fault]])")
    faults = tuple(parse_fault(entry, label, i, markers) for i, entry in enumerate(entries))
    validate_faults(faults, markers, label)
    return faults


def load_scenario(source: str | Path, seed: int | None = None, **overrides: Any) -> Scenario:
    """Read a scenario file or preset name into a :class:`Scenario`.

    Parameters
    ----------
    source : str or Path
        A ``.toml`` path or a preset name (see :func:`preset_names`).
    seed : int, optional
        Overrides the file's ``seed``.
    **overrides
        Top-level values to override (``duration_s=600``), or ``count_targets`` for
        ``random_targets.count``.
    """
    data, label = _load_toml(source)
    base = data.pop("base", None)
    if base is not None:
        base_data, _ = _load_toml(str(base))
        base_data.pop("base", None)
        data = _merge(base_data, data)
    known_top = {
        "name",
        "kind",
        "duration_s",
        "seed",
        "site",
        "head",
        "imu",
        "detector",
        "range",
        "inclinometer",
        "range_sensor",
        "soil",
        "motion",
        "marker",
        "target",
        "random_targets",
        "reference_pass",
        "fault",
    }
    unknown = sorted(set(data) - known_top)
    if unknown:
        raise ScenarioError(
            f"{label}: unknown top-level key(s) {unknown}; known: {sorted(known_top)}"
        )

    kind = data.get("kind", "survey")
    if kind not in ("survey", "calibration", "lab-stand"):
        raise ScenarioError(f"{label}: kind = {kind!r}; expected survey, calibration or lab-stand")
    duration = _number(data, "duration_s", label, "top level", 60.0)
    if duration <= 0:
        raise ScenarioError(f"{label}: duration_s must be positive, got {duration}")

    site_t = _table(data, "site", label)
    site_date = site_t.get("date", "2026-06-01")
    try:
        date = (
            site_date if isinstance(site_date, dt.date) else dt.date.fromisoformat(str(site_date))
        )
    except ValueError:
        raise ScenarioError(
            f"{label}: [site] date = {_short(site_date)} is not an ISO date"
        ) from None
    if abs(_number(site_t, "latitude_deg", label, "[site]", 0.0)) > 90 or abs(
        _number(site_t, "longitude_deg", label, "[site]", 0.0)
    ) > 180:
        raise ScenarioError(f"{label}: [site] latitude_deg or longitude_deg out of range")
    altitude = _number(site_t, "altitude_m", label, "[site]", 250.0)
    if not ALTITUDE_M[0] <= altitude <= ALTITUDE_M[1]:
        raise ScenarioError(
            f"{label}: [site] altitude_m = {altitude:g} m is outside "
            f"{ALTITUDE_M[0]:g}..{ALTITUDE_M[1]:g} m"
        )
    site = SiteConfig(
        latitude=_number(site_t, "latitude_deg", label, "[site]", 50.0755) * DEG,
        longitude=_number(site_t, "longitude_deg", label, "[site]", 14.4378) * DEG,
        altitude_m=_number(site_t, "altitude_m", label, "[site]", 250.0),
        date=date,
        azimuth=_number(site_t, "azimuth_deg", label, "[site]", 0.0) * DEG,
    )

    head = _head(_table(data, "head", label), label)

    sensors = Scenario(name="").range_sensors
    if "range_sensor" in data:
        sensors = tuple(
            _range_sensor(s, label, i) for i, s in enumerate(_tables(data, "range_sensor", label))
        )

    markers = tuple(parse_marker(m, label, i) for i, m in enumerate(_tables(data, "marker", label)))
    faults = _faults(data.get("fault", []), label, markers)
    targets = [_target(t, label, i) for i, t in enumerate(_tables(data, "target", label))]
    rt = _table(data, "random_targets", label)
    random_targets = RandomTargets(
        count=_whole(rt, "count", label, "[random_targets]", 0),
        region_m=_numbers(rt, "region_m", 4, label, "[random_targets]", RandomTargets().region_m),
        depth_m=_numbers(rt, "depth_m", 2, label, "[random_targets]", RandomTargets().depth_m),
        threat_fraction=_number(rt, "threat_fraction", label, "[random_targets]", 0.2),
    )
    if not 0 <= random_targets.threat_fraction <= 1:
        raise ScenarioError(f"{label}: [random_targets] threat_fraction must be within [0, 1]")
    if random_targets.count > MAX_RANDOM_TARGETS:
        raise ScenarioError(
            f"{label}: [random_targets] count = {random_targets.count}; the simulator draws up "
            f"to {MAX_RANDOM_TARGETS}"
        )
    e0, e1, n0, n1 = random_targets.region_m
    d0, d1 = random_targets.depth_m
    if not (e0 <= e1 and n0 <= n1 and 0 <= d0 <= d1):
        raise ScenarioError(
            f"{label}: [random_targets] needs region_m = [east_min, east_max, north_min, "
            "north_max] and depth_m = [min, max] with min <= max (depths >= 0)"
        )
    name = data.get("name", Path(str(source)).stem)
    if not isinstance(name, str):
        raise ScenarioError(f"{label}: name = {_short(name)} is not a string")
    motion = _table(data, "motion", label) if "motion" in data else {"pattern": "pinpoint"}
    file_seed = _whole(data, "seed", label, "top level", 0)  # checked even when overridden
    scenario = Scenario(
        name=name,
        kind=kind,
        duration_s=duration,
        seed=file_seed if seed is None else int(seed),
        site=site,
        head=head,
        imu=_fill(ImuSim, _table(data, "imu", label), label, "imu"),
        detector=_fill(DetectorSim, _table(data, "detector", label), label, "detector"),
        range=_fill(RangeSim, _table(data, "range", label), label, "range"),
        inclinometer=_fill(
            InclinometerSim, _table(data, "inclinometer", label), label, "inclinometer"
        ),
        range_sensors=sensors,
        soil=_soil(data.get("soil", {}), label),
        motion=dict(motion),
        markers=markers,
        targets=tuple(targets),
        random_targets=random_targets,
        reference_passes=tuple(_tables(data, "reference_pass", label)),
        faults=faults,
    )
    for key, value in overrides.items():
        if key == "count_targets":
            if not 0 <= int(value) <= MAX_RANDOM_TARGETS:
                raise ScenarioError(
                    f"the number of random targets must be 0 to {MAX_RANDOM_TARGETS}, not {value}"
                )
            scenario = replace(
                scenario, random_targets=replace(scenario.random_targets, count=int(value))
            )
        else:
            scenario = replace(scenario, **{key: value})
    if scenario.seed < 0:
        raise ScenarioError(f"the seed must be >= 0 (numpy's rule), not {scenario.seed}")
    for section in _SENSOR_SECTIONS:
        sim = getattr(scenario, section)
        n = sim.rate_hz * scenario.duration_s
        if getattr(sim, "enabled", True) and not 2 <= n <= MAX_SAMPLES:
            raise ScenarioError(
                f"{label}: duration_s {scenario.duration_s:g} s at [{section}] rate_hz "
                f"{sim.rate_hz:g} Hz is {n:.3g} samples; the simulator needs 2 to "
                f"{MAX_SAMPLES:.0e}"
            )
    return scenario
