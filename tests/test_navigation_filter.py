"""Navigation filter and smoother: accuracy, consistency, faults, outputs (reduced Monte Carlo;
the full one is benchmarks/navigation_bench.py)."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from sweepmap.conventions import TRAJECTORY_OUTPUT_COLUMNS
from sweepmap.navigation import NavigationConfig, navigate, write_nav_status, write_trajectory

_BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "navigation_bench.py"
_spec = importlib.util.spec_from_file_location("navigation_bench", _BENCH)
assert _spec is not None and _spec.loader is not None
nb = importlib.util.module_from_spec(_spec)
sys.modules["navigation_bench"] = nb
_spec.loader.exec_module(nb)


@pytest.fixture(scope="module")
def calibration():
    return nb.device_calibration()


@pytest.fixture(scope="module")
def runs(calibration):
    out = []
    for seed in (1, 2, 3):
        s = nb.survey("pinpoint", seed, duration_s=40.0)
        fx = nb.fixes_from_truth(s, np.random.default_rng(1000 + seed))
        out.append((s, fx, navigate(s, fx, calibration=calibration)))
    return out


def test_pinpoint_accuracy(runs):
    """GIVEN pinpoint sessions with ADIS16405 errors, calibrated, and marker fixes of 2 mm along /
    2 cm across, WHEN navigated and smoothed, THEN the coil centre is within the issue's
    figures (with margin for 3 short seeds): horizontal RMSE < 1.3 cm, along < 5 mm,
    vertical < 7 mm."""
    e = [nb.errors(s, r) for s, _, r in runs]
    h = np.concatenate([x["horizontal"] for x in e])
    assert np.sqrt(np.mean(h**2)) < 0.013
    assert np.sqrt(np.mean(np.concatenate([x["along"] for x in e]) ** 2)) < 0.005
    assert np.sqrt(np.mean(np.concatenate([x["vertical"] for x in e]) ** 2)) < 0.007


def test_smoother_beats_filter(runs):
    for s, _, r in runs:
        es, ef = nb.errors(s, r, True), nb.errors(s, r, False)
        assert np.mean(es["horizontal"] ** 2) < np.mean(ef["horizontal"] ** 2)


def test_nees_consistency(runs):
    """Position NEES (3 dof) inside the two-sided 95 % chi-square band in >= 80 % of epochs for
    the filter and the smoother (an over- or under-confident filter fails either side)."""
    lo, hi = nb.NEES_BAND_3
    for smoothed in (False, True):
        nees = np.concatenate([nb.errors(s, r, smoothed)["nees"] for s, _, r in runs])
        assert np.mean((nees > lo) & (nees < hi)) > 0.8


def test_nis_per_source_is_sane(runs):
    for _, _, r in runs:
        st = {x.source: x for x in r.sources}
        assert st["marker_position"].n_fused > 20
        for name in ("marker_position", "marker_speed", "turn_zupt", "marker_height"):
            assert 0.2 < st[name].nis_mean < 4.0, name


def test_static_and_turns_detected_from_the_imu(runs):
    """The initial static (5 s) is found, and about two reversals per sweep period."""
    for s, _, r in runs:
        t = s.imu.time
        assert r.static[(t > 0.5) & (t < 4.0)].all()
        assert not r.static[(t > 8) & (t < 30)].any()
        assert 15 < len(r.turns) < 40


def _across_heading_velocity(session, times):  # type: ignore[no-untyped-def]
    """The true coil velocity across the head's heading [m/s] at ``times``."""
    from sweepmap import rotations

    tr = session.truth.trajectory
    v = np.column_stack(
        [np.interp(times, tr.time, np.gradient(tr.position_n[:, k], tr.time)) for k in (0, 1)]
    )
    k = np.clip(np.searchsorted(tr.time, times), 0, len(tr.time) - 1)
    x_n = rotations.as_matrix(tr.quat_nb[k])[:, :2, 0]
    x_n /= np.linalg.norm(x_n, axis=1, keepdims=True)
    return v[:, 1] * x_n[:, 0] - v[:, 0] * x_n[:, 1]


def test_turns_are_detected_with_the_static_gyro_bias_removed(calibration):
    """GIVEN an area scan (reversals up to 2.3 m from the operator) with a new turn-on gyro
    bias the calibration does not hold (seed 3: 0.7 deg/s about z), WHEN the turns are
    detected as the navigation does (the initial static's mean rate removed) and without that
    correction, THEN the coil's true velocity across the heading at the detected turns --
    which the turn ZUPT takes as zero -- is small and unbiased with it, and clearly larger
    without it (measured over 5 seeds: 8.1 against 17.6 mm/s RMS)."""
    from sweepmap.navigation.aiding.turns import turn_control
    from sweepmap.navigation.run import prepare

    s = nb.survey("area-scan", 3, duration_s=40.0)
    prep = prepare(s, None, calibration, NavigationConfig())
    assert abs(prep.rate_bias_b[2]) > 0.005  # rad/s: the GIVEN
    fixed = _across_heading_velocity(s, prep.turns)
    raw_rows = turn_control(prep.time, prep.gyro_b, prep.acc_b, prep.static, NavigationConfig())
    raw = _across_heading_velocity(s, raw_rows.time)
    assert len(fixed) > 8 and len(raw) > 8
    rms_fixed, rms_raw = np.sqrt(np.mean(fixed**2)), np.sqrt(np.mean(raw**2))
    assert rms_fixed < 0.012
    assert abs(np.mean(fixed)) < 3.0 * rms_fixed / np.sqrt(len(fixed))
    assert rms_fixed < 0.75 * rms_raw


