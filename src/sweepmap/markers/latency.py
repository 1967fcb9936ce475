"""The detector's time-stamp latency left in the marker fixes, estimated from the survey.

A detector whose samples are stamped ``tau`` late shows every imprint ``tau`` late: a fix
then puts the coil centre on the marker at ``t + tau`` instead of ``t``, an error of
``v tau`` along the marker axis whose sign follows the direction of the pass. Templates
learned from reference passes hold the latency of the lab stand
(:class:`~sweepmap.markers.templates.LearnedTemplates`); physics templates cannot know it, and
session.toml does not state it (the simulator's detector has 4 ms).

The motion-prior fit (:mod:`sweepmap.markers.motion`) measures it: its along-axis offset of
the prior at the transit is ``d_k = -(v_k tau + e(t_k))``, with ``v_k`` the speed along the
marker axis and ``e`` the prior's own position error along it. ``e`` drifts slowly (seconds
to minutes) while sweeps over a marker alternate their direction every second or two, so a
linear least-squares fit of ``tau`` and a piecewise-linear ``e(t)`` (knots every ``knot_s``,
an east and a north component projected on each marker's axis) separates them. This is the
lag correction of magnetic surveys (Reid 1980, Geophysics 45(5); the imaging stage's
:func:`sweepmap.imaging.estimate_time_offset` does it on the maps), done here on the fixes,
upstream of the navigation that fuses them.

A Gaussian prior ``N(0, prior_sd_s^2)`` on ``tau`` (the bank's own latency uncertainty) keeps
a survey whose passes all run one way, which cannot tell ``tau`` from ``e``, at no
correction. Written by hand: no library fits this model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Prior sd [m] of the prior's drift at a knot: loose, only to keep an unobservable
#: component (across parallel marker axes) determined.
DRIFT_PRIOR_SD_M = 1.0
#: Residuals beyond this many robust sds (1.4826 MAD) are left out (wrong fixes, a mirrored
#: lateral solution).
OUTLIER_SIGMAS = 4.0


@dataclass(frozen=True)
class LatencyEstimate:
    """Residual time-stamp latency of a set of fixes (:func:`residual_latency`).

    Attributes
    ----------
    latency_s : float, s -- posterior mean; subtract it from the fixes' times.
    sd_s : float, s -- its posterior sd.
    n_fixes : int -- fixes used (outliers left out).
    residual_rms_m : float, m -- RMS of the fit's residuals (the prior's drift between knots
        and the fixes' noise).
    """

    latency_s: float
    sd_s: float
    n_fixes: int
    residual_rms_m: float


def _hat_basis(t: FloatArray, knot_s: float) -> FloatArray:
    """(K, J) piecewise-linear hat functions on knots every ``knot_s`` covering ``t``."""
    t0, t1 = float(np.min(t)), float(np.max(t))
    n_knots = max(2, math.ceil((t1 - t0) / knot_s) + 1)
    knots = t0 + knot_s * np.arange(n_knots)
    u = np.clip((t - t0) / knot_s, 0.0, n_knots - 1.0)
    j = np.minimum(np.floor(u).astype(int), n_knots - 2)
    w = u - j
    b = np.zeros((t.size, knots.size))
    rows = np.arange(t.size)
    b[rows, j] = 1.0 - w
    b[rows, j + 1] = w
    return b


def residual_latency(
    time_s: ArrayLike,
    speed_m_s: ArrayLike,
    offset_m: ArrayLike,
    axis_rad: ArrayLike,
    *,
    knot_s: float = 10.0,
    prior_sd_s: float = 0.02,
    min_fixes: int = 8,
) -> LatencyEstimate:
    """Estimate the time-stamp latency left in marker fixes.

    Parameters
    ----------
    time_s : (K,) float, s -- transit times of the fixes.
    speed_m_s : (K,) float, m/s -- signed speed along each fix's marker axis at the transit.
    offset_m : (K,) float, m -- the motion fit's along-axis offset of the prior at the transit
        (``d_along + dv (t - t_ref)`` of :mod:`sweepmap.markers.motion`).
    axis_rad : (K,) float, rad -- each fix's marker axis, counter-clockwise from +easting.
    knot_s : float, s -- knot spacing of the prior's drift.
    prior_sd_s : float, s -- prior sd of the latency (mean 0).
    min_fixes : int -- with fewer fixes the estimate is 0 with sd ``prior_sd_s``.

    Returns
    -------
    LatencyEstimate
    """
    t = np.asarray(time_s, float).ravel()
    v = np.asarray(speed_m_s, float).ravel()
    y = -np.asarray(offset_m, float).ravel()
    ax = np.asarray(axis_rad, float).ravel()
    if not (t.size == v.size == y.size == ax.size):
        raise ValueError("time_s, speed_m_s, offset_m and axis_rad must have one value per fix")
    if not (knot_s > 0 and prior_sd_s > 0):
        raise ValueError("knot_s and prior_sd_s must be > 0")
    ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(y) & np.isfinite(ax)
    none = LatencyEstimate(0.0, float(prior_sd_s), int(ok.sum()), float("nan"))
    if ok.sum() < min_fixes:
        return none
    t, v, y, ax = t[ok], v[ok], y[ok], ax[ok]
    b = _hat_basis(t, knot_s)
    # columns: tau, then the drift's east and north components at every knot
    a = np.column_stack([v, b * np.cos(ax)[:, None], b * np.sin(ax)[:, None]])
    n_drift = a.shape[1] - 1
    keep = np.ones(t.size, bool)
    for _ in range(2):
        sol, cov = _solve(a[keep], y[keep], n_drift, sigma_m=0.005, prior_sd_s=None)
        r = y - a @ sol
        mad = float(np.median(np.abs(r[keep] - np.median(r[keep]))))
        keep = np.abs(r) <= OUTLIER_SIGMAS * max(1.4826 * mad, 1e-4)
        if keep.sum() < min_fixes:
            return none
    # the fixes' weight from their scatter about the fit (the drift between knots and the
    # fixes' own noise), with the degrees of freedom the fit takes: the trace of its hat
    # matrix (the drift components across parallel marker axes are held by their prior)
    n = int(keep.sum())
    aw = a[keep] / 0.005
    used = float(np.sum((aw @ cov) * aw))
    dof = max(n - used, 1.0)
    rms = float(np.sqrt(np.mean(r[keep] ** 2)))
    sigma = max(rms * math.sqrt(n / dof), 1e-4)
    sol, cov = _solve(a[keep], y[keep], n_drift, sigma_m=sigma, prior_sd_s=prior_sd_s)
    return LatencyEstimate(
        latency_s=float(sol[0]),
        sd_s=float(math.sqrt(max(cov[0, 0], 0.0))),
        n_fixes=n,
        residual_rms_m=rms,
    )


def _solve(
    a: FloatArray,
    y: FloatArray,
    n_drift: int,
    *,
    sigma_m: float,
    prior_sd_s: float | None,
) -> tuple[FloatArray, FloatArray]:
    """Weighted least squares of ``y = a x`` (fixes of sd ``sigma_m``) with the priors as extra
    rows: the drift ``N(0, DRIFT_PRIOR_SD_M^2)`` at every knot, the latency
    ``N(0, prior_sd_s^2)`` (none when None). Returns the solution and its covariance."""
    rows = [a / sigma_m]
    rhs = [y / sigma_m]
    reg = np.zeros((n_drift, a.shape[1]))
    reg[:, 1:] = np.eye(n_drift) / DRIFT_PRIOR_SD_M
    rows.append(reg)
    rhs.append(np.zeros(n_drift))
    if prior_sd_s is not None:
        row = np.zeros((1, a.shape[1]))
        row[0, 0] = 1.0 / prior_sd_s
        rows.append(row)
        rhs.append(np.zeros(1))
    big = np.vstack(rows)
    sol = np.asarray(np.linalg.lstsq(big, np.concatenate(rhs), rcond=None)[0], float)
    return sol, np.asarray(np.linalg.pinv(big.T @ big), float)
