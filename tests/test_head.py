"""The double-D search head: geometry, null, Biot-Savart fields, response sign (thesis 4.1)."""

from __future__ import annotations

import dataclasses
import math

import magpylib as magpy
import numpy as np
import pytest
from scipy.special import ellipe, ellipk

from sweepmap.conventions import MU0
from sweepmap.physics import head as hd
from sweepmap.physics.sphere import sphere_polarizability
from sweepmap.types import HeadConfig


@pytest.fixture(scope="module")
def head() -> hd.DoubleDHead:
    return hd.build_head(HeadConfig())


def _circle(radius: float, z: float = 0.0, n: int = 720) -> np.ndarray:
    phi = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full(n + 1, z)], axis=1)


def _sphere_tensor(diameter: float, sigma: float, mu_r: float, f: float) -> np.ndarray:
    chi = complex(sphere_polarizability(f, diameter / 2.0, sigma, mu_r))
    return chi * math.pi / 6.0 * diameter**3 * np.eye(3)


# --- geometry --------------------------------------------------------------------------------


def test_geometry_of_default_head(head: hd.DoubleDHead) -> None:
    r = head.config.diameter_m / 2.0
    ov = head.overlap_m
    for v, sign in ((head.tx_vertices_b, 1.0), (head.rx_vertices_b, -1.0)):
        assert v.ndim == 2 and v.shape[1] == 3
        np.testing.assert_allclose(v[0], v[-1])  # closed
        np.testing.assert_allclose(v[:, 2], 0.0)  # coil plane
        assert hd._signed_area_z(v) > 0  # counter-clockwise seen from +z
        # chord shifted past the centre line by ov/2, arc bulging to the D's side
        assert np.min(sign * v[:, 1]) == pytest.approx(-ov / 2.0, abs=1e-12)
        assert np.max(sign * v[:, 1]) == pytest.approx(r - ov / 2.0, rel=1e-9)
        assert np.ptp(v[:, 0]) == pytest.approx(2 * r, rel=1e-12)  # chord along x
        # polygon area of the D within 0.1 % of the half disc
        assert hd._signed_area_z(v) == pytest.approx(math.pi * r * r / 2.0, rel=1e-3)
    # the overlap strip is centred on the chord axis: the head is mirror-symmetric
    tx, rx = head.tx_vertices_b, head.rx_vertices_b
    mirrored = tx[:, [0, 1, 2]] * np.array([1.0, -1.0, 1.0])
    assert np.allclose(np.sort(mirrored[:, 1]), np.sort(rx[:, 1]))


def test_explicit_overlap_and_bad_sides() -> None:
    h = hd.build_head(HeadConfig(overlap_m=0.03))
    assert h.overlap_m == 0.03
    with pytest.raises(ValueError):
        hd.build_head(HeadConfig(tx_side="+y", rx_side="+y", overlap_m=0.02))
    with pytest.raises(ValueError):
        hd.build_head(HeadConfig(tx_side="+x", rx_side="-x", chord_axis="x", overlap_m=0.02))
    # a head rotated by 90 deg: chords along y, TX on +x
    rot = hd.build_head(HeadConfig(tx_side="+x", rx_side="-x", chord_axis="y", overlap_m=0.02))
    assert np.max(rot.tx_vertices_b[:, 0]) > 0.1 and np.min(rot.rx_vertices_b[:, 0]) < -0.1
    assert hd._signed_area_z(rot.tx_vertices_b) > 0 and hd._signed_area_z(rot.rx_vertices_b) > 0


# --- mutual inductance and the null ----------------------------------------------------------


def test_neumann_matches_coaxial_loops() -> None:
    """Maxwell's formula for two coaxial circles, kernel unregularised (a_w = 0)."""
    a, b, d = 0.10, 0.12, 0.05
    k2 = 4 * a * b / ((a + b) ** 2 + d**2)
    k = math.sqrt(k2)
    exact = MU0 * math.sqrt(a * b) * ((2 / k - k) * ellipk(k2) - 2 / k * ellipe(k2))
    num = hd.neumann(_circle(a), _circle(b, d), winding_radius_m=0.0, segment_m=1e-3)
    assert num == pytest.approx(exact, rel=2e-4)


