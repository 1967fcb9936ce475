"""Typed fault injection for the simulator (issue 10), after PX4's ``failure`` command.

A :class:`FaultSpec` names a sensor, a kind and a time window; a scenario lists them as
``[[fault]]`` tables (docs/simulator.md, "Fault injection"). The kinds are PX4's failure
types (``off``, ``stuck``, ``garbage``, ``wrong``, ``slow``, ``delayed``, ``intermittent``)
plus ``saturated``:

============ ===============================================================================
kind         effect inside the window ``start_s <= t < start_s + duration_s`` (stream stamps)
============ ===============================================================================
off          nothing delivered: the IMU rows are removed (accelerometer and gyroscope share one
             stream, so either removes both); detector and inclinometer rows are removed; a
             range column reads NaN (no return); the magnetometer columns read NaN (a missing
             reading, which the session format allows).
stuck        every value equals the last good (finite) sample before ``start_s`` (the first
             good sample of the window when there is none before it).
garbage      uniform random values over the sensor's range: IMU triads +-full scale of the
             preset (+-2 g, +-5 rad/s, +-100 uT when the preset has none), detector
             +-ADC full scale on its quantiser grid, range ``[min_m, max_m]``, inclinometer
             +-its range.
wrong        the constant ``value`` added to every selected axis or column (the detector: to
             ``re`` and to ``im``).
slow         only every ``factor``-th sample of the window is delivered (the first, then every
             ``factor``-th after it); the others are removed. The magnetometer shares the
             IMU's rows, so it holds its last delivered value instead.
delayed      the stamps of the window's samples are ``delay_s`` later than the truth (a clock
             jump between the streams; with an infinite duration a permanent one). The values
             are unchanged. Samples just after the window whose stamps the shifted block would
             reach (``t <= t_last + delay_s``) are dropped, so that time stays strictly
             increasing. The magnetometer cannot move its stamps (the IMU's): its reading at
             ``t`` is the one of ``t - delay_s`` instead.
intermittent as ``off`` in the second half of every ``period_s`` cycle counted from
             ``start_s``; delivered in the first half.
saturated    values clipped at ``+-value`` (default: the sensor's full scale); the detector is
             clipped exactly at its quantiser's extreme codes (``-full_scale`` and
             ``full_scale - lsb``, or the codes nearest ``+-value``), so that
             :func:`sweepmap.imaging.georef.clipped_samples` and ``FLAG_SATURATED`` see it.
============ ===============================================================================

Marker faults are physical and hold for the whole session; :func:`physical_markers` turns
the declared markers (``markers.toml``) into the ones the simulator's physics sees:
``off`` = a declared marker that is not there (a missed marker), ``wrong`` = a marker that
lies ``offset_m`` (east, north) from its declaration, ``garbage`` = an extra, undeclared
marker (a false marker). The truth's marker passes describe the physical markers.

All values are in the stream's units (conventions.md): m/s^2, rad/s, uT, V, m, rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from sweepmap.conventions import DEG, STANDARD_GRAVITY
from sweepmap.sim.scenario import DetectorSim, InclinometerSim, RangeSim, Scenario, ScenarioError
from sweepmap.types import DetectorData, ImuData, InclinometerData, MarkerSpec, RangeData, Session

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

FAULT_KINDS: Final = (
    "off",
    "stuck",
    "garbage",
    "wrong",
    "slow",
    "delayed",
    "intermittent",
    "saturated",
)
FAULT_SENSORS: Final = (
    "accelerometer",
    "gyroscope",
    "magnetometer",
    "detector",
    "range",
    "inclinometer",
    "marker",
)
#: The kinds a marker fault can have (the others describe a stream, which a marker is not).
MARKER_KINDS: Final = ("off", "wrong", "garbage")
#: Kinds that remove or move rows of a stream; a row holds every channel of it.
ROW_KINDS: Final = ("off", "slow", "delayed", "intermittent")
#: Axes (channels) of the sensors whose channel count is fixed.
_FIXED_CHANNELS: Final = {"accelerometer": 3, "gyroscope": 3, "magnetometer": 3, "inclinometer": 2}
#: Garbage and saturation ranges of the IMU triads when the preset gives no full scale.
DEFAULT_ACC_RANGE: Final = 2.0 * STANDARD_GRAVITY  # m/s^2
DEFAULT_GYRO_RANGE: Final = 5.0  # rad/s
DEFAULT_MAG_RANGE: Final = 100.0  # uT
#: Entropy word that separates the fault draws from the scenario's own (simulate mixes it with
#: the seed), so that injecting faults leaves every fault-free draw as it was.
FAULT_SEED_KEY: Final = 0xFA17


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault (a scenario's ``[[fault]]`` table).

    Attributes
    ----------
    sensor : str
        One of :data:`FAULT_SENSORS`.
    kind : str
        One of :data:`FAULT_KINDS` (markers: off, wrong, garbage).
    start_s : float, s
        Session time (stream stamps) the fault starts.
    duration_s : float, s
        Its length, > 0; ``inf`` = to the end.
    value : float
        ``wrong``: the offset added to every axis or channel (the detector: to ``re`` and to
        ``im``); ``saturated``: the full scale ``|x|`` is clipped at (NaN: the sensor's own).
        Units of the stream: m/s^2, rad/s, uT (conventions.md), V, m, rad.
    delay_s : float, s
        ``delayed``: how much later than the truth the stamps are, > 0.
    factor : int
        ``slow``: only every factor-th sample is delivered, >= 2.
    period_s : float, s
        ``intermittent``: the on/off cycle; the samples of its second half are dropped.
    channel : int
        -1 = all. Range: the sensor column ``range_<k>``; detector: 0 the main carrier, k >= 1
        the k-th extra carrier (``[detector] carriers_hz`` order); IMU triads: axis 0-2;
        inclinometer: 0 pitch, 1 roll. Kinds that remove rows act on the whole row (-1).
    marker_id : str
        Marker ``off``/``wrong``: the declared marker. Marker ``garbage``: the id the false
        marker has in the truth (default ``false<k>``); it must not be declared.
    offset_m : (2,) float, m
        Marker ``wrong``: the physical marker lies this far (east, north) from its declaration.
    code : str
        Marker ``garbage``: disc code of the false marker (``"FeAlFeAl"``).
    position_m : (3,) float, m
        Marker ``garbage``: its centre (easting, northing, upward of the disc tops; 0 = at the
        ground like a declared marker, -0.02 = 2 cm deep).
    axis_deg : float, deg
        Marker ``garbage``: its axis, counter-clockwise from +easting (degrees here as in the
        scenario file; the marker gets radians).
    """

    sensor: str
    kind: str
    start_s: float = 0.0
    duration_s: float = math.inf
    value: float = math.nan
    delay_s: float = 0.0
    factor: int = 4
    period_s: float = 1.0
    channel: int = -1
    marker_id: str = ""
    offset_m: tuple[float, float] = (0.0, 0.0)
    code: str = ""
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_deg: float = 0.0

    @property
    def end_s(self) -> float:
        """End of the window [s] (exclusive)."""
        return self.start_s + self.duration_s

    def describe(self) -> str:
        """A short name for messages, e.g. ``"detector saturated"``."""
        who = f" {self.marker_id!r}" if self.sensor == "marker" and self.marker_id else ""
        return f"{self.sensor}{who} {self.kind}"


