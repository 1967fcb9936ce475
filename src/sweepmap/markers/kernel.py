"""Compiled imprint model on a :class:`~sweepmap.markers.templates.FieldGrid` (numba).

For a pass with constant along-track acceleration, the coil centre is at
``s(tau) = v tau + a tau^2 / 2`` (``tau = t - t0``), lateral offset ``l`` and height ``h`` in the
marker frame (:mod:`sweepmap.markers.model`), with attitude ``Rz(pi/2 + yaw) Rx(roll)``. The
coupling of disc ``k`` (offset ``o_k``, tensor ``a_k I + d_k n n^T``) is
``a_k tr P(p_b) + d_k n.P(p_b).n`` with ``P`` interpolated trilinearly at the disc's body
position ``p_b``; the imprint is the sum over the discs times the grid's ``scale``.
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


@numba.njit(cache=True, fastmath=True, nogil=True)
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
    nx, ny, nz = prod.shape[1], prod.shape[2], prod.shape[3]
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
                a000 = prod[c, ix, iy, iz]
                a100 = prod[c, ix + 1, iy, iz]
                a010 = prod[c, ix, iy + 1, iz]
                a110 = prod[c, ix + 1, iy + 1, iz]
                a001 = prod[c, ix, iy, iz + 1]
                a101 = prod[c, ix + 1, iy, iz + 1]
                a011 = prod[c, ix, iy + 1, iz + 1]
                a111 = prod[c, ix + 1, iy + 1, iz + 1]
                b00 = a000 + wx * (a100 - a000)
                b10 = a010 + wx * (a110 - a010)
                b01 = a001 + wx * (a101 - a001)
                b11 = a011 + wx * (a111 - a011)
                c0 = b00 + wy * (b10 - b00)
                c1 = b01 + wy * (b11 - b01)
                val = c0 + wz * (c1 - c0)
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


@numba.njit(cache=True, fastmath=True, nogil=True)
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
    to the coil position (trilinear interpolation, analytic derivative)."""
    nx, ny, nz = prod.shape[1], prod.shape[2], prod.shape[3]
    inv = 1.0 / step
    for i in range(pos.shape[0]):
        r00, r01, r02 = rot[i, 0, 0], rot[i, 0, 1], rot[i, 0, 2]
        r10, r11, r12 = rot[i, 1, 0], rot[i, 1, 1], rot[i, 1, 2]
        r20, r21, r22 = rot[i, 2, 0], rot[i, 2, 1], rot[i, 2, 2]
        n0, n1, n2 = r20, r21, r22
        w6 = (n0 * n0, n1 * n1, n2 * n2, 2.0 * n0 * n1, 2.0 * n0 * n2, 2.0 * n1 * n2)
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
            tr = 0.0
            nn = 0.0
            gtx = 0.0
            gty = 0.0
            gtz = 0.0
            gnx = 0.0
            gny = 0.0
            gnz = 0.0
            for c in range(6):
                a000 = prod[c, ix, iy, iz]
                a100 = prod[c, ix + 1, iy, iz]
                a010 = prod[c, ix, iy + 1, iz]
                a110 = prod[c, ix + 1, iy + 1, iz]
                a001 = prod[c, ix, iy, iz + 1]
                a101 = prod[c, ix + 1, iy, iz + 1]
                a011 = prod[c, ix, iy + 1, iz + 1]
                a111 = prod[c, ix + 1, iy + 1, iz + 1]
                b00 = a000 + wx * (a100 - a000)
                b10 = a010 + wx * (a110 - a010)
                b01 = a001 + wx * (a101 - a001)
                b11 = a011 + wx * (a111 - a011)
                c0 = b00 + wy * (b10 - b00)
                c1 = b01 + wy * (b11 - b01)
                val = c0 + wz * (c1 - c0)
                # derivatives in grid units
                e00 = a100 - a000
                e10 = a110 - a010
                e01 = a101 - a001
                e11 = a111 - a011
                f0 = e00 + wy * (e10 - e00)
                f1 = e01 + wy * (e11 - e01)
                dvx = f0 + wz * (f1 - f0)
                dvy = (b10 - b00) + wz * ((b11 - b01) - (b10 - b00))
                dvz = c1 - c0
                if c < 3:
                    tr += val
                    gtx += dvx
                    gty += dvy
                    gtz += dvz
                wc = w6[c]
                nn += wc * val
                gnx += wc * dvx
                gny += wc * dvy
                gnz += wc * dvz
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


