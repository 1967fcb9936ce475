"""Electronic inclinometer corrections and inclinometer-aided accelerometer levelling.

Thesis section 5.2.3 (Sipos, Rohac, Novacek 2012b): a dual-axis electrolytic inclinometer
(EZ-TILT-2000-008, +-8 deg, 14 Hz) measures pitch and roll independently of the
accelerometer's turn-on bias (ADIS16405: up to 50 mg, 1 sigma, i.e. ~2.9 deg of levelling
error), so at a static start it gives the accelerometer bias and hence a better levelling.

Corrections (fitted from a tilt-table recording, static positions with reference angles):

1. Transfer characteristic per axis, a 2nd-order polynomial (eqs. 4-5)::

       theta_cor = a2 theta_nc^2 + a1 theta_nc + a0

2. Cross-axis dependence, a 3rd-order two-variable polynomial (eqs. 7-8): the *deviation* of
   the transfer-corrected angles from the reference, measured by tilting one axis and watching
   the other::

       dtheta(theta, phi) = sum_{i+j<=3} c_ij theta^i phi^j

   ``cross_model="forward"`` (default) fits it as a function of the reference angles, the way
   the characteristic is measured (``theta_cor = theta + dtheta(theta, phi)``), and corrects by
   solving that equation for (theta, phi) with Newton's method (2 x 2, a few iterations);
   ``cross_model="inverse"`` fits it as a function of the transfer-corrected angles and
   subtracts it, ``theta = theta_cor - dtheta(theta_cor, phi_cor)`` (one evaluation, the
   literal reading of eqs. 7-8 "theta, phi are estimated angles"). The inverse of a cubic map
   is not a cubic, so with the thesis' large cubic terms (0.003 theta phi^2: 1.5 deg at 8, 8
   deg) the inverse model leaves ~0.05 deg where the forward one reaches the noise. The
   thesis' eqs. 7-8 list 8 and 9 of the 10 monomials; all 10 are fitted (``CROSS_TERMS``).

Units: the thesis' coefficients are for angles in degrees. Inside, angles are radians; a
coefficient of a monomial of total degree d converts as ``c_rad = c_deg * DEG**(1 - d)``
(DEG = pi/180), so that ``c_rad x_rad^d = DEG * c_deg x_deg^d`` (:func:`deg_to_rad_coefficients`).
Both stages are linear in their coefficients and are fitted by linear least squares
(``numpy.linalg.lstsq``), with standard uncertainties ``s^2 (A^T A)^-1``.

Accelerometer bias at start-up
------------------------------
At rest the specific force expected from the inclinometer's pitch and roll is
``f = R_nb^T (0, 0, g) = g (-sin(pitch), cos(pitch) sin(roll), cos(pitch) cos(roll))``
(:func:`sweepmap.calibration.alignment.specific_force_at_rest`); the bias is the measured mean
minus that. Observability: the two components *across* gravity (horizontal; near level the body
x and y) are observed to ``g * sd(angle)`` (0.02 deg -> 0.35 mg). The component *along*
gravity is observed only through ``|f| = g`` (normal gravity, known to ~1e-5 relative) and, at a
single attitude, cannot be told from a scale-factor error of the axes that carry gravity (the
estimate is their sum, which is what the levelling near that attitude needs). It does not move
the gravity direction at the start attitude, but left uncorrected it scales every other tilt by
``1 - b_v / g``: the ADIS16405's 50 mg is 5 %, 0.4 deg at 8 deg of tilt. Both are therefore
estimated by default (``include_vertical=True``); ``include_vertical=False`` keeps only the
components across gravity (for when a multi-position calibration already fixed the vertical
axis' bias and scale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sweepmap.calibration.alignment import level, specific_force_at_rest
from sweepmap.calibration.estimator import Estimator
from sweepmap.calibration.model import InclinometerCorrection
from sweepmap.conventions import DEG
from sweepmap.physics.inclinometer import (
    CROSS_TERMS,
    THESIS_CROSS_AXIS_DEG,
    THESIS_NOISE_DEG,
    THESIS_RANGE_DEG,
    THESIS_TRANSFER_DEG,
)

FloatArray = NDArray[np.float64]

#: Thesis Table 2 / section 5.2.3: repeatability < 0.02 deg, range +-8 deg.
THESIS_NOISE = THESIS_NOISE_DEG * DEG
THESIS_RANGE = THESIS_RANGE_DEG * DEG


def deg_to_rad_coefficients(coefficients_deg: ArrayLike, degrees: ArrayLike) -> FloatArray:
    """Convert polynomial coefficients fitted in degrees to radians: ``c * DEG**(1 - d)``.

    Parameters
    ----------
    coefficients_deg : (..., M) float -- for angles in degrees in and out.
    degrees : (M,) int -- total degree of each monomial.
    """
    d = np.asarray(degrees, dtype=float)
    return np.asarray(np.asarray(coefficients_deg, dtype=float) * DEG ** (1.0 - d))


def rad_to_deg_coefficients(coefficients_rad: ArrayLike, degrees: ArrayLike) -> FloatArray:
    """Inverse of :func:`deg_to_rad_coefficients`."""
    d = np.asarray(degrees, dtype=float)
    return np.asarray(np.asarray(coefficients_rad, dtype=float) / DEG ** (1.0 - d))


_TRANSFER_DEGREES = np.array([2, 1, 0])
_CROSS_DEGREES = np.array([i + j for i, j in CROSS_TERMS])


def cross_design(pitch: ArrayLike, roll: ArrayLike) -> FloatArray:
    """(K, 10) design matrix of :data:`CROSS_TERMS` for angles [rad]."""
    p = np.asarray(pitch, dtype=float).ravel()
    r = np.asarray(roll, dtype=float).ravel()
    return np.column_stack([p**i * r**j for i, j in CROSS_TERMS])


def cross_design_derivatives(pitch: ArrayLike, roll: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(K, 10) derivatives of :func:`cross_design` with respect to pitch and to roll."""
    p = np.asarray(pitch, dtype=float).ravel()
    r = np.asarray(roll, dtype=float).ravel()
    dp = np.column_stack([i * p ** max(i - 1, 0) * r**j if i else 0 * p for i, j in CROSS_TERMS])
    dr = np.column_stack([j * p**i * r ** max(j - 1, 0) if j else 0 * p for i, j in CROSS_TERMS])
    return dp, dr


