"""The coil-centre velocity model shared by the marker speed, the sweep-turn and the static
zero-velocity rows.

``v_coil = v - R (w x l)`` (l the lever arm, w the bias-corrected body rate); with
``R = (I + [phi]x) R_hat`` and ``w = w_hat - db_g``::

    d v_coil / d phi = [R_hat (w x l)]x,    d v_coil / d b_g = -R_hat [l]x

Row parameters: ``par[0:3]`` the site unit vector.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def velocity_along(  # type: ignore[no-untyped-def]
    x, r, u0, u1, u2, z, w_b, lever_b, h
):
    """Innovation of ``u . v_coil`` for a site unit vector u; Jacobian into the zeroed (16,)
    ``h``; ``r`` the current rotation matrix (numba, no temporaries)."""
    l0, l1, l2 = lever_b[0], lever_b[1], lever_b[2]
    c0 = w_b[1] * l2 - w_b[2] * l1
    c1 = w_b[2] * l0 - w_b[0] * l2
    c2 = w_b[0] * l1 - w_b[1] * l0
    a0 = r[0, 0] * c0 + r[0, 1] * c1 + r[0, 2] * c2
    a1 = r[1, 0] * c0 + r[1, 1] * c1 + r[1, 2] * c2
    a2 = r[2, 0] * c0 + r[2, 1] * c1 + r[2, 2] * c2
    pred = u0 * (x[3] - a0) + u1 * (x[4] - a1) + u2 * (x[5] - a2)
    h[3], h[4], h[5] = u0, u1, u2
    # u^T [a]x = u x a
    h[6] = u1 * a2 - u2 * a1
    h[7] = u2 * a0 - u0 * a2
    h[8] = u0 * a1 - u1 * a0
    # -(R^T u)^T [l]x = -(b x l)
    b0 = r[0, 0] * u0 + r[1, 0] * u1 + r[2, 0] * u2
    b1 = r[0, 1] * u0 + r[1, 1] * u1 + r[2, 1] * u2
    b2 = r[0, 2] * u0 + r[1, 2] * u1 + r[2, 2] * u2
    h[12] = -(b1 * l2 - b2 * l1)
    h[13] = -(b2 * l0 - b0 * l2)
    h[14] = -(b0 * l1 - b1 * l0)
    return z - pred


@njit(cache=True)
def velocity_model(  # type: ignore[no-untyped-def]
    x, r, par, z, w_b, lever_b, h
):
    """:func:`velocity_along` with u from the row parameters (numba)."""
    return velocity_along(x, r, par[0], par[1], par[2], z, w_b, lever_b, h)