@numba.njit(cache=True, nogil=True)
def _project(q: Any, x: Any) -> Any:  # pragma: no cover - compiled
    """``x - Q Q^T x`` for a real orthonormal ``Q`` (N, B) and complex ``x`` (N,)."""
    out = x.copy()
    for b in range(q.shape[1]):
        c = 0.0 + 0.0j
        for i in range(x.size):
            c += q[i, b] * x[i]
        for i in range(x.size):
            out[i] -= c * q[i, b]
    return out


@numba.njit(cache=True, nogil=True)
def _motion_state(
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
) -> Any:  # pragma: no cover - compiled
    n = tau.size
    pos = pos0.copy()
    for i in range(n):
        pos[i, 0] += theta[0] + theta[2] * tau[i]
        pos[i, 1] += theta[1] + theta[6] * tau[i]
        pos[i, 2] += theta[3]
    m = np.empty(n, np.complex128)
    g = np.empty((n, 3), np.complex128)
    _pose_eval(pos, rot, offsets, ca, cd, origin, step, prod, m, g)
    gain = complex(theta[4], theta[5])
    m = m * scale
    g = g * scale
    r = _project(q, z - gain * m) / sigma
    npar = theta.size
    cols = np.empty((n, npar), np.complex128)
    cols[:, 0] = -_project(q, gain * g[:, 0]) / sigma
    cols[:, 1] = -_project(q, gain * g[:, 1]) / sigma
    cols[:, 2] = -_project(q, gain * g[:, 0] * tau) / sigma
    cols[:, 3] = -_project(q, gain * g[:, 2]) / sigma
    cols[:, 4] = -_project(q, m) / sigma
    cols[:, 5] = -_project(q, 1j * m) / sigma
    cols[:, 6] = -_project(q, gain * g[:, 1] * tau) / sigma
    cost = 0.0
    for i in range(n):
        cost += r[i].real ** 2 + r[i].imag ** 2
    for k in range(npar):
        cost += (pw[k] * (theta[k] - pmean[k])) ** 2
    return cost, r, cols, m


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
    sigma^2; ``m`` is the unit-gain imprint at the solution."""
    theta = theta0.copy()
    cost, r, cols, m = _motion_state(
        theta, tau, z, pos0, rot, offsets, ca, cd, origin, step, prod, scale, q, sigma, pmean, pw
    )
    lam = 1e-3
    rel = 1.0
    npar = theta.size
    h = np.zeros((npar, npar))
    for _ in range(max_iter):
        h = np.zeros((npar, npar))
        b = np.zeros(npar)
        for a in range(npar):
            for c in range(a, npar):
                s = 0.0
                for i in range(tau.size):
                    s += (cols[i, a].conjugate() * cols[i, c]).real
                h[a, c] = s
                h[c, a] = s
            s = 0.0
            for i in range(tau.size):
                s += (cols[i, a].conjugate() * r[i]).real
            b[a] = s + pw[a] ** 2 * (theta[a] - pmean[a])
            h[a, a] += pw[a] ** 2
        improved = False
        for _inner in range(8):
            ha = h.copy()
            for a in range(npar):
                ha[a, a] += lam * h[a, a] + 1e-12
            delta = np.linalg.solve(ha, -b)
            trial = np.minimum(np.maximum(theta + delta, lo), hi)
            c2, r2, cols2, m2 = _motion_state(
                trial,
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
                pmean,
                pw,
            )
            if c2 < cost:
                rel = (cost - c2) / max(cost, 1e-30)
                theta, cost, r, cols, m = trial, c2, r2, cols2, m2
                lam = max(lam / 4.0, 1e-7)
                improved = True
                break
            lam *= 6.0
        if not improved or rel < 1e-7:
            break
    # information at the solution
    h = np.zeros((npar, npar))
    for a in range(npar):
        for c in range(a, npar):
            s = 0.0
            for i in range(tau.size):
                s += (cols[i, a].conjugate() * cols[i, c]).real
            h[a, c] = s
            h[c, a] = s
        h[a, a] += pw[a] ** 2
    rss = 0.0
    for i in range(tau.size):
        rss += r[i].real ** 2 + r[i].imag ** 2
    return theta, h, rss, m
