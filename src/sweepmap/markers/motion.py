"""Marker fixes with a motion prior ("map matching"; docs/markers.md).

A preliminary trajectory (:class:`sweepmap.types.NavTrajectory`, the navigation run without
marker fixes) gives, for every detector sample, the head's attitude, its height and the shape
of its relative motion. Its absolute position drifts (it is unaided), so it is used only for
relative motion and attitude; each candidate's model is

``z(t) = g * sum_discs response(R_mb(t)^T (disc_m - p_m(t))) + baseline(t)``,
``p_m(t) = R_mn (p_nav(t) - c_marker) + (d_along + dv (t - t_ref), d_across, dh)``

with the marker-frame offset ``(d_along, d_across)``, a constant along-track velocity error
``dv``, a height offset ``dh`` (prior ``height_sd_m``), the complex gain ``g`` (prior 1 +-
``motion_gain_sd``: the templates are absolute) and a complex quadratic baseline (soil,
drift; projected out). The fit is a compiled Levenberg-Marquardt on the field grid with an
analytic Jacobian (:func:`sweepmap.markers.kernel.motion_fit`).

Detection: the signal of each pass (between turns of the prior's along-axis motion) is
resampled to along-track distance and correlated in space with each marker's template (no
speed grid; a reversed pass is the same function of position). Identification: every marker
hypothesis is fitted; the best residual wins, with a margin to the runner-up; targets, soil
and noise fail the chi-square, gain or amplitude tests.

This module never imports :mod:`sweepmap.navigation`; it takes the container only.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sweepmap import rotations
from sweepmap.markers import kernel
from sweepmap.markers.geometry import consistent, fixes_on_sweep_lines
from sweepmap.markers.latency import LatencyEstimate, residual_latency
from sweepmap.types import MarkerFixes, MarkerSpec, NavTrajectory, Session

if TYPE_CHECKING:
    from sweepmap.markers.detect import MarkerConfig, MarkerDetection
    from sweepmap.markers.templates import TemplateBank

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Progress = Callable[[str, float], None]

#: Fitted parameters of the motion model, in order (m, m, m/s, m, -, -, m/s).
MOTION_PARAM_NAMES = (
    "d_along",
    "d_across",
    "dv_along",
    "dh",
    "gain_re",
    "gain_im",
    "dv_across",
)
N_PARAMS = len(MOTION_PARAM_NAMES)


@dataclass(frozen=True)
class MotionFit:
    """The motion-model fit of one candidate (attached to its Detection).

    Attributes
    ----------
    theta : (7,) float -- ``MOTION_PARAM_NAMES``.
    cov : (7, 7) float -- ``H^-1`` in units of the measured sigma (the CRB of the model).
    index : (N,) int -- detector samples of the window.
    model_v : (N,) complex, V -- fitted marker imprint (gain applied, no baseline).
    lateral_sign_ambiguous : bool -- the mirrored lateral offset fits about as well.
    rss_mirror : float -- residual of the best opposite-sign lateral fit [sigma^2].
    rss : float -- residual of this fit [sigma^2].
    """

    theta: FloatArray
    cov: FloatArray
    index: NDArray[np.int64]
    model_v: ComplexArray
    lateral_sign_ambiguous: bool
    rss_mirror: float
    rss: float = math.nan


def prior_at(motion: NavTrajectory, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position (N, 3), velocity (N, 3) and attitude matrices body -> site (N, 3, 3) of the
    prior at times ``t`` (linear interpolation; quaternions sign-aligned and renormalised)."""
    tt = np.asarray(motion.time, float)
    pos = np.column_stack([np.interp(t, tt, motion.position_n[:, k]) for k in range(3)])
    vel = np.column_stack([np.interp(t, tt, motion.velocity_n[:, k]) for k in range(3)])
    q = np.array(motion.quat_nb, float, copy=True)
    flip = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    flip[flip == 0] = 1.0
    q[1:] *= np.cumprod(flip)[:, None]
    qi = np.column_stack([np.interp(t, tt, q[:, k]) for k in range(4)])
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    return pos, vel, rotations.as_matrix(qi)


