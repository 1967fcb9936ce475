"""Inclinometer corrections (thesis section 5.2.3, eqs. 4-8) and inclinometer-aided levelling.

Two sources of inclinometer data:

* synthetic readings built here from the thesis' coefficients -- the true angles plus the
  eqs. 7-8 cross-axis deviations plus a turn-on null offset (0.05 deg) and noise (0.02 deg),
  then the inverse of the eqs. 4-5 transfer correction -- with ADIS16405 accelerometer errors
  from sweepmap.sim.sensors (turn-on bias ~50 mg);
* the simulator's ``tilt-table`` preset (sweepmap.sim, ``[inclinometer] enabled``), whose
  inclinometer model is the same chain plus a 40 ms response, clipping and 12-bit quantisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sweepmap import rotations
from sweepmap.calibration import inclinometer as inc
from sweepmap.calibration.alignment import level, specific_force_at_rest
from sweepmap.conventions import DEG
from sweepmap.physics import earth
from sweepmap.physics import inclinometer as physics_incl
from sweepmap.sim import sensors

G = 9.81


def _readings(truth: np.ndarray, rng: np.random.Generator, null: np.ndarray, n: int = 100):
    """Mean raw inclinometer readings [rad] of n samples at (K, 2) true angles [rad]."""
    cor = truth + inc.thesis_cross_axis_deviation(truth[..., 0], truth[..., 1]) + null
    samples = cor[..., None, :] + rng.normal(0, inc.THESIS_NOISE, (*cor.shape[:-1], n, 2))
    raw = inc.thesis_inverse_transfer(samples[..., 0], samples[..., 1])
    return raw.mean(axis=-2)


def _grid(step_deg: float = 2.0, limit_deg: float = 8.0) -> np.ndarray:
    a = np.arange(-limit_deg, limit_deg + 1e-9, step_deg)
    return np.array([(p, r) for p in a for r in a]) * DEG


def _rmse_deg(x: np.ndarray, axis: int | None = None) -> np.ndarray:
    return np.degrees(np.sqrt(np.mean(np.square(x), axis=axis)))


def test_degree_coefficients_convert_to_radians() -> None:
    theta_deg = np.array([-7.5, -1.0, 0.0, 3.0, 8.0])
    a2, a1, a0 = inc.THESIS_TRANSFER_DEG[0]
    expected_deg = a2 * theta_deg**2 + a1 * theta_deg + a0  # thesis eq. 4, degrees
    got = inc.thesis_transfer_correction(theta_deg * DEG, 0.0)[:, 0]
    np.testing.assert_allclose(got, expected_deg * DEG, rtol=1e-12)
    c = np.array([0.5, -0.2, 0.01])
    d = np.array([0, 1, 3])
    np.testing.assert_allclose(
        inc.rad_to_deg_coefficients(inc.deg_to_rad_coefficients(c, d), d), c, rtol=1e-12
    )
    # eqs. 7-8 in degrees at (2, -3) deg, pitch: 0.093 - 0.081*2 - 0.082*(-3) ...
    t, r = 2.0, -3.0
    dp = (0.093 - 0.081 * t - 0.082 * r - 0.002 * t**2 - 0.003 * t * r + 0.001 * t**3
          + 0.003 * t * r**2 - 0.0001 * r**3)  # fmt: skip
    got = inc.thesis_cross_axis_deviation(t * DEG, r * DEG)
    assert float(got[0]) == pytest.approx(dp * DEG, rel=1e-12)
    # the device model the simulator applies is the same
    sim_dp, sim_dr = physics_incl.cross_axis_deviation_deg(np.array([t]), np.array([r]))
    np.testing.assert_allclose(np.degrees(got), [sim_dp[0], sim_dr[0]], rtol=1e-12)


def test_inverse_transfer_round_trip() -> None:
    x = np.linspace(-8, 8, 33) * DEG
    raw = inc.thesis_inverse_transfer(x, -x)
    back = inc.thesis_transfer_correction(raw[:, 0], raw[:, 1])
    np.testing.assert_allclose(back, np.column_stack([x, -x]), atol=1e-14)


def test_thesis_model_inverts_its_own_errors_exactly() -> None:
    truth = _grid(1.0)
    cor = truth + inc.thesis_cross_axis_deviation(truth[:, 0], truth[:, 1])
    raw = inc.thesis_inverse_transfer(cor[:, 0], cor[:, 1])
    corrected = inc.InclinometerCalibrator.from_thesis().transform(raw)
    np.testing.assert_allclose(corrected, truth, atol=1e-12)


def test_fit_on_synthetic_tilt_table() -> None:
    rng = np.random.default_rng(1)
    grid = _grid(2.0)  # 81 positions, +-8 deg
    meas = _readings(grid, rng, rng.normal(0, 0.05 * DEG, 2))
    forward = inc.InclinometerCalibrator().fit(meas, grid)
    inverse = inc.InclinometerCalibrator(cross_model="inverse").fit(meas, grid)
    transfer = inc.InclinometerCalibrator(cross_axis=False).fit(meas, grid)
    print(
        f"\nsynthetic tilt table (deg, pitch/roll): before {forward.rmse_before_deg.round(3)}, "
        f"transfer only {transfer.rmse_after_deg.round(3)}, + cross-axis (inverse model) "
        f"{inverse.rmse_after_deg.round(4)}, + cross-axis (forward) "
        f"{forward.rmse_after_deg.round(4)}"
    )
    assert np.all(forward.rmse_before_deg > 0.3)  # thesis Table 4/5: 0.57/0.27, 0.67/0.77
    assert np.all(transfer.rmse_after_deg > 0.2)  # the cross-axis error dominates (Table 5)
    assert np.all(forward.rmse_after_deg < 0.01)  # noise of a 100-sample mean: 0.002 deg
    assert np.all(inverse.rmse_after_deg < 0.1)
    assert np.all(forward.rmse_after_deg < inverse.rmse_after_deg)
    # on fresh positions between the grid points
    fresh = rng.uniform(-7.5, 7.5, (50, 2)) * DEG
    null = np.zeros(2)
    err = forward.transform(_readings(fresh, rng, null)) - fresh
    offset = forward.transform(_readings(np.zeros((1, 2)), rng, null))[0]  # the null drawn above
    assert np.all(_rmse_deg(err - offset, axis=0) < 0.01)
    # the fitted cross-axis coefficients resemble eqs. 7-8: the coupling terms (pitch
    # deviation per roll, roll deviation per pitch) and the cubic ones; stage 1 took part of
    # the offsets and own-axis slopes
    fitted = forward.coefficients_deg()["cross_axis"]
    thesis = inc.THESIS_CROSS_AXIS_DEG
    assert fitted[0, 2] == pytest.approx(thesis[0, 2], abs=0.01)
    assert fitted[1, 1] == pytest.approx(thesis[1, 1], abs=0.01)
    np.testing.assert_allclose(fitted[:, 6:], inc.THESIS_CROSS_AXIS_DEG[:, 6:], atol=3e-4)


def test_coefficient_uncertainties_match_their_scatter() -> None:
    grid = _grid(2.0)
    fits = []
    sds = []
    for seed in range(30):
        rng = np.random.default_rng(100 + seed)
        meas = _readings(grid, rng, np.zeros(2), n=10)
        cal = inc.InclinometerCalibrator().fit(meas, grid)
        fits.append(cal.transfer_coefficients_[:, 1:])
        sds.append(cal.transfer_sd_[:, 1:])
    scatter = np.std(fits, axis=0, ddof=1)
    reported = np.mean(sds, axis=0)
    np.testing.assert_allclose(scatter, reported, rtol=0.45)


def test_to_correction_round_trip() -> None:
    rng = np.random.default_rng(2)
    grid = _grid(2.0)
    meas = _readings(grid, rng, np.zeros(2))
    cal = inc.InclinometerCalibrator().fit(meas, grid)
    corr = cal.to_correction()
    back = inc.InclinometerCalibrator.from_correction(corr)
    np.testing.assert_allclose(back.transform(meas), cal.transform(meas), atol=1e-15)
    assert corr.rmse_after < corr.rmse_before


def test_bias_observability() -> None:
    pitch, roll = 3 * DEG, -2 * DEG
    bias_true = np.array([0.3, -0.2, 0.5])
    acc = specific_force_at_rest(pitch, roll, G) + bias_true
    full = inc.accelerometer_bias_from_inclinometer(acc, pitch, roll, G)
    np.testing.assert_allclose(full.bias, bias_true, atol=1e-12)
    across = inc.accelerometer_bias_from_inclinometer(acc, pitch, roll, G, include_vertical=False)
    up = full.expected / np.linalg.norm(full.expected)
    assert abs(float(across.bias @ up)) < 1e-12  # nothing along gravity
    # at the start attitude either correction levels to the inclinometer's angles ...
    for b in (full, across):
        p, r = inc.level_with_bias(acc, b.bias)
        assert float(p) == pytest.approx(pitch, abs=1e-12)
        assert float(r) == pytest.approx(roll, abs=1e-12)
    # ... but the vertical part scales every other tilt by (1 - b_v / g)
    other = specific_force_at_rest(8 * DEG, 0.0, G) + bias_true
    p_full, _ = inc.level_with_bias(other, full.bias)
    p_across, _ = inc.level_with_bias(other, across.bias)
    assert abs(float(p_full) - 8 * DEG) < 1e-12
    assert abs(float(p_across) - 8 * DEG) > 0.02 * 8 * DEG
    assert math.degrees(inc.levelling_error_from_bias(50 * sensors.MG, G)) == pytest.approx(
        2.86, abs=0.01
    )  # thesis: 50 mg -> 2.9 deg


def _levelling_session(seed: int, cal: inc.InclinometerCalibrator, grid: np.ndarray):
    """Start-up at a small tilt, then the tilt-table grid: errors [rad] (K, 2) of the levelling
    with the inclinometer-aided bias, without it, and with a raw-inclinometer bias."""
    spec = sensors.ADIS16405.accelerometer
    rng = np.random.default_rng(seed)
    triad = sensors.draw_triad(spec, np.random.default_rng(500 + seed), rng)

    def acc_mean(p: float, r: float) -> np.ndarray:
        f = np.tile(specific_force_at_rest(p, r, G), (100, 1))
        return sensors.measure_triad(f, triad, spec, 100.0, rng)[0].mean(axis=0)

    null = rng.normal(0, 0.05 * DEG, 2)  # this power-up's null offset
    start = rng.uniform(-2, 2, 2) * DEG
    raw_start = _readings(start[None], rng, null)[0]
    incl = cal.transform(raw_start)
    a0 = acc_mean(*start)
    bias = inc.accelerometer_bias_from_inclinometer(a0, incl[0], incl[1], G).bias
    bias_raw = inc.accelerometer_bias_from_inclinometer(a0, raw_start[0], raw_start[1], G).bias
    acc = np.array([acc_mean(p, r) for p, r in grid])
    out = []
    for b in (bias, np.zeros(3), bias_raw):
        p, r = inc.level_with_bias(acc, b)
        out.append(np.column_stack([p, r]) - grid)
    return out


def test_levelling_acceptance_synthetic() -> None:
    rng = np.random.default_rng(7)
    grid = _grid(2.0)
    cal_session_null = rng.normal(0, 0.05 * DEG, 2)
    cal = inc.InclinometerCalibrator().fit(_readings(grid, rng, cal_session_null), grid)
    errs = [_levelling_session(seed, cal, grid) for seed in range(8)]
    with_incl = _rmse_deg(np.concatenate([e[0] for e in errs]), axis=0)
    without = _rmse_deg(np.concatenate([e[1] for e in errs]), axis=0)
    raw_incl = _rmse_deg(np.concatenate([e[2] for e in errs]), axis=0)
    print(
        f"\nlevelling RMSE over 8 sessions (deg, pitch/roll): accelerometer alone "
        f"{without.round(2)}, with raw-inclinometer bias {raw_incl.round(3)}, with corrected-"
        f"inclinometer bias {with_incl.round(3)} (thesis Table 4: 0.69/0.70 -> 0.07/0.10)"
    )
    assert np.all(with_incl <= 0.1)
    assert np.all(without > 1.0)  # ADIS16405 turn-on bias ~50 mg -> ~2.9 deg
    assert np.all(raw_incl > with_incl)


# --- the simulator's tilt table --------------------------------------------------------------


def _static_windows(session, min_s: float = 2.0, settle_s: float = 0.5):
    """(start, end) times of the platform's static positions, from the truth trajectory (a
    tilt table logs its own positions); the first ``settle_s`` is left out."""
    tr = session.truth.trajectory
    step = rotations.angle_between(tr.quat_nb[:-1], tr.quat_nb[1:])
    still = np.r_[step < 1e-9, False]
    out, start = [], None
    for i, flag in enumerate(still):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if tr.time[i - 1] - tr.time[start] >= min_s:
                out.append((tr.time[start] + settle_s, tr.time[i - 1]))
            start = None
    return out


def _window_means(session, windows):
    tr = session.truth.trajectory
    t_inc = session.inclinometer.time
    incl = np.column_stack([session.inclinometer.pitch, session.inclinometer.roll])
    acc, inc_mean, ref = [], [], []
    for t0, t1 in windows:
        mi = (session.imu.time >= t0) & (session.imu.time <= t1)
        mk = (t_inc >= t0) & (t_inc <= t1)
        acc.append(session.imu.acc_i[mi].mean(axis=0))
        inc_mean.append(incl[mk].mean(axis=0))
        _, p, r = rotations.to_euler(tr.quat_nb[np.flatnonzero(mi)[0]])
        ref.append((float(p), float(r)))
    return np.array(acc), np.array(inc_mean), np.array(ref)


@pytest.fixture(scope="module")
def tilt_table_sessions():
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    return [simulate(load_scenario("tilt-table", seed=s)) for s in (1, 2)]


def test_simulated_tilt_table_calibration_and_levelling(tilt_table_sessions) -> None:
    calib, survey = tilt_table_sessions
    assert calib.inclinometer is not None and survey.inclinometer is not None
    _, inc1, ref1 = _window_means(calib, _static_windows(calib))
    assert len(ref1) >= 40
    cal = inc.InclinometerCalibrator().fit(inc1, ref1)
    print(
        f"\nsimulated tilt table ({len(ref1)} positions): inclinometer RMSE before "
        f"{cal.rmse_before_deg.round(3)}, transfer only {np.degrees(cal.rmse_transfer_).round(3)}"
        f", after {cal.rmse_after_deg.round(4)} deg (thesis Table 4: 0.57/0.27 -> 0.04/0.05)"
    )
    assert np.all(cal.rmse_before_deg > 0.2)
    assert np.all(cal.rmse_after_deg < 0.02)

    site = survey.config.site
    assert site is not None
    g = earth.normal_gravity(site.latitude, site.altitude_m)
    acc, inc2, ref2 = _window_means(survey, _static_windows(survey))
    incl0 = cal.transform(inc2[0])  # the initial static period: start-up
    bias = inc.accelerometer_bias_from_inclinometer(acc[0], incl0[0], incl0[1], g).bias
    p, r = inc.level_with_bias(acc[1:], bias)
    with_incl = _rmse_deg(np.column_stack([p, r]) - ref2[1:], axis=0)
    pu, ru = level(acc[1:])
    without = _rmse_deg(np.column_stack([pu, ru]) - ref2[1:], axis=0)
    print(
        f"levelling RMSE (deg, pitch/roll): accelerometer alone {without.round(2)}, with the "
        f"inclinometer-aided bias {with_incl.round(3)}"
    )
    assert np.all(with_incl <= 0.1)
    assert np.max(without) > 1.0
