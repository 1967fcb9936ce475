"""Dipole inversion of the positioned detector samples around an anomaly.

A small buried object is a magnetic dipole ``m = M H`` with a complex moment tensor ``M``
[m^3] (thesis section 4.1). For an object at site position ``p`` the detector output of a
sample taken with the coil centre at ``c_n`` and attitude ``R_nb`` is

    v = K  h_R(p) . M . h_T(p),        K = gain exp(i phase) omega mu0 I_T,

with ``h_T``, ``h_R`` the fields of the TX and RX coils per ampere (turns included) at the
object, rotated into site axes (``h_n = R_nb h_b(R_nb^T (p - c_n))``); ``K`` follows from
:func:`sweepmap.physics.head.object_emf` and :func:`~sweepmap.physics.head.detector_output`
(``gain e^{i phase} i (-i omega mu0 I_T) = gain e^{i phase} omega mu0 I_T``). The output is
*linear* in ``M`` for a fixed ``p``, so the inversion is a separable least-squares problem:
the position (easting, northing, upward) is found by :func:`scipy.optimize.least_squares`
while ``M`` -- one complex number for an isotropic object, the six complex entries of a
symmetric tensor otherwise -- and a constant complex offset are solved by linear least squares
inside the residual function (variable projection; Golub & Pereyra 1973). The samples at
several head heights make this the height-profile fit of thesis section 5.1.1 (Kellermann's
method), combined with the x-y map as the thesis proposes.

Noise model: white noise of sd ``sigma`` per component plus the detector's drift, a first-
order Gauss-Markov process (sd ``drift_v``, correlation time ``drift_tau_s``). The fit is
generalised least squares: data and design are whitened by the innovations of a scalar Kalman
filter for that process (``L^-1`` of the Cholesky factor of the covariance, in O(N), exact for
irregular sample times). Without it, ordinary least squares gave errors 2-3 times the stated
sd on simulated sessions (the drift is correlated between passes over the object seconds
apart); with it the normalised errors have an RMS near 1 (tests/test_targets_invert.py).

The covariance of the position comes from the Jacobian of the *full* whitened problem
(position, moment and offset) at the solution, scaled by 1 when ``noise_v`` is given or by the
whitened residual variance otherwise; its position block is the marginal covariance (the
linear unknowns are not held fixed).

Known neighbouring sources (the site's markers, other fitted targets) can be subtracted
(``known=``): the footprint of the 0.28 m head reaches 0.3-0.5 m at the percent level.

:func:`equivalent_sphere` inverts the sphere model (Wait 1951, as in
:mod:`sweepmap.physics.sphere`) for the diameter and material whose polarizability times
volume best matches a fitted ``M``.

References
----------
Golub, G. H. & Pereyra, V. (1973). The differentiation of pseudo-inverses and nonlinear least
squares problems whose variables separate. SIAM J. Numer. Anal. 10, 413-432.
Wait, J. R. (1951). A conducting sphere in a time varying magnetic field. Geophysics 16,
666-672.
Novacek, P. (2017). Doctoral thesis, CTU Prague, sections 4.1 and 5.1.1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from math import comb
from typing import Any, Final

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import least_squares, minimize_scalar

from sweepmap import rotations
from sweepmap.conventions import MATERIAL_CLASSES, MU0
from sweepmap.physics import head as headmod
from sweepmap.physics import objects
from sweepmap.physics.objects import MATERIALS
from sweepmap.physics.sphere import sphere_polarizability
from sweepmap.types import DISC_THICKNESS_M, MarkerSpec, PositionedSamples

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

__all__ = [
    "DipoleFit",
    "EquivalentSphere",
    "difference_noise",
    "dipole_design",
    "equivalent_diameter",
    "equivalent_sphere",
    "fit_dipole",
    "fit_dipoles",
    "innovation_gains",
    "marker_sources",
    "response_scale",
    "source_response",
    "tensor_from_coefficients",
    "whiten",
]

#: Starting depths [m below ground] tried before the iterations (the cost has a near-field
#: branch where the double-D coupling reverses sign, so one start can end in the wrong basin).
START_DEPTHS_M: Final = (0.0, 0.03, 0.06, 0.10, 0.15, 0.21, 0.28)

#: Horizontal offsets [m] of the extra starts of a tensor fit (an anisotropic object's
#: imprint can peak centimetres off the object, and the tensor cost has more local minima).
START_OFFSET_M: Final = 0.03

#: A tensor fit is attempted (``tensor=None``) only above this SNR and this many samples.
TENSOR_MIN_SNR: Final = 30.0
TENSOR_MIN_SAMPLES: Final = 60
#: ... and accepted when the F-test of the nested models rejects "isotropic" at this level.
TENSOR_ALPHA: Final = 1e-3

#: Default drift model of :func:`fit_dipole`: a Gauss-Markov process per component of this
#: sd [V] and correlation time [s] (the simulator's ``[detector] drift_v`` and
#: ``drift_correlation_s``; a detector without auto-tune drifts like this over minutes).
DRIFT_V: Final = 0.03
DRIFT_TAU_S: Final = 30.0

#: Central-difference step [m] of the design matrix's derivative in the covariance.
_FD_STEP_M: Final = 1e-5
#: Below this SNR the material class of :func:`equivalent_sphere` is "unknown".
CLASS_MIN_SNR: Final = 8.0


# --------------------------------------------------------------------------------------------
# The linear model
# --------------------------------------------------------------------------------------------


def response_scale(head: headmod.DoubleDHead) -> complex:
    """``K = gain exp(i phase) omega mu0 I_T`` [V per (A/m per A)^2 m^3].

    The detector output of a dipole is ``K h_R . M . h_T``: the product of
    :func:`~sweepmap.physics.head.object_emf` (``-i omega mu0 I_T``) and
    :func:`~sweepmap.physics.head.detector_output` (``gain exp(i phase) i``).
    """
    cfg = head.config
    return complex(cfg.gain * np.exp(1j * cfg.phase) * head.omega * MU0 * cfg.tx_current_a)


def dipole_design(
    head: headmod.DoubleDHead,
    object_n: FloatArray,
    position_n: FloatArray,
    rot_nb: FloatArray,
    *,
    tensor: bool,
) -> ComplexArray:
    """Design matrix of the detector output in the moment of an object at ``object_n``.

    Parameters
    ----------
    head : DoubleDHead
    object_n : (3,) float, m -- object centre (easting, northing, upward).
    position_n : (N, 3) float, m -- coil centres.
    rot_nb : (N, 3, 3) float -- attitude matrices, body to site.
    tensor : bool
        False: one column, ``K h_R . h_T`` (isotropic ``M = m I``). True: six columns for the
        symmetric site-frame tensor in the order ``ee, nn, uu, en, eu, nu``
        (:func:`tensor_from_coefficients`); the off-diagonal columns carry both ``ij`` and
        ``ji``.

    Returns
    -------
    (N, 1) or (N, 6) complex, V per m^3
    """
    d_n = np.asarray(object_n, float)[None, :] - position_n
    points_b = np.einsum("nji,nj->ni", rot_nb, d_n)  # R_bn = R_nb^T
    h_t, h_r = headmod.coil_fields_b(head, points_b)
    k = response_scale(head)
    if not tensor:
        return (k * np.einsum("ni,ni->n", h_r, h_t))[:, None].astype(complex)
    t_n = np.einsum("nij,nj->ni", rot_nb, h_t)
    r_n = np.einsum("nij,nj->ni", rot_nb, h_r)
    cols = np.stack(
        [
            r_n[:, 0] * t_n[:, 0],
            r_n[:, 1] * t_n[:, 1],
            r_n[:, 2] * t_n[:, 2],
            r_n[:, 0] * t_n[:, 1] + r_n[:, 1] * t_n[:, 0],
            r_n[:, 0] * t_n[:, 2] + r_n[:, 2] * t_n[:, 0],
            r_n[:, 1] * t_n[:, 2] + r_n[:, 2] * t_n[:, 1],
        ],
        axis=1,
    )
    return np.asarray(k * cols, dtype=complex)


def tensor_from_coefficients(coef: ComplexArray) -> ComplexArray:
    """(3, 3) symmetric tensor from the six coefficients ``ee, nn, uu, en, eu, nu``."""
    c = np.asarray(coef, complex)
    return np.array([[c[0], c[3], c[4]], [c[3], c[1], c[5]], [c[4], c[5], c[2]]])


def source_response(
    head: headmod.DoubleDHead,
    object_n: FloatArray,
    moment_n: ComplexArray,
    position_n: FloatArray,
    rot_nb: FloatArray,
) -> ComplexArray:
    """Detector output [V] (N,) of a dipole of site-frame tensor ``moment_n`` [m^3] at
    ``object_n`` for the head poses ``position_n`` (N, 3), ``rot_nb`` (N, 3, 3)."""
    m = np.asarray(moment_n, complex)
    coef = np.array([m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]])
    g = dipole_design(head, np.asarray(object_n, float), position_n, rot_nb, tensor=True)
    return np.asarray(g @ coef, dtype=complex)


#: Disc materials of the marker code letters (thesis section 5.1.3; as in
#: ``sweepmap.markers.model.DISC_MATERIALS``, which this stage may not import).
MARKER_DISC_MATERIALS: Final = {"Fe": "chrome-steel", "Al": "aluminium"}


def marker_sources(
    markers: Sequence[MarkerSpec], frequency_hz: float
) -> list[tuple[FloatArray, ComplexArray]]:
    """Known sources (disc centre (3,), site-frame tensor (3, 3)) of the markers' discs,
    lying flat, for ``fit_dipole(..., known=...)``."""
    out: list[tuple[FloatArray, ComplexArray]] = []
    for marker in markers:
        for where, code in zip(marker.disc_positions_n(), marker.discs, strict=True):
            body = objects.disc(
                marker.disc_diameter_m, DISC_THICKNESS_M, MARKER_DISC_MATERIALS[code]
            )
            out.append((np.asarray(where, float), np.asarray(body.moment_tensor(frequency_hz))))
    return out


def innovation_gains(
    time: FloatArray, white_v: float, drift_v: float, drift_tau_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Kalman gains that whiten white noise plus a Gauss-Markov drift (see :func:`whiten`).

    Returns ``(phi, gain, inv_sqrt_s)``, each (N,): the drift's transition factor to sample
    ``k``, the Kalman gain at ``k`` and the inverse square root of the innovation variance.
    """
    n = time.size
    phi = np.zeros(n)
    gain = np.zeros(n)
    inv_sqrt_s = np.zeros(n)
    w2 = white_v**2
    d2 = drift_v**2
    p = d2
    for k in range(n):
        if k > 0:
            f = math.exp(-max(float(time[k] - time[k - 1]), 0.0) / drift_tau_s)
            phi[k] = f
            p = f * f * p + d2 * (1.0 - f * f)
        s = p + w2
        gain[k] = p / s
        inv_sqrt_s[k] = 1.0 / math.sqrt(s)
        p = (1.0 - gain[k]) * p
    return phi, gain, inv_sqrt_s