@dataclass(frozen=True)
class SensorLimits:
    """The sensors' ranges, for ``garbage`` and the default of ``saturated``.

    Attributes
    ----------
    accelerometer, gyroscope, magnetometer : float -- full scale, m/s^2, rad/s, uT.
    detector_full_scale_v : float, V -- ADC full scale of ``re`` and ``im``.
    detector_bits : int -- ADC bits (lsb = 2 full_scale / 2**bits); 0 = no quantiser.
    range_min_m, range_max_m : float, m -- the range sensors' limits.
    inclinometer : float, rad -- the inclinometer's range.
    """

    accelerometer: float = DEFAULT_ACC_RANGE
    gyroscope: float = DEFAULT_GYRO_RANGE
    magnetometer: float = DEFAULT_MAG_RANGE
    detector_full_scale_v: float = DetectorSim().full_scale_v
    detector_bits: int = DetectorSim().bits
    range_min_m: float = RangeSim().min_m
    range_max_m: float = RangeSim().max_m
    inclinometer: float = InclinometerSim().range_deg * DEG

    @property
    def detector_lsb(self) -> float:
        """The detector ADC's step [V] (0 without a quantiser)."""
        if self.detector_bits <= 0:
            return 0.0
        return 2.0 * self.detector_full_scale_v / 2**self.detector_bits