def test_bad_fix_is_rejected_and_logged(calibration):
    """GIVEN one marker fix 0.5 m off along the axis, WHEN navigated, THEN its rows fail the
    5-sigma gate (status 0, test ratio > 1), no reset follows, and the trajectory differs from
    the clean run by no more than losing one fix does (< 2 cm, far from the 0.5 m)."""
    s = nb.survey("pinpoint", 4, duration_s=30.0)
    fx = nb.fixes_from_truth(s, np.random.default_rng(4))
    good = navigate(s, fx, calibration=calibration)
    k = len(fx) // 2
    pos = fx.position_n.copy()
    pos[k, 0] += 0.5
    bad = navigate(s, dataclasses.replace(fx, position_n=pos), calibration=calibration)
    tel = bad.telemetry
    near = np.abs(tel.time - fx.time[k]) < 0.006
    rows = np.flatnonzero((tel.source == "marker_position") & near)
    assert len(rows) == 2
    assert np.all(tel.status[rows] == 0)
    assert np.max(tel.test_ratio[rows]) > 1.0
    assert not bad.resets
    d = np.abs(bad.smoothed.position_n - good.smoothed.position_n).max()
    assert d < 0.02


def test_marker_gap_degrades_gracefully(calibration):
    """GIVEN no marker fixes for 10 s mid-session, WHEN navigated, THEN the filter's sigma grows
    in the gap and the error stays within 3 sigma in >= 85 % of the gap's epochs and within
    5 sigma always (filter and smoother; one seed, so the band is wide)."""
    s = nb.survey("pinpoint", 5, duration_s=40.0)
    fx = nb.fixes_from_truth(s, np.random.default_rng(5))
    keep = (fx.time < 18.0) | (fx.time > 28.0)
    gap = fx.select(keep)
    r = navigate(s, gap, calibration=calibration)
    tr = s.truth.trajectory
    m = (tr.time > 18.0) & (tr.time < 28.0)
    before = (tr.time > 12.0) & (tr.time < 17.0)
    assert r.filtered.position_sd_n[m, 0].max() > 3 * r.filtered.position_sd_n[before, 0].max()
    for traj in (r.filtered, r.smoothed):
        z = np.abs(traj.position_n[m, :2] - tr.position_n[m, :2]) / traj.position_sd_n[m, :2]
        assert np.mean(z < 3.0) > 0.85
        assert z.max() < 5.0


def test_rejected_source_resets_after_timeout(calibration):
    """GIVEN all fixes after 20 s shifted by 0.5 m (the markers moved), WHEN navigated, THEN the
    marker source is rejected, then resets after its timeout, the reset is logged with its
    position change, and the fixes are fused again."""
    s = nb.survey("pinpoint", 6, duration_s=50.0)
    fx = nb.fixes_from_truth(s, np.random.default_rng(6))
    pos = fx.position_n.copy()
    pos[fx.time > 20.0, 0] += 0.5
    cfg = NavigationConfig(reset_timeout_s=(("marker_position", 5.0),))
    r = navigate(s, dataclasses.replace(fx, position_n=pos), calibration=calibration, config=cfg)
    resets = [x for x in r.resets if x.source == "marker_position"]
    assert resets
    assert 24.0 < resets[0].time < 30.0
    assert abs(resets[0].state_change[0]) > 0.3
    tel = r.telemetry
    late = (tel.source == "marker_position") & (tel.time > resets[0].time + 1.0)
    assert np.mean(tel.status[late] == 1) > 0.9


def test_outputs(runs, tmp_path):
    s, _, r = runs[0]
    path = write_trajectory(r, tmp_path / "trajectory.csv")
    with path.open() as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == TRAJECTORY_OUTPUT_COLUMNS
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (len(s.imu.time), len(TRAJECTORY_OUTPUT_COLUMNS))
    assert np.all(data[:, 4] >= 0)
    status = write_nav_status(r, tmp_path / "nav_status.csv")
    with status.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(r.telemetry.time)
    assert {"marker_position", "range", "turn_zupt"} <= {x["source"] for x in rows}
    assert (tmp_path / "nav_resets.csv").exists()


def test_no_fixes_no_calibration_still_runs():
    s = nb.survey("pinpoint", 7, duration_s=12.0)
    r = navigate(s, None)
    assert np.all(np.isfinite(r.smoothed.position_n))
    assert r.smoothed.position_sd_n[-1, 0] > 0.05
