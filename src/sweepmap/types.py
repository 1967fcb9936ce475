"""Named, time-stamped data containers shared by the reader, the simulator and the stages.

Every container is a frozen dataclass of numpy arrays; shapes and units are given in each
docstring. The simulator produces exactly these types, and the session reader reads the real
instrument's logs into them. This module imports nothing from the package.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class ImuData:
    """Inertial samples in IMU axes.

    Attributes
    ----------
    time : (N,) float, s
    acc_i : (N, 3) float, m/s^2 -- specific force.
    gyro_i : (N, 3) float, rad/s -- angular rate.
    mag_i : (N, 3) float, uT, or None.
    temperature : (N,) float, degC, or None.
    """

    time: FloatArray
    acc_i: FloatArray
    gyro_i: FloatArray
    mag_i: FloatArray | None = None
    temperature: FloatArray | None = None


@dataclass(frozen=True)
class DetectorData:
    """Detector output after phase-sensitive detection.

    Attributes
    ----------
    time : (N,) float, s
    signal : (N,) complex, V -- ``re + i im`` at the head's main frequency.
    carriers : dict of carrier frequency [Hz] -> (N,) complex, V -- multi-carrier channels
        (``re_<hz>``, ``im_<hz>``); empty for a single-frequency detector.
    """

    time: FloatArray
    signal: ComplexArray
    carriers: dict[float, ComplexArray] = field(default_factory=dict)


@dataclass(frozen=True)
class RangeData:
    """Ground-distance sensor readings.

    Attributes
    ----------
    time : (N,) float, s
    ranges : (N, K) float, m -- along each sensor's direction; NaN where there was no return.
    """

    time: FloatArray
    ranges: FloatArray


@dataclass(frozen=True)
class InclinometerData:
    """Dual-axis inclinometer: time (N,) s, pitch (N,) rad, roll (N,) rad."""

    time: FloatArray
    pitch: FloatArray
    roll: FloatArray


@dataclass(frozen=True)
class SiteConfig:
    """Geo-reference of the site frame origin.

    Attributes
    ----------
    latitude, longitude : float, rad (WGS 84)
    altitude_m : float, m (ellipsoidal)
    date : datetime.date or None -- for the geomagnetic field model.
    azimuth : float, rad -- azimuth of +northing from true north, clockwise.
    """

    latitude: float
    longitude: float
    altitude_m: float = 0.0
    date: _dt.date | None = None
    azimuth: float = 0.0


@dataclass(frozen=True)
class HeadConfig:
    """Search head (session.toml ``[head]``); defaults are the ATMID's (thesis section 4.1).

    Attributes
    ----------
    kind : "double-d"
    diameter_m : float, m -- diameter of each D (semicircle radius = diameter / 2).
    tx_turns, rx_turns : int
    frequency_hz : float, Hz
    tx_current_a : float, A (amplitude)
    gain : float -- V of detector output per V of RX EMF.
    phase : float, rad -- phase offset of the phase-sensitive detector.
    tx_side, rx_side : str -- body half-plane holding each D ("+y", "-y", ...).
    chord_axis : str -- body axis the flat sides are parallel to ("x").
    overlap_m : float or None, m -- overlap of the two D's; None = computed for the null.
    """

    kind: str = "double-d"
    diameter_m: float = 0.28
    tx_turns: int = 17
    rx_turns: int = 190
    frequency_hz: float = 8170.0
    tx_current_a: float = 0.5
    gain: float = 1.093e4
    phase: float = 0.0
    tx_side: str = "+y"
    rx_side: str = "-y"
    chord_axis: str = "x"
    overlap_m: float | None = None


@dataclass(frozen=True)
class ImuConfig:
    """IMU mounting (session.toml ``[imu]``).

    Attributes
    ----------
    units : "si" or "counts"
    lever_arm_b : (3,) float, m -- IMU origin from the coil centre, body axes.
    quat_bi : (4,) float -- scalar-first rotation from IMU axes to body axes.
    """

    units: Literal["si", "counts"] = "si"
    lever_arm_b: FloatArray = field(default_factory=lambda: np.zeros(3))
    quat_bi: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))


@dataclass(frozen=True)
class RangeSensorConfig:
    """Ground-distance sensor: position_b (3,) m and unit direction_b (3,), body axes."""

    position_b: FloatArray
    direction_b: FloatArray


@dataclass(frozen=True)
class MarkerSpec:
    """A complex magnetic marker (markers.toml ``[[marker]]``; thesis section 5.1.3).

    Attributes
    ----------
    id : str
    code : str -- discs in the direction of ``axis``, the first at the tail ("FeAlFeAl").
    disc_diameter_m, pitch_m : float, m
    easting, northing : float, m -- centre of the row.
    depth_m : float, m -- 0 = disc tops at ground level.
    axis : float, rad -- direction of the row, counter-clockwise from +easting.
    """

    id: str
    code: str
    pitch_m: float
    easting: float
    northing: float
    disc_diameter_m: float = 0.0094
    depth_m: float = 0.0
    axis: float = 0.0

    @property
    def discs(self) -> tuple[str, ...]:
        """The disc materials in order, e.g. ``("Fe", "Al", "Fe", "Al")``."""
        code, out = self.code, []
        while code:
            if code[:2] not in ("Fe", "Al"):
                raise ValueError(f"marker {self.id!r}: code {self.code!r} is not made of Fe/Al")
            out.append(code[:2])
            code = code[2:]
        return tuple(out)

    def disc_positions_n(self) -> FloatArray:
        """(K, 3) site positions of the disc centres [m], tail first."""
        k = len(self.discs)
        offsets = (np.arange(k) - (k - 1) / 2.0) * self.pitch_m
        u = np.array([np.cos(self.axis), np.sin(self.axis)])
        pos = np.empty((k, 3))
        pos[:, 0] = self.easting + offsets * u[0]
        pos[:, 1] = self.northing + offsets * u[1]
        pos[:, 2] = -self.depth_m - DISC_THICKNESS_M / 2.0
        return pos


#: Thickness of a marker disc (a nail head) [m]; the thesis gives only the diameter.
DISC_THICKNESS_M = 0.0015


@dataclass(frozen=True)
class SessionConfig:
    """Contents of session.toml, in SI units and radians."""

    kind: str
    head: HeadConfig
    imu: ImuConfig
    range_sensors: tuple[RangeSensorConfig, ...] = ()
    site: SiteConfig | None = None
    calibration_file: str | None = None
    format: str = "sweepmap-session/1"


@dataclass(frozen=True)
class TruthTrajectory:
    """Coil-centre truth: time (N,) s, position_n (N, 3) m, quat_nb (N, 4) scalar-first."""

    time: FloatArray
    position_n: FloatArray
    quat_nb: FloatArray


@dataclass(frozen=True)
class TruthTarget:
    """A buried object of a simulated session (truth/targets.toml ``[[target]]``).

    Attributes
    ----------
    id, kind, material : str
    diameter_m : float, m -- equivalent sphere.
    easting, northing : float, m
    depth_m : float, m -- of the centre below upward = 0.
    threat : bool
    """

    id: str
    kind: str
    material: str
    diameter_m: float
    easting: float
    northing: float
    depth_m: float
    threat: bool


@dataclass(frozen=True)
class MarkerPasses:
    """Truth marker passes: time (N,) s, marker_id (N,) str, speed (N,) m/s, height (N,) m,
    lateral_offset (N,) m."""

    time: FloatArray
    marker_id: NDArray[np.str_]
    speed: FloatArray
    height: FloatArray
    lateral_offset: FloatArray


@dataclass(frozen=True)
class Truth:
    """What a simulated session knows that a real one does not (``truth/``)."""

    trajectory: TruthTrajectory
    targets: tuple[TruthTarget, ...] = ()
    marker_passes: MarkerPasses | None = None
    #: The simulated sensors' drawn errors (truth/sensor_errors.toml), name -> array, e.g.
    #: ``accelerometer_bias`` (3,) m/s^2, ``gyroscope_misalignment`` (3,) rad; see
    #: docs/session-format.md.
    sensor_errors: dict[str, FloatArray] = field(default_factory=dict)


@dataclass(frozen=True)
class MarkerFixes:
    """Marker fixes from the detector signal: the markers stage's output, the navigation's
    absolute aiding (thesis section 5.1.3; docs/outputs.md ``marker_fixes.csv``).

    One row per detected, identified marker pass. The fix says: at ``time`` the coil centre
    was at ``position_n`` -- precise along the marker axis, coarse across it.

    Attributes
    ----------
    time : (N,) float, s
        When the coil centre passed the marker centre (session time base).
    marker_id : (N,) str
        The identified marker (markers.toml id).
    position_n : (N, 2) float, m
        Easting and northing of the coil centre at ``time``.
    axis : (N,) float, rad
        The marker's axis, counter-clockwise from +easting; "along" is this direction,
        "across" is 90 degrees to its left.
    speed : (N,) float, m/s
        Signed along-axis speed of the coil centre at the transit.
    lateral_offset : (N,) float, m
        Fitted across-axis offset of the coil centre from the marker centre.
    height : (N,) float, m
        Fitted (or range-measured) coil-centre height above the marker; NaN when unknown.
    sd_time, sd_along, sd_across, sd_speed : (N,) float, s, m, m, m/s
        1-sigma uncertainties; ``sd_along`` is that of the position at ``time`` and already
        holds the transit time's uncertainty (``sd_time`` is for information).
    score : (N,) float
        Match score of the identification, 0-1.
    correlation : (N,) float or None
        Correlation coefficient of the along and across errors (None: uncorrelated). A yawed
        double-D head locates a marker precisely along its own sweep direction, not along
        the marker axis, so the two errors of a fix are correlated; the 2 x 2 covariance in
        (along, across) is ``[[sa^2, c sa sc], [c sa sc, sc^2]]``.
    sd_height : (N,) float, m, or None
        1-sigma of ``height`` (None: not given; the navigation then assumes its own).
    """

    time: FloatArray
    marker_id: NDArray[np.str_]
    position_n: FloatArray
    axis: FloatArray
    speed: FloatArray
    lateral_offset: FloatArray
    height: FloatArray
    sd_time: FloatArray
    sd_along: FloatArray
    sd_across: FloatArray
    sd_speed: FloatArray
    score: FloatArray
    correlation: FloatArray | None = None
    sd_height: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.time)

    def select(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> MarkerFixes:
        """The fixes of ``rows`` (a boolean mask or indices)."""
        fields = {
            name: (value[rows] if value is not None else None)
            for name, value in self.__dict__.items()
        }
        return MarkerFixes(**fields)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Finding:
    """One problem found in the input: where it is and what it is.

    ``row`` is the 0-based data row (header excluded), or None for a whole file or column.
    """

    severity: Literal["error", "warning"]
    file: str
    message: str
    column: str | None = None
    row: int | None = None

    def __str__(self) -> str:
        where = self.file
        if self.column is not None:
            where += f", column {self.column!r}"
        if self.row is not None:
            where += f", row {self.row}"
        return f"{self.severity}: {where}: {self.message}"


@dataclass(frozen=True)
class Session:
    """A whole session: configuration, streams, markers, reference passes and truth."""

    path: Path | None
    config: SessionConfig
    imu: ImuData
    detector: DetectorData | None
    range: RangeData | None = None
    inclinometer: InclinometerData | None = None
    markers: tuple[MarkerSpec, ...] = ()
    references: dict[str, Session] = field(default_factory=dict)
    truth: Truth | None = None
    findings: tuple[Finding, ...] = ()


# --- navigation stage (sweepmap.navigation) -------------------------------------------------
@dataclass(frozen=True)
class NavTrajectory:
    """A navigated trajectory of the coil centre (filtered or smoothed).

    Attributes
    ----------
    time : (N,) float, s -- the IMU sample times.
    position_n : (N, 3) float, m -- coil centre, site frame (easting, northing, upward).
    velocity_n : (N, 3) float, m/s -- coil centre.
    quat_nb : (N, 4) float -- attitude, scalar-first, ``w >= 0``.
    position_sd_n : (N, 3) float, m -- 1-sigma of position_n.
    velocity_sd_n : (N, 3) float, m/s -- 1-sigma of the IMU point's velocity.
    attitude_sd_n : (N, 3) float, rad -- 1-sigma of the site-frame attitude error (tilt about
        east and north, heading about up).
    acc_bias_b, gyro_bias_b : (N, 3) float, m/s^2, rad/s -- estimated residual biases, body
        axes (subtracted from the calibrated samples).
    acc_bias_sd_b, gyro_bias_sd_b : (N, 3) float -- their 1-sigma.
    ground_offset : (N,) float, m -- estimated local ground height under the head.
    """

    time: FloatArray
    position_n: FloatArray
    velocity_n: FloatArray
    quat_nb: FloatArray
    position_sd_n: FloatArray
    velocity_sd_n: FloatArray
    attitude_sd_n: FloatArray
    acc_bias_b: FloatArray
    gyro_bias_b: FloatArray
    acc_bias_sd_b: FloatArray
    gyro_bias_sd_b: FloatArray
    ground_offset: FloatArray


@dataclass(frozen=True)
class NavTelemetry:
    """Per-measurement telemetry of the navigation filter (one row per scalar measurement).

    Attributes
    ----------
    time : (M,) float, s -- the epoch the row was fused at.
    source : (M,) str -- aiding source (``sweepmap.navigation.config.SOURCES``).
    innovation : (M,) float -- measurement minus prediction (unit of the source), NaN if unused.
    innovation_variance : (M,) float -- its predicted variance S.
    test_ratio : (M,) float -- ``innovation^2 / (gate^2 S)``; > 1 is rejected.
    status : (M,) int -- -1 not used (control), 0 rejected, 1 fused, 2 fused after a reset.
    """

    time: FloatArray
    source: NDArray[np.str_]
    innovation: FloatArray
    innovation_variance: FloatArray
    test_ratio: FloatArray
    status: NDArray[np.int64]

    @property
    def fused(self) -> NDArray[np.bool_]:
        """(M,) bool, fused (with or without a reset)."""
        return np.asarray(self.status >= 1)


@dataclass(frozen=True)
class NavSourceStatus:
    """Summary of one aiding source (the last attempted measurement and counts).

    Attributes
    ----------
    source : str
    innovation, innovation_variance, test_ratio : float -- of the last attempted row.
    fused : bool -- whether the last attempted row was fused.
    time_last_fused : float, s -- NaN if never.
    n_fused, n_rejected, n_resets : int
    nis_mean : float -- mean of ``innovation^2 / S`` over the fused rows (1 when consistent).
    """

    source: str
    innovation: float
    innovation_variance: float
    test_ratio: float
    fused: bool
    time_last_fused: float
    n_fused: int
    n_rejected: int
    n_resets: int
    nis_mean: float


@dataclass(frozen=True)
class NavReset:
    """A reset of the states of a source that stayed rejected past its timeout.

    Attributes
    ----------
    time : float, s
    source : str
    state_change : (16,) float -- the error-state correction the reset applied (position m,
        velocity m/s, attitude rad, acc bias m/s^2, gyro bias rad/s, ground offset m).
    """

    time: float
    source: str
    state_change: FloatArray


@dataclass(frozen=True)
class NavigationResult:
    """Output of :func:`sweepmap.navigation.navigate`.

    Attributes
    ----------
    filtered : NavTrajectory -- the causal filter (what a live run sees).
    smoothed : NavTrajectory or None -- the Rauch-Tung-Striebel smoother (post-processing).
    telemetry : NavTelemetry -- every measurement row.
    sources : tuple of NavSourceStatus -- one per source that had rows.
    resets : tuple of NavReset
    static : (N,) bool -- the detected static samples (of the IMU samples integrated).
    turns : (K,) float, s -- the detected sweep reversals.
    imu_rejected : tuple of (t_start, t_end, reason) -- runs of IMU samples the navigation
        left out (clipped, stuck or garbage; :mod:`sweepmap.navigation.screen`): the
        trajectory has a gap there.
    imu_repaired : tuple of (t_start, t_end, reason) -- runs of clipped IMU samples the
        navigation reconstructed and integrated, with their error as process noise.
    heading_referenced : bool -- the compass gave the initial heading (at the start or
        deferred); False: it came from ``NavigationConfig.initial_heading`` or is unknown.
    """

    filtered: NavTrajectory
    smoothed: NavTrajectory | None
    telemetry: NavTelemetry
    sources: tuple[NavSourceStatus, ...]
    resets: tuple[NavReset, ...]
    static: NDArray[np.bool_]
    turns: FloatArray
    imu_rejected: tuple[tuple[float, float, str], ...] = ()
    imu_repaired: tuple[tuple[float, float, str], ...] = ()
    heading_referenced: bool = True

    @property
    def best(self) -> NavTrajectory:
        """The smoothed trajectory when available, else the filtered one."""
        return self.smoothed if self.smoothed is not None else self.filtered


# --- imaging stage (sweepmap.imaging) -------------------------------------------------------
#: PositionedSamples.flag bits: why a sample has no trustworthy position (0 = positioned).
FLAG_OUTSIDE_NAVIGATION = 1  # before the first or after the last navigation epoch
FLAG_NAVIGATION_GAP = 2  # inside a gap of the trajectory (no epoch within max_gap_s)
FLAG_NO_HEIGHT = 4  # height above ground unknown
FLAG_SATURATED = 8  # detector at its ADC full scale
FLAG_NOT_FINITE = 16  # the detector reading is NaN or inf
FLAG_POSITION_UNCERTAIN = 32  # horizontal position 1-sigma above the imaging stage's limit


@dataclass(frozen=True)
class PositionedSamples:
    """Detector samples with the coil-centre pose at their times (the imaging stage's input).

    Every detector sample of the session appears once, in time order; a sample whose pose
    cannot be trusted keeps its row and says why in ``flag`` (none is dropped).

    Attributes
    ----------
    time : (N,) float, s -- detector time stamps as read.
    signal : (N,) complex, V -- detector output ``re + i im`` (ground-balanced when
        ``ground_balanced``).
    position_n : (N, 3) float, m -- coil centre (easting, northing, upward) at
        ``time + time_offset`` on the navigation's clock.
    quat_nb : (N, 4) float -- attitude, scalar-first.
    position_sd_n : (N, 3) float, m -- 1-sigma of ``position_n``.
    height : (N,) float, m -- coil centre above the ground under it (NaN when unknown).
    flag : (N,) int -- 0 positioned, else an OR of the ``FLAG_*`` bits of this module.
    time_offset : float, s -- added to the detector stamps to put them on the navigation clock.
    time_offset_sd : float, s -- its 1-sigma (0 when given, not estimated).
    ground_balanced : bool
    carriers : dict of carrier frequency [Hz] -> (N,) complex, V -- the extra carriers of a
        multi-tone detector (``DetectorData.carriers``), ground-balanced with ``signal``;
        empty for a single-frequency detector.
    """

    time: FloatArray
    signal: ComplexArray
    position_n: FloatArray
    quat_nb: FloatArray
    position_sd_n: FloatArray
    height: FloatArray
    flag: NDArray[np.int64]
    time_offset: float = 0.0
    time_offset_sd: float = 0.0
    ground_balanced: bool = False
    carriers: dict[float, ComplexArray] = field(default_factory=dict)

    @property
    def positioned(self) -> NDArray[np.bool_]:
        """(N,) bool: samples whose pose is usable (``flag == 0``)."""
        return np.asarray(self.flag == 0)

    def select(self, rows: NDArray[np.bool_] | NDArray[np.int64]) -> PositionedSamples:
        """The same container restricted to ``rows`` (mask or indices)."""
        return PositionedSamples(
            self.time[rows],
            self.signal[rows],
            self.position_n[rows],
            self.quat_nb[rows],
            self.position_sd_n[rows],
            self.height[rows],
            self.flag[rows],
            self.time_offset,
            self.time_offset_sd,
            self.ground_balanced,
            {f: c[rows] for f, c in self.carriers.items()},
        )

    def carrier(self, frequency_hz: float) -> PositionedSamples:
        """The same samples with ``signal`` the extra carrier ``frequency_hz`` (no carriers)."""
        try:
            signal = self.carriers[float(frequency_hz)]
        except KeyError:
            raise KeyError(
                f"no carrier at {frequency_hz} Hz; have {sorted(self.carriers)}"
            ) from None
        return dataclasses.replace(self, signal=signal, carriers={})


# --- targets stage (sweepmap.targets) -------------------------------------------------------
@dataclass(frozen=True)
class Targets:
    """Characterised targets: the dig list before it is written (docs/outputs.md
    ``targets.csv``), in rank order (rank 1 first).

    Attributes
    ----------
    target_id : (N,) str
    position_n : (N, 3) float, m -- estimated centre (easting, northing, upward = -depth).
    position_sd_n : (N, 3) float, m -- 1-sigma.
    polarizability : (N,) complex, m^3 -- isotropic dipole moment ``M`` (``m = M H``).
    polarizability_sd : (N,) float, m^3 -- 1-sigma of ``|M|``.
    principal : (N, 3) complex, m^3 -- principal moments of the tensor fit, largest first
        (NaN where the data did not allow a tensor fit).
    snr : (N,) float -- peak amplitude over the noise.
    material : (N,) str -- ferrous, non-ferrous or unknown.
    diameter : (N,) float, m -- equivalent-sphere diameter.
    p_threat : (N,) float -- calibrated probability of a threat.
    category : (N,) str -- dig, cannot-decide, likely-clutter or cannot-analyse.
    label : (N,) str -- the closest library item (``""`` when none).
    fit_rmse : (N,) float, V -- residual RMS of the inversion.
    area_m2 : (N,) float, m^2 -- NaN for an object; for a row that is an area the data
        cannot analyse (category "cannot-analyse", :mod:`sweepmap.imaging.quality`), its
        area; such a row's position is the area's centroid, its depth NaN.
    """

    target_id: NDArray[np.str_]
    position_n: FloatArray
    position_sd_n: FloatArray
    polarizability: ComplexArray
    polarizability_sd: FloatArray
    principal: ComplexArray
    snr: FloatArray
    material: NDArray[np.str_]
    diameter: FloatArray
    p_threat: FloatArray
    category: NDArray[np.str_]
    label: NDArray[np.str_]
    fit_rmse: FloatArray
    area_m2: FloatArray

    def __len__(self) -> int:
        return len(self.target_id)

    @property
    def is_area(self) -> NDArray[np.bool_]:
        """(N,) bool -- the rows that are cannot-analyse areas, not objects."""
        return np.asarray(np.isfinite(self.area_m2), dtype=np.bool_)
