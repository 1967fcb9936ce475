"""Sensor error models of the simulator: IMU presets, magnetometer, range sensors, detector.

The IMU model follows the thesis' sensor error model (section 5.2.1, eq. 5):
``y_m = SF^-1 T^-1 y_true + b`` inverted by the calibration ``y_p = T SF (y_m - b)``, with T
unit lower-triangular (alpha_yx, alpha_zx, alpha_zy) and SF diagonal, plus white noise, a
first-order Gauss-Markov in-run bias, gyro g-sensitivity, quantisation and saturation.

Noise densities N are continuous-time (units/sqrt(Hz)); a sample at rate fs carries
``sigma = N sqrt(fs)`` (the Kalibr / IEEE 952 convention used by most navigation filters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sweepmap.conventions import DEG, STANDARD_GRAVITY
from sweepmap.physics import inclinometer as incl

FloatArray = NDArray[np.float64]

MG = 1e-3 * STANDARD_GRAVITY  # one milli-g [m/s^2]


@dataclass(frozen=True)
class TriadErrors:
    """Error specification of one sensor triad (1-sigma values, SI units).

    Attributes
    ----------
    noise_density : float -- white noise [unit/sqrt(Hz)].
    bias_initial : float -- turn-on bias [unit]; drawn per session around the unit's constant.
    bias_constant : float -- the unit's repeatable bias [unit]; drawn per device.
    bias_instability : float -- in-run bias, first-order Gauss-Markov sigma [unit].
    bias_correlation_s : float -- its correlation time [s].
    scale : float -- scale-factor error [-].
    misalignment : float -- non-orthogonality angles [rad].
    resolution : float -- quantisation step (LSB) [unit]; 0 = none.
    full_scale : float -- saturation [unit]; inf = none.
    g_sensitivity : float -- gyro bias per specific force [rad/s per m/s^2].
    """

    noise_density: float = 0.0
    bias_initial: float = 0.0
    bias_constant: float = 0.0
    bias_instability: float = 0.0
    bias_correlation_s: float = 100.0
    scale: float = 0.0
    misalignment: float = 0.0
    resolution: float = 0.0
    full_scale: float = math.inf
    g_sensitivity: float = 0.0


@dataclass(frozen=True)
class ImuSpec:
    """Accelerometer, gyroscope and magnetometer triads of one IMU model."""

    name: str
    accelerometer: TriadErrors
    gyroscope: TriadErrors
    magnetometer: TriadErrors
    hard_iron_ut: float = 0.0  # 1-sigma hard-iron offset per axis [uT]
    soft_iron: float = 0.0  # 1-sigma soft-iron scale/cross terms [-]


#: ADIS16405 datasheet (Analog Devices, Rev. B) typical values; the thesis quotes the
#: accelerometer's in its Table 1 of section 5.2.3. Factory-calibrated scale and alignment
#: residuals are taken from the thesis' own calibration results (section 5.2.2, Table I:
#: SF within 0.2 %, non-orthogonality up to 0.16 deg for the ACC, 0.66 deg for the MAG).
#: The datasheet's initial bias error (50 mg, 3 deg/s) is the device's constant bias here; its
#: turn-on-to-turn-on repeatability is not in the datasheet and is taken as a tenth of it.
ADIS16405 = ImuSpec(
    name="adis16405",
    accelerometer=TriadErrors(
        noise_density=0.5 * MG,
        bias_initial=50 * MG / 10,
        bias_constant=50 * MG,
        bias_instability=0.2 * MG,
        bias_correlation_s=100.0,
        scale=0.002,
        misalignment=0.1 * DEG,
        resolution=3.33 * MG,
        full_scale=18 * STANDARD_GRAVITY,
    ),
    gyroscope=TriadErrors(
        noise_density=0.05 * DEG,
        bias_initial=3.0 * DEG / 10,
        bias_constant=3.0 * DEG,
        bias_instability=0.007 * DEG,
        bias_correlation_s=100.0,
        scale=0.002,
        misalignment=0.05 * DEG,
        resolution=0.05 * DEG,
        full_scale=300 * DEG,
        g_sensitivity=0.05 * DEG / STANDARD_GRAVITY,
    ),
    magnetometer=TriadErrors(
        noise_density=0.125 / math.sqrt(50.0),
        bias_constant=0.0,
        scale=0.005,
        misalignment=0.5 * DEG,
        resolution=0.05,
        full_scale=250.0,
    ),
    hard_iron_ut=2.0,
    soft_iron=0.01,
)

#: A consumer MEMS IMU (MPU-9250 class datasheet values).
CONSUMER = ImuSpec(
    name="consumer",
    accelerometer=TriadErrors(
        noise_density=0.3 * MG,
        bias_initial=20 * MG,
        bias_constant=60 * MG,
        bias_instability=0.1 * MG * 10,
        scale=0.02,
        misalignment=0.5 * DEG,
        resolution=STANDARD_GRAVITY / 16384 * 8,
        full_scale=16 * STANDARD_GRAVITY,
    ),
    gyroscope=TriadErrors(
        noise_density=0.01 * DEG,
        bias_initial=1.0 * DEG,
        bias_constant=5.0 * DEG,
        bias_instability=0.02 * DEG,
        scale=0.03,
        misalignment=0.5 * DEG,
        resolution=DEG / 16.4,
        full_scale=2000 * DEG,
        g_sensitivity=0.1 * DEG / STANDARD_GRAVITY,
    ),
    magnetometer=TriadErrors(
        noise_density=0.6 / math.sqrt(50.0),
        scale=0.02,
        misalignment=1.0 * DEG,
        resolution=0.15,
        full_scale=4800.0,
    ),
    hard_iron_ut=20.0,
    soft_iron=0.03,
)

#: No errors at all: for identities (synthesis -> strapdown reproduces truth).
IDEAL = ImuSpec("ideal", TriadErrors(), TriadErrors(), TriadErrors())

IMU_PRESETS: dict[str, ImuSpec] = {s.name: s for s in (ADIS16405, CONSUMER, IDEAL)}


@dataclass(frozen=True)
class TriadTruth:
    """The drawn errors of one triad of one simulated device (what calibration estimates).

    ``y_m = inv(T @ SF) @ y_true + bias``, so ``T @ SF @ (y_m - bias) = y_true``
    (thesis section 5.2.1, eq. 5). T is unit lower-triangular with entries
    (alpha_yx, alpha_zx, alpha_zy); SF diagonal.
    """

    bias: FloatArray
    scale: FloatArray
    misalignment: FloatArray  # alpha_yx, alpha_zx, alpha_zy [rad]

    @property
    def t_matrix(self) -> FloatArray:
        a_yx, a_zx, a_zy = self.misalignment
        return np.array([[1.0, 0.0, 0.0], [a_yx, 1.0, 0.0], [a_zx, a_zy, 1.0]])

    @property
    def correction(self) -> FloatArray:
        """``T @ SF``, the matrix that maps de-biased measurements to the truth."""
        return self.t_matrix @ np.diag(self.scale)


def draw_triad(
    spec: TriadErrors, device_rng: np.random.Generator, session_rng: np.random.Generator
) -> TriadTruth:
    """Draw a device's constant errors and this session's turn-on bias."""
    bias = device_rng.normal(0, spec.bias_constant, 3) + session_rng.normal(0, spec.bias_initial, 3)
    scale = 1.0 + device_rng.normal(0, spec.scale, 3)
    mis = device_rng.normal(0, spec.misalignment, 3)
    return TriadTruth(bias, scale, mis)


def gauss_markov(
    rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float
) -> FloatArray:
    """(n, 3) first-order Gauss-Markov process, stationary, of sd ``sigma`` and time ``tau``."""
    if sigma <= 0:
        return np.zeros((n, 3))
    from scipy.signal import lfilter

    phi = math.exp(-dt / tau)
    w = rng.normal(0, sigma * math.sqrt(1 - phi**2), (n, 3))
    w[0] = rng.normal(0, sigma, 3)
    return np.asarray(lfilter([1.0], [1.0, -phi], w, axis=0))


def measure_triad(
    true_values: FloatArray,
    errors: TriadTruth,
    spec: TriadErrors,
    rate_hz: float,
    rng: np.random.Generator,
    extra_bias: FloatArray | None = None,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Apply a triad's errors to (N, 3) true values; returns measurements and a saturation
    mask (N,) of samples where any axis clipped."""
    n = len(true_values)
    distorted = np.linalg.solve(errors.correction, true_values.T).T
    y = distorted + errors.bias
    y = y + gauss_markov(rng, n, 1.0 / rate_hz, spec.bias_instability, spec.bias_correlation_s)
    if extra_bias is not None:
        y = y + extra_bias
    if spec.noise_density > 0:
        y = y + rng.normal(0, spec.noise_density * math.sqrt(rate_hz), y.shape)
    if spec.resolution > 0:
        y = np.round(y / spec.resolution) * spec.resolution
    saturated = np.any(np.abs(y) > spec.full_scale, axis=1)
    y = np.clip(y, -spec.full_scale, spec.full_scale)
    return y, saturated


