"""Scalar-field calibration of a triaxial sensor: Levenberg-Marquardt and Thin-Shell fits.

The sensor error model is the thesis' (section 5.2.1, eq. 1; section 5.2.2, eq. 5)::

    y_p = T SF (y_m - b),   T = [[1, 0, 0], [a_yx, 1, 0], [a_zx, a_zy, 1]],
                            SF = diag(SF_x, SF_y, SF_z)

with ``y_m`` the raw vector (counts or SI), ``b`` the offsets (raw units), ``SF`` the scale
factors (calibrated units per raw unit), and ``T`` the non-orthogonality (the small-angle
convention: the off-diagonal entries *are* the angles in rad, ``sin(a) ~ a``; the matrix is
used exactly as written, so nothing is approximated beyond that definition of the angles).
This is exactly the inverse of the simulator's :class:`sweepmap.sim.sensors.TriadTruth`.

Without a reference platform the only information is that in static positions the compensated
magnitude equals a known scalar (thesis eq. 2 / eq. 6, "scalar field calibration"):
``|y_p,i| = reference_magnitude`` (gravity for an accelerometer, |F| for a magnetometer).
Nine parameters are fitted from N >= 10 averaged static vectors (the thesis uses 36 positions,
3 x 12 about the x, y, z axes, each an average of 100 samples).

Two estimators are provided, both on the same nine parameters:

``method="lm"``
    Levenberg-Marquardt least squares (thesis eq. 3-6) of the magnitude residuals
    ``r_i = |y_p,i| - reference`` with :func:`scipy.optimize.least_squares` (MINPACK).
``method="thin-shell"``
    The Thin-Shell interval-halving search (thesis section 5.2.1 III-B, eq. 7, Fig. 3;
    section 5.2.2 section 4, Fig. 2), implemented here from the text; see
    :class:`ScalarFieldCalibrator` for the exact rules and where the text had to be read.

References
----------
M. Sipos, P. Paces, J. Rohac, P. Novacek, "Analyses of triaxial accelerometer calibration
algorithms", IEEE Sensors J. 12(5), 1157-1165, 2012 (thesis section 5.2.1).
M. Sipos, J. Rohac, P. Novacek, "Improvement of electronic compass accuracy based on
magnetometer and accelerometer calibration", Acta Phys. Pol. A 121(4), 2012 (section 5.2.2).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from sweepmap.calibration.estimator import Estimator

FloatArray = NDArray[np.float64]

#: Order of :attr:`ScalarFieldCalibrator.params_` (that of the thesis' Table II).
PARAM_NAMES: tuple[str, ...] = (
    "alpha_yx",
    "alpha_zx",
    "alpha_zy",
    "scale_x",
    "scale_y",
    "scale_z",
    "bias_x",
    "bias_y",
    "bias_z",
)
N_PARAMS = 9
#: Fewest samples accepted: nine parameters plus one degree of freedom for the residual scale.
MIN_SAMPLES = N_PARAMS + 1
#: Samples whose centred cloud is thinner than this fraction of its extent (smallest over
#: largest singular value) lie in one plane: the scalar-field fit cannot separate the
#: offset and scale of the normal axis from each other (ValueError).
PLANARITY_LIMIT = 1e-3
#: Condition number of the column-normalised Jacobian above which the fit is refused as
#: ill-conditioned (ValueError); above :data:`CONDITION_WARN` a RuntimeWarning is issued.
CONDITION_LIMIT = 1e8
CONDITION_WARN = 1e2
#: Default Thin-Shell initial half-widths: relative scale, misalignment [rad], bias as a
#: fraction of the fitted radius.
DEFAULT_HALF_WIDTH: tuple[float, float, float] = (0.05, math.radians(3.0), 0.05)
#: The thesis' settling criterion of an iteration count (Table IV): the RMSE within 1 mg of its
#: steady-state value, i.e. 1e-3 of the reference magnitude.
SETTLE_FRACTION = 1e-3


# --- the model in the normalised parametrisation ------------------------------------------
#
# Internally the raw samples are normalised with the initial ellipsoid fit, x = (y_m - c0) / r0
# (c0 the fitted centre, r0 its mean radius, both raw units), and the parameters are
# theta = (a_yx, a_zx, a_zy, s_x, s_y, s_z, d_x, d_y, d_z) with SF = s * reference / r0 and
# b = c0 + r0 * d. Every internal parameter is O(1) (s ~ 1) or O(small) (a, d), whatever the raw
# units, so the same code fits SI data (SF ~ 1) and 16-bit counts (SF ~ 2.4e-3, b ~ 32768).
# The normalised residual is rho = |T diag(s) (x - d)| - 1 = r / reference.


def _compensate(theta: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """z = T diag(s) (x - d) for a batch of parameter vectors.

    theta (..., 9), x (N, 3) -> z (..., N, 3) and v = diag(s) (x - d) (..., N, 3).
    """
    a = theta[..., 0:3, None]
    s = theta[..., None, 3:6]
    d = theta[..., None, 6:9]
    v = s * (x - d)
    z = np.empty_like(v)
    z[..., 0] = v[..., 0]
    z[..., 1] = a[..., 0, :] * v[..., 0] + v[..., 1]
    z[..., 2] = a[..., 1, :] * v[..., 0] + a[..., 2, :] * v[..., 1] + v[..., 2]
    return z, v


def _residuals(theta: FloatArray, x: FloatArray) -> FloatArray:
    """(N,) normalised magnitude residuals rho."""
    z, _ = _compensate(theta, x)
    return np.asarray(np.sqrt(np.einsum("...i,...i->...", z, z)) - 1.0)


def _sensitivity(theta: FloatArray, z: FloatArray) -> FloatArray:
    """(N, 3) w = T^T u with u = z / |z|: d rho / d v."""
    u = z / np.linalg.norm(z, axis=-1, keepdims=True)
    a_yx, a_zx, a_zy = theta[0:3]
    w = np.empty_like(u)
    w[:, 0] = u[:, 0] + a_yx * u[:, 1] + a_zx * u[:, 2]
    w[:, 1] = u[:, 1] + a_zy * u[:, 2]
    w[:, 2] = u[:, 2]
    return w


def _jacobian(theta: FloatArray, x: FloatArray) -> FloatArray:
    """(N, 9) analytic Jacobian d rho / d theta."""
    z, v = _compensate(theta, x)
    u = z / np.linalg.norm(z, axis=-1, keepdims=True)
    w = _sensitivity(theta, z)
    e = x - theta[6:9]
    jac = np.empty((x.shape[0], N_PARAMS))
    jac[:, 0] = u[:, 1] * v[:, 0]
    jac[:, 1] = u[:, 2] * v[:, 0]
    jac[:, 2] = u[:, 2] * v[:, 1]
    jac[:, 3:6] = w * e
    jac[:, 6:9] = -w * theta[3:6]
    return jac


def _rmse(theta: FloatArray, x: FloatArray) -> float:
    """RMSE of the normalised residuals (thesis eq. 8 divided by the reference)."""
    r = _residuals(theta, x)
    return float(np.sqrt(np.mean(r * r)))


def _criterion_sq(thetas: FloatArray, x: FloatArray) -> tuple[FloatArray, float]:
    """Square of the Thin-Shell criterion (thesis eq. 7) for a batch (K, 9) -> (K,).

    ``sigma^2 = sum_i (|y_p,i|^2 - |g|^2)^2 / (m - 1)``, here in normalised units (|g| = 1);
    the comparisons the algorithm makes do not depend on the units. Also returns the
    rounding error of the values (from ``|q_i|`` each carrying a few ulp of 1).
    """
    z, _ = _compensate(thetas, x)
    q = np.einsum("kni,kni->kn", z, z) - 1.0
    m1 = x.shape[0] - 1
    tie = 16.0 * np.finfo(float).eps * float(np.max(np.sum(np.abs(q), axis=1))) / m1
    return np.asarray(np.einsum("kn,kn->k", q, q) / m1), tie


# --- initial guess ---------------------------------------------------------------------------


def _check_planarity(samples: FloatArray) -> None:
    centred = samples - samples.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] <= 0 or sv[-1] / sv[0] < PLANARITY_LIMIT:
        ratio = sv[-1] / sv[0] if sv[0] > 0 else 0.0
        raise ValueError(
            "the samples lie in one plane (thinnest/widest extent "
            f"{ratio:.2e} < {PLANARITY_LIMIT:g}): a scalar-field calibration needs orientations "
            "about at least two axes (the thesis uses 12 positions about each of x, y and z)"
        )


def initial_guess(samples: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Centre and semi-axes of the axis-aligned ellipsoid through the samples (linear fit).

    Solves ``A x^2 + B y^2 + C z^2 + D x + E y + F z = 1`` by linear least squares on the
    samples centred on their mean and scaled to unit RMS (for conditioning), then completes
    the squares. If that quadric is not an ellipsoid (noisy, poorly covered data) the sphere
    ``|y - c|^2 = R^2`` is fitted instead (linear in c and ``R^2 - |c|^2``).

    Parameters
    ----------
    samples : (N, 3) array_like, raw units

    Returns
    -------
    centre : (3,) float, raw units -- the initial offset guess.
    radii : (3,) float, raw units -- semi-axes; ``reference / radii`` is the initial SF.
    """
    y = np.asarray(samples, dtype=float)
    mean = y.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((y - mean) ** 2, axis=1))))
    if not spread > 0:
        raise ValueError("the samples are all equal")
    u = (y - mean) / spread
    design = np.hstack([u * u, u])
    coef, *_ = np.linalg.lstsq(design, np.ones(len(u)), rcond=None)
    quad, lin = coef[:3], coef[3:]
    if np.all(quad > 0):
        c = -lin / (2.0 * quad)
        g = 1.0 + float(np.sum(quad * c * c))
        if g > 0:
            return mean + spread * c, spread * np.sqrt(g / quad)
    design = np.hstack([2.0 * u, np.ones((len(u), 1))])
    coef, *_ = np.linalg.lstsq(design, np.sum(u * u, axis=1), rcond=None)
    c = coef[:3]
    r2 = float(coef[3] + c @ c)
    if not r2 > 0:
        raise ValueError("no sphere fits the samples; are they static vectors of one magnitude?")
    return mean + spread * c, np.full(3, spread * math.sqrt(r2))


