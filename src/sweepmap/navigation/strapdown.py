"""Strapdown mechanisation in the site frame (east-north-up), compiled with numba.

The nominal state is the IMU point's position ``p_n`` and velocity ``v_n`` [m, m/s], the
attitude ``quat_nb`` (body to site, scalar-first), the accelerometer and gyroscope biases in
body axes and the ground offset (layout ``NOM_*`` below). The navigated point is the coil
centre, ``p_coil = p_imu - R_nb l_b`` with the lever arm ``l_b`` (IMU origin from the coil
centre, body axes; ``[imu] lever_arm_m``).

Equations (Groves 2013, section 5.4, local-level frame with the site fixed to the Earth),
the exact inverse of :func:`sweepmap.sim.motion.imu_kinematics`::

    q' = 1/2 q (0, w_nb_b),    w_nb_b = w_ib_b - R_nb^T W_ie_n
    v' = R_nb f_b + g_n - 2 W_ie_n x v
    p' = v

with ``g_n = (0, 0, -normal_gravity(latitude, altitude))`` (the centripetal part of the Earth
rate is inside normal gravity).

Integration. The IMU delivers *point samples* of rate and specific force (not increments),
so the classical coning and sculling corrections of increment algorithms (Savage 1998) are
replaced by their point-sample equivalent: one classical Runge-Kutta step (RK4) per IMU
interval on the ODE above, with the midpoint rate and specific force from a cubic through the
samples k-1..k+2 (one sample of look-ahead). For a linearly varying rate the RK4 attitude
reproduces the rotation vector ``(w_k + w_k+1) h / 2 + h^2 / 12 w_k x w_k+1`` (the two-sample
coning term) and the velocity the rotation-and-sculling integral ``int R f dt`` to O(h^5).
Linear interpolation of the inputs instead would leave ``h^2 / 12`` times their second
derivative, i.e. a 1-4e-5 rad attitude error and 1 mm of drift within 10 s of sweeps; the
cubic keeps the ideal IMU's error at the micrometre level (tests/test_navigation_strapdown.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# nominal-state layout (17 floats)
NOM_P, NOM_V, NOM_Q, NOM_BA, NOM_BG, NOM_HG = 0, 3, 6, 10, 13, 16
N_NOMINAL = 17
# error-state layout (16 floats): position, velocity, attitude (site-frame small angle),
# accelerometer bias, gyroscope bias, ground offset
ERR_P, ERR_V, ERR_TH, ERR_BA, ERR_BG, ERR_HG = 0, 3, 6, 9, 12, 15
N_ERROR = 16


@njit(cache=True)
def quat_to_matrix(q: FloatArray) -> FloatArray:
    """(3, 3) rotation matrix of a scalar-first unit quaternion (numba)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = 1 - 2 * (x * x + y * y)
    return r


@njit(cache=True)
def quat_mul(p: FloatArray, q: FloatArray) -> FloatArray:
    """Hamilton product ``p q`` of scalar-first quaternions (numba)."""
    out = np.empty(4)
    out[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    out[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2]
    out[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1]
    out[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]
    return out


@njit(cache=True)
def quat_exp(rv: FloatArray) -> FloatArray:
    """Unit quaternion of a rotation vector [rad] (numba)."""
    a = math.sqrt(rv[0] ** 2 + rv[1] ** 2 + rv[2] ** 2)
    out = np.empty(4)
    if a < 1e-12:
        out[0] = 1.0
        out[1] = 0.5 * rv[0]
        out[2] = 0.5 * rv[1]
        out[3] = 0.5 * rv[2]
    else:
        s = math.sin(0.5 * a) / a
        out[0] = math.cos(0.5 * a)
        out[1] = s * rv[0]
        out[2] = s * rv[1]
        out[3] = s * rv[2]
    n = math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2 + out[3] ** 2)
    return out / n


@njit(cache=True)
def mat_vec(r: FloatArray, v: FloatArray) -> FloatArray:
    """``r @ v`` for a (3, 3) matrix, without a BLAS call (numba)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = r[i, 0] * v[0] + r[i, 1] * v[1] + r[i, 2] * v[2]
    return out


@njit(cache=True)
def mat_t_vec(r: FloatArray, v: FloatArray) -> FloatArray:
    """``r.T @ v`` for a (3, 3) matrix, without a BLAS call (numba)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = r[0, i] * v[0] + r[1, i] * v[1] + r[2, i] * v[2]
    return out


