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
    KIND_TILT,
    KIND_TURN,
    KIND_VELOCITY,
)
from sweepmap.navigation.aiding.static import rate_model
from sweepmap.navigation.aiding.tilt import tilt_model
from sweepmap.navigation.aiding.turns import turn_model
from sweepmap.navigation.aiding.velocity import velocity_model
from sweepmap.navigation.strapdown import midpoint_weights_into, strapdown_step_inplace
from sweepmap.types import FloatArray

NX = 16
# row status codes
NOT_USED, REJECTED, FUSED, RESET = -1, 0, 1, 2
MAX_RESETS = 10000
# No fastmath anywhere in sweepmap's kernels: with it, a kernel compiled in the running
# process and the same kernel loaded from numba's cache can differ in the last bits (LLVM
# reassociates differently), so a run's outputs would depend on the cache
# (docs/golden.md). Exact IEEE arithmetic keeps every run reproducible.


@njit(cache=True)
def _rotation(q: FloatArray, r: FloatArray) -> None:
    """``r`` (3, 3) <- rotation matrix of the unit quaternion q (in place)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def _model(  # type: ignore[no-untyped-def]
    kind, x, r, par, z, w_b, lever, w_ie, h, p
):
    """Innovation of a row; its Jacobian into ``h`` (zeroed here). ``p``: the covariance,
    read by the range model (its tilt columns depend on the current tilt sd)."""
    for i in range(NX):
        h[i] = 0.0
    if kind == KIND_POSITION:
        return position_model(x, r, par, z, w_b, lever, h)
    if kind == KIND_VELOCITY:
        return velocity_model(x, r, par, z, w_b, lever, h)
    if kind == KIND_TURN:
        return turn_model(x, r, par, z, w_b, lever, h)
    if kind == KIND_RATE:
        return rate_model(x, r, par, z, w_ie, h)
    if kind == KIND_RANGE:
        return range_model(x, r, par, z, lever, h, p)
    if kind == KIND_TILT:
        return tilt_model(x, r, par, h)
    return magnetometer_model(x, r, par, h)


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
    if kind == KIND_TILT:
        return 6, 8
    return 8, 9


@njit(cache=True)
def _innovation_variance(  # type: ignore[no-untyped-def]
    p, h, dx, innov, r, ph
):
    """``(innov - h dx, h P h + r)``; ``ph`` <- P h (work buffer)."""
    hd = 0.0
    for i in range(NX):
        hd += h[i] * dx[i]
    s = r
    for i in range(NX):
        acc = 0.0
        for j in range(NX):
            acc += p[i, j] * h[j]
        ph[i] = acc
        s += h[i] * acc
    return innov - hd, s


@njit(cache=True)
def _fuse(p, dx, h, ph, innov, s, r):  # type: ignore[no-untyped-def]
    """Scalar Kalman update in place, the covariance in Joseph form.

    Parameters
    ----------
    p : (16, 16) float
        Error-state covariance P, symmetric; overwritten with P+ (exactly symmetric: only its
        upper triangle is read, both triangles are written).
    dx : (16,) float
        Accumulated error-state correction of the epoch; ``dx += k innov``.
    h : (16,) float
        The row's Jacobian.
    ph : (16,) float
        ``P h`` (from :func:`_innovation_variance`).
    innov : float
        Innovation ``z - h(x) - h dx``, in the row's unit.
    s : float
        Innovation variance ``h^T P h + r`` as :func:`_innovation_variance` computed it; it
        makes the gain ``k = ph / s``.
    r : float
        Measurement variance of the row, in the row's unit squared.

    Notes
    -----
    The Joseph form ``P+ = (I - k h^T) P (I - k h^T)^T + r k k^T`` expands, for a scalar
    measurement, to the O(n^2) update::

        P+_ij = P_ij - k_i ph_j - ph_i k_j + k_i k_j (h^T P h + r)

    with ``h^T P h`` evaluated here from ``ph``, not taken from ``s``. For the optimal gain
    it equals the short form ``P - ph ph^T / s``, but it is a congruence of P plus a
    positive semi-definite term for *any* gain, so an error in k reaches P+ only to second
    order. In the short form it enters to first order, and when a very precise measurement
    nearly cancels a variance a relative error of ``r / s`` in the gain (1e-14 for a
    measurement 1e7 times more precise than the prior in sd) already makes P+ indefinite
    (Bucy & Joseph 1968, *Filtering for Stochastic Processes with Applications to
    Guidance*; Grewal & Andrews, *Kalman Filtering: Theory and Practice*, chapter
    "Implementation Methods", the Joseph-stabilised form). Each entry is computed once for
    ``j >= i`` and mirrored, so P+ is exactly symmetric; the former loop
    (``P_ij -= (ph_i / s) ph_j`` over all i, j) left the triangles different in their last
    bits, and the epoch's later rows were fused against that until the end-of-epoch
    symmetrisation. Float64 round-off in P itself remains: an eigenvalue of P+ smaller than
    about ``n eps ||P||`` may still come out slightly negative, which only a square-root
    (Cholesky or UD) filter rules out (tests/test_navigation_numerics.py). PX4 EKF2 takes
    another route: the short form, then a floor on the variances and a symmetrisation.

    The cost is about that of the short form (136 entries of five products instead of 256 of
    one), and the result depends only on the inputs, so the smoother's replay of a chunk
    reproduces the first pass bit for bit.
    """
    g = innov / s
    for i in range(NX):
        dx[i] += ph[i] * g
    hph = 0.0
    for i in range(NX):
        hph += h[i] * ph[i]
    c = hph + r
    inv_s = 1.0 / s
    for i in range(NX):
        phi = ph[i]
        ki = phi * inv_s
        for j in range(i, NX):
            kj = ph[j] * inv_s
            v = p[i, j] - ki * ph[j] - phi * kj + ki * kj * c
            p[i, j] = v
            p[j, i] = v


@njit(cache=True)
def _inject(x: FloatArray, dx: FloatArray) -> None:
    """Nominal (+) error, in place: additive, and ``q <- exp(dtheta) q`` for the attitude."""
    for i in range(6):
        x[i] += dx[i]
    a0, a1, a2 = dx[6], dx[7], dx[8]
    ang = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if ang < 1e-12:
        e0, s = 1.0, 0.5
    else:
        e0, s = math.cos(0.5 * ang), math.sin(0.5 * ang) / ang
    e1, e2, e3 = s * a0, s * a1, s * a2
    ne = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3)
    e0, e1, e2, e3 = e0 / ne, e1 / ne, e2 / ne, e3 / ne
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    n0 = e0 * q0 - e1 * q1 - e2 * q2 - e3 * q3
    n1 = e0 * q1 + e1 * q0 + e2 * q3 - e3 * q2
    n2 = e0 * q2 - e1 * q3 + e2 * q0 + e3 * q1
    n3 = e0 * q3 + e1 * q2 - e2 * q1 + e3 * q0
    if n0 < 0:
        n0, n1, n2, n3 = -n0, -n1, -n2, -n3
    x[6], x[7], x[8], x[9] = n0, n1, n2, n3
    for i in range(9, 15):
        x[i + 1] += dx[i]
    x[16] += dx[15]


@njit(cache=True)
def coil_variance(x, p, lever, r, out, k):  # type: ignore[no-untyped-def]
    """``out[k, 0:3]`` <- diagonal of the coil-centre position covariance ``J P J^T``,
    ``J = [I, 0, [R l]x, 0...]`` (``r`` is overwritten with R of x)."""
    _rotation(x[6:10], r)
    a0 = r[0, 0] * lever[0] + r[0, 1] * lever[1] + r[0, 2] * lever[2]
    a1 = r[1, 0] * lever[0] + r[1, 1] * lever[1] + r[1, 2] * lever[2]
    a2 = r[2, 0] * lever[0] + r[2, 1] * lever[1] + r[2, 2] * lever[2]
    # rows of [a]x: (0, -a2, a1), (a2, 0, -a0), (-a1, a0, 0)
    for i in range(3):
        if i == 0:
            s0, s1, s2 = 0.0, -a2, a1
        elif i == 1:
            s0, s1, s2 = a2, 0.0, -a0
        else:
            s0, s1, s2 = -a1, a0, 0.0
        cross_t = s0 * p[6, i] + s1 * p[7, i] + s2 * p[8, i]
        quad = (
            s0 * (s0 * p[6, 6] + s1 * p[6, 7] + s2 * p[6, 8])
            + s1 * (s0 * p[7, 6] + s1 * p[7, 7] + s2 * p[7, 8])
            + s2 * (s0 * p[8, 6] + s1 * p[8, 7] + s2 * p[8, 8])
        )
        out[k, i] = p[i, i] + 2.0 * cross_t + quad


@njit(cache=True)
def _phi_rows(a, h, fs, r, phi15):  # type: ignore[no-untyped-def]
    """``a <- Phi a`` in place for ``Phi = I + F h`` (row blocks in dependency order).

    F's blocks: d(dp)/d(dv) = I, d(dv)/d(phi) = -[R f]x (``fs``), d(dv)/d(db_a) = -R,
    d(phi)/d(db_g) = -R; the ground offset decays by ``phi15``."""
    for j in range(NX):
        for i in range(3):
            a[i, j] += h * a[3 + i, j]
        for i in range(3):
            s1 = 0.0
            for m in range(3):
                s1 += fs[i, m] * a[6 + m, j] + r[i, m] * a[9 + m, j]
            a[3 + i, j] -= h * s1
        for i in range(3):
            s2 = 0.0
            for m in range(3):
                s2 += r[i, m] * a[12 + m, j]
            a[6 + i, j] -= h * s2
        a[15, j] *= phi15


@njit(cache=True)
def _phi_cols(a, h, fs, r, phi15):  # type: ignore[no-untyped-def]
    """``a <- a Phi^T`` in place (column blocks in dependency order)."""
    for i in range(NX):
        for jj in range(3):
            a[i, jj] += h * a[i, 3 + jj]
        for jj in range(3):
            s1 = 0.0
            for m in range(3):
                s1 += fs[jj, m] * a[i, 6 + m] + r[jj, m] * a[i, 9 + m]
            a[i, 3 + jj] -= h * s1
        for jj in range(3):
            s2 = 0.0
            for m in range(3):
                s2 += r[jj, m] * a[i, 12 + m]
            a[i, 6 + jj] -= h * s2
        a[i, 15] *= phi15


@njit(cache=True)
def _symmetrise(p):  # type: ignore[no-untyped-def]
    for i in range(NX):
        for j in range(i + 1, NX):
            v = 0.5 * (p[i, j] + p[j, i])
            p[i, j] = v
            p[j, i] = v


@njit(cache=True)
def _predict(  # type: ignore[no-untyped-def]
    x, p, t, gyro, acc, k, g_n, w_ie, qc, qx, corr_len, r, fs, wts, phi_p, keep_phi_p
):
    """Propagate the nominal ``x`` and the covariance ``p`` from sample k-1 to k in place.

    ``r``, ``fs`` (3, 3) and ``wts`` (4,) are work buffers; with ``keep_phi_p`` the product
    Phi P+ (the smoother's gain needs it) is left in ``phi_p``."""
    h = t[k] - t[k - 1]
    _rotation(x[6:10], r)
    # R f at the start of the interval, and its cross-product matrix
    f0 = acc[k - 1, 0] - x[10]
    f1 = acc[k - 1, 1] - x[11]
    f2 = acc[k - 1, 2] - x[12]
    a0 = r[0, 0] * f0 + r[0, 1] * f1 + r[0, 2] * f2
    a1 = r[1, 0] * f0 + r[1, 1] * f1 + r[1, 2] * f2
    a2 = r[2, 0] * f0 + r[2, 1] * f1 + r[2, 2] * f2
    fs[0, 0], fs[0, 1], fs[0, 2] = 0.0, -a2, a1
    fs[1, 0], fs[1, 1], fs[1, 2] = a2, 0.0, -a0
    fs[2, 0], fs[2, 1], fs[2, 2] = -a1, a0, 0.0
    vh = math.hypot(x[3], x[4])
    phi15 = math.exp(-vh * h / corr_len)
    if keep_phi_p:
        for i in range(NX):
            for j in range(NX):
                phi_p[i, j] = p[i, j]
        _phi_rows(phi_p, h, fs, r, phi15)
        for i in range(NX):
            for j in range(NX):
                p[i, j] = phi_p[i, j]
    else:
        _phi_rows(p, h, fs, r, phi15)
    _phi_cols(p, h, fs, r, phi15)
    # process noise: qc = (acc N^2 (3), gyro N^2 (3), acc bias q (3), gyro bias q (3), sd_g^2,
    # gap step [s], gap acceleration variance, gap rate variance, gap time scale [s])
    for i in range(3):
        for j in range(3):
            qv = 0.0
            qt = 0.0
            for m in range(3):
                qv += r[i, m] * qc[m] * r[j, m]
                qt += r[i, m] * qc[3 + m] * r[j, m]
            p[3 + i, 3 + j] += qv * h
            p[6 + i, 6 + j] += qt * h
        p[9 + i, 9 + i] += qc[6 + i] * h
        p[12 + i, 12 + i] += qc[9 + i] * h
    p[15, 15] += qc[12] * (1.0 - phi15**2)
    if qx.shape[0] > k and (qx[k, 0] + qx[k, 1] + qx[k, 2] + qx[k, 3] + qx[k, 4] + qx[k, 5]) > 0.0:
        # a reconstructed clipped sample (navigation.screen): its error, a variance of the
        # reading (body axes), moves the velocity and the attitude over this step
        for i in range(3):
            for j in range(3):
                qv = 0.0
                qt = 0.0
                for m in range(3):
                    qv += r[i, m] * qx[k, m] * r[j, m]
                    qt += r[i, m] * qx[k, 3 + m] * r[j, m]
                p[3 + i, 3 + j] += qv * h * h
                p[6 + i, 6 + j] += qt * h * h
    if h > qc[13]:
        # an IMU gap (a dropout or samples screened out): the motion inside it is partly
        # unknown. An unknown constant acceleration a ~ N(0, qa) per axis over the gap moves
        # the velocity by a h and the position by a h^2 / 2; an unknown rate ~ N(0, qw) turns
        # the attitude by w h. A gap short against the sweep's time scale qc[16] is bridged
        # well by the end points (the interpolation error grows as h^2 below it), so the
        # variances are scaled by min(1, (h / qc[16])^2)^2 (docs/reliability.md, "IMU gaps").
        short = min(1.0, (h / qc[16]) ** 2) ** 2
        qa, qw = qc[14] * short, qc[15] * short
        for i in range(3):
            p[i, i] += qa * h**4 / 4.0
            p[i, 3 + i] += qa * h**3 / 2.0
            p[3 + i, i] += qa * h**3 / 2.0
            p[3 + i, 3 + i] += qa * h**2
            p[6 + i, 6 + i] += qw * h**2
    _symmetrise(p)
    midpoint_weights_into(t, k - 1, wts)
    strapdown_step_inplace(x, gyro, acc, k, wts, h, g_n, w_ie)


@njit(cache=True)
def run_filter(  # type: ignore[no-untyped-def]
    t,
    gyro,
    acc,
    g_n,
    w_ie,
    lever,
    qc,
    qx,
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
    All work buffers are allocated once per call; the epoch loop allocates nothing.
    Returns the row index after the last row used.
    """
    x = x_start.copy()
    p = p_start.copy()
    r = np.empty((3, 3))
    fs = np.empty((3, 3))
    wts = np.empty(4)
    w_b = np.empty(3)
    hrow = np.empty(NX)
    ph = np.empty(NX)
    dx = np.empty(NX)
    dx_before = np.empty(NX)
    n_rows = len(m_epoch)
    ri = row_begin
    dist = 0.0 if replay else dist_last[MAX_SENSORS]
    if replay:
        buf_post[0, :, :] = p
    for k in range(k_begin + 1, k_end + 1):
        vh_prev = math.hypot(x[3], x[4])
        _predict(
            x, p, t, gyro, acc, k, g_n, w_ie, qc, qx, corr_len, r, fs, wts,
            buf_phi[k - 1 - k_begin] if replay else p, replay,
        )  # fmt: skip
        dist += vh_prev * (t[k] - t[k - 1])
        if replay:
            buf_prior[k - k_begin, :, :] = p
        for i in range(NX):
            dx[i] = 0.0
        while ri < n_rows and m_epoch[ri] < k:
            ri += 1
        if ri < n_rows and m_epoch[ri] == k:
            _rotation(x[6:10], r)
            for i in range(3):
                w_b[i] = gyro[k, i] - x[13 + i]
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
                        r, m_par[ri]
                    ):
                        decision = NOT_USED
                elif kind == KIND_MAG and not magnetometer_undisturbed(r, m_par[ri]):
                    decision = NOT_USED
                if decision == FUSED:
                    worst = 0.0
                    for j in range(ri, g_end):
                        innov = _model(m_kind[j], x, r, m_par[j], m_z[j], w_b, lever, w_ie, hrow, p)
                        innov, s = _innovation_variance(p, hrow, dx, innov, m_r[j], ph)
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
                dx_before[:] = dx
                a, b = _reset_block(kind)
                for j in range(ri, g_end):
                    innov = _model(m_kind[j], x, r, m_par[j], m_z[j], w_b, lever, w_ie, hrow, p)
                    innov, s = _innovation_variance(p, hrow, dx, innov, m_r[j], ph)
                    hn = 0.0
                    for i in range(a, b):
                        hn += hrow[i] ** 2
                    var = (innov * innov + s) / max(hn, 1e-12)
                    for i in range(a, b):
                        p[i, :] = 0.0
                        p[:, i] = 0.0
                        p[i, i] = max(var, 1e-12)
                    if kind == KIND_POSITION:
                        # the fixes stayed rejected because the state drifted beyond its
                        # covariance: the drift over the timeout (the least time since the
                        # last fused fix; a constant, so the smoother's replay is identical)
                        # is unexplained velocity (var / dt^2) and accelerometer bias
                        # (4 var / dt^4) error too, so those variances reopen with it
                        span = max(timeouts[src], 1.0)
                        for i in range(3, 5):
                            p[i, i] += var / span**2
                        for i in range(9, 11):
                            p[i, i] += 4.0 * var / span**4
            if decision == RESET or decision == FUSED:
                for j in range(ri, g_end):
                    innov = _model(m_kind[j], x, r, m_par[j], m_z[j], w_b, lever, w_ie, hrow, p)
                    innov, s = _innovation_variance(p, hrow, dx, innov, m_r[j], ph)
                    _fuse(p, dx, hrow, ph, innov, s, m_r[j])
                last_fused[src] = t[k]
                if kind == KIND_RANGE:
                    dist_last[int(m_par[ri, 6])] = dist
            if decision == RESET and not replay and n_resets[0] < len(resets_epoch):
                resets_epoch[n_resets[0]] = k
                resets_source[n_resets[0]] = src
                for i in range(NX):
                    resets_dx[n_resets[0], i] = dx[i] - dx_before[i]
                n_resets[0] += 1
            ri = g_end
        _inject(x, dx)
        _symmetrise(p)
        if replay:
            buf_post[k - k_begin, :, :] = p
        else:
            for i in range(17):
                nom_out[k, i] = x[i]
            for i in range(NX):
                dx_out[k, i] = dx[i]
                pdiag_out[k, i] = p[i, i]
            coil_variance(x, p, lever, r, coil_out, k)
            if k % ckpt_every == 0:
                ckpt_x[k // ckpt_every, :] = x
                ckpt_p[k // ckpt_every, :, :] = p
    if not replay:
        dist_last[MAX_SENSORS] = dist
    return ri


@njit(cache=True)
def _inverse_spd(pm, lo, li, scale, out):  # type: ignore[no-untyped-def]
    """``out <- inv(P-)`` of a symmetric positive-definite 16 x 16 matrix: Cholesky of the
    diagonally scaled ``D P- D`` (D = diag(P-)^-1/2: unit diagonal, so the states' very
    different units do not enter the conditioning), the inverse factor ``li = L^-1``, then
    ``inv = D li^T li D`` (one BLAS product into ``out``). ``lo``, ``li`` are work buffers."""
    for i in range(NX):
        scale[i] = 1.0 / math.sqrt(max(pm[i, i], 1e-300))
    for j in range(NX):
        d = pm[j, j] * scale[j] * scale[j]
        for m in range(j):
            d -= lo[j, m] * lo[j, m]
        d = math.sqrt(max(d, 1e-15))
        lo[j, j] = d
        for i in range(j + 1, NX):
            acc = pm[i, j] * scale[i] * scale[j]
            for m in range(j):
                acc -= lo[i, m] * lo[j, m]
            lo[i, j] = acc / d
    # li = L^-1 (lower), column by column
    for i in range(NX):
        for j in range(NX):
            li[i, j] = 0.0
    for j in range(NX):
        li[j, j] = 1.0 / lo[j, j]
        for i in range(j + 1, NX):
            acc = 0.0
            for m in range(j, i):
                acc -= lo[i, m] * li[m, j]
            li[i, j] = acc / lo[i, i]
    np.dot(li.T, li, out)
    for i in range(NX):
        for j in range(NX):
            out[i, j] *= scale[i] * scale[j]


@njit(cache=True)
def smooth_chunk(  # type: ignore[no-untyped-def]
    k_begin,
    k_end,
    buf_post,
    buf_prior,
    buf_phi,
    dx_out,
    e,
    ps,
    nom,
    lever,
    sdiag_out,
    scoil_out,
):
    """Backward RTS sweep over epochs k_end-1 .. k_begin of one replayed chunk, in place.

    ``e``, ``ps``: smoothed error and covariance at ``k_end`` (in); on return they hold those
    at ``k_begin``. ``nom[k]`` is overwritten with the smoothed nominal state (filtered
    nominal (+) e_k) and ``sdiag_out[k]``, ``scoil_out[k]`` with its variances. The three
    dense 16 x 16 products go to BLAS with preallocated outputs (no temporaries).
    """
    c = np.empty((NX, NX))
    lo = np.empty((NX, NX))
    li = np.empty((NX, NX))
    pinv = np.empty((NX, NX))
    w = np.empty((NX, NX))
    tmp = np.empty((NX, NX))
    scale = np.empty(NX)
    v = np.empty(NX)
    r = np.empty((3, 3))
    for k in range(k_end - 1, k_begin - 1, -1):
        i0 = k - k_begin
        pp = buf_post[i0]
        pm = buf_prior[i0 + 1]
        _inverse_spd(pm, lo, li, scale, pinv)
        # C = P+ Phi^T inv(P-) = (Phi P+)^T inv(P-)
        np.dot(buf_phi[i0].T, pinv, c)
        # e <- C (e + dx_k+1)
        for i in range(NX):
            v[i] = e[i] + dx_out[k + 1, i]
        for i in range(NX):
            acc = 0.0
            for m in range(NX):
                acc += c[i, m] * v[m]
            e[i] = acc
        # ps <- P+ + C (ps - P-) C^T
        for i in range(NX):
            for j in range(NX):
                w[i, j] = ps[i, j] - pm[i, j]
        np.dot(c, w, tmp)
        np.dot(tmp, c.T, w)
        for i in range(NX):
            for j in range(i, NX):
                val = pp[i, j] + 0.5 * (w[i, j] + w[j, i])
                ps[i, j] = val
                ps[j, i] = val
        xk = nom[k]
        _inject(xk, e)
        for j in range(NX):
            sdiag_out[k, j] = ps[j, j]
        coil_variance(xk, ps, lever, r, scoil_out, k)


@njit(cache=True)
def run_smoother(  # type: ignore[no-untyped-def]
    c_hi,
    c_lo,
    chunk,
    t,
    gyro,
    acc,
    g_n,
    w_ie,
    lever,
    qc,
    qx,
    corr_len,
    ckpt_x,
    ckpt_p,
    m_epoch,
    m_group,
    m_source,
    m_kind,
    m_z,
    m_r,
    m_par,
    gates,
    timeouts,
    status,
    dx_out,
    nom,
    e,
    ps,
    sdiag_out,
    scoil_out,
    buf_post,
    buf_prior,
    buf_phi,
):
    """Replay and sweep back the chunks ``c_hi, c_hi - 1, ..., c_lo`` (chunk c covers epochs
    ``c chunk .. min((c + 1) chunk, N - 1)``), all inside compiled code. On the first call
    (``c_hi`` the last chunk) ``ps`` is taken from the replayed P+ at the last epoch."""
    n = len(t)
    last_fused = np.zeros(len(gates))
    dist_last = np.zeros(MAX_SENSORS + 1)
    r_epoch = np.zeros(1, np.int64)
    r_dx = np.zeros((1, NX))
    n_r = np.zeros(1, np.int64)
    tel = np.zeros((1, 3))
    d_f = np.zeros((1, 17))
    d_e = np.zeros((1, NX))
    d_3 = np.zeros((1, 3))
    d_p = np.zeros((1, NX, NX))
    for c in range(c_hi, c_lo - 1, -1):
        k0 = c * chunk
        k_end = min(k0 + chunk, n - 1)
        row_begin = np.searchsorted(m_epoch, k0 + 1)
        run_filter(
            t, gyro, acc, g_n, w_ie, lever, qc, qx, corr_len, ckpt_x[c], ckpt_p[c], k0, k_end,
            row_begin, m_epoch, m_group, m_source, m_kind, m_z, m_r, m_par, gates, timeouts,
            True, status, tel, last_fused, dist_last, r_epoch, r_epoch, r_dx, n_r, d_f, d_e,
            d_3, d_e, chunk, d_f, d_p, buf_post, buf_prior, buf_phi,
        )  # fmt: skip
        if k_end == n - 1:
            ps[:, :] = buf_post[k_end - k0]
        smooth_chunk(
            k0, k_end, buf_post, buf_prior, buf_phi, dx_out, e, ps, nom, lever, sdiag_out,
            scoil_out,
        )  # fmt: skip