def range_height(
    session: Session,
    motion: NavTrajectory,
    t: FloatArray,
    *,
    min_sensors: int = 1,
    smooth_s: float = 1.5,
) -> FloatArray:
    """Height [m] of the coil centre above the ground at times ``t`` from the range sensors.

    Sensor k at ``position_b`` looking along ``direction_b`` (body axes, about the coil
    centre) reads the slant range ``r``; the ground point is ``p + R_nb (position_b + r
    direction_b)``, so the coil centre is ``-(R_nb (position_b + r direction_b))_up`` above
    it. ``R_nb`` is the prior's attitude (its tilt is good; its position is not used). Per
    range epoch the median over the sensors that see the ground (finite, looking down), then
    linear interpolation to ``t``; NaN everywhere when there are no usable readings.
    """
    rd = session.range
    sensors = session.config.range_sensors
    out = np.full(len(t), np.nan)
    if rd is None or not sensors or len(rd.time) == 0:
        return out
    tr = np.asarray(rd.time, float)
    inside = (tr >= motion.time[0]) & (tr <= motion.time[-1])
    if not np.any(inside):
        return out
    tr = tr[inside]
    ranges = np.asarray(rd.ranges, float)[inside][:, : len(sensors)]
    _, _, r_nb = prior_at(motion, tr)
    heights = np.full(ranges.shape, np.nan)
    for k, sk in enumerate(sensors[: ranges.shape[1]]):
        p_b = np.asarray(sk.position_b, float)
        d_b = np.asarray(sk.direction_b, float)
        a_up = r_nb[:, 2, :] @ p_b
        d_up = r_nb[:, 2, :] @ d_b
        r = ranges[:, k]
        ok = np.isfinite(r) & (r > 0) & (d_up < -0.5)
        heights[ok, k] = -(a_up[ok] + r[ok] * d_up[ok])
    good = np.sum(np.isfinite(heights), axis=1) >= min_sensors
    if not np.any(good):
        return out
    med = np.nanmedian(heights[good], axis=1)
    if smooth_s <= 0.0:
        return np.interp(t, tr[good], med)
    # the prior's upward is smooth over a second but offset by decimetres; the ranges are
    # absolute but carry noise, the roughness and early vegetation returns: a running median
    # of their difference over ``smooth_s`` is the offset, the prior keeps the shape
    tg = tr[good]
    up = np.interp(tg, motion.time, motion.position_n[:, 2])
    diff = med - up
    off = _running_median(tg, diff, smooth_s)
    return np.interp(t, motion.time, motion.position_n[:, 2]) + np.interp(t, tg, off)


def _running_median(t: FloatArray, x: FloatArray, width_s: float) -> FloatArray:
    """Median of ``x`` over ``|t' - t| <= width_s / 2`` at every sample (``t`` sorted)."""
    lo = np.searchsorted(t, t - 0.5 * width_s, side="left")
    hi = np.searchsorted(t, t + 0.5 * width_s, side="right")
    x = np.ascontiguousarray(x, dtype=float)
    if not np.all(np.isfinite(x)):  # the compiled running median needs finite values
        return np.array([np.median(x[a:b]) for a, b in zip(lo, hi, strict=True)])
    return np.asarray(kernel.window_medians(x, lo, hi))


