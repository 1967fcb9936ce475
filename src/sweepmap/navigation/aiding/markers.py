"""Marker fixes: the coil-centre position when it passed a marker, and the transit speed.

A fix (:class:`sweepmap.types.MarkerFixes`, thesis section 5.1.3) is precise along the
marker axis (the sharp extremum of the imprint) and coarse across it, so it becomes two
scalar rows of one group: the coil-centre position along ``u = (cos axis, sin axis)`` with
variance ``sd_along^2`` (which holds the transit time's uncertainty) and across it
(``(-sin, cos)``) with ``sd_across^2``; correlated fixes are fused along the principal axes
of their 2 x 2 covariance. The fix time lies between IMU samples; the row is fused at the
nearest one and the model moves the prediction back by ``dt = t_epoch - t_fix`` with the
estimated velocity, ``h = u . (p_coil - v_coil dt)``. The speed is one row, ``h = u . v_coil``. The
fitted height above the disc tops, when finite, is a third source: the coil centre's
``upward = height - depth_m`` of the marker (the same position model with ``u = (0, 0, 1)``),
sigma ``marker_height_sd``. A fix with an along/across ``correlation`` c (a yawed head) is
fused along the principal axes of its covariance ``[[sa^2, c sa sc], [c sa sc, sc^2]]``.

Row parameters: ``par[0:3]`` the site unit vector u, ``par[3]`` dt [s].
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sweepmap.navigation.aiding.rows import (
    KIND_POSITION,
    KIND_VELOCITY,
    Rows,
    empty_rows,
    make_rows,
    nearest_epoch,
)
from sweepmap.navigation.config import (
    MARKER_HEIGHT,
    MARKER_POSITION,
    MARKER_SPEED,
    NavigationConfig,
)
from sweepmap.types import FloatArray, MarkerFixes, MarkerSpec


def marker_control(
    fixes: MarkerFixes | None,
    imu_time: FloatArray,
    config: NavigationConfig,
    markers: tuple[MarkerSpec, ...] = (),
) -> tuple[Rows, Rows, Rows]:
    """Position rows (two per fix, one group), speed rows and height rows (one per fix) of
    the fixes inside the IMU log; fixes with non-finite values are left out."""
    if fixes is None or len(fixes) == 0:
        return empty_rows(), empty_rows(), empty_rows()
    t = np.asarray(fixes.time, float)
    ok = (t > imu_time[0]) & (t < imu_time[-1]) & np.all(np.isfinite(fixes.position_n), axis=1)
    ok &= np.isfinite(fixes.axis) & np.isfinite(fixes.sd_along) & np.isfinite(fixes.sd_across)
    idx = np.flatnonzero(ok)
    t = t[idx]
    epoch = nearest_epoch(imu_time, t)
    dt = imu_time[epoch] - t
    axis = fixes.axis[idx]
    u = np.column_stack([np.cos(axis), np.sin(axis), np.zeros(len(idx))])
    w = np.column_stack([-np.sin(axis), np.cos(axis), np.zeros(len(idx))])
    pos = fixes.position_n[idx]
    # sd_along is the sd of the position at the stated time: the transit time's own
    # uncertainty is already in it (MarkerFixes), adding speed * sd_time would count it twice
    r_along = fixes.sd_along[idx] ** 2
    r_across = fixes.sd_across[idx] ** 2
    corr = getattr(fixes, "correlation", None)
    if corr is not None:
        # correlated along/across errors: fuse along the principal axes of the 2 x 2
        # covariance instead (two independent scalar rows again)
        off = np.nan_to_num(np.asarray(corr, float)[idx]) * fixes.sd_along[idx]
        off = off * fixes.sd_across[idx]
        # the eigenvector nearest the marker axis (theta = 0 without correlation)
        sgn = np.where(r_along >= r_across, 1.0, -1.0)
        th = 0.5 * np.arctan2(sgn * 2.0 * off, sgn * (r_along - r_across))
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        u_fix, w_fix = c * u + s * w, -s * u + c * w
        ct, st = np.cos(th), np.sin(th)
        r_along, r_across = (
            r_along * ct**2 + 2 * off * ct * st + r_across * st**2,
            r_along * st**2 - 2 * off * ct * st + r_across * ct**2,
        )
    else:
        u_fix, w_fix = u, w
    # the loose row's error repeats with the pass geometry (NavigationConfig)
    loose = r_along > r_across
    f = config.marker_loose_variance_factor
    r_along, r_across = (
        np.where(loose, f * r_along, r_along),
        np.where(loose, r_across, f * r_across),
    )
    n = len(idx)
    groups = np.arange(n)
    pos_rows = make_rows(
        np.repeat(epoch, 2),
        np.repeat(groups, 2),
        MARKER_POSITION,
        KIND_POSITION,
        np.column_stack(
            [np.sum(u_fix[:, :2] * pos, axis=1), np.sum(w_fix[:, :2] * pos, axis=1)]
        ).ravel(),
        np.column_stack([r_along, r_across]).ravel(),
        np.column_stack([u_fix, dt, w_fix, dt]).reshape(2 * n, 4),
        np.repeat(t, 2),
    )
    speed_rows = empty_rows()
    if config.use_marker_speed:
        sp_ok = np.isfinite(fixes.speed[idx]) & np.isfinite(fixes.sd_speed[idx])
        s = np.flatnonzero(sp_ok)
        speed_rows = make_rows(
            epoch[s],
            groups[s],
            MARKER_SPEED,
            KIND_VELOCITY,
            fixes.speed[idx][s],
            fixes.sd_speed[idx][s] ** 2,
            np.column_stack([u[s], np.zeros(len(s))]),
            t[s],
        )
    height_rows = empty_rows()
    if config.use_marker_height:
        depth = {m.id: m.depth_m for m in markers}
        hgt = fixes.height[idx] - np.array([depth.get(str(i), 0.0) for i in fixes.marker_id[idx]])
        s = np.flatnonzero(np.isfinite(hgt))
        up = np.zeros((len(s), 4))
        up[:, 2] = 1.0
        up[:, 3] = dt[s]
        height_rows = make_rows(
            epoch[s],
            groups[s],
            MARKER_HEIGHT,
            KIND_POSITION,
            hgt[s],
            _height_variance(fixes, idx[s], config),
            up,
            t[s],
        )
    return pos_rows, speed_rows, height_rows


def _height_variance(
    fixes: MarkerFixes, rows: NDArray[np.intp], config: NavigationConfig
) -> FloatArray:
    """Variance of the fixes' heights: the markers stage's own sd where it gives one (floored
    at ``marker_height_sd_floor``), else ``marker_height_sd``."""
    if fixes.sd_height is None:
        return np.full(len(rows), config.marker_height_sd**2)
    sd = np.asarray(fixes.sd_height, float)[rows]
    floored = np.maximum(sd, config.marker_height_sd_floor)
    sd = np.where(np.isfinite(sd), floored, config.marker_height_sd)
    return np.asarray(sd**2, dtype=float)


@njit(cache=True)
def position_model(  # type: ignore[no-untyped-def]
    x, r, par, z, w_b, lever_b, h
):
    """Innovation of the coil-centre position along ``par[0:3]``; its Jacobian into the
    zeroed (16,) ``h``; ``r`` the current rotation matrix (numba, no temporaries).

    ``p_coil = p - R l`` with ``R = (I + [phi]x) R_hat`` gives ``d p_coil / d phi = [R_hat l]x``.
    """
    u0, u1, u2 = par[0], par[1], par[2]
    dt = par[3]
    l0, l1, l2 = lever_b[0], lever_b[1], lever_b[2]
    c0 = w_b[1] * l2 - w_b[2] * l1
    c1 = w_b[2] * l0 - w_b[0] * l2
    c2 = w_b[0] * l1 - w_b[1] * l0
    pred = 0.0
    a0 = r[0, 0] * l0 + r[0, 1] * l1 + r[0, 2] * l2
    a1 = r[1, 0] * l0 + r[1, 1] * l1 + r[1, 2] * l2
    a2 = r[2, 0] * l0 + r[2, 1] * l1 + r[2, 2] * l2
    for i in range(3):
        vc = x[3 + i] - (r[i, 0] * c0 + r[i, 1] * c1 + r[i, 2] * c2)
        rli = a0 if i == 0 else (a1 if i == 1 else a2)
        pred += par[i] * (x[i] - rli - vc * dt)
    h[0], h[1], h[2] = u0, u1, u2
    h[3], h[4], h[5] = -u0 * dt, -u1 * dt, -u2 * dt
    # u^T [a]x = u x a
    h[6] = u1 * a2 - u2 * a1
    h[7] = u2 * a0 - u0 * a2
    h[8] = u0 * a1 - u1 * a0
    return z - pred
