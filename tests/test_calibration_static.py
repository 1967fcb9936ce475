"""Static-interval detection and orientation coverage (sweepmap.calibration.static).

Synthetic records with known poses, the simulator's 36-position routine (truth attitude), and
the real Xsens recording shipped with imu_tk (Tedaldi et al., ICRA 2014).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sweepmap import rotations
from sweepmap.calibration.static import (
    StaticIntervals,
    average_intervals,
    detect_static_intervals,
    orientation_coverage,
)
from sweepmap.conventions import DEG
from sweepmap.types import Session

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
XSENS = DATA / "imu_tk-xsens"
XSENS_G = 9.81744  # imu_tk's apps/test_imu_calib.cpp

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


# --- synthetic records ----------------------------------------------------------------------
def _steps(
    rng: np.random.Generator,
    levels: FloatArray,
    static_s: float,
    move_s: float,
    initial_s: float,
    fs: float = 100.0,
    noise: float = 0.01,
) -> tuple[FloatArray, FloatArray, list[tuple[float, float]]]:
    """(time, acc, truth static spans) of a record stepping through ``levels`` (K, 3) with
    linear moves of ``move_s``."""
    t_parts, spans = [], []
    t0 = 0.0
    segments = []
    for k, level in enumerate(levels):
        dur = initial_s if k == 0 else static_s
        spans.append((t0, t0 + dur))
        segments.append((t0, t0 + dur, level, level))
        t0 += dur
        if k + 1 < len(levels):
            segments.append((t0, t0 + move_s, level, levels[k + 1]))
            t0 += move_s
    t = np.arange(0.0, t0, 1.0 / fs)
    acc = np.empty((t.size, 3))
    for a, b, v0, v1 in segments:
        m = (t >= a) & (t < b)
        f = (t[m] - a) / (b - a)
        acc[m] = v0 + np.outer(f, v1 - v0)
    t_parts.append(t)
    return t, acc + rng.normal(0.0, noise, acc.shape), spans


@pytest.fixture
def stepped() -> tuple[FloatArray, FloatArray, list[tuple[float, float]]]:
    rng = np.random.default_rng(3)
    levels = np.array([[0, 0, 9.8], [0, 6.9, 6.9], [0, 9.8, 0], [6.9, 6.9, 0], [9.8, 0, 0]])
    return _steps(rng, levels, static_s=3.0, move_s=1.0, initial_s=10.0)


def test_finds_the_poses_with_their_means(stepped: tuple) -> None:
    t, acc, spans = stepped
    iv = detect_static_intervals(t, acc, initial_static_s=10.0, threshold_factor=3.0)
    assert isinstance(iv, StaticIntervals)
    assert len(iv) == 5
    starts = np.array([s for s, _ in spans])
    ends = np.array([e for _, e in spans])
    # a linear move raises the variance at once: boundaries within 0.15 s
    np.testing.assert_allclose(iv.start_time, starts, atol=0.15)
    np.testing.assert_allclose(iv.end_time, ends, atol=0.15)
    levels = np.array([[0, 0, 9.8], [0, 6.9, 6.9], [0, 9.8, 0], [6.9, 6.9, 0], [9.8, 0, 0]])
    np.testing.assert_allclose(iv.mean, levels, atol=0.01 * 5 / math.sqrt(150))
    np.testing.assert_allclose(iv.std, 0.01, rtol=0.2)
    # the core is the interval without half a window at each end
    h = iv.window_samples // 2
    assert iv.window_samples == 101
    np.testing.assert_array_equal(iv.core_start_index, iv.start_index + h)
    np.testing.assert_array_equal(iv.core_end_index, iv.end_index - h)
    np.testing.assert_array_equal(iv.count, iv.core_end_index - iv.core_start_index)
    assert iv.threshold == pytest.approx(3.0 * iv.reference_variance)
    # the reference is |var| of the initial 10 s: 3 axes of 0.01^2
    assert iv.reference_variance == pytest.approx(math.sqrt(3) * 1e-4, rel=0.1)
    assert iv.used_factor == 3.0 and iv.factor_scan == ()


def test_automatic_factor_is_the_start_of_a_stable_count(stepped: tuple) -> None:
    t, acc, _ = stepped
    iv = detect_static_intervals(t, acc, initial_static_s=10.0)
    factors = [f for f, _, _ in iv.factor_scan]
    counts = [n for _, n, _ in iv.factor_scan]
    assert factors == [float(k) for k in range(2, 11)]  # imu_tk's th_mult = 2 .. 10
    i = factors.index(iv.used_factor)
    assert counts[i] == counts[i + 1] == counts[i + 2] == len(iv) == 5
    assert all(counts[j] != counts[j + 1] or counts[j] != counts[j + 2] for j in range(i))


def test_score_chooses_the_factor(stepped: tuple) -> None:
    t, acc, _ = stepped
    seen = []

    def score(iv: StaticIntervals) -> float:
        seen.append(iv.used_factor)
        if iv.used_factor == 4.0:
            raise ValueError("this one cannot be calibrated")
        return abs(iv.used_factor - 6.5)

    # fewer than 12 intervals are never scored (imu_tk's min_num_intervals_)
    with pytest.raises(ValueError, match="scorable"):
        detect_static_intervals(t, acc, initial_static_s=10.0, score=score)
    assert seen == []
    rng = np.random.default_rng(4)
    levels = np.tile([[0, 0, 9.8], [0, 9.8, 0], [9.8, 0, 0]], (5, 1)).astype(float)
    t2, acc2, _ = _steps(rng, levels, static_s=3.0, move_s=1.0, initial_s=10.0)
    iv = detect_static_intervals(t2, acc2, initial_static_s=10.0, score=score)
    assert len(iv) == 15
    assert iv.used_factor in (6.0, 7.0)  # |f - 6.5| tie: the smaller factor wins
    assert iv.used_factor == 6.0
    assert [s for f, _, s in iv.factor_scan if f == 4.0] == [pytest.approx(math.nan, nan_ok=True)]


def test_without_initial_period_uses_the_noise_floor(stepped: tuple) -> None:
    t, acc, _ = stepped
    iv = detect_static_intervals(t, acc)
    assert len(iv) == 5
    assert iv.reference_variance == pytest.approx(math.sqrt(3) * 1e-4, rel=0.3)


def test_rotation_about_the_vertical_needs_the_gyro() -> None:
    """Two poses that differ only by a turn about the vertical: the accelerometer does not see
    the turn, the gyro does."""
    rng = np.random.default_rng(5)
    fs = 100.0
    t = np.arange(0.0, 20.0, 1.0 / fs)
    acc = np.tile([0.0, 0.0, 9.8], (t.size, 1)) + rng.normal(0, 0.01, (t.size, 3))
    gyro = rng.normal(0, 0.002, (t.size, 3))
    moving = (t >= 12.0) & (t < 14.0)
    gyro[moving, 2] += 0.5 * np.sin(math.pi * (t[moving] - 12.0) / 2.0)
    assert len(detect_static_intervals(t, acc, 10.0)) == 1
    iv = detect_static_intervals(t, acc, 10.0, gyro=gyro)
    assert len(iv) == 2
    assert iv.end_time[0] == pytest.approx(12.0, abs=0.25)
    assert iv.start_time[1] == pytest.approx(14.0, abs=0.25)


def test_short_pauses_are_dropped(stepped: tuple) -> None:
    t, acc, _ = stepped
    iv = detect_static_intervals(t, acc, 10.0, threshold_factor=3.0, min_duration_s=2.6)
    assert len(iv) == 1  # the cores of the 3 s poses last about 2 s; the initial 9 s


def test_input_errors(stepped: tuple) -> None:
    t, acc, _ = stepped
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        detect_static_intervals(t, acc[:, :2])
    with pytest.raises(ValueError, match="increasing"):
        detect_static_intervals(t[::-1], acc)
    with pytest.raises(ValueError, match="window"):
        detect_static_intervals(t, acc, initial_static_s=0.5)
    with pytest.raises(ValueError, match="gyro"):
        detect_static_intervals(t, acc, gyro=acc[:-1])


def test_average_intervals(stepped: tuple) -> None:
    t, acc, _ = stepped
    iv = detect_static_intervals(t, acc, 10.0, threshold_factor=3.0)
    rng = np.random.default_rng(6)
    other = rng.normal(0.0, 2.0, (t.size, 3)) + np.array([1.0, -2.0, 3.0])
    mean, sem = average_intervals(iv, other)
    assert mean.shape == sem.shape == (5, 3)
    k = 2
    chunk = other[iv.core_start_index[k] : iv.core_end_index[k]]
    np.testing.assert_allclose(mean[k], chunk.mean(axis=0))
    np.testing.assert_allclose(sem[k], chunk.std(axis=0, ddof=1) / math.sqrt(len(chunk)))
    np.testing.assert_allclose(mean, np.tile([1.0, -2.0, 3.0], (5, 1)), atol=5 * sem.max())
    acc_mean, _ = average_intervals(iv, acc)
    np.testing.assert_allclose(acc_mean, iv.mean)
    with pytest.raises(ValueError):
        average_intervals(iv, other[: iv.core_end_index[-1] - 1])


# --- orientation coverage -------------------------------------------------------------------
def _thesis_routine() -> FloatArray:
    """Gravity directions of 3 x 12 positions 30 deg apart about each sensor axis held
    horizontal (thesis section 5.2.2)."""
    a = np.arange(12) * 30 * DEG
    c, s = np.cos(a), np.sin(a)
    z = np.zeros(12)
    return np.vstack(
        [np.column_stack([z, c, s]), np.column_stack([s, z, c]), np.column_stack([c, s, z])]
    )


def test_coverage_of_the_thesis_routine() -> None:
    rep = orientation_coverage(9.8 * _thesis_routine())
    assert rep.ok and rep.warnings == []
    assert rep.counts.shape == (3, 4)
    assert rep.counts.min() >= 3
    # the 12 positions of its own series, 0, 30, ..., 330 deg: 3 per quadrant
    own = orientation_coverage(_thesis_routine()[:12]).counts[0]
    np.testing.assert_array_equal(own, [3, 3, 3, 3])
    # the other two series sit on the x quadrants' boundaries (along +-y, +-z) and count once;
    # 5 of each series' 12 are within 60 deg of the y-z plane on each side (in-plane part
    # >= 0.5; 0.45 here, clear of the rounding of cos 60 deg)
    wide = orientation_coverage(_thesis_routine(), min_in_plane=0.45)
    np.testing.assert_array_equal(wide.counts, np.full((3, 4), 3 + 5))


def test_coverage_warns_about_missing_quadrants() -> None:
    own = _thesis_routine()[:12]
    rep = orientation_coverage(np.delete(own, [7, 8], axis=0))  # 210 and 240 deg about x
    assert not rep.ok
    assert rep.counts[0, 2] == 1
    assert any(w.startswith("axis x, quadrant 3 (180-270 deg): 1 position") for w in rep.warnings)
    # a tilt-table routine (pitch and roll within 20 deg): gravity stays near +z, so about x
    # and y it covers two quadrants only and about z none
    a = np.linspace(-20, 20, 5) * DEG
    pitch, roll = (g.ravel() for g in np.meshgrid(a, a))
    up = np.column_stack(
        [-np.sin(pitch), np.cos(pitch) * np.sin(roll), np.cos(pitch) * np.cos(roll)]
    )
    tilt = orientation_coverage(9.8 * up)
    assert tilt.counts[2].sum() == 0 and np.isnan(tilt.angle[:, 2]).all()
    assert ((tilt.counts[:2] > 0).sum(axis=1) == 2).all()
    assert (tilt.counts[:2].sum(axis=1) == 25).all()
    assert len(tilt.warnings) == 2 + 2 + 4
    # a position far from the plane of an axis does not count for it
    tilted = orientation_coverage([[0.0, 0.3, 1.0]])
    assert tilted.counts[1].sum() == 1 and tilted.counts[2].sum() == 0


def test_coverage_angle_definition() -> None:
    u = np.array([[0.0, math.cos(0.3), math.sin(0.3)]])  # 0.3 rad about x from +y
    rep = orientation_coverage(u, min_per_quadrant=1)
    assert rep.angle[0, 0] == pytest.approx(0.3)
    np.testing.assert_array_equal(rep.counts[0], [1, 0, 0, 0])
    # positions within boundary_tol below a boundary go to the quadrant that starts there
    near = [[0.0, 1.0, -0.02], [0.0, 0.02, 1.0], [0.0, -0.02, 1.0], [0.0, -1.0, -0.02]]
    np.testing.assert_array_equal(orientation_coverage(near).counts[0], [1, 2, 1, 0])
    np.testing.assert_array_equal(
        orientation_coverage(near, boundary_tol=0.0).counts[0], [1, 1, 1, 1]
    )


# --- the simulator's 36-position routine ------------------------------------------------------
@pytest.fixture(scope="module")
def calibration_session() -> Session:
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    return simulate(load_scenario("calibration", seed=0))


def _truth_static_spans(session: Session, rate_limit: float) -> tuple[IntArray, IntArray]:
    assert session.truth is not None
    t = session.imu.time
    q = session.truth.trajectory.quat_nb
    rate = rotations.angle_between(q[:-1], q[1:]) / np.diff(t)
    static = np.concatenate([[True], rate < rate_limit]).astype(np.int8)
    d = np.diff(np.concatenate([[0], static, [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def test_simulated_routine(calibration_session: Session) -> None:
    """The initial static period plus one interval per position: 1 + 36 = 37."""
    imu = calibration_session.imu
    from sweepmap.sim.scenario import load_scenario

    initial = float(load_scenario("calibration").motion["initial_static_s"])
    iv = detect_static_intervals(imu.time, imu.acc_i, initial, gyro=imu.gyro_i)
    assert len(iv) == 37
    assert iv.duration[0] == pytest.approx(initial, abs=0.4)
    # truth static: rate below 0.01 rad/s (0.57 deg/s, the gyro's per-sample noise); the
    # smooth onset of a turn reaches it 0.1-0.2 s after its scheduled start
    s, e = _truth_static_spans(calibration_session, 0.01)
    assert len(s) == 37
    t = imu.time
    np.testing.assert_allclose(iv.start_time, t[s], atol=0.2)
    np.testing.assert_allclose(iv.end_time, t[e - 1], atol=0.2)
    # the cores hold no motion at all
    s0, e0 = _truth_static_spans(calibration_session, 1e-6)
    assert np.all(iv.core_start_index >= s0) and np.all(iv.core_end_index <= e0)
    # the accelerometer alone also finds them (every series turns about a horizontal axis)
    acc_only = detect_static_intervals(imu.time, imu.acc_i, initial)
    assert len(acc_only) == 37
    # and the routine covers every quadrant of every axis
    cov = orientation_coverage(iv.mean)
    assert cov.ok, cov.warnings


# --- the real Xsens recording of imu_tk ---------------------------------------------------------
@pytest.fixture(scope="module")
def xsens_acc() -> FloatArray:
    path = XSENS / "xsens_acc.mat"
    if not path.is_file():
        pytest.skip(f"real data not available: {path} (../shared/data is absent)")
    return np.loadtxt(path)


def _acc_rmse(means: FloatArray) -> float:
    """RMS of |T SF (a - b)| - g over interval means, 9-parameter least squares in counts."""

    def model(p: FloatArray) -> FloatArray:
        m = np.array([[1, 0, 0], [p[6], 1, 0], [p[7], p[8], 1]]) @ np.diag(p[3:6])
        return np.asarray(np.linalg.norm((means - p[:3]) @ m.T, axis=1) - XSENS_G)

    p0 = np.r_[np.full(3, 32768.0), np.full(3, 1 / 415), np.zeros(3)]
    scale = np.r_[np.full(3, 100.0), np.full(3, 1e-5), np.full(3, 1e-3)]
    res = least_squares(model, p0, x_scale=scale, method="lm")
    return float(np.sqrt(np.mean(res.fun**2)))


def test_xsens_intervals(xsens_acc: FloatArray) -> None:
    t, acc = xsens_acc[:, 0], xsens_acc[:, 1:]
    iv = detect_static_intervals(t, acc, initial_static_s=50.0)
    assert len(iv) >= 35  # published re-analyses: about 38
    assert len(iv) == 38
    assert iv.used_factor == 3.0
    assert iv.start_index[0] == 0 and iv.duration[0] == pytest.approx(51.9, abs=0.5)
    assert iv.count.min() >= 100  # imu_tk keeps intervals of >= 100 samples
    # imu_tk's own choice: the factor with the smallest accelerometer-calibration residual
    scored = detect_static_intervals(
        t, acc, initial_static_s=50.0, score=lambda v: _acc_rmse(v.mean)
    )
    assert len(scored) >= 35
    best = min(s for _, _, s in scored.factor_scan if math.isfinite(s))
    assert _acc_rmse(scored.mean) == pytest.approx(best)
    assert best < 0.0015  # published: about 0.0011 m/s^2
