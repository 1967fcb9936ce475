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

The tilt comes from the specific force low-passed over one sweep period (twice the median
interval of a first detection with ``turn_tilt_window_s`` = 3 s): the sweep's horizontal
acceleration (3-4 m/s^2 at a reversal of a 0.7 m half-sweep) is periodic and averages out
over a period, but not over the 0.8 s used before, where the tilt error it caused made the
detected reversal 7 ms (rms) off the true one.
Measured against the simulator's truth (5 seeds, 183 turns): timing sd 7.1 ms with a 0.8 s
window, 5.2 ms (1.5 s), 2.9 ms (3 s), 3.2 ms (4 s); bias < 1 ms.

Noise. The velocity error is the timing error times the turn's acceleration, which the IMU
measures: ``a_u`` = the levelled body-y specific force at the turn (``cos(roll) f_y - sin(roll)
f_z``; the lever arm's small rotational terms are left out). So each row has
``R = turn_velocity_sd^2 + (turn_timing_sd_s a_u)^2``, and the rounding to the nearest epoch
is not noise but predicted: ``z = a_u (t_epoch - t_turn)``. ``turn_velocity_sd`` is the
floor for what a real operator adds (the head's heading is not exactly the bearing from a
fixed pivot: wrist yaw, a moving shoulder).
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
from sweepmap.types import FloatArray


def _moving_mean(x: FloatArray, w: int) -> FloatArray:
    n = len(x)
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
    lo = np.clip(np.arange(n) - w // 2, 0, n)
    hi = np.clip(np.arange(n) + w // 2 + 1, 0, n)
    cnt = (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))
    return np.asarray((c[hi] - c[lo]) / cnt)


def _tilt(time: FloatArray, acc_b: FloatArray, window_s: float) -> tuple[FloatArray, FloatArray]:
    """(pitch, roll) from the specific force low-passed over ``window_s``."""
    fs = 1.0 / float(np.median(np.diff(time)))
    f_lp = _moving_mean(acc_b, max(3, round(window_s * fs)))
    pitch, roll = level(f_lp)
    return np.asarray(pitch, float), np.asarray(roll, float)


def heading_rate(
    time: FloatArray, gyro_b: FloatArray, acc_b: FloatArray, window_s: float
) -> FloatArray:
    """(N,) heading rate [rad/s] from the body rate and the specific force low-passed over
    ``window_s`` (the tilt)."""
    pitch, roll = _tilt(time, acc_b, window_s)
    rate = (np.sin(roll) * gyro_b[:, 1] + np.cos(roll) * gyro_b[:, 2]) / np.cos(pitch)
    return _moving_mean(np.asarray(rate, float), 5)


def detect_turns(
    time: FloatArray, gyro_b: FloatArray, acc_b: FloatArray, config: NavigationConfig
) -> FloatArray:
    """(K,) times [s] of the sweep reversals."""
    if len(time) < 10:
        return np.zeros(0)
    out = _detect(time, gyro_b, acc_b, config, config.turn_tilt_window_s)
    if len(out) >= 5:
        # the tilt window = one sweep period (two reversals), measured from the first pass
        period = 2.0 * float(np.median(np.diff(out)))
        out = _detect(time, gyro_b, acc_b, config, float(np.clip(period, 1.0, 8.0)))
    return out


def _detect(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    config: NavigationConfig,
    tilt_window_s: float,
) -> FloatArray:
    rate = heading_rate(time, gyro_b, acc_b, tilt_window_s)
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
    rate_bias_b: FloatArray | None = None,
) -> Rows:
    """One row per detected turn (outside static periods), fused at the nearest epoch.

    ``rate_bias_b`` (3,) rad/s, body axes: the gyroscope's bias as the session's initial
    static measured it (its mean rate), removed before the reversals are detected. A bias
    ``b`` moves the detected zero of the heading rate by ``b / psi''``, where the coil moves
    across the heading at ``r b`` (``r`` the distance from the pivot). The turn-on bias is
    ~0.3 deg/s on an ADIS16405, which a calibration made on another day does not hold.
    Measured against the simulator's truth (5 seeds, 60 s, calibrated device), the coil
    velocity across the heading at the detected turns was:
    pinpoint 8.3 mm/s RMS (mean 1.5) without it, 5.7 (-0.4) with it;
    area-scan (r up to 2.3 m) 17.6 mm/s (mean 10.9) without it, 8.1 (0.0) with it.
    None: no correction.
    """
    from sweepmap.navigation.aiding.rows import nearest_epoch

    rate_b = gyro_b if rate_bias_b is None else gyro_b - np.asarray(rate_bias_b, float)
    tc = detect_turns(time, rate_b, acc_b, config)
    period = 2.0 * float(np.median(np.diff(tc))) if len(tc) >= 5 else config.turn_tilt_window_s
    tilt_window = float(np.clip(period, 1.0, 8.0)) if len(tc) >= 5 else period
    epoch = nearest_epoch(time, tc) if len(tc) else np.zeros(0, np.int64)
    keep = ~static[epoch] if len(tc) else np.zeros(0, bool)
    epoch, tc = epoch[keep], tc[keep]
    n = len(tc)
    # across-heading acceleration at the turn: levelled body y of the specific force
    _, roll = _tilt(time, acc_b, tilt_window)
    a_u = np.cos(roll[epoch]) * acc_b[epoch, 1] - np.sin(roll[epoch]) * acc_b[epoch, 2]
    # v_across(t_epoch) = a_u (t_epoch - t_turn): the rounding to the epoch is predicted
    z = a_u * (time[epoch] - tc)
    var = config.turn_velocity_sd**2 + (config.turn_timing_sd_s * a_u) ** 2
    return make_rows(epoch, np.arange(n), TURN_ZUPT, KIND_TURN, z, var, np.zeros((n, 3)), tc)


@njit(cache=True)
def turn_model(  # type: ignore[no-untyped-def]
    x, r, par, z, w_b, lever_b, h
):
    """Innovation and Jacobian (into the zeroed ``h``) of the coil velocity across the
    heading (numba)."""
    cx, cy = r[0, 0], r[1, 0]
    norm = math.hypot(cx, cy)
    return velocity_along(x, r, -cy / norm, cx / norm, 0.0, z, w_b, lever_b, h)
