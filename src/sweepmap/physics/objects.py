"""Materials and buried metal objects as spheroids with a diagonal magnetic moment tensor.

Every object is a spheroid (sphere, oblate disc, prolate rod) whose symmetry axis is the object's
``z`` axis. Its response to a uniform field ``H`` (object axes, time convention
``exp(+i omega t)``) is the dipole ``m = M H`` with a diagonal moment tensor ``M`` [m^3] built by
:meth:`Spheroid.moment_tensor`; :func:`tensor_in_frame` rotates it into another frame.

The model (a chosen approximation; see :meth:`Spheroid.moment_tensor` for its limits) joins the
exact static limits of a spheroid -- permeable at DC, perfectly conducting at high frequency -- by
the exact sphere's transition curve (:mod:`sweepmap.physics.sphere`), so that a sphere is exact.

References
----------
Osborn, J. A. (1945). Demagnetizing factors of the general ellipsoid. Phys. Rev. 67, 351-357.
Wait, J. R. (1951). A conducting sphere in a time varying magnetic field. Geophysics 16, 666-672.
Grant, F. S. & West, G. F. (1965). Interpretation Theory in Applied Geophysics, McGraw-Hill
(thin spherical shell time constant).
Carlson, B. C. (1995). Numerical computation of real or complex elliptic integrals. Numer.
Algorithms 10, 13-26 (``R_D`` as used for the demagnetising factors).
ASM Handbook vol. 2 / ASM Metals Handbook Desk Edition (1998), electrical resistivities.
Novacek, P. (2017). Doctoral thesis, CTU Prague, section 5.1.3 (aluminium and chrome steel).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import elliprd

from sweepmap.conventions import MATERIAL_CLASSES
from sweepmap.physics.sphere import sphere_dc_limit, sphere_hf_limit, sphere_polarizability
from sweepmap.types import DISC_THICKNESS_M

__all__ = [
    "MATERIALS",
    "OBJECT_KINDS",
    "Material",
    "Spheroid",
    "cartridge_case",
    "demagnetisation_factors",
    "disc",
    "equivalent_sphere_diameter",
    "foil",
    "make_object",
    "rod",
    "sphere",
    "spring",
    "tensor_in_frame",
]


@dataclass(frozen=True)
class Material:
    """An isotropic, linear metal.

    Attributes
    ----------
    name : str
    sigma : float, S/m -- electrical conductivity at room temperature.
    mu_r : float -- relative permeability (initial, small-signal; ferromagnets vary with alloy,
        heat treatment and field strength, so treat it as representative).
    source : str -- where the values come from.
    """

    name: str
    sigma: float
    mu_r: float
    source: str = ""

    @property
    def material_class(self) -> str:
        """``"ferrous"`` for a ferromagnet (``mu_r > 2``), else ``"non-ferrous"``.

        The names are those of :data:`sweepmap.conventions.MATERIAL_CLASSES`.
        """
        return MATERIAL_CLASSES[0] if self.mu_r > 2.0 else MATERIAL_CLASSES[1]


_IACS: Final = 5.8e7  # 100 % IACS (International Annealed Copper Standard) [S/m]

#: Materials by name, SI units. Handbook conductivities from ASM resistivities / % IACS.
MATERIALS: Final[dict[str, Material]] = {
    m.name: m
    for m in (
        Material(
            "chrome-steel",
            sigma=4.6e6,
            mu_r=150.0,
            source="thesis section 5.1.3 (UNI 100Cr6 / AISI 52100 bearing balls and nails)",
        ),
        Material(
            "aluminium",
            sigma=3.6e7,
            mu_r=1.0,
            source="thesis section 5.1.3",
        ),
        Material(
            "inox-420",
            sigma=1.8e6,
            mu_r=40.0,
            source="AISI 420 martensitic stainless: resistivity 55 uOhm cm (typical handbook "
            "value, ASM); mu_r ~ 40 is a representative value for hardened balls -- it varies "
            "roughly 20-100 with heat treatment (thesis section 5.1.1: 'small permeability')",
        ),
        Material(
            "brass",
            sigma=1.5e7,
            mu_r=1.0,
            source="typical handbook value: cartridge / free-cutting brass 26-28 % IACS",
        ),
        Material(
            "bronze",
            sigma=7.0e6,
            mu_r=1.0,
            source="typical handbook value: tin / phosphor bronze 11-15 % IACS",
        ),
        Material(
            "steel",
            sigma=5.0e6,
            mu_r=100.0,
            source="typical handbook value for mild (low-carbon) steel: resistivity ~20 uOhm cm; "
            "small-signal mu_r of order 100",
        ),
        Material(
            "stainless-304",
            sigma=1.4e6,
            mu_r=1.01,
            source="typical handbook value: AISI 304 austenitic, resistivity 72 uOhm cm, "
            "annealed mu_r ~ 1.01 (cold work raises it)",
        ),
        Material(
            "copper",
            sigma=_IACS,
            mu_r=1.0,
            source="annealed copper, 100 % IACS = 5.80e7 S/m",
        ),
    )
}


def _material(name: str) -> Material:
    try:
        return MATERIALS[name]
    except KeyError:
        raise ValueError(
            f"unknown material {name!r}; valid materials: {', '.join(sorted(MATERIALS))}"
        ) from None


def demagnetisation_factors(semi_axis_m: float, equatorial_radius_m: float) -> tuple[float, float]:
    """Demagnetising factors ``(N_x, N_z)`` of a spheroid (``N_y = N_x``, ``2 N_x + N_z = 1``).

    ``N_z`` is along the symmetry axis of semi-axis ``c``; ``r`` is the equatorial radius. These
    are Osborn's (1945) closed forms -- prolate (``m = c / r > 1``, ``e^2 = 1 - 1/m^2``)
    ``N_z = (1 - e^2) / e^2 (artanh(e) / e - 1)``; oblate (``e^2 = 1 - m^2``)
    ``N_z = (1 - sqrt(1 - e^2) arcsin(e) / e) / e^2`` -- evaluated, without their cancellation
    near the sphere, as Carlson's integral ``N_i = (r^2 c / 3) R_D(., ., a_i^2)``. The smaller of
    the two is computed directly and the other from ``2 N_x + N_z = 1``, so ``1 - N_z`` of a thin
    disc and ``N_z`` of a long rod keep full relative precision. A sphere gives exactly 1/3.

    Parameters
    ----------
    semi_axis_m : float, m -- ``c``, half the length along the symmetry axis.
    equatorial_radius_m : float, m -- ``r``.
    """
    c, r = float(semi_axis_m), float(equatorial_radius_m)
    if not (c > 0 and r > 0 and math.isfinite(c) and math.isfinite(r)):
        raise ValueError("spheroid semi-axes must be positive and finite")
    if c == r:
        return 1.0 / 3.0, 1.0 / 3.0
    scale = r  # R_D is homogeneous of degree -3/2; work with r = 1
    cn = c / scale
    if cn > 1.0:  # prolate: N_z small
        n_z = cn / 3.0 * float(elliprd(1.0, 1.0, cn * cn))
        return (1.0 - n_z) / 2.0, n_z
    n_x = cn / 3.0 * float(elliprd(1.0, cn * cn, 1.0))  # oblate: N_x small
    return n_x, 1.0 - 2.0 * n_x


@dataclass(frozen=True)
class Spheroid:
    """A solid or thin-walled metal spheroid; symmetry axis = object ``z``.

    Attributes
    ----------
    material : str -- key of :data:`MATERIALS`.
    semi_axis_m : float, m -- ``c``, half-length along the symmetry (z) axis.
    equatorial_radius_m : float, m -- ``r``, radius in the x-y plane. ``c < r`` oblate (disc),
        ``c > r`` prolate (rod), ``c == r`` sphere.
    wall_thickness_m : float or None, m -- wall of a hollow object (cartridge case); None = solid.
    """

    material: str
    semi_axis_m: float
    equatorial_radius_m: float
    wall_thickness_m: float | None = None

    def __post_init__(self) -> None:
        _material(self.material)
        for name in ("semi_axis_m", "equatorial_radius_m"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Real) and math.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        w = self.wall_thickness_m
        if w is not None and not (isinstance(w, numbers.Real) and 0 < float(w) < math.inf):
            raise ValueError(f"wall_thickness_m must be None or positive, got {w!r}")

    @property
    def properties(self) -> Material:
        """The :class:`Material` record."""
        return _material(self.material)

    @property
    def volume_m3(self) -> float:
        """Volume of the spheroid envelope ``4/3 pi r^2 c`` [m^3] (hollow objects included)."""
        return 4.0 / 3.0 * math.pi * self.equatorial_radius_m**2 * self.semi_axis_m

    @property
    def demagnetisation(self) -> NDArray[np.float64]:
        """(3,) demagnetising factors ``(N_x, N_y, N_z)``, summing to 1."""
        n_x, n_z = demagnetisation_factors(self.semi_axis_m, self.equatorial_radius_m)
        return np.array([n_x, n_x, n_z])

    @property
    def equivalent_radii_m(self) -> NDArray[np.float64]:
        """(3,) radii [m] of the spheres whose transition curves the three axes borrow.

        With ``r`` the equatorial radius, ``c`` the semi-axis and ``h = min(r, c)`` the
        thickness-like length: ``z`` (symmetry axis) ``sqrt(r h)``, ``x`` and ``y`` ``h``. A hollow
        object caps each at ``pi sqrt(r w / 3)`` (``w`` the wall). See :meth:`moment_tensor`.
        """
        r, c = self.equatorial_radius_m, self.semi_axis_m
        h = min(r, c)
        radii = np.array([h, h, math.sqrt(r * h)])
        if self.wall_thickness_m is not None:
            radii = np.minimum(radii, math.pi * math.sqrt(r * self.wall_thickness_m / 3.0))
        return radii

    def polarizabilities(self, frequency_hz: ArrayLike) -> NDArray[np.complex128]:
        """Principal moments ``(M_xx, M_yy, M_zz)`` [m^3], shape ``frequency.shape + (3,)``.

        See :meth:`moment_tensor`.
        """
        f = np.asarray(frequency_hz, dtype=float)
        mat = self.properties
        mu = mat.mu_r
        n = self.demagnetisation
        chi_dc = (mu - 1.0) / (1.0 + n * (mu - 1.0))  # (3,)
        chi_hf = -1.0 / (1.0 - n)
        s_dc = float(sphere_dc_limit(mu))
        s_hf = sphere_hf_limit()
        chi_s = sphere_polarizability(f[..., None], self.equivalent_radii_m, mat.sigma, mu)
        transition = (chi_s - s_dc) / (s_hf - s_dc)  # F(omega): 0 at DC, 1 at high frequency
        result: NDArray[np.complex128] = self.volume_m3 * (chi_dc + transition * (chi_hf - chi_dc))
        return result

    def moment_tensor(self, frequency_hz: ArrayLike) -> NDArray[np.complex128]:
        """Moment tensor ``M`` [m^3] in object axes, ``m = M H``, shape ``f.shape + (3, 3)``.

        Diagonal, ``M_ii = V chi_i(omega)`` with ``V = 4/3 pi r^2 c`` and, per principal axis
        ``i`` with demagnetising factor ``N_i`` (Osborn 1945, :func:`demagnetisation_factors`),

            chi_i = chi_dc_i + F(omega; a_i) (chi_hf_i - chi_dc_i),
            chi_dc_i = (mu_r - 1) / (1 + N_i (mu_r - 1))     (permeable, DC),
            chi_hf_i = -1 / (1 - N_i)                         (perfect conductor),
            F(omega; a) = (chi_s(omega, a) - chi_s,dc) / (chi_s,hf - chi_s,dc),

        where ``chi_s`` is the exact sphere polarizability (Wait 1951) of the same material at the
        equivalent radius ``a_i`` (:attr:`equivalent_radii_m`). Both end points are exact for any
        spheroid; the shape of the transition in between is the sphere's, with its time constant
        ``mu0 mu_r sigma a_i^2 / pi^2`` set by a length chosen so that ``a_i^2`` scales like
        (thickness-like length) x (size) of the eddy-current loops:

        * field along the symmetry axis: loops of radius ``r`` in a body of half-thickness
          ``h = min(r, c)`` -> ``a_z^2 = r h``. A thin disc's time constant ``~ mu0 sigma t r``;
          a long rod's ``~ mu0 sigma r^2`` (cylinder), independent of its length.
        * field across it: for a disc, loops through the thickness (skin across ``c``) ->
          ``a_x = c``; for a rod, loops along the length closing across the diameter ->
          ``a_x = r``.
        * hollow (``wall_thickness_m = w``): currents confined to the wall; a thin spherical
          shell's time constant is ``mu0 sigma r w / 3`` (Grant & West 1965), matched by
          ``a = pi sqrt(r w / 3)``, used when smaller than the solid value.

        For ``c == r`` every ``a_i = r``, ``N_i = 1/3`` and the result is exactly
        ``V * sphere_polarizability``. The thin-disc limit (``c -> 0``) in a normal field gives the
        perfect-conductor moment ``-8 r^3 / 3``; a long rod gives ``mu_r - 1`` (axial) and
        ``-1`` / ``-2`` (axial / transverse, perfect conductor) per unit volume.

        Limits of the approximation: the intermediate-frequency curve of a non-spherical or
        hollow object is only indicative (errors of tens of percent in the transition frequency,
        more for ``mu_r >> 1`` thin discs, whose permeable and eddy-current behaviours compete
        differently from a sphere's); a hollow magnetic object keeps the solid envelope's DC
        limit; open shapes (open tubes, helical springs) are treated as closed envelopes, which
        overstates their eddy-current response. Passivity (``Im M_ii <= 0``) holds exactly.

        Parameters
        ----------
        frequency_hz : array_like, Hz -- any shape.

        Returns
        -------
        ndarray of complex128, shape ``frequency.shape + (3, 3)``, m^3.
        """
        p = self.polarizabilities(frequency_hz)
        out = np.zeros((*p.shape, 3), dtype=complex)
        idx = np.arange(3)
        out[..., idx, idx] = p
        return out


def equivalent_sphere_diameter(obj: Spheroid) -> float:
    """Diameter [m] of the sphere with the volume of ``obj``'s envelope, ``2 (r^2 c)^(1/3)``."""
    return 2.0 * (obj.equatorial_radius_m**2 * obj.semi_axis_m) ** (1.0 / 3.0)


def tensor_in_frame(moment_o: ArrayLike, rot_ao: ArrayLike) -> NDArray[np.complex128]:
    """Rotate a moment tensor from object axes to frame a: ``M_a = R M_o R^T``.

    Parameters
    ----------
    moment_o : array_like, shape (..., 3, 3) -- tensor in object axes [m^3].
    rot_ao : array_like, shape (3, 3) or (..., 3, 3) -- rotation matrix taking object-axis
        vectors to frame a (``v_a = R v_o``). Leading dimensions broadcast with numpy rules, e.g.
        ``(F, 3, 3)`` with ``(3, 3)``, or ``(N, 1, 3, 3)`` with ``(F, 3, 3)`` -> ``(N, F, 3, 3)``.

    Returns
    -------
    ndarray of complex128, broadcast shape (..., 3, 3), m^3.
    """
    m = np.asarray(moment_o, dtype=complex)
    r = np.asarray(rot_ao, dtype=float)
    if m.shape[-2:] != (3, 3) or r.shape[-2:] != (3, 3):
        raise ValueError(
            f"expected (..., 3, 3) arrays, got moment {m.shape} and rotation {r.shape}"
        )
    result: NDArray[np.complex128] = r @ m @ np.swapaxes(r, -1, -2)
    return result


# --- constructors ----------------------------------------------------------------------------


def _positive(**values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive and finite, got {v!r}")


def sphere(diameter_m: float, material: str) -> Spheroid:
    """Solid sphere of the given diameter [m]."""
    _positive(diameter_m=diameter_m)
    return Spheroid(material, diameter_m / 2.0, diameter_m / 2.0)


def disc(diameter_m: float, thickness_m: float, material: str) -> Spheroid:
    """Oblate spheroid of the given diameter and (axial) thickness [m]; nail heads, marker discs.

    Raises ValueError when ``thickness_m > diameter_m`` (not a disc: swapped arguments?).
    """
    _positive(diameter_m=diameter_m, thickness_m=thickness_m)
    if thickness_m > diameter_m:
        raise ValueError(f"disc thickness {thickness_m} m exceeds its diameter {diameter_m} m")
    return Spheroid(material, thickness_m / 2.0, diameter_m / 2.0)


def rod(length_m: float, diameter_m: float, material: str) -> Spheroid:
    """Prolate spheroid of the given length and diameter [m]; nails, firing pins.

    Raises ValueError when ``length_m < diameter_m`` (not a rod: swapped arguments?).
    """
    _positive(length_m=length_m, diameter_m=diameter_m)
    if length_m < diameter_m:
        raise ValueError(f"rod length {length_m} m is shorter than its diameter {diameter_m} m")
    return Spheroid(material, length_m / 2.0, diameter_m / 2.0)


def foil(diameter_m: float, thickness_m: float, material: str = "aluminium") -> Spheroid:
    """A flat piece of foil as a very thin oblate spheroid (wrappers, cans' lids)."""
    return disc(diameter_m, thickness_m, material)


def cartridge_case(
    length_m: float, diameter_m: float, wall_m: float, material: str = "brass"
) -> Spheroid:
    """A cartridge case: prolate envelope with a thin wall ``wall_m`` [m].

    The wall shortens the eddy-current time constant (:meth:`Spheroid.moment_tensor`); the high-
    frequency limit is the closed envelope's (a real case is open at the mouth).
    """
    _positive(wall_m=wall_m)
    if wall_m > diameter_m / 2.0:
        raise ValueError(f"wall {wall_m} m is thicker than the case radius {diameter_m / 2} m")
    r = rod(length_m, diameter_m, material)
    return Spheroid(material, r.semi_axis_m, r.equatorial_radius_m, wall_thickness_m=wall_m)


def spring(
    length_m: float, diameter_m: float, material: str = "steel", wire_m: float | None = None
) -> Spheroid:
    """A helical (mine striker) spring -- a crude prolate approximation.

    The spring is its prolate envelope (``length_m`` x coil ``diameter_m``) with the wire
    diameter ``wire_m`` (default ``diameter_m / 10``) as the wall that sets the eddy-current time
    constant. Crude: the envelope overstates both the permeable response (it is mostly air) and
    the perfect-conductor limit (an open helix carries no net circulating current). Use for
    relative signal levels and shapes only. Unlike :func:`rod`, a short spring
    (``length_m < diameter_m``) is accepted.
    """
    _positive(length_m=length_m, diameter_m=diameter_m)
    wire = diameter_m / 10.0 if wire_m is None else wire_m
    _positive(wire_m=wire)
    if wire > diameter_m / 2.0:
        raise ValueError(f"wire {wire} m is thicker than the coil radius {diameter_m / 2} m")
    return Spheroid(material, length_m / 2.0, diameter_m / 2.0, wall_thickness_m=wire)


# --- scenario kinds --------------------------------------------------------------------------

#: Default shape per scenario kind: ("prolate" | "oblate" | "sphere", aspect ratio >= 1).
#: Prolate aspect = length / diameter; oblate aspect = diameter / thickness.
_KIND_SHAPES: Final[dict[str, tuple[str, float]]] = {
    "sphere": ("sphere", 1.0),
    "disc": ("oblate", 0.0094 / DISC_THICKNESS_M),  # marker disc / nail head, 9.4 x 1.5 mm
    "rod": ("prolate", 10.0),
    "nail": ("prolate", 20.0),  # 60 mm x 3 mm
    "foil": ("oblate", 1000.0),  # e.g. 20 mm x 20 um kitchen foil
    "cartridge-case": ("prolate", 3.5),  # 7.62 x 39 mm: ~39 mm x 11 mm
    "firing-pin": ("prolate", 8.0),  # 20 mm x 2.5 mm
    "spring": ("prolate", 2.5),  # mine striker spring, ~25 mm x 10 mm coil
    "fragment": ("oblate", 2.0),  # 2:1 oblate piece
}
_CARTRIDGE_WALL_FRACTION: Final = 0.035  # wall / case diameter (~0.4 mm on 11 mm)
_SPRING_WIRE_FRACTION: Final = 0.1  # wire / coil diameter (~1 mm on 10 mm)


def _dimensions(kind: str, diameter_m: float, aspect: float) -> tuple[float, float]:
    """(semi_axis c, equatorial radius r) of the kind's shape with equivalent diameter given."""
    shape = _KIND_SHAPES[kind][0]
    r_eq = diameter_m / 2.0
    if shape == "sphere":
        return r_eq, r_eq
    if shape == "prolate":  # c = aspect * r, r^2 c = r_eq^3
        r = r_eq / aspect ** (1.0 / 3.0)
        return aspect * r, r
    r = r_eq * aspect ** (1.0 / 3.0)  # oblate: c = r / aspect
    return r / aspect, r


def _factory(kind: str) -> Callable[..., Spheroid]:
    extra = {"cartridge-case": ("wall_m",), "spring": ("wire_m",)}.get(kind, ())
    allowed = () if kind == "sphere" else ("aspect", *extra)

    def make(material: str, diameter_m: float, **params: Any) -> Spheroid:
        bad = sorted(set(params) - set(allowed))
        if bad:
            raise ValueError(
                f"kind {kind!r} does not take {', '.join(bad)}; "
                f"accepted: {', '.join(allowed) or 'none'}"
            )
        _material(material)
        _positive(diameter_m=diameter_m)
        aspect = float(params.get("aspect", _KIND_SHAPES[kind][1]))
        if not (math.isfinite(aspect) and aspect >= 1.0):
            raise ValueError(f"aspect must be >= 1 (long side / short side), got {aspect!r}")
        c, r = _dimensions(kind, diameter_m, aspect)
        if kind == "cartridge-case":
            wall = float(params.get("wall_m", _CARTRIDGE_WALL_FRACTION * 2.0 * r))
            return cartridge_case(2.0 * c, 2.0 * r, wall, material)
        if kind == "spring":
            wire = float(params.get("wire_m", _SPRING_WIRE_FRACTION * 2.0 * r))
            return spring(2.0 * c, 2.0 * r, material, wire_m=wire)
        return Spheroid(material, c, r)

    make.__name__ = f"make_{kind.replace('-', '_')}"
    make.__doc__ = (
        f"Make a {kind!r} of ``material`` whose equivalent-sphere diameter is ``diameter_m`` [m]; "
        f"optional parameters: {', '.join(allowed) or 'none'}."
    )
    return make


#: Scenario kind -> factory ``(material, diameter_m, **params) -> Spheroid``; see make_object.
OBJECT_KINDS: Final[dict[str, Callable[..., Spheroid]]] = {k: _factory(k) for k in _KIND_SHAPES}


def make_object(kind: str, material: str, diameter_m: float, **params: Any) -> Spheroid:
    """Build a scenario object of ``kind`` whose equivalent-sphere diameter is ``diameter_m``.

    ``diameter_m`` is the diameter of the sphere of equal (envelope) volume -- the quantity of
    ``TruthTarget.diameter_m`` -- so every kind of the same ``diameter_m`` has the same volume;
    the kind fixes the proportions:

    ============== ======= ===================================================================
    kind           shape   default aspect (``aspect=`` overrides)
    ============== ======= ===================================================================
    sphere         sphere  --
    disc           oblate  9.4 / 1.5 diameter / thickness (marker disc, nail head)
    rod            prolate 10 length / diameter
    nail           prolate 20 (60 mm x 3 mm at ``diameter_m`` = 8.14 mm)
    foil           oblate  1000 (20 mm x 20 um)
    cartridge-case prolate 3.5 (7.62 x 39: 39 x 11 mm); wall 3.5 % of the diameter or ``wall_m``
    firing-pin     prolate 8 (20 mm x 2.5 mm)
    spring         prolate 2.5 (25 x 10 mm coil); wire 10 % of the diameter or ``wire_m``
    fragment       oblate  2 (2:1 piece)
    ============== ======= ===================================================================

    Parameters
    ----------
    kind : str -- a key of :data:`OBJECT_KINDS`.
    material : str -- a key of :data:`MATERIALS`.
    diameter_m : float, m -- equivalent-sphere diameter.
    **params -- ``aspect`` (>= 1) for every kind but sphere; ``wall_m`` [m] (cartridge-case);
        ``wire_m`` [m] (spring).

    Raises
    ------
    ValueError -- unknown kind, material or parameter, or a non-positive size.
    """
    try:
        factory = OBJECT_KINDS[kind]
    except KeyError:
        raise ValueError(
            f"unknown object kind {kind!r}; valid kinds: {', '.join(sorted(OBJECT_KINDS))}"
        ) from None
    return factory(material, diameter_m, **params)