@njit(cache=True)
def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product of two 3-vectors (numba)."""
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def skew(a: FloatArray) -> FloatArray:
    """(3, 3) cross-product matrix ``[a]x`` with ``[a]x b = a x b`` (numba)."""
    s = np.zeros((3, 3))
    s[0, 1] = -a[2]
    s[0, 2] = a[1]
    s[1, 0] = a[2]
    s[1, 2] = -a[0]
    s[2, 0] = -a[1]
    s[2, 1] = a[0]
    return s


@njit(cache=True)
def _derivative(
    q: FloatArray,
    v: FloatArray,
    w_ib: FloatArray,
    f_b: FloatArray,
    g_n: FloatArray,
    w_ie: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    r = quat_to_matrix(q)
    w_nb = w_ib - mat_t_vec(r, w_ie)
    omega = np.empty(4)
    omega[0] = 0.0
    omega[1:] = w_nb
    dq = 0.5 * quat_mul(q, omega)
    dv = mat_vec(r, f_b) + g_n - 2.0 * cross(w_ie, v)
    return dq, dv


@njit(cache=True)
def strapdown_step(
    p: FloatArray,
    v: FloatArray,
    q: FloatArray,
    w0: FloatArray,
    f0: FloatArray,
    wm: FloatArray,
    fm: FloatArray,
    w1: FloatArray,
    f1: FloatArray,
    h: float,
    g_n: FloatArray,
    w_ie: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One RK4 step of the mechanisation over an IMU interval (numba).

    Parameters
    ----------
    p, v : (3,) m, m/s -- IMU-point position and velocity, site frame.
    q : (4,) -- quat_nb.
    w0, f0, wm, fm, w1, f1 : (3,) rad/s, m/s^2 -- bias-corrected body rate and specific force
        at the start, the midpoint (:func:`midpoint_weights`) and the end of the interval.
    h : float, s -- interval.
    g_n, w_ie : (3,) m/s^2, rad/s -- gravity and Earth rate in the site frame.

    Returns
    -------
    p, v, q at the end of the interval (q normalised, scalar part >= 0 not enforced).
    """
    dq1, dv1 = _derivative(q, v, w0, f0, g_n, w_ie)
    q2 = q + 0.5 * h * dq1
    v2 = v + 0.5 * h * dv1
    dq2, dv2 = _derivative(q2, v2, wm, fm, g_n, w_ie)
    q3 = q + 0.5 * h * dq2
    v3 = v + 0.5 * h * dv2
    dq3, dv3 = _derivative(q3, v3, wm, fm, g_n, w_ie)
    q4 = q + h * dq3
    v4 = v + h * dv3
    dq4, dv4 = _derivative(q4, v4, w1, f1, g_n, w_ie)
    qn = q + h / 6.0 * (dq1 + 2 * dq2 + 2 * dq3 + dq4)
    qn = qn / math.sqrt(qn[0] ** 2 + qn[1] ** 2 + qn[2] ** 2 + qn[3] ** 2)
    vn = v + h / 6.0 * (dv1 + 2 * dv2 + 2 * dv3 + dv4)
    # position: integral of the velocity polynomial of the RK4 stages (Simpson on v)
    pn = p + h / 6.0 * (v + 2 * v2 + 2 * v3 + vn)
    return pn, vn, qn


@njit(cache=True)
def midpoint_weights(time: FloatArray, k: int) -> FloatArray:
    """(4,) weights of samples k-1, k, k+1, k+2 for the value at the middle of interval
    (k, k+1): cubic Lagrange interpolation on the actual time stamps, or linear (0.5, 0.5) at
    the ends of the log and across a gap (steps differing by more than 1.5x) (numba). The
    cubic keeps the interpolation error at O(h^4): linear interpolation leaves a bias of
    ``h^2 / 12`` times the rate's second derivative, which integrates into a ~1e-5 rad
    attitude error and a mm-level drift in 10 s of sweeps."""
    out = np.zeros(4)
    midpoint_weights_into(time, k, out)
    return out


@njit(cache=True)
def midpoint_weights_into(time: FloatArray, k: int, out: FloatArray) -> None:
    """:func:`midpoint_weights` into a (4,) buffer (numba, no temporaries)."""
    n = len(time)
    if k < 1 or k + 2 >= n:
        out[0] = 0.0
        out[1] = 0.5
        out[2] = 0.5
        out[3] = 0.0
        return
    h0 = time[k] - time[k - 1]
    h1 = time[k + 1] - time[k]
    h2 = time[k + 2] - time[k + 1]
    if max(h0, h1, h2) > 1.5 * min(h0, h1, h2):
        # across an IMU gap a cubic through the neighbours extrapolates wildly: take the
        # interval's own end points
        out[0] = 0.0
        out[1] = 0.5
        out[2] = 0.5
        out[3] = 0.0
        return
    tm = 0.5 * (time[k] + time[k + 1])
    for i in range(4):
        ti = time[k - 1 + i]
        w = 1.0
        for j in range(4):
            if j != i:
                tj = time[k - 1 + j]
                w *= (tm - tj) / (ti - tj)
        out[i] = w


