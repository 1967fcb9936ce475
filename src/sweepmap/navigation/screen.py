"""Screening of the IMU stream before the filter: samples that cannot be integrated.

A strapdown integration trusts every sample. A clipped, frozen or garbage sample integrates
into a wrong velocity and position that the filter's covariance knows nothing about, so its
sigma stops being honest. :func:`screen_imu` finds such samples from the readings alone
(the session need not state the sensors' ranges); the navigation then leaves them out, so
that the filter sees a gap in the IMU stream and bridges it with the gap's own process noise
(:class:`~sweepmap.navigation.config.NavigationConfig` ``gap_acc_sd``, ``gap_rate_sd``),
and the imaging stage flags the detector samples inside it (FLAG_NAVIGATION_GAP).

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


@dataclass(frozen=True)
class ImuScreen:
    """Result of :func:`screen_imu`.

    Attributes
    ----------
    valid : (N,) bool -- samples the filter may integrate.
    reason : (N,) str -- "" for a valid sample, else "clipped", "stuck" or "garbage"
        (the first that applies).
    counts : dict reason -> int
    intervals : tuple of (t_start, t_end, reason) -- runs of invalid samples, s.
    """

    valid: NDArray[np.bool_]
    reason: NDArray[np.str_]
    counts: dict[str, int]
    intervals: tuple[tuple[float, float, str], ...]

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


def _clipped(
    values: FloatArray, t: FloatArray, min_count: int = CLIP_MIN_COUNT
) -> NDArray[np.bool_]:
    out = np.zeros(values.shape[0], dtype=bool)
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
                    out |= hits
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


def screen_imu(
    time: FloatArray,
    acc: FloatArray,
    gyro: FloatArray,
    *,
    stuck_s: float = 0.05,
    window_s: float = 0.2,
    garbage_factor: float = 30.0,
) -> ImuScreen:
    """Samples of an IMU stream that must not be integrated.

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

    Returns
    -------
    ImuScreen
    """
    t = np.asarray(time, float)
    n = t.size
    reason = np.full(n, "", dtype=object)
    if n < 3:
        return ImuScreen(np.ones(n, bool), reason.astype(str), {}, ())
    fs = 1.0 / float(np.median(np.diff(t)))
    min_run = max(5, math.ceil(stuck_s * fs))
    window = max(3, round(window_s * fs))
    tests = (
        ("clipped", lambda v: _clipped(v, t)),
        ("stuck", lambda v: _stuck(v, min_run)),
        ("garbage", lambda v: _garbage(v, window, garbage_factor)),
    )
    for name, test in tests:
        hit = np.zeros(n, dtype=bool)
        for v in (np.asarray(acc, float), np.asarray(gyro, float)):
            hit |= test(v)
        reason[(reason == "") & hit] = name
    reason = reason.astype(str)
    valid = reason == ""
    counts = {name: int((reason == name).sum()) for name, _ in tests}
    intervals: list[tuple[float, float, str]] = []
    labels, _ = ndimage.label(~valid)
    for sl in ndimage.find_objects(labels):
        a, b = sl[0].start, sl[0].stop
        intervals.append((float(t[a]), float(t[b - 1]), str(reason[a])))
    return ImuScreen(np.asarray(valid, dtype=bool), reason, counts, tuple(intervals))


__all__ = ["CLIP_MIN_COUNT", "ImuScreen", "screen_imu"]