@numba.njit(cache=True, nogil=True)
def _whiten_kernel(
    a: ComplexArray, phi: FloatArray, gain: FloatArray, inv_sqrt_s: FloatArray, out: ComplexArray
) -> None:  # pragma: no cover - compiled by numba
    n, k = a.shape
    for j in range(k):
        pred = 0.0 + 0.0j
        for i in range(n):
            pred = phi[i] * pred
            innov = a[i, j] - pred
            out[i, j] = innov * inv_sqrt_s[i]
            pred = pred + gain[i] * innov


def whiten(a: ComplexArray, gains: tuple[FloatArray, FloatArray, FloatArray]) -> ComplexArray:
    """``L^-1 a`` for the noise covariance ``C = L L^T`` of white noise plus a Gauss-Markov
    drift, by the innovations of a scalar Kalman filter (O(N) per column; the same real
    operator acts on the real and imaginary parts)."""
    a2 = np.ascontiguousarray(a.reshape(a.shape[0], -1), dtype=np.complex128)
    out = np.empty_like(a2)
    _whiten_kernel(a2, *gains, out)
    return out.reshape(a.shape)


def difference_noise(signal: ComplexArray, order: int = 6) -> float:
    """Robust white-noise sd [V, per component] of a detector stream from its differences.

    The ``order``-th difference of white noise of sd ``s`` has sd ``s sqrt(C(2k, k))``, while
    an imprint sampled densely along the track (2 cm per sample against a footprint of
    ~20 cm) is suppressed roughly as ``(step / width)^k``; the median absolute value of the
    differences of both components, scaled by 1.4826, then estimates ``s`` even when the
    head is over targets much of the time (a session of pinpoint sweeps: 3 % high at k = 6).
    Correlated (low-pass filtered) detector noise makes this an underestimate.

    Parameters
    ----------
    signal : (N,) complex, V -- in time order.
    order : int -- difference order ``k``.
    """
    z = np.asarray(signal, complex)
    z = z[np.isfinite(z)]
    if z.size <= order + 2:
        return float("nan")
    d = np.diff(z, n=order)
    mad = np.median(np.abs(np.concatenate([d.real, d.imag])))
    return float(1.4826 * mad / math.sqrt(comb(2 * order, order)))