def solve_cross_axis(
    pitch_cor: ArrayLike, roll_cor: ArrayLike, coefficients: ArrayLike, iterations: int = 8
) -> FloatArray:
    """Angles (K, 2) [rad] whose cross-axis deviation brings them to the corrected readings.

    Solves ``x + D(x) = y`` with ``D = cross_design(x) @ coefficients.T`` (``coefficients``
    (2, 10), rad-based) by Newton's method from ``x0 = y - D(y)``.
    """
    y = np.column_stack([np.ravel(pitch_cor), np.ravel(roll_cor)]).astype(float)
    c = np.asarray(coefficients, dtype=float)
    x = y - cross_design(y[:, 0], y[:, 1]) @ c.T
    for _ in range(iterations):
        f = x + cross_design(x[:, 0], x[:, 1]) @ c.T - y
        dp, dr = cross_design_derivatives(x[:, 0], x[:, 1])
        j00 = 1.0 + dp @ c[0]
        j01 = dr @ c[0]
        j10 = dp @ c[1]
        j11 = 1.0 + dr @ c[1]
        det = j00 * j11 - j01 * j10
        x = x - np.column_stack(
            [(j11 * f[:, 0] - j01 * f[:, 1]) / det, (-j10 * f[:, 0] + j00 * f[:, 1]) / det]
        )
    return np.asarray(x)


def thesis_transfer_correction(pitch_nc: ArrayLike, roll_nc: ArrayLike) -> FloatArray:
    """Thesis eqs. 4-5 applied to raw readings [rad] -> transfer-corrected angles (..., 2) [rad]."""
    c = deg_to_rad_coefficients(THESIS_TRANSFER_DEG, _TRANSFER_DEGREES)
    p, r = np.broadcast_arrays(np.asarray(pitch_nc, float), np.asarray(roll_nc, float))
    return np.stack([np.polyval(c[0], p), np.polyval(c[1], r)], axis=-1)