def test_null_is_a_sign_change_and_converges() -> None:
    cfg = HeadConfig()
    ov = hd.null_overlap(cfg)
    lo = hd.mutual_inductance(cfg, ov - 1e-3)
    hi = hd.mutual_inductance(cfg, ov + 1e-3)
    assert lo < 0.0 < hi
    assert abs(hd.mutual_inductance(cfg, ov)) < 1e-3 * (hi - lo)
    # convergence with the integration segment and the arc polygon
    coarse = hd.null_overlap(cfg, segment_m=2e-3)
    fine = hd.null_overlap(cfg, segment_m=0.5e-3)
    poly = hd.null_overlap(cfg, n_arc=256)
    print(f"\nnull overlap: {1e3 * coarse:.4f} mm (2 mm segments), {1e3 * ov:.4f} mm (1 mm), "
          f"{1e3 * fine:.4f} mm (0.5 mm), {1e3 * poly:.4f} mm (256-gon arcs)")
    assert abs(fine - ov) < 5e-6 and abs(coarse - ov) < 5e-5 and abs(poly - ov) < 5e-6
    assert 0.017 < ov < 0.020  # 18.6 mm for the ATMID head with a_w = 2 mm


def test_default_head_uses_null(head: hd.DoubleDHead) -> None:
    assert head.overlap_m == pytest.approx(hd.null_overlap(HeadConfig()), abs=1e-9)


# --- fields ----------------------------------------------------------------------------------


def test_fields_match_magpylib(head: hd.DoubleDHead) -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.3, 0.3, (500, 3))
    pts[:, 2] = rng.uniform(-0.4, -0.005, 500)
    h_t, h_r = hd.coil_fields_b(head, pts)
    cfg = head.config
    ref_t = magpy.current.Polyline(current=cfg.tx_turns, vertices=head.tx_vertices_b).getH(pts)
    ref_r = magpy.current.Polyline(current=cfg.rx_turns, vertices=head.rx_vertices_b).getH(pts)
    np.testing.assert_allclose(h_t, ref_t, rtol=1e-9, atol=1e-9 * np.abs(ref_t).max())
    np.testing.assert_allclose(h_r, ref_r, rtol=1e-9, atol=1e-9 * np.abs(ref_r).max())
    # the numpy fallback gives the same
    np.testing.assert_allclose(
        hd.polyline_field(head.tx_vertices_b, pts, cfg.tx_turns, use_numba=False), h_t,
        rtol=1e-10, atol=1e-10 * np.abs(h_t).max(),
    )


@pytest.mark.parametrize("n_points", [1, 15, 16, 17, 50, 503])
def test_blocked_biot_savart_kernel_is_the_one_point_kernel_to_the_bit(n_points: int) -> None:
    """GIVEN field points in whole blocks, part blocks and fewer than a block
    WHEN the vectorised kernel (blocks of points) and the one-point kernel evaluate them
    THEN they agree to the bit: every lane does the same operations in the same order, so the
    simulator's and the golden replays' numbers do not depend on the kernel or the CPU."""
    if not hd._HAVE_NUMBA:
        pytest.skip("numba not installed")
    head = hd.build_head()
    rng = np.random.default_rng(n_points)
    pts = np.stack(
        [rng.uniform(-0.3, 0.3, n_points), rng.uniform(-0.3, 0.3, n_points),
         rng.uniform(-0.4, 0.05, n_points)]
    )
    v = np.ascontiguousarray(head.rx_vertices_b.T)
    blocked = np.zeros((3, n_points))
    one = np.zeros((3, n_points))
    hd._bs_kernel(pts[0], pts[1], pts[2], v[0], v[1], v[2], blocked)
    hd._bs_point_kernel(pts[0], pts[1], pts[2], v[0], v[1], v[2], one)
    assert np.array_equal(blocked, one)
    assert np.all(np.isfinite(blocked)) and np.abs(blocked).max() > 0


def test_field_on_axis_of_circular_loop() -> None:
    a = 0.14
    z = np.array([-0.3, -0.1, -0.02, 0.0, 0.05, 0.2])
    pts = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    h = hd.polyline_field(_circle(a, n=2048), pts, 1.0)
    exact = a * a / (2.0 * (a * a + z * z) ** 1.5)
    np.testing.assert_allclose(h[:, 2], exact, rtol=2e-6)
    np.testing.assert_allclose(h[:, :2], 0.0, atol=1e-9)
    assert hd.polyline_field(_circle(a, n=2048), pts[0], 1.0).shape == (3,)


