"""The threat probability of a tensor fit, with the fit's own covariance as the measurement model.

:class:`~sweepmap.targets.classify.ThreatClassifier` convolves its kernels with an assumed
feature noise (``MeasurementNoise``: floors plus ``rand / SNR``). For a tensor fit that model
is wrong in kind, not only in size. The two weak principal moments of a small elongated
object are poorly determined by line sweeps: on the pinpoint mines, at SNR 100-300, their
errors were ~20 % of the axial moment, not ~1 %. Noise on a weak moment also biases its
magnitude upwards, so the elongation is biased low and the flatness high (docs/targets.md,
"Limits"). The measured mines fell outside the library's mine and were called unknown,
``p_threat`` ~1e-25.

This module asks the question with the fit's covariance instead. Each library tensor
``T_i`` (random sizes and orientations, :meth:`sweepmap.targets.library.LibraryItem.draw_spectra`)
is "measured" the way this fit measured its target: ``T_i + e_i``, with ``e_i ~ N(0, C)``,
where ``C`` is the fit's covariance of the six complex coefficients (marginal over the
position, scaled by ``max(1, chi2)``). The features of these simulated estimates (``log10 |tr
T / 3|``, its phase, elongation, flatness: those of the classifier) form a Gaussian kernel
density per item. The biases of the estimate are then in the density by construction. The
target's features are scored against it, and Bayes with the item weights gives ``p_threat``.

The safety threshold is per target too. Fresh simulated estimates of the threat items, with
the same ``C``, are scored against the same densities. The threshold is the
``1 - target_recall`` quantile of their ``p_threat``: the largest threshold that would keep
``target_recall`` of the mines measured with this covariance. A fit whose covariance makes
mines look like clutter gets a threshold near 0 and is never released. A target is "known"
when its log density is above the ``novelty_quantile`` of simulated estimates of every item.

On a multi-tone survey (a classifier with ``carriers_hz``) the features also hold the
spectral ratios ``M_c / M_0`` of the fixed-position fits
(:func:`sweepmap.targets.classify.spectral_features`). The library draws are seen at every
carrier through the classifier's isotropic fit weights, exactly as the classifier draws them,
and each target's spectral sd (:meth:`~sweepmap.targets.classify.MeasurementNoise.spectral_sd`
at its ratio SNRs) widens the kernels and is drawn onto the simulated threat estimates. The
ratios come from other fits than the tensor, so their errors are taken as independent of it.
The novelty floor stays on the four tensor features, as the classifier's
(:meth:`~sweepmap.targets.classify.ThreatClassifier.known`).

The noise model covers the fit's noise and its geometry, not model error (two parts seen as
one dipole, soil). That is why :func:`sweepmap.targets.run.characterise_targets` releases a
target only when this test *and* the classifier's own rule both allow it. Hand-written: no
library offers the likelihood of a polarizability-tensor estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import logsumexp

from sweepmap.targets.classify import (
    MeasurementNoise,
    ThreatClassifier,
    _kernel_log_density,
    _shape_features,
    isotropic_moments,
    spectral_features,
    wrap_phase,
)
from sweepmap.targets.invert import _principal

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]

__all__ = ["TensorEvidence", "TensorLikelihood", "tensor_features"]


def _coefficients(tensor: ComplexArray) -> ComplexArray:
    """(..., 6) coefficients ``ee, nn, uu, en, eu, nu`` of symmetric (..., 3, 3) tensors (the
    order of :func:`sweepmap.targets.invert.tensor_from_coefficients`)."""
    t = np.asarray(tensor, complex)
    return np.stack(
        [t[..., 0, 0], t[..., 1, 1], t[..., 2, 2], t[..., 0, 1], t[..., 0, 2], t[..., 1, 2]],
        axis=-1,
    )


def _tensors(coef: ComplexArray) -> ComplexArray:
    """(..., 3, 3) symmetric tensors from (..., 6) coefficients."""
    out = np.empty((*coef.shape[:-1], 3, 3), dtype=complex)
    for (i, j), k in {(0, 0): 0, (1, 1): 1, (2, 2): 2, (0, 1): 3, (0, 2): 4, (1, 2): 5}.items():
        out[..., i, j] = coef[..., k]
        out[..., j, i] = coef[..., k]
    return out


def tensor_features(tensor: ComplexArray) -> FloatArray:
    """(N, 4) classifier features of (N, 3, 3) tensors as a tensor fit reports them.

    ``log10 |trace / 3|``, its wrapped phase, elongation and flatness of the principal
    moments (:func:`sweepmap.targets.invert._principal`, batched).
    """
    t = np.asarray(tensor, complex).reshape(-1, 3, 3)
    diag = _principal(t)
    m = np.trace(t, axis1=1, axis2=2) / 3.0
    elong, flat = _shape_features(diag)
    with np.errstate(divide="ignore"):
        log_m = np.log10(np.abs(m))
    return np.stack([log_m, wrap_phase(np.angle(m)), elong, flat], axis=1)


@dataclass(frozen=True)
class TensorEvidence:
    """Per-target result of :meth:`TensorLikelihood.evaluate` (NaN / False where a target
    has no tensor fit or no covariance).

    Attributes
    ----------
    p_threat : (N,) float -- posterior probability of a threat under the fit's covariance.
    threshold : (N,) float -- the ``1 - target_recall`` quantile of ``p_threat`` over
        simulated threat estimates with the same covariance.
    known : (N,) bool -- the features are within the simulated estimates of the library.
    releasable : (N,) bool -- ``p_threat < threshold`` and known.
    log_density : (N,) float -- log mixture density of the four tensor features.
    """

    p_threat: FloatArray
    threshold: FloatArray
    known: BoolArray
    releasable: BoolArray
    log_density: FloatArray


class TensorLikelihood:
    """Library tensors "measured" with each fit's own covariance (see the module docstring).

    Parameters
    ----------
    n_draws : int
        Library instances per item (random sizes and orientations).
    n_threat_queries : int
        Simulated threat estimates per target for its threshold (1500: the 0.1 % quantile
        lies between the two smallest, a cautious estimate).
    n_novelty_queries : int
        Simulated estimates of all items per target for its novelty floor.
    target_recall : float
        Threat recall the per-target threshold keeps (0.999, as the classifier).
    novelty_quantile : float
        Fraction of simulated estimates allowed below the novelty floor.
    random_state : int

    Attributes
    ----------
    tensors_ : (M, 3, 3) complex, m^3 -- the library instances at the detector frequency.
    item_ : (M,) int -- their item.
    item_threat_ : (K,) bool
    log_weight_ : (K,) float -- log prior of each item (the classifier's).
    sys_var_ : (4,) float -- the classifier's systematic floors squared (head calibration,
        soil, phase calibration: what the fit's covariance does not hold).
    carriers_hz_ : tuple of float, Hz -- the classifier's extra carriers (empty: one
        frequency).
    spectra_ : (M, 2C) float or None -- the library instances' spectral features as the
        fixed-position isotropic fits report them (None without extra carriers).
    noise_ : MeasurementNoise -- the classifier's (for the spectral sds).
    """

    def __init__(
        self,
        n_draws: int = 250,
        n_threat_queries: int = 1500,
        n_novelty_queries: int = 500,
        target_recall: float = 0.999,
        novelty_quantile: float = 1e-3,
        random_state: int = 0,
    ) -> None:
        self.n_draws = n_draws
        self.n_threat_queries = n_threat_queries
        self.n_novelty_queries = n_novelty_queries
        self.target_recall = target_recall
        self.novelty_quantile = novelty_quantile
        self.random_state = random_state

    def fit(self, classifier: ThreatClassifier, frequency_hz: float) -> TensorLikelihood:
        """Draw the library of a fitted ``classifier`` at ``frequency_hz``; returns self."""
        lib = classifier.library_
        if len(lib) == 0:
            raise ValueError("the classifier has no library (trained on examples)")
        rng = np.random.default_rng(self.random_state)
        carriers = tuple(float(f) for f in classifier.carriers_hz)
        tensors, items, spectra = [], [], []
        for k, item in enumerate(lib):
            moment_n, _ = item.draw_spectra((float(frequency_hz), *carriers), self.n_draws, rng)
            tensors.append(moment_n[0])
            items.append(np.full(self.n_draws, k, dtype=np.int64))
            if carriers:
                # what the spectral stage's fixed-position isotropic fits report (the
                # classifier's draws do the same)
                w = classifier.fit_weights_[
                    rng.integers(len(classifier.fit_weights_), size=self.n_draws)
                ]
                m_iso = isotropic_moments(w, moment_n)
                spectra.append(spectral_features(m_iso[0], m_iso[1:].T))
        self.tensors_ = np.concatenate(tensors)
        self.item_ = np.concatenate(items)
        self.carriers_hz_ = carriers
        self.spectra_ = np.concatenate(spectra) if carriers else None
        self.item_threat_ = np.asarray(classifier.item_threat_, dtype=bool)
        self.log_weight_ = np.log(np.asarray(classifier.item_weight_, dtype=float))
        noise = classifier.noise if classifier.noise is not None else MeasurementNoise()
        self.noise_ = noise
        self.sys_var_ = (
            np.array([noise.log10_m_sys, noise.phase_sys, noise.shape_sys, noise.shape_sys]) ** 2
        )
        return self

    def _estimates(
        self, coef: FloatArray, root: FloatArray, rng: np.random.Generator
    ) -> FloatArray:
        """Features of ``coef`` (M, 12: Re and Im of the six coefficients) plus N(0, C)."""
        noisy = coef + rng.standard_normal(coef.shape) @ root.T
        return tensor_features(_tensors(noisy[:, :6] + 1j * noisy[:, 6:]))

    def _posterior(
        self,
        centres: FloatArray,
        item: NDArray[np.int64],
        queries: FloatArray,
        s2: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """p_threat and log mixture density of ``queries`` under per-item kernel densities
        of ``centres`` (Silverman bandwidths per item and feature, plus the per-query noise
        variances ``s2``; None: the systematic floors of the four tensor features)."""
        keep = np.all(np.isfinite(centres), axis=1)
        centres, item = centres[keep], item[keep]
        order = np.lexsort((centres[:, 0], item))
        centres, item = np.ascontiguousarray(centres[order]), item[order]
        n_items = len(self.log_weight_)
        offsets = np.searchsorted(item, np.arange(n_items + 1)).astype(np.int64)
        dims = centres.shape[1]
        h2 = np.full((n_items, dims), 1e-6)
        for k in range(n_items):
            x = centres[offsets[k] : offsets[k + 1]]
            if len(x) > 1:
                h2[k] = np.maximum((np.std(x, axis=0) * len(x) ** (-1.0 / (dims + 4))) ** 2, 1e-8)
        q = np.ascontiguousarray(queries, dtype=float)
        if s2 is None:
            s2 = np.broadcast_to(self.sys_var_, q.shape)
        s2 = np.ascontiguousarray(s2, dtype=float)
        logd = _kernel_log_density(q, s2, centres, offsets, h2) + self.log_weight_
        empty = offsets[1:] == offsets[:-1]
        logd[:, empty] = -np.inf
        with np.errstate(invalid="ignore"):
            log_t = logsumexp(logd[:, self.item_threat_], axis=1)
            log_c = logsumexp(logd[:, ~self.item_threat_], axis=1)
            log_all = np.logaddexp(log_t, log_c)
            return np.exp(log_t - log_all), log_all

    def evaluate(
        self,
        tensors: ComplexArray,
        covariances: FloatArray,
        chi2_dof: FloatArray,
        spectral: FloatArray | None = None,
        spectral_sd: FloatArray | None = None,
    ) -> TensorEvidence:
        """Score N tensor fits.

        Parameters
        ----------
        tensors : (N, 3, 3) complex, m^3 -- fitted site-frame tensors (NaN rows: no fit).
        covariances : (N, 12, 12) float, m^6 -- covariance of (Re, Im) of the six coefficients
            ``ee, nn, uu, en, eu, nu`` (:attr:`sweepmap.targets.invert.DipoleFit.coefficient_cov`).
        chi2_dof : (N,) float -- the fits' reduced chi-square; the covariance is scaled by
            ``max(1, chi2_dof)``.
        spectral : (N, 2C) float or None -- the targets' spectral features (NaN: a carrier
            not fitted, left out of that target's density); used when the likelihood was
            fitted with the same carriers.
        spectral_sd : (N, 2C) float or None -- their 1-sigma (required with ``spectral``).

        Returns
        -------
        TensorEvidence
        """
        t = np.asarray(tensors, complex).reshape(-1, 3, 3)
        cov = np.asarray(covariances, float).reshape(-1, 12, 12)
        n = len(t)
        p = np.full(n, np.nan)
        thr = np.full(n, np.nan)
        known = np.zeros(n, dtype=bool)
        logf = np.full(n, np.nan)
        coef = _coefficients(self.tensors_)
        base = np.concatenate([coef.real, coef.imag], axis=1)
        threat_rows = np.flatnonzero(self.item_threat_[self.item_])
        spec = spec_sd = None
        if spectral is not None and self.spectra_ is not None:
            spec = np.asarray(spectral, float).reshape(n, -1)
            if spec.shape[1] != self.spectra_.shape[1]:
                raise ValueError(
                    f"spectral has {spec.shape[1] // 2} carriers, the likelihood was fitted "
                    f"for {len(self.carriers_hz_)} ({list(self.carriers_hz_)} Hz)"
                )
            if spectral_sd is None:
                raise ValueError("spectral_sd is required with spectral")
            spec_sd = np.asarray(spectral_sd, float).reshape(spec.shape)
        for j in range(n):
            if not (np.all(np.isfinite(t[j])) and np.all(np.isfinite(cov[j]))):
                continue
            c = cov[j] * max(1.0, float(chi2_dof[j]) if math.isfinite(chi2_dof[j]) else 1.0)
            w, v = np.linalg.eigh(0.5 * (c + c.T))
            root = v * np.sqrt(np.clip(w, 0.0, None))
            # the same noise for every target: its scores differ only through its covariance
            rng = np.random.default_rng(self.random_state + 2)
            centres = self._estimates(base, root, rng)
            pick = rng.choice(threat_rows, self.n_threat_queries)
            threat_q = self._estimates(base[pick], root, rng)
            all_q = self._estimates(base[rng.choice(len(base), self.n_novelty_queries)], root, rng)
            target = tensor_features(t[j][None])
            s2 = None
            if spec is not None and spec_sd is not None and self.spectra_ is not None:
                # the spectra enter p_threat and the threshold; the novelty floor and the
                # target's density for it stay on the tensor features (NaN: integrated out)
                sd = np.where(np.isfinite(spec[j]), spec_sd[j], np.nan)
                noise = rng.standard_normal((len(threat_q), len(sd))) * sd
                centres = np.hstack([centres, self.spectra_])
                threat_q = np.hstack([threat_q, self.spectra_[pick] + noise])
                blank = np.full((len(all_q) + 1, len(sd)), np.nan)
                all_q = np.hstack([np.vstack([target, all_q]), blank])
                target = np.hstack([target, spec[j][None]])
                var = np.concatenate([self.sys_var_, np.nan_to_num(sd, nan=1.0) ** 2])
                s2 = np.broadcast_to(var, (1 + len(threat_q) + len(all_q), len(var)))
            p_all, log_all = self._posterior(
                centres, self.item_, np.vstack([target, threat_q, all_q]), s2
            )
            p[j], logf[j] = p_all[0], log_all[0]
            p_threat_q = p_all[1 : 1 + len(threat_q)]
            log_q = log_all[1 + len(threat_q) :]
            if s2 is not None:
                logf[j], log_q = log_q[0], log_q[1:]
            thr[j] = float(np.quantile(p_threat_q, 1.0 - self.target_recall))
            floor = float(np.quantile(log_q[np.isfinite(log_q)], self.novelty_quantile))
            known[j] = bool(np.isfinite(logf[j]) and logf[j] >= floor)
        with np.errstate(invalid="ignore"):
            releasable = known & (p < thr)
        return TensorEvidence(p, thr, known, np.asarray(releasable, dtype=bool), logf)
