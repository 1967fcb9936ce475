"""The targets stage over a whole survey: anomalies -> dipole fits -> discrimination -> dig list.

:func:`characterise_targets` strings together :func:`~sweepmap.targets.find.find_anomalies`
(on the imaging stage's grid), :func:`~sweepmap.targets.invert.fit_dipole` (on the positioned
samples around each anomaly), :func:`~sweepmap.targets.invert.equivalent_sphere` (material
class and size) and :class:`~sweepmap.targets.classify.ThreatClassifier` (p_threat and the dig
category), and ranks the result (:func:`~sweepmap.targets.output.rank_targets`). Every
anomaly becomes a row of the dig list: one whose fit fails is kept as "cannot-analyse", never
dropped.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import xarray as xr

from sweepmap.physics import head as headmod
from sweepmap.targets.classify import (
    CANNOT_ANALYSE,
    CANNOT_DECIDE,
    DIG,
    LIKELY_CLUTTER,
    ThreatClassifier,
    features_from_inversion,
)
from sweepmap.targets.evidence import TensorLikelihood
from sweepmap.targets.find import Anomalies, find_anomalies
from sweepmap.targets.invert import (
    DipoleFit,
    difference_noise,
    equivalent_sphere,
    fit_dipoles,
)
from sweepmap.targets.output import rank_targets
from sweepmap.targets.spectral import CarrierMoments, carrier_moments
from sweepmap.types import HeadConfig, MarkerSpec, PositionedSamples, Targets

Progress = Callable[[str, float], None]

#: Default smooth residual of a ground-balanced survey per component [V]: the pinpoint
#: preset's soil (10 % heterogeneity, 8 mm roughness) leaves 9 mV RMS after the balance
#: (docs/imaging.md), the drift's spline residual a few mV.
CLUTTER_V = 0.01

#: Systematic position error of the dipole model [m, per axis]: a head calibrated from a
#: reference pass, a spheroid's tensor and a half-space soil are not exact; at SNR > 100 the
#: fits' errors were 1-4 mm against sds of a fraction of a millimetre (BENCHMARKS.md).
MODEL_SD_M = 0.003


@dataclass(frozen=True)
class TargetAnalysis:
    """What the targets stage found.

    Attributes
    ----------
    targets : Targets -- the dig list, in rank order.
    anomalies : Anomalies -- the map's anomalies, strongest first.
    fits : tuple of DipoleFit -- one per target (anomalies in the anomalies' order, those
        merged into another left out); ``targets`` row ``k`` came from
        ``fits[fit_index[k]]``.
    fit_index : (N,) int
    classifier : ThreatClassifier -- the fitted classifier (its ``summary()`` goes to run.json).
    merged : int -- anomalies whose fit converged onto an object another fit holds.
    spectra : CarrierMoments or None -- the moments at every carrier of a multi-tone survey
        (rows in ``fits`` order), None for a single frequency or ``spectral=False``.
    """

    targets: Targets
    anomalies: Anomalies
    fits: tuple[DipoleFit, ...]
    fit_index: np.ndarray
    classifier: ThreatClassifier
    merged: int = 0
    spectra: CarrierMoments | None = None


@functools.lru_cache(maxsize=4)
def default_classifier(head: HeadConfig, carriers_hz: tuple[float, ...] = ()) -> ThreatClassifier:
    """The built-in library's classifier for a head (and the extra carriers of a multi-tone
    survey), fitted once per process (a few seconds: it draws the library through the physics
    and calibrates the safety threshold)."""
    return ThreatClassifier(head=head, carriers_hz=carriers_hz).fit()


@functools.lru_cache(maxsize=8)
def _tensor_likelihood(
    classifier: ThreatClassifier, frequency_hz: float
) -> TensorLikelihood | None:
    """The library of ``classifier`` seen through tensor fits (None: trained on examples)."""
    if len(classifier.library_) == 0:
        return None
    return TensorLikelihood().fit(classifier, frequency_hz)


def _with_tensor_evidence(
    fits: Sequence[DipoleFit],
    frequency_hz: float,
    clf: ThreatClassifier,
    p_threat: np.ndarray,
    category: np.ndarray,
    spectra: CarrierMoments | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """p_threat and categories with the tensor fits scored under their own covariance
    (and, on a multi-tone survey, with the spectral ratios of ``spectra`` beside them).

    A tensor fit's ``p_threat`` is that of :class:`~sweepmap.targets.evidence.TensorLikelihood`
    (the classifier's assumed feature noise is wrong in kind for a tensor: docs/targets.md).
    A target is likely-clutter only when the classifier's rule *and* the per-target test
    (``p_threat`` below the threshold that keeps the classifier's recall of mines measured
    with this covariance, features known) both allow it: a release needs both models.
    """
    rows = [
        k
        for k, f in enumerate(fits)
        if f.tensor is not None
        and f.coefficient_cov is not None
        and f.coefficient_cov.shape == (12, 12)
        and category[k] != CANNOT_ANALYSE
    ]
    like = _tensor_likelihood(clf, float(frequency_hz)) if rows else None
    if like is None:
        return p_threat, category
    spec = spec_sd = None
    if spectra is not None and clf.carriers_hz:
        snr = np.array([fits[k].snr for k in rows], float)
        spec = spectra.features()[rows]
        spec_sd = like.noise_.spectral_sd(snr, spectra.ratio_snr[rows])
    ev = like.evaluate(
        np.array([fits[k].tensor for k in rows]),
        np.array([fits[k].coefficient_cov for k in rows]),
        np.array([fits[k].chi2_dof for k in rows], float),
        spec,
        spec_sd,
    )
    p, cat = p_threat.copy(), category.astype(object)
    for i, k in enumerate(rows):
        if not np.isfinite(ev.p_threat[i]):
            continue
        p[k] = ev.p_threat[i]
        if category[k] == LIKELY_CLUTTER and ev.releasable[i]:
            continue
        cat[k] = DIG if p[k] >= clf.dig_threshold else CANNOT_DECIDE
    return p, np.asarray(cat.astype(str))


def characterise_targets(
    samples: PositionedSamples,
    maps: xr.Dataset,
    head: headmod.DoubleDHead,
    *,
    markers: Sequence[MarkerSpec] = (),
    classifier: ThreatClassifier | None = None,
    threshold_sigma: float = 6.0,
    noise_v: float | None = None,
    clutter_v: float = CLUTTER_V,
    marker_margin: float | None = None,
    fit_radius: float = 0.12,
    merge_radius: float = 0.04,
    soil_shape: np.ndarray | None = None,
    model_sd: float = MODEL_SD_M,
    tensor: bool | None = None,
    release_clutter: bool = False,
    spectral: bool = True,
    progress: Progress | None = None,
) -> TargetAnalysis:
    """Find, invert, discriminate and rank the targets of a survey.

    Parameters
    ----------
    samples : PositionedSamples
        The imaging stage's samples (ground-balanced; not height-normalised: the inversion
        models the height itself).
    maps : xarray.Dataset
        The imaging stage's grid of ``samples``.
    head : DoubleDHead
        The (calibrated) head model.
    markers : sequence of MarkerSpec
        Known marker positions; their imprints are not targets.
    classifier : ThreatClassifier or None
        A fitted classifier; None fits one from the built-in library for this head.
    threshold_sigma : float
        Detection threshold over the map's noise (:func:`find_anomalies`).
    noise_v : float or None, V
        White noise of one sample per component; None: from the samples' high-order time
        differences (:func:`~sweepmap.targets.invert.difference_noise`), which imprints do
        not disturb even when the head is over targets most of the time.
    clutter_v : float, V
        Spatially smooth residual (soil after the ground balance, drift) per component, in
        quadrature with the smoothed map's white noise (:data:`CLUTTER_V`).
    marker_margin : float or None, m
        Anomalies this close to a marker's row of discs are its imprint; None: 0.75 head
        diameters (the head still senses the end disc when its edge is past it).
    fit_radius : float, m
        Samples within this horizontal distance of an anomaly enter its fit.
    merge_radius : float, m
        Two fits that converged this close (horizontally) found the same object (a side lobe
        of a strong imprint is an anomaly of its own on the map): the one with the higher SNR
        is kept, the other counted in ``merged``.
    soil_shape : (N,) float or None
        The ground balance's height law at the samples (``GroundBalance.height_law``):
        each fit then also fits the soil locally (:func:`fit_dipole`).
    model_sd : float, m
        Systematic error of the forward model (:data:`MODEL_SD_M`), added in quadrature to
        every position sd: the fit's own covariance knows only the noise.
    tensor : bool or None
        Fit a moment tensor (True), an isotropic moment (False), or a tensor only when the
        data call for it (None; :func:`~sweepmap.targets.invert.fit_dipole`).
    release_clutter : bool
        Let the classifier label targets "likely-clutter". Off by default: its threshold is
        calibrated on the library's physics, and on inverted simulated sessions it released
        1 of 17 low-metal mines (the demo's mine among them; docs/targets.md, limits), far
        from the 99.9 % recall it is calibrated for. Off, those targets are "cannot-decide"
        (dug) and keep their p_threat and label.
    spectral : bool
        On a multi-tone survey (``samples.carriers``), fit each target's moment at every
        carrier (:func:`~sweepmap.targets.spectral.carrier_moments`) and classify with the
        spectral features; False: the main carrier only.
    progress : callable(step, fraction) or None

    Returns
    -------
    TargetAnalysis
    """
    say = progress or (lambda step, fraction: None)
    say("anomalies", 0.0)
    usable = samples.flag == 0
    if noise_v is None:
        noise_v = difference_noise(samples.signal[usable])
    if marker_margin is None:
        marker_margin = 0.75 * head.config.diameter_m
    anomalies = find_anomalies(
        maps,
        markers=markers,
        threshold_sigma=threshold_sigma,
        noise_v=noise_v,
        clutter_v=clutter_v,
        marker_margin=marker_margin,
    )
    carriers = tuple(sorted(samples.carriers)) if spectral else ()
    if classifier is None:
        say("classifier", 0.05)
        classifier = default_classifier(head.config, carriers)
    say(f"inversion of {len(anomalies)} anomalies", 0.1)
    # the markers' discs and the other targets are known sources in each fit (fit_dipoles)
    fits = fit_dipoles(
        samples,
        head,
        anomalies.easting,
        anomalies.northing,
        markers=markers,
        radius=fit_radius,
        soil_shape=soil_shape,
        tensor=tensor,
    )
    fits, merged = _merge_duplicates(fits, merge_radius)
    spectra = None
    if carriers:
        say(f"spectra at {len(carriers)} extra carriers", 0.9)
        spectra = carrier_moments(
            samples,
            head,
            np.array([f.position_n for f in fits], float).reshape(-1, 3),
            markers=markers,
            radius=fit_radius,
            soil_shape=soil_shape,
        )
    say("discrimination", 0.95)
    targets = _dig_list(fits, head.config.frequency_hz, classifier, spectra)
    if not release_clutter:
        held = np.where(targets.category == "likely-clutter", "cannot-decide", targets.category)
        targets = replace(targets, category=np.asarray(held, str))
    targets = _with_navigation_sd(targets, samples, fit_radius, model_sd)
    ranked = rank_targets(targets)
    order = np.array([int(str(t)[1:]) - 1 for t in ranked.target_id], dtype=np.int64)
    say("done", 1.0)
    return TargetAnalysis(ranked, anomalies, tuple(fits), order, classifier, merged, spectra)


def _with_navigation_sd(
    targets: Targets, samples: PositionedSamples, radius: float, model_sd: float
) -> Targets:
    """Add the trajectory's own uncertainty and the model floor to each position sd.

    The inversion's covariance takes the sample positions as exact; a navigation error
    shifts the whole imprint with it. It is correlated over the second or so of the passes
    over a target, so it does not average down: the mean variance of the positions used is
    added (horizontal axes; the vertical one goes to the depth). ``model_sd`` is added in
    quadrature on every axis.
    """
    sd = targets.position_sd_n.copy()
    ok = samples.flag == 0
    for k in range(len(targets)):
        p = targets.position_n[k]
        if not np.all(np.isfinite(p)):
            continue
        near = ok & (np.hypot(*(samples.position_n[:, :2] - p[:2]).T) < radius)
        if near.any():
            nav_var = np.nanmean(samples.position_sd_n[near] ** 2, axis=0)
            sd[k] = np.sqrt(sd[k] ** 2 + np.nan_to_num(nav_var))
    return replace(targets, position_sd_n=np.sqrt(sd**2 + model_sd**2))


def _merge_duplicates(fits: list[DipoleFit], radius: float) -> tuple[list[DipoleFit], int]:
    """Drop fits that converged onto an object a stronger fit already holds."""
    order = sorted(range(len(fits)), key=lambda k: -np.nan_to_num(fits[k].snr))
    kept: list[int] = []
    for k in order:
        p = fits[k].position_n
        if not np.all(np.isfinite(p)):
            kept.append(k)  # not converged: it stays, as cannot-analyse
            continue
        if any(
            np.all(np.isfinite(fits[j].position_n))
            and math.hypot(*(p[:2] - fits[j].position_n[:2])) < radius
            for j in kept
        ):
            continue
        kept.append(k)
    kept.sort()
    return [fits[k] for k in kept], len(fits) - len(kept)


def _dig_list(
    fits: Sequence[DipoleFit],
    frequency_hz: float,
    clf: ThreatClassifier,
    spectra: CarrierMoments | None = None,
) -> Targets:
    n = len(fits)
    pol = np.array([f.polarizability for f in fits], dtype=complex)
    principal = (
        np.array([f.principal for f in fits], dtype=complex) if n else np.zeros((0, 3), complex)
    )
    snr = np.array([f.snr for f in fits], dtype=float)
    ok = np.array([f.converged and np.all(np.isfinite(f.position_n)) for f in fits], dtype=bool)
    if spectra is not None and clf.carriers_hz:
        features = features_from_inversion(
            pol, principal, snr, spectra.features(), spectra.ratio_snr
        )
    else:
        features = features_from_inversion(pol, principal, snr)
    cls = clf.classify(features, ok)
    p_threat, category = _with_tensor_evidence(
        fits,
        frequency_hz,
        clf,
        np.asarray(cls.p_threat, float),
        np.asarray(cls.category, str),
        spectra,
    )
    material = np.full(n, "unknown", dtype=object)
    diameter = np.full(n, np.nan)
    for k, f in enumerate(fits):
        if ok[k] and np.isfinite(f.polarizability) and f.polarizability != 0:
            eq = equivalent_sphere(f.polarizability, frequency_hz, snr=f.snr)
            material[k], diameter[k] = eq.material_class, eq.diameter_m
    return Targets(
        target_id=np.array([f"T{k + 1}" for k in range(n)], dtype=str),
        position_n=np.array([f.position_n for f in fits], float).reshape(n, 3),
        position_sd_n=np.array([f.position_sd_n for f in fits], float).reshape(n, 3),
        polarizability=pol,
        polarizability_sd=np.array([f.polarizability_sd for f in fits], float),
        principal=principal.reshape(n, 3),
        snr=snr,
        material=material.astype(str),
        diameter=diameter,
        p_threat=p_threat,
        category=category,
        label=np.asarray(cls.label, str),
        fit_rmse=np.array([f.fit_rmse for f in fits], float),
        area_m2=np.full(n, np.nan),
    )
