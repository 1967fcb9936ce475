"""Zero along-sweep velocity at the turning points of a pendulum sweep.

What is observable. The operator sweeps the head about their own body: the head's x axis
points away from the operator, so the heading ``psi`` is the bearing of the head from the
pivot and ``psi' = v_t / r`` with ``v_t`` the coil velocity across the heading. Where the
sweep reverses, ``psi'`` changes sign and ``v_t = 0`` -- exactly, whatever the (unknown)
distance to the operator and the slow advance along the heading. So the measurement is
``v_coil . u = 0`` with ``u`` the horizontal unit vector perpendicular to the heading
(computed from the current attitude in the filter), not a full ZUPT: the head still moves
along x (the lateral wander, the lane advance).

Control (from the IMU alone, never from truth): the heading rate is
``psi' = (sin(roll) w_y + cos(roll) w_z) / cos(pitch)`` with pitch and roll from the
accelerometer low-passed over ``2 turn_window_s`` (the wrist's roll into the swing averages
out; at the turn it is ~0 anyway), smoothed over 5 samples; a turn is a sign change of
``psi'`` with ``|psi'| >= turn_min_rate`` on both sides within ``turn_window_s``.

Noise. The detected instant is off by the rate noise over the slope of ``psi'`` (~2-3 ms)
plus the rounding to the nearest epoch (sd h / sqrt(12)); times the turn's acceleration
(~2 m/s^2) that is ~0.01 m/s, hence ``turn_velocity_sd`` = 0.015 m/s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from sweepmap.calibration.alignment import level
from sweepmap.navigation.aiding.rows import KIND_TURN, Rows, make_rows
from sweepmap.navigation.aiding.velocity import velocity_along
from sweepmap.navigation.config import TURN_ZUPT, NavigationConfig
from sweepmap.navigation.strapdown import quat_to_matrix
from sweepmap.types import FloatArray


def _moving_mean(x: FloatArray, w: int) -> FloatArray:
    n = len(x)
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
    lo = np.clip(np.arange(n) - w // 2, 0, n)
    hi = np.clip(np.arange(n) + w // 2 + 1, 0, n)
    cnt = (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return np.asarray((c[hi] - c[lo]) / cnt)


def heading_rate(
    time: FloatArray, gyro_b: FloatArray, acc_b: FloatArray, window_s: float
) -> FloatArray:
    """(N,) heading rate [rad/s] from the body rate and the low-passed specific force."""
    fs = 1.0 / float(np.median(np.diff(time)))
    f_lp = _moving_mean(acc_b, max(3, round(2 * window_s * fs)))
    pitch, roll = level(f_lp)
    rate = (np.sin(roll) * gyro_b[:, 1] + np.cos(roll) * gyro_b[:, 2]) / np.cos(pitch)
    return _moving_mean(np.asarray(rate, float), 5)


def detect_turns(
    time: FloatArray, gyro_b: FloatArray, acc_b: FloatArray, config: NavigationConfig
) -> FloatArray:
    """(K,) times [s] of the sweep reversals."""
    if len(time) < 10:
        return np.zeros(0)
    rate = heading_rate(time, gyro_b, acc_b, config.turn_window_s)
    fs = 1.0 / float(np.median(np.diff(time)))
    w = max(2, round(config.turn_window_s * fs))
    s = np.sign(rate)
    cand = np.flatnonzero((s[1:] * s[:-1]) < 0)
    out: list[float] = []
    for k in cand:
        before = rate[max(0, k - w) : k + 1]
        after = rate[k + 1 : k + 1 + w]
        if len(before) == 0 or len(after) == 0:
            continue
        if (
            np.max(np.abs(before)) < config.turn_min_rate
            or np.max(np.abs(after)) < config.turn_min_rate
        ):
            continue
        # a genuine reversal: the rate is large with opposite signs on the two sides
        if np.sign(before[np.argmax(np.abs(before))]) == np.sign(after[np.argmax(np.abs(after))]):
            continue
        frac = rate[k] / (rate[k] - rate[k + 1])
        tc = float(time[k] + frac * (time[k + 1] - time[k]))
        if out and tc - out[-1] < config.turn_window_s:
            continue
        out.append(tc)
    return np.asarray(out)


def turn_control(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    static: NDArray[np.bool_],
    config: NavigationConfig,
) -> Rows:
    """One row per detected turn (outside static periods), fused at the nearest epoch."""
    from sweepmap.navigation.aiding.rows import nearest_epoch

    tc = detect_turns(time, gyro_b, acc_b, config)
    epoch = nearest_epoch(time, tc) if len(tc) else np.zeros(0, np.int64)
    keep = ~static[epoch] if len(tc) else np.zeros(0, bool)
    epoch, tc = epoch[keep], tc[keep]
    n = len(tc)
    return make_rows(
        epoch,
        np.arange(n),
        TURN_ZUPT,
        KIND_TURN,
        np.zeros(n),
        np.full(n, config.turn_velocity_sd**2),
        np.zeros((n, 3)),
        tc,
    )


@njit(cache=True)
def turn_model(
    x: FloatArray, z: float, w_b: FloatArray, lever_b: FloatArray
) -> tuple[float, FloatArray]:
    """Innovation and (16,) Jacobian of the coil velocity across the heading (numba)."""
    r = quat_to_matrix(x[6:10])
    cx, cy = r[0, 0], r[1, 0]
    norm = math.hypot(cx, cy)
    u = np.zeros(3)
    u[0] = -cy / norm
    u[1] = cx / norm
    return velocity_along(x, u, z, w_b, lever_b)
