"""Threat discrimination: features of the dipole inversion, a calibrated p_threat, categories.

The inversion of each target's imprint (another module of this stage) gives an isotropic
complex polarizability ``M`` [m^3] at the detector frequency, principal moments when a
tensor fit was possible, and the SNR. Their discriminating content (thesis section 5.1.4:
"a discrimination ability of metal detectors mainly depends on the level of output signal
amplitude and its phase shift which are affected by the conductivity and permeability of a
detected object. Furthermore, a lateral and vertical profiles also have to be taken into
account"; section 5.1.1 on a priori information about the buried objects) is summarised in
four features (:class:`TargetFeatures`):

* ``log10_m`` -- ``log10 |M|``: size (volume times a material factor);
* ``phase`` -- ``arg M`` [rad], wrapped to ``[-3 pi / 2, pi / 2)`` so that the good conductors
  near ``-pi`` stay continuous: material (~0 for a permeable, resistive steel; towards ``-pi``
  for a good non-ferrous conductor; about ``-pi / 2`` at the induction peak of foil);
* ``elongation`` -- ``log10(|p1| / |p2|)`` of the principal moments (largest first): a
  prolate pin or nail;
* ``flatness`` -- ``log10(|p2| / |p3|)``: a flat fragment or foil. Both NaN without a tensor fit.

:class:`ThreatClassifier` learns, per library item (:mod:`sweepmap.targets.library`), the
distribution of these features from draws through the physics -- random sizes and
proportions within the item's ranges, random orientations, the moment tensor of
:mod:`sweepmap.physics.objects` and the isotropic fit that the head's own fields make of it
(:func:`isotropic_fit_weights`) -- as a Gaussian kernel density. A target's measurement
noise (:class:`MeasurementNoise`, a function of its SNR) is convolved into every kernel, so
the same model gives calibrated probabilities at any SNR. ``p_threat`` is the Bayes
posterior with the class prior ``threat_prior``.

The safety rule: "likely-clutter" only when ``p_threat < clutter_threshold_``, the largest
threshold that leaves at least ``target_recall`` of held-out threat draws at or above it at
every SNR of the characterisation range, with and without a tensor fit (the calibration
draws are split into the lower and upper half of their SNR range, with and without the shape
features, and the threshold is the smallest of the four; ``recall_confidence`` makes it
conservative in the Clopper-Pearson sense). Targets whose features lie outside the library
(:meth:`ThreatClassifier.known`) are never released, whatever their ``p_threat``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Final

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats
from scipy.special import logsumexp

from sweepmap.conventions import DEG, MATERIAL_CLASSES, TARGET_CATEGORIES
from sweepmap.physics.head import build_head, coil_fields_b
from sweepmap.targets.library import Library, load_library
from sweepmap.types import HeadConfig

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]

__all__ = [
    "FEATURE_NAMES",
    "Classification",
    "MeasurementNoise",
    "TargetFeatures",
    "ThreatClassifier",
    "clopper_pearson",
    "features_from_inversion",
    "features_from_tensors",
    "isotropic_fit_weights",
    "isotropic_moments",
    "spectral_features",
    "wrap_phase",
]

FEATURE_NAMES: Final = ("log10_m", "phase", "elongation", "flatness")
DIG, CANNOT_DECIDE, LIKELY_CLUTTER, CANNOT_ANALYSE = (
    TARGET_CATEGORIES[0],
    TARGET_CATEGORIES[1],
    TARGET_CATEGORIES[2],
    TARGET_CATEGORIES[3],
)
#: Shape ratios are clipped at this many decades: a tensor fit of real data does not resolve
#: a foil's in-plane moments (exactly zero in the thin-disc limit) better than that.
MAX_SHAPE_DECADES: Final = 2.0


def wrap_phase(phase: ArrayLike) -> FloatArray:
    """Phase [rad] wrapped to ``[-3 pi / 2, pi / 2)`` (continuous through ``-pi``).

    Passive objects have ``Im M <= 0`` (phase in ``[-pi, 0]``); the margins keep noisy
    estimates on the side they belong to.
    """
    p = np.asarray(phase, dtype=float)
    return np.asarray(np.mod(p + 1.5 * math.pi, 2.0 * math.pi) - 1.5 * math.pi)


@dataclass(frozen=True)
class TargetFeatures:
    """Discrimination features of N targets (see the module docstring).

    Attributes
    ----------
    log10_m : (N,) float -- ``log10 |M|``, M in m^3.
    phase : (N,) float, rad -- ``arg M`` wrapped to ``[-3 pi / 2, pi / 2)``.
    elongation : (N,) float -- ``log10(|p1| / |p2|)``, NaN without a tensor fit.
    flatness : (N,) float -- ``log10(|p2| / |p3|)``, NaN without a tensor fit.
    snr : (N,) float -- peak amplitude over the noise.
    spectral : (N, 2C) float or None -- per extra carrier of a multi-tone survey,
        ``log10 |M_c / M_0|`` and ``arg(M_c / M_0)``
        (:func:`sweepmap.targets.spectral.spectral_features`); NaN where a carrier was not
        fitted; None for a single-frequency survey.
    carrier_snr : (N, C) float or None -- the SNR of each spectral ratio ``M_c / M_0``:
        ``1 / sqrt(1 / snr_c^2 + 1 / snr_0^2)`` of the two fixed-position fits
        (:attr:`sweepmap.targets.spectral.CarrierMoments.ratio_snr`).
    """

    log10_m: FloatArray
    phase: FloatArray
    elongation: FloatArray
    flatness: FloatArray
    snr: FloatArray
    spectral: FloatArray | None = None
    carrier_snr: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.log10_m)

    @property
    def n_carriers(self) -> int:
        """Number of extra carriers C with spectral features (0 for a single frequency)."""
        return 0 if self.spectral is None else self.spectral.shape[1] // 2

    def matrix(self) -> FloatArray:
        """(N, 4 + 2C) float: the features in :data:`FEATURE_NAMES` order, then ``spectral``."""
        base = np.stack([self.log10_m, self.phase, self.elongation, self.flatness], axis=1)
        if self.spectral is None:
            return base
        spec = self.spectral.reshape(len(base), self.spectral.shape[-1])
        return np.concatenate([base, spec], axis=1)

    def base_only(self) -> TargetFeatures:
        """The same targets with the spectral features missing (NaN): what the novelty test
        scores (see :meth:`ThreatClassifier.known`)."""
        if self.spectral is None:
            return self
        return dataclasses.replace(self, spectral=np.full_like(self.spectral, np.nan))

    def select(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> TargetFeatures:
        """The features of ``rows`` (mask or indices)."""
        return TargetFeatures(
            self.log10_m[rows],
            self.phase[rows],
            self.elongation[rows],
            self.flatness[rows],
            self.snr[rows],
            None if self.spectral is None else self.spectral[rows],
            None if self.carrier_snr is None else self.carrier_snr[rows],
        )


def _shape_features(principal: ComplexArray) -> tuple[FloatArray, FloatArray]:
    a = np.abs(np.asarray(principal, dtype=complex))
    a = -np.sort(-a, axis=-1)  # largest first, whatever order was given
    floor = a[..., 0] * 10.0**-MAX_SHAPE_DECADES
    with np.errstate(divide="ignore", invalid="ignore"):
        p2 = np.maximum(a[..., 1], floor)
        p3 = np.maximum(a[..., 2], floor)
        return np.log10(a[..., 0] / p2), np.log10(p2 / p3)


def features_from_inversion(
    polarizability: ArrayLike,
    principal: ArrayLike | None,
    snr: ArrayLike,
    spectral: ArrayLike | None = None,
    carrier_snr: ArrayLike | None = None,
) -> TargetFeatures:
    """Features of inverted targets.

    Parameters
    ----------
    polarizability : (N,) complex, m^3 -- isotropic ``M`` at the detector frequency.
    principal : (N, 3) complex, m^3, or None -- principal moments; rows with any NaN (no
        tensor fit) give NaN shape features.
    snr : (N,) float
    spectral : (N, 2C) float or None -- :func:`sweepmap.targets.spectral.spectral_features`.
    carrier_snr : (N, C) float or None -- required with ``spectral``.
    """
    m = np.atleast_1d(np.asarray(polarizability, dtype=complex))
    n = len(m)
    if principal is None:
        elong = flat = np.full(n, np.nan)
    else:
        p = np.asarray(principal, dtype=complex).reshape(n, 3)
        elong, flat = _shape_features(p)
        bad = ~np.all(np.isfinite(p), axis=1)
        elong, flat = np.where(bad, np.nan, elong), np.where(bad, np.nan, flat)
    with np.errstate(divide="ignore"):
        log_m = np.log10(np.abs(m))
    spec = csnr = None
    if spectral is not None:
        spec = np.asarray(spectral, dtype=float)
        spec = spec.reshape(n, spec.shape[-1])
        if carrier_snr is None:
            raise ValueError("carrier_snr is required with spectral features")
        csnr = np.asarray(carrier_snr, dtype=float).reshape(n, spec.shape[1] // 2)
    return TargetFeatures(
        log_m,
        wrap_phase(np.angle(m)),
        elong,
        flat,
        np.broadcast_to(np.asarray(snr, dtype=float), (n,)).copy(),
        spec,
        csnr,
    )


def spectral_features(moment_main: ComplexArray, moment: ComplexArray) -> FloatArray:
    """Per extra carrier, the complex spectral ratio ``M_c / M_0``: ``log10 |M_c / M_0|`` and
    ``arg(M_c / M_0)`` (wrapped to ``(-pi, pi]``).

    Both parts are ratios, so a real geometry factor common to the carriers cancels, its sign
    included: a fixed-position isotropic fit of an elongated object can report a negative
    moment (the sweeps weight its axes unevenly), at every carrier alike; ``arg M_c`` alone
    would then be off by pi for that reason only.

    Parameters
    ----------
    moment_main : (N,) complex, m^3 -- moment at the main carrier.
    moment : (N, C) complex, m^3 -- moments at the extra carriers.

    Returns
    -------
    (N, 2C) float -- columns ``ratio_1, phase_1, ratio_2, phase_2, ...``; NaN where a moment
    is missing or zero.
    """
    m0 = np.atleast_1d(np.asarray(moment_main, complex))
    mc = np.asarray(moment, complex)
    mc = mc.reshape(len(m0), mc.shape[-1] if mc.ndim == 2 else 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = mc / m0[:, None]
        ratio = np.log10(np.abs(r))
    phase = np.angle(r)
    bad = ~np.isfinite(ratio) | ~np.isfinite(r)
    ratio = np.where(bad, np.nan, ratio)
    phase = np.where(bad, np.nan, phase)
    out = np.empty((len(m0), 2 * mc.shape[1]))
    out[:, 0::2] = ratio
    out[:, 1::2] = phase
    return out


def isotropic_moments(weights: FloatArray, moment_n: ComplexArray) -> ComplexArray:
    """(F, N) complex, m^3: what a fixed-position isotropic fit reports of N tensors seen at F
    frequencies, ``sum_ij W_ij M_ij`` (:func:`isotropic_fit_weights`).

    Parameters
    ----------
    weights : (N, 3, 3) float -- the fit weights of each instance.
    moment_n : (F, N, 3, 3) complex, m^3 -- the instances' tensors at each frequency.
    """
    return np.asarray(np.einsum("nij,fnij->fn", weights, moment_n))


def features_from_tensors(
    moment_n: ComplexArray, principal: ComplexArray, weights: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Noise-free features of tensors as an isotropic fit and as a tensor fit see them.

    An isotropic fit reports the orientation-dependent ``sum_ij W_ij M_ij``
    (:func:`isotropic_fit_weights`); a tensor fit reports ``trace(M) / 3`` (the mean of the
    principal moments, orientation-free) and the shape.

    Parameters
    ----------
    moment_n : (N, 3, 3) complex, m^3 -- tensors in site axes.
    principal : (N, 3) complex, m^3 -- their principal moments.
    weights : (N, 3, 3) or (3, 3) float -- :func:`isotropic_fit_weights` for each instance.

    Returns
    -------
    iso : (N, 4) float -- ``log10_m``, ``phase`` of the isotropic fit, NaN shape.
    tensor : (N, 4) float -- ``log10_m``, ``phase`` of ``trace / 3``, elongation, flatness.
    """
    m_iso = np.einsum("nij,nij->n", np.broadcast_to(weights, moment_n.shape), moment_n)
    m_tr = np.trace(moment_n, axis1=1, axis2=2) / 3.0
    elong, flat = _shape_features(principal)
    nan = np.full(len(m_iso), np.nan)
    iso = np.stack([np.log10(np.abs(m_iso)), wrap_phase(np.angle(m_iso)), nan, nan], axis=1)
    ten = np.stack([np.log10(np.abs(m_tr)), wrap_phase(np.angle(m_tr)), elong, flat], axis=1)
    return iso, ten


