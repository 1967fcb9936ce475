"""Noise characterisation of a static recording by the Allan deviation (IEEE Std 952-1997).

The overlapping Allan deviation (allantools ``oadev``, NIST SP 1065 eq. 11) of each axis of a
static recording (a user gives 10-60 min; the longer, the longer the averaging times that are
resolved) is read with the IEEE Std 952 (Annex C) conventions for the rate PSD
``S(f)`` (two-sided):

white noise (angle / velocity random walk), slope -1/2
    ``adev(tau) = N / sqrt(tau)``; N [unit/sqrt(Hz)] = ``adev(1 s)`` on that line. A sample at
    rate fs of white noise of density N has ``sd = N sqrt(fs)`` (the convention of
    :mod:`sweepmap.sim.sensors`).
bias instability (flicker), slope 0
    ``S(f) = B^2 / (2 pi f)`` gives a floor ``adev = B sqrt(2 ln 2 / pi) = 0.664 B``;
    B [unit] = minimum of the curve / 0.664.
rate random walk, slope +1/2
    ``adev(tau) = K sqrt(tau / 3)``; K [unit/sqrt(s)] = ``adev(3 s)`` on that line.

For a gyroscope in rad/s: N in rad/s/sqrt(Hz) (= rad/sqrt(s)), B in rad/s, K in
rad/s/sqrt(s); for an accelerometer in m/s^2: m/s^2/sqrt(Hz), m/s^2, m/s^2/sqrt(s).

Estimators (documented choices)
-------------------------------
* The curve is evaluated at ``points_per_decade`` log-spaced averaging times from one sample
  to ``duration / min_clusters`` (default 10: at least ten independent clusters, so the longest
  point still has ~25 % uncertainty).
* N: least-squares fit of a line of slope exactly -1/2 in log-log, i.e. the weighted mean of
  ``log(adev) + log(tau) / 2``, over the averaging times below a third of the curve's minimum
  whose local slope lies in [-0.75, -0.25] (white-noise dominated; this excludes quantisation,
  slope -1, and anti-alias filtering at the shortest times), weighted by the number of
  independent clusters ``T / tau`` (the inverse variance of the Allan variance estimate).
  Falls back to ``adev(tau) sqrt(tau)`` at the first point if no point qualifies.
* B: ``min(adev) / 0.664`` over the curve. If the minimum lies in the last half decade and is
  within a factor 1.5 of the white-noise line ``N / sqrt(tau)`` there, the floor is not reached
  (the curve is still white noise, the few clusters of the longest times only scatter about
  it): B is then an *upper bound*
  (``bias_instability_resolved`` False) -- record longer.
* K: the fitted white noise is subtracted from the Allan variance (``adev^2 - N^2 / tau``, which
  near the minimum is far from negligible), then a line of slope +1/2 is fitted to the root of
  that excess over the averaging times beyond the minimum where its local slope lies in
  [0.3, 0.7], when at least three consecutive points do; NaN otherwise ("not visible"). A
  first-order Gauss-Markov bias rises with slope +1/2 for ``tau << tau_c`` before it bends
  over: a K found here may be that.
* In-run bias drift as a first-order Gauss-Markov process (sd sigma, correlation time
  tau_c), the model the navigation filter and the calibration's uncertainties use: the Allan
  variance ``N^2 / tau + sigma^2 (tau_c / tau)^2 (2 x - 3 + 4 e^-x - e^-2x)``, ``x = tau /
  tau_c`` (the Gauss-Markov term peaks at ``0.617 sigma`` at ``tau = 1.89 tau_c``), fitted by
  :func:`scipy.optimize.least_squares` to ``log adev`` over the averaging times from ten
  samples up, weighted by the square root of the number of clusters. It counts as
  *resolved* when the fitted peak lies inside the curve (``1.89 tau_c`` below two thirds of
  the longest averaging time) and the drift term there is at least the white noise's. Else
  the drift cannot be told apart from a longer one: ``sigma`` is then the level of the floor
  read as a Gauss-Markov peak, ``0.664 B / 0.617``, and ``tau_c`` NaN ("longer than the
  record"), which the calibration treats as constant over a session. Resolving
  ``tau_c = 100 s`` takes one to two hours of static data (measured on the simulated
  ADIS16405: one hour leaves some axes unresolved or 25 % off, two hours come within about
  15 %); record the device once, long, and pass its figures to
  :func:`sweepmap.calibration.run.calibrate_session` (``noise`` or ``noise_static``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from sweepmap.calibration.model import NoiseParameters

FloatArray = NDArray[np.float64]

#: adev floor of flicker rate noise per unit bias instability, sqrt(2 ln 2 / pi) (IEEE 952).
FLICKER_FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)  # 0.6643
#: The minimum counts as a floor when it lies this far above the white-noise line N/sqrt(tau).
RESOLVED_FACTOR = 1.5
#: Peak of a first-order Gauss-Markov process' Allan deviation per unit sd, and where it lies
#: per unit correlation time (the maximum of ``sqrt(2x - 3 + 4 e^-x - e^-2x) / x``).
GM_PEAK = 0.6174
GM_PEAK_TAU = 1.8926
#: The drift fit starts at this many samples (quantisation and anti-alias filtering shape the
#: shortest averaging times).
DRIFT_FIT_MIN_SAMPLES = 10


@dataclass(frozen=True)
class AxisNoise:
    """Allan deviation and noise figures of one axis.

    Attributes
    ----------
    taus : (M,) float, s -- averaging times.
    adev : (M,) float, unit -- overlapping Allan deviation.
    adev_err : (M,) float, unit -- its 1-sigma error (allantools: ``adev / sqrt(n)``).
    white_noise : float, unit/sqrt(Hz) -- N.
    white_noise_taus : (2,) float, s -- range of averaging times the N fit used.
    bias_instability : float, unit -- B = min(adev) / 0.664.
    bias_instability_tau : float, s -- where the minimum is.
    bias_instability_resolved : bool -- False: the curve still falls at the longest tau and B
        is an upper bound.
    rate_random_walk : float, unit/sqrt(s) -- K, NaN if not visible.
    rate_random_walk_taus : (2,) float, s -- range used for K (NaN if none).
    drift_sd : float, unit -- sd of the in-run bias as a first-order Gauss-Markov process.
    drift_tau : float, s -- its correlation time; NaN when not resolved (longer than the
        record).
    drift_resolved : bool -- the Gauss-Markov peak lies inside the curve (module docstring).
    """

    taus: FloatArray
    adev: FloatArray
    adev_err: FloatArray
    white_noise: float
    white_noise_taus: FloatArray
    bias_instability: float
    bias_instability_tau: float
    bias_instability_resolved: bool
    rate_random_walk: float
    rate_random_walk_taus: FloatArray
    drift_sd: float = math.nan
    drift_tau: float = math.nan
    drift_resolved: bool = False


@dataclass(frozen=True)
class NoiseReport:
    """Result of :func:`characterise_noise`: three :class:`AxisNoise` and the record's facts.

    Attributes
    ----------
    axes : tuple of AxisNoise -- x, y, z.
    rate_hz : float, Hz
    duration_s : float, s
    unit : str -- of the values ("rad/s", "m/s^2", ...).
    """

    axes: tuple[AxisNoise, ...]
    rate_hz: float
    duration_s: float
    unit: str = ""

    @property
    def white_noise(self) -> FloatArray:
        """(3,) N per axis [unit/sqrt(Hz)]."""
        return np.array([a.white_noise for a in self.axes])

    @property
    def bias_instability(self) -> FloatArray:
        """(3,) B per axis [unit]."""
        return np.array([a.bias_instability for a in self.axes])

    @property
    def drift_sd(self) -> FloatArray:
        """(3,) sd of the Gauss-Markov in-run bias per axis [unit]."""
        return np.array([a.drift_sd for a in self.axes])

    @property
    def drift_tau(self) -> FloatArray:
        """(3,) its correlation time per axis [s], NaN where not resolved."""
        return np.array([a.drift_tau for a in self.axes])

    @property
    def rate_random_walk(self) -> FloatArray:
        """(3,) K per axis [unit/sqrt(s)], NaN where not visible."""
        return np.array([a.rate_random_walk for a in self.axes])

    def summary(self) -> str:
        """One line per axis: N, B (tau), K."""
        lines = []
        for name, a in zip("xyz", self.axes, strict=False):
            bound = "" if a.bias_instability_resolved else " (upper bound)"
            lines.append(
                f"{name}: N = {a.white_noise:.4g} {self.unit}/sqrt(Hz), "
                f"B = {a.bias_instability:.4g} {self.unit} at {a.bias_instability_tau:.3g} s"
                f"{bound}, K = {a.rate_random_walk:.4g} {self.unit}/sqrt(s), "
                f"drift {a.drift_sd:.4g} {self.unit} over "
                + (f"{a.drift_tau:.3g} s" if a.drift_resolved else "an unresolved time")
            )
        return "\n".join(lines)


def sample_rate(time: ArrayLike) -> float:
    """Sample rate [Hz] of a time column: 1 / median interval. ValueError if not increasing."""
    t = np.asarray(time, dtype=float)
    dt = np.diff(t)
    if t.ndim != 1 or t.size < 3 or not np.all(dt > 0):
        raise ValueError("time must be a strictly increasing (N,) array with N >= 3")
    return float(1.0 / np.median(dt))


def allan_deviation(
    values: ArrayLike,
    rate_hz: float,
    points_per_decade: int = 10,
    min_clusters: int = 10,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Overlapping Allan deviation of a rate-like signal (allantools ``oadev``, freq data).

    Parameters
    ----------
    values : (N,) float -- samples (rate, specific force ...), any unit.
    rate_hz : float -- sample rate [Hz].
    points_per_decade : int -- log-spaced averaging times per decade.
    min_clusters : int -- the longest averaging time is ``duration / min_clusters``.

    Returns
    -------
    taus (M,) s, adev (M,) unit, adev_err (M,) unit.
    """
    try:
        import allantools
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "noise characterisation needs allantools (pip install allantools)"
        ) from exc
    y = np.asarray(values, dtype=float)
    n = y.size
    duration = n / rate_hz
    tau0 = 1.0 / rate_hz
    tau_max = duration / min_clusters
    if tau_max <= tau0:
        raise ValueError(f"{n} samples are too few for an Allan deviation")
    m = np.unique(
        np.round(
            np.logspace(
                0,
                math.log10(tau_max / tau0),
                int(points_per_decade * math.log10(tau_max / tau0)) + 1,
            )
        ).astype(int)
    )
    taus, adev, err, _ = allantools.oadev(y, rate=rate_hz, data_type="freq", taus=m * tau0)
    keep = np.isfinite(adev) & (adev > 0)
    return (
        np.asarray(taus, dtype=float)[keep],
        np.asarray(adev, dtype=float)[keep],
        np.asarray(err, dtype=float)[keep],
    )


