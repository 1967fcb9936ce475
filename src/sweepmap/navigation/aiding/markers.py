"""Marker fixes: the coil-centre position when it passed a marker, and the transit speed.

A fix (:class:`sweepmap.types.MarkerFixes`, thesis section 5.1.3) is precise along the
marker axis (the sharp extremum of the imprint) and coarse across it, so it becomes two
scalar rows of one group: the coil-centre position along ``u = (cos axis, sin axis)`` with
variance ``sd_along^2 + (speed sd_time)^2`` and across it (``(-sin, cos)``) with
``sd_across^2``. The fix time lies between IMU samples; the row is fused at the nearest one
and the model moves the prediction back by ``dt = t_epoch - t_fix`` with the estimated
velocity, ``h = u . (p_coil - v_coil dt)``. The speed is one row, ``h = u . v_coil``. The
fitted height above the disc tops, when finite, is a third source: the coil centre's
``upward = height - depth_m`` of the marker (the same position model with ``u = (0, 0, 1)``),
sigma ``marker_height_sd``.

Row parameters: ``par[0:3]`` the site unit vector u, ``par[3]`` dt [s].
"""

from __future__ import annotations

import numpy as np
from numba import njit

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
from sweepmap.navigation.strapdown import cross, quat_to_matrix, skew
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
    sd_t = np.nan_to_num(fixes.sd_time[idx], nan=0.0)
    speed = np.nan_to_num(fixes.speed[idx], nan=0.0)
    r_along = fixes.sd_along[idx] ** 2 + (speed * sd_t) ** 2
    r_across = fixes.sd_across[idx] ** 2
    n = len(idx)
    groups = np.arange(n)
    pos_rows = make_rows(
        np.repeat(epoch, 2),
        np.repeat(groups, 2),
        MARKER_POSITION,
        KIND_POSITION,
        np.column_stack([np.sum(u[:, :2] * pos, axis=1), np.sum(w[:, :2] * pos, axis=1)]).ravel(),
        np.column_stack([r_along, r_across]).ravel(),
        np.column_stack([u, dt, w, dt]).reshape(2 * n, 4),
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
            np.full(len(s), config.marker_height_sd**2),
            up,
            t[s],
        )
    return pos_rows, speed_rows, height_rows


@njit(cache=True)
def position_model(
    x: FloatArray, par: FloatArray, z: float, w_b: FloatArray, lever_b: FloatArray
) -> tuple[float, FloatArray]:
    """Innovation and (16,) Jacobian of the coil-centre position along ``par[0:3]`` (numba).

    ``p_coil = p - R l`` with ``R = (I + [phi]x) R_hat`` gives ``d p_coil / d phi = [R_hat l]x``.
    """
    r = quat_to_matrix(x[6:10])
    u = par[0:3]
    dt = par[3]
    rl = r @ lever_b
    v_c = x[3:6] - r @ cross(w_b, lever_b)
    pred = 0.0
    for i in range(3):
        pred += u[i] * (x[i] - rl[i] - v_c[i] * dt)
    h = np.zeros(16)
    h[0:3] = u
    h[3:6] = -u * dt
    h[6:9] = u @ skew(rl)
    return z - pred, h
