"""The error-state Kalman filter and the fixed-interval smoother, compiled with numba.

Error state (16): position, velocity (IMU point, site frame), attitude error ``phi`` (site
frame, ``R = (I + [phi]x) R_hat``; Groves 2013 section 14.2, Sola 2017 section 7 "global
error"), accelerometer and gyroscope bias (body axes), ground offset. Continuous error
dynamics::

    dp' = dv
    dv' = -[R f]x phi - R db_a - R n_a
    phi' = -R db_g - R n_g                 (the Earth-rate term -[W_ie]x phi is < 1e-4 /s)
    db_a' = n_ba,  db_g' = n_bg             (random walks of density 2 B^2 / tau)
    g' = -(|v_h| / L) g + n_g               (Gauss-Markov in the distance travelled)

discretised per IMU interval as ``Phi = I + F h``, ``Q = G Qc G^T h``.

Fusion. Every measurement is a scalar row (:mod:`sweepmap.navigation.aiding.rows`); rows of
an epoch are fused sequentially against the prior nominal state, with the accumulated error
``dx`` in the innovation (``z - h(x) - H dx``), and ``dx`` is injected once at the end of the
epoch. A group (e.g. the along and across components of a marker fix) is gated as a whole:
test ratio ``innov^2 / (gate^2 S)`` (PX4 EKF2), rejected when any exceeds 1. When a group is
rejected and its source was last fused longer ago than its timeout, the source *resets* its
states: their covariance rows are cleared and their variances set to ``innov^2 + S`` (per
unit Jacobian), then the group is fused; the reset and its state change are logged.

Smoother. A Rauch-Tung-Striebel smoother on the error state (the filter's corrections ``dx``
are the innovations of the linearised problem): ``C_k = P_k+ Phi_k^T (P_k+1-)^-1``,
``e_k = C_k (e_k+1 + dx_k+1)``, ``Ps_k = P_k+ + C_k (Ps_k+1 - P_k+1-) C_k^T``. Storage: the
forward pass keeps per epoch only the nominal state, the correction and covariance
diagonals; the full covariances are checkpointed every ``chunk`` epochs and each chunk is
replayed (bit-identical, the decisions forced to those of the first pass) just before its
backward sweep, so memory is O(N x 50 floats + chunk x 3 x 16 x 16) and the cost about 2.5
filter passes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sweepmap.navigation.aiding.magnetometer import magnetometer_model, magnetometer_undisturbed
from sweepmap.navigation.aiding.markers import position_model
from sweepmap.navigation.aiding.ranging import MAX_SENSORS, range_looks_down, range_model
from sweepmap.navigation.aiding.rows import (
    KIND_MAG,
    KIND_POSITION,
    KIND_RANGE,
    KIND_RATE,
    KIND_TURN,
    KIND_VELOCITY,
)
from sweepmap.navigation.aiding.static import rate_model
from sweepmap.navigation.aiding.turns import turn_model
from sweepmap.navigation.aiding.velocity import velocity_model
from sweepmap.navigation.strapdown import (
    mat_vec,
    midpoint,
    midpoint_weights,
    quat_exp,
    quat_mul,
    quat_to_matrix,
    skew,
    strapdown_step,
)
from sweepmap.types import FloatArray

NX = 16
# row status codes
NOT_USED, REJECTED, FUSED, RESET = -1, 0, 1, 2
MAX_RESETS = 10000


@njit(cache=True)
def _model(
    kind: int,
    x: FloatArray,
    par: FloatArray,
    z: float,
    w_b: FloatArray,
    lever: FloatArray,
    w_ie: FloatArray,
) -> tuple[float, FloatArray]:
    if kind == KIND_POSITION:
        return position_model(x, par, z, w_b, lever)
    if kind == KIND_VELOCITY:
        return velocity_model(x, par, z, w_b, lever)
    if kind == KIND_TURN:
        return turn_model(x, z, w_b, lever)
    if kind == KIND_RATE:
        return rate_model(x, par, z, w_ie)
    if kind == KIND_RANGE:
        return range_model(x, par, z, lever)
    return magnetometer_model(x, par)


@njit(cache=True)
def _reset_block(kind: int) -> tuple[int, int]:
    """The error states [first, last) a source of this kind resets."""
    if kind == KIND_POSITION:
        return 0, 2
    if kind == KIND_VELOCITY or kind == KIND_TURN:
        return 3, 6
    if kind == KIND_RATE:
        return 12, 15
    if kind == KIND_RANGE:
        return 2, 3
    return 8, 9


@njit(cache=True)
def _fuse(p: FloatArray, dx: FloatArray, h: FloatArray, innov: float, r: float) -> None:
    """Scalar Kalman update in place: dx += K innov, P -= P h h^T P / S."""
    ph = np.zeros(NX)
    for i in range(NX):
        acc = 0.0
        for j in range(NX):
            acc += p[i, j] * h[j]
        ph[i] = acc
    s = r
    for i in range(NX):
        s += h[i] * ph[i]
    k = ph / s
    dx += k * innov
    for i in range(NX):
        for j in range(NX):
            p[i, j] -= ph[i] * ph[j] / s


@njit(cache=True)
def _inject(x: FloatArray, dx: FloatArray) -> None:
    x[0:6] += dx[0:6]
    q = quat_mul(quat_exp(dx[6:9]), x[6:10])
    if q[0] < 0:
        q = -q
    x[6:10] = q
    x[10:16] += dx[9:15]
    x[16] += dx[15]


@njit(cache=True)
def _coil_cov(x: FloatArray, p: FloatArray, lever: FloatArray) -> FloatArray:
    """(3, 3) covariance of the coil-centre position: J = [I, 0, [R l]x, 0...]."""
    r = quat_to_matrix(x[6:10])
    s = skew(mat_vec(r, lever))
    # J P J^T = Ppp + S Ptp + Ppt S^T + S Ptt S^T
    sp = np.zeros((3, NX))
    for i in range(3):
        for c in range(NX):
            sp[i, c] = p[i, c] + s[i, 0] * p[6, c] + s[i, 1] * p[7, c] + s[i, 2] * p[8, c]
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = sp[i, j] + sp[i, 6] * s[j, 0] + sp[i, 7] * s[j, 1] + sp[i, 8] * s[j, 2]
    return out


@njit(cache=True)
def _propagate_cov(
    p: FloatArray, h: float, fs: FloatArray, r: FloatArray, phi15: float
) -> tuple[FloatArray, FloatArray]:
    """``(Phi P Phi^T, Phi P)`` for ``Phi = I + F h`` exploiting F's sparsity (numba).

    F's blocks: d(dp)/d(dv) = I, d(dv)/d(phi) = -[R f]x (``fs``), d(dv)/d(db_a) = -R,
    d(phi)/d(db_g) = -R; the ground offset decays by ``phi15``. ~1/8 of the dense cost.
    """
    a = p.copy()
    for j in range(NX):
        for i in range(3):
            s1 = 0.0
            s2 = 0.0
            for m in range(3):
                s1 += fs[i, m] * p[6 + m, j] + r[i, m] * p[9 + m, j]
                s2 += r[i, m] * p[12 + m, j]
            a[i, j] += h * p[3 + i, j]
            a[3 + i, j] -= h * s1
            a[6 + i, j] -= h * s2
        a[15, j] *= phi15
    b = a.copy()
    for i in range(NX):
        for jj in range(3):
            s1 = 0.0
            s2 = 0.0
            for m in range(3):
                s1 += fs[jj, m] * a[i, 6 + m] + r[jj, m] * a[i, 9 + m]
                s2 += r[jj, m] * a[i, 12 + m]
            b[i, jj] += h * a[i, 3 + jj]
            b[i, 3 + jj] -= h * s1
            b[i, 6 + jj] -= h * s2
        b[i, 15] *= phi15
    return b, a


@njit(cache=True)
def _predict(
    x: FloatArray,
    p: FloatArray,
    t: FloatArray,
    gyro: FloatArray,
    acc: FloatArray,
    k: int,
    g_n: FloatArray,
    w_ie: FloatArray,
    qc: FloatArray,
    corr_len: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Propagate nominal and covariance from sample k-1 to k; returns (x, P-, Phi P+)."""
    h = t[k] - t[k - 1]
    ba = x[10:13]
    bg = x[13:16]
    wts = midpoint_weights(t, k - 1)
    w0 = gyro[k - 1] - bg
    f0 = acc[k - 1] - ba
    wm = midpoint(gyro, k - 1, wts) - bg
    fm = midpoint(acc, k - 1, wts) - ba
    w1 = gyro[k] - bg
    f1 = acc[k] - ba
    r = quat_to_matrix(x[6:10])
    vh = math.hypot(x[3], x[4])
    phi15 = math.exp(-vh * h / corr_len)
    pn, a = _propagate_cov(p, h, skew(mat_vec(r, f0)), r, phi15)
    # process noise: qc = (acc N^2 (3), gyro N^2 (3), acc bias q (3), gyro bias q (3), sd_g^2)
    for i in range(3):
        for j in range(3):
            qv = 0.0
            qt = 0.0
            for m in range(3):
                qv += r[i, m] * qc[m] * r[j, m]
                qt += r[i, m] * qc[3 + m] * r[j, m]
            pn[3 + i, 3 + j] += qv * h
            pn[6 + i, 6 + j] += qt * h
        pn[9 + i, 9 + i] += qc[6 + i] * h
        pn[12 + i, 12 + i] += qc[9 + i] * h
    pn[15, 15] += qc[12] * (1.0 - phi15**2)
    pn = 0.5 * (pn + pn.T)
    xn = x.copy()
    pp, vv, qq = strapdown_step(
        x[0:3].copy(), x[3:6].copy(), x[6:10].copy(), w0, f0, wm, fm, w1, f1, h, g_n, w_ie
    )
    xn[0:3] = pp
    xn[3:6] = vv
    xn[6:10] = qq
    return xn, pn, a