def isotropic_fit_weights(
    head_config: HeadConfig | None,
    distances_m: ArrayLike,
    extent_m: float = 0.20,
    step_m: float = 0.01,
) -> FloatArray:
    """How an isotropic dipole fit sees an anisotropic object: ``M_fit = sum_ij W_ij M_ij``.

    A least-squares isotropic fit ``m`` of the imprint ``d_n = c h_R . M . h_T`` of a tensor
    ``M`` with the isotropic model ``g_n = c h_R . h_T`` over a scan gives
    ``m = sum_n g_n d_n / sum_n g_n^2``, i.e. a weighted sum of the tensor's components with
    ``W_ij = sum_n g_n h_R,i h_T,j / sum_n g_n^2`` (``trace W = 1``: an isotropic object is
    recovered exactly). The scan is a square grid of head positions over the object, head
    level; W is averaged over four head headings (0, 90, 180, 270 deg) so that it does not
    depend on the sweep direction. Position errors of the fit are not modelled.

    Parameters
    ----------
    head_config : HeadConfig or None -- the head (None: the default ATMID head).
    distances_m : (D,) float, m -- coil plane to object centre.
    extent_m, step_m : float, m -- half-width and step of the scan grid.

    Returns
    -------
    (D, 3, 3) float -- W in site axes (easting, northing, upward).
    """
    head = build_head(head_config or HeadConfig())
    n = round(extent_m / step_m)
    g = np.arange(-n, n + 1) * step_m
    xx, yy = np.meshgrid(g, g)
    dist = np.atleast_1d(np.asarray(distances_m, dtype=float))
    out = np.empty((len(dist), 3, 3))
    for k, z in enumerate(dist):
        pts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, -z)], axis=1)
        h_t, h_r = coil_fields_b(head, pts)
        cpl = np.einsum("ni,ni->n", h_r, h_t)
        w_b = np.einsum("n,ni,nj->ij", cpl, h_r, h_t) / np.sum(cpl**2)
        w = np.zeros((3, 3))
        for yaw in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi):
            c, s = math.cos(yaw), math.sin(yaw)
            r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            w += r @ w_b @ r.T / 4.0
        out[k] = w
    return out


