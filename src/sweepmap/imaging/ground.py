"""Ground balance: remove the soil's response and the detector's slow drift (imaging step 2).

A magnetic soil under a CW detector gives a signal along one direction of the I/Q plane, the
soil's phase (nearly real for a viscous, mostly in-phase soil; thesis section 5.1.3), whose
amplitude depends on the height of the head above the ground (and on its tilt). Professional
detectors ground-balance by cancelling the component along that phase; here the soil's
complex amplitude is modelled and subtracted instead, so a target whose phase is close to the
soil's keeps its imprint:

    s_k = c g(h_k, pitch_k, roll_k) + b(t_k) + target_k + noise_k,

with ``c`` one complex coefficient for the survey (``arg c`` is the soil phase), ``g`` the
height law and ``b(t)`` a slowly varying complex baseline -- the detector's drift and the
part of the soil level that does not vary with height, which a detector's auto-tune
(a running baseline) removes. Two height laws:

* ``"physics"``: ``g`` is the head's response to a uniform non-conducting magnetic
  half-space of unit susceptibility at that height and tilt (image method,
  :class:`sweepmap.physics.soil.SoilResponseTable`), real after removing the detector's
  phase; ``c exp(-i phase)`` is then the soil's apparent susceptibility ``2 chi / (2 + chi)``.
* ``"power"``: ``g = (h / h_ref)^(-p)`` with the exponent ``p`` fitted (``h_ref`` = 0.1 m);
  ``|c|`` is the soil signal at 0.1 m.

The baseline is a linear B-spline in time (knots every ``drift_knot_s``) with a light penalty
on its second differences, so it cannot follow the sweeps (about 1 s) but follows the
Gauss-Markov drift (30 s correlation in the simulator). Targets and markers are outliers:
the fit is iterated with sigma clipping of the complex residual (scale from its median,
``clip_sigma``), and the rejected samples are padded in time by ``outlier_pad_s`` so that the
wings of imprints do not bias the fit.

What is removed (documented in docs/imaging.md): the fitted soil ``c g(h, pitch, roll)`` and
the baseline ``b(t)``. What remains of the soil is its lateral heterogeneity (a 10 %
susceptibility variation gives 10 % of the soil signal), the effect of height errors, and
anything the half-space model does not describe (surface slope, conductivity).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize_scalar

from sweepmap import rotations
from sweepmap.physics.head import DoubleDHead, at_frequency, detector_output
from sweepmap.physics.soil import SoilResponseTable
from sweepmap.types import ComplexArray, FloatArray, PositionedSamples

__all__ = ["POWER_REFERENCE_HEIGHT_M", "GroundBalance", "balance_carriers"]

#: Reference height of the power-law height model [m].
POWER_REFERENCE_HEIGHT_M = 0.10

_LN2 = math.log(2.0)


def _hat_basis(t: FloatArray, knots: FloatArray) -> sp.csr_matrix:
    """(N, K) sparse linear B-spline (hat function) basis; constant beyond the end knots."""
    k = knots.size
    if k == 1:
        return sp.csr_matrix(np.ones((t.size, 1)))
    tc = np.clip(t, knots[0], knots[-1])
    i = np.clip(np.searchsorted(knots, tc, side="right") - 1, 0, k - 2)
    u = (tc - knots[i]) / (knots[i + 1] - knots[i])
    rows = np.repeat(np.arange(t.size), 2)
    cols = np.stack([i, i + 1], axis=1).ravel()
    vals = np.stack([1.0 - u, u], axis=1).ravel()
    return sp.csr_matrix((vals, (rows, cols)), shape=(t.size, k))


def _finite_quat(quat_nb: FloatArray) -> FloatArray:
    """Quaternions with non-finite rows replaced by the identity (level head)."""
    bad = ~np.all(np.isfinite(quat_nb), axis=1)
    return np.where(bad[:, None], np.array([1.0, 0.0, 0.0, 0.0]), quat_nb)


def _horizontal_speed(samples: PositionedSamples) -> FloatArray:
    """(N,) horizontal coil-centre speed [m/s] by central differences (NaN where unknown)."""
    if samples.time.size < 2:
        return np.zeros(samples.time.size)
    v = np.gradient(samples.position_n[:, :2], samples.time, axis=0)
    return np.asarray(np.hypot(v[:, 0], v[:, 1]))


def _robust_sigma(residual: ComplexArray) -> float:
    """Per-component 1-sigma of a complex residual from the median of ``|r|^2``
    (``|r|^2 / sigma^2`` is chi-square with 2 degrees of freedom, median ``2 ln 2``)."""
    if residual.size == 0:
        return math.nan
    return float(math.sqrt(np.median(np.abs(residual) ** 2) / (2.0 * _LN2)))


class GroundBalance:
    """Fit the soil's response and the drift on a survey and remove them.

    Parameters
    ----------
    height_model : {"physics", "power"}
        Height law of the soil signal (module docstring). "physics" needs the head in
        :meth:`fit`.
    clip_sigma : float
        Samples whose complex residual exceeds ``clip_sigma * sqrt(2) * sigma`` (sigma the
        robust per-component scale, so ``sqrt(2) sigma`` is the RMS of a complex Gaussian)
        are excluded from the next iteration; for Gaussian noise this rejects
        ``exp(-clip_sigma^2)`` of the samples.
    drift_knot_s : float, s
        Knot spacing of the baseline spline.
    smoothing : float
        Weight of the baseline's second-difference penalty relative to the mean data weight
        of a knot.
    outlier_pad_s : float, s
        Rejected samples also reject their neighbours within this time.
    max_iter : int
        Maximum sigma-clipping iterations.
    min_speed : float, m/s
        Samples with a slower horizontal coil-centre speed are not used in the fit: over a
        static head a target's signal is indistinguishable from drift (a detector's
        auto-tune would null it too), so the baseline is not estimated there; it is held
        constant before the first and after the last moving sample.
    mode : {"subtract", "project"}
        "subtract" removes the fitted soil and baseline; "project" also removes what is left
        along the soil phase (the classic ground balance: no soil component survives, but
        neither does the component of a target along the soil phase).
    power_bounds : (float, float)
        Search interval of the exponent ``p`` of the power law.
    start_quantile : float
        The first iteration fits the samples whose deviation from the survey's median is
        below this quantile (targets and markers only add signal; starting from all samples
        lets imprints that cover most of a pinpoint survey capture the clipping).
    max_soil_phase : float or None, rad
        The soil's phase relative to the detector's is kept within +-this (15 deg): a
        non-conducting magnetic soil responds nearly in phase (its viscous loss gives a lag of
        a few degrees; thesis section 5.1.3), while imprints of targets and markers that
        capture the fit pull it anywhere (measured on the pinpoint preset: -109 deg, against
        the soil's -0.8 deg). None: free.
    min_inlier_fraction : float
        When fewer of the samples than this end as inliers, the imprints cover most of the
        survey (pinpoint sweeps over a few objects) and the soil cannot be told from them:
        the soil term is not removed (``soil_estimated_`` False; the baseline still is).
        Measured on pinpoint sessions: 28-44 % inliers, where a fitted soil was up to twice
        the true soil's error; on soil alone 85 %.

    Attributes
    ----------
    soil_coefficient_ : complex -- ``c`` (V per unit ``g``).
    soil_phase_ : float, rad -- ``arg c``, the soil's direction in the I/Q plane (NaN when
        not estimated).
    soil_estimated_ : bool -- False when too few samples were target-free to fit the soil
        (``min_inlier_fraction``); the soil term is then 0.
    height_coefficients_ : (k,) float -- physics: ``[|chi_app|]``; power: ``[a, p]`` with
        ``a`` the soil amplitude [V] at 0.1 m.
    soil_susceptibility_ : complex or None -- physics: apparent susceptibility
        ``2 chi / (2 + chi)`` (SI); None for the power law.
    baseline_time_ : (K,) float, s -- knots of the baseline.
    baseline_ : (K,) complex, V -- baseline at the knots.
    noise_sd_v_ : float, V -- robust per-component sd of the final residual.
    inlier_ : (N,) bool -- samples of the fitted container used in the final fit.
    soil_rms_v_ : float, V -- RMS of ``|s - median(s)|`` over the inliers before balance.
    residual_soil_v_ : float, V -- RMS of the balanced signal over the inliers.
    n_iter_ : int
    table_ : SoilResponseTable or None
    """

    def __init__(
        self,
        height_model: Literal["physics", "power"] = "physics",
        clip_sigma: float = 3.0,
        drift_knot_s: float = 5.0,
        smoothing: float = 1e-3,
        outlier_pad_s: float = 0.1,
        max_iter: int = 15,
        min_speed: float = 0.05,
        mode: Literal["subtract", "project"] = "subtract",
        power_bounds: tuple[float, float] = (0.5, 6.0),
        start_quantile: float = 0.5,
        max_soil_phase: float | None = math.radians(15.0),
        min_inlier_fraction: float = 0.5,
    ) -> None:
        self.height_model = height_model
        self.clip_sigma = clip_sigma
        self.drift_knot_s = drift_knot_s
        self.smoothing = smoothing
        self.outlier_pad_s = outlier_pad_s
        self.max_iter = max_iter
        self.min_speed = min_speed
        self.mode = mode
        self.power_bounds = power_bounds
        self.start_quantile = start_quantile
        self.max_soil_phase = max_soil_phase
        self.min_inlier_fraction = min_inlier_fraction

    # ----------------------------------------------------------------------------------------
    def _shape(
        self, height: FloatArray, quat_nb: FloatArray, exponent: float | None = None
    ) -> FloatArray:
        """Height law ``g`` at the given poses (NaN heights give NaN)."""
        if self.height_model == "physics":
            table = self.table_
            assert table is not None
            _, pitch, roll = rotations.to_euler(_finite_quat(quat_nb))
            g = detector_output(
                table.head, table.unit_emf(np.nan_to_num(height, nan=0.1), pitch, roll)
            )
            g = np.real(g * np.exp(-1j * table.head.config.phase))
            return np.where(np.isfinite(height), g, np.nan)
        p = self.exponent_ if exponent is None else exponent
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(np.maximum(height, 1e-3) / POWER_REFERENCE_HEIGHT_M) ** (-p)

    def _physical(self, c: complex, head: DoubleDHead | None) -> complex:
        """``c`` with its soil phase (relative to the detector's phase) clamped to
        ``+-max_soil_phase``: the nearest point of that wedge (0 when it is opposite)."""
        assert self.max_soil_phase is not None
        ref = head.config.phase if head is not None else 0.0
        rel = c * np.exp(-1j * ref)
        lim = float(self.max_soil_phase)
        ang = float(np.angle(rel))
        if abs(ang) <= lim:
            return c
        edge = math.copysign(lim, ang)
        mag = abs(rel) * math.cos(ang - edge)
        return complex(max(mag, 0.0) * np.exp(1j * (edge + ref)))

    def _solve(
        self, g: FloatArray, hats: sp.csr_matrix, y: ComplexArray, w: FloatArray
    ) -> tuple[complex, ComplexArray, float]:
        """Weighted penalised least squares of ``y = c g + hats b``; returns c, b, RSS."""
        a = sp.hstack([sp.csr_matrix(g[:, None]), hats]).tocsr()
        aw = a.multiply(w[:, None]).tocsr()
        ata = (aw.T @ a).toarray()
        k = hats.shape[1]
        if k >= 3:
            d = np.diff(np.eye(k), 2, axis=0)
            lam = self.smoothing * max(float(np.mean(np.diag(ata)[1:])), 1e-30)
            ata[1:, 1:] += lam * (d.T @ d)
        ata[np.diag_indices_from(ata)] += 1e-12 * max(float(np.max(np.diag(ata))), 1e-30)
        rhs = np.asarray(aw.T @ y.real) + 1j * np.asarray(aw.T @ y.imag)
        x = np.linalg.solve(ata, rhs.real) + 1j * np.linalg.solve(ata, rhs.imag)
        r = y - (a @ x.real + 1j * (a @ x.imag))
        return complex(x[0]), x[1:], float(np.sum(w * np.abs(r) ** 2))

    def fit(self, samples: PositionedSamples, head: DoubleDHead | None = None) -> GroundBalance:
        """Estimate the soil and the baseline from the positioned samples of a survey.

        Parameters
        ----------
        samples : PositionedSamples
            Not yet ground-balanced. Only samples with ``flag == 0`` and a finite height
            are used.
        head : DoubleDHead, optional
            Required for ``height_model="physics"``.

        Returns
        -------
        self
        """
        if samples.ground_balanced:
            raise ValueError("the samples are already ground-balanced")
        if self.height_model not in ("physics", "power"):
            raise ValueError(f"height_model {self.height_model!r} is not 'physics' or 'power'")
        if self.mode not in ("subtract", "project"):
            raise ValueError(f"mode {self.mode!r} is not 'subtract' or 'project'")
        self.table_: SoilResponseTable | None = None
        self.exponent_ = float("nan")
        if self.height_model == "physics":
            if head is None:
                raise ValueError("height_model='physics' needs the head")
            self.table_ = SoilResponseTable.for_head(head)

        use = samples.positioned & np.isfinite(samples.height)
        use &= _horizontal_speed(samples) >= self.min_speed
        idx = np.flatnonzero(use)
        if idx.size < 20:
            raise ValueError("fewer than 20 moving, positioned samples to fit the balance on")
        t = samples.time[idx]
        y = samples.signal[idx]
        h = samples.height[idx]
        q = samples.quat_nb[idx]
        n_knots = max(1, math.ceil((t[-1] - t[0]) / self.drift_knot_s) + 1)
        knots = np.linspace(t[0], t[-1], n_knots) if n_knots > 1 else np.array([t[0]])
        hats = _hat_basis(t, knots)
        g_phys = self._shape(h, q) if self.height_model == "physics" else None
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        pad = round(self.outlier_pad_s / dt)

        # start from the quieter half of the survey: targets and markers only add signal, so
        # when they cover most of it (pinpoint sweeps over a few objects) an all-samples
        # start locks the clipping onto them
        dev = np.abs(y - (np.median(y.real) + 1j * np.median(y.imag)))
        inlier = dev <= np.quantile(dev, self.start_quantile)
        c, b, sigma = 0.0j, np.zeros(n_knots, complex), float("nan")
        g = np.ones(idx.size)
        n_iter = 0
        for _ in range(self.max_iter):
            n_iter += 1
            w = inlier.astype(float)
            if g_phys is not None:
                g = g_phys
            else:

                def rss(p: float, w: FloatArray = w) -> float:
                    return self._solve(self._shape(h, q, p), hats, y, w)[2]

                res = minimize_scalar(
                    rss, bounds=self.power_bounds, method="bounded", options={"xatol": 1e-3}
                )
                self.exponent_ = float(res.x)
                g = self._shape(h, q)
            c, b, _ = self._solve(g, hats, y, w)
            if self.max_soil_phase is not None:
                c_ok = self._physical(c, head)
                if c_ok != c:  # keep the soil physical, refit the baseline with it
                    c = c_ok
                    _, b, _ = self._solve(np.zeros_like(g), hats, y - c * g, w)
            r = y - c * g - hats @ b
            sigma = _robust_sigma(r[inlier])
            bad = np.abs(r) > self.clip_sigma * math.sqrt(2.0) * sigma
            if pad > 0 and bad.any():
                kernel = np.ones(2 * pad + 1)
                bad = np.convolve(bad.astype(float), kernel, mode="same") > 0
            new = ~bad
            if np.array_equal(new, inlier):
                break
            if new.sum() < 20:
                # the clipping (with its padding) took nearly every sample: a survey made
                # mostly of imprints; keep the last set rather than fit on nothing
                break
            inlier = new

        self.soil_estimated_ = bool(inlier.mean() >= self.min_inlier_fraction)
        if not self.soil_estimated_:
            # imprints cover most of the survey: soil and targets cannot be told apart from
            # it, so only the baseline is removed (the inversion fits the soil locally)
            c = 0.0j
            w = inlier.astype(float)
            _, b, _ = self._solve(np.zeros_like(g), hats, y, w)
        self.soil_coefficient_ = complex(c)
        self.soil_phase_ = float(np.angle(c)) if self.soil_estimated_ else math.nan
        self.baseline_time_ = knots
        self.baseline_ = np.asarray(b, complex)
        self.noise_sd_v_ = sigma
        self.n_iter_ = n_iter
        if self.height_model == "physics":
            assert self.table_ is not None
            chi = complex(c * np.exp(-1j * self.table_.head.config.phase))
            self.soil_susceptibility_: complex | None = chi
            self.height_coefficients_ = np.array([abs(chi)])
        else:
            self.soil_susceptibility_ = None
            self.height_coefficients_ = np.array([abs(c), self.exponent_])
        full = np.zeros(samples.time.size, dtype=bool)
        full[idx[inlier]] = True
        self.inlier_ = full
        r = y - c * g - hats @ b
        raw = y[inlier] - np.median(y[inlier].real) - 1j * np.median(y[inlier].imag)
        self.soil_rms_v_ = float(np.sqrt(np.mean(np.abs(raw) ** 2)))
        self.residual_soil_v_ = float(np.sqrt(np.mean(np.abs(r[inlier]) ** 2)))
        self._median_height = float(np.median(h))
        return self

    def height_law(self, samples: PositionedSamples) -> FloatArray:
        """The fitted height law ``g(h, pitch, roll)`` at the samples (N,), NaN where the
        height is unknown: the soil signal is ``soil_coefficient_ * g``."""
        return self._shape(samples.height, samples.quat_nb)

    def soil_signal(self, samples: PositionedSamples) -> ComplexArray:
        """The fitted soil ``c g`` [V] at the samples' poses (at the survey's median height
        and level where the height or attitude is unknown)."""
        h = np.where(np.isfinite(samples.height), samples.height, self._median_height)
        q = _finite_quat(samples.quat_nb)
        return np.asarray(self.soil_coefficient_ * self._shape(h, q))

    def baseline(self, time: FloatArray) -> ComplexArray:
        """The fitted baseline ``b(t)`` [V] (constant beyond the fitted span)."""
        hats = _hat_basis(np.asarray(time, float), self.baseline_time_)
        return np.asarray(hats @ self.baseline_)

    def transform(self, samples: PositionedSamples) -> PositionedSamples:
        """Remove the fitted soil and baseline from every sample.

        Parameters
        ----------
        samples : PositionedSamples
            Not yet ground-balanced (usually those :meth:`fit` saw).

        Returns
        -------
        PositionedSamples
            Same rows, ``signal`` balanced, ``ground_balanced`` True.
        """
        if samples.ground_balanced:
            raise ValueError("the samples are already ground-balanced")
        out = samples.signal - self.soil_signal(samples) - self.baseline(samples.time)
        if self.mode == "project":
            u = np.exp(1j * self.soil_phase_)
            out = out - np.real(out * np.conj(u)) * u
        return replace(samples, signal=np.asarray(out, complex), ground_balanced=True)

    def fit_transform(
        self, samples: PositionedSamples, head: DoubleDHead | None = None
    ) -> PositionedSamples:
        """:meth:`fit` then :meth:`transform` on the same samples."""
        return self.fit(samples, head).transform(samples)


def balance_carriers(
    samples: PositionedSamples,
    balanced: PositionedSamples,
    head: DoubleDHead | None,
    params: dict[str, object] | None = None,
) -> tuple[PositionedSamples, dict[float, GroundBalance]]:
    """Ground-balance every extra carrier of a multi-tone detector on its own.

    A viscous soil's response changes with frequency (its in-phase part falls by a few per
    cent per decade, :func:`sweepmap.physics.soil.soil_susceptibility`) and so does the
    detector's drift, so each carrier gets its own :class:`GroundBalance` -- the same settings,
    fitted on that carrier's samples with the head driven at that carrier
    (:func:`sweepmap.physics.head.at_frequency`).

    Parameters
    ----------
    samples : PositionedSamples
        Not ground-balanced, with ``carriers``.
    balanced : PositionedSamples
        The same rows with the main carrier balanced (``GroundBalance.transform``).
    head : DoubleDHead or None
        The head at the main carrier (None: the "power" height law is required).
    params : dict or None
        :class:`GroundBalance` settings (None: the defaults).

    Returns
    -------
    balanced : PositionedSamples
        ``balanced`` with every carrier balanced.
    balances : dict of carrier [Hz] -> fitted GroundBalance
    """
    fits: dict[float, GroundBalance] = {}
    carriers: dict[float, ComplexArray] = {}
    for freq in sorted(samples.carriers):
        gb = GroundBalance(**(params or {}))  # type: ignore[arg-type]
        head_f = None if head is None else at_frequency(head, freq)
        one = samples.carrier(freq)
        carriers[freq] = gb.fit(one, head_f).transform(one).signal
        fits[freq] = gb
    return replace(balanced, carriers=carriers), fits