def sensor_limits(scenario: Scenario) -> SensorLimits:
    """The ranges of a scenario's sensors (IMU preset full scales, detector ADC, range and
    inclinometer limits); an IMU triad without a full scale gets +-2 g, +-5 rad/s,
    +-100 uT."""
    from sweepmap.sim.sensors import IMU_PRESETS

    spec = IMU_PRESETS.get(scenario.imu.preset)
    if spec is None:
        raise ScenarioError(f"[imu] preset = {scenario.imu.preset!r}; known: {sorted(IMU_PRESETS)}")

    def scale(value: float, default: float) -> float:
        return value if math.isfinite(value) else default

    return SensorLimits(
        accelerometer=scale(spec.accelerometer.full_scale, DEFAULT_ACC_RANGE),
        gyroscope=scale(spec.gyroscope.full_scale, DEFAULT_GYRO_RANGE),
        magnetometer=scale(spec.magnetometer.full_scale, DEFAULT_MAG_RANGE),
        detector_full_scale_v=scenario.detector.full_scale_v,
        detector_bits=scenario.detector.bits,
        range_min_m=scenario.range.min_m,
        range_max_m=scenario.range.max_m,
        inclinometer=scenario.inclinometer.range_deg * DEG,
    )


# ------------------------------------------------------------------------------------------
# validation and parsing
# ------------------------------------------------------------------------------------------
def _label(fault: FaultSpec, where: str) -> str:
    return f"{where} ({fault.sensor} {fault.kind})"


def validate_fault(
    fault: FaultSpec, where: str, markers: Sequence[MarkerSpec] | None = None
) -> None:
    """Check one fault on its own (and its marker against the declared ``markers``).

    Parameters
    ----------
    fault : FaultSpec
    where : str
        How messages name the fault, e.g. ``"scenario.toml: [[fault]] #2"``.
    markers : sequence of MarkerSpec, optional
        The declared markers; None skips the marker-id checks.

    Raises
    ------
    ScenarioError
        Naming the fault and what is wrong with it.
    """
    if fault.sensor not in FAULT_SENSORS:
        raise ScenarioError(
            f"{where}: sensor = {fault.sensor!r} is not a fault sensor; "
            f"known: {', '.join(FAULT_SENSORS)}"
        )
    if fault.kind not in FAULT_KINDS:
        raise ScenarioError(
            f"{where}: kind = {fault.kind!r} is not a fault kind; known: {', '.join(FAULT_KINDS)}"
        )
    name = _label(fault, where)
    if not math.isfinite(fault.start_s):
        raise ScenarioError(f"{name}: start_s = {fault.start_s!r} is not a finite number")
    if not fault.duration_s > 0:  # also NaN
        raise ScenarioError(f"{name}: duration_s must be positive, got {fault.duration_s!r}")
    if fault.sensor == "marker":
        _validate_marker_fault(fault, name, markers)
        return
    if fault.kind == "wrong" and not math.isfinite(fault.value):
        raise ScenarioError(f"{name}: needs a finite 'value' (the offset added), got {fault.value}")
    if fault.kind == "saturated" and not (math.isnan(fault.value) or fault.value > 0):
        raise ScenarioError(
            f"{name}: value = {fault.value!r} must be a positive full scale (or absent)"
        )
    if fault.kind == "delayed" and not (math.isfinite(fault.delay_s) and fault.delay_s > 0):
        raise ScenarioError(f"{name}: delay_s must be a positive number, got {fault.delay_s!r}")
    if fault.kind == "slow" and not fault.factor >= 2:
        raise ScenarioError(f"{name}: factor must be a whole number >= 2, got {fault.factor!r}")
    if fault.kind == "intermittent" and not (math.isfinite(fault.period_s) and fault.period_s > 0):
        raise ScenarioError(f"{name}: period_s must be a positive number, got {fault.period_s!r}")
    if fault.channel < -1:
        raise ScenarioError(f"{name}: channel = {fault.channel} (use -1 for all, else >= 0)")
    n = _FIXED_CHANNELS.get(fault.sensor)
    if n is not None and fault.channel >= n:
        raise ScenarioError(f"{name}: channel = {fault.channel}; the {fault.sensor} has {n}")
    whole_row = fault.kind in ROW_KINDS and not (
        fault.sensor in ("range", "magnetometer") and fault.kind in ("off", "intermittent")
    )
    if whole_row and fault.channel != -1:
        raise ScenarioError(
            f"{name}: a {fault.kind} {fault.sensor} acts on all its channels; channel must be -1"
        )


