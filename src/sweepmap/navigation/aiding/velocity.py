"""The coil-centre velocity model shared by the marker speed, the sweep-turn and the static
zero-velocity rows.

``v_coil = v - R (w x l)`` (l the lever arm, w the bias-corrected body rate); with
``R = (I + [phi]x) R_hat`` and ``w = w_hat - db_g``::

    d v_coil / d phi = [R_hat (w x l)]x,    d v_coil / d b_g = -R_hat [l]x

Row parameters: ``par[0:3]`` the site unit vector.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sweepmap.navigation.strapdown import cross, quat_to_matrix, skew
from sweepmap.types import FloatArray


@njit(cache=True)
def velocity_along(
    x: FloatArray, u: FloatArray, z: float, w_b: FloatArray, lever_b: FloatArray
) -> tuple[float, FloatArray]:
    """Innovation and (16,) Jacobian of ``u . v_coil`` for a site unit vector u (numba)."""
    r = quat_to_matrix(x[6:10])
    a = r @ cross(w_b, lever_b)
    pred = 0.0
    for i in range(3):
        pred += u[i] * (x[3 + i] - a[i])
    h = np.zeros(16)
    h[3:6] = u
    h[6:9] = u @ skew(a)
    h[12:15] = -(u @ r) @ skew(lever_b)
    return z - pred, h


@njit(cache=True)
def velocity_model(
    x: FloatArray, par: FloatArray, z: float, w_b: FloatArray, lever_b: FloatArray
) -> tuple[float, FloatArray]:
    """:func:`velocity_along` with u from the row parameters (numba)."""
    return velocity_along(x, par[0:3].copy(), z, w_b, lever_b)