def _r_mn(axis: float) -> FloatArray:
    c, s = math.cos(axis), math.sin(axis)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _segments(v_along: FloatArray, v_min: float) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of monotonic passes (|v| above ``v_min``, constant sign)."""
    lab = np.where(np.abs(v_along) > v_min, np.sign(v_along), 0.0)
    edges = np.flatnonzero(np.diff(lab) != 0) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(lab)]])
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if lab[a] != 0]


def _space_kernels(tmpls: list[ComplexArray]) -> tuple[FloatArray, list[ComplexArray]]:
    """The template side of :func:`_space_best`, once per marker: the reversed unit ramp and
    each template with its local linear baseline removed, normalised, conjugated and
    reversed (so that a convolution is the correlation)."""
    w = len(tmpls[0])
    x = np.arange(w) - (w - 1) / 2.0
    ramp = x / np.sqrt(np.sum(x**2))
    kernels = []
    for tmpl in tmpls:
        tt = tmpl - tmpl.mean()
        tt = tt - ramp * np.sum(ramp * tt)
        tn = tt / max(np.linalg.norm(tt), 1e-30)
        kernels.append(np.ascontiguousarray(np.conj(tn)[::-1]))
    return np.ascontiguousarray(ramp[::-1]), kernels


def _space_best(zg: ComplexArray, ramp_rev: FloatArray, kernels: list[ComplexArray]) -> FloatArray:
    """Best over the templates of the normalised real correlation of a signal on a distance
    grid with a template (both with a local linear baseline removed); ``len(zg) - w + 1``
    values ('valid'). The signal's windowed energy is computed once for all templates; the
    correlations are direct (81-tap kernels on a few hundred points: faster than FFTs)."""
    w = len(ramp_rev)
    c1 = np.concatenate([[0.0], np.cumsum(np.abs(zg) ** 2)])
    cz = np.concatenate([[0.0], np.cumsum(zg)])
    sum2 = c1[w:] - c1[:-w]
    sum1 = cz[w:] - cz[:-w]
    proj = np.convolve(zg, ramp_rev, mode="valid")
    energy = np.maximum(sum2 - np.abs(sum1) ** 2 / w - np.abs(proj) ** 2, 1e-30)
    norm = np.sqrt(energy)
    best = np.full(len(energy), -np.inf)
    for kern in kernels:
        best = np.maximum(best, np.convolve(zg, kern, mode="valid").real / norm)
    return best


@dataclass(frozen=True)
class _Window:
    """One candidate's fit window: ``cand`` its index, ``idx`` the detector samples within
    ``window_half_m`` of the peak, ``t_ref`` the time the prior passes the peak."""

    cand: int
    axis: float
    idx: NDArray[np.int64]
    t_ref: float
    a_peak: float


def _candidate_windows(
    cands: list[tuple[float, int, int, float, float]],
    along_ax: dict[float, FloatArray],
    t: FloatArray,
    cfg: MarkerConfig,
) -> dict[float, list[_Window]]:
    """The fit windows of the candidates, grouped by marker axis (candidates with fewer than
    ``min_window_samples`` samples are dropped)."""
    out: dict[float, list[_Window]] = {}
    for ic, (axis, i0, i1, a_pk, _score) in enumerate(cands):
        along = along_ax[axis][i0:i1]
        sel = np.flatnonzero(np.abs(along - a_pk) <= cfg.window_half_m)
        if len(sel) < cfg.min_window_samples:
            continue
        idx = sel + i0
        tw = t[idx]
        a_w = along[sel]
        if a_w[-1] > a_w[0]:
            t_ref = float(np.interp(a_pk, a_w, tw))
        else:
            t_ref = float(np.interp(a_pk, a_w[::-1], tw[::-1]))
        out.setdefault(axis, []).append(_Window(ic, axis, idx, t_ref, a_pk))
    return out


def _fit_axis(
    axis: float,
    wins: list[_Window],
    mids: list[str],
    markers: dict[str, MarkerSpec],
    terms: dict[str, tuple[FloatArray, ComplexArray, ComplexArray]],
    t: FloatArray,
    z: ComplexArray,
    pos: FloatArray,
    r_nb: FloatArray,
    pos_sd_h: FloatArray,
    vel_sd_h: FloatArray,
    grid: Any,
    sigma: float,
    cfg: MarkerConfig,
    l_starts: tuple[float, ...],
    pmean: FloatArray,
    pw: FloatArray,
) -> list[tuple[_Window, list[tuple[str, Any, float, Any]], FloatArray]]:
    """Fit every marker hypothesis on ``axis`` from every lateral start in every window, in
    one compiled call (:func:`sweepmap.markers.kernel.motion_fit_batch`).

    ``pw`` (7,) are the priors' weights; the along-track velocity error's (index 2) is set
    per window from the prior's own velocity sd along the axis at ``t_ref`` (``vel_sd_h``,
    (n, 2) easting and northing, m/s), with ``MarkerConfig.dv_sd_floor_m_s`` in quadrature
    and at most ``dv_sd_m_s``.

    Returns, per window, ``(window, hypotheses, tau)`` with ``hypotheses`` a list of
    ``(marker id, [(rss, theta, cov, m) per lateral start], lat0, pos0)`` in the order of
    ``mids`` (gated-out hypotheses omitted), ``lat0`` the prior's lateral offset at
    ``t_ref`` and ``pos0`` (n, 3) its coil positions in that marker's frame.
    """
    n_w, n_m, n_s = len(wins), len(mids), len(l_starts)
    lens = np.array([len(w.idx) for w in wins], dtype=np.int64)
    win_ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    idx_all = np.concatenate([w.idx for w in wins])
    t_ref = np.array([w.t_ref for w in wins])
    tau_all = t[idx_all] - np.repeat(t_ref, lens)
    z_all = np.ascontiguousarray(z[idx_all])
    r_mn = _r_mn(axis)
    rot_all = np.ascontiguousarray(np.einsum("ij,njk->nik", r_mn, r_nb[idx_all]))
    u = np.array([math.cos(axis), math.sin(axis)])
    pos_w = pos[idx_all]
    pos0_all = np.empty((n_m, len(idx_all), 3))
    a_mk = np.empty(n_m)
    for j, mid in enumerate(mids):
        mk = markers[mid]
        c = np.array([mk.easting, mk.northing, -mk.depth_m])
        pos0_all[j] = (pos_w - c) @ r_mn.T
        a_mk[j] = float(c[:2] @ u)
    # starts and bounds, relative to the prior's lateral offset at the peak
    lat0 = np.empty((n_w, n_m))
    active = np.ones((n_w, n_m), dtype=np.bool_)
    for w, win in enumerate(wins):
        a, e = win_ptr[w], win_ptr[w + 1]
        tw = t[win.idx]
        for j in range(n_m):
            lat0[w, j] = float(np.interp(win.t_ref, tw, pos0_all[j, a:e, 1]))
            if cfg.prior_gate_sigmas > 0.0:
                # optional: the prior's absolute position, trusted only to its own sd
                gate = cfg.prior_gate_sigmas * float(np.interp(win.t_ref, tw, pos_sd_h[win.idx]))
                gate = max(gate, cfg.prior_gate_min_m)
                active[w, j] = math.hypot(win.a_peak - a_mk[j], lat0[w, j]) <= gate
    a_pk = np.array([w.a_peak for w in wins])
    d_al = a_mk[None, :] - a_pk[:, None]  # (W, M)
    # the prior knows the head's speed to about 1 % on a sweep; a loose dv lets the imprint's
    # spatial scale, which the discs' pitch measures only coarsely, move it (docs/markers.md)
    sd_e = np.interp(t_ref, t, vel_sd_h[:, 0])
    sd_n = np.interp(t_ref, t, vel_sd_h[:, 1])
    sd_al = np.hypot(np.hypot(u[0] * sd_e, u[1] * sd_n), cfg.dv_sd_floor_m_s)
    sd_al = np.where(np.isfinite(sd_al), np.minimum(sd_al, cfg.dv_sd_m_s), cfg.dv_sd_m_s)
    pw_w = np.repeat(pw[None, :], n_w, axis=0)
    pw_w[:, 2] = 1.0 / sd_al
    theta0 = np.zeros((n_w, n_m, n_s, N_PARAMS))
    theta0[..., 0] = d_al[:, :, None]
    theta0[..., 1] = np.array(l_starts)[None, None, :] - lat0[:, :, None]
    theta0[..., 4] = 1.0
    lo = np.empty_like(theta0)
    hi = np.empty_like(theta0)
    lo[..., 0] = theta0[..., 0] - 0.1
    hi[..., 0] = theta0[..., 0] + 0.1
    lo[..., 1] = (-cfg.max_lateral_m - lat0)[:, :, None]
    hi[..., 1] = (cfg.max_lateral_m - lat0)[:, :, None]
    lo[..., 2:] = np.array([-0.5, -0.05, 0.2, -1.0, -0.5])
    hi[..., 2:] = np.array([0.5, 0.05, 3.0, 1.0, 0.5])
    disc = [terms[mid] for mid in mids]
    disc_ptr = np.concatenate([[0], np.cumsum([len(d[0]) for d in disc])]).astype(np.int64)
    # parallel over the windows from the main thread only: a background thread (the live
    # worker, a batch task) may run beside another parallel kernel, which numba's workqueue
    # threading layer does not survive; both give the same bits
    in_main = threading.current_thread() is threading.main_thread()
    batch = kernel.motion_fit_batch if in_main else kernel.motion_fit_batch_serial
    theta, h, rss, m = batch(
        (
            win_ptr,
            tau_all,
            z_all,
            rot_all,
            pos0_all,
            active,
            disc_ptr,
            np.concatenate([d[0] for d in disc]).astype(float),
            np.concatenate([d[1] for d in disc]).astype(complex),
            np.concatenate([d[2] for d in disc]).astype(complex),
            np.asarray(grid.origin, float),
            grid.step,
            grid.products,
            grid.scale,
            cfg.baseline_order,
            sigma,
            theta0,
            pmean,
            pw_w,
            lo,
            hi,
            cfg.max_iter,
        )
    )
    cov = _covariances(h, active)
    out = []
    for w, win in enumerate(wins):
        a, e = win_ptr[w], win_ptr[w + 1]
        hyps = [
            (
                mid,
                [
                    (float(rss[w, j, s]), theta[w, j, s], cov[w, j, s], m[j, s, a:e])
                    for s in range(n_s)
                ],
                float(lat0[w, j]),
                pos0_all[j, a:e],
            )
            for j, mid in enumerate(mids)
            if active[w, j]
        ]
        out.append((win, hyps, tau_all[a:e]))
    return out


def _covariances(h: FloatArray, active: NDArray[np.bool_]) -> FloatArray:
    """Inverse of every fitted information matrix ``h`` (W, M, S, 7, 7) in one batched call
    (NaN where the hypothesis was not fitted); a singular one gets its pseudo-inverse."""
    cov = np.full_like(h, np.nan)
    sel = np.broadcast_to(active[:, :, None], h.shape[:3])
    hs = h[sel]
    try:
        cov[sel] = np.linalg.inv(hs)
    except np.linalg.LinAlgError:
        cov[sel] = np.array([np.linalg.pinv(x) for x in hs])
    return cov


def detect_with_motion(
    session: Session,
    bank: TemplateBank,
    cfg: MarkerConfig,
    motion: NavTrajectory,
    say: Progress,
) -> MarkerDetection:
    """The motion-prior path of :func:`sweepmap.markers.detect.detect_markers`."""
    return _detect_once(session, bank, cfg, motion, say)


def _detect_once(
    session: Session,
    bank: TemplateBank,
    cfg: MarkerConfig,
    motion: NavTrajectory,
    say: Progress,
) -> MarkerDetection:
    """One detection with the prior as given."""
    from sweepmap.markers.detect import (
        Detection,
        MarkerDetection,
        _disc_terms,
        _empty_fixes,
        estimate_noise,
    )

    assert session.detector is not None
    markers = {m.id: m for m in session.markers if m.id in bank.templates}
    t = np.asarray(session.detector.time, float) - bank.latency_s
    z = np.asarray(session.detector.signal, complex)
    inside = (t >= motion.time[0]) & (t <= motion.time[-1])
    sigma = max(estimate_noise(z), 1e-6)
    floor = max(cfg.motion_amplitude_floor_v, cfg.motion_noise_floor_factor * sigma)
    pos, vel, r_nb = prior_at(motion, t)
    # the coil height from the range sensors (the prior's upward drifts by decimetres);
    # the marker frame's origin is at the mean ground, the discs at -depth
    h_rng = range_height(session, motion, t) if cfg.range_height else np.full(len(t), np.nan)
    h_ok = np.isfinite(h_rng)
    pos[h_ok, 2] = h_rng[h_ok]
    pos_sd_h = np.hypot(
        np.interp(t, motion.time, motion.position_sd_n[:, 0]),
        np.interp(t, motion.time, motion.position_sd_n[:, 1]),
    )
    vel_sd_h = np.column_stack(
        [np.interp(t, motion.time, motion.velocity_sd_n[:, k]) for k in (0, 1)]
    )
    grid = bank.grid
    terms = {mid: _disc_terms(bank, mk) for mid, mk in markers.items()}
    step = cfg.resample_step_m
    # spatial templates (nominal node), on the resampling grid
    n_t = round(cfg.template_half_m / step)
    s_t = np.arange(-n_t, n_t + 1) * step
    tmpls = {}
    for mid in markers:
        tb = bank.template(mid, cfg.mf_height_m, cfg.mf_lateral_m, 0.0)
        tmpls[mid] = np.interp(s_t, bank.s, tb.real) + 1j * np.interp(s_t, bank.s, tb.imag)

    say("matched filter", 0.1)
    axes: dict[float, list[str]] = {}
    for mid, mk in markers.items():
        axes.setdefault(round(mk.axis, 6), []).append(mid)
    cands: list[tuple[float, int, int, float, float]] = []  # (axis, i0, i1, a_peak, score)
    along_ax: dict[float, FloatArray] = {}
    v_ax: dict[float, FloatArray] = {}
    ramp_rev, kernels = _space_kernels([tmpls[mid] for mid in markers])
    kern = dict(zip(markers, kernels, strict=True))
    for axis in axes:
        u = np.array([math.cos(axis), math.sin(axis)])
        along = along_ax[axis] = pos[:, :2] @ u
        v_ax[axis] = vel[:, :2] @ u
        v_al = np.where(inside, v_ax[axis], 0.0)
        for i0, i1 in _segments(v_al, cfg.min_pass_speed_m_s):
            a_seg = along[i0:i1]
            if i1 - i0 < 8 or np.ptp(a_seg) < 2 * cfg.template_half_m:
                continue
            order = np.argsort(a_seg)
            a_sorted = a_seg[order]
            z_sorted = z[i0:i1][order]
            # the grid runs segment_pad_m past both ends (np.interp holds the end values):
            # a marker passed just before a turn leaves only part of its imprint inside the
            # pass, whose 'valid' correlation would otherwise never centre on it
            pad = cfg.segment_pad_m
            ag = np.arange(a_sorted[0] - pad, a_sorted[-1] + pad, step)
            if len(ag) <= len(s_t):
                continue
            zg = np.interp(ag, a_sorted, z_sorted.real) + 1j * np.interp(
                ag, a_sorted, z_sorted.imag
            )
            best = _space_best(zg, ramp_rev, [kern[mid] for mid in axes[axis]])
            sep = round(cfg.min_separation_m / step)
            taken = np.zeros(len(best), bool)
            for j in np.argsort(-best):
                if best[j] < cfg.motion_min_score:
                    break
                if taken[j]:
                    continue
                taken[max(0, j - sep) : j + sep + 1] = True
                cands.append((axis, i0, i1, float(ag[j + n_t]), float(best[j])))

    say("fit", 0.3)
    wins = _candidate_windows(cands, along_ax, t, cfg)
    pw_base = np.array(
        [
            0.0,
            0.0,
            1.0 / cfg.dv_sd_m_s,
            1.0 / cfg.height_sd_m,
            1.0 / cfg.motion_gain_sd,
            1.0 / cfg.motion_gain_sd,
            1.0 / cfg.dv_across_sd_m_s,
        ]
    )
    pmean = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    l_starts = (cfg.lateral_start_m, -cfg.lateral_start_m)
    fitted: list[tuple[_Window, list[tuple[str, Any, float, Any]], FloatArray]] = []
    for axis, ws in wins.items():
        fitted.extend(
            _fit_axis(
                axis,
                ws,
                axes[axis],
                markers,
                terms,
                t,
                z,
                pos,
                r_nb,
                pos_sd_h,
                vel_sd_h,
                grid,
                sigma,
                cfg,
                l_starts,
                pmean,
                pw_base,
            )
        )
    fitted.sort(key=lambda f: f[0].cand)
    dets: list[Detection] = []
    unidentified_dets: list[Detection] = []
    for ic, (win, hyps, tau) in enumerate(fitted):
        say("fit", 0.3 + 0.7 * (ic + 1) / max(1, len(fitted)))
        axis, idx, t_ref = win.axis, win.idx, win.t_ref
        mf_score = cands[win.cand][4]
        tw = t[idx]
        zw = z[idx]
        v_w = v_ax[axis][idx]
        fits = []
        mirrors: list[tuple[str, Any]] = []
        for mid, recs, lat0, pos0 in hyps:
            # recs: (rss, theta, cov, m) per lateral start, in the order of ``l_starts``
            best_fit = None
            per_sign: dict[int, Any] = {}
            for rss_k, theta_k, cov_k, m_k in recs:
                lat = lat0 + theta_k[1]
                key = 1 if lat >= 0 else -1
                rec = (rss_k, theta_k, cov_k, m_k, pos0, lat)
                if key not in per_sign or rss_k < per_sign[key][0]:
                    per_sign[key] = rec
                if best_fit is None or rss_k < best_fit[0]:
                    best_fit = rec
            assert best_fit is not None
            sgn = 1 if best_fit[5] >= 0 else -1
            rss_mirror = min((v[0] for k, v in per_sign.items() if k != sgn), default=math.inf)
            fits.append((best_fit, rss_mirror, mid))
            mirrors.append((mid, per_sign.get(-sgn)))
        if not fits:
            continue
        fits.sort(key=lambda f: f[0][0])
        (rss, theta, cov, m, pos0, lat), rss_mirror, mid = fits[0]
        n = len(idx)
        dof = max(2 * n - len(theta) - 2 * (cfg.baseline_order + 1), 1)
        chi2 = rss / dof
        margin = fits[1][0][0] - rss if len(fits) > 1 else math.inf
        runner = fits[1][2] if len(fits) > 1 else ""
        gain = complex(theta[4], theta[5])
        model_v = gain * m
        amplitude = float(np.max(np.abs(model_v)))
        # the transit: the fitted along-track position crosses 0
        s_fit = pos0[:, 0] + theta[0] + theta[2] * tau
        inc = s_fit[-1] > s_fit[0]
        ss, tt_ = (s_fit, tw) if inc else (s_fit[::-1], tw[::-1])
        reason = ""
        if not (ss[0] < 0.0 < ss[-1]):
            reason = "transit outside the window"
            tc = t_ref
        else:
            tc = float(np.interp(0.0, ss, tt_))
        v_c = float(np.interp(tc, tw, v_w)) + theta[2]
        h_c = float(np.interp(tc, tw, pos0[:, 2])) + theta[3]
        lat_c = float(np.interp(tc, tw, pos0[:, 1])) + theta[1] + theta[6] * (tc - t_ref)
        # the mirrored lateral solution: where would its transit be?
        t_mirror = math.nan
        if rss_mirror - rss < cfg.lateral_sign_margin:
            for mid_k, rec_k in mirrors:
                if mid_k == mid and rec_k is not None:
                    s_m = pos0[:, 0] + rec_k[1][0] + rec_k[1][2] * tau
                    sm, tm = (s_m, tw) if s_m[-1] > s_m[0] else (s_m[::-1], tw[::-1])
                    if sm[0] < 0.0 < sm[-1]:
                        t_mirror = float(np.interp(0.0, sm, tm))
        scale = max(1.0, math.sqrt(chi2))
        sd_th = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        ambiguous = (rss_mirror - rss) < cfg.lateral_sign_margin
        unidentified = False
        if reason:
            pass
        elif amplitude < floor:
            reason = f"amplitude {amplitude:.3f} V < floor {floor:.3f} V"
        elif chi2 > cfg.motion_max_chi2:
            reason = f"chi2 {chi2:.1f} > {cfg.motion_max_chi2}"
        elif abs(theta[2]) > cfg.motion_max_dv_sigmas * cfg.dv_sd_m_s:
            reason = (
                f"velocity error {theta[2]:+.2f} m/s > "
                f"{cfg.motion_max_dv_sigmas:g} x {cfg.dv_sd_m_s} m/s"
            )
        elif not (cfg.gain_range[0] <= abs(gain) <= cfg.gain_range[1]):
            reason = f"gain {abs(gain):.2f} outside {cfg.gain_range}"
        elif abs(np.angle(gain)) > cfg.max_gain_phase:
            reason = f"gain phase {math.degrees(np.angle(gain)):.0f} deg"
        elif margin / max(1.0, chi2) < cfg.motion_min_margin:
            # a likelihood ratio in units of the winner's own residual scatter: a fit that
            # leaves chi2 > 1 overstates how much worse the runner-up is (quasi-likelihood)
            unidentified = True
            reason = (
                f"margin {margin:.1f} to {runner} / max(1, chi2 {chi2:.2f}) < "
                f"{cfg.motion_min_margin}"
            )
        sd_t = sd_th[0] * scale / max(abs(v_c), 0.05)
        if math.isfinite(t_mirror) and not reason:
            # (l, yaw) and (-l, -yaw) read alike: put the transit between the two solutions
            # and widen its sd to cover both
            half_gap = 0.5 * abs(t_mirror - tc)
            tc = 0.5 * (tc + t_mirror)
            sd_t = math.hypot(sd_t, half_gap)
        params = np.array([tc, v_c, 0.0, h_c, lat_c, 0.0, 0.0])
        sd = np.array([sd_t, sd_th[2] * scale, 0.0, sd_th[3] * scale, sd_th[1] * scale, 0.0, 0.0])
        zc = zw - zw.mean()
        tss = float(np.sum(np.abs(zc) ** 2)) / sigma**2
        det = Detection(
            accepted=reason == "",
            reason=reason,
            marker_id=mid,
            runner_up=runner,
            mf_time=t_ref,
            mf_score=mf_score,
            mf_speed=float(np.interp(t_ref, tw, v_w)),
            params=params,
            sd=sd,
            crb_time=float(sd_th[0] / max(abs(v_c), 0.05)),
            gain=gain,
            chi2=float(chi2),
            margin=float(margin),
            score=float(max(0.0, 1.0 - rss / max(tss, 1e-30))),
            amplitude=amplitude,
            window=np.array([tw[0], tw[-1]]),
            motion=MotionFit(
                theta=theta,
                cov=cov,
                index=idx,
                model_v=model_v,
                lateral_sign_ambiguous=bool(ambiguous),
                rss_mirror=float(rss_mirror),
                rss=float(rss),
            ),
        )
        dets.append(det)
        if unidentified:
            unidentified_dets.append(det)
    acc = [d for d in dets if d.accepted]
    keep = _dedupe(acc, cfg.min_separation_m, unidentified_dets, 2.0 * cfg.window_half_m)
    latency = None
    if cfg.estimate_latency and keep:
        latency = _survey_latency(keep, markers, bank, cfg)
        # one shift for all: the duplicates' choice, made on time differences, stands
        shifted = {id(d): _shifted(d, latency.latency_s) for d in dets}
        dets = list(shifted.values())
        keep = [shifted[id(d)] for d in keep]
    fixes = _motion_fixes(keep, markers, cfg) if keep else _empty_fixes()
    # each imprint pins the coil centre to a line along the head's x axis (geometry.py)
    fixes = fixes_on_sweep_lines(fixes, motion, tuple(markers.values()))
    # a wrong marker identity shows as a jump of a marker separation against the prior's
    # relative motion: drop the fixes their neighbours contradict
    fixes = fixes.select(consistent(fixes, motion))
    say("done", 1.0)
    return MarkerDetection(
        fixes=fixes,
        detections=tuple(sorted(dets, key=lambda d: d.params[0])),
        noise_v=sigma,
        amplitude_floor_v=floor,
        n_candidates=len(cands),
        bank=bank,
        latency=latency,
    )


def _survey_latency(
    keep: list[Any], markers: dict[str, MarkerSpec], bank: TemplateBank, cfg: MarkerConfig
) -> LatencyEstimate:
    """The latency left in the accepted detections (:mod:`sweepmap.markers.latency`)."""
    tc = np.array([d.params[0] for d in keep])
    offset = np.array(
        [d.motion.theta[0] + d.motion.theta[2] * (d.params[0] - d.mf_time) for d in keep]
    )
    prior_sd = (
        cfg.learned_latency_prior_sd_s if bank.source == "learned" else cfg.latency_prior_sd_s
    )
    return residual_latency(
        tc,
        np.array([d.params[1] for d in keep]),
        offset,
        np.array([markers[d.marker_id].axis for d in keep]),
        knot_s=cfg.latency_knot_s,
        prior_sd_s=prior_sd,
    )


def _shifted(d: Any, tau: float) -> Any:
    """A detection with its times ``tau`` earlier (a time-stamp latency removed)."""
    params = d.params.copy()
    params[0] -= tau
    return replace(d, params=params, mf_time=d.mf_time - tau, window=d.window - tau)


def _dedupe(
    acc: list[Any],
    min_separation_m: float,
    unidentified: Sequence[Any] = (),
    overlap_m: float = 0.0,
) -> list[Any]:
    """The accepted detections ``acc`` that no better-fitting one contradicts, sorted by time.

    Taken in order of chi-square, a detection gives way to a kept one
    - of the same marker within ``min_separation_m / |v|`` in time (a duplicate);
    - of another marker within ``overlap_m / |v|`` (their windows share samples, and two
      markers' imprints cannot overlap: a site's markers are >= 0.5 m apart and the head
      passes within ``max_lateral_m`` of the one it reads).
    The ``unidentified`` detections (they passed every test but the identification margin)
    take part in the second rule but give no fix: the imprint there is a marker's, only not
    surely which, so a worse-fitting identity in the same samples is no fix either
    (pinpoint seed 19's first pass, docs/markers.md).

    The kept transit times are held sorted, so each candidate is compared only with the
    kept ones near it (not all of them: this was quadratic in the number of fixes).
    """
    keep: list[Any] = []
    times: list[float] = []
    kept: list[tuple[str, bool]] = []  # (marker id, gives a fix), in the order of ``times``
    reach = max(min_separation_m, overlap_m)
    pool = [(d, True) for d in acc] + [(d, False) for d in unidentified]
    for det, fix in sorted(pool, key=lambda x: x[0].chi2):
        tc = float(det.params[0])
        v = max(abs(det.params[1]), 0.1)
        # a small slack so that the exact tests below decide
        k = bisect.bisect_left(times, tc - reach / v - 1e-9)
        clash = False
        while k < len(times) and times[k] <= tc + reach / v + 1e-9:
            mid, other_fix = kept[k]
            dt = abs(tc - times[k])
            if mid == det.marker_id:
                clash = other_fix and not dt > min_separation_m / v
            else:
                clash = not dt > overlap_m / v
            if clash:
                break
            k += 1
        if not clash:
            k = bisect.bisect_left(times, tc)
            times.insert(k, tc)
            kept.insert(k, (det.marker_id, fix))
            if fix:
                keep.append(det)
    keep.sort(key=lambda x: x.params[0])
    return keep


def _motion_fixes(
    dets: list[Any],
    markers: dict[str, MarkerSpec],
    cfg: MarkerConfig,
) -> MarkerFixes:
    n = len(dets)
    pos = np.zeros((n, 2))
    axis = np.zeros(n)
    sd_across = np.zeros(n)
    lateral = np.zeros(n)
    for k, d in enumerate(dets):
        mk = markers[d.marker_id]
        w = np.array([-math.sin(mk.axis), math.cos(mk.axis)])
        lat, sd_l = float(d.params[4]), float(d.sd[4])
        lateral[k] = lat
        if d.motion is not None and d.motion.lateral_sign_ambiguous:
            # the mirrored offset fits as well: the fix sits on the axis, coarse across it
            pos[k] = (mk.easting, mk.northing)
            sd_across[k] = math.hypot(lat, sd_l)
        else:
            pos[k] = np.array([mk.easting, mk.northing]) + lat * w
            sd_across[k] = math.hypot(sd_l, cfg.sd_across_floor_m)
        axis[k] = mk.axis
    p = np.array([d.params for d in dets])
    sd = np.array([d.sd for d in dets])
    speed = p[:, 1]
    sd_along = np.hypot(np.abs(speed) * sd[:, 0], cfg.motion_sd_along_floor_m)
    # the (d_along, d_across) covariance of the fit: a yawed double-D head locates the marker
    # along its own sweep direction, so the two are correlated; the mirror's and the floors'
    # extra variance is independent, it only dilutes the coefficient
    corr = np.zeros(n)
    for k, d in enumerate(dets):
        if d.motion is None:
            continue
        cv = d.motion.cov
        scale2 = max(1.0, d.chi2)
        cross = float(cv[0, 1]) * scale2
        corr[k] = np.clip(cross / max(sd_along[k] * sd_across[k], 1e-30), -0.99, 0.99)
    return MarkerFixes(
        time=p[:, 0],
        marker_id=np.array([d.marker_id for d in dets], dtype=str),
        position_n=pos,
        axis=axis,
        speed=speed,
        lateral_offset=lateral,
        height=p[:, 3],
        sd_time=sd[:, 0],
        sd_along=sd_along,
        sd_across=sd_across,
        # the fit's sd holds its noise, not its model's constant velocity error over the
        # window: a relative floor (MarkerConfig.motion_speed_sd_floor_rel)
        sd_speed=np.hypot(sd[:, 1], cfg.motion_speed_sd_floor_rel * np.abs(speed)),
        score=np.array([d.score for d in dets]),
        correlation=corr,
        sd_height=sd[:, 3],
    )