def _validate_marker_fault(
    fault: FaultSpec, name: str, markers: Sequence[MarkerSpec] | None
) -> None:
    if fault.kind not in MARKER_KINDS:
        raise ScenarioError(
            f"{name}: a marker fault is one of {', '.join(MARKER_KINDS)} (a marker is not a stream)"
        )
    if fault.start_s != 0.0 or math.isfinite(fault.duration_s):
        raise ScenarioError(
            f"{name}: marker faults are physical and last the whole session; "
            "leave start_s and duration_s out"
        )
    declared = None if markers is None else {m.id for m in markers}
    if fault.kind in ("off", "wrong"):
        if not fault.marker_id:
            raise ScenarioError(f"{name}: needs marker_id, the declared marker it concerns")
        if declared is not None and fault.marker_id not in declared:
            raise ScenarioError(
                f"{name}: marker_id = {fault.marker_id!r} is not a declared marker; "
                f"declared: {sorted(declared)}"
            )
        if fault.kind == "wrong" and not all(math.isfinite(v) for v in fault.offset_m):
            raise ScenarioError(f"{name}: offset_m = {fault.offset_m!r} is not 2 finite numbers")
        return
    if not fault.code:
        raise ScenarioError(f"{name}: needs code, the false marker's discs (e.g. 'FeAlFeAl')")
    try:
        MarkerSpec("false", fault.code, 0.05, 0.0, 0.0).discs  # noqa: B018 - validates
    except ValueError:
        raise ScenarioError(f"{name}: code = {fault.code!r} is not made of Fe/Al") from None
    if not all(math.isfinite(v) for v in (*fault.position_m, fault.axis_deg)):
        raise ScenarioError(f"{name}: position_m and axis_deg must be finite numbers")
    if declared is not None and fault.marker_id in declared:
        raise ScenarioError(
            f"{name}: marker_id = {fault.marker_id!r} is a declared marker; a false marker "
            "needs an id of its own"
        )


def validate_faults(
    faults: Sequence[FaultSpec], markers: Sequence[MarkerSpec] | None = None, where: str = ""
) -> None:
    """Check every fault (:func:`validate_fault`), named ``fault #i`` (0-based), and that no
    two false markers share an id."""
    prefix = f"{where}: " if where else ""
    for i, fault in enumerate(faults):
        if not isinstance(fault, FaultSpec):
            raise ScenarioError(f"{prefix}fault #{i} is a {type(fault).__name__}, not a FaultSpec")
        validate_fault(fault, f"{prefix}fault #{i}", markers)
    ids = [m.id for m in _false_markers(faults)]
    if len(ids) != len(set(ids)):
        raise ScenarioError(f"{prefix}two false markers (marker garbage) share an id: {ids}")


_FLOAT_KEYS: Final = ("start_s", "duration_s", "value", "delay_s", "period_s", "axis_deg")
_INT_KEYS: Final = ("factor", "channel")
_STR_KEYS: Final = ("sensor", "kind", "marker_id", "code")
_VECTOR_KEYS: Final = {"offset_m": 2, "position_m": 3}