def _local_slopes(taus: FloatArray, adev: FloatArray) -> FloatArray:
    """Slope of log(adev) vs log(tau) at each point (centred differences, one-sided at ends)."""
    lt, la = np.log(taus), np.log(adev)
    return np.asarray(np.gradient(la, lt)) if taus.size > 1 else np.zeros_like(taus)


def gauss_markov_avar(taus: ArrayLike, sd: float, tau_c: float) -> FloatArray:
    """Allan variance of a stationary first-order Gauss-Markov process (unit^2).

    ``sd^2 (tau_c / tau)^2 (2 x - 3 + 4 e^-x - e^-2x)`` with ``x = tau / tau_c``: ``sd^2 2 tau /
    (3 tau_c)`` for ``tau << tau_c`` (a rate random walk of ``q = 2 sd^2 / tau_c``),
    ``2 sd^2 tau_c / tau`` for ``tau >> tau_c`` (white). IEEE Std 952-1997 Annex C.
    """
    t = np.asarray(taus, dtype=float)
    x = t / tau_c
    small = x < 1e-3  # the closed form cancels catastrophically; its Taylor series
    closed = 2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x)
    core = np.where(small, x**3 * (2.0 / 3.0 - x / 2.0), closed)
    return np.asarray(sd**2 * core / np.maximum(x, 1e-300) ** 2)