@dataclass(frozen=True)
class MagnetometerTruth:
    """Hard iron (3,) [uT] and soft iron (3, 3) of the simulated magnetometer:
    ``m_meas = soft_iron @ m_true + hard_iron`` before the triad's own errors."""

    hard_iron: FloatArray
    soft_iron: FloatArray


def draw_magnetometer(spec: ImuSpec, device_rng: np.random.Generator) -> MagnetometerTruth:
    soft = np.eye(3) + device_rng.normal(0, spec.soft_iron, (3, 3))
    soft = 0.5 * (soft + soft.T)  # soft iron is a symmetric permeability tensor
    return MagnetometerTruth(device_rng.normal(0, spec.hard_iron_ut, 3), soft)


@dataclass(frozen=True)
class ClockSpec:
    """A stream's sample clock against the common time base.

    Attributes
    ----------
    rate_hz : float -- nominal rate.
    drift_ppm : float -- rate error of the sensor's oscillator.
    jitter_s : float -- 1-sigma jitter of each sample instant (recorded in the time column).
    offset_s : float -- constant latency between the sample instant and its time stamp.
    """

    rate_hz: float
    drift_ppm: float = 0.0
    jitter_s: float = 0.0
    offset_s: float = 0.0

    def sample_times(self, t0: float, t1: float, rng: np.random.Generator) -> FloatArray:
        """True sample instants in [t0, t1], strictly increasing."""
        period = (1.0 + self.drift_ppm * 1e-6) / self.rate_hz
        phase = rng.uniform(0, period)
        t = t0 + phase + np.arange(int((t1 - t0 - phase) / period)) * period
        if self.jitter_s > 0:
            jitter = np.clip(rng.normal(0, self.jitter_s, t.size), -0.4 * period, 0.4 * period)
            t = t + jitter
        return np.asarray(t[(t >= t0) & (t <= t1)], dtype=float)


