"""Exact magnetic polarizability of a conducting, permeable sphere in a uniform AC field.

A sphere of radius ``a``, conductivity ``sigma`` and relative permeability ``mu_r`` in a uniform
field ``H0 exp(+i omega t)`` has the external field of a point dipole ``m = V chi H0`` with
``V = 4/3 pi a^3`` (Wait 1951; Ward & Hohmann 1988, section 4; Grant & West 1965). With the
internal wavenumber ``k^2 = -i omega mu0 mu_r sigma`` and ``x = k a``, matching ``B_r`` and
``H_theta`` of the interior TE dipole mode ``E_phi ~ j1(k r) sin(theta)`` to the exterior
potential gives

    chi = 3 (2 mu_r + 1 - R) / (2 (mu_r - 1 + R)),     R = x j0(x) / j1(x),

which, written with ``s(x) = (1 - x cot x) / x^2`` (so that ``R = 1 / s``), is

    chi = 3 ((2 mu_r + 1) s - 1) / (2 ((mu_r - 1) s + 1)).

Numerics
--------
The induction number is ``nu = |x| = a sqrt(omega mu0 mu_r sigma)``; under ``exp(+i omega t)`` the
principal root is ``x = nu exp(-i pi/4)``. Two branches of ``s`` are used, switching at
``nu = SWITCH_NU`` (1.5):

* ``nu < SWITCH_NU`` -- the power series ``s = sum_n 2 zeta(2n) x^(2n-2) / pi^(2n)``
  (partial fractions of ``x cot x``; radius of convergence ``pi``), 30 terms, and ``chi`` is
  evaluated with ``t = s - 1/3`` so that neither the DC limit nor the small ``O(x^2)`` departure
  from it is lost to cancellation.
* ``nu >= SWITCH_NU`` -- the closed form with the exponentially scaled cotangent
  ``cot x = i (1 + w) / (1 - w)``, ``w = exp(-2 i x)``, ``|w| = exp(-sqrt(2) nu) < 1``; nothing
  overflows and for ``nu -> inf`` it reduces to the asymptotic form ``s = (1 - i x) / x^2``.

Both branches agree to ~1e-15 at the switch; the result is stable from ``nu = 0`` up to
``nu ~ 1e150``.

Limits (tested)
---------------
* DC (``omega -> 0``): ``chi -> 3 (mu_r - 1) / (mu_r + 2)`` (:func:`sphere_dc_limit`).
* Low frequency, first order in ``omega``:
  ``chi ~ chi_dc + 9 mu_r x^2 / (10 (mu_r + 2)^2)``, ``x^2 = -i omega mu0 mu_r sigma a^2``;
  for a non-magnetic sphere ``chi ~ -i omega mu0 sigma a^2 / 10 + x^4 / 105``
  (:func:`sphere_low_frequency`).
* High frequency (perfect conductor): ``chi -> -3/2`` (:func:`sphere_hf_limit`), approached as
  ``chi ~ -3/2 + (9 mu_r / (2 nu)) exp(-i pi/4)``.
* Passivity: ``Im chi <= 0`` for all frequencies under ``exp(+i omega t)``.

References
----------
Wait, J. R. (1951). A conducting sphere in a time varying magnetic field. Geophysics 16(4),
666-672.
Ward, S. H. & Hohmann, G. W. (1988). Electromagnetic theory for geophysical applications. In
Nabighian (ed.), Electromagnetic Methods in Applied Geophysics, vol. 1, SEG.
Grant, F. S. & West, G. F. (1965). Interpretation Theory in Applied Geophysics, McGraw-Hill.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import zeta

from sweepmap.conventions import MU0

__all__ = [
    "SWITCH_NU",
    "induction_number",
    "sphere_dc_limit",
    "sphere_hf_limit",
    "sphere_low_frequency",
    "sphere_polarizability",
]

#: Induction number ``a sqrt(omega mu0 mu_r sigma)`` at which the series branch hands over to
#: the exponentially scaled closed form.
SWITCH_NU: Final = 1.5

_N_TERMS: Final = 30
# s(x) = sum_{n>=1} c_n x^(2n-2), c_n = 2 zeta(2n) / pi^(2n); c_1 = 1/3, c_2 = 1/45, ...
_S_COEFFS: Final = np.array(
    [2.0 * float(zeta(2 * n)) / math.pi ** (2 * n) for n in range(1, _N_TERMS + 1)]
)
_EXP_M_I_PI_4: Final = complex(math.sqrt(0.5), -math.sqrt(0.5))  # exp(-i pi/4)


def induction_number(
    frequency_hz: ArrayLike, radius_m: ArrayLike, sigma: ArrayLike, mu_r: ArrayLike
) -> NDArray[np.float64]:
    """Induction number ``nu = |k a| = a sqrt(omega mu0 mu_r sigma)`` (dimensionless).

    Parameters
    ----------
    frequency_hz : array_like, Hz
    radius_m : array_like, m
    sigma : array_like, S/m
    mu_r : array_like, dimensionless

    Returns
    -------
    ndarray of float, broadcast shape of the inputs.
    """
    f, a, sg, mu = _check(frequency_hz, radius_m, sigma, mu_r)
    result: NDArray[np.float64] = a * np.sqrt(2.0 * math.pi * f * MU0 * mu * sg)
    return result


def sphere_dc_limit(mu_r: ArrayLike) -> NDArray[np.float64]:
    """DC polarizability ``3 (mu_r - 1) / (mu_r + 2)`` of a permeable sphere (dimensionless).

    Parameters
    ----------
    mu_r : array_like
        Relative permeability (> 0).
    """
    mu = np.asarray(mu_r, dtype=float)
    if np.any(mu <= 0):
        raise ValueError("mu_r must be positive")
    result: NDArray[np.float64] = 3.0 * (mu - 1.0) / (mu + 2.0)
    return result


def sphere_hf_limit() -> float:
    """High-frequency (perfect-conductor) polarizability of a sphere: ``-3/2``."""
    return -1.5


def sphere_low_frequency(
    frequency_hz: ArrayLike, radius_m: ArrayLike, sigma: ArrayLike, mu_r: ArrayLike
) -> NDArray[np.complex128]:
    """Polarizability to first order in frequency, ``chi_dc + 9 mu_r x^2 / (10 (mu_r + 2)^2)``.

    With ``x^2 = -i omega mu0 mu_r sigma a^2``. For a non-magnetic sphere this is
    ``-i omega mu0 sigma a^2 / 10``; the next term is ``x^4 / 105``, so the relative error is about
    ``nu^2 / 10``. Derived from the series of ``s(x)`` (module docstring):
    ``d chi / d t = 81 mu_r / (2 (mu_r + 2)^2)`` at ``t = s - 1/3 = x^2 / 45 = 0``.

    Parameters
    ----------
    frequency_hz, radius_m, sigma, mu_r : array_like
        Hz, m, S/m, dimensionless; broadcast together.

    Returns
    -------
    ndarray of complex, broadcast shape of the inputs.
    """
    f, a, sg, mu = _check(frequency_hz, radius_m, sigma, mu_r)
    x2 = -1j * 2.0 * math.pi * f * MU0 * mu * sg * a**2
    return np.asarray(sphere_dc_limit(mu) + 9.0 * mu * x2 / (10.0 * (mu + 2.0) ** 2), complex)


def sphere_polarizability(
    frequency_hz: ArrayLike, radius_m: ArrayLike, sigma: ArrayLike, mu_r: ArrayLike
) -> NDArray[np.complex128]:
    """Exact polarizability ``chi = M / H`` of a conducting permeable sphere (Wait 1951).

    The induced dipole moment is ``m = V chi H0``, ``V = 4/3 pi a^3``, time convention
    ``exp(+i omega t)``, ``k^2 = -i omega mu0 mu_r sigma``. See the module docstring for the
    formula, the two numerical branches and the limits.

    Parameters
    ----------
    frequency_hz : array_like, Hz (>= 0)
    radius_m : array_like, m (> 0)
    sigma : array_like, S/m (>= 0)
    mu_r : array_like, relative permeability (> 0)
        All four broadcast together.

    Returns
    -------
    ndarray of complex128, broadcast shape of the inputs (0-d for scalar inputs); dimensionless,
    between ``-3/2`` and ``3 (mu_r - 1) / (mu_r + 2)`` in real part, ``Im <= 0``.

    Examples
    --------
    >>> chi = complex(sphere_polarizability(8170.0, 5e-3, 3.6e7, 1.0))  # aluminium, 10 mm ball
    >>> round(chi.real, 4), round(chi.imag, 4)
    (-1.0824, -0.3401)
    """
    f, a, sg, mu = _check(frequency_hz, radius_m, sigma, mu_r)
    nu = a * np.sqrt(2.0 * math.pi * f * MU0 * mu * sg)
    small = nu < SWITCH_NU
    num = np.empty(nu.shape, dtype=complex)
    den = np.empty(nu.shape, dtype=complex)
    mu_b = np.broadcast_to(mu, nu.shape)
    if np.any(small):
        t = _t_series(-1j * nu[small] ** 2)
        m = mu_b[small]
        num[small] = 2.0 * (m - 1.0) / 3.0 + (2.0 * m + 1.0) * t
        den[small] = (m + 2.0) / 3.0 + (m - 1.0) * t
    large = ~small
    if np.any(large):
        s = _s_closed(nu[large])
        m = mu_b[large]
        num[large] = (2.0 * m + 1.0) * s - 1.0
        den[large] = (m - 1.0) * s + 1.0
    return np.asarray(1.5 * num / den, dtype=complex)


def _t_series(x2: ArrayLike) -> NDArray[np.complex128]:
    """``t = s(x) - 1/3 = x^2/45 + 2 x^4/945 + ...`` by Horner in ``x^2`` (``|x| < pi``)."""
    x2 = np.asarray(x2, dtype=complex)
    acc = np.zeros_like(x2)
    for c in _S_COEFFS[:0:-1]:  # c_N ... c_2
        acc = acc * x2 + c
    return acc * x2


def _s_series(nu: NDArray[np.float64]) -> NDArray[np.complex128]:
    """``s(x) = (1 - x cot x) / x^2`` from the series, ``x = nu exp(-i pi/4)``."""
    return np.asarray(_S_COEFFS[0] + _t_series(-1j * nu**2), dtype=complex)


def _s_closed(nu: NDArray[np.float64]) -> NDArray[np.complex128]:
    """``s(x) = (1 - x cot x) / x^2`` with an exponentially scaled cotangent.

    ``cot x = i (1 + w) / (1 - w)``, ``w = exp(-2 i x) = exp(-sqrt(2) nu (1 + i))``, so
    ``|w| <= 1`` and nothing overflows; use for ``nu`` away from 0 (``1 - w`` cancels there).
    """
    x = nu * _EXP_M_I_PI_4
    w = np.exp(-2j * x)
    cot = 1j * (1.0 + w) / (1.0 - w)
    result: NDArray[np.complex128] = (1.0 - x * cot) / (-1j * nu**2)
    return result


def _check(
    frequency_hz: ArrayLike, radius_m: ArrayLike, sigma: ArrayLike, mu_r: ArrayLike
) -> tuple[NDArray[np.float64], ...]:
    f = np.asarray(frequency_hz, dtype=float)
    a = np.asarray(radius_m, dtype=float)
    sg = np.asarray(sigma, dtype=float)
    mu = np.asarray(mu_r, dtype=float)
    if np.any(f < 0):
        raise ValueError("frequency_hz must be >= 0")
    if np.any(a <= 0):
        raise ValueError("radius_m must be > 0")
    if np.any(sg < 0):
        raise ValueError("sigma must be >= 0")
    if np.any(mu <= 0):
        raise ValueError("mu_r must be > 0")
    return f, a, sg, mu
