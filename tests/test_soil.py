"""Magnetic soil: viscous susceptibility, image-method half-space, response table, soil signal."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sweepmap.physics import head as hd
from sweepmap.physics import soil as sl
from sweepmap.types import HeadConfig


@pytest.fixture(scope="module")
def head() -> hd.DoubleDHead:
    return hd.build_head(HeadConfig())


@pytest.fixture(scope="module")
def table(head: hd.DoubleDHead) -> sl.SoilResponseTable:
    return sl.SoilResponseTable.build(head)


# --- susceptibility --------------------------------------------------------------------------


def test_susceptibility_limits_and_passivity() -> None:
    chi_dc, dchi = 1e-3, 4e-4
    assert sl.soil_susceptibility(1e-9, chi_dc, dchi) == pytest.approx(chi_dc, rel=1e-6)
    assert sl.soil_susceptibility(1e15, chi_dc, dchi) == pytest.approx(chi_dc - dchi, rel=1e-5)
    f = np.geomspace(1e-6, 1e12, 200)
    chi = sl.soil_susceptibility(f, chi_dc, dchi)
    assert chi.shape == f.shape
    assert np.all(chi.imag <= 0.0)
    assert np.all(np.diff(chi.real) <= 0.0)  # in-phase part falls with frequency
    with pytest.raises(ValueError):
        sl.soil_susceptibility(1e3, chi_dc, dchi, tau_min=1.0, tau_max=0.1)


def test_susceptibility_per_decade_and_quadrature() -> None:
    chi_dc, dchi, t1, t2 = 1e-3, 4e-4, 1e-8, 1e3
    big_l = math.log(t2 / t1)
    c1, c10 = sl.soil_susceptibility(np.array([1e3, 1e4]), chi_dc, dchi, t1, t2)
    assert (c1.real - c10.real) == pytest.approx(dchi * math.log(10.0) / big_l, rel=1e-4)
    for c in (c1, c10):
        assert -c.imag / c.real == pytest.approx((math.pi / 2) / big_l * dchi / c.real, rel=1e-3)
        assert c.imag == pytest.approx(-(math.pi / 2) * dchi / big_l, rel=1e-3)
    chi_fd = (c1.real - c10.real) / c1.real
    print(f"\nsoil chi(1 kHz) = {c1:.4e}, chi(10 kHz) = {c10:.4e}, chi_fd = {100 * chi_fd:.2f} %")


# --- half-space ------------------------------------------------------------------------------


@pytest.mark.parametrize("height", [0.05, 0.1])
def test_image_matches_born_volume_integral(head: hd.DoubleDHead, height: float) -> None:
    eps = 1e-8
    image = sl.halfspace_emf(head, height, 0.0, 0.0, eps) / eps
    born = sl.born_halfspace_emf(head, height, 1.0, n_nodes=32)
    assert image == pytest.approx(born, rel=2e-4)
    # the exact image factor: second order in chi is -chi/2 relative
    chi = 1e-2
    ratio = sl.halfspace_emf(head, height, 0.0, 0.0, chi) / (chi * image)
    assert ratio == pytest.approx(1.0 / (1.0 + chi / 2.0), rel=1e-7)


def test_image_of_coil_on_the_ground_is_the_null(head: hd.DoubleDHead) -> None:
    """At height 0 the mirrored TX is the TX itself: M_img is the head's own (null) M."""
    m0 = sl.image_mutual_inductance(head, 0.0, segment_m=hd.NEUMANN_SEGMENT_M)
    peak = np.max(np.abs(sl.image_mutual_inductance(head, np.geomspace(0.02, 0.4, 20))))
    assert abs(m0) < 1e-4 * peak


