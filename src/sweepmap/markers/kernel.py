"""Compiled imprint model on a :class:`~sweepmap.markers.templates.FieldGrid` (numba).

For a pass with constant along-track acceleration, the coil centre is at
``s(tau) = v tau + a tau^2 / 2`` (``tau = t - t0``), lateral offset ``l`` and height ``h`` in the
marker frame (:mod:`sweepmap.markers.model`), with attitude ``Rz(pi/2 + yaw) Rx(roll)``. The
coupling of disc ``k`` (offset ``o_k``, tensor ``a_k I + d_k n n^T``) is
``a_k tr P(p_b) + d_k n.P(p_b).n`` with ``P`` interpolated trilinearly at the disc's body
position ``p_b``; the imprint is the sum over the discs times the grid's ``scale``. ``P`` is
the grid's ``products`` array, channel-last ``(nx, ny, nz, GRID_CHANNELS)``.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from sweepmap.types import DISC_THICKNESS_M

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Channels per node of the field grid (6 products + 2 zero pads; ``templates.GRID_CHANNELS``).
GRID_CHANNELS = 8


@numba.njit(cache=True, nogil=True)
def _weigh(
    p: Any, w0: float, w1: float, w2: float, w3: float, w4: float, w5: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """A node's trace ``P_xx + P_yy + P_zz`` and its ``n.P.n`` form (``w`` = the products'
    weights ``n_x^2, n_y^2, n_z^2, 2 n_x n_y, 2 n_x n_z, 2 n_y n_z``)."""
    return (
        p[0] + p[1] + p[2],
        w0 * p[0] + w1 * p[1] + w2 * p[2] + w3 * p[3] + w4 * p[4] + w5 * p[5],
    )


@numba.njit(cache=True, nogil=True)
def _trilinear(
    a000: float,
    a100: float,
    a010: float,
    a110: float,
    a001: float,
    a101: float,
    a011: float,
    a111: float,
    wx: float,
    wy: float,
    wz: float,
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """Trilinear value at the cell fractions ``(wx, wy, wz)`` of the corners ``a_xyz`` and its
    derivatives along x, y, z in grid units."""
    b00 = a000 + wx * (a100 - a000)
    b10 = a010 + wx * (a110 - a010)
    b01 = a001 + wx * (a101 - a001)
    b11 = a011 + wx * (a111 - a011)
    c0 = b00 + wy * (b10 - b00)
    c1 = b01 + wy * (b11 - b01)
    e00 = a100 - a000
    e10 = a110 - a010
    e01 = a101 - a001
    e11 = a111 - a011
    f0 = e00 + wy * (e10 - e00)
    f1 = e01 + wy * (e11 - e01)
    return (
        c0 + wz * (c1 - c0),
        f0 + wz * (f1 - f0),
        (b10 - b00) + wz * ((b11 - b01) - (b10 - b00)),
        c1 - c0,
    )


@numba.njit(cache=True, nogil=True)
def _coupling(
    tau: Any,
    v: float,
    acc: float,
    h: float,
    lat: float,
    roll: float,
    yaw: float,
    offsets: Any,
    ca: Any,
    cd: Any,
    origin: Any,
    step: float,
    prod: Any,
    out: Any,
) -> None:  # pragma: no cover - compiled
    psi = 0.5 * math.pi + yaw
    cy, sy, cr, sr = math.cos(psi), math.sin(psi), math.cos(roll), math.sin(roll)
    # R_mb = Rz(psi) Rx(roll)
    r00, r01, r02 = cy, -sy * cr, sy * sr
    r10, r11, r12 = sy, cy * cr, -cy * sr
    r20, r21, r22 = 0.0, sr, cr
    n0, n1, n2 = r20, r21, r22  # marker up in body axes (row 2 of R_mb)
    nx, ny, nz = prod.shape[0], prod.shape[1], prod.shape[2]
    zc = -0.5 * DISC_THICKNESS_M - h
    for i in range(tau.size):
        t = tau[i]
        s = v * t + 0.5 * acc * t * t
        acc_re = 0.0
        acc_im = 0.0
        for k in range(offsets.size):
            d0 = offsets[k] - s
            d1 = -lat
            d2 = zc
            px = r00 * d0 + r10 * d1 + r20 * d2
            py = r01 * d0 + r11 * d1 + r21 * d2
            pz = r02 * d0 + r12 * d1 + r22 * d2
            fx = (px - origin[0]) / step
            fy = (py - origin[1]) / step
            fz = (pz - origin[2]) / step
            ix = math.floor(fx)
            iy = math.floor(fy)
            iz = math.floor(fz)
            if ix < 0 or iy < 0 or iz < 0 or ix >= nx - 1 or iy >= ny - 1 or iz >= nz - 1:
                continue
            wx = fx - ix
            wy = fy - iy
            wz = fz - iz
            tr = 0.0
            nn = 0.0
            for c in range(6):
                a000 = prod[ix, iy, iz, c]
                a100 = prod[ix + 1, iy, iz, c]
                a010 = prod[ix, iy + 1, iz, c]
                a110 = prod[ix + 1, iy + 1, iz, c]
                a001 = prod[ix, iy, iz + 1, c]
                a101 = prod[ix + 1, iy, iz + 1, c]
                a011 = prod[ix, iy + 1, iz + 1, c]
                a111 = prod[ix + 1, iy + 1, iz + 1, c]
                # each product interpolated, then weighted (the pose-driven kernel weights the
                # corners first; tests/test_markers_kernel.py checks that the two agree)
                val = _trilinear(a000, a100, a010, a110, a001, a101, a011, a111, wx, wy, wz)[0]
                if c == 0:
                    tr += val
                    nn += n0 * n0 * val
                elif c == 1:
                    tr += val
                    nn += n1 * n1 * val
                elif c == 2:
                    tr += val
                    nn += n2 * n2 * val
                elif c == 3:
                    nn += 2.0 * n0 * n1 * val
                elif c == 4:
                    nn += 2.0 * n0 * n2 * val
                else:
                    nn += 2.0 * n1 * n2 * val
            acc_re += ca[k].real * tr + cd[k].real * nn
            acc_im += ca[k].imag * tr + cd[k].imag * nn
        out[i] = complex(acc_re, acc_im)


def grid_imprint(
    tau: FloatArray,
    params: FloatArray,
    offsets: FloatArray,
    tensors_a: ComplexArray,
    tensors_d: ComplexArray,
    origin: FloatArray,
    step: float,
    products: FloatArray,
    scale: complex,
) -> ComplexArray:
    """Imprint [V] at times ``tau`` [s] after the transit for ``params = (v, acc, h, l, roll,
    yaw)`` (m/s, m/s^2, m, m, rad, rad); discs ``offsets`` (K,) m with tensors
    ``a_k I + d_k n n^T`` (``tensors_a``, ``tensors_d`` (K,) m^3)."""
    out = np.empty(tau.size, dtype=np.complex128)
    v, acc, h, lat, roll, yaw = (float(p) for p in params)
    _coupling(
        np.ascontiguousarray(tau, dtype=np.float64),
        v,
        acc,
        h,
        lat,
        roll,
        yaw,
        offsets,
        tensors_a,
        tensors_d,
        origin,
        step,
        products,
        out,
    )
    return out * scale


# --------------------------------------------------------------------------------------------
# Pose-driven model (the motion-prior path, :mod:`sweepmap.markers.motion`)
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _pose_eval(
    pos: Any,
    rot: Any,
    offsets: Any,
    ca: Any,
    cd: Any,
    origin: Any,
    step: float,
    prod: Any,
    m_out: Any,
    g_out: Any,
) -> None:  # pragma: no cover - compiled
    """Coupling (complex, per unit ``scale``) at coil positions ``pos`` (N, 3) of the marker
    frame with attitudes ``rot`` (N, 3, 3) body -> marker, and its gradient (N, 3) with respect
    to the coil position (trilinear interpolation, analytic derivative).

    ``prod`` is the channel-last grid (nx, ny, nz, 8) of
    :class:`~sweepmap.markers.templates.FieldGrid`: a node's 8 channels (6 products, 2 zeros)
    are one 64-byte line. Each of the cell's 8 corners is weighted into the trace and the
    ``n.P.n`` form (:func:`_weigh`) and only those two are interpolated (:func:`_trilinear`),
    which the linearity of the interpolation makes equal to interpolating the 6 channels and
    weighting after, at about a third of the arithmetic."""
    nx, ny, nz = prod.shape[0], prod.shape[1], prod.shape[2]
    inv = 1.0 / step
    for i in range(pos.shape[0]):
        r00, r01, r02 = rot[i, 0, 0], rot[i, 0, 1], rot[i, 0, 2]
        r10, r11, r12 = rot[i, 1, 0], rot[i, 1, 1], rot[i, 1, 2]
        r20, r21, r22 = rot[i, 2, 0], rot[i, 2, 1], rot[i, 2, 2]
        n0, n1, n2 = r20, r21, r22  # marker up in body axes
        w0 = n0 * n0
        w1 = n1 * n1
        w2 = n2 * n2
        w3 = 2.0 * n0 * n1
        w4 = 2.0 * n0 * n2
        w5 = 2.0 * n1 * n2
        mre = 0.0
        mim = 0.0
        g0r = 0.0
        g1r = 0.0
        g2r = 0.0
        g0i = 0.0
        g1i = 0.0
        g2i = 0.0
        zc = -0.5 * DISC_THICKNESS_M - pos[i, 2]
        for k in range(offsets.size):
            d0 = offsets[k] - pos[i, 0]
            d1 = -pos[i, 1]
            d2 = zc
            px = r00 * d0 + r10 * d1 + r20 * d2
            py = r01 * d0 + r11 * d1 + r21 * d2
            pz = r02 * d0 + r12 * d1 + r22 * d2
            fx = (px - origin[0]) * inv
            fy = (py - origin[1]) * inv
            fz = (pz - origin[2]) * inv
            ix = math.floor(fx)
            iy = math.floor(fy)
            iz = math.floor(fz)
            if ix < 0 or iy < 0 or iz < 0 or ix >= nx - 1 or iy >= ny - 1 or iz >= nz - 1:
                continue
            wx = fx - ix
            wy = fy - iy
            wz = fz - iz
            # the interpolation is linear, so the channels are weighted into the trace and
            # the n.P.n form at the 8 corners first and only those two are interpolated
            t000, q000 = _weigh(prod[ix, iy, iz], w0, w1, w2, w3, w4, w5)
            t100, q100 = _weigh(prod[ix + 1, iy, iz], w0, w1, w2, w3, w4, w5)
            t010, q010 = _weigh(prod[ix, iy + 1, iz], w0, w1, w2, w3, w4, w5)
            t110, q110 = _weigh(prod[ix + 1, iy + 1, iz], w0, w1, w2, w3, w4, w5)
            t001, q001 = _weigh(prod[ix, iy, iz + 1], w0, w1, w2, w3, w4, w5)
            t101, q101 = _weigh(prod[ix + 1, iy, iz + 1], w0, w1, w2, w3, w4, w5)
            t011, q011 = _weigh(prod[ix, iy + 1, iz + 1], w0, w1, w2, w3, w4, w5)
            t111, q111 = _weigh(prod[ix + 1, iy + 1, iz + 1], w0, w1, w2, w3, w4, w5)
            tr, gtx, gty, gtz = _trilinear(
                t000, t100, t010, t110, t001, t101, t011, t111, wx, wy, wz
            )
            nn, gnx, gny, gnz = _trilinear(
                q000, q100, q010, q110, q001, q101, q011, q111, wx, wy, wz
            )
            mre += ca[k].real * tr + cd[k].real * nn
            mim += ca[k].imag * tr + cd[k].imag * nn
            # gradient in body axes (per metre)
            bxr = (ca[k].real * gtx + cd[k].real * gnx) * inv
            byr = (ca[k].real * gty + cd[k].real * gny) * inv
            bzr = (ca[k].real * gtz + cd[k].real * gnz) * inv
            bxi = (ca[k].imag * gtx + cd[k].imag * gnx) * inv
            byi = (ca[k].imag * gty + cd[k].imag * gny) * inv
            bzi = (ca[k].imag * gtz + cd[k].imag * gnz) * inv
            # p_b = R^T (disc - pos): d/dpos = -R grad_b
            g0r -= r00 * bxr + r01 * byr + r02 * bzr
            g1r -= r10 * bxr + r11 * byr + r12 * bzr
            g2r -= r20 * bxr + r21 * byr + r22 * bzr
            g0i -= r00 * bxi + r01 * byi + r02 * bzi
            g1i -= r10 * bxi + r11 * byi + r12 * bzi
            g2i -= r20 * bxi + r21 * byi + r22 * bzi
        m_out[i] = complex(mre, mim)
        g_out[i, 0] = complex(g0r, g0i)
        g_out[i, 1] = complex(g1r, g1i)
        g_out[i, 2] = complex(g2r, g2i)


# The Levenberg-Marquardt fit below runs ~30 model evaluations on windows of ~10-30 samples,
# thousands of times per session: everything is done in place on preallocated buffers (no
# temporaries per evaluation), the Jacobian is projected only for accepted steps (a rejected
# trial needs the cost alone), the 7 x 7 damped normal equations are solved by a small LU,
# and :func:`motion_fit_batch` runs all fits of a session in one compiled call. The
# arithmetic of residual, Jacobian and information matrix is the same as a direct
# evaluation (see :func:`motion_fit`), so results agree with it to rounding.

#: Number of fitted parameters of the motion model (``MOTION_PARAM_NAMES`` in motion.py).
N_MOTION_PARAMS = 7
#: The motion fit stops once an accepted step lowers the cost [sigma^2] by less than this:
#: near the minimum Gauss-Newton steps shrink quadratically, so the parameters are then
#: within ~sqrt(tol) = 0.03 of their sd -- iterating on to a relative 1e-7 only bought the
#: final rounds of rejected trials (8 model evaluations per fit).
LM_COST_TOL = 1e-3


@numba.njit(cache=True, nogil=True)
def _project_inplace(q: Any, x: Any, n: int) -> None:  # pragma: no cover - compiled
    """``x[:n] -= Q Q^T x[:n]`` for a real orthonormal ``Q`` (n, B) and complex ``x``."""
    for b in range(q.shape[1]):
        c = 0.0 + 0.0j
        for i in range(n):
            c += q[i, b] * x[i]
        for i in range(n):
            x[i] -= c * q[i, b]


@numba.njit(cache=True, nogil=True)
def _baseline_basis_into(tau: Any, order: int, q: Any) -> None:  # pragma: no cover - compiled
    """Orthonormal basis (n, order + 1) of the polynomials of ``tau / max|tau|`` up to
    ``order``, written into ``q`` (modified Gram-Schmidt, applied twice: the projector
    ``I - Q Q^T`` is all that is used, so the columns' signs do not matter)."""
    n = tau.size
    span = 1e-9
    for i in range(n):
        span = max(span, abs(tau[i]))
    for k in range(order + 1):
        for i in range(n):
            q[i, k] = (tau[i] / span) ** k
        for _rep in range(2):
            for j in range(k):
                d = 0.0
                for i in range(n):
                    d += q[i, j] * q[i, k]
                for i in range(n):
                    q[i, k] -= d * q[i, j]
        nrm = 0.0
        for i in range(n):
            nrm += q[i, k] * q[i, k]
        nrm = math.sqrt(nrm)
        if nrm > 0.0:
            for i in range(n):
                q[i, k] /= nrm


@numba.njit(cache=True, nogil=True)
def _solve_small(a: Any, b: Any, x: Any) -> None:  # pragma: no cover - compiled
    """Solve ``a x = b`` (small dense; ``a`` and ``b`` are overwritten) by LU with partial
    pivoting; an exactly singular pivot gives ``x = 0`` (the LM step is then rejected)."""
    n = b.size
    for col in range(n):
        piv = col
        big = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                piv = r
        if big == 0.0:
            x[:] = 0.0
            return
        if piv != col:
            for c in range(n):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            if f != 0.0:
                for c in range(col + 1, n):
                    a[r, c] -= f * a[col, c]
                b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        s = b[r]
        for c in range(r + 1, n):
            s -= a[r, c] * x[c]
        x[r] = s / a[r, r]


@numba.njit(cache=True, nogil=True)
def _model_and_cost(
    theta: Any,
    tau: Any,
    z: Any,
    pos0: Any,
    rot: Any,
    offsets: Any,
    ca: Any,
    cd: Any,
    origin: Any,
    step: float,
    prod: Any,
    scale: complex,
    q: Any,
    sigma: float,
    pmean: Any,
    pw: Any,
    pos: Any,
    m: Any,
    g: Any,
    r: Any,
) -> float:  # pragma: no cover - compiled
    """Imprint ``m`` (unit gain, V), its position gradient ``g`` (V/m) and the projected,
    whitened residual ``r`` at ``theta`` (all written in place); returns the cost (data
    residual plus priors, sigma^2)."""
    n = tau.size
    for i in range(n):
        pos[i, 0] = pos0[i, 0] + (theta[0] + theta[2] * tau[i])
        pos[i, 1] = pos0[i, 1] + (theta[1] + theta[6] * tau[i])
        pos[i, 2] = pos0[i, 2] + theta[3]
    _pose_eval(pos, rot, offsets, ca, cd, origin, step, prod, m, g)
    gain = complex(theta[4], theta[5])
    for i in range(n):
        m[i] = m[i] * scale
        g[i, 0] = g[i, 0] * scale
        g[i, 1] = g[i, 1] * scale
        g[i, 2] = g[i, 2] * scale
        r[i] = z[i] - gain * m[i]
    _project_inplace(q, r, n)
    cost = 0.0
    for i in range(n):
        r[i] = r[i] / sigma
        cost += r[i].real ** 2 + r[i].imag ** 2
    for k in range(theta.size):
        cost += (pw[k] * (theta[k] - pmean[k])) ** 2
    return cost


@numba.njit(cache=True, nogil=True)
def _jacobian(
    theta: Any, tau: Any, m: Any, g: Any, q: Any, sigma: float, cols: Any
) -> None:  # pragma: no cover - compiled
    """Projected, whitened Jacobian of the residual (n, 7) at ``theta`` from the imprint and
    its position gradient (the baseline is projected out of every column)."""
    n = tau.size
    gain = complex(theta[4], theta[5])
    for i in range(n):
        cols[i, 0] = gain * g[i, 0]
        cols[i, 1] = gain * g[i, 1]
        cols[i, 2] = gain * g[i, 0] * tau[i]
        cols[i, 3] = gain * g[i, 2]
        cols[i, 4] = m[i]
        cols[i, 5] = 1j * m[i]
        cols[i, 6] = gain * g[i, 1] * tau[i]
    for k in range(cols.shape[1]):
        col = cols[:, k]
        _project_inplace(q, col, n)
        for i in range(n):
            col[i] = -(col[i] / sigma)


@numba.njit(cache=True, nogil=True)
def _normal_matrix(cols: Any, pw: Any, h: Any) -> None:  # pragma: no cover - compiled
    """``h = Re(J^H J) + diag(pw^2)`` (the Gauss-Newton information, priors included)."""
    n = cols.shape[0]
    npar = cols.shape[1]
    for a in range(npar):
        for c in range(a, npar):
            s = 0.0
            for i in range(n):
                s += (cols[i, a].conjugate() * cols[i, c]).real
            h[a, c] = s
            h[c, a] = s
        h[a, a] += pw[a] ** 2


@numba.njit(cache=True, nogil=True)
def _lm(
    tau: Any,
    z: Any,
    pos0: Any,
    rot: Any,
    offsets: Any,
    ca: Any,
    cd: Any,
    origin: Any,
    step: float,
    prod: Any,
    scale: complex,
    q: Any,
    sigma: float,
    theta0: Any,
    pmean: Any,
    pw: Any,
    lo: Any,
    hi: Any,
    max_iter: int,
    theta_out: Any,
    h_out: Any,
    m_out: Any,
) -> float:  # pragma: no cover - compiled
    """One Levenberg-Marquardt fit (see :func:`motion_fit`); writes ``theta``, ``H`` and the
    unit-gain imprint into the ``*_out`` arrays and returns the data residual [sigma^2]."""
    n = tau.size
    npar = theta0.size
    # buffers of the current point and of the trial point (swapped on acceptance)
    pos = np.empty((n, 3))
    m_cur = np.empty(n, np.complex128)
    g_cur = np.empty((n, 3), np.complex128)
    r_cur = np.empty(n, np.complex128)
    m_try = np.empty(n, np.complex128)
    g_try = np.empty((n, 3), np.complex128)
    r_try = np.empty(n, np.complex128)
    cols = np.empty((n, npar), np.complex128)
    h = np.zeros((npar, npar))
    ha = np.empty((npar, npar))
    b = np.empty(npar)
    rhs = np.empty(npar)
    delta = np.empty(npar)
    free = np.empty(npar, np.bool_)
    theta = theta0.copy()
    trial = np.empty(npar)
    args = (tau, z, pos0, rot, offsets, ca, cd, origin, step, prod, scale, q, sigma, pmean, pw)
    cost = _model_and_cost(theta, *args, pos, m_cur, g_cur, r_cur)
    _jacobian(theta, tau, m_cur, g_cur, q, sigma, cols)
    lam = 1e-3
    gain_cost = math.inf
    for _ in range(max_iter):
        _normal_matrix(cols, pw, h)
        for a in range(npar):
            s = 0.0
            for i in range(n):
                s += (cols[i, a].conjugate() * r_cur[i]).real
            b[a] = s + pw[a] ** 2 * (theta[a] - pmean[a])
        # the active set: a parameter at a bound whose gradient points out of the box is held
        # there (its row and column dropped from the step). Clipping the full step instead
        # left a third of the fits creeping along a bound until max_iter (docs/markers.md).
        for a in range(npar):
            free[a] = not ((theta[a] <= lo[a] and b[a] > 0.0) or (theta[a] >= hi[a] and b[a] < 0.0))
        improved = False
        for _inner in range(8):
            for a in range(npar):
                for c in range(npar):
                    ha[a, c] = h[a, c] if (free[a] and free[c]) else 0.0
                if free[a]:
                    ha[a, a] += lam * h[a, a] + 1e-12
                    rhs[a] = -b[a]
                else:
                    ha[a, a] = 1.0
                    rhs[a] = 0.0
            _solve_small(ha, rhs, delta)
            for a in range(npar):
                trial[a] = min(max(theta[a] + delta[a], lo[a]), hi[a])
            c2 = _model_and_cost(trial, *args, pos, m_try, g_try, r_try)
            if c2 < cost:
                gain_cost = cost - c2
                theta[:] = trial
                cost = c2
                m_cur, m_try = m_try, m_cur
                g_cur, g_try = g_try, g_cur
                r_cur, r_try = r_try, r_cur
                _jacobian(theta, tau, m_cur, g_cur, q, sigma, cols)
                lam = max(lam / 4.0, 1e-7)
                improved = True
                break
            lam *= 6.0
        if not improved or gain_cost < LM_COST_TOL:
            break
    # information at the solution
    _normal_matrix(cols, pw, h_out)
    rss = 0.0
    for i in range(n):
        rss += r_cur[i].real ** 2 + r_cur[i].imag ** 2
    theta_out[:] = theta
    m_out[:] = m_cur
    return rss


@numba.njit(cache=True, nogil=True)
def motion_fit(
    tau: Any,
    z: Any,
    pos0: Any,
    rot: Any,
    offsets: Any,
    ca: Any,
    cd: Any,
    origin: Any,
    step: float,
    prod: Any,
    scale: complex,
    q: Any,
    sigma: float,
    theta0: Any,
    pmean: Any,
    pw: Any,
    lo: Any,
    hi: Any,
    max_iter: int,
) -> Any:  # pragma: no cover - compiled
    """Levenberg-Marquardt fit of ``theta = (d_along, d_across, dv_along, dh, g_re, g_im,
    dv_across)`` (m, m, m/s, m, -, -, m/s): coil positions ``pos0 + (d_along + dv tau,
    d_across + dv_across tau, dh)`` in the
    marker frame, model ``g * imprint``, the baseline spanned by ``q`` projected out, Gaussian
    priors ``pw * (theta - pmean)``. Returns ``(theta, H, rss, m)`` with ``H`` the Gauss-Newton
    information matrix in units of sigma^-2 (priors included) and ``rss`` the data residual in
    sigma^2; ``m`` is the unit-gain imprint at the solution.

    One window; the detection runs all its windows through :func:`motion_fit_batch`."""
    npar = theta0.size
    theta = np.empty(npar)
    h = np.empty((npar, npar))
    m = np.empty(tau.size, np.complex128)
    rss = _lm(
        tau,
        z,
        pos0,
        rot,
        offsets,
        ca,
        cd,
        origin,
        step,
        prod,
        scale,
        q,
        sigma,
        theta0,
        pmean,
        pw,
        lo,
        hi,
        max_iter,
        theta,
        h,
        m,
    )
    return theta, h, rss, m


@numba.njit(cache=True, nogil=True)
def _batch_outputs(inputs: Any) -> Any:  # pragma: no cover - compiled
    """The output arrays of a batch, filled with the values of a hypothesis not fitted."""
    n_win = inputs[0].size - 1
    n_mk, n_pts = inputs[4].shape[0], inputs[1].size  # pos0 (M, N, 3), tau (N,)
    n_start, npar = inputs[16].shape[2], inputs[16].shape[3]  # theta0 (W, M, S, 7)
    theta = np.full((n_win, n_mk, n_start, npar), np.nan)
    h = np.full((n_win, n_mk, n_start, npar, npar), np.nan)
    rss = np.full((n_win, n_mk, n_start), np.inf)
    m = np.zeros((n_mk, n_start, n_pts), np.complex128)
    return theta, h, rss, m


@numba.njit(cache=True, nogil=True)
def _fit_window(
    w: int, inputs: Any, theta: Any, h: Any, rss: Any, m: Any
) -> None:  # pragma: no cover - compiled
    """Every hypothesis and start of window ``w`` (``inputs`` and outputs as
    :func:`motion_fit_batch`)."""
    (
        win_ptr,
        tau,
        z,
        rot,
        pos0,
        active,
        disc_ptr,
        offsets,
        ca,
        cd,
        origin,
        step,
        prod,
        scale,
        baseline_order,
        sigma,
        theta0,
        pmean,
        pw,
        lo,
        hi,
        max_iter,
    ) = inputs
    a, e = win_ptr[w], win_ptr[w + 1]
    q = np.empty((e - a, baseline_order + 1))
    _baseline_basis_into(tau[a:e], baseline_order, q)
    for j in range(pos0.shape[0]):
        if not active[w, j]:
            continue
        d0, d1 = disc_ptr[j], disc_ptr[j + 1]
        for s in range(theta0.shape[2]):
            rss[w, j, s] = _lm(
                tau[a:e],
                z[a:e],
                pos0[j, a:e],
                rot[a:e],
                offsets[d0:d1],
                ca[d0:d1],
                cd[d0:d1],
                origin,
                step,
                prod,
                scale,
                q,
                sigma,
                theta0[w, j, s],
                pmean,
                pw[w],
                lo[w, j, s],
                hi[w, j, s],
                max_iter,
                theta[w, j, s],
                h[w, j, s],
                m[j, s, a:e],
            )


@numba.njit(cache=True, nogil=True, parallel=True)
def motion_fit_batch(inputs: Any) -> Any:  # pragma: no cover - compiled
    """All motion-model fits of a detection in one call: W windows x M marker hypotheses x
    S starts, each a :func:`motion_fit`; the windows in parallel (``numba.prange``).

    The windows are independent and write disjoint slices, so the bits are those of the
    serial loop (:func:`motion_fit_batch_serial`, the same fits one after another: for
    callers in a background thread, since numba's ``workqueue`` threading layer aborts when
    two threads launch parallel work at once).

    Parameters
    ----------
    inputs : tuple
        ``(win_ptr, tau, z, rot, pos0, active, disc_ptr, offsets, ca, cd, origin, step, prod,
        scale, baseline_order, sigma, theta0, pmean, pw, lo, hi, max_iter)``: one tuple, so
        that the parallel and the serial driver share one signature.
    win_ptr : (W + 1,) int -- window ``w`` is samples ``win_ptr[w]:win_ptr[w + 1]`` of the
        concatenated per-sample arrays below.
    tau, z, rot : (N,), (N,) complex, (N, 3, 3) -- time from the window's reference [s], the
        signal [V] and the attitude body -> marker frame.
    pos0 : (M, N, 3) -- the prior's coil position in marker ``j``'s frame.
    active : (W, M) bool -- hypotheses to fit (the others get ``rss = inf``, NaN theta).
    disc_ptr, offsets, ca, cd : marker ``j``'s discs are ``disc_ptr[j]:disc_ptr[j + 1]``.
    origin, step, prod, scale : the field grid.
    baseline_order : int -- the polynomial baseline (in ``tau``) projected out per window.
    theta0, lo, hi : (W, M, S, 7) -- starts and bounds.
    pmean : (7,) -- the priors' means; pw : (W, 7) -- their weights (1 / sd) per window, so
        that a window's prior can follow the motion prior's own sd there.

    Returns
    -------
    theta : (W, M, S, 7); h : (W, M, S, 7, 7); rss : (W, M, S); m : (M, S, N) complex --
        as :func:`motion_fit`, ``m`` on the concatenated samples.
    """
    n_win = inputs[0].size - 1
    theta, h, rss, m = _batch_outputs(inputs)
    for w in numba.prange(n_win):
        _fit_window(w, inputs, theta, h, rss, m)
    return theta, h, rss, m


@numba.njit(cache=True, nogil=True)
def motion_fit_batch_serial(inputs: Any) -> Any:  # pragma: no cover - compiled
    """:func:`motion_fit_batch` one window after another (same arguments, same bits)."""
    theta, h, rss, m = _batch_outputs(inputs)
    for w in range(inputs[0].size - 1):
        _fit_window(w, inputs, theta, h, rss, m)
    return theta, h, rss, m


@numba.njit(cache=True, nogil=True)
def window_medians(x: Any, lo: Any, hi: Any) -> Any:  # pragma: no cover - compiled
    """``median(x[lo[i]:hi[i]])`` for every ``i`` (the running median of ``motion.py``).

    The windows must be non-empty and slide forward (``lo`` and ``hi`` non-decreasing, as
    for windows about sorted times), and ``x`` finite: a sorted copy of the window is kept
    and updated by binary insertion and removal, O(w) per step instead of a sort per
    window. The values equal ``np.median`` of each window."""
    out = np.empty(lo.size)
    buf = np.empty(x.size)
    n = 0
    a = 0  # the window in ``buf`` is x[a:b]
    b = 0
    for i in range(lo.size):
        while b < hi[i]:
            v = x[b]
            k = np.searchsorted(buf[:n], v)
            buf[k + 1 : n + 1] = buf[k:n].copy()
            buf[k] = v
            n += 1
            b += 1
        while a < lo[i]:
            k = np.searchsorted(buf[:n], x[a])
            buf[k : n - 1] = buf[k + 1 : n].copy()
            n -= 1
            a += 1
        h = n // 2
        out[i] = buf[h] if n % 2 == 1 else 0.5 * (buf[h - 1] + buf[h])
    return out
