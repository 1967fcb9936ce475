"""Gyroscope calibration by gravity-direction matching (the imu_tk method).

The gyroscope error model is the accelerometer's (thesis section 5.2.1, eq. 5), with an
optional rotation between the triads::

    w_p = R(rho) T_g SF_g (w_m - b_g),   T_g = [[1, 0, 0], [a_yx, 1, 0], [a_zx, a_zy, 1]]

The bias ``b_g`` is the mean rate of a static period and stays fixed. Scale factors,
misalignment (and rho) come from the rotations between consecutive static poses (Tedaldi,
Pretto, Menegatti, ICRA 2014, section IV-B): the calibrated rate is integrated over each
motion, from the last sample of one interval's core to the first of the next (imu_tk's limits),
by quaternion kinematics with a 4th-order Runge-Kutta step per sample pair, the mid-point rate
being their mean (imu_tk's ``quatIntegrationStepRK4``); the gravity direction of the pose
before is carried into the body frame of the pose after, ``g_pred = R^T g_k``, and the
parameters minimise ``sum_k |g_{k+1} - g_pred|^2`` (scipy ``least_squares``).

Frames. imu_tk's gyro misalignment matrix has 6 free entries and maps the gyro axes into the
accelerometer's frame: 3 non-orthogonality angles and the 3 angles of a rotation between the
triads. Here ``T_g`` holds the thesis' 3 non-orthogonality angles in the gyro triad's own
orthogonalised frame, and ``R(rho)`` rotates that frame into the orthogonalised accelerometer
frame (the frame of the accelerometer's ``T_a``). ``estimate_rotation=False`` fixes rho = 0,
i.e. takes the gyro misalignment relative to the accelerometer frame directly (6 parameters,
gyro x along accelerometer-platform x, gyro y in its x-y plane); any rotation between the
triads then goes into ``T_g`` as far as it can and the rest into ``residual_deg_``. The real
Xsens recording shipped with imu_tk needs rho (residual about 1.5 deg without, 0.53 deg with).

Observability. Only rotations that move the gravity direction are seen: a rotation about the
vertical is invisible. The routine must turn the unit about three independent axes while they
are horizontal; with only two, the third column of ``T_g SF_g`` is not excited and the
reported uncertainties say so (large, or inf when singular).

References
----------
D. Tedaldi, A. Pretto, E. Menegatti, "A robust and easy to implement method for IMU
calibration without external equipments", ICRA 2014, pp. 3042-3049.
P. Nováček, thesis (2017), section 5.2.1, eq. (5).
"""

from __future__ import annotations

from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares, minimize_scalar

from sweepmap import rotations
from sweepmap.calibration.estimator import Estimator
from sweepmap.calibration.static import StaticIntervals
from sweepmap.conventions import DEG

FloatArray = NDArray[np.float64]

#: Names of the 6 fitted parameters, in the order of ``params_sd_``.
PARAM_NAMES = ("scale_x", "scale_y", "scale_z", "alpha_yx", "alpha_zx", "alpha_zy")
#: Names of the rotation-vector components (``rotation_``, ``rotation_sd_``).
ROTATION_NAMES = ("rho_x", "rho_y", "rho_z")
#: Range (multiples of the ratio estimate) of the common-scale search that seeds the fit.
SCALE_SEARCH = (0.8, 4.0)
SCALE_SEARCH_POINTS = 48
#: Samples (motions x samples x parameter sets) integrated in one batch (bounds the memory).
BATCH_SAMPLES = 200_000
#: Relative step of the forward-difference Jacobian (parameters are relative scale and rad).
JACOBIAN_STEP = 1e-6


class _Transformer(Protocol):
    def transform(self, raw: Any) -> Any: ...


def misalignment_matrix(alpha: ArrayLike) -> FloatArray:
    """Unit lower-triangular T (3, 3) of ``(alpha_yx, alpha_zx, alpha_zy)`` [rad]."""
    a_yx, a_zx, a_zy = np.asarray(alpha, dtype=float)
    return np.array([[1.0, 0.0, 0.0], [a_yx, 1.0, 0.0], [a_zx, a_zy, 1.0]])


def _pure(omega: FloatArray) -> FloatArray:
    """Pure quaternions (..., 4) of rate vectors (..., 3)."""
    return np.concatenate([np.zeros((*omega.shape[:-1], 1)), omega], axis=-1)


