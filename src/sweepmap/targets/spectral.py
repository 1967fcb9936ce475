"""Spectral features of a multi-tone survey: each target's moment at every extra carrier.

A multi-tone detector (thesis section 5.1.2; issue 7) reads the same imprint at several
carriers. Once the dipole fit at the main carrier has placed a target, its response at
carrier ``f`` is linear in the moment, so the isotropic moment ``M(f)`` follows from a linear
least-squares fit at the fixed position (:func:`carrier_moments`): the unit design column of
the head driven at ``f`` (:func:`sweepmap.physics.head.at_frequency`,
:func:`sweepmap.targets.invert.dipole_design`), the other targets within reach as further
columns, the markers' discs subtracted as known sources, and a complex constant for what the
ground balance left. The main carrier is refitted the same way, so that every carrier sees
the same position and the same weighting of the imprint.

The spectral features (:func:`spectral_features`) are, per extra carrier ``c``,

* ``log10 |M_c / M_0|`` -- how the moment's size changes with frequency. The depth error of
  the fit scales every carrier's ``|M|`` alike, so the ratio is much better determined than
  ``|M|`` itself; it rises with frequency for a non-ferrous conductor (induction) and falls
  for a ferrous one (its permeable in-phase part is cancelled by eddy currents);
* ``arg(M_c / M_0)`` [rad]: the phase spectrum relative to the main carrier, which moves
  along the induction curve with ``omega mu sigma a^2`` -- material and size together. Being
  a ratio it is free of the fit's geometry factor, sign included (an elongated object seen
  by a fixed-position isotropic fit can come out negative at every carrier).

Hand-written: no library fits moments of a dipole at fixed positions through a head model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sweepmap import rotations
from sweepmap.physics import head as headmod
from sweepmap.targets.classify import spectral_features
from sweepmap.targets.invert import (
    difference_noise,
    dipole_design,
    marker_sources,
    source_response,
)
from sweepmap.types import MarkerSpec, PositionedSamples

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

__all__ = ["CarrierMoments", "carrier_moments", "spectral_features"]


@dataclass(frozen=True)
class CarrierMoments:
    """Isotropic moments of N targets at the carriers of a multi-tone survey.

    Attributes
    ----------
    frequencies_hz : (C,) float, Hz -- the extra carriers, ascending.
    main_hz : float, Hz -- the main carrier (``[head] frequency_hz``).
    moment_main : (N,) complex, m^3 -- fixed-position isotropic moment at the main carrier.
    moment : (N, C) complex, m^3 -- the same at each extra carrier (NaN where not fitted).
    snr : (N, C) float -- peak modelled amplitude over the larger of the carrier's white
        noise sd and the fit's residual RMS.
    snr_main : (N,) float -- the same at the main carrier.
    noise_v : (C,) float, V -- each carrier's white noise per component.
    residual_v : (N, C) float, V -- RMS of the complex residual of each carrier's fit.
    residual_main_v : (N,) float, V -- the same at the main carrier.
    """

    frequencies_hz: FloatArray
    main_hz: float
    moment_main: ComplexArray
    moment: ComplexArray
    snr: FloatArray
    snr_main: FloatArray
    noise_v: FloatArray
    residual_v: FloatArray
    residual_main_v: FloatArray

    def features(self) -> FloatArray:
        """(N, 2C) float: :func:`spectral_features` of these moments."""
        return spectral_features(self.moment_main, self.moment)

    @property
    def ratio_snr(self) -> FloatArray:
        """(N, C) float: SNR of each spectral ratio ``M_c / M_0``, both fits' noise together
        (``1 / sqrt(1 / snr_c^2 + 1 / snr_0^2)``)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(1.0 / np.sqrt(1.0 / self.snr**2 + 1.0 / self.snr_main[:, None] ** 2))