def parse_fault(
    entry: dict[str, Any], label: str, index: int, markers: Sequence[MarkerSpec] | None = None
) -> FaultSpec:
    """FaultSpec from a scenario's ``[[fault]]`` table.

    Parameters
    ----------
    entry : dict -- the TOML table.
    label : str -- the scenario file (or preset) for messages.
    index : int -- 0-based position among the ``[[fault]]`` tables.
    markers : sequence of MarkerSpec, optional -- the declared markers (marker-id checks).

    Raises
    ------
    ScenarioError
        ``"<label>: [[fault]] #<index> <key> = ..."`` for a missing, unknown or bad key.
    """
    where = f"{label}: [[fault]] #{index}"
    if not isinstance(entry, dict):
        raise ScenarioError(f"{where} is not a table (write [[fault]])")
    known = [f.name for f in fields(FaultSpec)]
    unknown = sorted(set(entry) - set(known))
    if unknown:
        raise ScenarioError(f"{where} has unknown key(s) {unknown}; known: {sorted(known)}")
    for key in ("sensor", "kind"):
        if key not in entry:
            raise ScenarioError(f"{where} is missing {key!r}")
    values: dict[str, Any] = {}
    for key, value in entry.items():
        if key in _STR_KEYS:
            if not isinstance(value, str):
                raise ScenarioError(f"{where} {key} = {value!r} is not a string")
            values[key] = value
        elif key in _INT_KEYS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ScenarioError(f"{where} {key} = {value!r} is not a whole number")
            values[key] = int(value)
        elif key in _FLOAT_KEYS:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ScenarioError(f"{where} {key} = {value!r} is not a number")
            # duration_s = inf (to the end) and value = nan (the default) are meaningful
            allowed = (key == "duration_s" and value == math.inf) or (
                key == "value" and math.isnan(value)
            )
            if not (math.isfinite(value) or allowed):
                raise ScenarioError(f"{where} {key} = {value!r} is not a finite number")
            values[key] = math.nan if math.isnan(value) else float(value)
        else:
            n = _VECTOR_KEYS[key]
            ok = isinstance(value, list) and len(value) == n
            ok = ok and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in value
            )
            if not ok:
                raise ScenarioError(f"{where} {key} = {value!r} is not a list of {n} numbers")
            values[key] = tuple(float(v) for v in value)
    fault = FaultSpec(**values)
    validate_fault(fault, where, markers)
    return fault


def fault_table(fault: FaultSpec) -> dict[str, Any]:
    """The ``[[fault]]`` TOML table of a fault (the keys that differ from the defaults), which
    :func:`parse_fault` reads back to an equal FaultSpec."""
    defaults = FaultSpec(fault.sensor, fault.kind)
    out: dict[str, Any] = {"sensor": fault.sensor, "kind": fault.kind}
    for f in fields(FaultSpec):
        value = getattr(fault, f.name)
        if f.name in out:
            continue
        default = getattr(defaults, f.name)
        same = value == default or (
            isinstance(value, float) and math.isnan(value) and math.isnan(default)
        )
        if not same:
            out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def faults_toml(faults: Sequence[FaultSpec]) -> str:
    """TOML text of ``[[fault]]`` tables (:func:`fault_table`), as a scenario writes them;
    ``simulate_to`` records a session's faults in ``truth/faults.toml`` with it."""
    import tomli_w

    head = "# faults injected by the simulator (sweepmap.sim.faults), as [[fault]] tables\n"
    return head + "".join("\n[[fault]]\n" + tomli_w.dumps(fault_table(fault)) for fault in faults)


# ------------------------------------------------------------------------------------------
# markers (physical faults)
# ------------------------------------------------------------------------------------------
def _false_markers(faults: Sequence[FaultSpec]) -> list[MarkerSpec]:
    out: list[MarkerSpec] = []
    for fault in faults:
        if fault.sensor == "marker" and fault.kind == "garbage":
            east, north, up = fault.position_m
            out.append(
                MarkerSpec(
                    id=fault.marker_id or f"false{len(out) + 1}",
                    code=fault.code,
                    pitch_m=0.05,
                    easting=east,
                    northing=north,
                    depth_m=-up,
                    axis=fault.axis_deg * DEG,
                )
            )
    return out