def integrate_rk4(omega: FloatArray, dt: FloatArray) -> FloatArray:
    """Integrate body rates into the rotation from the first to the last sample.

    Solves ``dq/dt = q * (0, w) / 2`` with one 4th-order Runge-Kutta step per sample pair,
    ``w`` at the mid-point being the mean of the two samples (imu_tk's
    ``quatIntegrationStepRK4``). The equation is linear in q and every RK4 term is q times a
    quaternion, so a step is ``q_next = q * phi`` with ``phi`` the (unnormalised) step taken
    from the identity; the steps are computed at once and multiplied in order by pairwise
    reduction, normalising as it goes. That equals imu_tk's step-by-step loop with a
    normalisation after each step (normalising commutes with the products) to rounding.

    Parameters
    ----------
    omega : (..., L, 3) float, rad/s -- body angular rate at L >= 1 samples; leading axes
        batch independent integrations.
    dt : (..., L - 1) float, s -- sample spacing, broadcasting against ``omega``'s leading
        axes; a zero step is the identity (used to pad batches of unequal length).

    Returns
    -------
    (..., 4) float -- scalar-first unit quaternion ``quat_0t`` that rotates vectors from the
    body frame at the last sample into the body frame at the first; a direction fixed in
    space (gravity) seen at the first sample is seen at the last as
    ``rotations.rotate(rotations.quat_conjugate(q), g_0)``.
    """
    omega = np.asarray(omega, dtype=float)
    lead = omega.shape[:-2]
    n_steps = omega.shape[-2] - 1
    if n_steps < 1:
        out = np.zeros((*lead, 4))
        out[..., 0] = 1.0
        return out
    h = np.broadcast_to(np.asarray(dt, dtype=float), (*lead, n_steps))[..., None]
    w0 = _pure(omega[..., :-1, :])
    w1 = _pure(omega[..., 1:, :])
    wm = 0.5 * (w0 + w1)
    one = np.zeros(w0.shape)
    one[..., 0] = 1.0
    k1 = 0.5 * w0  # 0.5 * (1 * w0)
    k2 = 0.5 * rotations.quat_multiply(one + 0.5 * h * k1, wm)
    k3 = 0.5 * rotations.quat_multiply(one + 0.5 * h * k2, wm)
    k4 = 0.5 * rotations.quat_multiply(one + h * k3, w1)
    phi = one + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    while phi.shape[-2] > 1:
        if phi.shape[-2] % 2:
            pad = np.zeros((*phi.shape[:-2], 1, 4))
            pad[..., 0] = 1.0
            phi = np.concatenate([phi, pad], axis=-2)
        phi = rotations.quat_multiply(phi[..., 0::2, :], phi[..., 1::2, :])
        phi = phi / np.linalg.norm(phi, axis=-1, keepdims=True)
    return np.asarray(phi[..., 0, :])


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True))


def _angle(u: FloatArray, v: FloatArray) -> FloatArray:
    """Angle [rad] between unit vectors, elementwise over leading axes."""
    return np.asarray(np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1)))