# --------------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DipoleFit:
    """A dipole fitted to the samples around an anomaly (:func:`fit_dipole`).

    Attributes
    ----------
    position_n : (3,) float, m -- object centre (easting, northing, upward); depth below the
        ground is ``-position_n[2]``.
    covariance : (3, 3) float, m^2 -- of ``position_n`` (marginal over the moment and the
        baseline).
    position_sd_n : (3,) float, m -- square roots of its diagonal.
    polarizability : complex, m^3 -- isotropic moment ``M`` (``m = M H``); the mean of the
        principal moments, ``trace(M) / 3``, for a tensor fit.
    polarizability_sd : float, m^3 -- 1-sigma of ``|M|``.
    tensor : (3, 3) complex or None, m^3 -- site-frame tensor when a tensor was fitted.
    principal : (3,) complex, m^3 -- principal moments, largest ``|.|`` first (NaN without
        a tensor fit).
    snr : float -- peak modelled amplitude over the noise sd of one component.
    fit_rmse : float, V -- RMS of the complex residual magnitude.
    chi2_dof : float -- residual sum of squares over ``dof * noise^2`` (noise: ``noise_v``,
        else :func:`difference_noise` of the session).
    noise_v : float, V -- the noise sd used for ``snr`` and ``chi2_dof``.
    n_samples : int -- samples used.
    height_span : float, m -- max - min head height over them (a height-profile fit when
        large; thesis section 5.1.1).
    converged : bool -- the optimiser converged, not onto a depth bound.
    message : str
    coefficient_cov : (2k, 2k) float or None, m^6 -- covariance of (Re, Im) of the k linear
        moment coefficients (k = 1 isotropic; 6 for a tensor, ``ee, nn, uu, en, eu, nu``),
        marginal over the position and the baseline, in the noise model's units (not scaled
        by ``chi2_dof``); None for a failed fit.
    """

    position_n: FloatArray
    covariance: FloatArray
    position_sd_n: FloatArray
    polarizability: complex
    polarizability_sd: float
    tensor: ComplexArray | None
    principal: ComplexArray
    snr: float
    fit_rmse: float
    chi2_dof: float
    noise_v: float
    n_samples: int
    height_span: float
    converged: bool
    message: str
    coefficient_cov: FloatArray | None = None

    @property
    def depth(self) -> float:
        """Depth of the object centre below the ground [m]."""
        return float(-self.position_n[2])


