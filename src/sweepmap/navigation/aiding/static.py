"""Static periods: full zero-velocity (ZUPT) and zero-angular-rate (ZARU) updates.

Control: a sample is static when, over a centred window of ``static_window_s``, every axis
of the gyroscope and the accelerometer varies by less than ``static_threshold`` times its
white-noise sd per sample (``N sqrt(fs)`` from the noise characterisation), and the run of
such samples lasts ``static_min_s``. Only the IMU's own signals are used (Skog et al. 2010
use the same variance test for foot-mounted ZUPTs). Sessions start with such a period.

Fusion: per static epoch one group of three rows ``v_coil . e_j = 0`` (east, north, up;
:mod:`sweepmap.navigation.aiding.velocity`) and one group of three rows ``gyro_j = b_g,j +
(R^T W_ie)_j`` per body axis (the rate model below; ``par[0:3]`` the body axis).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sweepmap.navigation.aiding.rows import KIND_RATE, KIND_VELOCITY, Rows, make_rows
from sweepmap.navigation.config import STATIC_RATE, STATIC_VELOCITY, NavigationConfig
from sweepmap.types import FloatArray


def _moving_sd(x: FloatArray, w: int) -> FloatArray:
    """Centred moving standard deviation over w samples of (N, 3) x (edges: shrunk window)."""
    n = len(x)
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(x**2, axis=0)])
    lo = np.clip(np.arange(n) - w // 2, 0, n)
    hi = np.clip(np.arange(n) + w // 2 + 1, 0, n)
    cnt = (hi - lo)[:, None]
    mean = (c1[hi] - c1[lo]) / cnt
    var = (c2[hi] - c2[lo]) / cnt - mean**2
    return np.asarray(np.sqrt(np.maximum(var, 0.0)))


def detect_static(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    gyro_sd: FloatArray,
    acc_sd: FloatArray,
    config: NavigationConfig,
) -> NDArray[np.bool_]:
    """(N,) bool mask of static samples.

    Parameters
    ----------
    time : (N,) s
    gyro_b, acc_b : (N, 3) rad/s, m/s^2
    gyro_sd, acc_sd : (3,) rad/s, m/s^2 -- white-noise sd per sample.
    config : NavigationConfig -- ``static_window_s``, ``static_threshold``, ``static_min_s``.
    """
    if len(time) < 3:
        return np.zeros(len(time), bool)
    fs = 1.0 / float(np.median(np.diff(time)))
    w = max(3, round(config.static_window_s * fs))
    quiet = np.all(_moving_sd(gyro_b, w) < config.static_threshold * gyro_sd, axis=1)
    quiet &= np.all(_moving_sd(acc_b, w) < config.static_threshold * acc_sd, axis=1)
    out = np.zeros(len(time), bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], quiet.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if time[b - 1] - time[a] >= config.static_min_s:
            out[a:b] = True
    return out


def static_control(
    static: NDArray[np.bool_],
    time: FloatArray,
    gyro_b: FloatArray,
    rate_sd: FloatArray,
    config: NavigationConfig,
) -> tuple[Rows, Rows]:
    """ZUPT rows (3 per static epoch, one group) and ZARU rows (3 per static epoch)."""
    k = np.flatnonzero(static)
    k = k[k >= 1]
    n = len(k)
    eye = np.eye(3)
    epoch = np.repeat(k, 3)
    group = np.repeat(np.arange(n), 3)
    vel = make_rows(
        epoch,
        group,
        STATIC_VELOCITY,
        KIND_VELOCITY,
        np.zeros(3 * n),
        np.full(3 * n, config.static_velocity_sd**2),
        np.tile(eye, (n, 1)),
        time[epoch],
    )
    rate = make_rows(
        epoch,
        group,
        STATIC_RATE,
        KIND_RATE,
        gyro_b[k].ravel(),
        np.tile(rate_sd**2, n),
        np.tile(eye, (n, 1)),
        time[epoch],
    )
    return vel, rate


@njit(cache=True)
def rate_model(  # type: ignore[no-untyped-def]
    x, r, par, z, w_ie, h
):
    """Innovation of a gyro axis at rest, ``e . (b_g + R^T W_ie)``; Jacobian into the zeroed
    ``h`` (numba)."""
    pred = 0.0
    for i in range(3):
        w = r[0, i] * w_ie[0] + r[1, i] * w_ie[1] + r[2, i] * w_ie[2]
        pred += par[i] * (x[13 + i] + w)
        h[12 + i] = par[i]
    return z - pred