def test_halfspace_symmetry_and_segments(head: hd.DoubleDHead) -> None:
    a = np.radians([5.0, 15.0, 25.0])
    for h in (0.06, 0.15):
        p_plus = sl.image_mutual_inductance(head, h, a, 0.0)
        np.testing.assert_allclose(sl.image_mutual_inductance(head, h, -a, 0.0), p_plus, rtol=1e-9)
        r_plus = sl.image_mutual_inductance(head, h, 0.0, a)
        np.testing.assert_allclose(sl.image_mutual_inductance(head, h, 0.0, -a), r_plus, rtol=1e-9)
        assert not np.allclose(p_plus, r_plus, rtol=1e-3)  # pitch and roll differ
    fine = sl.image_mutual_inductance(head, [0.03, 0.1], 0.1, -0.05, segment_m=1e-3)
    coarse = sl.image_mutual_inductance(head, [0.03, 0.1], 0.1, -0.05)
    np.testing.assert_allclose(coarse, fine, rtol=1e-3)


def test_response_versus_height(head: hd.DoubleDHead) -> None:
    hs = np.geomspace(0.02, 0.4, 40)
    m = sl.image_mutual_inductance(head, hs)
    slope = np.gradient(np.log(np.abs(m)), np.log(hs))
    peak = hs[np.argmax(m)]
    at = {h: float(np.interp(math.log(h), np.log(hs), slope)) for h in (0.1, 0.2, 0.3, 0.4)}
    print(f"\nsoil response peaks at height {1e3 * peak:.0f} mm; d ln|EMF| / d ln h: "
          + ", ".join(f"{s:.2f} at {1e3 * h:.0f} mm" for h, s in at.items()))
    assert np.all(m > 0)  # permeable soil reads like a permeable object
    assert 0.03 < peak < 0.08
    assert np.all(np.diff(m[hs > 0.08]) < 0)  # falls with height above the peak
    assert -3.0 < at[0.4] < -2.4  # approaching the far-field h^-3 of the Born integral
    assert -1.6 < at[0.1] < -0.4


# --- table -----------------------------------------------------------------------------------


def test_table_interpolation_error(head: hd.DoubleDHead, table: sl.SoilResponseTable) -> None:
    rng = np.random.default_rng(0)
    n = 300
    h = np.exp(rng.uniform(math.log(0.02), math.log(0.4), n))
    p = rng.uniform(-0.52, 0.52, n)
    r = rng.uniform(-0.52, 0.52, n)
    keep = h > 0.14 * np.sin(np.maximum(np.abs(p), np.abs(r))) + 0.02  # coil >= 20 mm up
    h, p, r = h[keep], p[keep], r[keep]
    exact = sl.image_mutual_inductance(head, h, p, r)
    approx = table.image_inductance(h, p, r)
    scale = np.maximum(np.abs(exact), 0.05 * np.abs(table.m_img).max())
    err = np.abs(approx - exact) / scale
    print(f"\nsoil table: {keep.sum()} poses, max error {100 * err.max():.2f} %, "
          f"median {100 * np.median(err):.3f} %")
    assert err.max() < 0.01
    # at the nodes the table is exact; beyond the top it keeps falling
    np.testing.assert_allclose(
        table.image_inductance(table.heights[5], table.pitches[2], table.rolls[9]),
        table.m_img[5, 2, 9], rtol=1e-12,
    )
    top = table.heights[-1]
    beyond = table.image_inductance(np.array([top, 1.2 * top, 2 * top]), 0.0, 0.0)
    assert beyond[0] > beyond[1] > beyond[2] > 0
    assert beyond[1] == pytest.approx(
        float(sl.image_mutual_inductance(head, 1.2 * top)), rel=0.02
    )
    # unit-chi response and emf agree with halfspace_emf
    chi = 2e-3 - 1e-4j
    np.testing.assert_allclose(
        table.emf(chi, 0.1, 0.1, -0.05), sl.halfspace_emf(head, 0.1, 0.1, -0.05, chi), rtol=1e-2
    )