@dataclass(frozen=True)
class _Problem:
    """The samples of one fit, whitened for white noise plus drift."""

    head: headmod.DoubleDHead
    position_n: FloatArray
    rot_nb: FloatArray
    signal: ComplexArray  # (N,) as measured
    baseline: ComplexArray  # (N, B) nuisance columns (a constant offset), unwhitened
    gains: tuple[FloatArray, FloatArray, FloatArray]
    origin: FloatArray  # (3,) the parameters are offsets from it
    signal_w: ComplexArray  # whitened signal, baseline projected out
    q_base: ComplexArray  # orthonormal basis of the whitened baseline columns

    @classmethod
    def build(
        cls,
        head: headmod.DoubleDHead,
        position_n: FloatArray,
        rot_nb: FloatArray,
        signal: ComplexArray,
        baseline: ComplexArray,
        gains: tuple[FloatArray, FloatArray, FloatArray],
        origin: FloatArray,
    ) -> _Problem:
        base_w = whiten(baseline, gains)
        if baseline.shape[1]:
            q_base = np.linalg.qr(base_w)[0]
        else:
            q_base = np.zeros((signal.size, 0), dtype=complex)
        y_w = whiten(signal[:, None], gains)
        y_w = y_w - q_base @ (q_base.conj().T @ y_w)
        return cls(head, position_n, rot_nb, signal, baseline, gains, origin, y_w[:, 0], q_base)

    def design(self, p: FloatArray, tensor: bool) -> ComplexArray:
        return dipole_design(self.head, p, self.position_n, self.rot_nb, tensor=tensor)

    def residual(self, x: FloatArray, tensor: bool) -> FloatArray:
        """Whitened residual [re; im] with the moment and the baseline projected out."""
        g = whiten(self.design(self.origin + x, tensor), self.gains)
        g = g - self.q_base @ (self.q_base.conj().T @ g)
        coef, *_ = np.linalg.lstsq(g, self.signal_w, rcond=None)
        r = self.signal_w - g @ coef
        return np.concatenate([r.real, r.imag])


def _principal(tensor: ComplexArray) -> ComplexArray:
    """Principal moments of complex symmetric tensors (..., 3, 3), largest ``|.|`` first.

    The axes are the eigenvectors of the real or the imaginary part, whichever is larger
    (for a body whose in-phase and quadrature responses share principal axes, as a spheroid's
    do, both give the same axes); the moments are the diagonal of ``V^T M V``. Batched over
    the leading axes (:mod:`sweepmap.targets.evidence` features thousands at once).
    """
    t = np.asarray(tensor, complex)
    use_re = np.linalg.norm(t.real, axis=(-2, -1)) >= np.linalg.norm(t.imag, axis=(-2, -1))
    part = np.where(use_re[..., None, None], t.real, t.imag)
    _, vec = np.linalg.eigh(0.5 * (part + np.swapaxes(part, -1, -2)))
    diag = np.einsum("...ji,...jk,...ki->...i", vec, t, vec)
    order = np.argsort(-np.abs(diag), axis=-1)
    return np.asarray(np.take_along_axis(diag, order, axis=-1), dtype=complex)


def _nan_fit(n: int, span: float, noise: float, message: str) -> DipoleFit:
    nan3 = np.full(3, np.nan)
    return DipoleFit(
        position_n=nan3,
        covariance=np.full((3, 3), np.nan),
        position_sd_n=nan3.copy(),
        polarizability=complex(np.nan, np.nan),
        polarizability_sd=float("nan"),
        tensor=None,
        principal=np.full(3, np.nan + 0j),
        snr=float("nan"),
        fit_rmse=float("nan"),
        chi2_dof=float("nan"),
        noise_v=noise,
        n_samples=n,
        height_span=span,
        converged=False,
        message=message,
    )


def _solve(
    prob: _Problem,
    x0: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    tensor: bool,
    max_nfev: int,
) -> tuple[FloatArray, bool, str]:
    res = least_squares(
        lambda x: prob.residual(x, tensor),
        np.clip(x0, lower, upper),
        bounds=(lower, upper),
        method="trf",
        x_scale=0.01,
        diff_step=1e-5,
        xtol=1e-5,
        ftol=1e-9,
        max_nfev=max_nfev,
    )
    return np.asarray(res.x, float), bool(res.status > 0), str(res.message)


@dataclass(frozen=True)
class _Stats:
    cov_p: FloatArray  # (3, 3) position covariance
    coef: ComplexArray  # (k,) dipole coefficients
    cov_c: FloatArray  # (2k, 2k) covariance of (Re coef, Im coef)
    chi2: float  # whitened residual sum of squares
    dof: int
    rmse: float  # V, RMS of the complex residual magnitude
    peak: float  # V, largest modelled dipole amplitude