@dataclass(frozen=True)
class MeasurementNoise:
    """1-sigma errors of the features as a function of SNR: ``sqrt(sys^2 + (rand / SNR)^2)``.

    The random terms follow from a complex estimate of relative error ``~ rand / SNR``; the
    systematic floors stand for what SNR does not average away: the depth error of the
    inversion (|M| scales steeply with the distance it is fitted at), head calibration,
    residual soil signal and the phase calibration of the detector. They are model
    assumptions, to be checked against the inversion's own sigmas on simulated data.

    Attributes
    ----------
    log10_m_sys : float, decades (0.08 = 20 %).
    log10_m_rand : float -- relative error of |M| at SNR 1.
    phase_sys : float, rad (2 deg).
    phase_rand : float, rad at SNR 1.
    shape_sys : float, decades -- of elongation and flatness.
    shape_rand : float, decades at SNR 1 (a tensor fit is much noisier than an isotropic one).
    ratio_sys : float, decades -- of the spectral ``log10 |M_c / M_0|``: the relative gain
        calibration of two carriers (the depth error cancels in the ratio). The spectral
        phase ``arg(M_c / M_0)`` has ``phase_sys``.
    spectral_rand : float -- relative error of a spectral ratio ``M_c / M_0`` at a ratio SNR
        of 1 (:meth:`spectral_sd`). The ratio SNR is peak amplitude over the larger of the
        white noise and the fit residual (:mod:`sweepmap.targets.spectral`), and the residual
        of a fixed-position isotropic fit is model error, correlated over the imprint: it
        does not average down over the samples as white noise would. Measured on a simulated
        multi-tone clutter field (120 items, independent of the benchmark's: item seed 11,
        session seeds 5000-5119; 264 ratios against the objects' true spectra;
        ``python benchmarks/spectral_bench.py --calibrate``): RMS of the relative error times
        the ratio SNR 1.76 (magnitude) and 1.63 (phase), median absolute 0.78 and 0.67;
        2.0 covers the RMS of both.
    carrier_floor : float -- relative residual of a carrier's fixed-position isotropic fit
        that no SNR removes (an anisotropic object seen as isotropic, smooth clutter): the
        carrier SNR of a library draw is ``1 / sqrt((1 / snr_c)^2 + carrier_floor^2)``, as the
        inversion measures it against its residual (:mod:`sweepmap.targets.spectral`). On
        simulated surveys strong spheres reached carrier SNRs of 40-60 (floor ~0.02) and the
        two-part mine 17-30 (~0.05).
    """

    log10_m_sys: float = 0.08
    log10_m_rand: float = 0.5
    phase_sys: float = 2.0 * DEG
    phase_rand: float = 0.5
    shape_sys: float = 0.05
    shape_rand: float = 3.0
    ratio_sys: float = 0.02
    spectral_rand: float = 2.0
    carrier_floor: float = 0.03

    def sd(self, snr: ArrayLike) -> FloatArray:
        """(N, 4) float, the 1-sigma of each feature at each SNR."""
        s = np.maximum(np.atleast_1d(np.asarray(snr, dtype=float)), 1e-6)
        m = np.hypot(self.log10_m_sys, self.log10_m_rand / (s * math.log(10.0)))
        p = np.hypot(self.phase_sys, self.phase_rand / s)
        sh = np.hypot(self.shape_sys, self.shape_rand / s)
        return np.stack([m, p, sh, sh], axis=1)

    def spectral_sd(self, snr: ArrayLike, carrier_snr: ArrayLike) -> FloatArray:
        """(N, 2C) float, the 1-sigma of the spectral features (ratio, phase per carrier).

        ``carrier_snr`` is the SNR of each ratio ``M_c / M_0``; a ratio without one (NaN)
        gets the main carrier's ``snr``.
        """
        s0 = np.maximum(np.atleast_1d(np.asarray(snr, dtype=float)), 1e-6)
        sc = np.asarray(carrier_snr, dtype=float)
        sc = sc if sc.ndim == 2 else sc.reshape(len(s0), -1)
        sc = np.maximum(np.where(np.isfinite(sc), sc, s0[:, None]), 1e-6)
        rel = self.spectral_rand / sc
        out = np.empty((len(s0), 2 * sc.shape[1]))
        out[:, 0::2] = np.hypot(self.ratio_sys, rel / math.log(10.0))
        out[:, 1::2] = np.hypot(self.phase_sys, rel)
        return out


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper-Pearson interval of a binomial proportion ``k / n`` (scipy beta)."""
    if n <= 0:
        return 0.0, 1.0
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2.0, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1.0 - a / 2.0, k + 1, n - k))
    return lo, hi


@numba.njit(cache=True)
def _accumulate(
    xq: FloatArray, inv: FloatArray, centres: FloatArray, c: int, best: float, acc: float
) -> tuple[float, float, float]:  # pragma: no cover - compiled by numba
    """Add centre ``c`` to a running log-sum-exp; returns (best, acc, its exponent e)."""
    e = 0.0
    for d in range(xq.shape[0]):
        if inv[d] > 0.0:
            r = xq[d] - centres[c, d]
            e += r * r * inv[d]
    v = -0.5 * e
    if v > best:
        acc = acc * math.exp(best - v) + 1.0
        best = v
    elif v > best - 40.0:  # smaller terms change the sum by < 4e-18 each
        acc += math.exp(v - best)
    return best, acc, e


@numba.njit(cache=True, parallel=True)
def _kernel_log_density(
    x: FloatArray,
    s2: FloatArray,
    centres: FloatArray,
    offsets: NDArray[np.int64],
    h2: FloatArray,
) -> FloatArray:  # pragma: no cover - compiled by numba
    """(Q, K) log densities: per item k, mean over its centres of N(x; c, diag(h2_k + s2))
    over the finite dimensions of each query (the first must be finite).

    The centres of each item are sorted by feature 0; the scan starts at the nearest one in
    that feature and walks outwards, stopping on each side once feature 0 alone puts every
    further centre more than 40 (in log) below the largest term -- exact to ~1e-15."""
    nq, nd = x.shape
    nk = offsets.shape[0] - 1
    out = np.empty((nq, nk))
    log2pi = math.log(2.0 * math.pi)
    for q in numba.prange(nq):
        inv = np.zeros(nd)
        xq = x[q]
        for k in range(nk):
            norm = 0.0
            for d in range(nd):
                inv[d] = 0.0
                if math.isfinite(xq[d]):
                    v = h2[k, d] + s2[q, d]
                    inv[d] = 1.0 / v
                    norm += -0.5 * (log2pi + math.log(v))
            lo, hi = offsets[k], offsets[k + 1]
            start = lo + np.searchsorted(centres[lo:hi, 0], xq[0])
            best = -np.inf
            acc = 0.0
            for c in range(start, hi):  # upwards in feature 0
                r0 = xq[0] - centres[c, 0]
                if -0.5 * r0 * r0 * inv[0] < best - 40.0:
                    break
                best, acc, _ = _accumulate(xq, inv, centres, c, best, acc)
            for c in range(start - 1, lo - 1, -1):  # downwards
                r0 = xq[0] - centres[c, 0]
                if -0.5 * r0 * r0 * inv[0] < best - 40.0:
                    break
                best, acc, _ = _accumulate(xq, inv, centres, c, best, acc)
            out[q, k] = best + math.log(acc) - math.log(hi - lo) + norm
    return out


@dataclass(frozen=True)
class Classification:
    """Per-target output of :meth:`ThreatClassifier.classify`.

    Attributes
    ----------
    p_threat : (N,) float -- calibrated probability of a threat.
    category : (N,) str -- one of :data:`sweepmap.conventions.TARGET_CATEGORIES`.
    label : (N,) str -- most probable library item (``""`` when unknown or not analysed).
    material : (N,) str -- ferrous, non-ferrous or unknown (posterior >= 0.9 over the items
        of that class).
    known : (N,) bool -- the features lie within the library's distribution.
    """

    p_threat: FloatArray
    category: NDArray[np.str_]
    label: NDArray[np.str_]
    material: NDArray[np.str_]
    known: BoolArray


@dataclass(frozen=True)
class _Kernels:
    """Kernel density of every item: centres (C, D) sorted by item then feature 0, the rows
    of each item (K + 1,), and the kernel sd per item and feature (K, D)."""

    centres: FloatArray
    offsets: NDArray[np.int64]
    bandwidth: FloatArray


@dataclass
class _Draws:
    """Library draws: the features an isotropic fit and a tensor fit would report."""

    iso: FloatArray  # (N, 4 + 2C), NaN shape columns
    tensor: FloatArray  # (N, 4 + 2C), NaN rows when unavailable
    snr: FloatArray
    item: NDArray[np.int64]
    threat: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    carrier_snr: FloatArray | None = None  # (N, C)

    def features(self, shape: bool) -> TargetFeatures:
        """As the inversion would give them: with a tensor fit (``shape``) or without."""
        return _as_features(self.tensor if shape else self.iso, self.snr, self.carrier_snr)


class ThreatClassifier:
    """Calibrated threat probability from the inversion features, and the dig categories.

    Parameters
    ----------
    library : Library or None
        Known items (None: :func:`sweepmap.targets.library.load_library`).
    target_recall : float
        Threat recall the likely-clutter threshold must keep (0.999).
    n_draws : int
        Library draws per item for the kernel density.
    n_calibration : int
        Held-out threat draws for the threshold (the clutter gets a quarter as many); with
        20000 and recall 0.999 each of the calibration cells below holds ~10000 threat draws.
    threat_prior : float
        Prior probability that a characterised target is a threat (the simulator's random
        fields draw 0.2).
    dig_threshold : float
        ``p_threat`` at and above which a target is "dig".
    min_snr : float
        Below this SNR a target "cannot-analyse" (not enough signal to characterise).
    max_snr : float
        Top of the SNR range of the calibration draws (log-uniform from ``min_snr``).
    distance_m : (2,) float, m
        Range of coil-to-object distances of the draws (for the isotropic fit weights).
    noise : MeasurementNoise or None
        Feature errors versus SNR (None: the defaults).
    head : HeadConfig or None
        The head whose fields make the isotropic fit (None: the default ATMID head).
    novelty_quantile : float
        Fraction of held-out library draws allowed below the novelty threshold.
    recall_confidence : float or None
        None: the threshold keeps ``target_recall`` on the calibration draws (point
        estimate). A level such as 0.95: the threshold is lowered until the one-sided
        Clopper-Pearson lower bound of the recall reaches ``target_recall`` (conservative;
        fewer clutter items are released).
    carriers_hz : tuple of float, Hz
        Extra carriers of a multi-tone survey (issue 7): the library draws are also seen
        at these frequencies and the kernels get their spectral features
        (:mod:`sweepmap.targets.spectral`); a target without them is scored on the others
        (the product kernels integrate the missing dimensions out exactly). Empty: a
        single-frequency classifier.
    random_state : int

    Attributes
    ----------
    library_ : Library -- (all attributes below are set by ``fit``)
    item_names_ : tuple of str
    item_threat_ : (K,) bool
    item_weight_ : (K,) float -- prior of each item (class prior times its share).
    kernels_iso_ : kernel density of ``log10_m`` and ``phase`` as an isotropic fit reports
        them (``centres`` (C, 2), ``offsets`` (K + 1,), ``bandwidth`` (K, 2)).
    kernels_tensor_ : the same of all four features as a tensor fit reports them
        (``trace / 3``; (C, 4)), or None (examples without tensor fits).
    clutter_threshold_ : float -- the likely-clutter threshold on ``p_threat``.
    recall_ : float -- threat recall at the threshold on the calibration draws (worst cell).
    recall_bounds_ : (2,) float -- its Clopper-Pearson 95 % interval.
    n_threat_calibration_ : int -- threat draws in that worst cell.
    clutter_rejection_ : float -- fraction of calibration clutter draws below the threshold
        (from ``|M|`` and phase alone).
    novelty_threshold_ : dict[bool, float] -- log-density floor, keyed by "has shape features".
    uses_noise_ : bool -- kernels convolved with the per-target noise (library training).
    fit_weights_ : (12, 3, 3) float -- :func:`isotropic_fit_weights` at 12 distances over
        ``distance_m`` (library training only).
    """

    def __init__(
        self,
        library: Library | None = None,
        target_recall: float = 0.999,
        n_draws: int = 1000,
        n_calibration: int = 20000,
        threat_prior: float = 0.2,
        dig_threshold: float = 0.5,
        min_snr: float = 10.0,
        max_snr: float = 300.0,
        distance_m: tuple[float, float] = (0.06, 0.25),
        noise: MeasurementNoise | None = None,
        head: HeadConfig | None = None,
        novelty_quantile: float = 1e-3,
        recall_confidence: float | None = None,
        carriers_hz: tuple[float, ...] = (),
        random_state: int = 0,
    ) -> None:
        self.library = library
        self.target_recall = target_recall
        self.n_draws = n_draws
        self.n_calibration = n_calibration
        self.threat_prior = threat_prior
        self.dig_threshold = dig_threshold
        self.min_snr = min_snr
        self.max_snr = max_snr
        self.distance_m = distance_m
        self.noise = noise
        self.head = head
        self.novelty_quantile = novelty_quantile
        self.recall_confidence = recall_confidence
        self.carriers_hz = carriers_hz
        self.random_state = random_state

    # --- training data ---------------------------------------------------------------------

    def _noise(self) -> MeasurementNoise:
        return self.noise if self.noise is not None else MeasurementNoise()

    def draw_library(
        self, n_per_item: ArrayLike, rng: np.random.Generator, *, noisy: bool
    ) -> _Draws:
        """Library draws through the physics (fitted instance only for the weights' head).

        Parameters
        ----------
        n_per_item : (K,) int -- draws of each library item.
        rng : numpy Generator
        noisy : bool -- add the measurement noise at a log-uniform SNR in
            ``[min_snr, max_snr]`` (else noise-free features and NaN SNR).
        """
        lib = self.library_
        counts = np.broadcast_to(np.asarray(n_per_item, dtype=np.int64), (len(lib),))
        main = (self.head or HeadConfig()).frequency_hz
        carriers = tuple(float(f) for f in self.carriers_hz)
        freqs = (main, *carriers)
        isos, tens, items, gains = [], [], [], []
        for k, item in enumerate(lib):
            n = int(counts[k])
            if n == 0:
                continue
            moment_n, principal = item.draw_spectra(freqs, n, rng)
            w = self.fit_weights_[rng.integers(len(self.fit_weights_), size=n)]
            iso, ten = features_from_tensors(moment_n[0], principal[0], w)
            if carriers:
                # what the fixed-position isotropic fits of the spectral stage report
                m_iso = isotropic_moments(w, moment_n)
                spec = spectral_features(m_iso[0], m_iso[1:].T)
                iso = np.concatenate([iso, spec], axis=1)
                ten = np.concatenate([ten, spec], axis=1)
                # the signal at a carrier scales as omega |M| (same current and noise)
                f = np.asarray(freqs)[:, None]
                with np.errstate(divide="ignore", invalid="ignore"):
                    gains.append((np.abs(m_iso[1:]) * f[1:] / (np.abs(m_iso[0]) * f[0])).T)
            isos.append(iso)
            tens.append(ten)
            items.append(np.full(n, k, dtype=np.int64))
        x_iso, x_ten = np.concatenate(isos), np.concatenate(tens)
        item_idx = np.concatenate(items)
        csnr = None
        if noisy:
            snr = np.exp(rng.uniform(math.log(self.min_snr), math.log(self.max_snr), len(x_iso)))
            sd = self._noise().sd(snr)
            if carriers:
                white = snr[:, None] * np.concatenate(gains)
                floor = self._noise().carrier_floor
                # the ratio's SNR: both fixed-position fits, each with its floor
                csnr = 1.0 / np.sqrt(1.0 / white**2 + 1.0 / snr[:, None] ** 2 + 2.0 * floor**2)
                sd = np.concatenate([sd, self._noise().spectral_sd(snr, csnr)], axis=1)
            # independent errors: the two fits are different estimates (the spectral
            # features come from one fit, the same in both)
            e_spec = rng.normal(size=(len(x_iso), x_iso.shape[1] - 4)) * sd[:, 4:]
            e_iso = rng.normal(size=(len(x_iso), 4)) * sd[:, :4]
            e_ten = rng.normal(size=(len(x_ten), 4)) * sd[:, :4]
            x_iso = x_iso + np.concatenate([e_iso, e_spec], axis=1)
            x_ten = x_ten + np.concatenate([e_ten, e_spec], axis=1)
        else:
            snr = np.full(len(x_iso), np.nan)
            if carriers:
                csnr = np.full((len(x_iso), len(carriers)), np.nan)
        return _Draws(x_iso, x_ten, snr, item_idx, self.item_threat_[item_idx], csnr)

    # --- fitting ---------------------------------------------------------------------------

    def fit(
        self, features: TargetFeatures | None = None, threat: ArrayLike | None = None
    ) -> ThreatClassifier:
        """Learn the feature densities and calibrate the likely-clutter threshold.

        Parameters
        ----------
        features : TargetFeatures or None
            Measured training examples (e.g. a test lane). None: draw them from the library
            through the physics.
        threat : (N,) bool or None
            Truth of ``features``.

        Returns
        -------
        self
        """
        if not 0.0 < self.target_recall < 1.0:
            raise ValueError(f"target_recall must be in (0, 1), got {self.target_recall}")
        if not 0.0 < self.threat_prior < 1.0:
            raise ValueError(f"threat_prior must be in (0, 1), got {self.threat_prior}")
        rng = np.random.default_rng(self.random_state)
        if features is None:
            self._fit_library(rng)
        else:
            if threat is None:
                raise ValueError("threat is required with features")
            self._fit_examples(features, np.asarray(threat, dtype=bool), rng)
        return self

    def _set_items(self, names: tuple[str, ...], threat: BoolArray, share: FloatArray) -> None:
        self.item_names_ = names
        self.item_threat_ = threat
        w = np.empty(len(names))
        for cls, prior in ((True, self.threat_prior), (False, 1.0 - self.threat_prior)):
            sel = threat == cls
            if not np.any(sel):
                raise ValueError(f"the training set has no {'threat' if cls else 'clutter'}")
            w[sel] = prior * share[sel] / share[sel].sum()
        self.item_weight_ = w

    def _kernels(self, x: FloatArray, item: NDArray[np.int64]) -> _Kernels:
        """Kernel centres (sorted by item, then feature 0) and per-item bandwidths."""
        order = np.lexsort((x[:, 0], item))  # by item, then feature 0 (the kernel's scan)
        x, item = x[order], item[order]
        k = len(self.item_names_)
        counts = np.bincount(item, minlength=k)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        bw = np.empty((k, x.shape[1]))
        floor = self._columns(np.array([0.01, 0.2 * DEG, 0.01, 0.01, 0.005, 0.2 * DEG]), x)
        if self.uses_noise_:
            # the per-target noise already smooths the density; a kernel well below the noise
            # floor keeps the draws' own shape (a Scott-wide kernel over-spreads the narrow
            # threat class into the overlap and biases p_threat upwards there)
            inf = np.array([np.inf])
            sys = np.concatenate([self._noise().sd(inf)[0], self._noise().spectral_sd(inf, inf)[0]])
            cap = 0.25 * self._columns(sys, x)
            floor = np.minimum(floor, cap)
        else:
            cap = np.full(x.shape[1], np.inf)
        for j in range(k):
            xs = x[offsets[j] : offsets[j + 1]]
            n = max(len(xs), 2)
            # Scott's rule per feature, capped as above; the floor keeps degenerate items (a
            # sphere's shape features are exactly zero) from making a delta function
            scott = np.std(xs, axis=0) * n ** (-1.0 / (x.shape[1] + 4))
            bw[j] = np.maximum(np.minimum(scott, cap), floor)
        return _Kernels(np.ascontiguousarray(x), offsets, bw)

    def _columns(self, per_kind: FloatArray, x: FloatArray) -> FloatArray:
        """Per-column values for the columns of ``x`` from six per-kind values (the four
        base features, then ratio and phase, repeated for each carrier): isotropic kernels
        have columns ``log10_m, phase`` and the spectral ones, tensor kernels all."""
        n_spec = 2 * len(self.carriers_hz) if self.uses_noise_ else 0
        base = per_kind[:4] if x.shape[1] - n_spec >= 4 else per_kind[:2]
        return np.concatenate([base, np.tile(per_kind[4:6], n_spec // 2)])[: x.shape[1]]

    def _iso_columns(self, width: int) -> NDArray[np.intp]:
        """Columns of a feature matrix (4 + 2C wide) that the isotropic kernels use."""
        return np.concatenate([[0, 1], np.arange(4, width)]).astype(np.intp)

    def _fit_library(self, rng: np.random.Generator) -> None:
        lib = self.library if self.library is not None else load_library()
        self.library_ = lib
        self.uses_noise_ = True
        self.fit_weights_ = isotropic_fit_weights(self.head, np.linspace(*self.distance_m, 12))
        self._set_items(lib.names, lib.threat, np.array([i.weight for i in lib]))
        train = self.draw_library(self.n_draws, rng, noisy=False)
        iso_cols = self._iso_columns(train.iso.shape[1])
        self.kernels_iso_ = self._kernels(train.iso[:, iso_cols], train.item)
        self.kernels_tensor_: _Kernels | None = self._kernels(train.tensor, train.item)
        # held-out calibration draws, in proportion to the item shares within each class
        n_cal = np.zeros(len(lib), dtype=np.int64)
        for cls, total in ((True, self.n_calibration), (False, max(self.n_calibration // 4, 1))):
            sel = self.item_threat_ == cls
            share = self.item_weight_[sel] / self.item_weight_[sel].sum()
            n_cal[sel] = rng.multinomial(total, share)
        self._calibrate(self.draw_library(n_cal, rng, noisy=True))

    def _fit_examples(
        self, features: TargetFeatures, threat: BoolArray, rng: np.random.Generator
    ) -> None:
        self.library_ = Library(())
        self.uses_noise_ = False
        # measured examples train the four base features only (no spectral kernels)
        x = features.matrix()[:, :4]
        if self.carriers_hz:
            raise ValueError("carriers_hz needs library training (features=None)")
        rows = np.all(np.isfinite(x[:, :2]), axis=1)  # |M| and phase are required
        x, threat, snr = x[rows], threat[rows], features.snr[rows]
        self._set_items(("threat", "clutter"), np.array([True, False]), np.ones(2))
        item = np.where(threat, 0, 1).astype(np.int64)
        held = rng.uniform(size=len(x)) < 1.0 / 3.0
        train = ~held
        self.kernels_iso_ = self._kernels(x[train, :2], item[train])
        shape = np.all(np.isfinite(x[:, 2:]), axis=1)
        t_rows = train & shape
        # a tensor model needs tensor-fitted examples of both classes
        enough = min(np.sum(t_rows & threat), np.sum(t_rows & ~threat)) >= 10
        self.kernels_tensor_ = self._kernels(x[t_rows], item[t_rows]) if enough else None
        iso = x.copy()
        iso[:, 2:] = np.nan
        ten = np.where(shape[:, None], x, np.nan)
        self._calibrate(_Draws(iso[held], ten[held], snr[held], item[held], threat[held]))

    def _calibrate(self, cal: _Draws) -> None:
        """The likely-clutter threshold: worst cell of (SNR half, with/without shape)."""
        log_snr = np.log(np.where(np.isfinite(cal.snr), cal.snr, self.max_snr))
        low = (
            log_snr < np.median(log_snr)
            if np.isfinite(cal.snr).any()
            else np.ones(len(log_snr), dtype=bool)
        )
        k_allowed = 1.0 - self.target_recall
        thresholds, cells = [], []
        p_sets = {}
        for shape in (True, False):
            if shape and self.kernels_tensor_ is None:
                continue
            feats = cal.features(shape)
            usable = np.all(np.isfinite(feats.matrix()[:, : 4 if shape else 2]), axis=1)
            p, logf = self._posterior(feats)
            if self.carriers_hz:
                logf = self._posterior(feats.base_only())[1]  # the novelty test's density
            p_sets[shape] = (p[usable], logf[usable], cal.threat[usable])
            for cell in (low, ~low):
                sel = cal.threat & cell & usable
                pt = np.sort(p[sel])
                n = len(pt)
                if n == 0:
                    continue
                k = math.floor(k_allowed * n)  # misses allowed
                if self.recall_confidence is not None:
                    while k >= 0 and (
                        stats.beta.ppf(1.0 - self.recall_confidence, n - k, k + 1)
                        < self.target_recall
                    ):
                        k -= 1
                # largest t with #(p < t) <= k: the (k+1)-th smallest value; none provable
                # (k < 0): 0, never release clutter
                t = 0.0 if k < 0 else (float(pt[k]) if k < n else 1.0)
                thresholds.append(t)
                cells.append(p[sel])
        t = min(thresholds)
        self.clutter_threshold_ = t
        recalls = [(float(np.mean(pc >= t)), len(pc)) for pc in cells]
        worst = int(np.argmin([r for r, _ in recalls]))
        rec, n = recalls[worst]
        self.recall_ = rec
        self.n_threat_calibration_ = n
        self.recall_bounds_ = np.array(clopper_pearson(round(rec * n), n))
        p_iso, _, thr_iso = p_sets[False]
        self.clutter_rejection_ = float(np.mean(p_iso[~thr_iso] < t))
        self.novelty_threshold_ = {
            shape: float(np.quantile(logf, self.novelty_quantile))
            for shape, (_, logf, _) in p_sets.items()
        }

    # --- prediction ------------------------------------------------------------------------

    def _log_item_density(self, features: TargetFeatures) -> FloatArray:
        """(N, K) log density of each target's features under each item: the tensor-fit
        kernels where the target has shape features (and the model has them), else the
        isotropic-fit kernels; NaN without |M| and phase."""
        x = np.asarray(features.matrix(), dtype=float)
        n_spec = 2 * len(self.carriers_hz)
        if x.shape[1] != 4 + n_spec:
            if features.n_carriers and not self.carriers_hz:
                x = x[:, :4]  # a single-frequency classifier ignores the spectra
            else:
                raise ValueError(
                    f"the features have {features.n_carriers} extra carriers, the classifier "
                    f"was fitted for {len(self.carriers_hz)} ({list(self.carriers_hz)} Hz)"
                )
        if not self.uses_noise_:
            s2 = np.zeros_like(x)
        else:
            snr = np.where(np.isfinite(features.snr), features.snr, self.min_snr)
            s2 = self._noise().sd(snr) ** 2
            if n_spec:
                assert features.carrier_snr is not None
                s2 = np.concatenate(
                    [s2, self._noise().spectral_sd(snr, features.carrier_snr) ** 2], axis=1
                )
        ok = np.all(np.isfinite(x[:, :2]), axis=1)
        shape = ok & np.all(np.isfinite(x[:, 2:4]), axis=1) & (self.kernels_tensor_ is not None)
        out = np.full((len(x), len(self.item_names_)), np.nan)
        iso_cols = self._iso_columns(x.shape[1])
        all_cols = np.arange(x.shape[1])
        for rows, kern, cols in (
            (shape, self.kernels_tensor_, all_cols),
            (ok & ~shape, self.kernels_iso_, iso_cols),
        ):
            if kern is None or not np.any(rows):
                continue
            out[rows] = _kernel_log_density(
                np.ascontiguousarray(x[np.ix_(rows, cols)]),
                np.ascontiguousarray(s2[np.ix_(rows, cols)]),
                kern.centres,
                kern.offsets,
                kern.bandwidth**2,
            )
        return out

    def _posterior(
        self, features: TargetFeatures, logd: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """p_threat and the log mixture density of each target (``logd``: precomputed
        weighted item log densities)."""
        if logd is None:
            logd = self._weighted_log_density(features)
        with np.errstate(invalid="ignore"):
            log_t = logsumexp(logd[:, self.item_threat_], axis=1)
            log_c = logsumexp(logd[:, ~self.item_threat_], axis=1)
            log_all = np.logaddexp(log_t, log_c)
            p = np.exp(log_t - log_all)
        return np.asarray(p), np.asarray(log_all)

    def _weighted_log_density(self, features: TargetFeatures) -> FloatArray:
        return self._log_item_density(features) + np.log(self.item_weight_)

    def item_posterior(self, features: TargetFeatures) -> FloatArray:
        """(N, K) posterior probability of each library item."""
        return _item_posterior(self._weighted_log_density(features))

    def predict_proba(self, features: TargetFeatures) -> FloatArray:
        """(N,) calibrated probability that each target is a threat (NaN: no features)."""
        return self._posterior(features)[0]

    def known(self, features: TargetFeatures) -> BoolArray:
        """(N,) bool: the features are within the library's distribution (novelty test).

        The test scores ``|M|``, phase and shape only, never the spectral features: their
        density falls with the target's own (measured, often large) carrier noise, so a
        threshold on it would call every weak multi-tone target unknown.
        """
        return self._known(features, self._posterior(features.base_only())[1])

    def _known(self, features: TargetFeatures, logf: FloatArray) -> BoolArray:
        has_shape = np.all(np.isfinite(features.matrix()[:, 2:4]), axis=1)
        iso_floor = self.novelty_threshold_[False]
        floor = np.where(has_shape, self.novelty_threshold_.get(True, iso_floor), iso_floor)
        with np.errstate(invalid="ignore"):
            return np.asarray(np.isfinite(logf) & (logf >= floor))

    def categorise(
        self,
        p_threat: ArrayLike,
        snr: ArrayLike,
        fit_ok: ArrayLike,
        known: ArrayLike | None = None,
    ) -> NDArray[np.str_]:
        """The dig category of each target.

        * "cannot-analyse": the inversion failed or did not converge, the data are flagged
          (``fit_ok`` False), the SNR is below ``min_snr``, or there is no ``p_threat``;
        * "likely-clutter": only when ``p_threat < clutter_threshold_`` and the target is
          ``known`` (the conservative safety rule, >= ``target_recall`` threat recall);
        * "dig": ``p_threat >= dig_threshold``;
        * "cannot-decide": otherwise, including unknown objects.

        Parameters
        ----------
        p_threat, snr : (N,) float
        fit_ok : (N,) bool
        known : (N,) bool or None -- :meth:`known`; None treats every target as known.
        """
        p = np.atleast_1d(np.asarray(p_threat, dtype=float))
        s = np.broadcast_to(np.asarray(snr, dtype=float), p.shape)
        ok = np.broadcast_to(np.asarray(fit_ok, dtype=bool), p.shape)
        kn = (
            np.ones(p.shape, dtype=bool)
            if known is None
            else np.broadcast_to(np.asarray(known, dtype=bool), p.shape)
        )
        out = np.full(p.shape, CANNOT_DECIDE, dtype=object)
        with np.errstate(invalid="ignore"):
            out[p >= self.dig_threshold] = DIG
            out[(p < self.clutter_threshold_) & kn] = LIKELY_CLUTTER
            analysable = ok & np.isfinite(p) & (s >= self.min_snr)
        out[~analysable] = CANNOT_ANALYSE
        return np.asarray(out.astype(str))

    def classify(self, features: TargetFeatures, fit_ok: ArrayLike) -> Classification:
        """p_threat, category, library label, material class and novelty of each target."""
        logd = self._weighted_log_density(features)
        p, logf = self._posterior(features, logd)
        if self.carriers_hz:
            logf = self._posterior(features.base_only())[1]  # as :meth:`known`
        kn = self._known(features, logf)
        cat = self.categorise(p, features.snr, fit_ok, kn)
        names = np.array(self.item_names_ or ("",))
        post = _item_posterior(logd)
        usable = np.all(np.isfinite(post), axis=1) & kn & (cat != CANNOT_ANALYSE)
        best = np.argmax(np.where(np.isfinite(post), post, -1.0), axis=1)
        label = np.where(usable, names[best], "")
        material = np.full(len(p), MATERIAL_CLASSES[2], dtype=object)
        if len(self.library_) == len(self.item_names_):
            ferrous = np.array([it.material_class == MATERIAL_CLASSES[0] for it in self.library_])
            pf = np.nansum(np.where(ferrous, post, 0.0), axis=1)
            material[usable & (pf >= 0.9)] = MATERIAL_CLASSES[0]
            material[usable & (pf <= 0.1)] = MATERIAL_CLASSES[1]
        return Classification(p, cat, label.astype(str), material.astype(str), kn)

    def summary(self) -> dict[str, Any]:
        """The calibration figures (for run.json and reports)."""
        return {
            "clutter_threshold": self.clutter_threshold_,
            "target_recall": self.target_recall,
            "recall": self.recall_,
            "recall_ci95": [float(v) for v in self.recall_bounds_],
            "n_threat_calibration": self.n_threat_calibration_,
            "clutter_rejection": self.clutter_rejection_,
            "items": list(self.item_names_),
            "carriers_hz": [float(f) for f in self.carriers_hz],
        }


def _item_posterior(logd: FloatArray) -> FloatArray:
    with np.errstate(invalid="ignore"):
        return np.asarray(np.exp(logd - logsumexp(logd, axis=1, keepdims=True)))


def _as_features(
    x: FloatArray, snr: FloatArray, carrier_snr: FloatArray | None = None
) -> TargetFeatures:
    spectral = x[:, 4:] if x.shape[1] > 4 else None
    csnr = carrier_snr if spectral is not None else None
    return TargetFeatures(x[:, 0], x[:, 1], x[:, 2], x[:, 3], snr, spectral, csnr)