class GyroCalibrator(Estimator):
    """Multi-position gyroscope calibration without a rate table (Tedaldi et al. 2014).

    Follows the scikit-learn estimator contract: parameters are stored by ``__init__``
    unchanged, :meth:`fit` estimates and returns ``self``, fitted attributes end in ``_``.

    The model is ``w_p = R(rho) T_g SF_g (w_m - b_g)``: ``SF_g`` and ``T_g`` (alpha_yx,
    alpha_zx, alpha_zy) as in the thesis' eq. (5), in the gyro triad's own orthogonalised
    frame, and ``R(rho)`` a small rotation (rotation vector rho) from that frame into the
    accelerometer's. With ``estimate_rotation=False`` rho is 0 and the 6 parameters of ``T_g
    SF_g`` are relative to the accelerometer frame directly (the thesis' model as it stands);
    with True (the default) the 9 parameters span a general matrix, as imu_tk's 9 (3 scale,
    6 misalignment), and the rotation must be kept with the rest (``alignment_``, the
    quaternion of ``R(rho)``, is what :class:`sweepmap.calibration.model.TriadCalibration`
    calls ``alignment``). The Xsens recording shipped with imu_tk needs the rotation: its
    gyro y and z axes are 3.2 deg from orthogonal, symmetrically in the accelerometer frame,
    which a lower-triangular T there can only absorb up to a 2 deg rotation
    (gravity-direction residual about 1.5 deg instead of 0.53 deg).

    Parameters
    ----------
    bias_from : "initial" or "all"
        Bias from the mean rate over the (core of the) first static interval (imu_tk's choice,
        the default; the recording must start static) or over all static intervals
        (count-weighted). "all" averages out biases that follow the attitude (gyro
        g-sensitivity, the Earth's rate): on the simulated ADIS16405 (0.05 deg/s/g) the
        initial bias puts scale errors up to 3-4 sigma, "all" within 3.
    method : "lm" or "trf" -- scipy ``least_squares`` method.
    estimate_rotation : bool -- estimate rho (see above); default True. A routine that turns
        the unit about fewer than three independent horizontal axes does not determine it.
    initial_scale : float, (3,) array or None
        Starting scale factors [rad/s per raw unit]. None (default): data-driven, which makes
        the fit independent of a poor seed (imu_tk's example seeds 1/6258 for the Xsens data,
        about 30 % off). The ratio ``sum(angle between consecutive gravity directions) /
        sum(integral of |w_m - b_g| dt)`` is a lower bound of the scale (a rotation moves
        gravity by at most its angle, which is at most the integral of the rate's magnitude;
        noise adds to the integral); a common scale is then searched over ``[0.8, 4] x`` that
        ratio (48 log-spaced values, then a bounded scalar minimisation between the neighbours
        of the best) with the full cost, and the fit starts from it with zero misalignment and
        rotation.

    Attributes
    ----------
    bias_ : (3,) float -- the bias used [raw units].
    bias_initial_, bias_all_ : (3,) float -- the two estimates of the bias [raw units].
    scale_ : (3,) float -- SF_g diagonal [rad/s per raw unit; dimensionless for rad/s input].
    misalignment_ : (3,) float, rad -- (alpha_yx, alpha_zx, alpha_zy).
    rotation_ : (3,) float, rad -- rho, the gyro-to-accelerometer rotation vector (zeros when
        not estimated).
    alignment_ : (4,) float -- scalar-first quaternion of ``R(rho)`` (identity when rho is not
        estimated): ``matrix_ = R(alignment_) @ T_g @ diag(scale_)``.
    matrix_ : (3, 3) float -- ``R(rho) @ T_g @ diag(scale_)``.
    bias_sd_ : (3,) float -- standard error of ``bias_`` (white noise assumed) [raw units].
    covariance_ : (P, P) float -- covariance of (scale_x, scale_y, scale_z, alpha_yx,
        alpha_zx, alpha_zy[, rho_x, rho_y, rho_z]) [scale units, rad]: from the Jacobian at
        the solution, ``s^2 (J^T J)^-1`` with ``s^2`` the residual sum of squares over
        ``2 n_motions - P`` (two degrees of freedom per motion: the difference of two unit
        vectors lies in their tangent plane), plus the bias' standard error propagated
        through the fit (a bias error is common to every motion, so the residuals do not
        show it); inf along a direction the data do not constrain. The gravity directions
        of consecutive motions share the errors of their interval, which this ignores.
    params_sd_ : (6,) float -- 1-sigma of (scale_x, scale_y, scale_z, alpha_yx, alpha_zx,
        alpha_zy), the square root of the diagonal of ``covariance_``.
    rotation_sd_ : (3,) float, rad -- 1-sigma of rho (zeros when not estimated).
    residual_deg_ : float, deg -- RMS angle between predicted and measured gravity directions.
    residual_before_deg_ : float, deg -- the same at the starting point (``initial_scale_``,
        no misalignment or rotation).
    motion_residual_deg_ : (M,) float, deg -- that angle per motion.
    motion_angle_deg_ : (M,) float, deg -- angle between the gravity directions of each pair.
    n_motions_ : int -- M, the number of motions (consecutive interval pairs).
    n_iter_ : int -- Jacobian evaluations (iterations) of the least-squares solver.
    initial_scale_ : (3,) float -- the starting scale factors.
    cost_ : float -- final ``0.5 * sum of squared residuals``.
    success_ : bool -- the solver's convergence flag.
    """

    def __init__(
        self,
        bias_from: Literal["initial", "all"] = "initial",
        method: Literal["lm", "trf"] = "lm",
        estimate_rotation: bool = True,
        initial_scale: float | ArrayLike | None = None,
    ) -> None:
        self.bias_from = bias_from
        self.method = method
        self.estimate_rotation = estimate_rotation
        self.initial_scale = initial_scale

    # --- the model ---------------------------------------------------------------------------
    @staticmethod
    def _matrices(scale0: FloatArray, p: FloatArray) -> FloatArray:
        """(P, 3, 3) ``R T SF`` of parameter rows p (P, 6) or (P, 9): relative scale, angles
        [rad] and, with 9 columns, the rotation vector [rad]."""
        p = np.atleast_2d(p)
        out = np.zeros((len(p), 3, 3))
        s = scale0 * (1.0 + p[:, :3])
        out[:, 0, 0] = s[:, 0]
        out[:, 1, 0] = p[:, 3] * s[:, 0]
        out[:, 1, 1] = s[:, 1]
        out[:, 2, 0] = p[:, 4] * s[:, 0]
        out[:, 2, 1] = p[:, 5] * s[:, 1]
        out[:, 2, 2] = s[:, 2]
        if p.shape[1] == 9:
            r = rotations.as_matrix(rotations.from_rotvec(p[:, 6:9])).reshape(-1, 3, 3)
            out = np.einsum("pij,pjk->pik", r, out)
        return out

    def _predict(self, matrices: FloatArray, raw: FloatArray | None = None) -> FloatArray:
        """(P, M, 3) predicted gravity directions at the end of each motion, for matrices
        (P, 3, 3) and the stored de-biased rates (M, L, 3) or per-row rates (P, M, L, 3)."""
        n_m, length = self._raw.shape[:2]
        chunk = max(1, BATCH_SAMPLES // (n_m * length))  # bound the memory of a batch
        out = []
        for i in range(0, len(matrices), chunk):
            mats = matrices[i : i + chunk]
            if raw is None:
                omega = np.einsum("pij,mlj->pmli", mats, self._raw)
            else:
                omega = np.einsum("pij,pmlj->pmli", mats, raw[i : i + chunk])
            q = integrate_rk4(omega, self._dt[None])
            out.append(rotations.rotate(rotations.quat_conjugate(q), self._g0[None]))
        return np.concatenate(out, axis=0)

    def _residuals(self, scale0: FloatArray, p: FloatArray) -> FloatArray:
        pred = self._predict(self._matrices(scale0, p))
        return np.asarray((self._g1[None] - pred).reshape(len(pred), -1))

    # --- fitting -----------------------------------------------------------------------------
    def fit(
        self,
        time: ArrayLike,
        gyro: ArrayLike,
        intervals: StaticIntervals,
        acc_directions: ArrayLike | _Transformer,
    ) -> GyroCalibrator:
        """Estimate bias, scale factors, misalignment (and the triad rotation).

        Parameters
        ----------
        time : (N,) float, s -- sample times (the time base of ``intervals``).
        gyro : (N, 3) float -- raw gyroscope samples (any unit, e.g. counts or rad/s).
        intervals : StaticIntervals -- K static intervals on the same samples,
            ``3 (K - 1) >= n_params + 3``, the first being the initial static period when
            ``bias_from="initial"``.
        acc_directions : (K, 3) float, or an object with ``.transform``
            The calibrated accelerometer vector of each interval (only its direction is used),
            or the accelerometer calibration, applied to ``intervals.mean`` (which must then
            be the raw accelerometer means, as :func:`detect_static_intervals` gives).

        Returns
        -------
        self
        """
        if self.bias_from not in ("initial", "all"):
            raise ValueError(f"bias_from must be 'initial' or 'all'; got {self.bias_from!r}")
        if self.method not in ("lm", "trf"):
            raise ValueError(f"method must be 'lm' or 'trf'; got {self.method!r}")
        t = np.asarray(time, dtype=float)
        w = np.asarray(gyro, dtype=float)
        if t.ndim != 1 or w.shape != (t.size, 3):
            raise ValueError(f"time must be (N,) and gyro (N, 3); got {t.shape}, {w.shape}")
        k = len(intervals)
        n_par = 9 if self.estimate_rotation else 6
        if 3 * (k - 1) < n_par + 3:
            raise ValueError(f"{k} static intervals are too few for {n_par} parameters")
        if int(intervals.core_end_index.max()) > t.size:
            raise ValueError("the intervals extend beyond the gyro samples")
        if hasattr(acc_directions, "transform"):
            acc = np.asarray(acc_directions.transform(intervals.mean), dtype=float)
        else:
            acc = np.asarray(acc_directions, dtype=float)
        if acc.shape != (k, 3):
            raise ValueError(f"acc_directions must be ({k}, 3); got {acc.shape}")
        g = _unit(acc)

        # bias, over the interval cores
        c0, c1 = intervals.core_start_index, intervals.core_end_index
        cores = [w[s:e] for s, e in zip(c0, c1, strict=True)]
        sums = np.array([c.sum(axis=0) for c in cores])
        ssd = np.array([((c - c.mean(axis=0)) ** 2).sum(axis=0) for c in cores])
        counts = (c1 - c0).astype(float)
        self.bias_initial_ = sums[0] / counts[0]
        self.bias_all_ = sums.sum(axis=0) / counts.sum()
        if self.bias_from == "initial":
            self.bias_ = self.bias_initial_
            self.bias_sd_ = np.sqrt(ssd[0] / max(counts[0] - 1, 1) / counts[0])
        else:
            self.bias_ = self.bias_all_
            dof_b = max(counts.sum() - k, 1)
            self.bias_sd_ = np.sqrt(ssd.sum(axis=0) / dof_b / counts.sum())

        # motions, from the last core sample of one interval to the first of the next (as
        # imu_tk, whose intervals are the cores): a padded batch of de-biased raw rates
        ranges = [(int(c1[j]) - 1, int(c0[j + 1])) for j in range(k - 1)]
        n_m = len(ranges)
        length = max(i1 - i0 + 1 for i0, i1 in ranges)
        raw = np.zeros((n_m, length, 3))
        dt = np.zeros((n_m, length - 1))
        valid = np.zeros((n_m, length, 1))
        for j, (i0, i1) in enumerate(ranges):
            n = i1 - i0 + 1
            raw[j, :n] = w[i0 : i1 + 1] - self.bias_
            dt[j, : n - 1] = np.diff(t[i0 : i1 + 1])
            valid[j, :n] = 1.0
        self._raw, self._dt = raw, dt
        self._g0, self._g1 = g[:-1], g[1:]
        motion_angle = _angle(self._g0, self._g1)
        if not motion_angle.max() > 1.0 * DEG:
            raise ValueError(
                "the gravity direction does not change between the static intervals"
                " (turns about the vertical only): the gyro is not observable"
            )
        try:
            # starting point
            if self.initial_scale is not None:
                scale0 = np.broadcast_to(np.asarray(self.initial_scale, float), (3,)).copy()
            else:
                scale0 = np.full(3, self._data_driven_scale(motion_angle))
            self.initial_scale_ = scale0.copy()

            def fun(p: FloatArray) -> FloatArray:
                return self._residuals(scale0, p)[0]

            def jac(p: FloatArray) -> FloatArray:
                batch = np.vstack([p, p + JACOBIAN_STEP * np.eye(n_par)])
                r = self._residuals(scale0, batch)
                return np.asarray(((r[1:] - r[0]) / JACOBIAN_STEP).T)

            r0 = fun(np.zeros(n_par)).reshape(n_m, 3)
            res = least_squares(fun, np.zeros(n_par), jac=jac, method=self.method, xtol=1e-12)
            p = res.x
            r = fun(p).reshape(n_m, 3)
            j_final = jac(p)
            # sensitivity of the residuals to the (fixed) bias, by forward differences
            step = JACOBIAN_STEP / np.abs(scale0)  # raw units worth ~1e-6 rad/s
            shifted = self._raw[None] - (step[:, None] * np.eye(3))[:, None, None, :] * valid
            mats = np.repeat(self._matrices(scale0, p), 3, axis=0)
            r_b = (self._g1[None] - self._predict(mats, shifted)).reshape(3, -1)
            j_bias = ((r_b - r.reshape(1, -1)) / step[:, None]).T
        finally:
            del self._raw, self._dt, self._g0, self._g1
        self.scale_ = scale0 * (1.0 + p[:3])
        self.misalignment_ = p[3:6].copy()
        self.rotation_ = p[6:9].copy() if n_par == 9 else np.zeros(3)
        self.alignment_ = rotations.from_rotvec(self.rotation_)
        self.matrix_ = self._matrices(scale0, p)[0]
        pred = _unit(g[1:] - r)
        per = np.degrees(_angle(pred, g[1:]))
        self.motion_residual_deg_ = per
        self.motion_angle_deg_ = np.degrees(motion_angle)
        self.residual_deg_ = float(np.sqrt(np.mean(per**2)))
        before = np.degrees(_angle(_unit(g[1:] - r0), g[1:]))
        self.residual_before_deg_ = float(np.sqrt(np.mean(before**2)))
        self.n_motions_ = n_m
        self.n_iter_ = int(res.njev if res.njev is not None else res.nfev)
        self.cost_ = float(res.cost)
        self.success_ = bool(res.success)
        cov = _covariance(
            j_final, float(np.sum(r**2)), 2 * n_m - n_par, j_bias, np.diag(self.bias_sd_**2)
        )
        units = np.ones(n_par)
        units[:3] = scale0  # relative scale -> scale units
        self.covariance_ = cov * np.outer(units, units)
        with np.errstate(invalid="ignore"):
            sd = np.sqrt(np.diag(self.covariance_))
        self.params_sd_ = sd[:6]
        self.rotation_sd_ = sd[6:9] if n_par == 9 else np.zeros(3)
        return self

    def _data_driven_scale(self, motion_angle: FloatArray) -> float:
        """A common scale factor from the data alone (see the class docstring)."""
        path = np.sum(np.linalg.norm(self._raw[:, :-1], axis=2) * self._dt)
        if not path > 0:
            raise ValueError("no rotation between the static intervals")
        ratio = float(np.sum(motion_angle) / path)
        grid = ratio * np.geomspace(*SCALE_SEARCH, SCALE_SEARCH_POINTS)
        pred = self._predict(grid[:, None, None] * np.eye(3)[None])
        cost = np.sum((self._g1[None] - pred) ** 2, axis=(1, 2))
        i = int(np.argmin(cost))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]

        def common(c: float) -> float:
            return float(np.sum((self._g1 - self._predict(c * np.eye(3)[None])[0]) ** 2))

        best = minimize_scalar(common, bounds=(lo, hi), method="bounded")
        return float(best.x) if best.fun <= cost[i] else float(grid[i])

    # --- use -------------------------------------------------------------------------------
    def transform(self, gyro: ArrayLike) -> FloatArray:
        """Calibrated angular rate ``R T_g SF_g (w_m - b_g)`` in the accelerometer frame.

        Parameters
        ----------
        gyro : (N, 3) or (3,) float -- raw samples, in the units of the fit.

        Returns
        -------
        (N, 3) or (3,) float, rad/s
        """
        if not hasattr(self, "matrix_"):
            raise RuntimeError("GyroCalibrator is not fitted; call fit() first")
        w = np.asarray(gyro, dtype=float)
        return np.asarray((w - self.bias_) @ self.matrix_.T)