@njit(cache=True)
def run_filter(  # type: ignore[no-untyped-def]
    t,
    gyro,
    acc,
    g_n,
    w_ie,
    lever,
    qc,
    corr_len,
    x_start,
    p_start,
    k_begin,
    k_end,
    row_begin,
    m_epoch,
    m_group,
    m_source,
    m_kind,
    m_z,
    m_r,
    m_par,
    gates,
    timeouts,
    replay,
    status,
    tel,
    last_fused,
    dist_last,
    resets_epoch,
    resets_source,
    resets_dx,
    n_resets,
    nom_out,
    pdiag_out,
    coil_out,
    dx_out,
    ckpt_every,
    ckpt_x,
    ckpt_p,
    buf_post,
    buf_prior,
    buf_phi,
):
    """Run the filter from the posterior at ``k_begin`` to ``k_end`` (inclusive), in place.

    ``replay = False``: decide (control, gate, reset), write telemetry, per-epoch outputs and
    checkpoints. ``replay = True``: repeat the decisions recorded in ``status`` and fill the
    chunk buffers (``buf_post[i]`` = P+ at ``k_begin + i``, ``buf_prior[i]`` = P- at
    ``k_begin + i`` (i >= 1), ``buf_phi[i]`` = Phi P+ from ``k_begin + i`` to the next).
    Returns the row index after the last row used.
    """
    x = x_start.copy()
    p = p_start.copy()
    n_rows = len(m_epoch)
    ri = row_begin
    dist = 0.0 if replay else dist_last[MAX_SENSORS]
    if replay:
        buf_post[0] = p
    for k in range(k_begin + 1, k_end + 1):
        xn, pn, phi_p = _predict(x, p, t, gyro, acc, k, g_n, w_ie, qc, corr_len)
        dist += math.hypot(x[3], x[4]) * (t[k] - t[k - 1])
        x = xn
        p = pn
        if replay:
            buf_prior[k - k_begin] = p
            buf_phi[k - 1 - k_begin] = phi_p
        dx = np.zeros(NX)
        while ri < n_rows and m_epoch[ri] < k:
            ri += 1
        w_b = gyro[k] - x[13:16]
        while ri < n_rows and m_epoch[ri] == k:
            g_end = ri
            while g_end < n_rows and m_epoch[g_end] == k and m_group[g_end] == m_group[ri]:
                g_end += 1
            src = m_source[ri]
            kind = m_kind[ri]
            if replay:
                decision = status[ri]
            else:
                decision = FUSED
                if kind == KIND_RANGE:
                    sensor = int(m_par[ri, 6])
                    if dist - dist_last[sensor] < m_par[ri, 7] or not range_looks_down(
                        x, m_par[ri]
                    ):
                        decision = NOT_USED
                elif kind == KIND_MAG and not magnetometer_undisturbed(x, m_par[ri]):
                    decision = NOT_USED
                if decision == FUSED:
                    worst = 0.0
                    for j in range(ri, g_end):
                        innov, hrow = _model(m_kind[j], x, m_par[j], m_z[j], w_b, lever, w_ie)
                        innov -= hrow @ dx
                        s = hrow @ p @ hrow + m_r[j]
                        ratio = innov * innov / (gates[src] ** 2 * s)
                        tel[j, 0] = innov
                        tel[j, 1] = s
                        tel[j, 2] = ratio
                        worst = max(worst, ratio)
                    if worst > 1.0:
                        decision = REJECTED
                        if t[k] - last_fused[src] > timeouts[src]:
                            decision = RESET
                for j in range(ri, g_end):
                    status[j] = decision
            if decision == RESET:
                dx_before = dx.copy()
                a, b = _reset_block(kind)
                for j in range(ri, g_end):
                    innov, hrow = _model(m_kind[j], x, m_par[j], m_z[j], w_b, lever, w_ie)
                    innov -= hrow @ dx
                    s = hrow @ p @ hrow + m_r[j]
                    hn = 0.0
                    for i in range(a, b):
                        hn += hrow[i] ** 2
                    var = (innov * innov + s) / max(hn, 1e-12)
                    for i in range(a, b):
                        p[i, :] = 0.0
                        p[:, i] = 0.0
                        p[i, i] = max(var, 1e-12)
                for j in range(ri, g_end):
                    innov, hrow = _model(m_kind[j], x, m_par[j], m_z[j], w_b, lever, w_ie)
                    _fuse(p, dx, hrow, innov - hrow @ dx, m_r[j])
                if not replay and n_resets[0] < len(resets_epoch):
                    resets_epoch[n_resets[0]] = k
                    resets_source[n_resets[0]] = src
                    resets_dx[n_resets[0]] = dx - dx_before
                    n_resets[0] += 1
            elif decision == FUSED:
                for j in range(ri, g_end):
                    innov, hrow = _model(m_kind[j], x, m_par[j], m_z[j], w_b, lever, w_ie)
                    _fuse(p, dx, hrow, innov - hrow @ dx, m_r[j])
            if decision == FUSED or decision == RESET:
                last_fused[src] = t[k]
                if kind == KIND_RANGE:
                    dist_last[int(m_par[ri, 6])] = dist
            ri = g_end
        _inject(x, dx)
        p = 0.5 * (p + p.T)
        if replay:
            buf_post[k - k_begin] = p
        else:
            nom_out[k] = x
            dx_out[k] = dx
            for i in range(NX):
                pdiag_out[k, i] = p[i, i]
            c = _coil_cov(x, p, lever)
            coil_out[k, 0] = c[0, 0]
            coil_out[k, 1] = c[1, 1]
            coil_out[k, 2] = c[2, 2]
            if k % ckpt_every == 0:
                ckpt_x[k // ckpt_every] = x
                ckpt_p[k // ckpt_every] = p
    if not replay:
        dist_last[MAX_SENSORS] = dist
    return ri


@njit(cache=True)
def smooth_chunk(  # type: ignore[no-untyped-def]
    k_begin,
    k_end,
    buf_post,
    buf_prior,
    buf_phi,
    dx_out,
    e_next,
    ps_next,
    nom,
    lever,
    e_out,
    sdiag_out,
    scoil_out,
):
    """Backward RTS sweep over epochs k_end-1 .. k_begin of one replayed chunk.

    ``e_next``, ``ps_next``: smoothed error and covariance at ``k_end`` (in); on return they
    hold those at ``k_begin``.
    """
    e = e_next.copy()
    ps = ps_next.copy()
    for k in range(k_end - 1, k_begin - 1, -1):
        i = k - k_begin
        pp = buf_post[i]
        pm = buf_prior[i + 1]
        # C = P+ Phi^T inv(P-)  <=>  P- C^T = Phi P+ (stored by the replay)
        ct = np.linalg.solve(pm, buf_phi[i])
        c = ct.T
        e = c @ (e + dx_out[k + 1])
        ps = pp + c @ (ps - pm) @ ct
        ps = 0.5 * (ps + ps.T)
        e_out[k] = e
        for j in range(NX):
            sdiag_out[k, j] = ps[j, j]
        x = nom[k].copy()
        _inject(x, e)
        cc = _coil_cov(x, ps, lever)
        scoil_out[k, 0] = cc[0, 0]
        scoil_out[k, 1] = cc[1, 1]
        scoil_out[k, 2] = cc[2, 2]
    e_next[:] = e
    ps_next[:, :] = ps