# --- Thin-Shell --------------------------------------------------------------------------------


def _halve(
    lo: float, hi: float, f_lo: float, f_mid: float, f_hi: float, tie: float
) -> tuple[float, float]:
    """One interval step of the Thin-Shell algorithm (thesis Fig. 3), see the class docstring.

    ``f`` are squared criteria (eq. 7) at ``lo``, the mean and ``hi``; differences below
    ``tie`` (their rounding error) count as equal.
    """
    mid = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    if f_mid <= f_lo + tie and f_mid <= f_hi + tie:  # rule 1: halve around the mean
        return mid - 0.5 * half, mid + 0.5 * half
    curvature = f_lo - 2.0 * f_mid + f_hi
    vertex = mid - half * (f_hi - f_lo) / (2.0 * curvature) if curvature > tie else math.nan
    if f_lo < f_hi:  # rule 2: towards k_min
        if vertex >= lo:
            return lo, mid
        return lo - half, lo + half  # the minimiser lies below k_min: re-centre, keep the width
    if vertex <= hi:  # rule 3: towards k_max
        return mid, hi
    return hi - half, hi + half  # the minimiser lies above k_max


def _thin_shell(
    x: FloatArray, theta0: FloatArray, half_width: FloatArray, max_iter: int, tol: float
) -> tuple[FloatArray, int, list[float], bool]:
    """Thin-Shell search from the intervals ``theta0 +- half_width`` (normalised units).

    Returns the interval means, the number of sweeps, the RMSE (normalised) at the means
    before the first and after every sweep, and whether all half-widths fell below ``tol``.
    """
    lo = theta0 - half_width
    hi = theta0 + half_width
    history = [_rmse(theta0, x)]
    n_iter = 0
    converged = False
    batch = np.empty((3, N_PARAMS))
    while n_iter < max_iter:
        n_iter += 1
        for j in range(N_PARAMS):
            mean = 0.5 * (lo + hi)
            batch[:] = mean
            batch[0, j] = lo[j]
            batch[2, j] = hi[j]
            crit, tie = _criterion_sq(batch, x)
            f_lo, f_mid, f_hi = (float(c) for c in crit)
            lo[j], hi[j] = _halve(float(lo[j]), float(hi[j]), f_lo, f_mid, f_hi, tie)
        history.append(_rmse(0.5 * (lo + hi), x))
        if np.all(0.5 * (hi - lo) < tol):
            converged = True
            break
    return 0.5 * (lo + hi), n_iter, history, converged


