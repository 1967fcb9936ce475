"""Screening of the IMU stream before the filter: samples that cannot be integrated.

A strapdown integration trusts every sample. A clipped, frozen or garbage sample integrates
into a wrong velocity and position that the filter's covariance knows nothing about, so its
sigma stops being honest. :func:`screen_imu` finds such samples from the readings alone
(the session need not state the sensors' ranges); the navigation then leaves them out, so
that the filter sees a gap in the IMU stream and bridges it with the gap's own process noise
(:class:`~sweepmap.navigation.config.NavigationConfig` ``gap_acc_sd``, ``gap_rate_sd``),
and the imaging stage flags the detector samples inside it (FLAG_NAVIGATION_GAP).

Clipped samples are not all lost. A clipped component is known where it is not clipped, and
its motion is smooth: a short clipped run (``CLIP_REPAIR_MAX_S``) is reconstructed by a
parabola through the unclipped samples on both sides, never below the limit, and the other
components of the same sample, which are good, are kept. The reconstruction's error is
carried as extra process noise on that axis (``ImuScreen.acc_var``, ``gyro_var``; see
:func:`reconstruct_clipped`). Only runs that cannot be reconstructed are left out.

Rules (each documented with its outcome in docs/reliability.md):

* clipped -- a component sits exactly at its stream's extreme value at least
  ``CLIP_MIN_COUNT`` times, and more often than at the next ``NEIGHBOUR_CODES`` values
  below it (a clipped sensor piles its samples up at its limit, where a natural tail thins
  out; a quantised reading may reach its extreme code a few times without clipping), in at
  least two episodes (hits more than ``CLIP_EPISODE_S`` apart) or in one of at least
  ``CLIP_LONG_S`` (a sensor clips whenever the motion exceeds its range; a smooth peak of a
  quantised reading can dwell on its top code for a few samples by chance: measured in 2 of
  20 fault-free simulated area scans, 5-6 samples within 70 ms);
* stuck -- all three components of a triad repeat exactly for at least ``stuck_s``
  (a live MEMS sensor's noise spans several codes: three axes frozen together are a dead
  or hung sensor);
* garbage -- the local roughness (RMS of the second difference over ``window_s``) of a
  triad exceeds ``garbage_factor`` times its median over the session (random values in a
  stream whose motion is smooth at the IMU rate).

Hand-written: no library screens an IMU stream for these faults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from sweepmap.types import FloatArray

#: Samples at exactly the extreme value of a component for it to be a clipping limit.
CLIP_MIN_COUNT = 3
#: A limit also holds more samples than the next this many distinct values below it.
NEIGHBOUR_CODES = 3
#: Hits of the extreme closer than this [s] belong to one episode.
CLIP_EPISODE_S = 0.1
#: One episode this long [s] is a clip on its own; shorter ones must recur.
CLIP_LONG_S = 0.1
#: Clipped runs up to this long [s] are reconstructed; longer ones are left out (a parabola
#: through the neighbours no longer bounds the motion over them).
CLIP_REPAIR_MAX_S = 1.0
#: Clipped runs closer than this many samples are reconstructed as one (noise near the limit
#: splits a clip into pieces).
CLIP_MERGE_SAMPLES = 5
#: Unclipped samples fitted on each side of a run (at least; as many as the run is long).
CLIP_FIT_SAMPLES = 6
#: sd of a reconstructed value: this fraction of its excess over the limit ...
CLIP_SD_REL_EXCESS = 0.5
#: ... plus this fraction of the limit itself.
CLIP_SD_REL_LIMIT = 0.005


@dataclass(frozen=True)
class ImuScreen:
    """Result of :func:`screen_imu`.

    Attributes
    ----------
    valid : (N,) bool -- samples the filter may integrate (reconstructed ones included).
    reason : (N,) str -- "" for a clean sample, else "clipped", "stuck" or "garbage"
        (the first that applies; a reconstructed sample keeps "clipped").
    counts : dict reason -> int -- samples found by each rule.
    intervals : tuple of (t_start, t_end, reason) -- runs of samples left out, s.
    acc, gyro : (N, 3) float -- the samples with their clipped components reconstructed
        (input units; equal to the input elsewhere).
    acc_var, gyro_var : (N, 3) float -- variance of each reconstructed component, inflated
        for the run's correlation (:func:`reconstruct_clipped`); 0 elsewhere.
    repaired : tuple of (t_start, t_end, reason) -- runs of reconstructed samples, s.
    """

    valid: NDArray[np.bool_]
    reason: NDArray[np.str_]
    counts: dict[str, int]
    intervals: tuple[tuple[float, float, str], ...]
    acc: FloatArray
    gyro: FloatArray
    acc_var: FloatArray
    gyro_var: FloatArray
    repaired: tuple[tuple[float, float, str], ...] = ()

    @property
    def n_invalid(self) -> int:
        return int((~self.valid).sum())


def _recurs(hits: NDArray[np.bool_], t: FloatArray) -> bool:
    """Whether the hits form two episodes or one long one (module docstring)."""
    th = t[hits]
    breaks = np.flatnonzero(np.diff(th) > CLIP_EPISODE_S)
    if breaks.size:
        return True
    return bool(th[-1] - th[0] >= CLIP_LONG_S)


def clipped_components(
    values: FloatArray, t: FloatArray, min_count: int = CLIP_MIN_COUNT
) -> NDArray[np.bool_]:
    """(N, 3) bool: the samples of each component that sit at a clipping limit."""
    out = np.zeros(values.shape, dtype=bool)
    for j in range(values.shape[1]):
        v = values[:, j]
        finite = v[np.isfinite(v)]
        if finite.size < 2 * min_count:
            continue
        for sign in (1.0, -1.0):
            w = sign * finite
            codes, counts = np.unique(w, return_counts=True)  # ascending: the extreme last
            at = int(counts[-1])
            # a pile-up at the extreme: a natural tail thins out towards its maximum
            below = int(counts[-1 - NEIGHBOUR_CODES : -1].sum())
            if codes[-1] != 0.0 and at >= min_count and at > below:
                hits = np.isfinite(v) & (sign * v == codes[-1])
                if _recurs(hits, t):
                    out[:, j] |= hits
    return out


def _stuck(values: FloatArray, min_run: int) -> NDArray[np.bool_]:
    same = np.all(values[1:] == values[:-1], axis=1)
    # a run of k equal steps is k + 1 equal samples
    runs = np.concatenate(([False], same)) | np.concatenate((same, [False]))
    labels, n = ndimage.label(runs)
    if n == 0:
        return np.zeros(values.shape[0], dtype=bool)
    sizes = np.bincount(labels)
    long = sizes >= min_run
    long[0] = False
    return np.asarray(long[labels], dtype=bool)


def _garbage(values: FloatArray, window: int, factor: float) -> NDArray[np.bool_]:
    n = values.shape[0]
    if n < max(5, 2 * window):
        return np.zeros(n, dtype=bool)
    d2 = np.zeros(n)
    d2[1:-1] = np.sum(np.diff(values, n=2, axis=0) ** 2, axis=1)
    rough = np.sqrt(np.maximum(ndimage.uniform_filter1d(d2, window, mode="nearest"), 0.0))
    typical = float(np.median(rough))
    if typical <= 0.0:
        return np.zeros(n, dtype=bool)
    bad = rough > factor * typical
    # the window smears a bad stretch by half a window on each side: shrink it back,
    # keeping at least its core
    core = ndimage.binary_erosion(bad, np.ones(max(1, window // 2), dtype=bool))
    return np.asarray(core | (bad & (np.sqrt(d2) > factor * typical)), dtype=bool)


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    labels, _ = ndimage.label(mask)
    return [(sl[0].start, sl[0].stop) for sl in ndimage.find_objects(labels)]


def reconstruct_clipped(
    time: FloatArray,
    values: FloatArray,
    clipped: NDArray[np.bool_],
    usable: NDArray[np.bool_],
    max_run_s: float = CLIP_REPAIR_MAX_S,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Reconstruct the clipped components of a triad from their unclipped neighbours.

    Each run of a clipped component (runs closer than ``CLIP_MERGE_SAMPLES`` samples are one)
    is replaced by the least-squares parabola in time through the run's unclipped samples and
    ``max(CLIP_FIT_SAMPLES, run length)`` usable unclipped samples on each side, held at or
    beyond the limit the run sits at (a clipped reading only says the truth lies beyond it).
    The sd of a reconstructed value is ``CLIP_SD_REL_EXCESS`` of its excess over the limit
    plus ``CLIP_SD_REL_LIMIT`` of the limit (measured: docs/reliability.md, row 6). The error
    of one run is one smooth curve, not white noise, so the filter, which adds a sample's
    variance for its own step, gets it times the number of clipped samples in the run: their
    sum over the run then bounds the variance of the run's integral (Cauchy-Schwarz). A run
    longer than ``max_run_s``, or with fewer than 3 usable neighbours on a side, is not
    reconstructed. Hand-written: no library reconstructs a clipped inertial stream.

    Parameters
    ----------
    time : (N,) float, s
    values : (N, 3) float -- one triad, any units.
    clipped : (N, 3) bool -- the components at a clipping limit.
    usable : (N,) bool -- samples that may serve as neighbours (not stuck or garbage).
    max_run_s : float, s

    Returns
    -------
    values : (N, 3) float -- reconstructed where possible.
    variance : (N, 3) float -- the filter's variance of each reconstructed component (units^2).
    failed : (N,) bool -- samples with a clipped component that could not be reconstructed.
    """
    t = np.asarray(time, float)
    out = np.array(values, dtype=float, copy=True)
    var = np.zeros_like(out)
    failed = np.zeros(t.size, dtype=bool)
    merge = np.ones(CLIP_MERGE_SAMPLES, dtype=bool)
    for j in range(out.shape[1]):
        hit = clipped[:, j]
        if not hit.any():
            continue
        blocks = ndimage.binary_closing(hit, merge) | hit
        good = usable & ~hit
        for a, b in _runs(blocks):
            inside = np.flatnonzero(hit[a:b]) + a
            n_fit = CLIP_FIT_SAMPLES
            before = np.flatnonzero(good[max(0, a - 2 * n_fit) : a]) + max(0, a - 2 * n_fit)
            after = np.flatnonzero(good[b : b + 2 * n_fit]) + b
            before, after = before[-n_fit:], after[:n_fit]
            if t[b - 1] - t[a] > max_run_s or before.size < 3 or after.size < 3:
                failed[inside] = True
                continue
            fit = np.concatenate([before, np.flatnonzero(good[a:b]) + a, after])
            t0 = t[inside[0]]
            coef = np.polyfit(t[fit] - t0, out[fit, j], 2)
            limit = out[inside, j]
            sign = np.sign(limit)
            rec = sign * np.maximum(sign * np.polyval(coef, t[inside] - t0), np.abs(limit))
            sd = CLIP_SD_REL_EXCESS * np.abs(rec - limit) + CLIP_SD_REL_LIMIT * np.abs(limit)
            out[inside, j] = rec
            var[inside, j] = inside.size * sd**2
    return out, var, failed