def _statistics(prob: _Problem, x: FloatArray, tensor: bool, scale_known: bool) -> _Stats:
    """Full-problem linear solution and covariance at the position ``origin + x``.

    The Jacobian of the whitened model in (position, Re/Im of every linear coefficient) gives
    ``cov = s^2 (J^T J)^-1``, ``s^2 = 1`` when the noise is known, else the whitened residual
    variance; its position block is the covariance marginal over the linear unknowns.
    """
    p = prob.origin + x
    g = prob.design(p, tensor)
    a = np.hstack([g, prob.baseline])
    a_w = whiten(a, prob.gains)
    y_w = whiten(prob.signal[:, None], prob.gains)[:, 0]
    coef, *_ = np.linalg.lstsq(a_w, y_w, rcond=None)
    k = g.shape[1]
    n = prob.signal.size
    dm = np.empty((n, 3), dtype=complex)
    for j in range(3):
        step = np.zeros(3)
        step[j] = _FD_STEP_M
        dg = (prob.design(p + step, tensor) - prob.design(p - step, tensor)) / (2 * _FD_STEP_M)
        dm[:, j] = dg @ coef[:k]
    jc = np.hstack([whiten(dm, prob.gains), a_w, 1j * a_w])
    jac = np.vstack([jc.real, jc.imag])
    r_w = y_w - a_w @ coef
    chi2 = float(np.sum(np.abs(r_w) ** 2))
    dof = 2 * n - jac.shape[1]
    scale = 1.0 if scale_known else chi2 / max(dof, 1)
    cov = scale * np.linalg.pinv(jac.T @ jac)
    m = a.shape[1]
    idx = np.r_[3 : 3 + k, 3 + m : 3 + m + k]
    r = prob.signal - a @ coef
    return _Stats(
        cov_p=np.asarray(cov[:3, :3], dtype=float),
        coef=np.asarray(coef[:k], dtype=complex),
        cov_c=np.asarray(cov[np.ix_(idx, idx)], dtype=float),
        chi2=chi2,
        dof=dof,
        rmse=float(np.sqrt(np.mean(np.abs(r) ** 2))),
        peak=float(np.max(np.abs(g @ coef[:k]))),
    )


def _isotropic_sd(m: complex, cov_ri: FloatArray) -> float:
    """1-sigma of ``|M|`` from the 2 x 2 covariance of (Re M, Im M)."""
    mag = abs(m)
    if mag == 0:
        return float(np.sqrt(np.trace(cov_ri) / 2))
    u = np.array([m.real, m.imag]) / mag
    return float(np.sqrt(max(float(u @ cov_ri @ u), 0.0)))


def _trace_covariance(cov_c: FloatArray) -> FloatArray:
    """2 x 2 covariance of (Re, Im) of ``trace(M) / 3`` from that of the six coefficients."""
    w = np.zeros(12)
    w[:3] = 1.0 / 3.0
    v = np.zeros(12)
    v[6:9] = 1.0 / 3.0
    t = np.vstack([w, v])
    return np.asarray(t @ cov_c @ t.T)