def quantize_adc(
    values: FloatArray, full_scale: float, bits: int
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Clip to +-full_scale and quantise to ``bits`` over the full range; returns the values
    and the mask of saturated samples."""
    lsb = 2.0 * full_scale / 2**bits
    saturated = np.abs(values) >= full_scale
    clipped = np.clip(values, -full_scale, full_scale - lsb)
    return np.round(clipped / lsb) * lsb, saturated


# --- inclinometer (thesis section 5.2.3) --------------------------------------------------------
def inclinometer_readings(
    true_pitch: FloatArray,
    true_roll: FloatArray,
    rate_hz: float,
    rng: np.random.Generator,
    *,
    noise_deg: float,
    range_deg: float,
    resolution_deg: float,
    response_s: float,
    transfer: bool,
    cross_axis: bool,
    null_sd_deg: float,
) -> tuple[FloatArray, FloatArray]:
    """Raw inclinometer pitch and roll [rad] from the true body pitch and roll [rad].

    The chain: first-order response (10-90 % rise time ``response_s``), cross-axis deviation
    (eqs. 7-8), turn-on null offset, noise, the inverse transfer correction (eqs. 4-5), then
    clipping to the range and 12-bit quantisation.
    """
    from scipy.signal import lfilter

    tau = response_s / math.log(9.0)
    alpha = 1.0 - math.exp(-1.0 / (rate_hz * tau)) if tau > 0 else 1.0
    out = []
    d_pitch, d_roll = incl.cross_axis_deviation_deg(np.degrees(true_pitch), np.degrees(true_roll))
    for axis, angle, dev in ((0, true_pitch, d_pitch), (1, true_roll, d_roll)):
        deg = np.degrees(angle)
        zi = [(1 - alpha) * deg[0]] if len(deg) else None
        lagged = lfilter([alpha], [1.0, alpha - 1.0], deg, zi=zi)[0] if len(deg) else deg
        value = lagged + (dev if cross_axis else 0.0) + rng.normal(0, null_sd_deg)
        value = value + rng.normal(0, noise_deg, len(deg))
        if transfer:  # beyond twice the range the quadratic is meaningless: the output clips
            value = incl.inverse_transfer_deg(np.clip(value, -2 * range_deg, 2 * range_deg), axis)
        value = np.clip(value, -range_deg, range_deg)
        if resolution_deg > 0:
            value = np.round(value / resolution_deg) * resolution_deg
        out.append(np.radians(value))
    return out[0], out[1]
