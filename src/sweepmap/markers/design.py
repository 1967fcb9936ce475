"""Marker design: rank candidate codes by mutual distinguishability (thesis section 5.1.3).

Every candidate (code of 2-5 Fe/Al discs, pitch >= 50 mm, the thesis' smallest pitch at which
steel and aluminium remain distinguishable) is modelled over a bank of heights by the physics
templates (:mod:`sweepmap.markers.templates`). The **distance** of two imprints ``A`` and ``B``
is ``1 - max rho``, ``rho = Re<A, B> / (|A| |B|)`` maximised over time shift, over both pass
directions of ``B`` and over the bank heights of ``B`` (speed is a time scale, absorbed by
comparing in distance): 0 = indistinguishable, up to 2 for opposite signals. A code whose
reversal is itself (a palindrome such as ``FeAlAlFe``) gives no pass direction; a pair of
codes that are each other's reversal cannot be told apart at all -- only one of them is
ever a candidate.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import fftconvolve

from sweepmap.markers.templates import FieldGrid, grid_template
from sweepmap.physics import head as headmod
from sweepmap.types import HeadConfig, MarkerSpec

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Candidate:
    """A candidate code.

    Attributes
    ----------
    code : str
    pitch_m : float, m
    palindrome : bool -- its reversal is itself: the pass direction cannot be inferred.
    direction_distance : float -- distance between the two pass directions (0 for a
        palindrome; small = the direction is hard to tell).
    nearest : str -- the most similar other candidate (``code@pitch``).
    nearest_distance : float -- its distance.
    """

    code: str
    pitch_m: float
    palindrome: bool
    direction_distance: float
    nearest: str
    nearest_distance: float


@dataclass(frozen=True)
class MarkerDesign:
    """Result of :func:`design_markers`.

    Attributes
    ----------
    ranking : tuple of Candidate -- all candidates, most distinguishable first.
    proposal : tuple of MarkerSpec -- the proposed set (ids ``M1`` ...).
    min_separation : float -- smallest pairwise distance within the proposal.
    distances : (C, C) float -- pairwise distance matrix of the ranking's order.
    """

    ranking: tuple[Candidate, ...]
    proposal: tuple[MarkerSpec, ...]
    min_separation: float
    distances: FloatArray


def _canonical_codes(disc_counts: Sequence[int]) -> list[str]:
    out = []
    for k in disc_counts:
        for combo in itertools.product(("Fe", "Al"), repeat=int(k)):
            if len(set(combo)) < 2:
                continue  # a single material carries no code (and no direction)
            code, rev = "".join(combo), "".join(combo[::-1])
            if rev < code:
                continue  # a code and its reversal are the same marker passed the other way
            out.append(code)
    return out


def _max_corr(a: NDArray[np.complex128], b: NDArray[np.complex128]) -> float:
    c = fftconvolve(a, np.conj(b)[::-1], mode="full").real
    return float(c.max() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-30))


def design_markers(
    n_markers: int,
    *,
    disc_counts: Sequence[int] = (2, 3, 4),
    pitches_m: Sequence[float] = (0.05,),
    heights_m: Sequence[float] = (0.07, 0.10, 0.13),
    lateral_m: float = 0.03,
    min_separation: float = 0.1,
    head: HeadConfig | None = None,
    step_m: float = 0.004,
) -> MarkerDesign:
    """Rank candidate codes and propose ``n_markers`` mutually distinguishable markers.

    Parameters
    ----------
    n_markers : int, >= 1
    disc_counts : sequence of int, each 2-6
    pitches_m : sequence of float, m, each >= 0.05 (thesis section 5.1.3)
    heights_m : sequence of float, m -- bank heights compared.
    lateral_m : float, m -- lateral offset of the compared imprints.
    min_separation : float
        Guaranteed smallest pairwise distance of the proposal (0-2).
    head : HeadConfig, optional -- default the ATMID head.
    step_m : float, m -- along-track sampling of the compared imprints.

    Returns
    -------
    MarkerDesign

    Raises
    ------
    ValueError
        On bad input, or when no set of ``n_markers`` candidates reaches ``min_separation``.
    """
    if n_markers < 1:
        raise ValueError("n_markers must be >= 1")
    if not disc_counts or any(not 2 <= int(k) <= 6 for k in disc_counts):
        raise ValueError("disc counts must be between 2 and 6")
    if not pitches_m or any(p < 0.05 for p in pitches_m):
        raise ValueError("pitches must be >= 0.05 m (thesis section 5.1.3)")
    if not 0.0 <= min_separation <= 2.0:
        raise ValueError("min_separation must be in [0, 2]")
    cfg = head or HeadConfig()
    grid = FieldGrid.build(headmod.build_head(cfg), 0.005)
    codes = _canonical_codes(disc_counts)
    cands = [(c, float(p)) for c in codes for p in pitches_m]
    if len(cands) < n_markers:
        raise ValueError(f"only {len(cands)} candidate codes for {n_markers} markers")
    s = np.arange(-0.45, 0.45 + 1e-9, step_m)
    temps = []
    for code, pitch in cands:
        mk = MarkerSpec("c", code, pitch, 0.0, 0.0)
        temps.append(
            [grid_template(grid, mk, cfg.frequency_hz, s, h, lateral_m, 0.0) for h in heights_m]
        )
    n = len(cands)
    dist = np.zeros((n, n))
    direction = np.zeros(n)
    for i in range(n):
        direction[i] = 1.0 - min(_max_corr(a, a[::-1]) for a in temps[i])
        for j in range(i + 1, n):
            best = -1.0
            for a in temps[i]:
                for b in temps[j]:
                    best = max(best, _max_corr(a, b), _max_corr(a, b[::-1]))
            dist[i, j] = dist[j, i] = 1.0 - best
    np.fill_diagonal(dist, np.inf)
    nearest = dist.argmin(axis=1)
    score = dist.min(axis=1) + 0.5 * np.minimum(direction, dist.min(axis=1))
    order = np.argsort(-score)
    ranking = tuple(
        Candidate(
            code=cands[i][0],
            pitch_m=cands[i][1],
            palindrome=cands[i][0] == "".join(reversed(_pairs(cands[i][0]))),
            direction_distance=float(direction[i]),
            nearest=f"{cands[nearest[i]][0]}@{cands[nearest[i]][1]:g}",
            nearest_distance=float(dist[i, nearest[i]]),
        )
        for i in order
    )
    # greedy max-min selection, starting from the best-ranked candidate
    chosen = [int(order[0])]
    while len(chosen) < n_markers:
        rest = [i for i in range(n) if i not in chosen]
        gains = [min(dist[i, j] for j in chosen) for i in rest]
        chosen.append(rest[int(np.argmax(gains))])
    sep = float(min((dist[i, j] for i in chosen for j in chosen if i < j), default=np.inf))
    if sep < min_separation:
        raise ValueError(
            f"no set of {n_markers} markers reaches a separation of {min_separation:g} "
            f"(best found {sep:.3f}); allow more discs or pitches"
        )
    proposal = tuple(
        MarkerSpec(f"M{k + 1}", cands[i][0], cands[i][1], 0.0, 0.0) for k, i in enumerate(chosen)
    )
    d = dist[np.ix_(order, order)]
    np.fill_diagonal(d, 0.0)
    return MarkerDesign(ranking=ranking, proposal=proposal, min_separation=sep, distances=d)


def _pairs(code: str) -> list[str]:
    return [code[i : i + 2] for i in range(0, len(code), 2)]
