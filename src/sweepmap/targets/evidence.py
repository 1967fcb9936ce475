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
    log_density : (N,) float -- log mixture density of the features.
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
        tensors, items = [], []
        for k, item in enumerate(lib):
            moment_n, _ = item.draw_spectra((float(frequency_hz),), self.n_draws, rng)
            tensors.append(moment_n[0])
            items.append(np.full(self.n_draws, k, dtype=np.int64))
        self.tensors_ = np.concatenate(tensors)
        self.item_ = np.concatenate(items)
        self.item_threat_ = np.asarray(classifier.item_threat_, dtype=bool)
        self.log_weight_ = np.log(np.asarray(classifier.item_weight_, dtype=float))
        noise = classifier.noise if classifier.noise is not None else MeasurementNoise()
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
        self, centres: FloatArray, item: NDArray[np.int64], queries: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """p_threat and log mixture density of ``queries`` under per-item kernel densities
        of ``centres`` (Silverman bandwidths per item and feature, plus the floors)."""
        keep = np.all(np.isfinite(centres), axis=1)
        centres, item = centres[keep], item[keep]
        order = np.lexsort((centres[:, 0], item))
        centres, item = np.ascontiguousarray(centres[order]), item[order]
        n_items = len(self.log_weight_)
        offsets = np.searchsorted(item, np.arange(n_items + 1)).astype(np.int64)
        h2 = np.full((n_items, 4), 1e-6)
        for k in range(n_items):
            x = centres[offsets[k] : offsets[k + 1]]
            if len(x) > 1:
                h2[k] = np.maximum((np.std(x, axis=0) * len(x) ** (-1.0 / 8.0)) ** 2, 1e-8)
        q = np.ascontiguousarray(queries, dtype=float)
        s2 = np.ascontiguousarray(np.broadcast_to(self.sys_var_, q.shape))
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
    ) -> TensorEvidence:
        """Score N tensor fits.

        Parameters
        ----------
        tensors : (N, 3, 3) complex, m^3 -- fitted site-frame tensors (NaN rows: no fit).
        covariances : (N, 12, 12) float, m^6 -- covariance of (Re, Im) of the six coefficients
            ``ee, nn, uu, en, eu, nu`` (:attr:`sweepmap.targets.invert.DipoleFit.coefficient_cov`).
        chi2_dof : (N,) float -- the fits' reduced chi-square; the covariance is scaled by
            ``max(1, chi2_dof)``.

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
            p_all, log_all = self._posterior(
                centres, self.item_, np.vstack([target, threat_q, all_q])
            )
            p[j], logf[j] = p_all[0], log_all[0]
            p_threat_q = p_all[1 : 1 + len(threat_q)]
            log_q = log_all[1 + len(threat_q) :]
            thr[j] = float(np.quantile(p_threat_q, 1.0 - self.target_recall))
            floor = float(np.quantile(log_q[np.isfinite(log_q)], self.novelty_quantile))
            known[j] = bool(np.isfinite(logf[j]) and logf[j] >= floor)
        with np.errstate(invalid="ignore"):
            releasable = known & (p < thr)
        return TensorEvidence(p, thr, known, np.asarray(releasable, dtype=bool), logf)