def thesis_inverse_transfer(pitch_cor: ArrayLike, roll_cor: ArrayLike) -> FloatArray:
    """Raw readings (..., 2) [rad] that eqs. 4-5 map to ``(pitch_cor, roll_cor)`` [rad].

    The root of ``a2 x^2 + a1 x + a0 - y = 0`` nearest the linear solution.
    """
    c = deg_to_rad_coefficients(THESIS_TRANSFER_DEG, _TRANSFER_DEGREES)
    out = []
    pair = np.broadcast_arrays(np.asarray(pitch_cor, float), np.asarray(roll_cor, float))
    for k, y in enumerate(pair):
        a2, a1, a0 = c[k]
        yy = np.asarray(y, dtype=float)
        disc = a1 * a1 - 4.0 * a2 * (a0 - yy)
        out.append((-a1 + np.sqrt(disc)) / (2.0 * a2))
    return np.stack(out, axis=-1)


def thesis_cross_axis_deviation(pitch: ArrayLike, roll: ArrayLike) -> FloatArray:
    """Thesis eqs. 7-8: cross-axis deviations (..., 2) [rad] at angles [rad]."""
    c = deg_to_rad_coefficients(THESIS_CROSS_AXIS_DEG, _CROSS_DEGREES)
    p = np.asarray(pitch, dtype=float)
    r = np.asarray(roll, dtype=float)
    terms = np.stack([p**i * r**j for i, j in CROSS_TERMS], axis=-1)
    return np.stack([terms @ c[0], terms @ c[1]], axis=-1)


