"""Re-alignment after a long IMU gap: the tilt from the specific force between two sweep turns,
the heading from the magnetometer over the same half sweep.

Why. Across an IMU gap the filter bridges the attitude with ``gap_rate_sd`` (1 rad/s); after
a gap of 1 s the attitude sd is near 1 rad, far outside the linear regime of the error
state, and the gravity that a wrong tilt leaks into the horizontal channels (g sin(phi))
makes the trajectory diverge before any aiding can pull it back (measured: a hung
gyroscope of 1 s, 1.3 km of error). The tilt is observable directly, though, and exactly:

What is observable. Between two sweep reversals ``t1 < t2`` (:mod:`.turns`) the velocity
along the sweep is zero at both ends, so the specific force integrates to gravity::

    int_t1^t2 R(t) f(t) dt = v(t2) - v(t1) - g_n (t2 - t1)  ~  -g_n (t2 - t1)

With the gyro integrated over the window (valid after the gap), ``F = int R_1^T R(t) f dt``
in the body axes at ``t1`` points up, whatever the head did in between: the sweep's own
acceleration cancels. What is left is the velocity change across the sweep (the lane
advance, the operator's drift: about 0.1 m/s over a half period of 0.7 s, 1 degree) and the
turn timing (3 ms times 3-4 m/s^2). The up direction is carried back to the first sample
after the gap with the gyro again; the measurement is the rotation ``theta`` (site axes,
horizontal) that takes the estimated ``R u_b`` onto the vertical: ``phi = theta`` in the
error state (``R = (I + [phi]x) R_hat``), two rows of unit Jacobian on ``phi_e``, ``phi_n``.
The innovation is that exact rotation, not its small-angle form, so one update with a
near-unit gain re-levels the head however far the bridge went.

The heading. The bridge leaves the yaw as uncertain, and the compass cannot take it back on
its own: its control tests the field's dip with the filter's tilt, which is wrong until the
re-levelling. So when the magnetometer reads, undisturbed (``| |m| - |B| | <
mag_field_tolerance |B|``), over the same window, its mean field is carried to the same
sample, and the measured up direction and field give the whole attitude by TRIAD (Black
1964: the triads ``(u, u x m, u x (u x m))`` in body and site axes); the measurement is then
the rotation vector of ``R_triad R_hat^T`` (three rows, unit Jacobian on ``phi``), its yaw
sigma the compass's plus the tilt's leak through the steep field (``tan(inclination)``).

Control. One group per IMU step longer than ``realign_gap_s``, at the first sample after
it, when two turns follow within ``realign_search_s`` with no other gap before the second.
Non-causal (it uses the next half sweep), so the live filter has no such rows.

The same TRIAD gives the initial heading when the compass did not read during the static
start (:func:`deferred_heading`): the first undisturbed half sweep, carried back to the
start with the gyro, instead of a heading unknown to +-pi that the error-state filter
cannot recover from (it converges to a wrong one).

Row parameters: ``par[0:4]`` the measured attitude ``quat_nb`` at the row's epoch (TRIAD;
tilt only: the minimal rotation taking the measured up onto the vertical, yaw unmeasured),
``par[4]`` the component (0 east, 1 north, 2 up), ``par[5]`` 1 when the yaw is measured.

Hand-written: the identity is the in-motion levelling of strapdown alignment (Groves 2013
section 14.3.2), specialised to the sweep's zero-velocity turns.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

from sweepmap import rotations
from sweepmap.calibration.alignment import level
from sweepmap.navigation.aiding.rows import KIND_TILT, Rows, empty_rows, make_rows
from sweepmap.navigation.config import GAP_TILT, NavigationConfig
from sweepmap.navigation.strapdown import quat_to_matrix
from sweepmap.types import FloatArray


def _relative_rotations(gyro_b: FloatArray, time: FloatArray, a: int, b: int) -> FloatArray:
    """(b - a + 1, 3, 3) ``R_a^T R_k`` for k in [a, b]: the body axes at k in those at a,
    from the gyro (rectangular rule, the rate of the interval's start)."""
    steps = rotations.as_matrix(
        rotations.from_rotvec(gyro_b[a:b] * np.diff(time[a : b + 1])[:, None])
    ).reshape(-1, 3, 3)
    out = np.empty((b - a + 1, 3, 3))
    out[0] = np.eye(3)
    for k in range(b - a):
        out[k + 1] = out[k] @ steps[k]
    return out


def _integrated_up(
    time: FloatArray, acc_b: FloatArray, rel: FloatArray, k0: int, k1: int, k2: int
) -> FloatArray:
    """(3,) unit up direction in the body axes at sample ``k0`` from the specific force
    integrated between the turns at samples ``k1 <= k2``; ``rel`` from
    :func:`_relative_rotations` over ``[k0, k2]``."""
    h = np.diff(time[k1 : k2 + 1])
    f = np.einsum("kij,kj->ki", rel[k1 - k0 : k2 - k0], acc_b[k1:k2])
    total = (f * h[:, None]).sum(axis=0)
    return np.asarray(total / np.linalg.norm(total), float)


def up_between_turns(
    time: FloatArray, gyro_b: FloatArray, acc_b: FloatArray, k0: int, k1: int, k2: int
) -> FloatArray:
    """(3,) unit up direction in the body axes at sample ``k0`` from the specific force
    integrated between the turns at samples ``k1 <= k2`` (module docstring); ``k0 <= k1``."""
    return _integrated_up(time, acc_b, _relative_rotations(gyro_b, time, k0, k2), k0, k1, k2)


def triad(u_b: FloatArray, m_b: FloatArray, field_n: FloatArray) -> FloatArray:
    """(3, 3) ``R_nb`` from the up direction and the magnetic field in body axes, and the
    field in site axes (TRIAD, the up direction exact)."""

    def frame(a: FloatArray, b: FloatArray) -> FloatArray:
        t1 = a / np.linalg.norm(a)
        t2 = np.cross(t1, b)
        t2 = t2 / np.linalg.norm(t2)
        return np.column_stack([t1, t2, np.cross(t1, t2)])

    return frame(np.array([0.0, 0.0, 1.0]), field_n) @ frame(u_b, m_b).T


def _level_rotation(u_b: FloatArray) -> FloatArray:
    """(3, 3) the rotation with the least yaw (none) taking ``u_b`` onto the vertical."""
    pitch, roll = level(u_b)
    return rotations.as_matrix(rotations.from_euler(0.0, float(pitch), float(roll)))


def tilt_control(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    turns: FloatArray,
    config: NavigationConfig,
    mag_b: FloatArray | None = None,
    field_n: FloatArray | None = None,
) -> Rows:
    """Rows re-aligning the head after each IMU gap longer than ``realign_gap_s``."""
    if len(time) < 3 or len(turns) < 2:
        return empty_rows()
    steps = np.diff(time)
    gaps = np.flatnonzero(steps > config.realign_gap_s) + 1  # first sample after each gap
    ref = float(np.linalg.norm(field_n)) if field_n is not None else math.nan
    yaw_sd = math.nan
    if field_n is not None:
        inclination = math.atan2(-field_n[2], math.hypot(field_n[0], field_n[1]))
        yaw_sd = math.hypot(config.mag_heading_sd, config.realign_tilt_sd * math.tan(inclination))
    epochs, pars, var, groups = [], [], [], []
    for g, k0 in enumerate(gaps):
        t0 = time[k0]
        nxt = time[gaps[g + 1] - 1] if g + 1 < len(gaps) else math.inf
        after = turns[(turns > t0) & (turns < min(nxt, t0 + config.realign_search_s))]
        if len(after) < 2:
            continue
        k1, k2 = (int(i) for i in np.searchsorted(time, after[:2]))
        if k2 - k1 < 3:
            continue
        rel = _relative_rotations(gyro_b, time, int(k0), k2)
        up_b = _integrated_up(time, acc_b, rel, int(k0), k1, k2)
        r_meas = _level_rotation(up_b)
        full = False
        if mag_b is not None and field_n is not None:
            m = np.asarray(mag_b[k1:k2], float)
            # every sample of the window read, and none bent by steel (the field's magnitude)
            if np.isfinite(m).all() and bool(
                np.all(np.abs(np.linalg.norm(m, axis=1) - ref) < config.mag_field_tolerance * ref)
            ):
                m0 = np.einsum("kij,kj->i", rel[k1 - k0 : k2 - k0], m) / (k2 - k1)
                r_meas, full = triad(up_b, m0, field_n), True
        q = rotations.from_matrix(r_meas)
        for c in range(3 if full else 2):
            epochs.append(int(k0))
            groups.append(g)
            pars.append([*q, float(c), 1.0 if full else 0.0, 0.0, 0.0])
            var.append(config.realign_tilt_sd**2 if c < 2 else yaw_sd**2)
    n = len(epochs)
    if n == 0:
        return empty_rows()
    ep = np.asarray(epochs, dtype=np.int64)
    return make_rows(
        ep,
        np.asarray(groups, dtype=np.int64),
        GAP_TILT,
        KIND_TILT,
        np.zeros(n),
        np.asarray(var, float),
        np.asarray(pars, float),
        time[ep],
    )


def deferred_heading(
    time: FloatArray,
    gyro_b: FloatArray,
    acc_b: FloatArray,
    mag_b: FloatArray,
    field_n: FloatArray,
    turns: FloatArray,
    k_start: int,
    config: NavigationConfig,
    drift_rate: float,
) -> tuple[float, float] | None:
    """(yaw [rad], its sd [rad]) at sample ``k_start`` from the first half sweep after it
    over which the magnetometer reads undisturbed, or None when there is none.

    For a compass that did not read at the static start (a dropout, a late sensor): the
    attitude at the first turn pair with every magnetometer sample finite and of the
    reference magnitude (``mag_field_tolerance``) is that of TRIAD (:func:`triad`: the up
    direction from the specific force between the turns, the mean field), carried back to
    ``k_start`` with the gyro (``gyro_b`` bias-corrected by the caller). The sd is the
    compass's and the tilt's leak (as the re-alignment rows') and the gyro's drift over the
    interval, ``drift_rate`` [rad/s] times its length.
    """
    ref = float(np.linalg.norm(field_n))
    inclination = math.atan2(-field_n[2], math.hypot(field_n[0], field_n[1]))
    sd0 = math.hypot(config.mag_heading_sd, config.realign_tilt_sd * math.tan(inclination))
    for t1, t2 in itertools.pairwise(turns):
        if t1 <= time[k_start] or t2 - t1 > config.realign_search_s:
            continue
        k1, k2 = (int(i) for i in np.searchsorted(time, (t1, t2)))
        if k2 - k1 < 3:
            continue
        m = np.asarray(mag_b[k1:k2], float)
        if not np.isfinite(m).all() or not bool(
            np.all(np.abs(np.linalg.norm(m, axis=1) - ref) < config.mag_field_tolerance * ref)
        ):
            continue
        rel = _relative_rotations(gyro_b, time, k_start, k2)
        up_b = _integrated_up(time, acc_b, rel, k_start, k1, k2)
        m0 = np.einsum("kij,kj->i", rel[k1 - k_start : k2 - k_start], m) / (k2 - k1)
        yaw, _, _ = rotations.to_euler(rotations.from_matrix(triad(up_b, m0, field_n)))
        return float(yaw), math.hypot(sd0, drift_rate * float(time[k1] - time[k_start]))
    return None


@njit(cache=True)
def tilt_model(x, r, par, h):  # type: ignore[no-untyped-def]
    """Innovation [rad]: component ``par[4]`` of the rotation vector of ``R_meas R_hat^T``
    (tilt only: of the rotation taking the measured up, ``R_hat`` applied, onto the
    vertical); unit Jacobian on that attitude-error component (numba)."""
    c = int(par[4])
    h[6 + c] = 1.0
    rm = quat_to_matrix(par[0:4])
    if par[5] == 0.0:
        # the measured up direction in body axes is the third row of R_meas
        y0 = r[0, 0] * rm[2, 0] + r[0, 1] * rm[2, 1] + r[0, 2] * rm[2, 2]
        y1 = r[1, 0] * rm[2, 0] + r[1, 1] * rm[2, 1] + r[1, 2] * rm[2, 2]
        y2 = r[2, 0] * rm[2, 0] + r[2, 1] * rm[2, 1] + r[2, 2] * rm[2, 2]
        s = math.hypot(y0, y1)
        scale = math.atan2(s, y2) / s if s > 1e-12 else 1.0
        # the axis y x e_z = (y1, -y0, 0) / s
        return y1 * scale if c == 0 else -y0 * scale
    # E = R_meas R_hat^T, its rotation vector
    e = rm @ r.T
    cos_a = min(1.0, max(-1.0, 0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0)))
    angle = math.acos(cos_a)
    sin_a = math.sin(angle)
    scale = 0.5 * angle / sin_a if sin_a > 1e-9 else 0.5
    if c == 0:
        return (e[2, 1] - e[1, 2]) * scale
    if c == 1:
        return (e[0, 2] - e[2, 0]) * scale
    return (e[1, 0] - e[0, 1]) * scale