# --- response --------------------------------------------------------------------------------


def test_emf_formula_and_broadcasting(head: hd.DoubleDHead) -> None:
    pts = np.array([[0.0, 0.0, -0.1], [0.03, -0.05, -0.15]])
    m = np.diag([1e-7, 2e-7, 3e-7 - 1e-7j])
    emf = hd.object_emf(head, pts, m)
    h_t, h_r = hd.coil_fields_b(head, pts)
    cfg = head.config
    expect = -1j * 2 * math.pi * cfg.frequency_hz * MU0 * cfg.tx_current_a * np.einsum(
        "ni,ij,nj->n", h_r, m, h_t
    )
    np.testing.assert_allclose(emf, expect, rtol=1e-12)
    np.testing.assert_allclose(hd.object_emf(head, pts, np.stack([m, m])), emf, rtol=1e-12)
    with pytest.raises(ValueError):
        hd.object_emf(head, pts, np.zeros((3, 3, 3)))
    out = hd.response(head, pts, m)
    np.testing.assert_allclose(out, cfg.gain * 1j * emf, rtol=1e-12)
    turned = dataclasses.replace(head, config=dataclasses.replace(cfg, gain=2.0, phase=0.5))
    np.testing.assert_allclose(
        hd.detector_output(turned, emf), 2.0 * np.exp(0.5j) * 1j * emf, rtol=1e-12
    )


def test_sign_permeable_positive_conductor_negative(head: hd.DoubleDHead) -> None:
    """Thesis 5.1.1: ferromagnetic reads positive real, a good conductor negative real."""
    f = head.config.frequency_hz
    depths = np.array([0.08, 0.1, 0.2, 0.3])
    pts = np.stack([np.zeros(4), np.zeros(4), -depths], axis=1)
    lossless = np.eye(3) * 1e-7
    assert np.all(hd.response(head, pts, lossless).real > 0)
    assert np.allclose(hd.response(head, pts, lossless).imag, 0.0)
    steel = _sphere_tensor(0.01, 4.6e6, 150.0, f)
    alu = _sphere_tensor(0.01, 3.6e7, 1.0, f)
    assert np.all(hd.response(head, pts, steel).real > 0)
    assert np.all(hd.response(head, pts, alu).real < 0)
    assert np.all(hd.response(head, pts, alu).imag < 0)  # lossy: Im chi < 0


def test_near_field_reversal_below_overlap(head: hd.DoubleDHead) -> None:
    """Closer than ~65 mm the opposite horizontal fields of the two D's win (module doc)."""
    def coupling(d: float) -> float:
        h_t, h_r = hd.coil_fields_b(head, np.array([[0.0, 0.0, -d]]))
        return float(np.sum(h_t * h_r))

    d0 = hd.NEAR_FIELD_REVERSAL_DEPTH_M
    assert coupling(0.03) < 0 < coupling(0.10)
    assert coupling(d0 - 0.003) < 0 < coupling(d0 + 0.003)
    # the vertical-vertical coupling is positive at every depth under the overlap strip
    for d in (0.01, 0.03, 0.065, 0.2):
        h_t, h_r = hd.coil_fields_b(head, np.array([[0.0, 0.0, -d]]))
        assert h_t[0, 2] > 0 and h_r[0, 2] > 0


def test_sensitivity_map(head: hd.DoubleDHead) -> None:
    x, y, c = hd.sensitivity_map(head, 0.1, 0.2, 0.02)
    assert c.shape == (y.size, x.size) == (21, 21)
    np.testing.assert_allclose(c, c[:, ::-1], rtol=1e-9)  # mirror x -> -x
    h_t, h_r = hd.coil_fields_b(head, np.array([[x[3], y[5], -0.1]]))
    assert c[5, 3] == pytest.approx(float(np.sum(h_t * h_r)), rel=1e-12)
    # across the chord axis (along y) the footprint peaks on the overlap strip
    assert np.argmax(c[:, 10]) == 10
