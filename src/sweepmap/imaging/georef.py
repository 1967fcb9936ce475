"""Georeferencing: the coil-centre pose at every detector sample (imaging step 1).

Each detector sample gets the navigated coil-centre position (linear interpolation), attitude
(spherical linear interpolation, slerp), position 1-sigma and height above the ground under
the head, at its time stamp plus a clock offset between the detector and the navigation. No
sample is dropped: those whose pose cannot be trusted keep their row and say why in
``flag`` (:data:`sweepmap.types.FLAG_OUTSIDE_NAVIGATION` and the other ``FLAG_*`` bits).

The clock offset can be estimated from the survey itself (:func:`estimate_time_offset`) by
the lag correction of airborne and ground magnetic surveys (Reid 1980 "Aeromagnetic survey
design", Geophysics 45(5); Luyendyk 1997 "Processing of airborne magnetic data", AGSO J. 17):
a wrong offset shifts every imprint along the direction of motion, so the maps of sweeps in
opposite directions disagree; the offset that makes them agree best is the lag.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.ndimage import median_filter

from sweepmap import rotations
from sweepmap.types import (
    FLAG_NAVIGATION_GAP,
    FLAG_NO_HEIGHT,
    FLAG_NOT_FINITE,
    FLAG_OUTSIDE_NAVIGATION,
    FLAG_POSITION_UNCERTAIN,
    FLAG_SATURATED,
    ComplexArray,
    DetectorData,
    FloatArray,
    NavTrajectory,
    PositionedSamples,
)

__all__ = [
    "TimeOffsetEstimate",
    "estimate_time_offset",
    "flag_uncertain_positions",
    "georeference",
    "interpolate_pose",
    "slerp",
]


def slerp(q0: FloatArray, q1: FloatArray, fraction: FloatArray) -> FloatArray:
    """Spherical linear interpolation between unit quaternions, row by row.

    ``q = q0 * exp(fraction * log(conj(q0) * q1))`` along the shorter arc (the sign of the
    relative rotation is chosen with ``w >= 0``), built from :mod:`sweepmap.rotations`.

    Parameters
    ----------
    q0, q1 : (N, 4) float
        Scalar-first unit quaternions.
    fraction : (N,) float
        0 gives ``q0``, 1 gives ``q1``.

    Returns
    -------
    (N, 4) float
        Scalar-first unit quaternions with ``w >= 0``.
    """
    rel = rotations.quat_normalize(rotations.quat_multiply(rotations.quat_conjugate(q0), q1))
    rotvec = rotations.to_rotvec(rel)
    step = rotations.from_rotvec(rotvec * np.asarray(fraction, float)[:, None])
    return rotations.quat_normalize(rotations.quat_multiply(q0, step))


@dataclass(frozen=True)
class _Bracket:
    """Where query times fall in the navigation epochs."""

    index: NDArray[np.intp]  # left epoch, clipped to [0, M - 2]
    fraction: FloatArray  # position inside the interval, clipped to [0, 1]
    outside: NDArray[np.bool_]
    gap: NDArray[np.bool_]


def _bracket(nav_time: FloatArray, t: FloatArray, max_gap_s: float) -> _Bracket:
    m = nav_time.size
    if m < 2:
        raise ValueError("the trajectory needs at least two epochs")
    finite = np.isfinite(t)
    tt = np.where(finite, t, nav_time[0])
    i = np.clip(np.searchsorted(nav_time, tt, side="right") - 1, 0, m - 2)
    dt = nav_time[i + 1] - nav_time[i]
    frac = np.clip((tt - nav_time[i]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
    outside = ~finite | (tt < nav_time[0]) | (tt > nav_time[-1])
    gap = ~outside & (dt > max_gap_s)
    return _Bracket(i, frac, outside, gap)


def interpolate_pose(
    trajectory: NavTrajectory, t: FloatArray, *, max_gap_s: float = 0.05
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
    """Coil-centre pose of a navigated trajectory at arbitrary times.

    Parameters
    ----------
    trajectory : NavTrajectory
    t : (N,) float, s
        Times on the navigation clock.
    max_gap_s : float, s
        Samples inside an interval between navigation epochs longer than this are flagged
        :data:`~sweepmap.types.FLAG_NAVIGATION_GAP` (still interpolated).

    Returns
    -------
    position_n : (N, 3) float, m -- linear interpolation; NaN outside the trajectory.
    quat_nb : (N, 4) float -- slerp; NaN outside.
    position_sd_n : (N, 3) float, m -- linear interpolation of the 1-sigma; NaN outside.
    height : (N,) float, m -- ``upward - ground_offset``; NaN outside or where unknown.
    flag : (N,) int -- OR of FLAG_OUTSIDE_NAVIGATION, FLAG_NAVIGATION_GAP, FLAG_NO_HEIGHT.
    """
    nav_t = np.asarray(trajectory.time, float)
    t = np.asarray(t, float)
    b = _bracket(nav_t, t, max_gap_s)
    i, f = b.index, b.fraction

    def lerp(values: FloatArray) -> FloatArray:
        v0, v1 = values[i], values[i + 1]
        ff = f.reshape((-1,) + (1,) * (values.ndim - 1))
        return np.asarray(v0 + ff * (v1 - v0))

    position = lerp(np.asarray(trajectory.position_n, float))
    sd = lerp(np.asarray(trajectory.position_sd_n, float))
    ground = lerp(np.asarray(trajectory.ground_offset, float))
    quat = slerp(trajectory.quat_nb[i], trajectory.quat_nb[i + 1], f)
    position[b.outside] = np.nan
    sd[b.outside] = np.nan
    quat[b.outside] = np.nan
    height = position[:, 2] - ground
    flag = np.zeros(t.size, dtype=np.int64)
    flag[b.outside] |= FLAG_OUTSIDE_NAVIGATION
    flag[b.gap] |= FLAG_NAVIGATION_GAP
    flag[~np.isfinite(height)] |= FLAG_NO_HEIGHT
    return position, quat, sd, height, flag


def georeference(
    detector: DetectorData,
    trajectory: NavTrajectory,
    *,
    time_offset: float | None = None,
    max_gap_s: float = 0.05,
    full_scale_v: float | Literal["auto"] | None = None,
) -> PositionedSamples:
    """Detector samples with the coil-centre pose at their times.

    The pose of sample ``k`` is that of the trajectory at ``detector.time[k] + time_offset``:
    position and its 1-sigma linearly interpolated, attitude by slerp, height above the ground
    ``upward - ground_offset`` (the navigation's ground offset is the local ground height under
    the head). Every detector sample keeps its row; ``flag`` says why a pose is not
    trustworthy (``sweepmap.types.FLAG_*``):

    * FLAG_OUTSIDE_NAVIGATION -- before the first or after the last epoch (pose NaN);
    * FLAG_NAVIGATION_GAP -- between two epochs more than ``max_gap_s`` apart;
    * FLAG_NO_HEIGHT -- height not finite;
    * FLAG_SATURATED -- ``|re|`` or ``|im|`` at or above ``full_scale_v`` (when given);
    * FLAG_NOT_FINITE -- the reading is NaN or inf.

    Parameters
    ----------
    detector : DetectorData
    trajectory : NavTrajectory
    time_offset : float or None, s
        Added to the detector stamps to put them on the navigation clock. None estimates it
        with :func:`estimate_time_offset` (its 1-sigma goes to ``time_offset_sd``).
    max_gap_s : float, s
        Longest interval between navigation epochs that is interpolated without a flag.
    full_scale_v : float, "auto" or None, V
        ADC full scale of the detector output, for the saturation flag; "auto" finds the
        limits from the readings (:func:`clipped_samples`); None flags nothing.

    Returns
    -------
    PositionedSamples
    """
    t_det = np.asarray(detector.time, float)
    signal = np.asarray(detector.signal, complex)
    offset_sd = 0.0
    if time_offset is None:
        est = estimate_time_offset(detector, trajectory, max_gap_s=max_gap_s)
        time_offset, offset_sd = est.offset, est.sd
    position, quat, sd, height, flag = interpolate_pose(
        trajectory, t_det + time_offset, max_gap_s=max_gap_s
    )
    carriers = {float(f): np.asarray(c, complex) for f, c in detector.carriers.items()}
    # a sample is flagged when any of its channels is: its spectrum is then incomplete
    for channel in (signal, *carriers.values()):
        finite = np.isfinite(channel.real) & np.isfinite(channel.imag)
        flag[~finite] |= FLAG_NOT_FINITE
        if full_scale_v == "auto":
            flag[clipped_samples(channel) & finite] |= FLAG_SATURATED
        elif full_scale_v is not None:
            with np.errstate(invalid="ignore"):
                sat = (np.abs(channel.real) >= full_scale_v) | (
                    np.abs(channel.imag) >= full_scale_v
                )
            flag[sat & finite] |= FLAG_SATURATED
    return PositionedSamples(
        time=t_det,
        signal=signal,
        position_n=position,
        quat_nb=quat,
        position_sd_n=sd,
        height=height,
        flag=flag,
        time_offset=float(time_offset),
        time_offset_sd=float(offset_sd),
        ground_balanced=False,
        carriers=carriers,
    )


def clipped_samples(signal: ComplexArray, min_count: int = 3) -> NDArray[np.bool_]:
    """Samples pinned at the ADC's limits, found from the readings themselves.

    A clipped ADC returns its extreme code for every sample beyond its range, so a stream's
    largest (or smallest) value of a component, reached by at least ``min_count`` samples
    exactly, is taken as a limit: those samples are saturated. A stream that never reaches
    its limits has each extreme once (its values are continuous), and nothing is flagged.
    Use it when the session does not state the detector's full scale.

    Parameters
    ----------
    signal : (N,) complex, V
    min_count : int
        Samples at exactly the extreme value for it to count as a limit.

    Returns
    -------
    (N,) bool
    """
    z = np.asarray(signal, complex)
    out = np.zeros(z.shape, dtype=bool)
    for part in (z.real, z.imag):
        finite = np.isfinite(part)
        if not finite.any():
            continue
        for extreme in (np.max(part[finite]), np.min(part[finite])):
            at = finite & (part == extreme)
            if extreme != 0.0 and int(at.sum()) >= min_count:
                out |= at
    return out


# --------------------------------------------------------------------------------------------
# Lag (time offset) estimation
# --------------------------------------------------------------------------------------------


def _running_baseline(t: FloatArray, x: FloatArray, window_s: float) -> FloatArray:
    """Slow robust baseline of ``x(t)``: medians of blocks of ``window_s / 4``, a running
    median over 5 blocks (about ``window_s``), linearly interpolated back to ``t``. O(N log N)
    at any sampling rate, unlike a sample-by-sample running median."""
    block = max(window_s / 4.0, 1e-9)
    label = np.floor((t - t[0]) / block).astype(np.int64)
    uniq, inv = np.unique(label, return_inverse=True)
    med = np.asarray(ndimage.median(x, labels=inv, index=np.arange(uniq.size)), float)
    centre = np.asarray(ndimage.mean(t, labels=inv, index=np.arange(uniq.size)), float)
    smooth = median_filter(med, size=min(5, med.size), mode="nearest")
    return np.asarray(np.interp(t, centre, smooth))


@dataclass(frozen=True)
class TimeOffsetEstimate:
    """Result of :func:`estimate_time_offset`.

    Attributes
    ----------
    offset : float, s -- to add to the detector stamps.
    sd : float, s -- 1-sigma, from a bootstrap over sweeps.
    candidates : (K,) float, s -- the offsets tried.
    cost : (K,) float, V^2 -- disagreement of the two directions at each candidate.
    sweep_direction : (2,) float -- unit (easting, northing) of the dominant sweep direction.
    n_sweeps : int -- sweeps (runs of one direction) used.
    """

    offset: float
    sd: float
    candidates: FloatArray
    cost: FloatArray
    sweep_direction: FloatArray
    n_sweeps: int


def _parabola_minimum(x: FloatArray, y: FloatArray, half_width: int) -> float:
    """Sub-step location of the minimum of ``y(x)``: least-squares parabola through the
    minimum and ``half_width`` neighbours each side (the lowest sample if not convex)."""
    k = int(np.nanargmin(y))
    lo, hi = max(0, k - half_width), min(x.size, k + half_width + 1)
    xs, ys = x[lo:hi], y[lo:hi]
    ok = np.isfinite(ys)
    if ok.sum() >= 3:
        a, b, _ = np.polyfit(xs[ok] - x[k], ys[ok], 2)
        if a > 0:
            vertex = -b / (2.0 * a)
            if abs(vertex) <= (xs[-1] - xs[0]):
                return float(x[k] + vertex)
    return float(x[k])


def _direction_cost(
    cells: NDArray[np.intp],
    corner_w: FloatArray,
    n_cells: int,
    value: FloatArray,
    plus: NDArray[np.bool_],
    weight: FloatArray,
) -> float:
    """Disagreement of the +along and -along maps on the cells both cover.

    Samples are spread on the four surrounding cell centres with bilinear weights
    (cloud-in-cell), which makes the cost continuous in the offset. The cost is
    ``sum_c w_c |mean_c+ - mean_c-|^2 / sum_c w_c`` with ``w_c = n+ n- / (n+ + n-)`` (the
    inverse variance of the difference of two means, up to the sample variance).

    ``cells`` and ``corner_w`` are (4, N); ``value`` (N, 2); ``plus`` and ``weight`` (N,).
    """
    out = []
    for sel in (plus, ~plus):
        c = cells[:, sel].ravel()
        w = (corner_w[:, sel] * weight[sel]).ravel()
        n = np.bincount(c, weights=w, minlength=n_cells)
        s = [
            np.bincount(c, weights=w * np.tile(value[sel, j], 4), minlength=n_cells)
            for j in range(2)
        ]
        out.append((n, s))
    (n1, s1), (n2, s2) = out
    both = (n1 > 0.25) & (n2 > 0.25)
    if not both.any():
        return float("nan")
    n1b, n2b = n1[both], n2[both]
    d2 = sum((s1[j][both] / n1b - s2[j][both] / n2b) ** 2 for j in range(2))
    w = n1b * n2b / (n1b + n2b)
    return float(np.sum(w * d2) / np.sum(w))


def estimate_time_offset(
    detector: DetectorData,
    trajectory: NavTrajectory,
    *,
    search_s: float = 0.1,
    step_s: float = 0.002,
    cell_m: float = 0.02,
    fit_half_width_s: float = 0.015,
    min_speed: float = 0.1,
    baseline_s: float = 4.0,
    n_bootstrap: int = 50,
    max_gap_s: float = 0.05,
    max_rate_hz: float = 100.0,
    seed: int = 0,
) -> TimeOffsetEstimate:
    """Clock offset between the detector and the navigation from the survey itself.

    Lag correction of magnetic surveys (module docstring): with a wrong offset ``d`` every
    imprint is displaced by ``v (d - d_true)`` along the velocity ``v``, in opposite senses on
    sweeps in opposite directions. For each candidate ``d`` in ``[-search_s, search_s]``
    (steps of ``step_s``) the samples moving faster than ``min_speed`` along (+) and against
    (-) the dominant sweep direction (the principal axis of the horizontal velocity) are
    binned on a grid of ``cell_m`` cells at their positions at ``time + d``, and the cost is
    the weighted mean squared difference of the two mean complex maps on the cells both cover.
    The minimum is located to a fraction of a step by a least-squares parabola through the
    lowest cost and its neighbours. A slow robust baseline (block medians, about ``baseline_s``;
    :func:`_running_baseline`) is subtracted from
    the signal first (it does not depend on ``d``) so that slow drift and the mean soil level
    do not add to the disagreement.

    The 1-sigma is the standard deviation of the minimum over ``n_bootstrap`` resamplings of
    the sweeps with replacement (a sweep is a run of samples in one direction), which keeps
    the correlation of the errors within a sweep.

    Parameters
    ----------
    detector : DetectorData
    trajectory : NavTrajectory
    search_s : float, s -- half-width of the searched interval (centred on 0).
    step_s : float, s -- candidate spacing.
    cell_m : float, m -- grid cell of the two maps.
    fit_half_width_s : float, s -- half-width of the parabola fit about the lowest cost.
    min_speed : float, m/s -- slower samples (turns) are not used.
    baseline_s : float, s -- window of the running median removed from the signal.
    n_bootstrap : int -- bootstrap resamplings for the 1-sigma (0: sd NaN).
    max_gap_s : float, s -- samples in longer gaps of the navigation are not used.
    max_rate_hz : float, Hz -- faster detector streams are averaged in blocks down to this
        rate first (0: never).
    seed : int -- of the bootstrap.

    Returns
    -------
    TimeOffsetEstimate

    Raises
    ------
    ValueError
        If there are no sweeps in both directions inside the navigation span.
    """
    t = np.asarray(detector.time, float)
    sig = np.asarray(detector.signal, complex)
    ok = np.isfinite(sig.real) & np.isfinite(sig.imag) & np.isfinite(t)
    t, sig = t[ok], sig[ok]
    if t.size < 10:
        raise ValueError("too few finite detector samples")
    value = np.stack(
        [
            sig.real - _running_baseline(t, sig.real, baseline_s),
            sig.imag - _running_baseline(t, sig.imag, baseline_s),
        ],
        axis=1,
    )
    dt_med = float(np.median(np.diff(t)))
    k = math.ceil(1.0 / (dt_med * max_rate_hz)) if max_rate_hz > 0 else 1
    if k > 1:
        # block means (centred stamps, so no delay): the lag needs no more than ~100 Hz
        m = (t.size // k) * k
        t = t[:m].reshape(-1, k).mean(axis=1)
        value = value[:m].reshape(-1, k, 2).mean(axis=1)
        dt_med *= k

    nav_t = np.asarray(trajectory.time, float)
    pos_n = np.asarray(trajectory.position_n, float)
    vel = np.stack([np.interp(t, nav_t, trajectory.velocity_n[:, j]) for j in range(2)], axis=1)
    inside = (t - search_s >= nav_t[0]) & (t + search_s <= nav_t[-1])
    inside &= ~_bracket(nav_t, t, max_gap_s).gap & np.all(np.isfinite(vel), axis=1)
    if inside.sum() < 10:
        raise ValueError("too few detector samples inside the navigation span")
    _, _, vt = np.linalg.svd(vel[inside], full_matrices=False)
    direction = vt[0] / np.linalg.norm(vt[0])
    along = vel @ direction
    use = inside & (np.abs(along) > min_speed)
    plus_all = along > 0
    # sweeps: runs of one direction among the used samples
    idx = np.flatnonzero(use)
    if idx.size < 10:
        raise ValueError("too few moving samples inside the navigation span")
    breaks = np.flatnonzero(
        (np.diff(plus_all[idx].astype(np.int8)) != 0) | (np.diff(idx) > 1 + int(0.2 / dt_med))
    )
    sweep = np.zeros(idx.size, dtype=np.intp)
    sweep[breaks + 1] = 1
    sweep = np.cumsum(sweep)
    n_sweeps = int(sweep[-1]) + 1
    plus = plus_all[idx]
    if plus.all() or (~plus).all():
        raise ValueError("no sweeps in both directions: the lag cannot be estimated")
    tv, val = t[idx], value[idx]

    candidates = np.arange(-search_s, search_s + 0.5 * step_s, step_s)
    lo = np.array([np.nanmin(pos_n[:, 0]), np.nanmin(pos_n[:, 1])]) - cell_m
    span = np.array([np.nanmax(pos_n[:, 0]), np.nanmax(pos_n[:, 1])]) + cell_m - lo
    shape = np.ceil(span / cell_m).astype(int) + 1
    n_cells = int(shape[0] * shape[1])
    if n_cells > 20_000_000:
        raise ValueError(
            f"the trajectory spans {span[0]:.0f} m x {span[1]:.0f} m: too large a grid for the "
            "lag estimate (the positions have diverged?)"
        )

    def splat(d: float) -> tuple[NDArray[np.intp], FloatArray]:
        """Cells (4, N) and bilinear corner weights (4, N) at offset d (computed on demand
        so that memory stays O(N) for long, fast-sampled sessions)."""
        fe = (np.interp(tv + d, nav_t, pos_n[:, 0]) - lo[0]) / cell_m
        fn = (np.interp(tv + d, nav_t, pos_n[:, 1]) - lo[1]) / cell_m
        fe, fn = np.nan_to_num(fe), np.nan_to_num(fn)
        ie = np.clip(np.floor(fe).astype(np.intp), 0, shape[0] - 2)
        jn = np.clip(np.floor(fn).astype(np.intp), 0, shape[1] - 2)
        ue, un = np.clip(fe - ie, 0.0, 1.0), np.clip(fn - jn, 0.0, 1.0)
        base = jn * shape[0] + ie
        cells = np.stack([base, base + 1, base + shape[0], base + shape[0] + 1])
        corner = np.stack([(1 - ue) * (1 - un), ue * (1 - un), (1 - ue) * un, ue * un])
        return cells, corner

    ones = np.ones(idx.size)
    cost = np.array(
        [_direction_cost(*splat(float(d)), n_cells, val, plus, ones) for d in candidates]
    )
    half = max(2, round(fit_half_width_s / step_s))
    offset = _parabola_minimum(candidates, cost, half)
    sd = float("nan")
    if n_bootstrap > 0:
        # the resampled minima stay near the full-data one: search 2.5 fit half-widths
        k0 = int(np.nanargmin(cost))
        lo_k, hi_k = max(0, k0 - 5 * half // 2), min(candidates.size, k0 + 5 * half // 2 + 1)
        rng = np.random.default_rng(seed)
        weights = [
            np.bincount(rng.integers(0, n_sweeps, n_sweeps), minlength=n_sweeps)[sweep].astype(
                float
            )
            for _ in range(n_bootstrap)
        ]
        boot = np.empty((n_bootstrap, hi_k - lo_k))
        for col, k in enumerate(range(lo_k, hi_k)):
            cells, corner = splat(float(candidates[k]))
            for b, w in enumerate(weights):
                boot[b, col] = _direction_cost(cells, corner, n_cells, val, plus, w)
        sub = candidates[lo_k:hi_k]
        draws = [_parabola_minimum(sub, c, half) for c in boot if np.isfinite(c).any()]
        if len(draws) > 1:
            sd = float(np.std(draws, ddof=1))
    return TimeOffsetEstimate(
        offset=offset,
        sd=sd,
        candidates=candidates,
        cost=cost,
        sweep_direction=direction,
        n_sweeps=n_sweeps,
    )


def flag_uncertain_positions(
    samples: PositionedSamples, max_position_sd_m: float
) -> PositionedSamples:
    """``samples`` with FLAG_POSITION_UNCERTAIN set where the horizontal position is more
    uncertain than ``max_position_sd_m``.

    The measure is the growth of the horizontal variance (easting plus northing) over its
    smallest value in the session, as a 1-sigma: an uncertainty common to every sample --
    the unknown start of a survey without markers, the site frame's own offset -- shifts
    the whole map but does not blur it, while what the navigation lost since its best
    moment does. Such a sample is left out of the maps and the inversion, like every
    flagged one: an object under it could be anywhere within a few sigma, too far for a dig
    list entry. The ground it covered becomes a cannot-analyse area
    (:mod:`sweepmap.imaging.quality`).
    """
    if not max_position_sd_m > 0:
        raise ValueError(f"max_position_sd_m must be positive, got {max_position_sd_m!r}")
    sd = np.asarray(samples.position_sd_n, float)[:, :2]
    var = sd[:, 0] ** 2 + sd[:, 1] ** 2
    finite = np.isfinite(var)
    floor = float(np.min(var[finite])) if finite.any() else 0.0
    with np.errstate(invalid="ignore"):
        uncertain = np.sqrt(np.maximum(var - floor, 0.0)) > max_position_sd_m
    flag = np.asarray(samples.flag, np.int64).copy()
    flag[uncertain] |= FLAG_POSITION_UNCERTAIN
    return dataclasses.replace(samples, flag=flag)
