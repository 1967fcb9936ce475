"""Imprint templates of complex magnetic markers (thesis sections 5.1.3-5.1.4).

Two representations, both built by one estimator per source:

* a **field grid** (:class:`FieldGrid`): the symmetric products ``(h_R,i h_T,j + h_R,j h_T,i)/2``
  of the head's coil fields on a 3-D grid of body positions below the head. Any marker, pose
  and disc orientation then follows by trilinear interpolation,
  ``h_R . M_b . h_T = a tr(P) + (b - a) n.P.n`` for a flat disc ``M = a I + (b - a) n n^T``
  (normal ``n``). It is the model of the localisation fit (:mod:`sweepmap.markers.detect`).
* a **template bank** (:class:`TemplateBank`): each marker's imprint as a function of the
  along-track distance ``s`` over a bank of heights, lateral offsets and tilts (roll into the
  sweep), with body x across the marker (:mod:`sweepmap.markers.model`). The matched filter,
  the identification margins and the marker design use it.

Sources
-------
:class:`PhysicsTemplates`
    The physics forward model (:mod:`sweepmap.physics.head`, the simulator's physics) for the
    session's ``[head]`` configuration.
:class:`LearnedTemplates`
    Learned from reference passes (``reference/NAME/``, lab-stand recordings with truth), as the
    thesis stores measured imprints: the head's diameter, complex gain and the detector's
    time-stamp latency are fitted to the measured imprints (least squares, the truth giving the
    relative position), and the grid and bank are then built from the fitted head. The
    residual of each reference pass is kept as a check.

Both follow the scikit-learn estimator contract (parameters in ``__init__``, ``fit`` returns
self, fitted attributes end in ``_``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sweepmap import rotations
from sweepmap.calibration.estimator import Estimator
from sweepmap.markers import kernel, model
from sweepmap.physics import head as headmod
from sweepmap.types import HeadConfig, MarkerSpec, Session

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Default bank axes (thesis section 5.1.4: heights 65-165 mm, lateral +-100 mm, tilt +-20 deg).
DEFAULT_HEIGHTS_M = tuple(np.round(np.arange(0.05, 0.1701, 0.01), 3))
DEFAULT_LATERALS_M = tuple(np.round(np.arange(0.0, 0.1001, 0.01), 3))
DEFAULT_TILTS_RAD = tuple(np.radians(np.arange(-20.0, 20.01, 5.0)))

#: Field grid extent (body axes) [m] and step.
GRID_X_M = (-0.20, 0.20)
GRID_Y_M = (-0.55, 0.55)
GRID_Z_M = (-0.40, -0.01)
GRID_STEP_M = 0.005
#: Channels per grid node: the 6 field products and 2 zeros (padding for vector code).
GRID_CHANNELS = kernel.GRID_CHANNELS


@dataclass(frozen=True)
class FieldGrid:
    """Symmetrised coil-field products of a head on a regular body grid.

    Attributes
    ----------
    origin : (3,) float, m -- body position of grid node (0, 0, 0).
    step : float, m
    products : (nx, ny, nz, 8) float -- ``xx, yy, zz, xy, xz, yz`` components of
        ``(h_R h_T^T + h_T h_R^T) / 2`` [A^2/m^2 per A^2, turns included] and two zero
        channels: channel-last and padded to 8 so that one node is one 64-byte cache line
        and one SIMD register in the interpolation kernels (:mod:`sweepmap.markers.kernel`).
    scale : complex -- detector output [V] per unit coupling (``model.response_scale``).
    """

    origin: FloatArray
    step: float
    products: FloatArray
    scale: complex

    @classmethod
    def build(cls, head: headmod.DoubleDHead, step: float = GRID_STEP_M) -> FieldGrid:
        """Evaluate the Biot-Savart fields of ``head`` on the default grid."""
        axes = [np.arange(lo, hi + 0.5 * step, step) for lo, hi in (GRID_X_M, GRID_Y_M, GRID_Z_M)]
        xx, yy, zz = np.meshgrid(*axes, indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)
        h_t, h_r = headmod.coil_fields_b(head, pts)
        idx = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
        prod = np.zeros((*xx.shape, GRID_CHANNELS))
        for c, (i, j) in enumerate(idx):
            prod[..., c] = (0.5 * (h_r[:, i] * h_t[:, j] + h_r[:, j] * h_t[:, i])).reshape(xx.shape)
        return cls(
            origin=np.array([a[0] for a in axes]),
            step=float(step),
            products=prod,
            scale=model.response_scale(head),
        )


@dataclass(frozen=True)
class MarkerTemplate:
    """One marker's imprint over the bank.

    Attributes
    ----------
    marker : MarkerSpec
    values : (H, L, P, S) complex, V -- imprint at heights x laterals x tilts x along-track
        distance ``s`` (coil centre minus marker centre along the axis).
    """

    marker: MarkerSpec
    values: ComplexArray


@dataclass(frozen=True)
class TemplateBank:
    """Imprint templates of the markers for one head.

    Attributes
    ----------
    source : "physics" or "learned"
    head : HeadConfig -- the head the templates are for (fitted, for learned templates).
    s : (S,) float, m -- along-track distance grid.
    heights, laterals, tilts : (H,), (L,), (P,) float, m, m, rad
    templates : dict marker id -> MarkerTemplate
    grid : FieldGrid
    latency_s : float, s -- detector time-stamp latency to subtract (0 unless learned).
    info : dict -- source-specific diagnostics (learned: per-reference residual RMS [V]).
    """

    source: str
    head: HeadConfig
    s: FloatArray
    heights: FloatArray
    laterals: FloatArray
    tilts: FloatArray
    templates: dict[str, MarkerTemplate]
    grid: FieldGrid
    latency_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def template(self, marker_id: str, height: float, lateral: float, tilt: float) -> ComplexArray:
        """(S,) imprint at the nearest bank node [V]."""
        t = self.templates[marker_id]
        i = int(np.argmin(np.abs(self.heights - height)))
        j = int(np.argmin(np.abs(self.laterals - abs(lateral))))
        k = int(np.argmin(np.abs(self.tilts - tilt)))
        return t.values[i, j, k]


def grid_template(
    grid: FieldGrid,
    marker: MarkerSpec,
    frequency_hz: float,
    s: FloatArray,
    height: float,
    lateral: float,
    tilt: float,
    yaw: float = 0.0,
) -> ComplexArray:
    """(S,) imprint [V] of ``marker`` at along-track distances ``s`` [m] from the field grid
    (:func:`sweepmap.markers.kernel.grid_imprint`, unit speed)."""
    discs = marker.discs
    tens = [model.disc_tensor(m, marker.disc_diameter_m, frequency_hz) for m in discs]
    a = np.array([t[0, 0] for t in tens], complex)
    d = np.array([t[2, 2] - t[0, 0] for t in tens], complex)
    return kernel.grid_imprint(
        np.asarray(s, float),
        np.array([1.0, 0.0, height, lateral, tilt, yaw]),
        model.disc_offsets(len(discs), marker.pitch_m),
        a,
        d,
        grid.origin,
        grid.step,
        grid.products,
        grid.scale,
    )


def _bank(
    grid: FieldGrid,
    frequency_hz: float,
    markers: Sequence[MarkerSpec],
    heights: Sequence[float],
    laterals: Sequence[float],
    tilts: Sequence[float],
    s_half_m: float,
    s_step_m: float,
) -> tuple[FloatArray, dict[str, MarkerTemplate]]:
    n = round(s_half_m / s_step_m)
    s = np.asarray(np.arange(-n, n + 1) * s_step_m, dtype=float)
    out = {}
    for mk in markers:
        values = np.empty((len(heights), len(laterals), len(tilts), len(s)), complex)
        for i, h in enumerate(heights):
            for j, lat in enumerate(laterals):
                for k, til in enumerate(tilts):
                    values[i, j, k] = grid_template(grid, mk, frequency_hz, s, h, lat, til)
        out[mk.id] = MarkerTemplate(mk, values)
    return s, out


class PhysicsTemplates(Estimator):
    """Templates from the physics forward model of the nominal head.

    Parameters
    ----------
    heights, laterals, tilts : sequence of float, m, m, rad
        Bank axes (defaults: 50-170 mm, 0-100 mm (the imprint is even in the lateral offset),
        -20..20 deg).
    s_half_m, s_step_m : float, m
        Half length and step of the along-track grid.
    grid_step_m : float, m
        Step of the field grid.
    latency_s : float, s
        Detector time-stamp latency to subtract (not in session.toml; 0 = none).
    """

    def __init__(
        self,
        heights: Sequence[float] = DEFAULT_HEIGHTS_M,
        laterals: Sequence[float] = DEFAULT_LATERALS_M,
        tilts: Sequence[float] = DEFAULT_TILTS_RAD,
        s_half_m: float = 0.45,
        s_step_m: float = 0.002,
        grid_step_m: float = GRID_STEP_M,
        latency_s: float = 0.0,
    ) -> None:
        self.heights = heights
        self.laterals = laterals
        self.tilts = tilts
        self.s_half_m = s_half_m
        self.s_step_m = s_step_m
        self.grid_step_m = grid_step_m
        self.latency_s = latency_s

    def fit(self, head: HeadConfig, markers: Sequence[MarkerSpec]) -> Self:
        """Build ``bank_`` for ``head`` and ``markers``; returns self."""
        built = headmod.build_head(head)
        grid = FieldGrid.build(built, self.grid_step_m)
        s, temps = _bank(
            grid,
            head.frequency_hz,
            markers,
            self.heights,
            self.laterals,
            self.tilts,
            self.s_half_m,
            self.s_step_m,
        )
        self.head_ = built
        self.bank_ = TemplateBank(
            source="physics",
            head=built.config,
            s=s,
            heights=np.asarray(self.heights, float),
            laterals=np.asarray(self.laterals, float),
            tilts=np.asarray(self.tilts, float),
            templates=temps,
            grid=grid,
            latency_s=float(self.latency_s),
        )
        return self


def _scaled_head(
    nominal: headmod.DoubleDHead, diameter: float, gain: complex
) -> headmod.DoubleDHead:
    """The nominal head scaled to ``diameter`` (overlap in proportion, which keeps the null to
    0.1 mm) with complex gain ``gain`` relative to the nominal."""
    cfg = nominal.config
    cfg2 = replace(
        cfg,
        diameter_m=float(diameter),
        overlap_m=nominal.overlap_m * diameter / cfg.diameter_m,
        gain=cfg.gain * abs(gain),
        phase=cfg.phase + float(np.angle(gain)),
    )
    overlap = nominal.overlap_m * diameter / cfg.diameter_m
    tx, rx = headmod.head_vertices(cfg2, overlap)
    return headmod.DoubleDHead(cfg2, overlap, tx, rx)


class LearnedTemplates(Estimator):
    """Templates learned from reference passes (lab-stand recordings with truth).

    The reference passes' detector signals are fitted, in one least-squares problem, by the
    physics imprint of their markers along the truth poses with free head diameter, complex
    gain, time-stamp latency and a complex linear baseline per pass (the drift); the bank and
    grid are then built for the fitted head.

    Parameters
    ----------
    heights, laterals, tilts, s_half_m, s_step_m, grid_step_m
        As in :class:`PhysicsTemplates`.
    fit_diameter : bool
        Fit the head diameter (else keep the nominal one).
    """

    def __init__(
        self,
        heights: Sequence[float] = DEFAULT_HEIGHTS_M,
        laterals: Sequence[float] = DEFAULT_LATERALS_M,
        tilts: Sequence[float] = DEFAULT_TILTS_RAD,
        s_half_m: float = 0.45,
        s_step_m: float = 0.002,
        grid_step_m: float = GRID_STEP_M,
        fit_diameter: bool = True,
    ) -> None:
        self.heights = heights
        self.laterals = laterals
        self.tilts = tilts
        self.s_half_m = s_half_m
        self.s_step_m = s_step_m
        self.grid_step_m = grid_step_m
        self.fit_diameter = fit_diameter

    def fit(
        self,
        references: Mapping[str, Session],
        markers: Sequence[MarkerSpec],
        head: HeadConfig | None = None,
    ) -> Self:
        """Fit the head to the marker reference passes; returns self.

        Parameters
        ----------
        references : dict name -> Session
            Lab-stand sessions; those with a detector, truth and exactly one marker of the
            same code as one of ``markers`` are used.
        markers : sequence of MarkerSpec
            The survey's markers (the bank is built for them).
        head : HeadConfig, optional
            The nominal head (start of the fit); default the first reference's ``[head]``.

        Raises
        ------
        ValueError
            When no usable reference pass is found.
        """
        passes = []
        codes = {m.code for m in markers}
        for name, ref in references.items():
            if ref.detector is None or ref.truth is None or len(ref.markers) != 1:
                continue
            mk = ref.markers[0]
            if mk.code not in codes:
                continue
            tr = ref.truth.trajectory
            u = np.array([math.cos(mk.axis), math.sin(mk.axis)])
            w = np.array([-u[1], u[0]])
            d = tr.position_n[:, :2] - [mk.easting, mk.northing]
            pos_m = np.column_stack([d @ u, d @ w, tr.position_n[:, 2] + mk.depth_m])
            r_nb = rotations.as_matrix(tr.quat_nb)
            c, s_ = math.cos(mk.axis), math.sin(mk.axis)
            r_mn = np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
            r_mb = np.einsum("ij,njk->nik", r_mn, r_nb)
            passes.append((name, mk, ref.detector.time, ref.detector.signal, tr.time, pos_m, r_mb))
            head = head if head is not None else ref.config.head
        if not passes or head is None:
            raise ValueError("no usable marker reference pass (detector, truth, one marker)")
        nominal = headmod.build_head(head)

        def modelled(p: FloatArray) -> list[ComplexArray]:
            diameter = p[0] if self.fit_diameter else nominal.config.diameter_m
            built = _scaled_head(nominal, diameter, 1.0)
            out = []
            for _, mk, t_det, _, t_tr, pos, rot in passes:
                tt = t_det - p[1]
                pos_i = np.column_stack([np.interp(tt, t_tr, pos[:, k]) for k in range(3)])
                k_near = np.clip(np.searchsorted(t_tr, tt), 0, len(t_tr) - 1)
                discs = mk.discs
                out.append(
                    model.imprint_from_poses(
                        built,
                        discs,
                        model.disc_offsets(len(discs), mk.pitch_m),
                        pos_i,
                        rot[k_near],
                        mk.disc_diameter_m,
                    )
                )
            return out

        def linear(p: FloatArray) -> tuple[list[ComplexArray], complex, list[ComplexArray]]:
            # one complex gain for all passes, a complex offset and slope per pass
            mods = modelled(p)
            cols, ys = [], []
            npass = len(passes)
            for k, ((_, _, t_det, sig, *_), m) in enumerate(zip(passes, mods, strict=True)):
                a = np.zeros((len(t_det), 1 + 2 * npass), complex)
                a[:, 0] = m
                a[:, 1 + 2 * k] = 1.0
                a[:, 2 + 2 * k] = t_det - t_det.mean()
                cols.append(a)
                ys.append(sig)
            big = np.vstack(cols)
            y = np.concatenate(ys)
            beta = np.linalg.lstsq(big, y, rcond=None)[0]
            fitted = big @ beta
            res, i0 = [], 0
            for yk in ys:
                res.append(yk - fitted[i0 : i0 + len(yk)])
                i0 += len(yk)
            return mods, complex(beta[0]), res

        def resid(p: FloatArray) -> FloatArray:
            r = np.concatenate(linear(p)[2])
            return np.concatenate([r.real, r.imag])

        d0 = nominal.config.diameter_m
        sol = least_squares(
            resid,
            [d0, 0.0],
            bounds=([0.6 * d0, -0.05], [1.4 * d0, 0.05]),
            x_scale=[0.01, 0.001],
        )
        _, gain, res = linear(sol.x)
        fitted = _scaled_head(nominal, sol.x[0] if self.fit_diameter else d0, gain)
        grid = FieldGrid.build(fitted, self.grid_step_m)
        s, temps = _bank(
            grid,
            fitted.config.frequency_hz,
            markers,
            self.heights,
            self.laterals,
            self.tilts,
            self.s_half_m,
            self.s_step_m,
        )
        self.head_ = fitted
        self.diameter_m_ = float(fitted.config.diameter_m)
        self.gain_ = gain
        self.latency_s_ = float(sol.x[1])
        self.residual_rms_ = {
            p[0]: float(np.sqrt(np.mean(np.abs(r) ** 2) / 2))
            for p, r in zip(passes, res, strict=True)
        }
        self.bank_ = TemplateBank(
            source="learned",
            head=fitted.config,
            s=s,
            heights=np.asarray(self.heights, float),
            laterals=np.asarray(self.laterals, float),
            tilts=np.asarray(self.tilts, float),
            templates=temps,
            grid=grid,
            latency_s=self.latency_s_,
            info={
                "references": [p[0] for p in passes],
                "diameter_m": self.diameter_m_,
                "gain": gain,
                "latency_s": self.latency_s_,
                "residual_rms_v": self.residual_rms_,
            },
        )
        return self