def fit_dipole(
    samples: PositionedSamples,
    head: headmod.DoubleDHead,
    easting: float,
    northing: float,
    *,
    radius: float = 0.12,
    tensor: bool | None = None,
    noise_v: float | None = None,
    depth_bounds: tuple[float, float] = (-0.02, 0.30),
    drift_v: float = DRIFT_V,
    drift_tau_s: float = DRIFT_TAU_S,
    offset: bool = True,
    max_nfev: int = 40,
    recentre: bool = True,
    known: Sequence[tuple[FloatArray, ComplexArray]] = (),
    soil_shape: FloatArray | None = None,
) -> DipoleFit:
    """Fit a magnetic dipole to the positioned samples around ``(easting, northing)``.

    The samples with ``flag == 0`` whose coil centre is within ``radius`` (horizontally) of
    the anomaly are fitted with the model of the module docstring: object position by
    :func:`scipy.optimize.least_squares` (trust-region reflective within the bounds), moment
    and a constant complex offset by linear least squares inside the residual (variable
    projection). The noise is white (``noise_v`` per component) plus the detector's drift,
    a Gauss-Markov process of sd ``drift_v`` and correlation time ``drift_tau_s`` in each
    component: the fit is generalised least squares, whitened in O(N) by the innovations of
    a scalar Kalman filter, so passes over the object seconds apart share the slowly
    changing drift instead of each needing an offset of its own. The iterations start from
    the anomaly at the best of :data:`START_DEPTHS_M`.

    Parameters
    ----------
    samples : PositionedSamples
        The whole session's samples (the noise estimate uses all positioned ones).
    head : DoubleDHead
        The (calibrated) forward model of the head.
    easting, northing : float, m
        The anomaly (e.g. from :func:`sweepmap.targets.find.find_anomalies`).
    radius : float, m
        Horizontal radius of the samples used; the object is kept within it.
    tensor : bool or None
        Fit a symmetric tensor (True), an isotropic moment (False), or decide from the data
        (None): a tensor is fitted when the isotropic fit has ``snr >=`` :data:`TENSOR_MIN_SNR`
        and at least :data:`TENSOR_MIN_SAMPLES` samples, and kept when the F-test of the
        nested models (10 extra real parameters) rejects the isotropic one at
        :data:`TENSOR_ALPHA`.
    noise_v : float, optional, V
        White-noise sd of one component of a sample. Given, the covariance is that of this
        noise model; else the noise is :func:`difference_noise` of the session and the
        covariance is scaled by the whitened residual variance.
    depth_bounds : (float, float), m
        Allowed depth of the object centre below ground (``-upward``).
    drift_v, drift_tau_s : float, V and s
        The drift model (defaults :data:`DRIFT_V`, :data:`DRIFT_TAU_S`); ``drift_v = 0`` for
        data whose drift was removed (ground balance with a running baseline).
    offset : bool
        Fit a constant complex offset (a residual ground signal, a baseline error).
    soil_shape : (N,) float or None
        The soil's height law at every sample (``GroundBalance.height_law``): a complex
        coefficient of it is fitted as a nuisance, a local ground balance. Over a pinpoint
        survey whose imprints cover most of the samples the survey-wide balance cannot be
        estimated, and what is left of the soil follows the head's height.
    max_nfev : int
        Evaluation budget of each least-squares run.
    known : sequence of (position_n (3,), moment_n (3, 3) complex)
        Sources whose response is subtracted before the fit: neighbouring targets already
        fitted (their ``position_n`` and ``tensor`` or ``polarizability * I``) and the
        site's markers (:func:`marker_sources`); the footprint of a 0.28 m head reaches
        objects 0.3-0.5 m away at the percent level, more than the noise of a strong fit.
    recentre : bool
        When the object ends up more than ``radius / 4`` from the anomaly (a map peak can sit
        off the object where the coverage is one-sided), fit once more with the samples
        around the first solution.

    Returns
    -------
    DipoleFit
        NaN fields and ``converged`` False when there are too few samples.

    Notes
    -----
    Cost (one core, ~600 samples, numba Biot-Savart fields): about 20-40 ms for an isotropic
    fit with its tensor check, about 130 ms when a tensor is fitted (multi-start);
    tests/test_targets_invert.py prints the measured median.
    """
    args = dict(
        radius=radius,
        tensor=tensor,
        noise_v=noise_v,
        depth_bounds=depth_bounds,
        drift_v=drift_v,
        drift_tau_s=drift_tau_s,
        offset=offset,
        max_nfev=max_nfev,
        known=tuple(known),
        soil_shape=soil_shape,
    )
    fit = _fit_once(samples, head, easting, northing, **args)  # type: ignore[arg-type]
    if recentre and fit.converged:
        shift = math.hypot(fit.position_n[0] - easting, fit.position_n[1] - northing)
        if shift > 0.25 * radius:
            again = _fit_once(
                samples,
                head,
                float(fit.position_n[0]),
                float(fit.position_n[1]),
                **args,  # type: ignore[arg-type]
            )
            if again.converged:
                return again
    return fit