def _settled(history: list[float], tolerance: float) -> int:
    """First iteration from which every RMSE of ``history`` stays within ``tolerance`` of
    the last one (thesis Table IV's criterion)."""
    final = history[-1]
    k = len(history) - 1
    while k > 0 and abs(history[k - 1] - final) <= tolerance:
        k -= 1
    return k


# --- the estimator -----------------------------------------------------------------------------


class ScalarFieldCalibrator(Estimator):
    """Nine-parameter scalar-field calibration of a triaxial sensor (thesis section 5.2.1).

    Follows the scikit-learn estimator contract: the parameters are stored by ``__init__``
    untouched, :meth:`fit` returns ``self``, fitted attributes end in ``_``.

    Parameters
    ----------
    reference_magnitude : float
        The magnitude every static compensated vector should have, in the calibrated units
        (e.g. the local gravity 9.81744 m/s^2, or 1.0 to calibrate in g; |F| for a
        magnetometer). Residuals, RMSEs and :meth:`transform` are in these units.
    method : {"lm", "thin-shell"}
        Levenberg-Marquardt (thesis III-A) or Thin-Shell (thesis III-B).
    max_iter : int
        LM: MINPACK may use at most ``10 * max_iter`` function evaluations. Thin-Shell: the
        most sweeps over the nine parameters. The thesis' 3 x 12 positions need about 31
        sweeps to ``tol = 1e-10``; arbitrary real poses with more coupled parameters take
        longer (the imu_tk Xsens recording: 101, reaching 0.05 sd of the LM minimum after
        50), although the RMSE is within 1 mg of its final value after about 5.
    tol : float
        LM: ``ftol = xtol = gtol = tol`` of :func:`scipy.optimize.least_squares`. Thin-Shell:
        the search stops once every interval's half-width is below ``tol`` in the normalised
        parametrisation (scale factors relative to the initial guess, angles in rad, biases
        relative to the fitted radius).
    thin_shell_half_width : (3,) float or None
        Thin-Shell initial half-widths ``(scale, misalignment, bias)``: relative to the initial
        scale guess [-], in rad, and as a fraction of the fitted radius [-]. The intervals are
        centred on the initial guess (ellipsoid fit, zero misalignment). None means
        (0.05, 3 deg, 0.05): a 5 % scale error, 3 deg non-orthogonality and an offset of 5 %
        of full field are well outside what a MEMS triad has (thesis Table II: <= 3 deg,
        <= 6.5 %, <= 0.04 g); from the nominal model the RMSE settles within 1 mg in
        5-7 sweeps (thesis Table IV: 6-9).

    Attributes
    ----------
    bias_ : (3,) float -- offsets b, raw units.
    scale_ : (3,) float -- SF diagonal, calibrated units per raw unit.
    misalignment_ : (3,) float, rad -- (alpha_yx, alpha_zx, alpha_zy).
    matrix_ : (3, 3) float -- ``T @ SF``.
    params_ : (9,) float -- (alpha_yx, alpha_zx, alpha_zy, SF_x, SF_y, SF_z, b_x, b_y, b_z),
        :data:`PARAM_NAMES`, the order of the thesis' Table II.
    params_sd_ : (9,) float -- their standard uncertainties.
    covariance_ : (9, 9) float -- their covariance.
    residuals_ : (N,) float -- ``|y_p,i| - reference_magnitude``, calibrated units.
    rmse_before_ : float -- RMSE of ``|y| - reference`` with the nominal model (``nominal`` of
        :meth:`fit`: T = I, SF = nominal scale, b = nominal bias; by default SF = 1, b = 0,
        which is meaningful for SI data only).
    rmse_after_ : float -- RMSE of :attr:`residuals_` (thesis eq. 8, divided by N).
    reduced_chi2_ : float -- ``sum (r_i / sd_i)^2 / (N - 9)`` with the residual sd from
        ``sigma``; about 1 when ``sigma`` is right. NaN when ``sigma`` is None.
    condition_number_ : float -- of the column-normalised Jacobian at the solution (1-4 for
        the thesis' 3 x 12 positions or random orientations; a RuntimeWarning above 100).
    optimality_gap_ : float -- the largest Gauss-Newton step from the solution to the
        least-squares minimum, in units of each parameter's sd (~0 for LM).
    n_iter_ : int -- iterations, each a pass over all data (thesis V-C: "a calibration cycle,
        in which all measured data are used for an unknown SEM parameter estimation"). LM: the
        number of Jacobian evaluations (``njev``), i.e. of linearisations solved; Thin-Shell:
        the number of sweeps, each halving the interval of every one of the nine parameters.
    n_iter_settled_ : int -- iterations after which the RMSE stays within 1e-3 of the
        reference (1 mg for an accelerometer in g) of its final value: the count of the
        thesis' Table IV. Counted from this estimator's initial guess (an ellipsoid fit, which
        is already close), not from the nominal model.
    converged_ : bool -- LM: MINPACK met a tolerance; Thin-Shell: every interval fell below
        ``tol`` within ``max_iter`` sweeps.
    method_ : str
    n_samples_ : int
    cost_history_ : list of float -- RMSE (calibrated units) at the initial guess and after
        each iteration (LM: at each point where the Jacobian was evaluated, plus the solution).
    initial_bias_, initial_scale_ : (3,) float -- the ellipsoid-fit starting point.
    internal_params_ : (9,) float -- the solution in the normalised parametrisation (samples
        centred on :attr:`initial_bias_` and divided by the mean ellipsoid radius).
    fit_weights_ : (N,) float -- the residual weights the fit minimised with (ones unless
        ``sigma`` was given).

    Notes
    -----
    **Thin-Shell.** Each of the nine parameters has a search interval ``[k_min, k_max]``
    with mean ``k_mean``. A sweep visits the parameters in the order of :attr:`params_`; for
    each, the criterion sigma of eq. 7 (from the squared compensated magnitudes) is evaluated
    with the parameter at ``k_min``, ``k_mean`` and ``k_max`` and every other parameter at its
    current interval mean (Gauss-Seidel: the means already updated in this sweep are used),
    and the interval is halved by the conditions of Fig. 3:

    1. ``sigma_mean`` the smallest: the half-length interval centred on ``k_mean``.
    2. ``sigma_min < sigma_mean < sigma_max``: ``[k_min, k_mean]``.
    3. ``sigma_max < sigma_mean < sigma_min``: ``[k_mean, k_max]``.

    Where the text is ambiguous or silent it is read so that the search is a correct
    coordinate-wise bisection of the criterion: (a) ties (differences within the rounding
    error of eq. 7) go to rule 1; (b) the case the text does not list, ``sigma_mean`` the
    largest (the criterion not unimodal on the interval), moves towards the smaller end as
    in (c); (c) the text assumes the minimum lies inside the interval, but in a
    coordinate-wise search the minimiser of one parameter moves as the others converge and
    can leave it; so when the parabola through the three values has its vertex beyond the
    smaller end (or has none), the interval is re-centred on that end with its width kept,
    instead of being halved to ``[k_min, k_mean]``. For a criterion quadratic in the
    parameter (the least-squares case near the minimum) rules 1-3 keep the exact
    coordinate-wise minimiser inside the new interval, and (c) lets the interval follow it.
    The thesis stops "when sigma is less than the required value or the number of
    iterations is reached"; here the search stops when every half-width is below ``tol`` or
    after ``max_iter`` sweeps. Interval width is not a test of optimality: with strongly
    coupled parameters (orientations covering only a hemisphere, condition numbers above
    ~10) the coordinate-wise search creeps, its intervals shrink before it reaches the
    minimum and it stops short; :attr:`optimality_gap_` measures that and a RuntimeWarning
    is issued when it exceeds 0.1 sd (use ``method="lm"`` then). With the thesis' 3 x 12
    positions or orientations spread over the whole sphere it reaches the least-squares
    minimum to about 0.01 sd.
    The thesis' "Consequently the rest of the parameters are estimated in the same manner"
    could also be read as converging one parameter fully before the next; that is not a
    correct minimisation of a coupled criterion, and the thesis' own definition of an
    iteration (all data, all parameters) matches the sweep.

    **Uncertainties.** From the Jacobian J of the normalised residuals at the solution (for
    Thin-Shell at its own solution), ``cov = s^2 (J^T J)^-1`` with ``s^2 = SSR / (N - 9)``
    when ``sigma`` is None. With ``sigma`` (the sd of each averaged raw component, raw units)
    the residual's sd is propagated exactly to first order: ``r_i = |M (y_m,i - b)| - ref``
    gives ``sd(r_i) = sigma_i |M^T u_i|`` with ``u_i = y_p,i / |y_p,i|`` and ``M = T SF``
    (about ``sigma_i * SF`` for a nearly orthogonal triad); LM then minimises the residuals
    weighted by these sds (at the initial guess) and ``cov = A^-1 B A^-1`` with
    ``A = J^T V J``, ``B = J^T V D V J``, V the fit weights, D the residual variances at the
    solution (for LM this is ``(J^T D^-1 J)^-1``; Thin-Shell, unweighted, gets the sandwich).
    The covariance is then transformed linearly to the physical parameters.
    """

    def __init__(
        self,
        reference_magnitude: float = 1.0,
        method: str = "lm",
        max_iter: int = 100,
        tol: float = 1e-10,
        thin_shell_half_width: tuple[float, float, float] | None = None,
    ) -> None:
        self.reference_magnitude = reference_magnitude
        self.method = method
        self.max_iter = max_iter
        self.tol = tol
        self.thin_shell_half_width = thin_shell_half_width

    # -- fitting --
    def fit(
        self,
        samples: ArrayLike,
        sigma: float | ArrayLike | None = None,
        nominal: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> ScalarFieldCalibrator:
        """Fit the nine parameters to static vectors.

        Parameters
        ----------
        samples : (N, 3) array_like, raw units (counts or SI)
            One averaged raw vector per static interval, N >= 10, not all in one plane.
        sigma : float or (N,) array_like or None, raw units
            Standard deviation of each component of each averaged sample (e.g. the per-sample
            noise over sqrt of the number averaged). None: the residual scale is estimated
            from the residuals, ``s^2 = SSR / (N - 9)``.
        nominal : (bias, scale) or None
            The nominal model for :attr:`rmse_before_`: bias (3,) or scalar, raw units, and
            scale (3,) or scalar, calibrated per raw unit (e.g. ``(32768, 1 / 418)`` for a
            16-bit accelerometer with a datasheet sensitivity). None means ``(0, 1)``.

        Returns
        -------
        self

        Raises
        ------
        ValueError
            Bad shape, fewer than 10 samples, non-finite values, a non-positive sigma or
            reference, an unknown method, coplanar samples or an ill-conditioned fit.
        """
        y = _as_samples(samples)
        ref = float(self.reference_magnitude)
        if not (math.isfinite(ref) and ref > 0):
            raise ValueError(
                f"reference_magnitude must be positive, got {self.reference_magnitude}"
            )
        method = str(self.method).lower()
        if method not in ("lm", "thin-shell"):
            raise ValueError(f"method must be 'lm' or 'thin-shell', got {self.method!r}")
        if int(self.max_iter) < 1:
            raise ValueError("max_iter must be at least 1")
        n = y.shape[0]
        sig = _as_sigma(sigma, n)
        _check_planarity(y)

        centre, radii = initial_guess(y)
        r0 = float(np.mean(radii))
        x = (y - centre) / r0
        theta0 = np.concatenate([np.zeros(3), r0 / radii, np.zeros(3)])

        def sd_rho(theta: FloatArray) -> FloatArray:
            # sd of rho_i from sigma_i: |d rho / d y_m| = |diag(s) T^T u| / r0
            z, _ = _compensate(theta, x)
            return np.asarray(
                sig * np.linalg.norm(_sensitivity(theta, z) * theta[3:6], axis=1) / r0
            )

        if method == "lm":
            weights = 1.0 / sd_rho(theta0) if sig is not None else np.ones(n)
            history: list[float] = []

            def fun(theta: FloatArray) -> FloatArray:
                return np.asarray(_residuals(theta, x) * weights)

            def jac(theta: FloatArray) -> FloatArray:
                history.append(_rmse(theta, x))
                return np.asarray(_jacobian(theta, x) * weights[:, None])

            res = least_squares(
                fun,
                theta0,
                jac=jac,
                method="lm",
                ftol=self.tol,
                xtol=self.tol,
                gtol=self.tol,
                max_nfev=10 * int(self.max_iter),
            )
            theta = np.asarray(res.x, dtype=float)
            final = _rmse(theta, x)
            if not history or history[-1] != final:
                history.append(final)
            n_iter = int(res.njev)
            converged = bool(res.status > 0)
        else:
            hw = self.thin_shell_half_width
            hw_s, hw_a, hw_b = DEFAULT_HALF_WIDTH if hw is None else (float(v) for v in hw)
            if not (hw_s > 0 and hw_a > 0 and hw_b > 0):
                raise ValueError(f"thin_shell_half_width must be positive, got {hw}")
            half = np.concatenate([np.full(3, hw_a), hw_s * theta0[3:6], np.full(3, hw_b)])
            theta, n_iter, history, converged = _thin_shell(
                x, theta0, half, int(self.max_iter), float(self.tol)
            )
            weights = np.ones(n)

        # uncertainties at the solution
        jac_n = _jacobian(theta, x)
        rho = _residuals(theta, x)
        col = np.linalg.norm(jac_n, axis=0)
        if np.any(col == 0):
            raise ValueError("the fit is degenerate: a parameter does not affect the residuals")
        cond = float(np.linalg.cond(jac_n / col))
        if not cond < CONDITION_LIMIT:
            raise ValueError(
                f"the fit is ill-conditioned (condition number {cond:.2e}): the orientations do "
                "not cover the sphere well enough to separate the nine parameters"
            )
        if cond > CONDITION_WARN:
            warnings.warn(
                f"scalar-field fit poorly conditioned (condition number {cond:.2e}); "
                "add orientations about all three axes",
                RuntimeWarning,
                stacklevel=2,
            )
        dof = n - N_PARAMS
        if sig is None:
            s2 = float(rho @ rho) / dof
            cov_theta = s2 * np.linalg.inv(jac_n.T @ jac_n)
            reduced_chi2 = float("nan")
        else:
            var = sd_rho(theta) ** 2
            jw = jac_n * (weights**2)[:, None]  # V J
            a_inv = np.linalg.inv(jac_n.T @ jw)
            b_mat = jw.T @ (jw * var[:, None])
            cov_theta = a_inv @ b_mat @ a_inv
            reduced_chi2 = float(np.sum(rho * rho / var) / dof)

        step = np.linalg.lstsq(jac_n * weights[:, None], -rho * weights, rcond=None)[0]
        gap = float(np.max(np.abs(step) / np.sqrt(np.diag(cov_theta))))
        if gap > 0.1:
            warnings.warn(
                f"{method} stopped {gap:.2g} sd from the least-squares minimum "
                f"(condition number {cond:.3g}); method='lm' reaches it",
                RuntimeWarning,
                stacklevel=2,
            )

        to_phys = np.concatenate([np.ones(3), np.full(3, ref / r0), np.full(3, r0)])
        params = np.concatenate([theta[0:3], theta[3:6] * ref / r0, centre + r0 * theta[6:9]])
        cov = cov_theta * np.outer(to_phys, to_phys)

        self.method_ = method
        self.n_samples_ = n
        self.misalignment_ = params[0:3].copy()
        self.scale_ = params[3:6].copy()
        self.bias_ = params[6:9].copy()
        self.params_ = params
        self.covariance_ = cov
        self.params_sd_ = np.sqrt(np.diag(cov))
        a_yx, a_zx, a_zy = self.misalignment_
        t = np.array([[1.0, 0.0, 0.0], [a_yx, 1.0, 0.0], [a_zx, a_zy, 1.0]])
        self.matrix_ = t @ np.diag(self.scale_)
        self.residuals_ = rho * ref
        self.rmse_after_ = float(np.sqrt(np.mean(self.residuals_**2)))
        nb, ns = (0.0, 1.0) if nominal is None else nominal
        nominal_mag = np.linalg.norm((y - np.asarray(nb, float)) * np.asarray(ns, float), axis=1)
        self.rmse_before_ = float(np.sqrt(np.mean((nominal_mag - ref) ** 2)))
        self.reduced_chi2_ = reduced_chi2
        self.condition_number_ = cond
        self.optimality_gap_ = gap
        self.cost_history_ = [h * ref for h in history]
        self.n_iter_ = n_iter
        self.n_iter_settled_ = _settled(history, SETTLE_FRACTION)
        self.converged_ = converged
        self.initial_bias_ = centre
        self.initial_scale_ = ref / radii
        self.internal_params_ = theta
        self.fit_weights_ = weights
        if not converged:
            warnings.warn(
                f"{method} did not converge in max_iter={self.max_iter}",
                RuntimeWarning,
                stacklevel=2,
            )
        return self

    def _linearised(
        self, samples: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """At the solution: ``d rho / d y`` (N, 3) per raw unit, the gain ``d theta / d rho``
        (9, N) of the weighted normal equations, the physical scaling (9,) and the Jacobian
        ``d rho / d theta`` (N, 9)."""
        self._check_fitted()
        y = _as_samples(samples)
        if y.shape[0] != self.n_samples_:
            raise ValueError(f"expected the {self.n_samples_} samples of the fit, got {y.shape[0]}")
        theta = self.internal_params_
        ref = float(self.reference_magnitude)
        r0 = float(np.mean(ref / self.initial_scale_))
        x = (y - self.initial_bias_) / r0
        jac = _jacobian(theta, x)
        z, _ = _compensate(theta, x)
        drho_dy = _sensitivity(theta, z) * theta[3:6] / r0
        jw = jac * (self.fit_weights_**2)[:, None]
        gain = np.linalg.solve(jac.T @ jw, jw.T)
        to_phys = np.concatenate([np.ones(3), np.full(3, ref / r0), np.full(3, r0)])
        return np.asarray(drho_dy), np.asarray(gain), to_phys, jac

    def sensitivity(self, samples: ArrayLike) -> FloatArray:
        """Linear sensitivity of the fitted parameters to the averaged samples.

        Parameters
        ----------
        samples : (N, 3) array_like, raw units -- the samples :meth:`fit` was given.

        Returns
        -------
        (9, N, 3) float -- ``d params_[k] / d samples[i, a]`` at the solution (implicit
        function of the weighted least-squares normal equations, Gauss-Newton: second
        derivatives of the residuals dropped, as in the covariance).
        """
        drho_dy, gain, to_phys, _ = self._linearised(samples)
        return np.asarray(-(to_phys[:, None, None] * gain[:, :, None]) * drho_dy[None, :, :])

    def _sample_covariances(
        self,
        n: int,
        sample_sd: ArrayLike,
        times: ArrayLike | None,
        drift_sd: ArrayLike,
        drift_tau: ArrayLike,
    ) -> list[FloatArray]:
        """Per axis the (N, N) covariance of the averaged samples' errors (raw units^2)."""
        sd = np.asarray(sample_sd, dtype=float)
        if sd.ndim == 1:
            sd = sd[:, None]
        sd = np.broadcast_to(sd, (n, 3))
        d_sd = np.broadcast_to(np.asarray(drift_sd, dtype=float), (3,))
        d_tau = np.broadcast_to(np.asarray(drift_tau, dtype=float), (3,))
        if not (np.all(np.isfinite(sd)) and np.all(sd >= 0)):
            raise ValueError("sample_sd must be finite and non-negative")
        if not (np.all(np.isfinite(d_sd)) and np.all(d_sd >= 0)):
            raise ValueError("drift_sd must be finite and non-negative")
        dt = None
        if times is not None:
            t = np.asarray(times, dtype=float)
            if t.shape != (n,) or not np.all(np.isfinite(t)):
                raise ValueError(f"times must be {n} finite values")
            dt = np.abs(t[:, None] - t[None, :])
        out = []
        for a in range(3):
            c = np.diag(sd[:, a] ** 2)
            if d_sd[a] > 0:
                tau = float(d_tau[a])
                if math.isfinite(tau):
                    if dt is None:
                        raise ValueError("a drift with a finite correlation time needs the times")
                    c = c + d_sd[a] ** 2 * np.exp(-dt / tau)
                else:
                    c = c + d_sd[a] ** 2
            out.append(c)
        return out

    def residual_ratio(
        self,
        samples: ArrayLike,
        sample_sd: ArrayLike,
        times: ArrayLike | None = None,
        drift_sd: ArrayLike = 0.0,
        drift_tau: ArrayLike = math.nan,
    ) -> float:
        """Observed over expected weighted sum of squared residuals under a noise model.

        The expectation is exact to first order: the residuals are ``(I - J K) rho_err`` with
        K the fit's gain and ``rho_err`` the magnitude errors the model gives the samples
        (arguments as :meth:`parameter_covariance`). About 1 (sd ``sqrt(2 / (N - 9))``) when the
        model explains the residuals; well above 1 when the samples hold errors it does not
        (nonlinearity, temperature, motion in the static intervals). NaN when the model
        predicts no error at all.
        """
        drho_dy, gain, _, jac = self._linearised(samples)
        n = jac.shape[0]
        proj = np.eye(n) - jac @ gain
        covs = self._sample_covariances(n, sample_sd, times, drift_sd, drift_tau)
        cov_rho = sum((drho_dy[:, a, None] * c) * drho_dy[None, :, a] for a, c in enumerate(covs))
        w2 = self.fit_weights_**2
        expected = float(np.trace((proj.T * w2) @ proj @ cov_rho))
        rho = self.residuals_ / float(self.reference_magnitude)
        if not expected > 0:  # a noise model of nothing explains nothing
            return math.nan
        return float(np.sum(w2 * rho**2) / expected)

    def parameter_covariance(
        self,
        samples: ArrayLike,
        sample_sd: ArrayLike,
        times: ArrayLike | None = None,
        drift_sd: ArrayLike = 0.0,
        drift_tau: ArrayLike = math.nan,
    ) -> FloatArray:
        """Covariance of the parameters from a noise model of the averaged samples.

        The fit's own :attr:`covariance_` assumes the samples' errors independent. A slowly
        drifting bias (the in-run bias instability) moves the averages of consecutive poses
        together: its common part goes straight into the offsets and its slope into scale
        and misalignment, yet it barely shows in the residuals. This propagates both through
        :meth:`sensitivity`.

        Parameters
        ----------
        samples : (N, 3) array_like, raw units -- the fitted samples.
        sample_sd : (N, 3) or (N,) array_like, raw units -- white noise of each average
            (the per-sample sd over the square root of the number averaged).
        times : (N,) array_like, s, optional -- time of each average; needed with a drift of
            finite correlation time.
        drift_sd : float or (3,) array_like, raw units -- sd of the in-run bias per axis, a
            first-order Gauss-Markov process (0: none).
        drift_tau : float or (3,) array_like, s -- its correlation time; NaN or inf: constant
            over the session (the cautious reading of an unresolved drift).

        Returns
        -------
        (9, 9) float -- in the units of :attr:`params_`.
        """
        g = self.sensitivity(samples)
        n = g.shape[1]
        cov = np.zeros((N_PARAMS, N_PARAMS))
        for a, c in enumerate(self._sample_covariances(n, sample_sd, times, drift_sd, drift_tau)):
            cov += g[:, :, a] @ c @ g[:, :, a].T
        return np.asarray(0.5 * (cov + cov.T))

    # -- applying --
    def _check_fitted(self) -> None:
        if not hasattr(self, "matrix_"):
            raise RuntimeError("ScalarFieldCalibrator is not fitted; call fit() first")

    def transform(self, raw: ArrayLike) -> FloatArray:
        """Compensated vectors ``T @ SF @ (raw - b)``.

        Parameters
        ----------
        raw : (N, 3) or (3,) array_like, raw units

        Returns
        -------
        (N, 3) or (3,) float, units of ``reference_magnitude``
        """
        self._check_fitted()
        y = np.asarray(raw, dtype=float)
        return np.asarray((y - self.bias_) @ self.matrix_.T)

    def inverse_transform(self, calibrated: ArrayLike) -> FloatArray:
        """Raw vectors that :meth:`transform` maps to ``calibrated``:
        ``b + (T SF)^-1 calibrated``; shapes as :meth:`transform`."""
        self._check_fitted()
        c = np.asarray(calibrated, dtype=float)
        return np.asarray(
            np.linalg.solve(self.matrix_, c.reshape(-1, 3).T).T.reshape(c.shape) + self.bias_
        )

    def fit_transform(
        self, samples: ArrayLike, sigma: float | ArrayLike | None = None
    ) -> FloatArray:
        """:meth:`fit`, then :meth:`transform` of the same samples."""
        return self.fit(samples, sigma).transform(samples)

    def to_triad_calibration(self, units: str, static_intervals: int | None = None) -> Any:
        """The fit as a :class:`sweepmap.calibration.model.TriadCalibration`.

        Parameters
        ----------
        units : str -- the calibrated units ("m/s^2", "uT").
        static_intervals : int or None -- recorded count; None = the number of samples.
        """
        self._check_fitted()
        from sweepmap.calibration.model import TriadCalibration

        sd = self.params_sd_
        return TriadCalibration(
            bias=self.bias_.copy(),
            scale=self.scale_.copy(),
            misalignment=self.misalignment_.copy(),
            units=units,
            bias_sd=sd[6:9].copy(),
            scale_sd=sd[3:6].copy(),
            misalignment_sd=sd[0:3].copy(),
            static_intervals=self.n_samples_ if static_intervals is None else static_intervals,
            rmse_before=self.rmse_before_,
            rmse_after=self.rmse_after_,
            method=self.method_,
            iterations=self.n_iter_,
            reference=float(self.reference_magnitude),
        )


def _as_samples(samples: ArrayLike) -> FloatArray:
    y = np.asarray(samples, dtype=float)
    if y.ndim != 2 or y.shape[1] != 3:
        raise ValueError(f"samples must have shape (N, 3), got {y.shape}")
    if y.shape[0] < MIN_SAMPLES:
        raise ValueError(
            f"need at least {MIN_SAMPLES} static samples for the 9-parameter fit, got {y.shape[0]}"
        )
    if not np.all(np.isfinite(y)):
        bad = np.flatnonzero(~np.all(np.isfinite(y), axis=1))
        raise ValueError(f"samples contain NaN or inf (rows {bad[:10].tolist()})")
    return y


def _as_sigma(sigma: float | ArrayLike | None, n: int) -> FloatArray | None:
    if sigma is None:
        return None
    s = np.asarray(sigma, dtype=float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape != (n,):
        raise ValueError(f"sigma must be a scalar or have shape ({n},), got {s.shape}")
    if not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError("sigma must be finite and positive")
    return s


def leave_one_out_rmse(
    samples: ArrayLike, reference_magnitude: float, method: str = "lm", *, max_iter: int = 100
) -> float:
    """Leave-one-interval-out cross-validated RMSE of the magnitude.

    Each sample is predicted by the calibration fitted to all the others; the result is the RMSE
    of ``|y_p,i| - reference_magnitude`` over those predictions. Unlike
    :attr:`ScalarFieldCalibrator.rmse_after_` (which the nine fitted parameters lower by about
    ``sqrt((N - 9) / N)``) it estimates the error of the calibration on a new orientation.

    Parameters
    ----------
    samples : (N, 3) array_like, raw units; N >= 11.
    reference_magnitude : float, calibrated units.
    method : {"lm", "thin-shell"}
    max_iter : int -- passed to each :class:`ScalarFieldCalibrator`.

    Returns
    -------
    float, units of ``reference_magnitude``
    """
    y = _as_samples(samples)
    n = y.shape[0]
    if n < MIN_SAMPLES + 1:
        raise ValueError(f"leave-one-out needs at least {MIN_SAMPLES + 1} samples, got {n}")
    errors = np.empty(n)
    keep = np.ones(n, dtype=bool)
    for i in range(n):
        keep[i] = False
        cal = ScalarFieldCalibrator(reference_magnitude, method=method, max_iter=max_iter)
        cal.fit(y[keep])
        keep[i] = True
        errors[i] = float(np.linalg.norm(cal.transform(y[i]))) - reference_magnitude
    return float(np.sqrt(np.mean(errors**2)))
