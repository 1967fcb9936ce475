"""Static-interval detection and orientation coverage of a multi-position calibration session.

A multi-position calibration (thesis section 5.2.1: 36 positions, 3 x 12 about x, y and z)
alternates static poses and rotations. The static poses are found as imu_tk does (Tedaldi,
Pretto, Menegatti, ICRA 2014, section IV-A): the accelerometer variance over a sliding window
is compared with a threshold that is an integer multiple of the variance measured during the
initial static period, and the multiple is chosen by the calibration residual it leads to.

The detector differs from imu_tk's in three documented ways:

* a detected interval is the *union* of the quiet windows, which locates the pose's ends
  (imu_tk's interval is the run of quiet window centres, half a window shorter at each end);
  that shorter *core* is kept too and carries the statistics (means, biases, integration
  limits), since a slow motion onset can hide in the outer half windows;
* the gyroscope can be required to be quiet too (``gyro=``): a rotation about the vertical
  leaves the specific force unchanged, so the accelerometer alone merges the poses of the
  12 rotations about a vertical axis of the thesis' routine;
* without a score, the multiple is chosen from the stability of the number of intervals.

References
----------
D. Tedaldi, A. Pretto, E. Menegatti, "A robust and easy to implement method for IMU
calibration without external equipments", ICRA 2014, pp. 3042-3049.
P. Nováček, thesis (2017), section 5.2.2: "at least 3 positions per each quadrant and each
axis".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sweepmap.conventions import DEG

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Candidate threshold multiples searched when ``threshold_factor`` is None: 2..10, as in
#: imu_tk's ``calibrateAcc`` (``th_mult = 2 .. 10``). A factor of 1 puts the threshold at the
#: static variance itself, so half the static windows fail it and poses fragment.
DEFAULT_FACTORS: tuple[int, ...] = tuple(range(2, 11))
#: Number of consecutive candidate multiples that must give the same interval count for that
#: count to be called stable (automatic choice without a score).
STABLE_RUN = 3
#: Fewest intervals a candidate multiple must give to be scored (imu_tk's min_num_intervals_).
MIN_INTERVALS_TO_SCORE = 12
#: Percentile of the sliding-window variance magnitudes that stands in for the static
#: variance when the length of the initial static period is not given.
NOISE_FLOOR_PERCENTILE = 10.0


@dataclass(frozen=True)
class StaticIntervals:
    """Static intervals of a recording (K of them, in time order).

    Attributes
    ----------
    start_index, end_index : (K,) int -- sample range ``[start, end)`` (end exclusive): every
        sample covered by a quiet window.
    start_time, end_time : (K,) float, s -- time of the first and of the last static sample.
    core_start_index, core_end_index : (K,) int -- the interval without half a window at each
        end, ``[start + h, end - h)``: the samples whose centred window is quiet (imu_tk's
        interval). A slow motion onset can hide in the first or last half window of a quiet
        window (the simulator's calibration rotations are 0.1-0.2 deg into their turn when
        the variance notices them), so statistics, biases and integration limits use the core.
    mean : (K, 3) float -- mean of the detector's input (the accelerometer, in its units) over
        each core.
    std : (K, 3) float -- sample standard deviation (ddof=1) over each core.
    count : (K,) int -- samples per core.
    threshold : float -- the threshold on the window-variance magnitude [unit^2].
    used_factor : float -- threshold / reference variance.
    reference_variance : float -- magnitude of the per-axis variance of the initial static
        period [unit^2] (or the noise-floor stand-in, see :func:`detect_static_intervals`).
    window_samples : int -- odd length of the sliding window [samples].
    factor_scan : tuple of (factor, n_intervals, score) -- every candidate tried when the
        factor was chosen automatically (score NaN when not scored); empty otherwise.
    """

    start_index: IntArray
    end_index: IntArray
    start_time: FloatArray
    end_time: FloatArray
    core_start_index: IntArray
    core_end_index: IntArray
    mean: FloatArray
    std: FloatArray
    count: IntArray
    threshold: float
    used_factor: float
    reference_variance: float = math.nan
    window_samples: int = 0
    factor_scan: tuple[tuple[float, int, float], ...] = field(default=())

    def __len__(self) -> int:
        return int(self.start_index.size)

    @property
    def duration(self) -> FloatArray:
        """(K,) float, s -- ``end_time - start_time``."""
        return np.asarray(self.end_time - self.start_time, dtype=float)


def _window_variance(values: FloatArray, n: int) -> FloatArray:
    """(N - n + 1,) magnitude of the per-axis variance (ddof=0) over windows of n samples;
    entry j covers samples [j, j + n)."""
    x = values - values.mean(axis=0)  # centre first: the cumulative sums stay small
    zero = np.zeros((1, values.shape[1]))
    c1 = np.concatenate([zero, np.cumsum(x, axis=0)])
    c2 = np.concatenate([zero, np.cumsum(x * x, axis=0)])
    s1 = (c1[n:] - c1[:-n]) / n
    s2 = (c2[n:] - c2[:-n]) / n
    return np.asarray(np.linalg.norm(np.maximum(s2 - s1 * s1, 0.0), axis=1))


def _runs(mask: NDArray[np.bool_]) -> tuple[IntArray, IntArray]:
    """Start (inclusive) and end (exclusive) indices of the runs of True in ``mask``."""
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    return np.flatnonzero(d == 1).astype(np.int64), np.flatnonzero(d == -1).astype(np.int64)


@dataclass(frozen=True)
class _Prepared:
    time: FloatArray
    acc: FloatArray
    n_window: int
    channels: tuple[tuple[FloatArray, float], ...]  # (window variance, reference) per sensor


def _prepare(
    time: FloatArray,
    acc: FloatArray,
    gyro: FloatArray | None,
    initial_static_s: float | None,
    window_s: float,
) -> _Prepared:
    n_samples = len(time)
    dt = float(np.median(np.diff(time)))
    n = max(3, round(window_s / dt))
    n += 1 - n % 2  # odd, centred
    if n >= n_samples:
        raise ValueError(f"window of {n} samples does not fit in {n_samples} samples")
    channels = []
    for values in (acc,) if gyro is None else (acc, gyro):
        wv = _window_variance(values, n)
        if initial_static_s is not None:
            init = time < time[0] + initial_static_s
            if init.sum() < n:
                raise ValueError(
                    f"initial static period of {initial_static_s} s holds {init.sum()} samples,"
                    f" fewer than the window ({n})"
                )
            ref = float(np.linalg.norm(values[init].var(axis=0)))
        else:
            ref = float(np.percentile(wv, NOISE_FLOOR_PERCENTILE))
        if not ref > 0:
            raise ValueError("the reference (static) variance is zero: constant signal?")
        channels.append((wv, ref))
    return _Prepared(time, acc, n, tuple(channels))


def _detect(prep: _Prepared, factor: float, min_duration_s: float) -> StaticIntervals:
    n_samples = len(prep.time)
    n = prep.n_window
    quiet_centre = np.ones(n_samples - n + 1, dtype=bool)
    for wv, ref in prep.channels:
        quiet_centre &= wv < factor * ref
    # union of the quiet windows: window j covers samples [j, j + n)
    cover = np.zeros(n_samples + 1, dtype=np.int64)
    idx = np.flatnonzero(quiet_centre)
    np.add.at(cover, idx, 1)
    np.add.at(cover, idx + n, -1)
    static = np.cumsum(cover[:n_samples]) > 0
    start, end = _runs(static)
    h = n // 2
    core_start, core_end = start + h, end - h
    t = prep.time
    long_enough = core_end > core_start
    long_enough[long_enough] = (
        t[core_end[long_enough] - 1] - t[core_start[long_enough]]
    ) >= min_duration_s
    start, end = start[long_enough], end[long_enough]
    core_start, core_end = core_start[long_enough], core_end[long_enough]
    pairs = list(zip(core_start, core_end, strict=True))
    mean = np.array([prep.acc[s:e].mean(axis=0) for s, e in pairs]).reshape(-1, 3)
    std = np.array([prep.acc[s:e].std(axis=0, ddof=1) for s, e in pairs]).reshape(-1, 3)
    ref = prep.channels[0][1]
    return StaticIntervals(
        start_index=start,
        end_index=end,
        start_time=t[start],
        end_time=t[end - 1],
        core_start_index=core_start,
        core_end_index=core_end,
        mean=mean,
        std=std,
        count=(core_end - core_start).astype(np.int64),
        threshold=float(factor * ref),
        used_factor=float(factor),
        reference_variance=ref,
        window_samples=n,
    )


def _stable_choice(factors: list[float], counts: list[int]) -> int:
    """Index of the smallest factor that starts a run of ``STABLE_RUN`` equal counts;
    failing that, the first factor of the longest run of equal counts."""
    best, best_len = 0, 0
    i = 0
    while i < len(factors):
        j = i
        while j + 1 < len(factors) and counts[j + 1] == counts[i]:
            j += 1
        run = j - i + 1
        if counts[i] > 0 and run >= STABLE_RUN:
            return i
        if counts[i] > 0 and run > best_len:
            best, best_len = i, run
        i = j + 1
    return best


def detect_static_intervals(
    time: ArrayLike,
    acc: ArrayLike,
    initial_static_s: float | None = None,
    window_s: float = 1.0,
    threshold_factor: float | None = None,
    min_duration_s: float = 1.0,
    *,
    gyro: ArrayLike | None = None,
    score: Callable[[StaticIntervals], float] | None = None,
    factors: Iterable[float] = DEFAULT_FACTORS,
) -> StaticIntervals:
    """Find the static intervals of a multi-position calibration recording.

    A window of ``window_s`` (odd number of samples) slides over the record; its variance
    magnitude is ``|(var_x, var_y, var_z)|`` (ddof 0), as in imu_tk. A window is *quiet* when
    that magnitude is below ``threshold = factor * reference``, the reference being the
    variance magnitude over the initial static period (Tedaldi et al. 2014, sec. IV-A). Every
    sample covered by at least one quiet window is static; a run of static samples is an
    interval when its core (the run without half a window at each end, i.e. imu_tk's run of
    quiet window centres) lasts at least ``min_duration_s``.

    Parameters
    ----------
    time : (N,) float, s -- increasing sample times.
    acc : (N, 3) float -- accelerometer samples, any unit (raw counts are fine).
    initial_static_s : float or None, s
        Length of the static period at the start of the record. None: the reference is the
        10th percentile of the sliding-window variance magnitudes (a noise-floor stand-in;
        give the length when it is known, as imu_tk requires).
    window_s : float, s -- sliding-window length (imu_tk: 101 samples at 100 Hz).
    threshold_factor : float or None
        The multiple of the reference. None: chosen among ``factors``. With ``score`` given,
        every factor that yields at least 12 intervals is scored by ``score(intervals)``
        (smaller is better, e.g. the residual of an accelerometer calibration on the interval
        means, as imu_tk does) and the best one is kept (ties: the smaller factor). Without
        ``score``, the smallest factor that starts a run of 3 consecutive candidates giving the
        same number of intervals is kept (failing that, the start of the longest such run):
        below it, noise bursts split static poses; above it the count no longer depends on the
        threshold.
    min_duration_s : float, s -- intervals whose core is shorter (first to last sample) are
        dropped (imu_tk: 100 samples).
    gyro : (N, 3) float or None, keyword-only
        When given, a window must also be quiet in the gyroscope (same factor, with the
        gyroscope's own reference variance). Rotations about the vertical do not change the
        specific force and are invisible to the accelerometer alone.
    score : callable(StaticIntervals) -> float, optional, keyword-only
        Calibration residual used to choose the factor (see ``threshold_factor``); a NaN or
        infinite value, or a ValueError, ArithmeticError or LinAlgError raised, discards that
        factor.
    factors : iterable of float, keyword-only -- candidates, default 2, 3, ..., 10 (imu_tk).

    Returns
    -------
    StaticIntervals
        Indices, times and the accelerometer mean and std over the core of each interval, the
        threshold and the factor used; ``factor_scan`` lists the candidates when the factor
        was chosen.

    Raises
    ------
    ValueError
        Inconsistent shapes, a window longer than the record, or no candidate factor giving
        an interval (or a scorable set of intervals).
    """
    t = np.asarray(time, dtype=float)
    a = np.asarray(acc, dtype=float)
    if t.ndim != 1 or a.shape != (t.size, 3):
        raise ValueError(f"time must be (N,) and acc (N, 3); got {t.shape} and {a.shape}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("time must be strictly increasing")
    g = None
    if gyro is not None:
        g = np.asarray(gyro, dtype=float)
        if g.shape != a.shape:
            raise ValueError(f"gyro must have the shape of acc {a.shape}; got {g.shape}")
    prep = _prepare(t, a, g, initial_static_s, window_s)
    if threshold_factor is not None:
        return _detect(prep, float(threshold_factor), min_duration_s)

    cands = [float(f) for f in factors]
    if not cands:
        raise ValueError("no candidate threshold factors")
    results = [_detect(prep, f, min_duration_s) for f in cands]
    counts = [len(r) for r in results]
    scores = [math.nan] * len(cands)
    if score is not None:
        for i, r in enumerate(results):
            if counts[i] < MIN_INTERVALS_TO_SCORE:
                continue
            try:
                value = float(score(r))
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                continue
            if math.isfinite(value):
                scores[i] = value
        finite = [i for i, s in enumerate(scores) if math.isfinite(s)]
        if not finite:
            raise ValueError(
                f"no threshold factor gave a scorable set of >= {MIN_INTERVALS_TO_SCORE}"
                f" intervals (counts {dict(zip(cands, counts, strict=True))})"
            )
        chosen = min(finite, key=lambda i: (scores[i], cands[i]))
    else:
        if max(counts) == 0:
            raise ValueError("no static interval found with any threshold factor")
        chosen = _stable_choice(cands, counts)
    scan = tuple((cands[i], counts[i], scores[i]) for i in range(len(cands)))
    r = results[chosen]
    return StaticIntervals(
        start_index=r.start_index,
        end_index=r.end_index,
        start_time=r.start_time,
        end_time=r.end_time,
        core_start_index=r.core_start_index,
        core_end_index=r.core_end_index,
        mean=r.mean,
        std=r.std,
        count=r.count,
        threshold=r.threshold,
        used_factor=r.used_factor,
        reference_variance=r.reference_variance,
        window_samples=r.window_samples,
        factor_scan=scan,
    )


def average_intervals(
    intervals: StaticIntervals, values: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Means and standard errors of another stream over the static intervals.

    Parameters
    ----------
    intervals : StaticIntervals -- from :func:`detect_static_intervals` on the same time base.
    values : (N, 3) float -- e.g. the gyroscope or the magnetometer, sample-aligned with the
        stream the intervals were detected on.

    Returns
    -------
    mean : (K, 3) float -- mean over the core of each interval (as ``intervals.mean``).
    sem : (K, 3) float -- standard error of each mean, ``std(ddof=1) / sqrt(count)`` (white
        noise assumed; correlated noise makes it optimistic).
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"values must be (N, 3); got {v.shape}")
    if len(intervals) and int(intervals.core_end_index.max()) > len(v):
        raise ValueError("values are shorter than the record the intervals were found in")
    means = np.empty((len(intervals), 3))
    sems = np.empty((len(intervals), 3))
    cores = zip(intervals.core_start_index, intervals.core_end_index, strict=True)
    for k, (s, e) in enumerate(cores):
        chunk = v[s:e]
        means[k] = chunk.mean(axis=0)
        sems[k] = chunk.std(axis=0, ddof=1) / math.sqrt(len(chunk)) if len(chunk) > 1 else np.nan
    return means, sems


#: The plane of each body axis, as the (first, second) axes of a right-handed angle about it.
_PLANES = ((1, 2), (2, 0), (0, 1))
AXIS_NAMES = ("x", "y", "z")


@dataclass(frozen=True)
class CoverageReport:
    """How well a set of static positions covers the quadrants about each axis.

    Attributes
    ----------
    counts : (3, 4) int -- ``counts[a, q]``: positions in quadrant q about body axis a
        (see :func:`orientation_coverage`).
    angle : (K, 3) float, rad -- angle of each position's direction about each axis, in
        [0, 2 pi); NaN where the direction is too close to that axis to count.
    min_per_quadrant : int -- the requirement (thesis: 3).
    warnings : list of str -- one line per quadrant below the requirement; empty when covered.
    """

    counts: IntArray
    angle: FloatArray
    min_per_quadrant: int
    warnings: list[str]

    @property
    def ok(self) -> bool:
        """True when every quadrant of every axis holds ``min_per_quadrant`` positions."""
        return not self.warnings


def orientation_coverage(
    means: ArrayLike,
    min_per_quadrant: int = 3,
    min_in_plane: float = 0.5,
    boundary_tol: float = 5.0 * DEG,
) -> CoverageReport:
    """Check "at least 3 positions per each quadrant and each axis" (thesis section 5.2.2).

    Each position is the direction ``u`` of the sensed field (gravity for the accelerometer,
    the geomagnetic field for the magnetometer) in sensor axes. For body axis x the position's
    angle is ``atan2(u_z, u_y)``, for y ``atan2(u_x, u_z)``, for z ``atan2(u_y, u_x)`` (the
    angle of a right-handed rotation about that axis, in [0, 2 pi)). Quadrant q (0-3) holds
    the angles ``[q * 90 deg - boundary_tol, (q + 1) * 90 deg - boundary_tol)``: the quadrant
    boundaries are moved back by ``boundary_tol`` so that a position on a boundary (the level
    poses of a table-top routine sit at exactly 0, 90, 180, 270 deg) always falls in the
    quadrant that starts there, not in one picked by noise. Each position counts once per axis.
    This matches the 3 x 12 routine the thesis recommends: 12 positions 30 deg apart about an
    axis put 3 in each of its 4 quadrants.

    A position counts for an axis only when its component in that axis' plane is at least
    ``min_in_plane`` (0.5: the direction is within 60 deg of the plane); closer to the axis, a
    rotation about it barely moves the field.

    Parameters
    ----------
    means : (K, 3) float -- mean field vector of each static position (any unit, any length).
    min_per_quadrant : int -- requirement per quadrant and axis.
    min_in_plane : float -- in [0, 1], see above.
    boundary_tol : float, rad -- see above.

    Returns
    -------
    CoverageReport
    """
    m = np.asarray(means, dtype=float).reshape(-1, 3)
    norm = np.linalg.norm(m, axis=1)
    u = m / np.where(norm > 0, norm, 1.0)[:, None]
    counts = np.zeros((3, 4), dtype=np.int64)
    angle = np.full((len(u), 3), np.nan)
    quarter = 0.5 * math.pi
    for a, (i, j) in enumerate(_PLANES):
        use = (np.hypot(u[:, i], u[:, j]) >= min_in_plane) & (norm > 0)
        ang = np.mod(np.arctan2(u[:, j], u[:, i]), 2 * math.pi)
        angle[use, a] = ang[use]
        quadrant = np.floor(np.mod(ang + boundary_tol, 2 * math.pi) / quarter).astype(int) % 4
        counts[a] = np.bincount(quadrant[use], minlength=4)
    warnings = []
    for a in range(3):
        for q in range(4):
            if counts[a, q] < min_per_quadrant:
                warnings.append(
                    f"axis {AXIS_NAMES[a]}, quadrant {q + 1} ({q * 90}-{(q + 1) * 90} deg): "
                    f"{counts[a, q]} position(s), fewer than {min_per_quadrant}"
                )
    return CoverageReport(counts, angle, min_per_quadrant, warnings)