def _fit_once(
    samples: PositionedSamples,
    head: headmod.DoubleDHead,
    easting: float,
    northing: float,
    *,
    radius: float,
    tensor: bool | None,
    noise_v: float | None,
    depth_bounds: tuple[float, float],
    drift_v: float,
    drift_tau_s: float,
    offset: bool,
    max_nfev: int,
    known: Sequence[tuple[FloatArray, ComplexArray]],
    soil_shape: FloatArray | None = None,
) -> DipoleFit:
    use = samples.positioned & np.all(np.isfinite(samples.position_n), axis=1)
    use &= np.isfinite(samples.signal)
    if soil_shape is not None:
        use &= np.isfinite(soil_shape)
    dist = np.hypot(samples.position_n[:, 0] - easting, samples.position_n[:, 1] - northing)
    sel = use & (dist <= radius)
    n = int(sel.sum())
    heights = samples.height[sel]
    if np.any(np.isfinite(heights)):
        span = float(np.nanmax(heights) - np.nanmin(heights))
    else:
        span = float(np.ptp(samples.position_n[sel, 2])) if n else float("nan")
    noise = float(noise_v) if noise_v is not None else difference_noise(samples.signal[use])
    n_par = 3 + 2 * int(offset) + 2 * int(soil_shape is not None) + (12 if tensor else 2)
    if n == 0 or 2 * n <= n_par + 4:
        return _nan_fit(n, span, noise, f"too few samples ({n}) within {radius} m")
    if not (np.isfinite(noise) and noise > 0):
        return _nan_fit(n, span, noise, "no noise level (give noise_v)")
    gains = innovation_gains(samples.time[sel], noise, drift_v, drift_tau_s)
    pos_sel = np.asarray(samples.position_n[sel], float)
    rot_sel = rotations.as_matrix(samples.quat_nb[sel])
    signal = np.asarray(samples.signal[sel], complex)
    for where, moment in known:
        signal = signal - source_response(head, where, moment, pos_sel, rot_sel)
    nuisance = [np.ones(n, complex)] if offset else []
    if soil_shape is not None:
        g = np.asarray(soil_shape, float)[sel]
        nuisance.append((g / max(float(np.max(np.abs(g))), 1e-300)).astype(complex))
    prob = _Problem.build(
        head,
        pos_sel,
        rot_sel,
        signal,
        np.column_stack(nuisance) if nuisance else np.zeros((n, 0), complex),
        gains,
        np.array([easting, northing, 0.0]),
    )
    lower = np.array([-radius, -radius, -depth_bounds[1]])
    upper = np.array([radius, radius, -depth_bounds[0]])

    def cost(x: FloatArray, use_tensor: bool) -> float:
        return float(np.sum(prob.residual(x, use_tensor) ** 2))

    def multi_start(use_tensor: bool, extra: list[FloatArray]) -> tuple[FloatArray, bool, str]:
        """Least squares from the best few of a grid of starts (and ``extra``)."""
        depths = [d for d in START_DEPTHS_M if depth_bounds[0] <= d <= depth_bounds[1]]
        depths = depths or [0.5 * (depth_bounds[0] + depth_bounds[1])]
        offsets = (0.0,) if not use_tensor else (-START_OFFSET_M, 0.0, START_OFFSET_M)
        starts = [np.array([de, dn, -d]) for d in depths for de in offsets for dn in offsets]
        starts = [np.clip(x0, lower, upper) for x0 in [*extra, *starts]]
        costs = np.array([cost(x0, use_tensor) for x0 in starts])
        best: tuple[float, FloatArray, bool, str] | None = None
        for j in np.argsort(costs)[: (3 if use_tensor else 1)]:
            xj, okj, msgj = _solve(prob, starts[j], lower, upper, use_tensor, max_nfev)
            cj = cost(xj, use_tensor)
            if best is None or cj < best[0]:
                best = (cj, xj, okj, msgj)
        assert best is not None
        return best[1], best[2], best[3]

    fit_tensor = bool(tensor)
    x, ok, msg = multi_start(fit_tensor, [])
    st = _statistics(prob, x, fit_tensor, noise_v is not None)
    snr = st.peak / noise

    def tensor_needed(st_t: _Stats) -> bool:
        """F-test of the nested models: does the tensor explain significantly more?"""
        f_stat = ((st.chi2 - st_t.chi2) / 10.0) / (st_t.chi2 / max(st_t.dof, 1))
        return float(stats.f.sf(f_stat, 10, max(st_t.dof, 1))) < TENSOR_ALPHA

    if tensor is None and snr >= TENSOR_MIN_SNR and n >= TENSOR_MIN_SAMPLES:
        # a tensor refitted at the isotropic position already lowers chi-square by nearly
        # all it can for a nearly isotropic object: only when that is significant are the
        # (costlier) tensor iterations run
        if tensor_needed(_statistics(prob, x, True, noise_v is not None)):
            xt, okt, msgt = multi_start(True, [x])
            stt = _statistics(prob, xt, True, noise_v is not None)
            if tensor_needed(stt):
                fit_tensor, x, ok, msg, st = True, xt, okt, msgt, stt
                snr = st.peak / noise
    tensor_out: ComplexArray | None
    if fit_tensor:
        tensor_out = tensor_from_coefficients(st.coef)
        iso = complex(np.trace(tensor_out) / 3.0)
        cov_iso = _trace_covariance(st.cov_c)
        principal = _principal(tensor_out)
    else:
        tensor_out = None
        iso = complex(st.coef[0])
        cov_iso = st.cov_c
        principal = np.full(3, np.nan + 0j)
    at_bound = bool(np.isclose(x[2], lower[2], atol=1e-4) or np.isclose(x[2], upper[2], atol=1e-4))
    if at_bound:
        msg = f"{msg}; the depth is at its bound"
    return DipoleFit(
        position_n=prob.origin + x,
        covariance=st.cov_p,
        position_sd_n=np.sqrt(np.clip(np.diag(st.cov_p), 0.0, None)),
        polarizability=iso,
        polarizability_sd=_isotropic_sd(iso, cov_iso),
        tensor=tensor_out,
        principal=principal,
        snr=snr,
        fit_rmse=st.rmse,
        chi2_dof=st.chi2 / max(st.dof, 1),
        noise_v=noise,
        n_samples=n,
        height_span=span,
        converged=ok and not at_bound,
        message=msg,
        coefficient_cov=st.cov_c,
    )


# --------------------------------------------------------------------------------------------
# Equivalent sphere
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EquivalentSphere:
    """The sphere whose moment best matches a fitted isotropic polarizability.

    Attributes
    ----------
    diameter_m : float, m
    material : str -- key of :data:`sweepmap.physics.objects.MATERIALS`.
    material_class : str -- ferrous, non-ferrous or unknown
        (:data:`sweepmap.conventions.MATERIAL_CLASSES`).
    misfit : float -- ``|M_sphere - M| / |M|`` of the best match.
    """

    diameter_m: float
    material: str
    material_class: str
    misfit: float


def _sphere_moment(d: FloatArray, frequency_hz: float, sigma: float, mu_r: float) -> ComplexArray:
    a = 0.5 * np.asarray(d, float)
    chi = sphere_polarizability(frequency_hz, a, sigma, mu_r)
    return np.asarray(4.0 / 3.0 * math.pi * a**3 * chi, dtype=complex)


