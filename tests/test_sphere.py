"""Exact sphere polarizability: reference values, limits, branch continuity, passivity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import spherical_jn

from sweepmap.conventions import MU0
from sweepmap.physics.sphere import (
    SWITCH_NU,
    _s_closed,
    _s_series,
    induction_number,
    sphere_dc_limit,
    sphere_hf_limit,
    sphere_low_frequency,
    sphere_polarizability,
)

MU_RS = (0.5, 1.0, 1.01, 40.0, 150.0, 1000.0)


def freq_for_nu(nu: np.ndarray | float, mu_r: float, radius: float = 1.0, sigma: float = 1.0):
    """Frequency giving induction number ``nu`` for the given sphere."""
    return np.asarray(nu) ** 2 / (2 * math.pi * MU0 * mu_r * sigma * radius**2)


@pytest.mark.parametrize(
    ("freq", "sigma", "mu_r", "expected"),
    [
        (8170.0, 4.6e6, 150.0, 2.3177 - 0.5182j),  # chrome steel
        (500.0, 4.6e6, 150.0, 2.8233 - 0.1590j),
        (8170.0, 3.6e7, 1.0, -1.0824 - 0.3401j),  # aluminium
        (500.0, 3.6e7, 1.0, -0.1067 - 0.3175j),
    ],
)
def test_reference_values(freq: float, sigma: float, mu_r: float, expected: complex) -> None:
    chi = complex(sphere_polarizability(freq, 5e-3, sigma, mu_r))
    assert round(chi.real, 4) == pytest.approx(expected.real, abs=1e-12)
    assert round(chi.imag, 4) == pytest.approx(expected.imag, abs=1e-12)


def test_matches_spherical_bessel_form_mid_range() -> None:
    # Direct textbook form, chi = 3 (2 mu + 1 - R) / (2 (mu - 1 + R)), R = x j0 / j1, which is
    # accurate where it neither cancels (small x) nor overflows (large x).
    nu = np.logspace(-0.5, 1.5, 41)
    x = nu * np.exp(-1j * np.pi / 4)
    for mu_r in MU_RS:
        r = x * spherical_jn(0, x) / spherical_jn(1, x)
        ref = 3 * (2 * mu_r + 1 - r) / (2 * (mu_r - 1 + r))
        chi = sphere_polarizability(freq_for_nu(nu, mu_r), 1.0, 1.0, mu_r)
        np.testing.assert_allclose(chi, ref, rtol=1e-10)


def test_time_convention_root() -> None:
    # k^2 = -i omega mu0 mu_r sigma: k a = nu exp(-i pi/4); the induction number is |k a|.
    nu = induction_number(8170.0, 5e-3, 3.6e7, 1.0)
    assert nu == pytest.approx(5e-3 * math.sqrt(2 * math.pi * 8170.0 * MU0 * 3.6e7))
    assert induction_number(8170.0, 5e-3, 3.6e7, 4.0) == pytest.approx(2 * nu)


@pytest.mark.parametrize("mu_r", [1.01, 40.0, 150.0, 1000.0])
def test_dc_limit(mu_r: float) -> None:
    assert sphere_dc_limit(mu_r) == pytest.approx(3 * (mu_r - 1) / (mu_r + 2), rel=1e-15)
    chi = complex(sphere_polarizability(freq_for_nu(1e-4, mu_r), 1.0, 1.0, mu_r))
    assert abs(chi - sphere_dc_limit(mu_r)) / abs(sphere_dc_limit(mu_r)) < 1e-6
    # exactly at DC (sigma = 0 or f = 0) the series gives the limit to rounding
    assert complex(sphere_polarizability(0.0, 1.0, 1.0, mu_r)) == pytest.approx(
        sphere_dc_limit(mu_r), rel=1e-15
    )
    assert complex(sphere_polarizability(1e3, 1.0, 0.0, mu_r)) == pytest.approx(
        sphere_dc_limit(mu_r), rel=1e-15
    )


@pytest.mark.parametrize("mu_r", MU_RS)
def test_hf_limit(mu_r: float) -> None:
    assert sphere_hf_limit() == -1.5
    chi = complex(sphere_polarizability(freq_for_nu(1e10, mu_r), 1.0, 1.0, mu_r))
    assert abs(chi - sphere_hf_limit()) / 1.5 < 1e-6
    # approach at nu = 1e3: chi + 3/2 ~ (9 mu_r / (2 nu)) exp(-i pi/4), error O(mu_r / nu)
    nu = 1e3 if mu_r <= 40 else 1e6
    chi = complex(sphere_polarizability(freq_for_nu(nu, mu_r), 1.0, 1.0, mu_r))
    lead = 9 * mu_r / (2 * nu) * np.exp(-1j * np.pi / 4)
    assert abs((chi + 1.5) - lead) < 3 * mu_r / nu * abs(lead)


def test_low_frequency_term_non_magnetic() -> None:
    # mu_r = 1: chi ~ -i omega mu0 sigma a^2 / 10 (+ x^4 / 105)
    a, sigma = 5e-3, 3.6e7
    for freq in (1e-2, 1.0, 10.0):
        omega = 2 * math.pi * freq
        x2 = -1j * omega * MU0 * sigma * a**2
        nu2 = abs(x2)
        chi = complex(sphere_polarizability(freq, a, sigma, 1.0))
        lead = -1j * omega * MU0 * sigma * a**2 / 10
        assert complex(sphere_low_frequency(freq, a, sigma, 1.0)) == pytest.approx(lead)
        err1 = abs(chi - lead) / abs(lead)
        assert err1 == pytest.approx(nu2 / 10.5, rel=1e-3)  # next term x^4/105 dominates
        err2 = abs(chi - lead - x2**2 / 105) / abs(lead)
        assert err2 < 0.01 * nu2**2 + 1e-14


@pytest.mark.parametrize("mu_r", [1.01, 40.0, 150.0])
def test_low_frequency_term_magnetic(mu_r: float) -> None:
    for nu in (1e-3, 1e-2):
        f = freq_for_nu(nu, mu_r)
        chi = complex(sphere_polarizability(f, 1.0, 1.0, mu_r))
        lf = complex(sphere_low_frequency(f, 1.0, 1.0, mu_r))
        first = lf - float(sphere_dc_limit(mu_r))
        assert abs(first) == pytest.approx(9 * mu_r * nu**2 / (10 * (mu_r + 2) ** 2))
        assert first.real == 0.0 and first.imag < 0
        assert abs(chi - lf) < 0.1 * nu**2 * abs(first)  # remainder is O(nu^4)


@pytest.mark.parametrize("mu_r", MU_RS)
def test_branch_continuity(mu_r: float) -> None:
    nu = np.array([SWITCH_NU])
    s_lo, s_hi = _s_series(nu), _s_closed(nu)
    assert abs(s_lo - s_hi)[0] / abs(s_hi)[0] < 1e-13
    # through the public function, just either side of the switch
    eps = 1e-12
    f = freq_for_nu(np.array([SWITCH_NU * (1 - eps), SWITCH_NU * (1 + eps)]), mu_r)
    chi = sphere_polarizability(f, 1.0, 1.0, mu_r)
    assert abs(chi[1] - chi[0]) / abs(chi[0]) < 1e-9


@pytest.mark.parametrize("mu_r", MU_RS)
def test_passive_and_bounded(mu_r: float) -> None:
    nu = np.logspace(-4, 3, 2001)
    chi = sphere_polarizability(freq_for_nu(nu, mu_r), 1.0, 1.0, mu_r)
    assert np.all(np.isfinite(chi))
    assert np.all(chi.imag <= 0)
    assert np.all(chi.imag[1:] < 0)
    lo, hi = sorted((sphere_hf_limit(), float(sphere_dc_limit(mu_r))))
    assert np.all(chi.real >= lo - 1e-12)
    assert np.all(chi.real <= hi + 1e-12)


def test_aluminium_monotone_approach_to_hf_limit() -> None:
    f = np.logspace(-1, 9, 3001)
    chi = sphere_polarizability(f, 5e-3, 3.6e7, 1.0)
    assert np.all(np.diff(chi.real) < 0)
    dist = np.abs(chi - sphere_hf_limit())
    assert np.all(np.diff(dist) < 0)
    assert dist[-1] < 1e-2 and dist[0] == pytest.approx(1.5, abs=1e-6)


def test_broadcasting_and_dtype() -> None:
    f = np.array([500.0, 8170.0])
    a = np.array([[2e-3], [5e-3], [1e-2]])
    chi = sphere_polarizability(f, a, 3.6e7, 1.0)
    assert chi.shape == (3, 2) and chi.dtype == np.complex128
    assert chi[1, 1] == sphere_polarizability(8170.0, 5e-3, 3.6e7, 1.0)
    # larger or more conductive ball at the same frequency is closer to the HF limit
    assert np.all(np.diff(chi.real, axis=0) < 0)


@pytest.mark.parametrize(
    "args",
    [(-1.0, 5e-3, 1e6, 1.0), (1e3, 0.0, 1e6, 1.0), (1e3, 5e-3, -1.0, 1.0), (1e3, 5e-3, 1e6, 0.0)],
)
def test_bad_input(args: tuple[float, float, float, float]) -> None:
    with pytest.raises(ValueError):
        sphere_polarizability(*args)