def fit_drift(
    taus: FloatArray, adev: FloatArray, duration: float, rate_hz: float, bias_instability: float
) -> tuple[float, float, bool]:
    """The in-run bias as a Gauss-Markov process from an Allan deviation curve.

    Returns ``(sd, tau_c, resolved)``; see the module docstring.
    """
    fallback = (FLICKER_FLOOR * bias_instability / GM_PEAK, math.nan, False)
    sel = taus >= DRIFT_FIT_MIN_SAMPLES / rate_hz
    if np.count_nonzero(sel) < 6:
        return fallback
    t, a = taus[sel], adev[sel]
    w = np.sqrt(duration / t)
    i_min = int(np.argmin(a))

    def fun(p: FloatArray) -> FloatArray:
        n_w, sd, tc = np.exp(p)
        model = n_w**2 / t + gauss_markov_avar(t, sd, tc)
        return np.asarray((0.5 * np.log(model) - np.log(a)) * w)

    n0 = float(a[0] * math.sqrt(t[0]))
    best = None
    # a few starts: the floor's minimum or the longest time as the peak (local minima exist)
    for tc0 in {float(t[i_min]) / GM_PEAK_TAU, float(t[-1]) / GM_PEAK_TAU, float(t[-1])}:
        p0 = np.log([n0, max(float(a[i_min]), 1e-300) / GM_PEAK, max(tc0, 1.0 / rate_hz)])
        try:
            res = least_squares(fun, p0, method="lm", max_nfev=400)
        except (ValueError, FloatingPointError):  # pragma: no cover - degenerate curve
            continue
        if np.all(np.isfinite(res.x)) and (best is None or res.cost < best.cost):
            best = res
    if best is None:
        return fallback
    n_w, sd, tc = (float(v) for v in np.exp(best.x))
    peak = GM_PEAK_TAU * tc
    resolved = bool(
        math.isfinite(sd)
        and math.isfinite(tc)
        and peak < t[-1] * 2.0 / 3.0
        and peak > t[0]
        and GM_PEAK * sd >= n_w / math.sqrt(peak)
    )
    return (sd, tc, True) if resolved else fallback