def _covariance(
    jac: FloatArray, ssr: float, dof: int, jac_bias: FloatArray, cov_bias: FloatArray
) -> FloatArray:
    """Covariance (n, n) of least-squares parameters with a fixed, uncertain nuisance.

    ``s^2 (J^T J)^-1`` with ``s^2 = ssr / dof`` (the scatter of the residuals), plus the
    propagated uncertainty of the fixed bias: the solution moves by ``-J^+ J_b db`` for a bias
    error ``db``, so ``J^+ J_b cov_b J_b^T J^+^T`` is added. The bias error is common to every
    motion, so the residual scatter does not show it. Rows and columns of parameters along a
    direction the data do not constrain (singular value below 1e-10 of the largest) are inf.

    Parameters
    ----------
    jac : (m, n) float -- Jacobian of the residuals at the solution.
    ssr : float -- residual sum of squares.
    dof : int -- degrees of freedom of the residuals.
    jac_bias : (m, 3) float -- Jacobian of the residuals with respect to the bias.
    cov_bias : (3, 3) float -- covariance of the bias.
    """
    s2 = ssr / max(dof, 1)
    u, sv, vt = np.linalg.svd(jac, full_matrices=False)
    tiny = sv <= sv.max() * 1e-10
    inv_sv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv))
    pinv = (vt.T * inv_sv) @ u.T
    cov = s2 * (vt.T * inv_sv**2) @ vt
    sens = pinv @ jac_bias
    cov = cov + sens @ cov_bias @ sens.T
    bad = np.any((vt**2 > 1e-6) & tiny[:, None], axis=0)
    cov[bad, :] = np.inf
    cov[:, bad] = np.inf
    return np.asarray(cov)
