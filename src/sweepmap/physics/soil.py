"""A magnetic (viscous) soil half-space under the double-D head.

Magnetic soils are the main source of ground signal for a CW detector (thesis section 5.1.3,
Novacek et al. 2012 introduction; Ripka et al. 2006). This module gives

* :func:`soil_susceptibility` -- the frequency-dependent susceptibility of a viscous
  (superparamagnetic) soil with a log-uniform distribution of relaxation times;
* :func:`halfspace_emf` -- the RX EMF of the head above a uniform, non-conducting magnetic
  half-space, by the image method;
* :class:`SoilResponseTable` -- that response on a grid of height, pitch and roll, interpolated
  so that the simulator can evaluate many poses quickly;
* :class:`SoilModel` and :func:`soil_signal` -- a heterogeneous, rough soil treated as a local
  half-space under the coil centre.

Time convention ``exp(+i omega t)`` (so a lossy susceptibility has ``Im chi <= 0``); SI volume
susceptibility; lengths in m, angles in rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import RegularGridInterpolator

from sweepmap.conventions import MU0
from sweepmap.physics.head import (
    WINDING_RADIUS_M,
    DoubleDHead,
    _resample,
    detector_output,
)
from sweepmap.rotations import as_matrix, from_euler
from sweepmap.types import HeadConfig

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Integration segment length [m] of the image Neumann integral. The image of the TX is at
#: least ``2 h`` = 40 mm from the RX inside the table's range, where 4 mm midpoint segments are
#: accurate to a few 1e-4 (tested against 1 mm segments).
IMAGE_SEGMENT_M: Final = 4.0e-3

#: Default grid of :class:`SoilResponseTable`.
TABLE_HEIGHT_RANGE_M: Final = (0.02, 0.40)
TABLE_HEIGHTS: Final = 40
TABLE_ANGLE_RANGE: Final = math.radians(30.0)
TABLE_ANGLES: Final = 13

try:
    import numba as _numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _HAVE_NUMBA = False


# --------------------------------------------------------------------------------------------
# Susceptibility
# --------------------------------------------------------------------------------------------


def soil_susceptibility(
    frequency_hz: ArrayLike,
    chi_dc: float,
    delta_chi: float,
    tau_min: float = 1e-8,
    tau_max: float = 1e3,
) -> ComplexArray:
    """Complex susceptibility of a viscous soil (log-uniform relaxation times).

    A population of superparamagnetic grains with Debye relaxation ``1 / (1 + i omega tau)``
    and relaxation times distributed uniformly in ``ln tau`` between ``tau_min`` and ``tau_max``
    (Lee 1984; Dabas et al. 1992) gives, with ``L = ln(tau_max / tau_min)``,

        chi(omega) = chi_inf + delta_chi / L * int dtau / (tau (1 + i omega tau))
                   = chi_dc - delta_chi / L * ln((1 + i omega tau_max) / (1 + i omega tau_min)),

    where ``chi_dc = chi_inf + delta_chi`` is the DC susceptibility and ``delta_chi`` the
    viscous (relaxing) part. For ``1/tau_max << omega << 1/tau_min`` the logarithm is
    ``ln(omega tau_max) + i pi / 2``, so

    * the in-phase part falls by ``delta_chi * ln(10) / L`` per decade of frequency, and
    * the quadrature is frequency-independent, ``Im chi = -(pi / 2) delta_chi / L``, i.e.
      ``-Im chi / Re chi ~ (pi / 2) / L * delta_chi / chi``.

    With the defaults (``L = ln 1e11 = 25.3``), ``delta_chi = 0.4 chi_dc`` gives
    ``Re chi(1 kHz) = 0.75 chi_dc`` and a frequency dependence
    ``chi_fd = (chi(1 kHz) - chi(10 kHz)) / chi(1 kHz)`` of 4.8 % (tested).

    Parameters
    ----------
    frequency_hz : float or array, Hz
    chi_dc : float
        DC (``omega -> 0``) volume susceptibility, SI.
    delta_chi : float
        Relaxing part of the susceptibility (``0 <= delta_chi <= chi_dc`` for a physical
        soil; not enforced).
    tau_min, tau_max : float, s
        Range of relaxation times.

    Returns
    -------
    complex, same shape as ``frequency_hz`` (``Im <= 0`` for ``delta_chi >= 0``)
    """
    if not 0.0 < tau_min < tau_max:
        raise ValueError("need 0 < tau_min < tau_max")
    w = 2.0 * math.pi * np.asarray(frequency_hz, float)
    big_l = math.log(tau_max / tau_min)
    log_ratio = np.log1p(1j * w * tau_max) - np.log1p(1j * w * tau_min)
    return np.asarray(chi_dc - delta_chi / big_l * log_ratio, dtype=complex)


def image_factor(chi: ArrayLike) -> ComplexArray:
    """Image strength ``(mu_r - 1) / (mu_r + 1) = chi / (2 + chi)`` of a magnetic half-space.

    Parameters
    ----------
    chi : complex array
        Volume susceptibility of the half-space.
    """
    c = np.asarray(chi, complex)
    return np.asarray(c / (2.0 + c))


# --------------------------------------------------------------------------------------------
# Image method
# --------------------------------------------------------------------------------------------


def _image_kernel_numpy(
    rot: FloatArray, height: FloatArray, r_r: FloatArray, d_r: FloatArray,
    r_t: FloatArray, d_t: FloatArray, a2: float, out: FloatArray,
) -> None:
    """Neumann sum between the RX and the ground-mirrored TX for each pose (numpy)."""
    mirror = np.array([1.0, 1.0, -1.0])
    for p in range(rot.shape[0]):
        rr = r_r @ rot[p].T
        rr[:, 2] += height[p]
        dr = d_r @ rot[p].T
        rt = r_t @ rot[p].T
        rt[:, 2] += height[p]
        rt = rt * mirror
        dt = (d_t @ rot[p].T) * mirror
        diff = rr[:, None, :] - rt[None, :, :]
        kern = 1.0 / np.sqrt(np.einsum("ijk,ijk->ij", diff, diff) + a2)
        out[p] = float(np.einsum("ik,ij,jk->", dr, kern, dt))


def _image_kernel_impl(
    rot: FloatArray, height: FloatArray, r_r: FloatArray, d_r: FloatArray,
    r_t: FloatArray, d_t: FloatArray, a2: float, out: FloatArray,
) -> None:  # pragma: no cover - compiled by numba
    nr = r_r.shape[0]
    nt = r_t.shape[0]
    rr = np.empty((nr, 3))
    dr = np.empty((nr, 3))
    rt = np.empty((nt, 3))
    dt = np.empty((nt, 3))
    for p in range(rot.shape[0]):
        m = rot[p]
        for i in range(nr):
            for k in range(3):
                rr[i, k] = m[k, 0] * r_r[i, 0] + m[k, 1] * r_r[i, 1] + m[k, 2] * r_r[i, 2]
                dr[i, k] = m[k, 0] * d_r[i, 0] + m[k, 1] * d_r[i, 1] + m[k, 2] * d_r[i, 2]
            rr[i, 2] += height[p]
        for j in range(nt):
            for k in range(3):
                rt[j, k] = m[k, 0] * r_t[j, 0] + m[k, 1] * r_t[j, 1] + m[k, 2] * r_t[j, 2]
                dt[j, k] = m[k, 0] * d_t[j, 0] + m[k, 1] * d_t[j, 1] + m[k, 2] * d_t[j, 2]
            rt[j, 2] = -(rt[j, 2] + height[p])
            dt[j, 2] = -dt[j, 2]
        total = 0.0
        for i in range(nr):
            x, y, z = rr[i, 0], rr[i, 1], rr[i, 2]
            ux, uy, uz = dr[i, 0], dr[i, 1], dr[i, 2]
            s = 0.0
            for j in range(nt):
                ex = x - rt[j, 0]
                ey = y - rt[j, 1]
                ez = z - rt[j, 2]
                s += (ux * dt[j, 0] + uy * dt[j, 1] + uz * dt[j, 2]) / math.sqrt(
                    ex * ex + ey * ey + ez * ez + a2
                )
            total += s
        out[p] = total


_image_kernel: Any
if _HAVE_NUMBA:
    _image_kernel = _numba.njit(cache=True, nogil=True)(_image_kernel_impl)
else:  # pragma: no cover
    _image_kernel = _image_kernel_numpy


def image_mutual_inductance(
    head: DoubleDHead,
    height_m: ArrayLike,
    pitch: ArrayLike = 0.0,
    roll: ArrayLike = 0.0,
    segment_m: float = IMAGE_SEGMENT_M,
    winding_radius_m: float = WINDING_RADIUS_M,
) -> FloatArray:
    """Mutual inductance [H] between the RX and the mirror image of the TX in the ground plane.

    The TX wire path (pose applied: ``from_euler(0, pitch, roll)``, coil centre at
    ``upward = height_m``) is reflected in ``upward = 0`` (``z -> -z`` for positions and for
    the vertical component of the current element) and linked with the RX by the regularised
    Neumann integral of :func:`sweepmap.physics.head.neumann`, turns included. This is the
    response to an image of unit strength; a half-space of susceptibility ``chi`` scales it by
    :func:`image_factor`. As ``height_m -> 0`` (untilted) it tends to the head's own TX-RX
    mutual inductance, i.e. to the null.

    Parameters
    ----------
    head : DoubleDHead
    height_m, pitch, roll : float or arrays (broadcast together), m, rad, rad
        Coil-centre height above the ground plane and tilt (z-y-x Euler, yaw irrelevant).
    segment_m : float, m
        Integration segment length.
    winding_radius_m : float, m
        Kernel regularisation.

    Returns
    -------
    float array of the broadcast shape, H
    """
    h, p, r = np.broadcast_arrays(
        np.asarray(height_m, float), np.asarray(pitch, float), np.asarray(roll, float)
    )
    shape = h.shape
    quat = from_euler(np.zeros(h.size), p.ravel(), r.ravel())
    rot = np.ascontiguousarray(as_matrix(quat).reshape(-1, 3, 3))
    r_r, d_r = _resample(head.rx_vertices_b, segment_m)
    r_t, d_t = _resample(head.tx_vertices_b, segment_m)
    out = np.empty(h.size)
    _image_kernel(
        rot, np.ascontiguousarray(h.ravel()), np.ascontiguousarray(r_r),
        np.ascontiguousarray(d_r), np.ascontiguousarray(r_t), np.ascontiguousarray(d_t),
        float(winding_radius_m**2), out,
    )
    cfg = head.config
    return (MU0 / (4.0 * math.pi) * cfg.tx_turns * cfg.rx_turns * out).reshape(shape)


def halfspace_emf(
    head: DoubleDHead,
    height_m: ArrayLike,
    pitch: ArrayLike,
    roll: ArrayLike,
    chi: ArrayLike,
) -> ComplexArray:
    """RX EMF [V] of the head above a uniform, non-conducting magnetic half-space.

    Quasi-static image method: above a half-space of relative permeability ``mu_r`` the field
    of the TX is its free-space field plus that of its mirror image in the ground plane carrying
    ``(mu_r - 1) / (mu_r + 1) = chi / (2 + chi)`` times the TX current (exact in magnetostatics
    for a planar interface; soil conductivity is neglected). The image field linked with the RX
    gives ``EMF = -i omega I_T chi / (2 + chi) M_img`` with ``M_img`` from
    :func:`image_mutual_inductance`. To first order in ``chi`` this equals the Born volume
    integral ``-i omega mu0 I_T chi int_{ground} h_T . h_R dV`` (tested).

    Parameters
    ----------
    head : DoubleDHead
    height_m : float or array, m
        Coil-centre height above the ground plane (``upward = 0``).
    pitch, roll : float or arrays, rad
        Head tilt (z-y-x Euler; positive pitch lowers the nose).
    chi : complex or array
        Volume susceptibility of the half-space.

    Returns
    -------
    complex array of the broadcast shape, V
    """
    m_img = image_mutual_inductance(head, height_m, pitch, roll)
    k = image_factor(chi)
    return np.asarray(-1j * head.omega * head.config.tx_current_a * k * m_img)


# --------------------------------------------------------------------------------------------
# Response table
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SoilResponseTable:
    """Unit-susceptibility half-space response of one head at one frequency, on a pose grid.

    ``unit_emf`` is ``d EMF / d chi`` at ``chi -> 0``, i.e. ``-i omega I_T M_img / 2``
    (:func:`halfspace_emf`); the table interpolates ``M_img`` (real) linearly in
    ``(ln height, pitch, roll)``. With the default grid (40 heights log-spaced over
    0.02-0.40 m, pitch and roll every 5 deg over +-30 deg) the interpolation error, relative to
    the local value or to 5 % of the table's peak where the response passes through zero, is
    below 1 % (measured 0.75 %, median 0.2 %) at random poses with the coil at least 20 mm above
    the ground (tested); cubic interpolation was no better there (it rings next to the
    unphysical low, steep poses) and 4 times slower. Heights below the grid (including negative
    local heights on a rough surface) are clipped to its lowest node; above it the response is
    extrapolated as a power law fitted to the two highest nodes; angles are clipped to the
    grid. Building the default table takes about 1 s with numba.

    Build with :meth:`build`. Poses where the tilted coil dips below the ground plane
    (height < radius * sin(tilt)) are unphysical: the table holds the regularised integral
    there, which the simulator should not need.

    Attributes
    ----------
    head : DoubleDHead
    frequency_hz : float, Hz
    heights : (H,) float, m
    pitches, rolls : (P,), (R,) float, rad
    m_img : (H, P, R) float, H -- :func:`image_mutual_inductance` on the grid.
    """

    head: DoubleDHead
    frequency_hz: float
    heights: FloatArray
    pitches: FloatArray
    rolls: FloatArray
    m_img: FloatArray
    _interp: RegularGridInterpolator = field(repr=False, compare=False)
    _tail_exponent: float = field(repr=False, compare=False)

    @classmethod
    def build(
        cls,
        head: DoubleDHead,
        frequency_hz: float | None = None,
        heights: ArrayLike | None = None,
        pitches: ArrayLike | None = None,
        rolls: ArrayLike | None = None,
    ) -> SoilResponseTable:
        """Compute the table (about 0.5 s with numba for the default grid).

        Parameters
        ----------
        head : DoubleDHead
        frequency_hz : float, optional
            Default ``head.config.frequency_hz``.
        heights : (H,) float, m, optional
            Increasing; default :data:`TABLE_HEIGHTS` log-spaced nodes over
            :data:`TABLE_HEIGHT_RANGE_M`.
        pitches, rolls : (P,), (R,) float, rad, optional
            Increasing; default :data:`TABLE_ANGLES` nodes over +-:data:`TABLE_ANGLE_RANGE`.
        """
        f = head.config.frequency_hz if frequency_hz is None else float(frequency_hz)
        hs = (
            np.geomspace(*TABLE_HEIGHT_RANGE_M, TABLE_HEIGHTS)
            if heights is None
            else np.asarray(heights, float)
        )
        ang = np.linspace(-TABLE_ANGLE_RANGE, TABLE_ANGLE_RANGE, TABLE_ANGLES)
        ps = ang if pitches is None else np.asarray(pitches, float)
        rs = ang if rolls is None else np.asarray(rolls, float)
        hh, pp, rr = np.meshgrid(hs, ps, rs, indexing="ij")
        m = image_mutual_inductance(head, hh, pp, rr)
        interp = RegularGridInterpolator((np.log(hs), ps, rs), m, method="linear")
        tail = m[-2:, :, :][:, len(ps) // 2, len(rs) // 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            expo = float(np.log(tail[1] / tail[0]) / np.log(hs[-1] / hs[-2]))
        if not np.isfinite(expo):
            expo = -3.0
        return cls(head, f, hs, ps, rs, m, interp, expo)

    @classmethod
    def for_head(cls, head: DoubleDHead) -> SoilResponseTable:
        """The default-grid table of a head, computed once per head configuration.

        Heads built from equal :class:`~sweepmap.types.HeadConfig` are identical (the model is
        deterministic), so the table is cached on the configuration: the simulator and the
        ground balance of every session with that head share it.
        """
        return _table_for_config(head.config, head)

    @property
    def omega(self) -> float:
        """Angular frequency [rad/s]."""
        return 2.0 * math.pi * self.frequency_hz

    def image_inductance(
        self, height_m: ArrayLike, pitch: ArrayLike, roll: ArrayLike
    ) -> FloatArray:
        """Interpolated :func:`image_mutual_inductance` [H] (broadcast shapes)."""
        h, p, r = np.broadcast_arrays(
            np.asarray(height_m, float), np.asarray(pitch, float), np.asarray(roll, float)
        )
        hc = np.clip(h, self.heights[0], self.heights[-1])
        pts = np.stack(
            [
                np.log(hc).ravel(),
                np.clip(p, self.pitches[0], self.pitches[-1]).ravel(),
                np.clip(r, self.rolls[0], self.rolls[-1]).ravel(),
            ],
            axis=1,
        )
        out = self._interp(pts).reshape(h.shape)
        above = h > self.heights[-1]
        if np.any(above):
            ratio = np.maximum(h, self.heights[-1]) / self.heights[-1]
            out = np.where(above, out * ratio**self._tail_exponent, out)
        return np.asarray(out)

    def unit_emf(self, height_m: ArrayLike, pitch: ArrayLike, roll: ArrayLike) -> ComplexArray:
        """``d EMF / d chi`` at ``chi -> 0`` [V per unit chi]: ``-i omega I_T M_img / 2``."""
        m = self.image_inductance(height_m, pitch, roll)
        return np.asarray(-0.5j * self.omega * self.head.config.tx_current_a * m)

    def emf(
        self, chi: ArrayLike, height_m: ArrayLike, pitch: ArrayLike, roll: ArrayLike
    ) -> ComplexArray:
        """Half-space EMF [V] for susceptibility ``chi``: ``unit_emf * 2 chi / (2 + chi)``."""
        return np.asarray(2.0 * image_factor(chi) * self.unit_emf(height_m, pitch, roll))


_TABLES: dict[HeadConfig, SoilResponseTable] = {}


def _table_for_config(config: HeadConfig, head: DoubleDHead) -> SoilResponseTable:
    if config not in _TABLES:
        if len(_TABLES) >= 8:
            _TABLES.pop(next(iter(_TABLES)))
        _TABLES[config] = SoilResponseTable.build(head)
    return _TABLES[config]


# --------------------------------------------------------------------------------------------
# Heterogeneous soil
# --------------------------------------------------------------------------------------------

_N_MODES: Final = 64


@dataclass(frozen=True)
class SoilModel:
    """A viscous magnetic soil with smooth lateral heterogeneity and a rough surface.

    Attributes
    ----------
    chi_dc, delta_chi : float
        DC and relaxing susceptibility, SI (:func:`soil_susceptibility`). The defaults
        (1e-3, 4e-4) are a moderately magnetic soil: ``chi(8.17 kHz) = 7.2e-4 - 2.5e-5 i``,
        4.8 % frequency dependence per decade.
    tau_min, tau_max : float, s
    heterogeneity_sd : float
        Relative standard deviation of the local susceptibility.
    correlation_length_m : float, m
        Correlation length ``L`` of the heterogeneity (Gaussian covariance
        ``exp(-r^2 / (2 L^2))``).
    roughness_sd_m : float, m
        Standard deviation of the surface height about ``upward = 0``.
    roughness_length_m : float, m
        Correlation length of the surface height (Gaussian covariance).
    seed : int
        Seed of both random fields.
    """

    chi_dc: float = 1e-3
    delta_chi: float = 4e-4
    tau_min: float = 1e-8
    tau_max: float = 1e3
    heterogeneity_sd: float = 0.1
    correlation_length_m: float = 0.5
    roughness_sd_m: float = 0.01
    roughness_length_m: float = 0.3
    seed: int = 0

    def susceptibility(self, frequency_hz: ArrayLike) -> ComplexArray:
        """Mean complex susceptibility at a frequency (:func:`soil_susceptibility`)."""
        return soil_susceptibility(
            frequency_hz, self.chi_dc, self.delta_chi, self.tau_min, self.tau_max
        )

    def heterogeneity(self, easting: ArrayLike, northing: ArrayLike) -> FloatArray:
        """Relative susceptibility perturbation at site points (mean 0, sd heterogeneity_sd)."""
        return random_field(
            easting, northing, self.heterogeneity_sd, self.correlation_length_m, self.seed, 0
        )

    def surface(self, easting: ArrayLike, northing: ArrayLike) -> FloatArray:
        """Surface height [m] above ``upward = 0`` at site points (sd roughness_sd_m)."""
        return random_field(
            easting, northing, self.roughness_sd_m, self.roughness_length_m, self.seed, 1
        )


def random_field(
    easting: ArrayLike,
    northing: ArrayLike,
    sd: float,
    length_m: float,
    seed: int,
    stream: int,
    n_modes: int = _N_MODES,
) -> FloatArray:
    """Smooth stationary random field by random Fourier modes (spectral method).

    ``f(r) = sd * sqrt(2 / J) * sum_j cos(k_j . r + phi_j)`` with wavevectors ``k_j`` drawn from
    ``N(0, I / L^2)`` and phases ``phi_j`` uniform: mean 0, variance ``sd^2``, covariance
    ``sd^2 exp(-|r|^2 / (2 L^2))``; approximately Gaussian for large ``J``. The wavenumbers
    ``|k_j|`` are stratified (one per ``1/J`` quantile of their Rayleigh distribution, random
    directions), which reproduces the covariance of a single realisation much better than
    independent draws. Deterministic in ``(seed, stream)``.

    Parameters
    ----------
    easting, northing : float arrays (broadcast), m
    sd : float
        Standard deviation (0 gives zeros).
    length_m : float, m
        Correlation length ``L``.
    seed, stream : int
        Random seed and an independent stream number.
    n_modes : int
        Number of Fourier modes ``J``.

    Returns
    -------
    float array of the broadcast shape
    """
    e, n = np.broadcast_arrays(np.asarray(easting, float), np.asarray(northing, float))
    if sd == 0.0:
        return np.zeros(e.shape)
    rng = np.random.default_rng([int(seed), int(stream)])
    u = (np.arange(n_modes) + rng.uniform(size=n_modes)) / n_modes
    kmag = np.sqrt(-2.0 * np.log1p(-u)) / length_m  # Rayleigh quantiles
    theta = rng.uniform(0.0, 2.0 * math.pi, size=n_modes)
    k = np.stack([kmag * np.cos(theta), kmag * np.sin(theta)], axis=1)
    phi = rng.uniform(0.0, 2.0 * math.pi, size=n_modes)
    arg = e[..., None] * k[:, 0] + n[..., None] * k[:, 1] + phi
    return np.asarray(sd * math.sqrt(2.0 / n_modes) * np.cos(arg).sum(axis=-1))


def soil_signal(
    table: SoilResponseTable,
    model: SoilModel,
    easting: ArrayLike,
    northing: ArrayLike,
    height: ArrayLike,
    pitch: ArrayLike,
    roll: ArrayLike,
) -> ComplexArray:
    """Detector output [V] of a heterogeneous, rough soil: a local half-space under the head.

    At each pose the soil is replaced by a uniform half-space whose susceptibility is the local
    value under the coil centre, ``chi(f) * max(0, 1 + heterogeneity(e, n))``, and whose
    surface is at the local surface height ``surface(e, n)``, so that the coil's height above
    it is ``height - surface(e, n)``; the response is :meth:`SoilResponseTable.emf` through
    :func:`sweepmap.physics.head.detector_output`.

    Limits of this local-half-space approximation: it holds when the correlation lengths are
    long compared with the head's footprint (a few tenths of a metre) and the height; it
    ignores the lateral averaging of shorter-scale heterogeneity over the footprint (which
    would smooth the signal), the local slope of the surface (which acts like an extra
    pitch/roll of the head relative to the ground), and soil conductivity.

    Parameters
    ----------
    table : SoilResponseTable
    model : SoilModel
    easting, northing : float arrays, m
        Site position of the coil centre.
    height : float array, m
        Coil-centre ``upward`` coordinate (height above the mean ground).
    pitch, roll : float arrays, rad
        Head tilt.

    Returns
    -------
    complex array of the broadcast shape, V
    """
    e, n, h, p, r = np.broadcast_arrays(
        *(np.asarray(a, float) for a in (easting, northing, height, pitch, roll))
    )
    chi0 = model.susceptibility(table.frequency_hz)
    chi = chi0 * np.maximum(0.0, 1.0 + model.heterogeneity(e, n))
    h_local = h - model.surface(e, n)
    return detector_output(table.head, table.emf(chi, h_local, p, r))


def born_halfspace_emf(
    head: DoubleDHead, height_m: float, chi: complex, n_nodes: int = 48
) -> complex:
    """First-order (Born) RX EMF [V] of an untilted head above a magnetic half-space.

    ``EMF = -i omega mu0 I_T chi int_{z < -height} h_T . h_R dV`` in body axes, by
    Gauss-Legendre quadrature on ``x = a tan(u)``, ``y = a tan(v)``,
    ``z = -height - a tan(w)`` (``a`` = the D radius), which maps the half-space to a box.
    A check of :func:`halfspace_emf`; too slow for the simulator.

    Parameters
    ----------
    head : DoubleDHead
    height_m : float, m
    chi : complex
    n_nodes : int
        Quadrature nodes per axis.
    """
    from sweepmap.physics.head import coil_fields_b

    a = 0.5 * head.config.diameter_m
    u, wu = np.polynomial.legendre.leggauss(n_nodes)
    th = 0.5 * math.pi * 0.5 * (u + 1.0) * 0.999999  # (0, pi/2)
    wth = wu * 0.5 * math.pi * 0.5 * 0.999999
    xs_pos = a * np.tan(th)
    wx_pos = wth * a / np.cos(th) ** 2
    xs = np.concatenate([-xs_pos, xs_pos])
    wx = np.concatenate([wx_pos, wx_pos])
    zs = -height_m - xs_pos
    wz = wx_pos
    xx, yy, zz = np.meshgrid(xs, xs, zs, indexing="ij")
    ww = wx[:, None, None] * wx[None, :, None] * wz[None, None, :]
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
    h_t, h_r = coil_fields_b(head, pts)
    integral = float(np.sum(ww.ravel() * np.einsum("ni,ni->n", h_t, h_r)))
    return complex(-1j * head.omega * MU0 * head.config.tx_current_a * chi * integral)