@njit(cache=True)
def midpoint(values: FloatArray, k: int, weights: FloatArray) -> FloatArray:
    """(3,) midpoint value of interval (k, k+1) of (N, 3) samples with :func:`midpoint_weights`."""
    n = values.shape[0]
    out = np.zeros(3)
    for i in range(4):
        j = k - 1 + i
        if weights[i] != 0.0 and 0 <= j < n:
            out += weights[i] * values[j]
    return out


@njit(cache=True)
def rk4_derivative(  # type: ignore[no-untyped-def]
    q0, q1, q2, q3, vx, vy, vz, wx, wy, wz, fx, fy, fz, g_n, w_ie
):
    """Scalar form of the mechanisation ODE for the compiled filter (no temporaries):
    ``(dq (4), dv (3))`` at ``q``, ``v`` for body rate ``w`` and specific force ``f``."""
    r00 = 1 - 2 * (q2 * q2 + q3 * q3)
    r01 = 2 * (q1 * q2 - q0 * q3)
    r02 = 2 * (q1 * q3 + q0 * q2)
    r10 = 2 * (q1 * q2 + q0 * q3)
    r11 = 1 - 2 * (q1 * q1 + q3 * q3)
    r12 = 2 * (q2 * q3 - q0 * q1)
    r20 = 2 * (q1 * q3 - q0 * q2)
    r21 = 2 * (q2 * q3 + q0 * q1)
    r22 = 1 - 2 * (q1 * q1 + q2 * q2)
    ex, ey, ez = w_ie[0], w_ie[1], w_ie[2]
    ax = wx - (r00 * ex + r10 * ey + r20 * ez)
    ay = wy - (r01 * ex + r11 * ey + r21 * ez)
    az = wz - (r02 * ex + r12 * ey + r22 * ez)
    dq0 = 0.5 * (-q1 * ax - q2 * ay - q3 * az)
    dq1 = 0.5 * (q0 * ax + q2 * az - q3 * ay)
    dq2 = 0.5 * (q0 * ay - q1 * az + q3 * ax)
    dq3 = 0.5 * (q0 * az + q1 * ay - q2 * ax)
    dvx = r00 * fx + r01 * fy + r02 * fz + g_n[0] - 2.0 * (ey * vz - ez * vy)
    dvy = r10 * fx + r11 * fy + r12 * fz + g_n[1] - 2.0 * (ez * vx - ex * vz)
    dvz = r20 * fx + r21 * fy + r22 * fz + g_n[2] - 2.0 * (ex * vy - ey * vx)
    return dq0, dq1, dq2, dq3, dvx, dvy, dvz