def _analyse_axis(
    taus: FloatArray, adev: FloatArray, err: FloatArray, duration: float, rate_hz: float
) -> AxisNoise:
    slopes = _local_slopes(taus, adev)
    i_min = int(np.argmin(adev))
    tau_min = float(taus[i_min])
    weights = duration / taus
    # white noise: slope -1/2 below a third of the minimum (all such points if that is empty)
    sel = (taus <= tau_min / 3.0) & (slopes >= -0.75) & (slopes <= -0.25)
    if not np.any(sel):
        sel = (slopes >= -0.75) & (slopes <= -0.25)
    if np.any(sel):
        logn = np.average(np.log(adev[sel]) + 0.5 * np.log(taus[sel]), weights=weights[sel])
        n_white = float(np.exp(logn))
        n_taus = np.array([taus[sel].min(), taus[sel].max()])
    else:
        n_white = float(adev[0] * math.sqrt(taus[0]))
        n_taus = np.array([taus[0], taus[0]])
    # the floor is reached unless the minimum is at the long end and still on the white line
    on_white_line = adev[i_min] < RESOLVED_FACTOR * n_white / math.sqrt(tau_min)
    resolved = not (tau_min >= taus[-1] / 3.0 and on_white_line)
    # rate random walk: slope +1/2 beyond the minimum, >= 3 consecutive points, after the
    # fitted white noise is taken out of the Allan variance
    k_rrw = math.nan
    k_taus = np.full(2, math.nan)
    beyond = np.arange(taus.size) > i_min
    excess = adev**2 - n_white**2 / taus
    ok = beyond & (excess > 0)
    rising = np.zeros(taus.size, dtype=bool)
    if np.count_nonzero(ok) >= 3:
        idx = np.flatnonzero(ok)
        s_ex = _local_slopes(taus[idx], np.sqrt(excess[idx]))
        rising[idx] = (s_ex >= 0.3) & (s_ex <= 0.7)
    best: tuple[int, int] | None = None
    start = None
    for i, flag in enumerate([*rising.tolist(), False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start >= 3 and (best is None or i - start > best[1] - best[0]):
                best = (start, i)
            start = None
    if best is not None:
        s = slice(*best)
        logk = np.average(0.5 * np.log(excess[s]) - 0.5 * np.log(taus[s] / 3.0), weights=weights[s])
        k_rrw = float(np.exp(logk))
        k_taus = np.array([taus[s].min(), taus[s].max()])
    b_inst = float(adev[i_min] / FLICKER_FLOOR)
    drift_sd, drift_tau, drift_ok = fit_drift(taus, adev, duration, rate_hz, b_inst)
    return AxisNoise(
        taus=taus,
        adev=adev,
        adev_err=err,
        white_noise=n_white,
        white_noise_taus=n_taus,
        bias_instability=b_inst,
        bias_instability_tau=tau_min,
        bias_instability_resolved=resolved,
        rate_random_walk=k_rrw,
        rate_random_walk_taus=k_taus,
        drift_sd=drift_sd,
        drift_tau=drift_tau,
        drift_resolved=drift_ok,
    )


def characterise_noise(
    time: ArrayLike | None,
    values: ArrayLike,
    rate_hz: float | None = None,
    unit: str = "",
    points_per_decade: int = 10,
    min_clusters: int = 10,
) -> NoiseReport:
    """Allan-deviation noise figures (N, B, K) per axis of a static recording.

    Parameters
    ----------
    time : (N,) float, s, or None
        Sample times; used for the rate when ``rate_hz`` is None. The samples are assumed
        evenly spaced (no gaps; jitter is ignored).
    values : (N, 3) float
        Static samples of one triad (gyroscope rad/s, accelerometer m/s^2, ...); the mean (and
        gravity) does not matter.
    rate_hz : float, optional, Hz
    unit : str
        Unit of ``values``, carried into the report.
    points_per_decade, min_clusters : int
        See :func:`allan_deviation`.

    Returns
    -------
    NoiseReport
        N [unit/sqrt(Hz)], B [unit], K [unit/sqrt(s)] per axis and the curves; see the
        module docstring for the estimators.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    if v.ndim != 2:
        raise ValueError(f"values must be (N, 3); got {v.shape}")
    if rate_hz is None:
        if time is None:
            raise ValueError("give the time column or rate_hz")
        rate_hz = sample_rate(time)
    duration = v.shape[0] / rate_hz
    axes = []
    for k in range(v.shape[1]):
        taus, adev, err = allan_deviation(v[:, k], rate_hz, points_per_decade, min_clusters)
        axes.append(_analyse_axis(taus, adev, err, duration, float(rate_hz)))
    return NoiseReport(tuple(axes), float(rate_hz), float(duration), unit)


def noise_parameters(
    acc: NoiseReport, gyro: NoiseReport, mag: NoiseReport | None = None
) -> NoiseParameters:
    """The figures as :class:`sweepmap.calibration.model.NoiseParameters` (for the file)."""
    return NoiseParameters(
        acc_noise_density=acc.white_noise,
        acc_bias_instability=acc.bias_instability,
        gyro_noise_density=gyro.white_noise,
        gyro_bias_instability=gyro.bias_instability,
        acc_bias_drift_sd=acc.drift_sd,
        acc_bias_drift_tau_s=acc.drift_tau,
        gyro_bias_drift_sd=gyro.drift_sd,
        gyro_bias_drift_tau_s=gyro.drift_tau,
        mag_noise_density=mag.white_noise if mag is not None else np.full(3, np.nan),
        duration_s=min(acc.duration_s, gyro.duration_s),
    )
