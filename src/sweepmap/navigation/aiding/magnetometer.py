"""Magnetometer heading, rejected near steel and recovered after.

Model. With the calibrated field ``m_b`` and the reference (IGRF at the site and date,
rotated into site axes) ``B_n``, the measured field in site axes is ``y = R m_b``; the
measurement is its horizontal direction, ``alpha = atan2(y_n, y_e)``, against that of
``B_n``. ``d alpha / d phi = (-y_n, y_e, 0) / |y_h|^2 . (-[y]x)``: mostly the yaw, plus the
tilt leak of the steep field (inclination 66 deg in Prague).

Control. Steel nearby (marker discs, targets) bends the field: a sample is used only when
``| |m| - |B| | < mag_field_tolerance |B|`` (decided here from the data) and its dip
``atan2(-y_up, |y_h|)`` is within ``mag_dip_tolerance`` of the reference's (decided in the
filter, from the current attitude). Samples are taken every ``mag_interval_s`` (the compass
error is correlated in time, so faster fusion would only feign precision).

Row parameters: ``par[0:3]`` m_b [uT], ``par[3:6]`` B_n [uT], ``par[6]`` the dip tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sweepmap.navigation.aiding.rows import KIND_MAG, Rows, empty_rows, make_rows
from sweepmap.navigation.config import MAGNETOMETER, NavigationConfig
from sweepmap.types import FloatArray


def magnetometer_control(
    time: FloatArray, mag_b: FloatArray | None, field_n: FloatArray | None, config: NavigationConfig
) -> Rows:
    """Rows of the samples whose field magnitude matches the reference."""
    if mag_b is None or field_n is None or len(time) < 2:
        return empty_rows()
    fs = 1.0 / float(np.median(np.diff(time)))
    step = max(1, round(config.mag_interval_s * fs))
    k = np.arange(step, len(time), step)
    mag = np.linalg.norm(mag_b[k], axis=1)
    ref = float(np.linalg.norm(field_n))
    k = k[np.abs(mag - ref) < config.mag_field_tolerance * ref]
    n = len(k)
    par = np.zeros((n, 7))
    par[:, 0:3] = mag_b[k]
    par[:, 3:6] = field_n
    par[:, 6] = config.mag_dip_tolerance
    return make_rows(
        k,
        np.arange(n),
        MAGNETOMETER,
        KIND_MAG,
        np.zeros(n),
        np.full(n, config.mag_heading_sd**2),
        par,
        time[k],
    )


@njit(cache=True)
def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@njit(cache=True)
def magnetometer_model(x, r, par, h):  # type: ignore[no-untyped-def]
    """Innovation [rad] of the magnetic heading; Jacobian into the zeroed ``h`` (numba)."""
    y0 = r[0, 0] * par[0] + r[0, 1] * par[1] + r[0, 2] * par[2]
    y1 = r[1, 0] * par[0] + r[1, 1] * par[1] + r[1, 2] * par[2]
    y2 = r[2, 0] * par[0] + r[2, 1] * par[1] + r[2, 2] * par[2]
    hh = y0**2 + y1**2
    innov = _wrap(math.atan2(par[4], par[3]) - math.atan2(y1, y0))
    g0 = -y1 / hh
    g1 = y0 / hh
    # -(g^T [y]x) = -(g x y), g = (g0, g1, 0)
    h[6] = -(g1 * y2)
    h[7] = g0 * y2
    h[8] = -(g0 * y1 - g1 * y0)
    return innov


@njit(cache=True)
def magnetometer_undisturbed(r, par) -> bool:  # type: ignore[no-untyped-def]
    """Control: the dip of the measured field matches the reference's (numba)."""
    y0 = r[0, 0] * par[0] + r[0, 1] * par[1] + r[0, 2] * par[2]
    y1 = r[1, 0] * par[0] + r[1, 1] * par[1] + r[1, 2] * par[2]
    y2 = r[2, 0] * par[0] + r[2, 1] * par[1] + r[2, 2] * par[2]
    dip = math.atan2(-y2, math.hypot(y0, y1))
    dip_ref = math.atan2(-par[5], math.hypot(par[3], par[4]))
    return bool(abs(dip - dip_ref) < par[6])