def test_soil_signal_is_vectorised(table: sl.SoilResponseTable) -> None:
    rng = np.random.default_rng(1)
    n = 100_000
    args = (
        rng.uniform(0, 10, n), rng.uniform(0, 10, n), rng.uniform(0.03, 0.3, n),
        rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n),
    )
    model = sl.SoilModel()
    out = sl.soil_signal(table, model, *args)
    assert out.shape == (n,) and np.all(np.isfinite(out))
    # vectorised: the same as pose by pose
    one = [complex(sl.soil_signal(table, model, *(a[k : k + 1] for a in args))[0])
           for k in range(5)]
    np.testing.assert_allclose(out[:5], one, rtol=1e-12)


def test_soil_signal_phase_is_chi_phase(table: sl.SoilResponseTable) -> None:
    model = sl.SoilModel()
    chi = model.susceptibility(table.frequency_hz)
    e = np.linspace(0.0, 3.0, 50)
    out = sl.soil_signal(table, model, e, 0.5 * e, 0.1, 0.05, -0.05)
    np.testing.assert_allclose(np.angle(out), np.angle(chi), atol=1e-4)
    print(f"\nsoil: chi = {chi:.4e}, phase {math.degrees(np.angle(chi)):.3f} deg; "
          f"output at 100 mm {np.abs(out).mean():.3e} V (gain {table.head.config.gain:g})")
    # the detector phase setting rotates it
    cfg = dataclasses.replace(table.head.config, phase=0.3)
    turned = dataclasses.replace(table, head=dataclasses.replace(table.head, config=cfg))
    out2 = sl.soil_signal(turned, model, e, 0.5 * e, 0.1, 0.05, -0.05)
    np.testing.assert_allclose(out2, out * np.exp(0.3j), rtol=1e-12)


def test_soil_signal_local_halfspace(table: sl.SoilResponseTable) -> None:
    flat = sl.SoilModel(heterogeneity_sd=0.0, roughness_sd_m=0.0)
    chi = flat.susceptibility(table.frequency_hz)
    out = sl.soil_signal(table, flat, [0.0, 5.0], [0.0, 1.0], 0.12, 0.0, 0.0)
    expect = hd.detector_output(table.head, table.emf(chi, 0.12, 0.0, 0.0))
    np.testing.assert_allclose(out, expect, rtol=1e-12)
    rough = sl.SoilModel(seed=4)
    e, n = np.array([0.3, 2.0]), np.array([1.0, -0.5])
    local_chi = chi * (1.0 + rough.heterogeneity(e, n))
    local_h = 0.12 - rough.surface(e, n)
    expect = hd.detector_output(table.head, table.emf(local_chi, local_h, 0.0, 0.0))
    np.testing.assert_allclose(sl.soil_signal(table, rough, e, n, 0.12, 0.0, 0.0), expect)


def test_random_fields() -> None:
    model = sl.SoilModel(seed=7)
    rng = np.random.default_rng(0)
    e, n = rng.uniform(-50, 50, 20000), rng.uniform(-50, 50, 20000)
    het = model.heterogeneity(e, n)
    surf = model.surface(e, n)
    assert np.std(het) == pytest.approx(model.heterogeneity_sd, rel=0.25)
    assert np.std(surf) == pytest.approx(model.roughness_sd_m, rel=0.25)
    assert abs(np.corrcoef(het, surf)[0, 1]) < 0.1  # independent streams
    np.testing.assert_array_equal(model.heterogeneity(e, n), het)  # deterministic
    assert not np.allclose(sl.SoilModel(seed=8).heterogeneity(e, n), het)
    # smooth: correlation ~ exp(-d^2 / (2 L^2)) at d << L is close to 1
    d = 0.05
    near = model.heterogeneity(e + d, n)
    assert np.corrcoef(het, near)[0, 1] > 0.97
    lag = model.heterogeneity(e + model.correlation_length_m, n)
    assert np.corrcoef(het, lag)[0, 1] == pytest.approx(math.exp(-0.5), abs=0.1)
    far = model.heterogeneity(e + 5 * model.correlation_length_m, n)
    assert abs(np.corrcoef(het, far)[0, 1]) < 0.15
    assert np.all(sl.random_field(e, n, 0.0, 1.0, 0, 0) == 0.0)
