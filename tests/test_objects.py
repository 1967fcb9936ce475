"""Spheroid moment tensors, materials, constructors and frame rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sweepmap.physics.objects import (
    MATERIALS,
    OBJECT_KINDS,
    Material,
    Spheroid,
    cartridge_case,
    demagnetisation_factors,
    disc,
    equivalent_sphere_diameter,
    foil,
    make_object,
    rod,
    sphere,
    spring,
    tensor_in_frame,
)
from sweepmap.physics.sphere import sphere_polarizability

FREQS = np.logspace(0, 7, 71)


def osborn_nz(c: float, r: float) -> float:
    """Osborn (1945) closed forms for the axial demagnetising factor."""
    m = c / r
    if m > 1:
        e = math.sqrt(1 - 1 / m**2)
        return (1 - e * e) / e**2 * (math.atanh(e) / e - 1)
    e = math.sqrt(1 - m * m)
    return (1 - math.sqrt(1 - e * e) * math.asin(e) / e) / e**2


def test_materials_table() -> None:
    required = {
        "chrome-steel": (150.0, 4.6e6),
        "aluminium": (1.0, 3.6e7),
        "inox-420": (40.0, 1.8e6),
        "brass": (1.0, 1.5e7),
        "bronze": (1.0, 7e6),
        "steel": (100.0, 5e6),
        "stainless-304": (1.01, 1.4e6),
        "copper": (1.0, 5.8e7),
    }
    for name, (mu_r, sigma) in required.items():
        m = MATERIALS[name]
        assert isinstance(m, Material) and m.name == name and m.source
        assert m.mu_r == pytest.approx(mu_r, rel=1e-12)
        assert m.sigma == pytest.approx(sigma, rel=0.2)
    assert MATERIALS["chrome-steel"].sigma == 4.6e6 and MATERIALS["aluminium"].sigma == 3.6e7
    assert MATERIALS["steel"].material_class == "ferrous"
    assert MATERIALS["inox-420"].material_class == "ferrous"
    assert MATERIALS["stainless-304"].material_class == "non-ferrous"
    assert MATERIALS["brass"].material_class == "non-ferrous"


@pytest.mark.parametrize("aspect", [1e-3, 0.1, 0.5, 0.9, 1.1, 2.0, 10.0, 100.0])
def test_demagnetisation_factors_osborn(aspect: float) -> None:
    n_x, n_z = demagnetisation_factors(aspect * 0.01, 0.01)
    assert n_z == pytest.approx(osborn_nz(aspect, 1.0), rel=1e-10)
    assert 2 * n_x + n_z == pytest.approx(1.0, abs=1e-15)
    assert (n_z < 1 / 3) == (aspect > 1)


def test_demagnetisation_extremes() -> None:
    assert demagnetisation_factors(1.0, 1.0) == (1 / 3, 1 / 3)
    # thin disc: 1 - N_z ~ (pi / 2) c / r; long rod: N_z ~ (ln(2 m) - 1) / m^2
    n_x, n_z = demagnetisation_factors(1e-7, 1.0)
    assert 2 * n_x == pytest.approx(math.pi / 2 * 1e-7, rel=1e-6)
    m = 1e5
    n_x, n_z = demagnetisation_factors(m, 1.0)
    assert n_z == pytest.approx((math.log(2 * m) - 1) / m**2, rel=1e-8)


@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_sphere_identity(material: str) -> None:
    obj = sphere(0.01, material)
    mat = MATERIALS[material]
    expected = obj.volume_m3 * sphere_polarizability(FREQS, 0.005, mat.sigma, mat.mu_r)
    m = obj.moment_tensor(FREQS)
    assert m.shape == (FREQS.size, 3, 3)
    for i in range(3):
        np.testing.assert_allclose(m[:, i, i], expected, rtol=1e-13, atol=0)
    off = m[:, ~np.eye(3, dtype=bool)]
    assert np.all(off == 0)


def test_scalar_frequency_shape() -> None:
    m = disc(0.01, 0.001, "aluminium").moment_tensor(8170.0)
    assert m.shape == (3, 3) and m.dtype == np.complex128
    grid = disc(0.01, 0.001, "aluminium").moment_tensor(np.ones((2, 4)) * 8170.0)
    assert grid.shape == (2, 4, 3, 3)
    np.testing.assert_array_equal(grid[1, 3], m)


def test_thin_disc_perfect_conductor_normal_field() -> None:
    a = 0.01
    obj = disc(2 * a, 2e-8 * a, "copper")  # c / r = 1e-8
    # the approach is slow (1 - F ~ 3 mu_r / nu), so go far up: a mathematical limit
    m = obj.moment_tensor(1e22)
    assert m[2, 2].real == pytest.approx(-8 * a**3 / 3, rel=1e-4)
    assert abs(m[2, 2].imag) < 1e-3 * abs(m[2, 2].real)
    # in-plane: at most V / (1 - N_x) ~ V, negligible beside the normal moment (ratio ~ c / r)
    assert abs(m[0, 0]) < 1e-7 * abs(m[2, 2])
    # and -1/(1 - N_x) -> -1 per unit (vanishing) volume at its own (absurd) high frequency
    assert obj.moment_tensor(1e40)[0, 0].real / obj.volume_m3 == pytest.approx(-1.0, rel=1e-4)


def test_thin_disc_dc_permeable() -> None:
    obj = disc(0.02, 2e-7, "steel")
    m = obj.moment_tensor(0.0) / obj.volume_m3
    mu = MATERIALS["steel"].mu_r
    _, n_z = demagnetisation_factors(obj.semi_axis_m, obj.equatorial_radius_m)
    assert m[2, 2].real == pytest.approx((mu - 1) / (1 + n_z * (mu - 1)), rel=1e-12)
    assert m[2, 2].real == pytest.approx(1 - 1 / mu, rel=1e-3)  # normal: N_z -> 1
    assert m[0, 0].real == pytest.approx(mu - 1, rel=1e-3)  # in-plane: N_x -> 0
    assert np.all(np.abs(np.diag(m).imag) < 1e-14)


def test_long_rod_limits() -> None:
    obj = rod(1.0, 1e-4, "chrome-steel")  # aspect 1e4
    mu = MATERIALS["chrome-steel"].mu_r
    dc = np.diag(obj.moment_tensor(0.0)).real / obj.volume_m3
    assert dc[2] == pytest.approx(mu - 1, rel=1e-4)  # axial: no demagnetisation
    assert dc[0] == pytest.approx(2 * (mu - 1) / (mu + 1), rel=1e-6)  # N_x -> 1/2
    hf = np.diag(obj.moment_tensor(1e24)).real / obj.volume_m3  # 1 - F ~ 3 mu_r / nu
    assert hf[2] == pytest.approx(-1.0, rel=1e-4)
    assert hf[0] == pytest.approx(-2.0, rel=1e-4)


def test_signs_at_8170() -> None:
    al = disc(0.0094, 0.0015, "aluminium").moment_tensor(8170.0)
    assert np.all(np.diag(al).real < 0)
    fe = sphere(0.01, "chrome-steel").moment_tensor(8170.0)
    assert np.all(np.diag(fe).real > 0)
    # the thesis' marker pair: a chrome-steel nail head reads opposite to an aluminium one
    fe_disc = disc(0.0094, 0.0015, "chrome-steel").moment_tensor(8170.0)
    assert fe_disc[2, 2].real > 0 > al[2, 2].real


@pytest.mark.parametrize("kind", sorted(OBJECT_KINDS))
@pytest.mark.parametrize("material", ["aluminium", "chrome-steel", "stainless-304"])
def test_passivity_and_bounds(kind: str, material: str) -> None:
    obj = make_object(kind, material, 0.01)
    p = np.diagonal(obj.moment_tensor(FREQS), axis1=-2, axis2=-1)
    assert np.all(np.isfinite(p))
    assert np.all(p.imag <= 0)
    n = obj.demagnetisation
    mu = MATERIALS[material].mu_r
    hi = obj.volume_m3 * (mu - 1) / (1 + n * (mu - 1))
    lo = -obj.volume_m3 / (1 - n)
    assert np.all(p.real <= hi * (1 + 1e-12) + 1e-30)
    assert np.all(p.real >= lo * (1 + 1e-12))


def test_time_constant_scaling_of_discs() -> None:
    # normal axis borrows the sphere curve at a_z = sqrt(r c): discs with equal r c share it
    d1 = disc(0.02, 0.002, "aluminium")
    d2 = disc(0.04, 0.001, "aluminium")
    f = np.logspace(1, 6, 11)
    f1 = normalised(d1, f)[:, 2]
    f2 = normalised(d2, f)[:, 2]
    np.testing.assert_allclose(f1, f2, rtol=1e-12)
    # a larger disc of the same thickness makes its transition at a lower frequency
    d3 = disc(0.08, 0.001, "aluminium")
    assert np.all(normalised(d3, f)[:, 2].real > f2.real)


def normalised(obj: Spheroid, f: np.ndarray) -> np.ndarray:
    """The transition F(omega) per axis: 0 at DC, 1 at the perfect-conductor limit."""
    p = np.diagonal(obj.moment_tensor(f), axis1=-2, axis2=-1)
    dc = np.diag(obj.moment_tensor(0.0))
    hf = -obj.volume_m3 / (1 - obj.demagnetisation)
    return (p - dc) / (hf - dc)


def test_wall_shortens_time_constant() -> None:
    solid = rod(0.039, 0.011, "brass")
    thin = cartridge_case(0.039, 0.011, 0.0004)
    thick = cartridge_case(0.039, 0.011, 0.001)
    assert thin.volume_m3 == solid.volume_m3
    f = np.array([1e3, 8170.0, 3e4])
    fs, ft, fk = (normalised(o, f)[:, 2].real for o in (solid, thin, thick))
    assert np.all(ft < fk) and np.all(fk < fs)
    # both end points are the envelope's
    np.testing.assert_allclose(thin.moment_tensor(1e14), solid.moment_tensor(1e14), rtol=1e-5)
    # the thin-shell time constant mu0 sigma r w / 3 is matched by a = pi sqrt(r w / 3)
    assert thin.equivalent_radii_m[2] == pytest.approx(math.pi * math.sqrt(0.0055 * 0.0004 / 3))
    # a wall as thick as the body changes nothing
    full = Spheroid("brass", 0.0195, 0.0055, wall_thickness_m=0.0055)
    np.testing.assert_array_equal(full.moment_tensor(f), solid.moment_tensor(f))


def test_constructors_geometry() -> None:
    s = sphere(0.01, "brass")
    assert s.semi_axis_m == s.equatorial_radius_m == 0.005
    d = disc(0.0094, 0.0015, "aluminium")
    assert (d.semi_axis_m, d.equatorial_radius_m) == (0.00075, 0.0047)
    r = rod(0.06, 0.003, "steel")
    assert (r.semi_axis_m, r.equatorial_radius_m) == (0.03, 0.0015)
    f = foil(0.02, 2e-5)
    assert f.material == "aluminium" and f.semi_axis_m == 1e-5
    c = cartridge_case(0.039, 0.011, 0.0004)
    assert c.material == "brass" and c.wall_thickness_m == 0.0004
    sp = spring(0.025, 0.01)
    assert sp.material == "steel" and sp.wall_thickness_m == pytest.approx(0.001)
    assert equivalent_sphere_diameter(s) == pytest.approx(0.01)
    assert equivalent_sphere_diameter(r) == pytest.approx(2 * (0.0015**2 * 0.03) ** (1 / 3))


def test_make_object_kinds() -> None:
    for kind in (
        "sphere",
        "disc",
        "rod",
        "nail",
        "foil",
        "cartridge-case",
        "firing-pin",
        "spring",
        "fragment",
    ):
        obj = make_object(kind, "steel", 0.012)
        assert isinstance(obj, Spheroid)
        assert equivalent_sphere_diameter(obj) == pytest.approx(0.012, rel=1e-12)
    nail = make_object("nail", "steel", 2 * (0.0015**2 * 0.03) ** (1 / 3))
    assert nail.semi_axis_m == pytest.approx(0.03) and nail.equatorial_radius_m == pytest.approx(
        0.0015
    )
    pin = make_object("firing-pin", "steel", 2 * (0.00125**2 * 0.01) ** (1 / 3))
    assert 2 * pin.semi_axis_m == pytest.approx(0.02)
    frag = make_object("fragment", "steel", 0.01)
    assert frag.equatorial_radius_m / frag.semi_axis_m == pytest.approx(2.0)
    long = make_object("rod", "aluminium", 0.01, aspect=30)
    assert long.semi_axis_m / long.equatorial_radius_m == pytest.approx(30)
    case = make_object("cartridge-case", "brass", 0.015, wall_m=0.0003)
    assert case.wall_thickness_m == 0.0003
    assert make_object("cartridge-case", "brass", 0.015).wall_thickness_m is not None
    assert make_object("sphere", "brass", 0.01) == sphere(0.01, "brass")


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: make_object("grenade", "steel", 0.01), "valid kinds: .*nail"),
        (lambda: make_object("nail", "unobtainium", 0.01), "valid materials: .*aluminium"),
        (lambda: make_object("nail", "steel", -0.01), "positive"),
        (lambda: make_object("nail", "steel", 0.01, colour="red"), "accepted: aspect"),
        (lambda: make_object("sphere", "steel", 0.01, aspect=2), "accepted: none"),
        (lambda: make_object("rod", "steel", 0.01, aspect=0.5), "aspect"),
        (lambda: Spheroid("kryptonite", 0.01, 0.01), "valid materials"),
        (lambda: Spheroid("steel", 0.0, 0.01), "semi_axis_m"),
        (lambda: Spheroid("steel", 0.01, float("nan")), "equatorial_radius_m"),
        (lambda: Spheroid("steel", 0.01, 0.01, wall_thickness_m=-1e-3), "wall"),
        (lambda: disc(0.001, 0.01, "steel"), "exceeds"),
        (lambda: rod(0.001, 0.01, "steel"), "shorter"),
        (lambda: cartridge_case(0.039, 0.011, 0.006), "thicker"),
        (lambda: sphere(0.0, "steel"), "positive"),
        (lambda: tensor_in_frame(np.eye(2), np.eye(3)), "3, 3"),
    ],
)
def test_bad_input(call: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()  # type: ignore[operator]


def test_tensor_rotation_invariants() -> None:
    obj = rod(0.06, 0.003, "steel")
    m_o = obj.moment_tensor(np.array([500.0, 8170.0]))  # (2, 3, 3)
    rots = Rotation.random(5, random_state=1).as_matrix()  # (5, 3, 3)
    m_a = tensor_in_frame(m_o[None, :], rots[:, None])  # (5, 2, 3, 3)
    assert m_a.shape == (5, 2, 3, 3)
    np.testing.assert_allclose(
        np.trace(m_a, axis1=-2, axis2=-1),
        np.broadcast_to(np.trace(m_o, axis1=-2, axis2=-1), (5, 2)),
        rtol=1e-13,
    )
    for k in range(5):
        for j in range(2):
            ev = np.sort_complex(np.linalg.eigvals(m_a[k, j]))
            np.testing.assert_allclose(
                ev, np.sort_complex(np.diag(m_o[j])), rtol=1e-10, atol=1e-12 * np.abs(m_o[j]).max()
            )
    # complex-symmetric stays symmetric (reciprocity)
    np.testing.assert_allclose(m_a, np.swapaxes(m_a, -1, -2), atol=1e-20)
    # a single rotation broadcasts over frequencies; rotating the axis into x swaps entries
    r_xz = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    m_x = tensor_in_frame(m_o, r_xz)
    np.testing.assert_allclose(m_x[:, 0, 0], m_o[:, 2, 2], rtol=1e-12)
    np.testing.assert_allclose(m_x[:, 2, 2], m_o[:, 0, 0], rtol=1e-12)
    # and the induced moment transforms as a vector: m_a = R (M_o (R^T h_a))
    h_a = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(m_x[1] @ h_a, r_xz @ (m_o[1] @ (r_xz.T @ h_a)), rtol=1e-12)