def physical_markers(
    declared: Sequence[MarkerSpec], faults: Sequence[FaultSpec]
) -> tuple[MarkerSpec, ...]:
    """The markers that are physically on the site, given the declared ones and the faults.

    ``off`` removes a declared marker (declared, never sensed), ``wrong`` moves it by
    ``offset_m`` (east, north) keeping its id, code and axis, ``garbage`` adds an undeclared
    marker (pitch 0.05 m, 9.4 mm discs) with ``code`` at ``position_m``. Sensor faults are
    ignored.

    Parameters
    ----------
    declared : sequence of MarkerSpec -- markers.toml.
    faults : sequence of FaultSpec

    Returns
    -------
    tuple of MarkerSpec
        The declared markers in order (moved, or left out), then the false ones.
    """
    validate_faults(faults, declared)
    off = {f.marker_id for f in faults if f.sensor == "marker" and f.kind == "off"}
    out: list[MarkerSpec] = []
    for marker in declared:
        if marker.id in off:
            continue
        for f in faults:
            if f.sensor == "marker" and f.kind == "wrong" and f.marker_id == marker.id:
                marker = replace(
                    marker,
                    easting=marker.easting + f.offset_m[0],
                    northing=marker.northing + f.offset_m[1],
                )
        out.append(marker)
    return (*out, *_false_markers(faults))


# ------------------------------------------------------------------------------------------
# stream faults
# ------------------------------------------------------------------------------------------
def _window(t: FloatArray, fault: FaultSpec) -> BoolArray:
    return np.asarray((t >= fault.start_s) & (t < fault.end_s))


def fault_mask(t: FloatArray, fault: FaultSpec) -> BoolArray:
    """The samples a fault touches: those whose value or stamp it changes, or that it removes.

    That is the window ``start_s <= t < start_s + duration_s``, except: ``intermittent``, the
    samples in the second half of each ``period_s`` cycle of it; ``slow``, the window's
    samples that are not delivered (all but every ``factor``-th, counted from its first);
    ``delayed`` (not the magnetometer), the window plus the samples after it that the
    shifted block reaches (``t <= t_last + delay_s``), which are dropped.

    Parameters
    ----------
    t : (N,) float, s -- a stream's stamps, increasing.
    fault : FaultSpec

    Returns
    -------
    (N,) bool
    """
    t = np.asarray(t, dtype=float)
    window = _window(t, fault)
    if fault.kind == "intermittent":
        phase = np.mod(t - fault.start_s, fault.period_s)
        return np.asarray(window & (phase >= 0.5 * fault.period_s))
    if fault.kind == "slow":
        rank = np.cumsum(window) - 1
        return np.asarray(window & (rank % fault.factor != 0))
    if fault.kind == "delayed" and fault.sensor != "magnetometer" and window.any():
        last = int(np.flatnonzero(window)[-1])
        reached = np.zeros_like(window)
        reached[last + 1 :] = t[last + 1 :] <= t[last] + fault.delay_s
        return np.asarray(window | reached)
    return window


def _columns(channel: int, n: int) -> NDArray[np.intp]:
    return np.arange(n) if channel < 0 else np.array([channel], dtype=np.intp)


def _value_fault(
    x: FloatArray,
    t: FloatArray,
    fault: FaultSpec,
    cols: NDArray[np.intp],
    lo: float,
    hi: float,
    rng: np.random.Generator,
    grid: float = 0.0,
) -> FloatArray:
    """stuck / garbage / wrong / saturated on columns ``cols`` of (N, C) ``x`` in the window.

    ``lo``, ``hi`` are the sensor's range (garbage and the default saturation); ``grid`` the
    quantiser step the garbage and clipped values are put on (0: none)."""
    out = np.array(x, dtype=float, copy=True)
    rows = fault_mask(t, fault)
    if not rows.any():
        return out
    idx = np.flatnonzero(rows)
    if fault.kind == "stuck":
        before = t < fault.start_s
        for c in cols:
            good = np.flatnonzero(before & np.isfinite(x[:, c]))
            if good.size == 0:  # nothing before the window: the first good sample in it
                good = np.flatnonzero(rows & np.isfinite(x[:, c]))[:1]
            out[idx, c] = x[good[-1], c] if good.size else np.nan
    elif fault.kind == "garbage":
        values = rng.uniform(lo, hi, (idx.size, len(cols)))
        if grid > 0:
            values = np.clip(np.round(values / grid) * grid, lo, hi)
        out[np.ix_(idx, cols)] = values
    elif fault.kind == "wrong":
        out[np.ix_(idx, cols)] = x[np.ix_(idx, cols)] + fault.value
    elif fault.kind == "saturated":
        if not math.isnan(fault.value):
            v = fault.value if grid <= 0 else max(round(fault.value / grid), 1) * grid
            lo, hi = max(-v, lo), min(v, hi)
        out[np.ix_(idx, cols)] = np.clip(x[np.ix_(idx, cols)], lo, hi)
    else:  # pragma: no cover - callers route the other kinds elsewhere
        raise AssertionError(fault.kind)
    return out


