"""The calibration as data: fitted sensor error models and noise figures, and applying them.

These containers are what ``sweepmap calibrate`` writes (:mod:`sweepmap.calibration.file`)
and what the processing applies to a session's raw IMU samples. The error model is the
thesis' (section 5.2.1, eq. 5): ``y = T SF (y_m - b)`` with T unit lower-triangular
(alpha_yx, alpha_zx, alpha_zy) and SF diagonal; the magnetometer adds a rotation into the
accelerometer frame.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from sweepmap import rotations
from sweepmap.types import ImuData

FloatArray = NDArray[np.float64]


def triad_matrix(scale: FloatArray, misalignment: FloatArray) -> FloatArray:
    """``T @ SF`` (3, 3) from the scale factors (3,) and (alpha_yx, alpha_zx, alpha_zy) [rad]."""
    a_yx, a_zx, a_zy = np.asarray(misalignment, float)
    t = np.array([[1.0, 0.0, 0.0], [a_yx, 1.0, 0.0], [a_zx, a_zy, 1.0]])
    return np.asarray(t @ np.diag(np.asarray(scale, float)))


@dataclass(frozen=True)
class TriadCalibration:
    """One calibrated triad.

    Attributes
    ----------
    bias : (3,) float -- raw units.
    scale : (3,) float -- SF, calibrated units per raw unit.
    misalignment : (3,) float, rad -- (alpha_yx, alpha_zx, alpha_zy).
    bias_sd, scale_sd, misalignment_sd : (3,) float -- standard uncertainties.
    units : str -- calibrated units ("m/s^2", "rad/s", "uT").
    static_intervals : int -- intervals the fit used.
    rmse_before, rmse_after : float -- fit residual RMSE before and after, in ``units``
        (degrees for the gyroscope's gravity-direction residual).
    method : str -- "lm", "thin-shell", "imu_tk", ...
    iterations : int
    reference : float -- the reference magnitude (g, |B|), or NaN.
    alignment : (4,) float -- scalar-first rotation applied after T SF (identity unless the
        triad is aligned to another, as the magnetometer to the accelerometer).
    """

    bias: FloatArray
    scale: FloatArray
    misalignment: FloatArray
    units: str
    bias_sd: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    scale_sd: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    misalignment_sd: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    static_intervals: int = 0
    rmse_before: float = float("nan")
    rmse_after: float = float("nan")
    method: str = ""
    iterations: int = 0
    reference: float = float("nan")
    alignment: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    @property
    def matrix(self) -> FloatArray:
        """(3, 3) ``R_align @ T @ SF``, mapping de-biased raw values to calibrated ones."""
        return np.asarray(
            rotations.as_matrix(self.alignment) @ triad_matrix(self.scale, self.misalignment)
        )

    def apply(self, raw: FloatArray) -> FloatArray:
        """(N, 3) calibrated values of (N, 3) raw ones."""
        return np.asarray((np.asarray(raw, float) - self.bias) @ self.matrix.T)


@dataclass(frozen=True)
class NoiseParameters:
    """Noise figures from the Allan deviation of a static recording (IEEE Std 952), per axis.

    Attributes
    ----------
    acc_noise_density : (3,) m/s^2/sqrt(Hz) -- velocity random walk.
    acc_bias_instability : (3,) m/s^2
    gyro_noise_density : (3,) rad/s/sqrt(Hz) -- angle random walk.
    gyro_bias_instability : (3,) rad/s
    mag_noise_density : (3,) uT/sqrt(Hz) or NaN
    duration_s : float -- of the static data used.
    acc_bias_drift_sd, gyro_bias_drift_sd : (3,) m/s^2, rad/s, or NaN -- sd of the in-run
        bias as a first-order Gauss-Markov process (:func:`sweepmap.calibration.noise.fit_drift`).
    acc_bias_drift_tau_s, gyro_bias_drift_tau_s : (3,) s, or NaN -- its correlation time; NaN
        when the record was too short to resolve it (then treated as constant over a session).
    """

    acc_noise_density: FloatArray
    acc_bias_instability: FloatArray
    gyro_noise_density: FloatArray
    gyro_bias_instability: FloatArray
    mag_noise_density: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    duration_s: float = float("nan")
    acc_bias_drift_sd: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    acc_bias_drift_tau_s: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_bias_drift_sd: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_bias_drift_tau_s: FloatArray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class InclinometerCorrection:
    """Inclinometer corrections (thesis section 5.2.3): per axis the transfer polynomial
    ``c2 x^2 + c1 x + c0`` (x in rad) and the cross-axis polynomial coefficients (10,) of
    ``1, p, r, p^2, p r, r^2, p^3, p^2 r, p r^2, r^3`` for the deviations, in rad."""

    pitch_transfer: FloatArray
    roll_transfer: FloatArray
    pitch_cross_axis: FloatArray
    roll_cross_axis: FloatArray
    rmse_before: float = float("nan")
    rmse_after: float = float("nan")


@dataclass(frozen=True)
class Calibration:
    """A sensor calibration: what ``sweepmap calibrate`` fits and ``process`` applies.

    Attributes
    ----------
    sensor : str -- identity of the IMU (model and serial, or a user label).
    created : datetime -- when it was fitted (UTC).
    source : str -- the session it was fitted from.
    raw_units : "si" or "counts" -- the units of the raw samples it applies to.
    accelerometer, gyroscope, magnetometer : TriadCalibration or None
    noise : NoiseParameters or None
    inclinometer : InclinometerCorrection or None
    """

    sensor: str
    created: dt.datetime
    source: str = ""
    raw_units: str = "si"
    accelerometer: TriadCalibration | None = None
    gyroscope: TriadCalibration | None = None
    magnetometer: TriadCalibration | None = None
    noise: NoiseParameters | None = None
    inclinometer: InclinometerCorrection | None = None


def apply_calibration(imu: ImuData, calibration: Calibration) -> ImuData:
    """The IMU samples with each calibrated triad's model applied (SI units out).

    Triads the calibration does not hold pass unchanged; a session whose raw units are counts
    needs at least the accelerometer and gyroscope calibrations (ValueError otherwise).
    """
    if calibration.raw_units == "counts" and (
        calibration.accelerometer is None or calibration.gyroscope is None
    ):
        raise ValueError("a calibration for raw counts must hold the accelerometer and gyroscope")
    acc = calibration.accelerometer.apply(imu.acc_i) if calibration.accelerometer else imu.acc_i
    gyro = calibration.gyroscope.apply(imu.gyro_i) if calibration.gyroscope else imu.gyro_i
    mag = imu.mag_i
    if mag is not None and calibration.magnetometer is not None:
        mag = calibration.magnetometer.apply(mag)
    return replace(imu, acc_i=acc, gyro_i=gyro, mag_i=mag)
