"""The double-D search head of a CW eddy-current detector (thesis section 4.1).

The ATMID head (thesis Fig. 4.1) carries two D-shaped coils side by side: a transmitter (TX,
17 turns) and a receiver (RX, about 190 turns) whose overlap is set so that the mutual
inductance between them vanishes (the "null"). An object below the head, magnetised by the TX
field, unbalances the null; the RX EMF is (thesis section 4.1, ``V_R = -j omega M I_T``)

    EMF = -i omega mu0 I_T  h_R . M . h_T,

with ``h_T``, ``h_R`` the fields of the two coils per ampere of coil current (turns included)
at the object, and ``M`` the object's magnetic polarisability tensor [m^3] (dipole moment per
applied field, ``m = M H``), by reciprocity. Time convention ``exp(+i omega t)``.

Geometry (body frame, :mod:`sweepmap.conventions`): origin at the coil centre in the coil
plane, x forward, y left, z up. Each D is a semicircle of radius ``diameter_m / 2`` closed by
its chord; the chords are parallel to ``HeadConfig.chord_axis``; the TX arc bulges towards
``tx_side``, the RX arc towards ``rx_side``. The two D's overlap by ``overlap`` across the chord
axis: each chord is shifted past the centre line by ``overlap / 2``, so the overlap strip
(the head's sensitive zone) is centred on the chord axis and the coil centre is the centre of
the overlap region.

Winding senses: the TX is wound counter-clockwise seen from +z (above), i.e. its magnetic moment
points up (+z). The RX is wound in the *same* sense (counter-clockwise seen from above). With
that choice the vertical components of the two fields are both upward under the overlap strip,
so their product -- the coupling of a flat, vertically polarised object such as an aluminium
disc -- is positive at every depth there, and the full coupling ``h_R . h_T`` straight below
the coil centre is positive at all depths beyond ``NEAR_FIELD_REVERSAL_DEPTH_M`` (65 mm for the
default head): a small lossless permeable object (``chi`` real, positive) straight below the
coil centre at any working depth reads positive real through :func:`detector_output`, as
:data:`sweepmap.conventions.DETECTOR_SIGN_NOTE` requires (thesis section 5.1.1, Figs 5.1-5.2).
Closer than that the horizontal (y) components of the two fields, which point in opposite
directions under the overlap strip and grow fastest near the two chords, win and the coupling of
an isotropic object below the centre reverses sign; a flat *permeable* disc, polarised mostly
in its plane, reads negative below the centre down to larger depths (tested in
tests/test_imprint_realism.py). With both coils wound in the same sense the mutual inductance of
two adjacent D's is negative (return flux) and grows positive with the overlap; the null is
where it crosses zero, at an overlap of 18.6 mm for the default 280 mm head (``a_w`` = 2 mm;
17.8 mm with 1 mm, 19.6 mm with 4 mm).

Mutual inductance (:func:`mutual_inductance`) is the Neumann double line integral over the
discretised wire paths with the regularised kernel ``1 / sqrt(|r|^2 + a_w^2)``; ``a_w`` =
:data:`WINDING_RADIUS_M` = 2 mm stands for the radius of a winding bundle (17 or 190 turns of
thin wire), which keeps the integral finite where the wires of the two coils cross or run
parallel within millimetres of each other. Fields (:func:`coil_fields_b`) are exact Biot-Savart
fields of the polylines (straight segments, thin wire); the semicircular arc is a polygon of
:data:`ARC_SEGMENTS` chords (sagitta 10 um for the ATMID head), the flat side one segment.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from sweepmap.conventions import MU0
from sweepmap.types import HeadConfig

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Detector output [V] per volt of ``i * EMF_rx``. Fitted in tests/test_imprint_realism.py to
#: Table I of Novacek et al. 2013 (thesis section 5.1.4): imprint amplitude of the three-
#: aluminium-disc marker (20 mm pitch, disc tops to the coil plane) at vertical distances
#: 65-165 mm, one least-squares factor in log amplitude for the default head geometry
#: (fitted 1.0926e4). The fit leaves +53 % at 65 mm and -23 % at 114 mm (the test of the 30 %
#: criterion is an expected failure). Mirrored in ``types.HeadConfig.gain``.
DEFAULT_GAIN: Final = 1.093e4

#: Depth [m] below the coil centre of the default head above which the coupling ``h_R . h_T``
#: of an isotropic object is positive (it is negative closer; see the module docstring).
NEAR_FIELD_REVERSAL_DEPTH_M: Final = 0.065

#: Radius of a winding bundle [m] used to regularise the Neumann kernel (see module docstring).
WINDING_RADIUS_M: Final = 2.0e-3

#: Number of straight segments approximating each semicircular arc in the field polylines.
ARC_SEGMENTS: Final = 128

#: Target segment length [m] of the resampled wire paths in the Neumann integral (a fraction of
#: ``WINDING_RADIUS_M`` so that the regularised kernel is resolved).
NEUMANN_SEGMENT_M: Final = 1.0e-3

_AXES: Final = {"x": 0, "y": 1}

try:  # numba is optional: the numpy fallback gives the same fields about 70 times slower
    import numba as _numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    _HAVE_NUMBA = False


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DoubleDHead:
    """A double-D search head, built by :func:`build_head`.

    Attributes
    ----------
    config : HeadConfig
        The configuration it was built from.
    overlap_m : float, m
        Overlap of the two D's across the chord axis (computed for the null when
        ``config.overlap_m`` is None).
    tx_vertices_b, rx_vertices_b : (K, 3) float, m
        Closed polylines (last vertex = first) of the TX and RX wire paths in body axes, in the
        winding sense of the current (both counter-clockwise seen from +z).
    """

    config: HeadConfig
    overlap_m: float
    tx_vertices_b: FloatArray
    rx_vertices_b: FloatArray

    @property
    def omega(self) -> float:
        """Angular frequency ``2 pi frequency_hz`` [rad/s]."""
        return 2.0 * math.pi * self.config.frequency_hz


def _side(side: str) -> tuple[int, float]:
    """Axis index and sign of a half-plane name such as "+y"."""
    if len(side) != 2 or side[0] not in "+-" or side[1] not in _AXES:
        raise ValueError(f"head side {side!r} is not one of +x, -x, +y, -y")
    return _AXES[side[1]], (1.0 if side[0] == "+" else -1.0)


def _d_vertices(
    radius: float, shift: float, bulge: float, n_arc: int
) -> FloatArray:
    """Closed D polyline in canonical (s, t) coordinates: chord along s at t = -bulge*shift,
    arc bulging towards ``bulge`` * t (the caller fixes the winding sense)."""
    phi = np.linspace(0.0, math.pi, n_arc + 1)
    t0 = -bulge * shift
    s = radius * np.cos(phi)
    t = t0 + bulge * radius * np.sin(phi)
    # arc from (+R, t0) over the bulge to (-R, t0), then the chord back to (+R, t0)
    pts = np.stack([s, t], axis=1)
    return np.vstack([pts, pts[:1]])


def _signed_area_z(vertices: FloatArray) -> float:
    """Signed area of a closed polyline projected on the x-y plane (> 0 counter-clockwise)."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def head_vertices(
    config: HeadConfig, overlap_m: float, n_arc: int = ARC_SEGMENTS
) -> tuple[FloatArray, FloatArray]:
    """TX and RX wire polylines of a double-D head with a given overlap.

    Parameters
    ----------
    config : HeadConfig
        Diameter, sides and chord axis are used.
    overlap_m : float, m
        Overlap of the two D's across the chord axis.
    n_arc : int
        Straight segments per semicircular arc.

    Returns
    -------
    tx, rx : (n_arc + 2, 3) float, m
        Closed polylines in body axes (z = 0), both counter-clockwise seen from +z.
    """
    if config.kind != "double-d":
        raise ValueError(f"head kind {config.kind!r} is not 'double-d'")
    chord = _AXES.get(config.chord_axis)
    if chord is None:
        raise ValueError(f"chord_axis {config.chord_axis!r} is not 'x' or 'y'")
    tx_axis, tx_sign = _side(config.tx_side)
    rx_axis, rx_sign = _side(config.rx_side)
    if tx_axis == chord or rx_axis != tx_axis or rx_sign != -tx_sign:
        raise ValueError(
            f"tx_side {config.tx_side!r} and rx_side {config.rx_side!r} must be opposite "
            f"half-planes across chord_axis {config.chord_axis!r}"
        )
    radius = 0.5 * config.diameter_m
    out = []
    for sign in (tx_sign, rx_sign):
        st = _d_vertices(radius, 0.5 * overlap_m, sign, n_arc)
        v = np.zeros((st.shape[0], 3))
        v[:, chord] = st[:, 0]
        v[:, tx_axis] = st[:, 1]
        if _signed_area_z(v) < 0:
            v = v[::-1].copy()
        out.append(v)
    return out[0], out[1]


