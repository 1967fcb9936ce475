"""Magnetometer calibration: hard and soft iron, alignment to the accelerometer, disturbances.

Thesis section 5.2.2 (the electronic compass of the ADIS16405): the magnetometer's sensor
error model ``y = T SF (y_m - b)`` (eq. 5, nine parameters: three offsets = hard iron, three
scale factors and three non-orthogonality angles = soft iron and the triad's own errors) is
fitted by the scalar-field (Thin-Shell) principle, ``|y| = |B|`` at every static position (eq.
6), with ``|B|`` from IGRF at the site and date (the thesis used IGRF 11, 0.48125 G; here
:func:`sweepmap.physics.earth.geomagnetic_field_n`). The fit is
:class:`sweepmap.calibration.scalar.ScalarFieldCalibrator`.

Alignment to the accelerometer
------------------------------
A scalar fit determines the calibrated frame only up to a rotation: ``|Q y| = |y|``. The
lower-triangular T fixes the calibrated x axis to the sensor's x and y to its x-y plane, but
the *true* inverse of hard/soft iron and triad errors, ``K = (S^-1 T SF)``, is a general
matrix; its QL decomposition ``K = Q L`` shows that the fit returns ``L`` and leaves the small
rotation ``Q`` (of the order of the antisymmetric part of the errors, a few tenths of a degree
for the ADIS16405) between the calibrated magnetometer and the calibrated accelerometer, which
is a heading error one-for-one. It is estimated from the constancy of the dip angle: at rest the
angle between the specific force (up) and the field is ``90 deg + I`` for every attitude, i.e.::

    dip_k = -asin( f_k . R m_k / (|f_k| |m_k|) ) = I    for every static position k

with R the rotation from the calibrated magnetometer frame to the accelerometer frame. R (a
rotation vector, 3 angles) is found by least squares on these residuals, with I known from
IGRF or estimated jointly.

Observability: to first order ``dip_k(R) - dip_k(I) = -rho . (m_k x f_k) / (|m||f| cos I)`` with
``m_k x f_k = R_bn (B_n x up)``, a vector horizontal in the site frame seen in body axes. A
rotation rho is observable when these vectors span it: with the 36-position routine (the body
turned about all three axes) all three angles and the dip are; if the body only turns about
the vertical (a level turntable) the vectors stay in the body's horizontal plane and the
rotation about the body z axis -- the one that matters most for the heading -- is *not*
observable (it is a heading offset the dip cannot see). Directions whose relative singular
value is below ``min_observability`` are held at zero and reported
(``alignment_unobservable_``).

Disturbances
------------
Near steel the local field differs from the IGRF field in magnitude and direction. After the
calibration, positions whose ``|B|`` or dip deviates from the reference by more than ``k``
robust standard deviations are flagged (:func:`disturbance_check`) and, by default, left out
of the fit, which is repeated until the set is stable. Blind spot: a disturbance that is
horizontal and perpendicular to the field (across the magnetic meridian) changes neither ``|B|``
nor the dip to first order, yet turns the heading by ``atan(dB / |B_h|)`` (1 uT -> 2.9 deg at
Prague); no scalar or dip check can see it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from sweepmap import rotations
from sweepmap.calibration.estimator import Estimator
from sweepmap.calibration.model import TriadCalibration
from sweepmap.conventions import DEG
from sweepmap.physics import earth
from sweepmap.types import SiteConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

#: 1.4826 * MAD is the standard deviation of a normal distribution.
MAD_TO_SD = 1.4826
#: A magnetometer-to-accelerometer rotation or dip residual beyond these is not a triad's
#: misalignment but a sign of a bad accelerometer calibration or poor orientation coverage:
#: :class:`MagnetometerCalibrator` warns.
MAX_PLAUSIBLE_ALIGNMENT = 3.0 * DEG
MAX_PLAUSIBLE_DIP_RMSE = 0.5 * DEG


def reference_field_n(site: SiteConfig) -> FloatArray:
    """IGRF main field at the site and date in site axes (east, north, up) [uT].

    The true-north ENU field of :func:`sweepmap.physics.earth.geomagnetic_field_n` turned into
    the site's axes by ``site.azimuth`` (:func:`sweepmap.physics.earth.rotate_true_to_site`).
    """
    if site.date is None:
        raise ValueError("the site has no date: the IGRF field needs [site] date")
    b = earth.geomagnetic_field_n(site.latitude, site.longitude, site.altitude_m, site.date)
    return earth.rotate_true_to_site(b, site.azimuth)


def tumble_orientations(positions_per_axis: int = 12, yaw0: float = 0.0) -> FloatArray:
    """quat_nb of the thesis' multi-position routine: 3 x ``positions_per_axis`` rotations.

    Rotations in equal steps about the body x, y and z axes, each axis held *horizontal*
    (thesis section 5.2.2: 36 positions, 3 x 12 along x, y, z; at least 3 per quadrant and
    axis): about x at heading ``yaw0`` (roll steps), about y at ``yaw0 + 60 deg`` (pitch
    steps), about z with the left side (+y) up at ``yaw0 + 120 deg``. Gravity then sweeps the
    three body coordinate planes and the field three tilted circles; turning about a
    *vertical* z instead leaves the accelerometer at one point and makes its scalar fit
    degenerate (``S + lambda x y`` fits the two remaining great circles equally well).

    Returns
    -------
    (3 * positions_per_axis, 4) float
    """
    steps = np.arange(positions_per_axis) * 2 * math.pi / positions_per_axis
    zeros = np.zeros_like(steps)
    about_x = rotations.from_euler(np.full_like(steps, yaw0), zeros, steps)
    about_y = rotations.from_euler(np.full_like(steps, yaw0 + 60 * DEG), steps, zeros)
    base_z = rotations.from_euler(yaw0 + 120 * DEG, 0.0, 0.5 * math.pi)  # +y up, z horizontal
    about_z = rotations.quat_multiply(base_z, rotations.from_euler(steps, zeros, zeros))
    return np.concatenate([about_x, about_y, about_z])


def dip_angles(mag_b: ArrayLike, acc_b: ArrayLike) -> FloatArray:
    """Dip angle [rad] between field and horizontal seen from the measured gravity direction.

    Parameters
    ----------
    mag_b : (K, 3) float -- field (calibrated), any unit.
    acc_b : (K, 3) float -- specific force at rest (calibrated), any unit.

    Returns
    -------
    (K,) float, rad
        ``-asin(f . m / (|f| |m|))``, positive when the field points below the horizontal
        (:func:`sweepmap.physics.earth.inclination`).
    """
    m = np.asarray(mag_b, dtype=float)
    f = np.asarray(acc_b, dtype=float)
    c = np.sum(m * f, axis=-1) / (np.linalg.norm(m, axis=-1) * np.linalg.norm(f, axis=-1))
    return np.asarray(-np.arcsin(np.clip(c, -1.0, 1.0)))


@dataclass(frozen=True)
class DipAlignment:
    """Result of :func:`estimate_dip_alignment`.

    Attributes
    ----------
    matrix : (3, 3) float -- R, calibrated magnetometer frame to accelerometer frame.
    rotvec : (3,) float, rad -- its rotation vector.
    rotvec_sd : (3,) float, rad -- standard uncertainty (0 for unobservable directions).
    dip : float, rad -- the dip used (known) or estimated.
    dip_sd : float, rad -- 0 when the dip was given.
    unobservable : (M, 3) float -- unit rotation directions held at zero (M = 0..3).
    singular_values : (n,) float -- of the normalised Jacobian (rotation [+ dip]), descending.
    rmse_before, rmse_after : float, rad -- RMS dip residual before/after the rotation.
    """

    matrix: FloatArray
    rotvec: FloatArray
    rotvec_sd: FloatArray
    dip: float
    dip_sd: float
    unobservable: FloatArray
    singular_values: FloatArray
    rmse_before: float
    rmse_after: float


def estimate_dip_alignment(
    mag_b: ArrayLike,
    acc_b: ArrayLike,
    dip: float | None = None,
    min_observability: float = 0.05,
) -> DipAlignment:
    """Rotation of the magnetometer frame into the accelerometer frame from the dip constancy.

    Minimises ``sum_k (dip_k(R m_k, f_k) - I)^2`` over the rotation R (rotation vector, three
    angles) and, when ``dip`` is None, the dip I, with ``scipy.optimize.least_squares``.

    Parameters
    ----------
    mag_b : (K, 3) float
        Calibrated (hard/soft iron removed) magnetometer means at K static positions.
    acc_b : (K, 3) float
        Calibrated accelerometer means at the same positions.
    dip : float, optional, rad
        Known inclination (IGRF); None estimates it jointly.
    min_observability : float
        Parameter directions whose singular value, relative to the largest, is below this at
        R = I are held at zero (see the module docstring on observability).

    Returns
    -------
    DipAlignment
    """
    m = np.asarray(mag_b, dtype=float)
    f = np.asarray(acc_b, dtype=float)
    if m.shape != f.shape or m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"mag_b and acc_b must both be (K, 3); got {m.shape} and {f.shape}")
    estimate = dip is None
    n_par = 4 if estimate else 3
    if m.shape[0] < n_par + 1:
        raise ValueError(f"{m.shape[0]} positions cannot determine {n_par} parameters")
    d_obs = dip_angles(m, f)
    dip0 = float(np.mean(d_obs)) if estimate else float(dip)  # type: ignore[arg-type]

    def residuals(x: FloatArray) -> FloatArray:
        r_mat = rotations.as_matrix(rotations.from_rotvec(x[:3]))
        d = dip_angles(m @ r_mat.T, f)
        return np.asarray(d - (x[3] if estimate else dip0))

    def jacobian(x: FloatArray) -> FloatArray:
        jac = np.empty((m.shape[0], n_par))
        for k in range(n_par):
            dx = np.zeros(n_par)
            dx[k] = 1e-6
            jac[:, k] = (residuals(x + dx) - residuals(x - dx)) / 2e-6
        return jac

    x0 = np.zeros(n_par)
    if estimate:
        x0[3] = dip0
    j0 = jacobian(x0)
    _, s, vt = np.linalg.svd(j0, full_matrices=False)
    keep = s >= min_observability * s[0]
    basis = vt[keep].T  # (n_par, n_keep): the observable parameter directions
    dropped = vt[~keep]
    unobservable = dropped[:, :3]
    norms = np.linalg.norm(unobservable, axis=1)
    unobservable = unobservable[norms > 1e-9] / norms[norms > 1e-9, None]

    def reduced(a: FloatArray) -> FloatArray:
        return residuals(x0 + basis @ a)

    sol = least_squares(reduced, np.zeros(basis.shape[1]), method="lm", x_scale=1e-3)
    x = x0 + basis @ sol.x
    res = residuals(x)
    dof = max(m.shape[0] - basis.shape[1], 1)
    s2 = float(res @ res) / dof
    jr = jacobian(x) @ basis
    cov_a = np.linalg.pinv(jr.T @ jr) * s2
    cov_x = basis @ cov_a @ basis.T
    sd = np.sqrt(np.clip(np.diag(cov_x), 0.0, None))
    rotvec = x[:3]
    return DipAlignment(
        matrix=rotations.as_matrix(rotations.from_rotvec(rotvec)),
        rotvec=rotvec,
        rotvec_sd=sd[:3],
        dip=float(x[3]) if estimate else dip0,
        dip_sd=float(sd[3]) if estimate else 0.0,
        unobservable=unobservable,
        singular_values=s / s[0],
        rmse_before=float(np.sqrt(np.mean((d_obs - dip0) ** 2))),
        rmse_after=float(np.sqrt(np.mean(res**2))),
    )


@dataclass(frozen=True)
class DisturbanceReport:
    """Static positions (or samples) whose field disagrees with the reference.

    Attributes
    ----------
    indices : (M,) int -- of the flagged positions.
    flagged : (K,) bool
    magnitude_deviation_ut : (K,) float, uT -- ``|m| - |B|``.
    dip_deviation : (K,) float, rad -- measured dip minus the reference dip.
    sigma_magnitude_ut : float, uT -- the standard deviation the threshold used.
    sigma_dip : float, rad
    k : float -- the threshold in standard deviations.
    """

    indices: IntArray
    flagged: NDArray[np.bool_]
    magnitude_deviation_ut: FloatArray
    dip_deviation: FloatArray
    sigma_magnitude_ut: float
    sigma_dip: float
    k: float

    @property
    def n_flagged(self) -> int:
        """Number of flagged positions."""
        return int(self.indices.size)


def _robust_sd(x: FloatArray) -> float:
    return float(MAD_TO_SD * np.median(np.abs(x - np.median(x))))


def disturbance_check(
    mag_b: ArrayLike,
    acc_b: ArrayLike,
    reference_ut: float,
    dip: float,
    k: float = 4.0,
    sigma_ut: float | None = None,
    sigma_dip: float | None = None,
    min_sigma_ut: float = 0.05,
    min_sigma_dip: float = 0.05 * DEG,
) -> DisturbanceReport:
    """Flag positions whose calibrated ``|B|`` or dip deviates from the reference by > k sigma.

    Parameters
    ----------
    mag_b : (K, 3) float, uT
        Calibrated and aligned magnetometer (means over static intervals, or samples).
    acc_b : (K, 3) float, m/s^2
        Calibrated accelerometer at the same instants (at rest: the gravity direction).
    reference_ut : float, uT
        ``|B|`` (IGRF).
    dip : float, rad
        Reference inclination.
    k : float
        Threshold in standard deviations.
    sigma_ut, sigma_dip : float, optional
        Standard deviations of a clean position (uT, rad); None estimates them robustly as
        1.4826 times the median absolute deviation of the K deviations, at least
        ``min_sigma_ut`` / ``min_sigma_dip`` (a floor that keeps very quiet data from flagging
        deviations too small to matter for the heading).

    Returns
    -------
    DisturbanceReport
    """
    m = np.atleast_2d(np.asarray(mag_b, dtype=float))
    f = np.atleast_2d(np.asarray(acc_b, dtype=float))
    dev_b = np.linalg.norm(m, axis=1) - float(reference_ut)
    dev_d = dip_angles(m, f) - float(dip)
    s_b = max(_robust_sd(dev_b), min_sigma_ut) if sigma_ut is None else float(sigma_ut)
    s_d = max(_robust_sd(dev_d), min_sigma_dip) if sigma_dip is None else float(sigma_dip)
    flagged = (np.abs(dev_b) > k * s_b) | (np.abs(dev_d) > k * s_d)
    return DisturbanceReport(
        indices=np.flatnonzero(flagged),
        flagged=flagged,
        magnitude_deviation_ut=dev_b,
        dip_deviation=dev_d,
        sigma_magnitude_ut=s_b,
        sigma_dip=s_d,
        k=float(k),
    )


class MagnetometerCalibrator(Estimator):
    """Hard and soft iron, alignment to the accelerometer and a disturbance check.

    Follows the scikit-learn estimator contract: parameters here, ``fit`` returns self,
    fitted attributes end in ``_``, ``transform`` applies the calibration.

    Parameters
    ----------
    reference_ut : float, optional
        ``|B|`` [uT]; None takes it from IGRF at the ``site`` given to :meth:`fit` (or, with no
        site, the median raw magnitude: the scale is then arbitrary, which the heading does not
        mind).
    dip : float, optional
        Inclination [rad]; None takes it from IGRF at the site unless ``estimate_dip``.
    method : "lm" or "thin-shell"
        Solver of :class:`sweepmap.calibration.scalar.ScalarFieldCalibrator`.
    estimate_dip : bool
        Estimate the dip jointly with the alignment even when a site is given.
    align : bool
        Estimate the rotation into the accelerometer frame (False: identity).
    k_sigma : float
        Disturbance threshold (:func:`disturbance_check`).
    reject_disturbed : bool
        Leave flagged positions out and fit again (until the flagged set is stable, at most
        ``max_rejections`` rounds).
    max_rejections : int
    min_observability : float
        See :func:`estimate_dip_alignment`.
    min_sigma_ut, min_sigma_dip : float
        Floors of the robust standard deviations of :func:`disturbance_check` [uT, rad].

    Attributes
    ----------
    reference_ut_ : float, uT
    scalar_ : ScalarFieldCalibrator -- the fitted 9-parameter model.
    hard_iron_ : (3,) float, uT -- the offsets b (``bias_``).
    soft_iron_ : (3, 3) float -- ``T @ SF`` (``matrix_`` of the scalar fit).
    alignment_ : (3, 3) float -- R, calibrated magnetometer to accelerometer frame.
    alignment_quat_ : (4,) float -- the same, scalar-first.
    alignment_rotvec_, alignment_sd_ : (3,) float, rad
    alignment_unobservable_ : (M, 3) float -- rotation directions held at zero.
    matrix_ : (3, 3) float -- ``alignment_ @ soft_iron_``; ``transform(m) = matrix_ @ (m - b)``.
    dip_, dip_sd_ : float, rad -- reference (IGRF) or estimated dip.
    rmse_before_, rmse_after_ : float, uT -- RMS of ``|m| - |B|`` raw and calibrated (used
        positions).
    dip_rmse_before_, dip_rmse_after_ : float, rad -- RMS dip residual before and after the
        alignment.
    disturbed_ : (M,) int -- indices of the positions flagged (and, by default, left out).
    report_ : DisturbanceReport -- of the final fit over all positions.
    n_used_ : int
    """

    def __init__(
        self,
        reference_ut: float | None = None,
        dip: float | None = None,
        method: Literal["lm", "thin-shell"] = "lm",
        estimate_dip: bool = False,
        align: bool = True,
        k_sigma: float = 4.0,
        reject_disturbed: bool = True,
        max_rejections: int = 3,
        min_observability: float = 0.05,
        min_sigma_ut: float = 0.05,
        min_sigma_dip: float = 0.05 * DEG,
    ) -> None:
        self.reference_ut = reference_ut
        self.dip = dip
        self.method = method
        self.estimate_dip = estimate_dip
        self.align = align
        self.k_sigma = k_sigma
        self.reject_disturbed = reject_disturbed
        self.max_rejections = max_rejections
        self.min_observability = min_observability
        self.min_sigma_ut = min_sigma_ut
        self.min_sigma_dip = min_sigma_dip

    def fit(
        self, mag_means: ArrayLike, acc_means: ArrayLike, site: SiteConfig | None = None
    ) -> MagnetometerCalibrator:
        """Fit from the means of K static positions.

        Parameters
        ----------
        mag_means : (K, 3) float, uT
            Raw magnetometer means (thesis: 100 samples per position), IMU axes.
        acc_means : (K, 3) float, m/s^2
            *Calibrated* accelerometer means at the same positions.
        site : SiteConfig, optional
            For the IGRF magnitude and dip (its date is needed).

        Returns
        -------
        self
        """
        from sweepmap.calibration.scalar import ScalarFieldCalibrator

        mag = np.asarray(mag_means, dtype=float)
        acc = np.asarray(acc_means, dtype=float)
        if mag.ndim != 2 or mag.shape[1] != 3 or mag.shape != acc.shape:
            raise ValueError(
                f"mag_means and acc_means must be (K, 3); got {mag.shape}, {acc.shape}"
            )
        field_n = reference_field_n(site) if site is not None and site.date is not None else None
        if self.reference_ut is not None:
            ref = float(self.reference_ut)
        elif field_n is not None:
            ref = float(np.linalg.norm(field_n))
        else:
            ref = float(np.median(np.linalg.norm(mag, axis=1)))
        known_dip: float | None
        if self.dip is not None:
            known_dip = float(self.dip)
        elif field_n is not None and not self.estimate_dip:
            known_dip = earth.inclination(field_n)
        else:
            known_dip = None

        used = np.ones(len(mag), dtype=bool)
        for _ in range(self.max_rejections + 1):
            if used.sum() < 12:
                raise ValueError(
                    f"only {int(used.sum())} undisturbed positions: the 9-parameter model "
                    "needs at least 12 (the thesis recommends 36, 21 as a minimum)"
                )
            scalar = ScalarFieldCalibrator(reference_magnitude=ref, method=self.method)
            scalar.fit(mag[used])
            cal = scalar.transform(mag)
            if self.align:
                al = estimate_dip_alignment(cal[used], acc[used], known_dip, self.min_observability)
            else:
                d = dip_angles(cal[used], acc[used])
                d_ref = float(np.mean(d)) if known_dip is None else known_dip
                rms = float(np.sqrt(np.mean((d - d_ref) ** 2)))
                al = DipAlignment(
                    np.eye(3), np.zeros(3), np.zeros(3), d_ref, 0.0, np.zeros((0, 3)),
                    np.ones(1), rms, rms,
                )  # fmt: skip
            aligned = cal @ al.matrix.T
            report = disturbance_check(
                aligned, acc, ref, al.dip, self.k_sigma,
                min_sigma_ut=self.min_sigma_ut, min_sigma_dip=self.min_sigma_dip,
            )  # fmt: skip
            new_used = ~report.flagged
            if not self.reject_disturbed or np.array_equal(new_used, used):
                break
            used = new_used

        self.reference_ut_ = ref
        self.scalar_ = scalar
        self.hard_iron_ = np.asarray(scalar.bias_, dtype=float)
        self.soft_iron_ = np.asarray(scalar.matrix_, dtype=float)
        self.alignment_ = al.matrix
        self.alignment_quat_ = rotations.from_matrix(al.matrix)
        self.alignment_rotvec_ = al.rotvec
        self.alignment_sd_ = al.rotvec_sd
        self.alignment_unobservable_ = al.unobservable
        self.matrix_ = al.matrix @ self.soft_iron_
        self.dip_ = al.dip
        self.dip_sd_ = al.dip_sd
        raw_dev = np.linalg.norm(mag[used], axis=1) - ref
        self.rmse_before_ = float(np.sqrt(np.mean(raw_dev**2)))
        self.rmse_after_ = float(np.sqrt(np.mean(report.magnitude_deviation_ut[used] ** 2)))
        self.dip_rmse_before_ = al.rmse_before
        self.dip_rmse_after_ = al.rmse_after
        self.disturbed_ = report.indices
        self.report_ = report
        self.n_used_ = int(used.sum())
        angle = float(np.linalg.norm(al.rotvec))
        if angle > MAX_PLAUSIBLE_ALIGNMENT or al.rmse_after > MAX_PLAUSIBLE_DIP_RMSE:
            warnings.warn(
                f"magnetometer-to-accelerometer rotation {math.degrees(angle):.2f} deg, dip "
                f"residual {math.degrees(al.rmse_after):.2f} deg RMS: more than a triad's "
                "misalignment; check the accelerometer calibration (orientations about three "
                "horizontal axes) and for magnetic disturbances",
                RuntimeWarning,
                stacklevel=2,
            )
        return self

    def transform(self, mag_raw: ArrayLike) -> FloatArray:
        """Calibrated, accelerometer-aligned field ``matrix_ @ (m - hard_iron_)``.

        Parameters
        ----------
        mag_raw : (3,) or (N, 3) float, uT

        Returns
        -------
        same shape, uT
        """
        m = np.asarray(mag_raw, dtype=float)
        return np.asarray((m - self.hard_iron_) @ self.matrix_.T)

    def check(
        self, mag_raw: ArrayLike, acc_b: ArrayLike, k: float | None = None
    ) -> DisturbanceReport:
        """Disturbance check of new data (e.g. static intervals of a survey) against the fit.

        Uses the fitted reference, dip and the standard deviations of the calibration fit.

        Parameters
        ----------
        mag_raw : (K, 3) float, uT -- raw magnetometer means or samples.
        acc_b : (K, 3) float, m/s^2 -- calibrated accelerometer (at rest).
        k : float, optional -- threshold; default ``k_sigma``.
        """
        return disturbance_check(
            self.transform(mag_raw),
            acc_b,
            self.reference_ut_,
            self.dip_,
            self.k_sigma if k is None else k,
            sigma_ut=self.report_.sigma_magnitude_ut,
            sigma_dip=self.report_.sigma_dip,
        )

    def to_triad_calibration(self) -> TriadCalibration:
        """The fit as a :class:`sweepmap.calibration.model.TriadCalibration` (units uT)."""
        base = self.scalar_.to_triad_calibration("uT", static_intervals=self.n_used_)
        return replace(
            base,
            rmse_before=self.rmse_before_,
            rmse_after=self.rmse_after_,
            method=f"{self.method}+dip-alignment" if self.align else str(self.method),
            reference=self.reference_ut_,
            alignment=self.alignment_quat_,
        )