def _row_fault(t: FloatArray, fault: FaultSpec) -> tuple[FloatArray, BoolArray]:
    """New stamps and the rows kept by a row kind (off, slow, delayed, intermittent)."""
    mask = fault_mask(t, fault)
    if fault.kind != "delayed":
        return t, ~mask
    window = _window(t, fault)
    new_t = np.array(t, dtype=float, copy=True)
    new_t[window] += fault.delay_s
    return new_t, ~(mask & ~window)


def _take(keep: BoolArray, *arrays: Any) -> list[Any]:
    return [None if a is None else a[keep] for a in arrays]


def _imu_fault(
    imu: ImuData, fault: FaultSpec, limits: SensorLimits, rng: np.random.Generator
) -> ImuData:
    triad = {"accelerometer": "acc_i", "gyroscope": "gyro_i", "magnetometer": "mag_i"}[fault.sensor]
    scale = getattr(limits, fault.sensor)
    t = imu.time
    if fault.sensor != "magnetometer" and fault.kind in ROW_KINDS:
        # the IMU is one stream: a dropout of either triad takes the whole row
        new_t, keep = _row_fault(t, fault)
        acc, gyro, mag, temp = _take(keep, imu.acc_i, imu.gyro_i, imu.mag_i, imu.temperature)
        return ImuData(new_t[keep], acc, gyro, mag, temp)
    x = getattr(imu, triad)
    cols = _columns(fault.channel, 3)
    mask = fault_mask(t, fault)
    if fault.kind in ("off", "intermittent"):
        out = np.array(x, dtype=float, copy=True)
        out[np.ix_(np.flatnonzero(mask), cols)] = np.nan
    elif fault.kind == "slow":
        # its rows are the IMU's: the magnetometer repeats its last delivered reading
        idx = np.arange(t.size)
        source = np.maximum.accumulate(np.where(mask, -1, idx))
        out = np.array(x, dtype=float, copy=True)
        out[mask] = x[source[mask]]
    elif fault.kind == "delayed":
        # the IMU's stamps cannot move for the magnetometer alone: the reading stamped t is
        # the one of t - delay (the first one before the stream began)
        # (1 ns: a stamp exactly delay_s earlier is that sample, whatever the rounding)
        source = np.searchsorted(t, t[mask] - fault.delay_s + 1e-9, side="right") - 1
        out = np.array(x, dtype=float, copy=True)
        out[mask] = x[np.maximum(source, 0)]
    else:
        out = _value_fault(x, t, fault, cols, -scale, scale, rng)
    return replace(imu, **{triad: out})


def _detector_fault(
    det: DetectorData, fault: FaultSpec, limits: SensorLimits, rng: np.random.Generator
) -> DetectorData:
    if fault.kind in ROW_KINDS:
        new_t, keep = _row_fault(det.time, fault)
        return DetectorData(
            new_t[keep], det.signal[keep], {f: c[keep] for f, c in det.carriers.items()}
        )
    channels = [det.signal, *det.carriers.values()]
    # re and im of every channel as real columns: 2k, 2k + 1
    x = np.column_stack([part for c in channels for part in (c.real, c.imag)])
    chosen = _columns(fault.channel, len(channels))
    cols = np.array([2 * k + j for k in chosen for j in (0, 1)], dtype=np.intp)
    lsb = limits.detector_lsb
    fs = limits.detector_full_scale_v
    # the quantiser's extreme codes are -full_scale and full_scale - lsb (quantize_adc)
    out = _value_fault(x, det.time, fault, cols, -fs, fs - lsb, rng, grid=lsb)
    merged = [out[:, 2 * k] + 1j * out[:, 2 * k + 1] for k in range(len(channels))]
    return DetectorData(det.time, merged[0], dict(zip(det.carriers, merged[1:], strict=True)))