def equivalent_sphere(
    polarizability: complex,
    frequency_hz: float,
    *,
    material: str | None = None,
    snr: float | None = None,
    min_snr: float = CLASS_MIN_SNR,
    diameter_range: tuple[float, float] = (5e-4, 0.5),
) -> EquivalentSphere:
    """Invert the sphere model: the diameter and material of the best-matching sphere.

    For each candidate material (all of :data:`~sweepmap.physics.objects.MATERIALS`, or the
    one given) the diameter minimising the relative complex misfit
    ``|V(d) chi(d) - M| / |M|`` (``chi`` the exact sphere polarizability, Wait 1951) is found
    on a log grid and refined by a bounded scalar search; the material with the smallest
    misfit wins. The class is ferrous when the winner is (``mu_r > 2``), non-ferrous
    otherwise, unknown when ``snr`` is given and below ``min_snr``.

    Parameters
    ----------
    polarizability : complex, m^3
    frequency_hz : float, Hz
    material : str, optional -- restrict the search to one material.
    snr : float, optional -- the fit's SNR.
    min_snr : float -- below it the class is unknown.
    diameter_range : (float, float), m -- search range.
    """
    m = complex(polarizability)
    if not np.isfinite(m) or m == 0:
        return EquivalentSphere(float("nan"), "", MATERIAL_CLASSES[2], float("nan"))
    names = [material] if material is not None else list(MATERIALS)
    grid = np.geomspace(diameter_range[0], diameter_range[1], 240)
    best: tuple[float, float, str] = (math.inf, float("nan"), "")
    for name in names:
        mat = MATERIALS[name]

        def misfit(log_d: float, mat_sigma: float = mat.sigma, mat_mu: float = mat.mu_r) -> float:
            mod = _sphere_moment(np.array([math.exp(log_d)]), frequency_hz, mat_sigma, mat_mu)
            return float(abs(mod[0] - m) / abs(m))

        mods = _sphere_moment(grid, frequency_hz, mat.sigma, mat.mu_r)
        j = int(np.argmin(np.abs(mods - m)))
        lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
        res = minimize_scalar(
            misfit, bounds=(math.log(lo), math.log(hi)), method="bounded", options={"xatol": 1e-6}
        )
        if float(res.fun) < best[0]:
            best = (float(res.fun), math.exp(float(res.x)), name)
    err, diameter, name = best
    cls = MATERIALS[name].material_class
    if snr is not None and not snr >= min_snr:
        cls = MATERIAL_CLASSES[2]
    return EquivalentSphere(diameter, name, cls, err)


def equivalent_diameter(
    polarizability: complex,
    frequency_hz: float,
    *,
    material: str | None = None,
    snr: float | None = None,
) -> tuple[float, str]:
    """``(diameter_m, material_class)`` of :func:`equivalent_sphere`."""
    eq = equivalent_sphere(polarizability, frequency_hz, material=material, snr=snr)
    return eq.diameter_m, eq.material_class


def fit_dipoles(
    samples: PositionedSamples,
    head: headmod.DoubleDHead,
    easting: FloatArray,
    northing: FloatArray,
    *,
    markers: Sequence[MarkerSpec] = (),
    iterations: int = 2,
    **kwargs: Any,
) -> list[DipoleFit]:
    """Fit every anomaly, with the markers' discs and the other targets as known sources.

    Each anomaly is fitted with the markers subtracted (:func:`marker_sources`), then refitted
    ``iterations`` times with the other converged fits subtracted as well (their tensor, or
    ``M I`` for an isotropic fit) -- a block coordinate descent on the joint multi-dipole
    problem that converges in one or two rounds when the objects are a footprint apart.

    Parameters
    ----------
    samples, head
        As in :func:`fit_dipole`.
    easting, northing : (K,) float, m
        The anomalies (e.g. :class:`sweepmap.targets.find.Anomalies`).
    markers : sequence of MarkerSpec
    iterations : int
        Refit rounds with the neighbours subtracted (0: each fitted alone but the markers).
    **kwargs
        Passed to :func:`fit_dipole` (not ``known``).

    Returns
    -------
    list of DipoleFit, in the order of the anomalies.
    """
    known = marker_sources(markers, head.config.frequency_hz)
    starts = list(zip(np.asarray(easting, float), np.asarray(northing, float), strict=True))
    # first round in the given order (strongest anomaly first), each fit with the objects
    # already fitted subtracted: a weak object beside a strong one is otherwise drawn to it
    fits: list[DipoleFit] = []
    for e, n in starts:
        done = [
            (
                f.position_n,
                np.asarray(
                    f.tensor if f.tensor is not None else f.polarizability * np.eye(3), complex
                ),
            )
            for f in fits
            if f.converged
        ]
        fits.append(fit_dipole(samples, head, e, n, known=known + done, **kwargs))
    for _ in range(iterations):
        sources: list[tuple[FloatArray, ComplexArray]] = [
            (
                f.position_n,
                np.asarray(
                    f.tensor if f.tensor is not None else f.polarizability * np.eye(3), complex
                ),
            )
            for f in fits
        ]
        fits = [
            fit_dipole(
                samples,
                head,
                e,
                n,
                known=known
                + [
                    src
                    for k, (src, f) in enumerate(zip(sources, fits, strict=True))
                    if k != j and f.converged
                ],
                **kwargs,
            )
            for j, (e, n) in enumerate(starts)
        ]
    return fits
