"""Compiled marker kernels: the pose-driven imprint against the time-driven one, its gradient
against finite differences, and the running median against NumPy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sweepmap.markers import kernel, model
from sweepmap.markers.templates import FieldGrid
from sweepmap.physics import head as headmod
from sweepmap.types import MarkerSpec


@pytest.fixture(scope="module")
def grid() -> FieldGrid:
    return FieldGrid.build(headmod.build_head())


def _terms(mk: MarkerSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tens = [model.disc_tensor(m, mk.disc_diameter_m, 8170.0) for m in mk.discs]
    a = np.array([t[0, 0] for t in tens], complex)
    d = np.array([t[2, 2] - t[0, 0] for t in tens], complex)
    return model.disc_offsets(len(mk.discs), mk.pitch_m), a, d


def _r_mb(roll: float, yaw: float) -> np.ndarray:
    """Body -> marker frame of the time-driven kernel: Rz(pi/2 + yaw) Rx(roll)."""
    psi = 0.5 * math.pi + yaw
    cy, sy, cr, sr = math.cos(psi), math.sin(psi), math.cos(roll), math.sin(roll)
    return np.array([[cy, -sy * cr, sy * sr], [sy, cy * cr, -cy * sr], [0.0, sr, cr]])


def _pose(grid: FieldGrid, mk: MarkerSpec, pos: np.ndarray, rot: np.ndarray) -> tuple:
    off, a, d = _terms(mk)
    m = np.empty(len(pos), complex)
    g = np.empty((len(pos), 3), complex)
    kernel._pose_eval(
        pos, rot, off, a, d, np.asarray(grid.origin, float), grid.step, grid.products, m, g
    )
    return m, g


@pytest.mark.parametrize(
    ("h", "lat", "roll", "yaw"), [(0.09, 0.0, 0.0, 0.0), (0.12, -0.04, 0.2, 0.15)]
)
def test_pose_driven_imprint_equals_the_time_driven_one(
    grid: FieldGrid, h: float, lat: float, roll: float, yaw: float
) -> None:
    # GIVEN a straight pass at 0.5 m/s, as both kernels can describe it: the time-driven one
    # interpolates each of the 6 field products and weights them after, the pose-driven one
    # weights the cell's corners first (the interpolation is linear, so both must agree)
    mk = MarkerSpec("M", "FeAlFeAl", 0.05, 0.0, 0.0)
    tau = np.linspace(-0.6, 0.6, 97)
    s = 0.5 * tau
    pos = np.column_stack([s, np.full_like(s, lat), np.full_like(s, h)])
    rot = np.repeat(_r_mb(roll, yaw)[None], len(s), axis=0)
    # WHEN both are evaluated on the same grid
    m, _ = _pose(grid, mk, pos, rot)
    off, a, d = _terms(mk)
    ref = kernel.grid_imprint(
        tau,
        np.array([0.5, 0.0, h, lat, roll, yaw]),
        off,
        a,
        d,
        np.asarray(grid.origin, float),
        grid.step,
        grid.products,
        1.0,
    )
    # THEN they agree to rounding
    assert np.max(np.abs(m)) > 0.0
    assert np.max(np.abs(m - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_pose_gradient_is_the_derivative_of_the_imprint(grid: FieldGrid) -> None:
    # GIVEN coil positions of a tilted pass and a step far below the 5 mm grid cell
    mk = MarkerSpec("M", "FeAlAlFe", 0.05, 0.0, 0.0)
    rng = np.random.default_rng(3)
    n = 200
    pos = np.column_stack(
        [rng.uniform(-0.2, 0.2, n), rng.uniform(-0.06, 0.06, n), rng.uniform(0.06, 0.13, n)]
    )
    rot = np.stack([_r_mb(r, y) for r, y in rng.uniform(-0.3, 0.3, (n, 2))])
    m, g = _pose(grid, mk, pos, rot)
    eps = 1e-7
    scale = np.max(np.abs(m))
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = eps
        mp, _ = _pose(grid, mk, pos + dp, rot)
        mm, _ = _pose(grid, mk, pos - dp, rot)
        fd = (mp - mm) / (2 * eps)
        # WHEN compared with central differences (trilinear is smooth inside a cell; a point
        # whose step crosses a cell face of a disc sees a kink there, so a few may differ)
        err = np.abs(fd - g[:, k]) / (scale / grid.step)
        # THEN the analytic gradient is the derivative almost everywhere
        assert np.median(err) < 1e-6
        assert np.mean(err < 1e-5) > 0.9


@pytest.mark.parametrize("width", [0.01, 0.3, 1.5, 7.0])
def test_running_median_equals_numpy_per_window(width: float) -> None:
    # GIVEN irregular times, ties among the values and windows of odd and even counts
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.0, 60.0, 3000))
    x = np.round(rng.normal(size=t.size), 1)
    lo = np.searchsorted(t, t - 0.5 * width, side="left")
    hi = np.searchsorted(t, t + 0.5 * width, side="right")
    # WHEN the compiled sliding median runs
    got = kernel.window_medians(x, lo, hi)
    # THEN it is numpy's median of every window, bit for bit
    ref = np.array([np.median(x[a:b]) for a, b in zip(lo, hi, strict=True)])
    assert np.array_equal(got, ref)
    assert len(set(np.diff(hi - lo))) > 1  # the windows did change size