def _lstsq(
    design: FloatArray, y: FloatArray, unit_variance: bool = False
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Coefficients, their standard uncertainties and the residuals of ``design @ c = y``
    (uncertainties for a unit residual variance with ``unit_variance``)."""
    # column scaling keeps radians^3 columns from wrecking the conditioning
    scale = np.linalg.norm(design, axis=0)
    scale[scale == 0] = 1.0
    a = design / scale
    c, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ c
    dof = max(len(y) - a.shape[1], 1)
    s2 = 1.0 if unit_variance else float(res @ res) / dof
    cov = np.linalg.pinv(a.T @ a) * s2
    return c / scale, np.sqrt(np.clip(np.diag(cov), 0.0, None)) / scale, res


def _as_pairs(x: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(x, dtype=float)
    if a.shape[-1] != 2 or a.ndim > 2:
        raise ValueError(f"{name} must be (K, 2) (pitch, roll) or (2,); got shape {a.shape}")
    return a


class InclinometerCalibrator(Estimator):
    """Transfer and cross-axis corrections of a dual-axis inclinometer (thesis 5.2.3).

    scikit-learn contract: parameters here, ``fit`` returns self, fitted attributes end in
    ``_``, ``transform`` applies.

    Parameters
    ----------
    transfer_order : int
        Degree of the per-axis transfer polynomial (thesis: 2, eqs. 4-5).
    cross_axis : bool
        Fit the 3rd-order two-variable cross-axis deviation (thesis eqs. 7-8).
    cross_model : "forward" or "inverse"
        The deviation as a function of the reference angles, inverted by Newton's method
        (default), or of the transfer-corrected angles, subtracted (see the module docstring).

    Attributes
    ----------
    transfer_coefficients_ : (2, transfer_order + 1) float
        Pitch and roll rows, highest power first (``np.polyval`` order, thesis' a2, a1, a0),
        for angles in rad.
    transfer_sd_ : same shape -- standard uncertainties, from the noise level of the final
        residuals (stage 1's own residuals hold the cross-axis deviations).
    cross_coefficients_ : (2, 10) float
        Deviation coefficients of :data:`CROSS_TERMS`, rad-based (zeros if not fitted); of the
        reference angles for ``cross_model="forward"``, of the transfer-corrected ones for
        "inverse".
    cross_sd_ : (2, 10) float
    coefficients_, coefficients_sd_ : dict
        ``{"transfer": ..., "cross_axis": ...}`` of the above.
    residuals_ : (K, 2) float, rad -- reference minus corrected, on the fit data.
    rmse_before_, rmse_after_ : (2,) float, rad -- of the raw and corrected readings against
        the reference, per axis (pitch, roll); ``rmse_transfer_`` after stage 1 only.
    n_positions_ : int
    """

    def __init__(
        self,
        transfer_order: int = 2,
        cross_axis: bool = True,
        cross_model: Literal["forward", "inverse"] = "forward",
    ) -> None:
        self.transfer_order = transfer_order
        self.cross_axis = cross_axis
        self.cross_model = cross_model

    def fit(
        self, measured_pitch_roll: ArrayLike, reference_pitch_roll: ArrayLike
    ) -> InclinometerCalibrator:
        """Fit from K static tilt-table positions.

        Parameters
        ----------
        measured_pitch_roll : (K, 2) float, rad
            Inclinometer readings (means over each static position; thesis: 100 samples).
        reference_pitch_roll : (K, 2) float, rad
            The platform's reference angles.

        Returns
        -------
        self
        """
        meas = _as_pairs(measured_pitch_roll, "measured_pitch_roll")
        ref = _as_pairs(reference_pitch_roll, "reference_pitch_roll")
        if meas.shape != ref.shape or meas.ndim != 2:
            raise ValueError(f"shapes differ: {meas.shape} and {ref.shape}")
        order = int(self.transfer_order)
        n_min = (order + 1) + (len(CROSS_TERMS) if self.cross_axis else 0)
        if len(meas) <= n_min:
            raise ValueError(f"{len(meas)} positions cannot fit {n_min} coefficients per axis")
        transfer = np.empty((2, order + 1))
        transfer_sd = np.empty((2, order + 1))
        stage1 = np.empty_like(meas)
        for k in range(2):
            design = np.vander(meas[:, k], order + 1)
            transfer[k], _, _ = _lstsq(design, ref[:, k])
            stage1[:, k] = np.polyval(transfer[k], meas[:, k])
        cross = np.zeros((2, len(CROSS_TERMS)))
        cross_sd = np.zeros((2, len(CROSS_TERMS)))
        if self.cross_model not in ("forward", "inverse"):
            raise ValueError(
                f"cross_model must be 'forward' or 'inverse'; got {self.cross_model!r}"
            )
        if self.cross_axis:
            at = ref if self.cross_model == "forward" else stage1
            design = cross_design(at[:, 0], at[:, 1])
            for k in range(2):
                cross[k], cross_sd[k], _ = _lstsq(design, stage1[:, k] - ref[:, k])
        self.transfer_coefficients_ = transfer
        self.cross_coefficients_ = cross
        corrected = self.transform(meas)
        self.residuals_ = ref - corrected
        # Stage 1's own residuals hold the cross-axis deviations that stage 2 fits, not noise:
        # its uncertainties use the noise level of the final residuals instead.
        dof = max(len(meas) - n_min, 1)
        s_final = np.sqrt(np.sum(self.residuals_**2, axis=0) / dof)
        for k in range(2):
            design = np.vander(meas[:, k], order + 1)
            _, sd_unit, _ = _lstsq(design, ref[:, k], unit_variance=True)
            transfer_sd[k] = sd_unit * s_final[k]
        self.transfer_sd_ = transfer_sd
        self.cross_sd_ = cross_sd
        self.coefficients_ = {"transfer": transfer, "cross_axis": cross}
        self.coefficients_sd_ = {"transfer": transfer_sd, "cross_axis": cross_sd}
        self.rmse_before_ = np.sqrt(np.mean((ref - meas) ** 2, axis=0))
        self.rmse_transfer_ = np.sqrt(np.mean((ref - stage1) ** 2, axis=0))
        self.rmse_after_ = np.sqrt(np.mean(self.residuals_**2, axis=0))
        self.n_positions_ = len(meas)
        return self

    @classmethod
    def from_thesis(cls) -> InclinometerCalibrator:
        """A calibrator holding the thesis' published coefficients (eqs. 4-5 and 7-8), with
        eqs. 7-8 read as deviations of the reference angles (``cross_model="forward"``)."""
        cal = cls(transfer_order=2, cross_axis=True, cross_model="forward")
        cal.transfer_coefficients_ = deg_to_rad_coefficients(THESIS_TRANSFER_DEG, _TRANSFER_DEGREES)
        cal.transfer_sd_ = np.full((2, 3), np.nan)
        cal.cross_coefficients_ = deg_to_rad_coefficients(THESIS_CROSS_AXIS_DEG, _CROSS_DEGREES)
        cal.cross_sd_ = np.full((2, len(CROSS_TERMS)), np.nan)
        cal.coefficients_ = {
            "transfer": cal.transfer_coefficients_,
            "cross_axis": cal.cross_coefficients_,
        }
        cal.coefficients_sd_ = {"transfer": cal.transfer_sd_, "cross_axis": cal.cross_sd_}
        return cal

    def transform(self, measured_pitch_roll: ArrayLike) -> FloatArray:
        """Corrected (pitch, roll) [rad], (K, 2) or (2,) like the input.

        ``stage1 = polyval(transfer, measured)`` per axis, then for ``cross_model="forward"``
        the solution x of ``x + cross_design(x) @ cross.T = stage1``
        (:func:`solve_cross_axis`), for "inverse" ``stage1 - cross_design(stage1) @ cross.T``.
        """
        meas = _as_pairs(measured_pitch_roll, "measured_pitch_roll")
        flat = meas.reshape(-1, 2)
        stage1 = np.column_stack(
            [np.polyval(self.transfer_coefficients_[k], flat[:, k]) for k in range(2)]
        )
        if self.cross_model == "forward":
            out = solve_cross_axis(stage1[:, 0], stage1[:, 1], self.cross_coefficients_)
        else:
            out = stage1 - cross_design(stage1[:, 0], stage1[:, 1]) @ self.cross_coefficients_.T
        return np.asarray(out.reshape(meas.shape))

    @property
    def rmse_before_deg(self) -> FloatArray:
        """(2,) RMSE of the raw readings [deg] (pitch, roll)."""
        return np.asarray(np.degrees(self.rmse_before_))

    @property
    def rmse_after_deg(self) -> FloatArray:
        """(2,) RMSE after the corrections [deg] (pitch, roll)."""
        return np.asarray(np.degrees(self.rmse_after_))

    def coefficients_deg(self) -> dict[str, FloatArray]:
        """The coefficients in the thesis' units (degrees in and out), for comparison with
        eqs. 4-5 and 7-8."""
        return {
            "transfer": rad_to_deg_coefficients(
                self.transfer_coefficients_, _transfer_degrees(self)
            ),
            "cross_axis": rad_to_deg_coefficients(self.cross_coefficients_, _CROSS_DEGREES),
        }

    @classmethod
    def from_correction(
        cls,
        correction: InclinometerCorrection,
        cross_model: Literal["forward", "inverse"] = "forward",
    ) -> InclinometerCalibrator:
        """A calibrator applying a stored :class:`~sweepmap.calibration.model.
        InclinometerCorrection` (whose cross-axis coefficients this class wrote; forward)."""
        cal = cls(transfer_order=2, cross_axis=True, cross_model=cross_model)
        cal.transfer_coefficients_ = np.vstack(
            [correction.pitch_transfer, correction.roll_transfer]
        )
        cal.transfer_sd_ = np.full((2, 3), np.nan)
        cal.cross_coefficients_ = np.vstack(
            [correction.pitch_cross_axis, correction.roll_cross_axis]
        )
        cal.cross_sd_ = np.full((2, len(CROSS_TERMS)), np.nan)
        cal.coefficients_ = {
            "transfer": cal.transfer_coefficients_,
            "cross_axis": cal.cross_coefficients_,
        }
        cal.coefficients_sd_ = {"transfer": cal.transfer_sd_, "cross_axis": cal.cross_sd_}
        return cal

    def to_correction(self) -> InclinometerCorrection:
        """The fit as a :class:`sweepmap.calibration.model.InclinometerCorrection` (rad); its
        ``rmse_before`` / ``rmse_after`` are the RMS over both axes [rad]."""
        if self.transfer_coefficients_.shape[1] != 3:
            raise ValueError("the calibration file holds 2nd-order transfer polynomials only")
        before = getattr(self, "rmse_before_", np.full(2, np.nan))
        after = getattr(self, "rmse_after_", np.full(2, np.nan))
        return InclinometerCorrection(
            pitch_transfer=self.transfer_coefficients_[0].copy(),
            roll_transfer=self.transfer_coefficients_[1].copy(),
            pitch_cross_axis=self.cross_coefficients_[0].copy(),
            roll_cross_axis=self.cross_coefficients_[1].copy(),
            rmse_before=float(np.sqrt(np.mean(np.square(before)))),
            rmse_after=float(np.sqrt(np.mean(np.square(after)))),
        )


def _transfer_degrees(cal: InclinometerCalibrator) -> FloatArray:
    n = cal.transfer_coefficients_.shape[1]
    return np.arange(n - 1, -1, -1, dtype=float)


@dataclass(frozen=True)
class AccelerometerBias:
    """Result of :func:`accelerometer_bias_from_inclinometer`.

    Attributes
    ----------
    bias : (3,) float, m/s^2 -- estimated accelerometer bias, body axes.
    expected : (3,) float, m/s^2 -- specific force expected from the inclinometer angles.
    sd : (3,) float, m/s^2 -- standard uncertainty of ``bias`` (0 for an unestimated axis).
    vertical_included : bool -- whether the component along gravity was estimated.
    """

    bias: FloatArray
    expected: FloatArray
    sd: FloatArray
    vertical_included: bool


def accelerometer_bias_from_inclinometer(
    acc_mean: ArrayLike,
    pitch: float,
    roll: float,
    gravity: float,
    *,
    include_vertical: bool = True,
    acc_sd: float = 0.0,
    angle_sd: float = 0.0,
) -> AccelerometerBias:
    """Accelerometer bias at a static start from the (corrected) inclinometer angles.

    Parameters
    ----------
    acc_mean : (3,) float, m/s^2
        Accelerometer mean over the static start, body axes (scale-calibrated if available;
        a raw SI accelerometer is fine).
    pitch, roll : float, rad
        Corrected inclinometer mean over the same interval (:class:`InclinometerCalibrator`),
        in the body's pitch/roll convention.
    gravity : float, m/s^2
        Normal gravity at the site (:func:`sweepmap.physics.earth.normal_gravity`).
    include_vertical : bool
        Also estimate the component along gravity (observable only through ``|f| = g``;
        see the module docstring). False: only the two components across gravity.
    acc_sd : float, m/s^2 -- standard deviation of each component of ``acc_mean``.
    angle_sd : float, rad -- standard deviation of the inclinometer angles.

    Returns
    -------
    AccelerometerBias
        ``bias = P (acc_mean - f_expected)``, P the projector across gravity (identity with
        ``include_vertical``); ``sd ~ sqrt(acc_sd^2 + (g angle_sd)^2)`` across gravity.
    """
    f = np.asarray(acc_mean, dtype=float)
    expected = specific_force_at_rest(pitch, roll, gravity)
    d = f - expected
    u = expected / np.linalg.norm(expected)
    across = np.eye(3) - np.outer(u, u)
    if include_vertical:
        bias = d
        var = across * (acc_sd**2 + (gravity * angle_sd) ** 2) + np.outer(u, u) * acc_sd**2
    else:
        bias = across @ d
        var = across * (acc_sd**2 + (gravity * angle_sd) ** 2)
    return AccelerometerBias(
        bias=bias,
        expected=expected,
        sd=np.sqrt(np.clip(np.diag(var), 0.0, None)),
        vertical_included=include_vertical,
    )


def level_with_bias(acc_mean: ArrayLike, bias: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Levelling (:func:`sweepmap.calibration.alignment.level`) of the bias-corrected
    accelerometer, ``acc_mean - bias``; (3,) or (N, 3) in, pitch and roll [rad] out."""
    return level(np.asarray(acc_mean, dtype=float) - np.asarray(bias, dtype=float))


def levelling_error_from_bias(bias_horizontal: float, gravity: float) -> float:
    """Tilt error [rad] a horizontal accelerometer bias [m/s^2] causes: ``atan(b / g)``
    (50 mg -> 2.9 deg, thesis section 5.2.3)."""
    return math.atan2(bias_horizontal, gravity)