@njit(cache=True)
def strapdown_step_inplace(  # type: ignore[no-untyped-def]
    x, gyro, acc, k, wts, h, g_n, w_ie
):
    """:func:`strapdown_step` on the nominal state ``x`` (17,) in place, from sample k-1 to k,
    with the biases ``x[10:16]`` removed from the samples; no temporaries (numba)."""
    ba0, ba1, ba2 = x[10], x[11], x[12]
    bg0, bg1, bg2 = x[13], x[14], x[15]
    n = gyro.shape[0]
    wm0 = wm1 = wm2 = fm0 = fm1 = fm2 = 0.0
    for i in range(4):
        j = k - 2 + i
        c = wts[i]
        if c != 0.0 and 0 <= j < n:
            wm0 += c * gyro[j, 0]
            wm1 += c * gyro[j, 1]
            wm2 += c * gyro[j, 2]
            fm0 += c * acc[j, 0]
            fm1 += c * acc[j, 1]
            fm2 += c * acc[j, 2]
    wm0 -= bg0
    wm1 -= bg1
    wm2 -= bg2
    fm0 -= ba0
    fm1 -= ba1
    fm2 -= ba2
    a = k - 1
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    vx, vy, vz = x[3], x[4], x[5]
    a0, a1, a2, a3, b0, b1, b2 = rk4_derivative(
        q0, q1, q2, q3, vx, vy, vz,
        gyro[a, 0] - bg0, gyro[a, 1] - bg1, gyro[a, 2] - bg2,
        acc[a, 0] - ba0, acc[a, 1] - ba1, acc[a, 2] - ba2, g_n, w_ie,
    )  # fmt: skip
    hh = 0.5 * h
    v2x, v2y, v2z = vx + hh * b0, vy + hh * b1, vz + hh * b2
    c0, c1, c2, c3, d0, d1, d2 = rk4_derivative(
        q0 + hh * a0, q1 + hh * a1, q2 + hh * a2, q3 + hh * a3, v2x, v2y, v2z,
        wm0, wm1, wm2, fm0, fm1, fm2, g_n, w_ie,
    )  # fmt: skip
    v3x, v3y, v3z = vx + hh * d0, vy + hh * d1, vz + hh * d2
    e0, e1, e2, e3, f0, f1, f2 = rk4_derivative(
        q0 + hh * c0, q1 + hh * c1, q2 + hh * c2, q3 + hh * c3, v3x, v3y, v3z,
        wm0, wm1, wm2, fm0, fm1, fm2, g_n, w_ie,
    )  # fmt: skip
    g0, g1, g2, g3, e4, e5, e6 = rk4_derivative(
        q0 + h * e0, q1 + h * e1, q2 + h * e2, q3 + h * e3,
        vx + h * f0, vy + h * f1, vz + h * f2,
        gyro[k, 0] - bg0, gyro[k, 1] - bg1, gyro[k, 2] - bg2,
        acc[k, 0] - ba0, acc[k, 1] - ba1, acc[k, 2] - ba2, g_n, w_ie,
    )  # fmt: skip
    s6 = h / 6.0
    n0 = q0 + s6 * (a0 + 2 * c0 + 2 * e0 + g0)
    n1 = q1 + s6 * (a1 + 2 * c1 + 2 * e1 + g1)
    n2 = q2 + s6 * (a2 + 2 * c2 + 2 * e2 + g2)
    n3 = q3 + s6 * (a3 + 2 * c3 + 2 * e3 + g3)
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    nvx = vx + s6 * (b0 + 2 * d0 + 2 * f0 + e4)
    nvy = vy + s6 * (b1 + 2 * d1 + 2 * f1 + e5)
    nvz = vz + s6 * (b2 + 2 * d2 + 2 * f2 + e6)
    x[0] += s6 * (vx + 2 * v2x + 2 * v3x + nvx)
    x[1] += s6 * (vy + 2 * v2y + 2 * v3y + nvy)
    x[2] += s6 * (vz + 2 * v2z + 2 * v3z + nvz)
    x[3], x[4], x[5] = nvx, nvy, nvz
    x[6], x[7], x[8], x[9] = n0 / nn, n1 / nn, n2 / nn, n3 / nn


@njit(cache=True)
def _integrate(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    p0: FloatArray,
    v0: FloatArray,
    q0: FloatArray,
    g_n: FloatArray,
    w_ie: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = len(time)
    pos = np.empty((n, 3))
    vel = np.empty((n, 3))
    quat = np.empty((n, 4))
    p, v, q = p0.copy(), v0.copy(), q0.copy()
    pos[0], vel[0], quat[0] = p, v, q
    for k in range(1, n):
        wts = midpoint_weights(time, k - 1)
        p, v, q = strapdown_step(
            p,
            v,
            q,
            gyro_b[k - 1],
            acc_b[k - 1],
            midpoint(gyro_b, k - 1, wts),
            midpoint(acc_b, k - 1, wts),
            gyro_b[k],
            acc_b[k],
            time[k] - time[k - 1],
            g_n,
            w_ie,
        )
        pos[k], vel[k], quat[k] = p, v, q
    return pos, vel, quat


def integrate(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    position_n: FloatArray,
    velocity_n: FloatArray,
    quat_nb: FloatArray,
    gravity_n: FloatArray,
    earth_rate_n: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Free inertial navigation of the IMU point over a whole log (no aiding).

    Parameters
    ----------
    time : (N,) s
    gyro_b, acc_b : (N, 3) rad/s, m/s^2 -- bias-corrected body rate and specific force.
    position_n, velocity_n : (3,) m, m/s -- IMU point at ``time[0]``.
    quat_nb : (4,) -- attitude at ``time[0]``.
    gravity_n : (3,) m/s^2 -- ``sweepmap.physics.earth.gravity_n``.
    earth_rate_n : (3,) rad/s or None -- ``earth_rate_n`` rotated into site axes.

    Returns
    -------
    position_n (N, 3), velocity_n (N, 3), quat_nb (N, 4) of the IMU point.
    """
    w_ie = np.zeros(3) if earth_rate_n is None else np.asarray(earth_rate_n, float)
    return _integrate(
        np.ascontiguousarray(time, dtype=float),
        np.ascontiguousarray(gyro_b, dtype=float),
        np.ascontiguousarray(acc_b, dtype=float),
        np.asarray(position_n, float).copy(),
        np.asarray(velocity_n, float).copy(),
        np.asarray(quat_nb, float).copy(),
        np.asarray(gravity_n, float),
        w_ie,
    )