def screen_imu(
    time: FloatArray,
    acc: FloatArray,
    gyro: FloatArray,
    *,
    stuck_s: float = 0.05,
    window_s: float = 0.2,
    garbage_factor: float = 30.0,
    repair_clipped: bool = True,
) -> ImuScreen:
    """Samples of an IMU stream that must not be integrated, and the clipped ones repaired.

    Parameters
    ----------
    time : (N,) float, s
    acc, gyro : (N, 3) float -- specific force and rate, any units (the rules are relative).
    stuck_s : float, s
        Shortest run of exactly repeated triad readings taken for a frozen sensor (at least
        5 samples).
    window_s : float, s
        Window of the local roughness for the garbage rule.
    garbage_factor : float
        Local roughness over its session median above which the samples are garbage.
    repair_clipped : bool
        Reconstruct short clipped runs (:func:`reconstruct_clipped`) instead of leaving them
        out.

    Returns
    -------
    ImuScreen
    """
    t = np.asarray(time, float)
    acc = np.asarray(acc, float)
    gyro = np.asarray(gyro, float)
    n = t.size
    reason = np.full(n, "", dtype=object)
    zeros = np.zeros((n, 3))
    if n < 3:
        return ImuScreen(
            np.ones(n, bool), reason.astype(str), {}, (), acc.copy(), gyro.copy(), zeros, zeros
        )
    fs = 1.0 / float(np.median(np.diff(t)))
    min_run = max(5, math.ceil(stuck_s * fs))
    window = max(3, round(window_s * fs))
    clip_acc, clip_gyro = clipped_components(acc, t), clipped_components(gyro, t)
    masks = {
        "clipped": clip_acc.any(axis=1) | clip_gyro.any(axis=1),
        "stuck": _stuck(acc, min_run) | _stuck(gyro, min_run),
        "garbage": _garbage(acc, window, garbage_factor) | _garbage(gyro, window, garbage_factor),
    }
    for name, hit in masks.items():
        reason[(reason == "") & hit] = name
    reason = reason.astype(str)
    counts = {name: int((reason == name).sum()) for name in masks}
    bad = np.asarray(masks["stuck"] | masks["garbage"], dtype=bool)
    out_acc, out_gyro, var_acc, var_gyro = acc.copy(), gyro.copy(), zeros, zeros.copy()
    repaired_mask = np.zeros(n, dtype=bool)
    left_out = reason != ""
    if repair_clipped and masks["clipped"].any():
        out_acc, var_acc, fail_a = reconstruct_clipped(t, acc, clip_acc, ~bad)
        out_gyro, var_gyro, fail_g = reconstruct_clipped(t, gyro, clip_gyro, ~bad)
        repaired_mask = masks["clipped"] & ~(fail_a | fail_g | bad)
        left_out = left_out & ~repaired_mask
        # a sample left out keeps its values: only the filter's integration skips it
        for o, v, src in ((out_acc, var_acc, acc), (out_gyro, var_gyro, gyro)):
            o[left_out] = src[left_out]
            v[left_out] = 0.0
    valid = ~left_out

    def intervals(mask: NDArray[np.bool_]) -> tuple[tuple[float, float, str], ...]:
        return tuple((float(t[a]), float(t[b - 1]), str(reason[a])) for a, b in _runs(mask))

    return ImuScreen(
        np.asarray(valid, dtype=bool),
        reason,
        counts,
        intervals(left_out),
        out_acc,
        out_gyro,
        var_acc,
        var_gyro,
        intervals(repaired_mask),
    )


__all__ = [
    "CLIP_MIN_COUNT",
    "CLIP_REPAIR_MAX_S",
    "ImuScreen",
    "clipped_components",
    "reconstruct_clipped",
    "screen_imu",
]