def _resample(vertices: FloatArray, seg_m: float) -> tuple[FloatArray, FloatArray]:
    """Midpoints (M, 3) and segment vectors (M, 3) of a polyline cut into pieces <= seg_m."""
    mids, dls = [], []
    for a, b in itertools.pairwise(vertices):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / seg_m))
        u = (np.arange(n) + 0.5) / n
        mids.append(a + u[:, None] * (b - a))
        dls.append(np.broadcast_to((b - a) / n, (n, 3)))
    return np.vstack(mids), np.vstack(dls)


def neumann(
    vertices_1: FloatArray,
    vertices_2: FloatArray,
    winding_radius_m: float = WINDING_RADIUS_M,
    segment_m: float = NEUMANN_SEGMENT_M,
) -> float:
    """Neumann mutual inductance of two single-turn closed polylines [H].

    ``M = mu0 / (4 pi) * sum_ij dl_i . dl_j / sqrt(|r_i - r_j|^2 + a_w^2)`` (midpoint rule on
    segments no longer than ``segment_m``).

    Parameters
    ----------
    vertices_1, vertices_2 : (K, 3) float, m
        Closed polylines (last vertex = first).
    winding_radius_m : float, m
        Kernel regularisation ``a_w`` (winding-bundle radius).
    segment_m : float, m
        Longest integration segment.
    """
    r1, d1 = _resample(np.asarray(vertices_1, float), segment_m)
    r2, d2 = _resample(np.asarray(vertices_2, float), segment_m)
    a2 = winding_radius_m**2
    total = 0.0
    step = max(1, 2_000_000 // max(1, r2.shape[0]))
    for i0 in range(0, r1.shape[0], step):
        rr = r1[i0 : i0 + step, None, :] - r2[None, :, :]
        kern = 1.0 / np.sqrt(np.einsum("ijk,ijk->ij", rr, rr) + a2)
        total += float(np.einsum("ik,ij,jk->", d1[i0 : i0 + step], kern, d2))
    return MU0 / (4.0 * math.pi) * total


def mutual_inductance(
    config: HeadConfig,
    overlap_m: float,
    winding_radius_m: float = WINDING_RADIUS_M,
    segment_m: float = NEUMANN_SEGMENT_M,
    n_arc: int = ARC_SEGMENTS,
) -> float:
    """TX-RX mutual inductance [H] of a double-D head (turns included) at a given overlap.

    Neumann double line integral with the regularised kernel (see :func:`neumann`) over the
    wire paths of :func:`head_vertices`, times ``tx_turns * rx_turns`` (thesis section 4.1:
    the head is built for ``M`` as close to zero as possible).

    Parameters
    ----------
    config : HeadConfig
    overlap_m : float, m
    winding_radius_m : float, m
        Kernel regularisation (winding-bundle radius), default :data:`WINDING_RADIUS_M`.
    segment_m : float, m
        Integration segment length, default :data:`NEUMANN_SEGMENT_M`.
    n_arc : int
        Polygon segments per arc.
    """
    tx, rx = head_vertices(config, overlap_m, n_arc)
    return config.tx_turns * config.rx_turns * neumann(tx, rx, winding_radius_m, segment_m)


def null_overlap(
    config: HeadConfig,
    winding_radius_m: float = WINDING_RADIUS_M,
    segment_m: float = NEUMANN_SEGMENT_M,
    n_arc: int = ARC_SEGMENTS,
    xtol: float = 1e-6,
) -> float:
    """Overlap [m] at which the TX-RX mutual inductance vanishes (the null).

    Brent's root search of :func:`mutual_inductance` between an overlap of 2 % and 90 % of the
    D radius (the mutual inductance is negative for adjacent D's and positive when the chords
    reach far into the other D). For the default ATMID head (280 mm D's) the null is at
    18.6 mm with ``a_w`` = 2 mm (converged to 1 um in the segment length at 1 mm).

    Parameters
    ----------
    config : HeadConfig
    winding_radius_m, segment_m, n_arc
        As in :func:`mutual_inductance`.
    xtol : float, m
        Absolute tolerance of the overlap.
    """
    radius = 0.5 * config.diameter_m

    def f(ov: float) -> float:
        return mutual_inductance(config, ov, winding_radius_m, segment_m, n_arc)

    return float(brentq(f, 0.02 * radius, 0.9 * radius, xtol=xtol))


def build_head(config: HeadConfig | None = None) -> DoubleDHead:
    """Build a :class:`DoubleDHead` from its configuration.

    Parameters
    ----------
    config : HeadConfig, optional
        Defaults to ``HeadConfig()`` (the ATMID head). ``overlap_m`` None is replaced by
        :func:`null_overlap`.
    """
    config = HeadConfig() if config is None else config
    overlap = null_overlap(config) if config.overlap_m is None else float(config.overlap_m)
    tx, rx = head_vertices(config, overlap)
    return DoubleDHead(config=config, overlap_m=overlap, tx_vertices_b=tx, rx_vertices_b=rx)


def at_frequency(head: DoubleDHead, frequency_hz: float) -> DoubleDHead:
    """The same head (geometry, gain, phase offset, current) driven at another carrier.

    A multi-tone detector (thesis section 5.1.2) reads every carrier through the same coils;
    only ``frequency_hz`` (hence ``omega`` and the objects' response) changes. The gain and
    phase offset are taken as carrier-independent, as the session format states no
    per-carrier values.

    Parameters
    ----------
    head : DoubleDHead
    frequency_hz : float, Hz (> 0)
    """
    if not frequency_hz > 0.0:
        raise ValueError(f"frequency_hz must be > 0, got {frequency_hz}")
    return dataclasses.replace(
        head, config=dataclasses.replace(head.config, frequency_hz=float(frequency_hz))
    )


# --------------------------------------------------------------------------------------------
# Biot-Savart fields
# --------------------------------------------------------------------------------------------

_CHUNK: Final = 512


def _bs_python(
    px: FloatArray, py: FloatArray, pz: FloatArray,
    vx: FloatArray, vy: FloatArray, vz: FloatArray, out: FloatArray,
) -> None:
    """Sum over segments of ``(a x b)(|a|+|b|) / (|a||b|(|a||b| + a.b))`` for all points,
    a, b the segment ends relative to the point; accumulated into ``out`` (3, N)."""
    n = px.size
    k = vx.size
    for c0 in range(0, n, _CHUNK):
        c1 = min(c0 + _CHUNK, n)
        x, y, z = px[c0:c1], py[c0:c1], pz[c0:c1]
        hx = np.zeros(c1 - c0)
        hy = np.zeros(c1 - c0)
        hz = np.zeros(c1 - c0)
        ax, ay, az = vx[0] - x, vy[0] - y, vz[0] - z
        na = np.sqrt(ax * ax + ay * ay + az * az)
        for j in range(1, k):
            bx, by, bz = vx[j] - x, vy[j] - y, vz[j] - z
            nb = np.sqrt(bx * bx + by * by + bz * bz)
            den = na * nb * (na * nb + ax * bx + ay * by + az * bz) + 1e-30
            f = (na + nb) / den
            hx += f * (ay * bz - az * by)
            hy += f * (az * bx - ax * bz)
            hz += f * (ax * by - ay * bx)
            ax, ay, az, na = bx, by, bz, nb
        out[0, c0:c1] += hx
        out[1, c0:c1] += hy
        out[2, c0:c1] += hz


def _bs_numba_impl(
    px: FloatArray, py: FloatArray, pz: FloatArray,
    vx: FloatArray, vy: FloatArray, vz: FloatArray, out: FloatArray,
) -> None:  # pragma: no cover - compiled by numba
    # one point at a time, segments inner with scalar accumulators; the tail of
    # _bs_block_impl, whose lanes do exactly these operations in this order
    n = px.size
    k = vx.size
    for i in range(n):
        x = px[i]
        y = py[i]
        z = pz[i]
        ax = vx[0] - x
        ay = vy[0] - y
        az = vz[0] - z
        na = math.sqrt(ax * ax + ay * ay + az * az)
        hx = 0.0
        hy = 0.0
        hz = 0.0
        for j in range(1, k):
            bx = vx[j] - x
            by = vy[j] - y
            bz = vz[j] - z
            nb = math.sqrt(bx * bx + by * by + bz * bz)
            nn = na * nb
            f = (na + nb) / (nn * (nn + ax * bx + ay * by + az * bz) + 1e-30)
            hx += f * (ay * bz - az * by)
            hy += f * (az * bx - ax * bz)
            hz += f * (ax * by - ay * bx)
            ax = bx
            ay = by
            az = bz
            na = nb
        out[0, i] += hx
        out[1, i] += hy
        out[2, i] += hz


#: Points per block of the compiled Biot-Savart kernel (SIMD lanes x unrolling; measured on
#: an AMD EPYC: 16 and 24 equally fast, 8 and 12 not vectorised as well).
_BS_BLOCK: Final = 16


def _bs_block_impl(
    px: FloatArray, py: FloatArray, pz: FloatArray,
    vx: FloatArray, vy: FloatArray, vz: FloatArray, out: FloatArray,
) -> None:  # pragma: no cover - compiled by numba
    # Blocks of _BS_BLOCK points, segments outer, the block's points innermost: the points are
    # independent, so the compiler vectorises across them (the one-point loop cannot be: its
    # segment-to-segment carry is serial). Each lane does the one-point kernel's operations in
    # the same order, without fused multiply-adds, so the result is the same to the bit. One
    # work array (not ten) lets the compiler prove its rows do not alias. About 0.65 ns per
    # point and segment on one core of an AMD EPYC, 7x the one-point kernel.
    n = px.size
    k = vx.size
    w = np.empty((10, _BS_BLOCK))  # x, y, z, a_x, a_y, a_z, |a|, h_x, h_y, h_z
    n_full = n - n % _BS_BLOCK
    for i0 in range(0, n_full, _BS_BLOCK):
        for p in range(_BS_BLOCK):
            w[0, p] = px[i0 + p]
            w[1, p] = py[i0 + p]
            w[2, p] = pz[i0 + p]
            w[3, p] = vx[0] - w[0, p]
            w[4, p] = vy[0] - w[1, p]
            w[5, p] = vz[0] - w[2, p]
            w[6, p] = math.sqrt(w[3, p] * w[3, p] + w[4, p] * w[4, p] + w[5, p] * w[5, p])
            w[7, p] = 0.0
            w[8, p] = 0.0
            w[9, p] = 0.0
        for j in range(1, k):
            wx = vx[j]
            wy = vy[j]
            wz = vz[j]
            for p in range(_BS_BLOCK):
                bx = wx - w[0, p]
                by = wy - w[1, p]
                bz = wz - w[2, p]
                nb = math.sqrt(bx * bx + by * by + bz * bz)
                ax = w[3, p]
                ay = w[4, p]
                az = w[5, p]
                na = w[6, p]
                nn = na * nb
                f = (na + nb) / (nn * (nn + ax * bx + ay * by + az * bz) + 1e-30)
                w[7, p] += f * (ay * bz - az * by)
                w[8, p] += f * (az * bx - ax * bz)
                w[9, p] += f * (ax * by - ay * bx)
                w[3, p] = bx
                w[4, p] = by
                w[5, p] = bz
                w[6, p] = nb
        for p in range(_BS_BLOCK):
            out[0, i0 + p] += w[7, p]
            out[1, i0 + p] += w[8, p]
            out[2, i0 + p] += w[9, p]
    if n_full < n:
        _bs_point_kernel(
            px[n_full:], py[n_full:], pz[n_full:], vx, vy, vz, out[:, n_full:]
        )


_bs_kernel: Any
_bs_point_kernel: Any
if _HAVE_NUMBA:
    _bs_point_kernel = _numba.njit(cache=True, nogil=True, error_model="numpy")(
        _bs_numba_impl
    )
    _bs_kernel = _numba.njit(cache=True, nogil=True, error_model="numpy")(_bs_block_impl)
else:  # pragma: no cover
    _bs_point_kernel = _bs_python
    _bs_kernel = _bs_python


def polyline_field(
    vertices: ArrayLike, points: ArrayLike, current: float = 1.0, use_numba: bool = True
) -> FloatArray:
    """Biot-Savart magnetic field H [A/m] of a thin-wire closed polyline.

    Exact for straight segments: ``H = I/(4 pi) sum (a x b)(|a|+|b|) / (|a||b|(|a||b|+a.b))``
    with ``a``, ``b`` the segment ends relative to the field point. Points on a wire get a
    finite (meaningless) value.

    Parameters
    ----------
    vertices : (K, 3) float, m
        Polyline in the direction of the current.
    points : (N, 3) or (3,) float, m
        Field points, same frame.
    current : float, A
        Current (times turns).
    use_numba : bool
        Use the compiled kernel when numba is installed.

    Returns
    -------
    (N, 3) or (3,) float, A/m
    """
    v = np.ascontiguousarray(np.asarray(vertices, float).T)
    p = np.asarray(points, float)
    single = p.ndim == 1
    pt = np.ascontiguousarray(np.atleast_2d(p).T)
    out = np.zeros_like(pt)
    kernel = _bs_kernel if use_numba else _bs_python
    kernel(pt[0], pt[1], pt[2], v[0], v[1], v[2], out)
    h = out.T * (current / (4.0 * math.pi))
    return h[0] if single else h


def coil_fields_b(head: DoubleDHead, points_b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Fields of the TX and RX coils per ampere of coil current at points in body axes.

    Parameters
    ----------
    head : DoubleDHead
    points_b : (N, 3) float, m
        Field points in body axes (objects below the head have z < 0).

    Returns
    -------
    h_t, h_r : (N, 3) float, A/m per A
        Biot-Savart fields of the TX and RX polylines, including ``tx_turns`` and
        ``rx_turns`` (thin-wire model; thesis section 4.1). About 5.6e6 points/s (both coils,
        129 segments each) on one core of an AMD EPYC with numba; about 57 times slower with
        the numpy fallback, which gives the same bits.
    """
    p = np.atleast_2d(np.asarray(points_b, float))
    h_t = polyline_field(head.tx_vertices_b, p, float(head.config.tx_turns))
    h_r = polyline_field(head.rx_vertices_b, p, float(head.config.rx_turns))
    return h_t, h_r


# --------------------------------------------------------------------------------------------
# Response
# --------------------------------------------------------------------------------------------


def _coupling(h_t: FloatArray, h_r: FloatArray, moment_b: ArrayLike) -> ComplexArray:
    """``h_R . M . h_T`` per point for M of shape (3, 3) or (N, 3, 3)."""
    m = np.asarray(moment_b)
    if m.shape == (3, 3):
        return np.einsum("ni,ij,nj->n", h_r, m, h_t).astype(complex)
    if m.ndim == 3 and m.shape[1:] == (3, 3) and m.shape[0] in (1, h_t.shape[0]):
        return np.einsum("ni,nij,nj->n", h_r, m, h_t).astype(complex)
    raise ValueError(f"moment_b has shape {m.shape}, expected (3, 3) or (N, 3, 3)")


def object_emf(head: DoubleDHead, points_b: ArrayLike, moment_b: ArrayLike) -> ComplexArray:
    """RX EMF [V] caused by small objects (dipoles) at points below the head.

    ``EMF = -i omega mu0 I_T (h_R . M . h_T)`` (thesis section 4.1, ``V_R = -j omega M I_T``
    with the object-induced mutual inductance ``mu0 h_R . M . h_T`` by reciprocity).

    Parameters
    ----------
    head : DoubleDHead
    points_b : (N, 3) float, m
        Object centres in body axes.
    moment_b : (3, 3) or (N, 3, 3) complex, m^3
        Magnetic polarisability tensor(s) in body axes (``m = M H``; exp(+i omega t)).

    Returns
    -------
    (N,) complex, V (amplitude, exp(+i omega t))
    """
    h_t, h_r = coil_fields_b(head, points_b)
    c = _coupling(h_t, h_r, moment_b)
    return -1j * head.omega * MU0 * head.config.tx_current_a * c


def detector_output(head: DoubleDHead, emf: ArrayLike) -> ComplexArray:
    """Detector output ``gain * exp(i phase) * (i * EMF)`` [V].

    :data:`sweepmap.conventions.DETECTOR_SIGN_NOTE`: the factor ``i`` removes the ``-i omega``
    of induction, so a lossless permeable object under the sensitive zone reads positive real
    and a good conductor negative real (thesis section 5.1.1).

    Parameters
    ----------
    head : DoubleDHead
    emf : complex array, V
        RX EMF, any shape.

    Returns
    -------
    complex array of the same shape, V
    """
    cfg = head.config
    return np.asarray(cfg.gain * np.exp(1j * cfg.phase) * (1j * np.asarray(emf, complex)))


def response(head: DoubleDHead, points_b: ArrayLike, moment_b: ArrayLike) -> ComplexArray:
    """Detector output [V] of dipole objects: ``detector_output(head, object_emf(...))``.

    Parameters
    ----------
    head : DoubleDHead
    points_b : (N, 3) float, m
    moment_b : (3, 3) or (N, 3, 3) complex, m^3

    Returns
    -------
    (N,) complex, V
    """
    return detector_output(head, object_emf(head, points_b, moment_b))


def sensitivity_map(
    head: DoubleDHead, depth_m: float, extent_m: float, step_m: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Coupling ``h_R . h_T`` on a horizontal plane below the head (for plots).

    The detector output of a small isotropic lossless object (``M = chi V I``) at a point is
    ``gain * omega mu0 I_T chi V (h_R . h_T)``, so this map is the head's footprint.

    Parameters
    ----------
    head : DoubleDHead
    depth_m : float, m
        Depth of the plane below the coil plane (z = -depth_m).
    extent_m : float, m
        Half-width of the square map in x and y.
    step_m : float, m
        Grid step.

    Returns
    -------
    x, y : (nx,), (ny,) float, m
        Grid axes (body x and y).
    coupling : (ny, nx) float, A^2/m^2 per A^2
    """
    n = round(extent_m / step_m)
    x = np.arange(-n, n + 1, dtype=np.float64) * float(step_m)
    y = x.copy()
    xx, yy = np.meshgrid(x, y)
    pts = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, -depth_m)], axis=1)
    h_t, h_r = coil_fields_b(head, pts)
    return x, y, np.einsum("ni,ni->n", h_t, h_r).reshape(xx.shape)