def _range_fault(
    rd: RangeData, fault: FaultSpec, limits: SensorLimits, rng: np.random.Generator
) -> RangeData:
    if fault.kind in ("slow", "delayed"):
        new_t, keep = _row_fault(rd.time, fault)
        return RangeData(new_t[keep], rd.ranges[keep])
    cols = _columns(fault.channel, rd.ranges.shape[1])
    if fault.kind in ("off", "intermittent"):
        out = np.array(rd.ranges, dtype=float, copy=True)
        out[np.ix_(np.flatnonzero(fault_mask(rd.time, fault)), cols)] = np.nan  # no return
        return RangeData(rd.time, out)
    if fault.kind == "saturated":
        lo, hi = -limits.range_max_m, limits.range_max_m
    else:
        lo, hi = limits.range_min_m, limits.range_max_m
    return RangeData(rd.time, _value_fault(rd.ranges, rd.time, fault, cols, lo, hi, rng))


def _inclinometer_fault(
    inc: InclinometerData, fault: FaultSpec, limits: SensorLimits, rng: np.random.Generator
) -> InclinometerData:
    if fault.kind in ROW_KINDS:
        new_t, keep = _row_fault(inc.time, fault)
        return InclinometerData(new_t[keep], inc.pitch[keep], inc.roll[keep])
    x = np.column_stack([inc.pitch, inc.roll])
    r = limits.inclinometer
    out = _value_fault(x, inc.time, fault, _columns(fault.channel, 2), -r, r, rng)
    return InclinometerData(inc.time, out[:, 0], out[:, 1])


def apply_faults(
    session: Session,
    faults: Sequence[FaultSpec],
    rng: np.random.Generator,
    *,
    limits: SensorLimits | None = None,
) -> Session:
    """Sensor faults on the streams of a simulated session (a new Session; truth unchanged).

    The faults act in order, each on the streams as the previous ones left them (its window
    on the stamps as they then are). Marker faults are physical: :func:`simulate` applies them
    through :func:`physical_markers`, and they are skipped here. The effect of each kind is in
    the module docstring and docs/simulator.md; the samples outside each fault's
    :func:`fault_mask` are left bit for bit as they were.

    Parameters
    ----------
    session : Session
    faults : sequence of FaultSpec
    rng : numpy Generator
        Source of the garbage values; the k-th fault draws from the k-th child of
        ``rng.spawn(len(faults))``. It should be independent of the generator that made the
        session (simulate seeds it with ``(seed, FAULT_SEED_KEY)``), so that the fault-free
        samples keep their values.
    limits : SensorLimits, optional
        The sensors' ranges (:func:`sensor_limits` of the scenario); default
        ``SensorLimits()``.

    Returns
    -------
    Session

    Raises
    ------
    ScenarioError
        A bad fault, or one whose stream (or channel) the session does not have.
    """
    validate_faults(faults)
    limits = limits or SensorLimits()
    children = rng.spawn(len(faults))
    for i, (fault, child) in enumerate(zip(faults, children, strict=True)):
        if fault.sensor == "marker":
            continue
        name = _label(fault, f"fault #{i}")
        if fault.sensor in ("accelerometer", "gyroscope", "magnetometer"):
            if fault.sensor == "magnetometer" and session.imu.mag_i is None:
                raise ScenarioError(f"{name}: the session has no magnetometer")
            session = replace(session, imu=_imu_fault(session.imu, fault, limits, child))
        elif fault.sensor == "detector":
            det = session.detector
            if det is None:
                raise ScenarioError(f"{name}: the session has no detector stream")
            if fault.channel > len(det.carriers):
                raise ScenarioError(
                    f"{name}: channel = {fault.channel}; the detector has the main carrier (0) "
                    f"and {len(det.carriers)} extra"
                )
            session = replace(session, detector=_detector_fault(det, fault, limits, child))
        elif fault.sensor == "range":
            rd = session.range
            if rd is None:
                raise ScenarioError(f"{name}: the session has no range stream")
            if fault.channel >= rd.ranges.shape[1]:
                raise ScenarioError(
                    f"{name}: channel = {fault.channel}; there are {rd.ranges.shape[1]} "
                    "range sensors"
                )
            session = replace(session, range=_range_fault(rd, fault, limits, child))
        else:
            inc = session.inclinometer
            if inc is None:
                raise ScenarioError(f"{name}: the session has no inclinometer stream")
            session = replace(session, inclinometer=_inclinometer_fault(inc, fault, limits, child))
    return session