def _fit_carrier(
    samples: PositionedSamples,
    signal: ComplexArray,
    head: headmod.DoubleDHead,
    positions_n: FloatArray,
    markers: Sequence[MarkerSpec],
    radius: float,
    soil_shape: FloatArray | None,
) -> tuple[ComplexArray, FloatArray, float, FloatArray]:
    """Moments (N,), SNRs (N,), the noise sd and the residual RMS (N,) of one carrier at
    fixed target positions."""
    n = len(positions_n)
    moments = np.full(n, np.nan + 0j)
    snr = np.full(n, np.nan)
    rms = np.full(n, np.nan)
    usable = (samples.flag == 0) & np.isfinite(signal.real) & np.isfinite(signal.imag)
    noise = difference_noise(signal[usable]) if usable.sum() > 16 else float("nan")
    placed = np.all(np.isfinite(positions_n), axis=1)
    sources = marker_sources(markers, head.config.frequency_hz)
    for k in np.flatnonzero(placed):
        p = positions_n[k]
        rows = usable & (np.hypot(*(samples.position_n[:, :2] - p[:2]).T) < radius)
        if rows.sum() < 8:
            continue
        pos = samples.position_n[rows]
        rot = rotations.as_matrix(samples.quat_nb[rows])
        data = signal[rows].copy()
        for where, moment in sources:
            if math.hypot(*(where[:2] - p[:2])) < radius + 0.3:
                data -= source_response(head, where, moment, pos, rot)
        # the other targets whose imprint reaches these samples share the fit
        others = [
            j
            for j in np.flatnonzero(placed)
            if j != k and math.hypot(*(positions_n[j, :2] - p[:2])) < 2.0 * radius
        ]
        cols = [dipole_design(head, p, pos, rot, tensor=False)[:, 0]]
        cols += [dipole_design(head, positions_n[j], pos, rot, tensor=False)[:, 0] for j in others]
        cols.append(np.ones(len(data), complex))
        if soil_shape is not None and np.all(np.isfinite(soil_shape[rows])):
            # what the ground balance left of the soil keeps its height law at every carrier
            cols.append(soil_shape[rows].astype(complex))
        design = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(design, data, rcond=None)
        moments[k] = coef[0]
        rms[k] = float(np.sqrt(np.mean(np.abs(data - design @ coef) ** 2)))
        # the SNR against the residual, not only the white noise: model error (an
        # anisotropic object seen as isotropic) and smooth clutter do not average away
        floor = max(noise, rms[k]) if np.isfinite(noise) else rms[k]
        if floor > 0:
            snr[k] = float(np.max(np.abs(cols[0] * coef[0])) / floor)
    return moments, snr, noise, rms


def carrier_moments(
    samples: PositionedSamples,
    head: headmod.DoubleDHead,
    positions_n: FloatArray,
    *,
    markers: Sequence[MarkerSpec] = (),
    radius: float = 0.12,
    soil_shape: FloatArray | None = None,
) -> CarrierMoments:
    """Isotropic moment of each target at the main and every extra carrier, position fixed.

    Parameters
    ----------
    samples : PositionedSamples
        Ground-balanced samples with ``carriers`` (the imaging stage's).
    head : DoubleDHead
        The (calibrated) head at the main carrier.
    positions_n : (N, 3) float, m
        Target centres from the main-carrier fits (rows with NaN are skipped).
    markers : sequence of MarkerSpec
        Known markers: their discs' responses at each carrier are subtracted.
    radius : float, m
        Samples within this horizontal distance of a target enter its fit (as the main fit's
        ``fit_radius``).
    soil_shape : (N_samples,) float or None
        The ground balance's height law at the samples (``GroundBalance.height_law``): a
        nuisance column with a free complex coefficient at each carrier.

    Returns
    -------
    CarrierMoments
    """
    pos = np.asarray(positions_n, float).reshape(-1, 3)
    freqs = np.array(sorted(samples.carriers), float)
    shape = None if soil_shape is None else np.asarray(soil_shape, float)
    m0, s0, _, r0 = _fit_carrier(samples, samples.signal, head, pos, markers, radius, shape)
    moments = np.full((len(pos), len(freqs)), np.nan + 0j)
    snr = np.full((len(pos), len(freqs)), np.nan)
    noise = np.full(len(freqs), np.nan)
    rms = np.full((len(pos), len(freqs)), np.nan)
    for c, f in enumerate(freqs):
        head_f = headmod.at_frequency(head, float(f))
        moments[:, c], snr[:, c], noise[c], rms[:, c] = _fit_carrier(
            samples, samples.carriers[float(f)], head_f, pos, markers, radius, shape
        )
    return CarrierMoments(
        freqs, head.config.frequency_hz, m0, moments, snr, s0, noise, rms, r0
    )
