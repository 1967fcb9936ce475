"""Scalar-field calibration (thesis section 5.2.1): recovery, statistical consistency, real data.

Physics and statistics checks of :mod:`sweepmap.calibration.scalar`: the fitted nine
parameters of the sensor error model (eq. 1) must match the simulator's truth within their
reported uncertainties, those uncertainties must be right (chi-square over 100 devices), the
residual must sit at the noise floor, LM and Thin-Shell must agree, and on the real Xsens
recording of imu_tk the figures published for it must be reproduced.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import stats

from sweepmap.calibration.scalar import (
    PARAM_NAMES,
    ScalarFieldCalibrator,
    initial_guess,
    leave_one_out_rmse,
)
from sweepmap.sim.sensors import ADIS16405, TriadTruth, draw_triad

FloatArray = NDArray[np.float64]
G = 9.81
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
XSENS_ACC = DATA / "imu_tk-xsens" / "xsens_acc.mat"
XSENS_G = 9.81744  # imu_tk's example application


def thesis_positions(
    magnitude: float = G, rng: np.random.Generator | None = None, jitter_deg: float = 0.0
) -> FloatArray:
    """(36, 3) static field vectors of the thesis' 3 x 12 positions (Fig. 2): 12 orientations
    30 deg apart about each of x, y, z (three per quadrant), optionally jittered."""
    angles = np.radians(np.arange(12) * 30.0 + 15.0)
    c, s, z = np.cos(angles), np.sin(angles), np.zeros(12)
    v = np.vstack([np.c_[z, c, s], np.c_[s, z, c], np.c_[c, s, z]])
    if rng is not None and jitter_deg > 0:
        v = v + rng.normal(0.0, math.radians(jitter_deg), v.shape)
    return np.asarray(magnitude * v / np.linalg.norm(v, axis=1, keepdims=True))


def distort(truth: TriadTruth, true_vectors: FloatArray) -> FloatArray:
    """The simulator's error model ``y_m = inv(T SF) y_true + b`` (no noise)."""
    return np.asarray(np.linalg.solve(truth.correction, true_vectors.T).T + truth.bias)


def truth_params(truth: TriadTruth) -> FloatArray:
    return np.concatenate([truth.misalignment, truth.scale, truth.bias])


# --- 1. recovery ----------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["lm", "thin-shell"])
def test_recovers_known_errors_si(method: str) -> None:
    rng = np.random.default_rng(11)
    truth = TriadTruth(
        bias=np.array([0.25, -0.12, 0.40]),
        scale=np.array([1.012, 0.985, 1.004]),
        misalignment=np.radians([0.8, -1.5, 0.4]),
    )
    sigma = 2e-3  # m/s^2 per averaged component
    y_m = distort(truth, thesis_positions(G, rng, 3.0)) + rng.normal(0, sigma, (36, 3))
    cal = ScalarFieldCalibrator(G, method=method).fit(y_m, sigma=sigma)
    z = (cal.params_ - truth_params(truth)) / cal.params_sd_
    assert np.all(np.abs(z) < 3.0), dict(zip(PARAM_NAMES, z.round(2), strict=True))
    assert cal.converged_
    # the residual is at the noise floor: E[RMSE^2] = sigma^2 (N - 9) / N
    assert 0.6 * sigma < cal.rmse_after_ < 1.3 * sigma
    assert cal.rmse_before_ > 50 * cal.rmse_after_
    assert cal.n_samples_ == 36 and cal.method_ == method
    assert len(cal.cost_history_) >= 2 and cal.cost_history_[-1] == pytest.approx(cal.rmse_after_)
    np.testing.assert_allclose(cal.matrix_, truth.correction, atol=5 * cal.params_sd_[3:6].max())
    # transform reproduces the true vectors; inverse_transform undoes it
    true_v = thesis_positions(G)
    raw = distort(truth, true_v)
    np.testing.assert_allclose(cal.transform(raw), true_v, atol=0.02)
    np.testing.assert_allclose(cal.inverse_transform(cal.transform(raw)), raw, atol=1e-10)
    assert cal.transform(raw[0]).shape == (3,)


@pytest.mark.parametrize("method", ["lm", "thin-shell"])
def test_recovers_raw_counts_without_a_seed(method: str) -> None:
    """16-bit counts (SF ~ 1/415 m/s^2 per count, b ~ 32768): the same code, no initial guess."""
    rng = np.random.default_rng(5)
    truth = TriadTruth(
        bias=np.array([32768 + 420.0, 32768 - 610.0, 32768 + 150.0]),
        scale=np.array([1 / 414.4, 1 / 412.1, 1 / 418.5]),
        misalignment=np.radians([0.3, -0.2, 0.6]),
    )
    sigma = 0.3  # counts
    y_m = distort(truth, thesis_positions(XSENS_G, rng, 5.0)) + rng.normal(0, sigma, (36, 3))
    cal = ScalarFieldCalibrator(XSENS_G, method=method).fit(
        y_m, sigma=sigma, nominal=(32768.0, 1 / 415.0)
    )
    z = (cal.params_ - truth_params(truth)) / cal.params_sd_
    assert np.all(np.abs(z) < 3.0), dict(zip(PARAM_NAMES, z.round(2), strict=True))
    floor = sigma / 415.0  # m/s^2
    assert cal.rmse_after_ < 1.3 * floor
    assert cal.rmse_before_ > 0.1  # nominal scale and bias are ~1 % off
    assert 0.5 < cal.reduced_chi2_ < 2.0


def test_sigma_none_uses_the_residual_scale() -> None:
    rng = np.random.default_rng(2)
    truth = TriadTruth(np.array([0.1, 0.2, -0.1]), np.array([1.0, 1.01, 0.99]), np.zeros(3))
    sigma = 1e-3
    y_m = distort(truth, thesis_positions(G, rng, 2.0)) + rng.normal(0, sigma, (36, 3))
    known = ScalarFieldCalibrator(G).fit(y_m, sigma=sigma)
    estimated = ScalarFieldCalibrator(G).fit(y_m)
    np.testing.assert_allclose(estimated.params_, known.params_, atol=0.05 * known.params_sd_.min())
    # the two sds differ by the ratio of the residual scale to sigma
    ratio = estimated.params_sd_ / known.params_sd_
    expected = math.sqrt(known.reduced_chi2_)
    np.testing.assert_allclose(ratio, expected, rtol=0.02)
    assert math.isnan(estimated.reduced_chi2_)
    # per-interval sigma (intervals averaging different numbers of samples) weights the fit
    n_avg = rng.integers(20, 400, 36)
    sig_i = 0.01 / np.sqrt(n_avg)
    y_m = distort(truth, thesis_positions(G, rng, 2.0)) + rng.normal(0, 1, (36, 3)) * sig_i[:, None]
    weighted = ScalarFieldCalibrator(G).fit(y_m, sigma=sig_i)
    z = (weighted.params_ - truth_params(truth)) / weighted.params_sd_
    assert np.all(np.abs(z) < 3.0)
    assert weighted.optimality_gap_ < 1e-3


# --- 2. statistical consistency over 100 simulated ADIS16405 accelerometers ------------------


def test_statistical_consistency_adis16405() -> None:
    spec = ADIS16405.accelerometer
    rate_hz, n_avg = 100.0, 100  # each static position: the average of 100 samples (thesis)
    sigma = spec.noise_density * math.sqrt(rate_hz) / math.sqrt(n_avg)  # m/s^2
    n_seeds = 100
    z_lm = np.empty((n_seeds, 9))
    z_ts = np.empty((n_seeds, 9))
    d_lm_ts = np.empty((n_seeds, 9))
    rmse, chi2_red = np.empty(n_seeds), np.empty(n_seeds)
    iters: dict[str, list[tuple[int, int]]] = {"lm": [], "thin-shell": []}
    for seed in range(n_seeds):
        rng = np.random.default_rng([2017, seed])
        truth = draw_triad(spec, rng, rng)
        y_true = thesis_positions(G, rng, jitter_deg=3.0)
        y_m = distort(truth, y_true) + rng.normal(0.0, sigma, y_true.shape)
        lm = ScalarFieldCalibrator(G, method="lm").fit(y_m, sigma=sigma)
        ts = ScalarFieldCalibrator(G, method="thin-shell").fit(y_m, sigma=sigma)
        p_true = truth_params(truth)
        z_lm[seed] = (lm.params_ - p_true) / lm.params_sd_
        z_ts[seed] = (ts.params_ - p_true) / ts.params_sd_
        d_lm_ts[seed] = (ts.params_ - lm.params_) / lm.params_sd_
        rmse[seed] = lm.rmse_after_
        chi2_red[seed] = lm.reduced_chi2_
        iters["lm"].append((lm.n_iter_, lm.n_iter_settled_))
        iters["thin-shell"].append((ts.n_iter_, ts.n_iter_settled_))

    lo, hi = stats.chi2.ppf([0.005, 0.995], n_seeds)  # two-sided 1 %
    report = []
    for name, z in (("lm", z_lm), ("thin-shell", z_ts)):
        ssq = np.sum(z**2, axis=0)
        report.append(
            f"{name}: sum z^2 per parameter "
            + str(dict(zip(PARAM_NAMES, ssq.round(1).tolist(), strict=True)))
        )
        assert np.all((ssq > lo) & (ssq < hi)), report[-1]
        # and the normalised errors are N(0, 1) (KS per parameter, 1 %)
        p_ks = np.array([stats.kstest(z[:, j], "norm").pvalue for j in range(9)])
        assert np.all(p_ks > 0.01), p_ks
    for name, counts in iters.items():
        a = np.array(counts)
        n_it, settled = a[:, 0], a[:, 1]
        report.append(
            f"{name}: n_iter median {np.median(n_it):.0f} ({n_it.min()}-{n_it.max()}), settled"
            f" within 1 mg after median {np.median(settled):.0f} ({settled.min()}-{settled.max()})"
        )
    report.append(
        f"chi2 band ({lo:.1f}, {hi:.1f}); max |LM - TS| / sd = {np.abs(d_lm_ts).max():.3f}"
    )
    report.append(
        f"RMSE after / sigma: median {np.median(rmse) / sigma:.3f}, max {rmse.max() / sigma:.3f}"
    )
    report.append(f"reduced chi2 mean {chi2_red.mean():.3f}")
    print("\n".join(report))
    assert np.all(np.abs(d_lm_ts) < 3.0)
    assert np.all(rmse <= 1.5 * sigma)
    assert abs(chi2_red.mean() - 1.0) < 0.1  # sd of the mean: sqrt(2/27)/10 = 0.027


def test_iteration_counts_match_table_iv() -> None:
    """From the nominal model (SF = 1, b = 0, T = I) as the thesis starts, the RMSE settles
    within 1 mg of its final value in 1-2 LM iterations and about 6-7 Thin-Shell sweeps
    (Table IV, ADIS16405: LM 1, TS 7). Uses the module's internals to start at the nominal
    model; the estimator itself starts from an ellipsoid fit and settles sooner."""
    from scipy.optimize import least_squares

    from sweepmap.calibration import scalar

    spec = ADIS16405.accelerometer
    sigma = spec.noise_density  # 100 Hz, 100 samples averaged
    nominal = np.r_[np.zeros(3), np.ones(3), np.zeros(3)]
    half = np.r_[np.full(3, math.radians(3.0)), np.full(6, 0.05)]
    lm_counts, ts_counts = [], []
    for seed in range(30):
        rng = np.random.default_rng([2017, seed])
        truth = draw_triad(spec, rng, rng)
        x = distort(truth, thesis_positions(G, rng, 3.0)) + rng.normal(0, sigma, (36, 3))
        x = x / G  # the normalisation of the nominal model: centre 0, radius G
        history: list[float] = []

        def jac(theta: FloatArray, x: FloatArray = x, history: list[float] = history) -> FloatArray:
            history.append(scalar._rmse(theta, x))
            return scalar._jacobian(theta, x)

        res = least_squares(scalar._residuals, nominal, jac=jac, method="lm", args=(x,))
        history.append(scalar._rmse(res.x, x))
        lm_counts.append(scalar._settled(history, 1e-3))
        _, _, ts_history, _ = scalar._thin_shell(x, nominal.copy(), half, 100, 1e-10)
        ts_counts.append(scalar._settled(ts_history, 1e-3))
    print(
        f"from nominal: LM settles after {np.bincount(lm_counts)} iterations (count per 0, 1, ..),"
        f" TS after median {np.median(ts_counts)} ({min(ts_counts)}-{max(ts_counts)}) sweeps"
    )
    assert max(lm_counts) <= 2
    assert 5 <= np.median(ts_counts) <= 8


def test_leave_one_out_exceeds_the_fit_residual() -> None:
    rng = np.random.default_rng(8)
    truth = draw_triad(ADIS16405.accelerometer, rng, rng)
    sigma = 5e-3
    y_m = distort(truth, thesis_positions(G, rng, 3.0)) + rng.normal(0, sigma, (36, 3))
    cal = ScalarFieldCalibrator(G).fit(y_m)
    loo = leave_one_out_rmse(y_m, G)
    # the prediction error of a new orientation: about sigma * sqrt(1 + 9/N), > rmse_after
    assert cal.rmse_after_ < loo < 2.0 * sigma


# --- 3. the real Xsens recording (imu_tk) ------------------------------------------------------


def _xsens_static_means(
    t: FloatArray, raw: FloatArray, init_s: float = 50.0, k: float = 8.0
) -> FloatArray:
    """Test fixture, not the package's detector: imu_tk-style static intervals.

    The norm of the per-axis variance over a centred 1 s window is compared with k times that
    of the initial static period; runs of at least 1 s below it are static and averaged.
    """
    dt = float(np.median(np.diff(t)))
    w = round(1.0 / dt)
    n, h = len(raw), w // 2
    c1 = np.vstack([np.zeros(3), np.cumsum(raw, axis=0)])
    c2 = np.vstack([np.zeros(3), np.cumsum(raw * raw, axis=0)])
    lo = np.clip(np.arange(n) - h, 0, n)
    hi = np.clip(np.arange(n) + h + 1, 0, n)
    cnt = (hi - lo)[:, None]
    var = (c2[hi] - c2[lo]) / cnt - ((c1[hi] - c1[lo]) / cnt) ** 2
    threshold = k * np.linalg.norm(raw[t < t[0] + init_s].var(axis=0))
    static = np.linalg.norm(var, axis=1) < threshold
    edges = np.flatnonzero(np.diff(np.r_[0, static.astype(int), 0]))
    return np.array(
        [
            raw[s:e].mean(axis=0)
            for s, e in zip(edges[::2], edges[1::2], strict=True)
            if t[e - 1] - t[s] >= 1.0
        ]
    )


@pytest.fixture(scope="module")
def scalar_xsens_means() -> FloatArray:
    if not XSENS_ACC.exists():
        pytest.skip(f"real data not available ({XSENS_ACC} absent)")
    data = np.loadtxt(XSENS_ACC)
    return _xsens_static_means(data[:, 0], data[:, 1:4])


def test_xsens_accelerometer(scalar_xsens_means: FloatArray) -> None:
    means = scalar_xsens_means
    assert len(means) >= 35
    lm = ScalarFieldCalibrator(XSENS_G, method="lm").fit(means, nominal=(32768.0, 1 / 415.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Thin-Shell must converge to the LM minimum here
        ts = ScalarFieldCalibrator(XSENS_G, method="thin-shell", max_iter=300).fit(means)
    loo = leave_one_out_rmse(means, XSENS_G)
    inv_sf = 1.0 / lm.scale_
    d = (ts.params_ - lm.params_) / lm.params_sd_
    sd = lm.params_sd_
    print(
        f"Xsens: {len(means)} intervals; RMSE before (nominal 32768, 1/415) {lm.rmse_before_:.4f}"
        f" m/s^2, after {lm.rmse_after_:.2e} m/s^2 = {lm.rmse_after_ / XSENS_G:.2e} g;"
        f" LOO-CV {loo:.2e} m/s^2 = {loo / XSENS_G:.2e} g\n"
        f"  1/SF {inv_sf.round(3)} counts/(m/s^2), bias - 32768 {(lm.bias_ - 32768).round(2)},"
        f" misalignment {np.degrees(lm.misalignment_).round(4)} deg\n"
        f"  sd: 1/SF {(sd[3:6] * inv_sf**2).round(4)}, bias {sd[6:9].round(3)},"
        f" misalignment {np.degrees(sd[0:3]).round(4)} deg; cond {lm.condition_number_:.2f}\n"
        f"  LM {lm.n_iter_} iterations (settled {lm.n_iter_settled_}); TS {ts.n_iter_} sweeps"
        f" (settled {ts.n_iter_settled_}); TS RMSE {ts.rmse_after_:.3e};"
        f" max |TS - LM| / sd {np.abs(d).max():.4f}"
    )
    assert lm.rmse_after_ <= 1.2e-4 * XSENS_G
    assert np.all((inv_sf > 405) & (inv_sf < 425))
    assert np.all(np.abs(lm.bias_ - 32768) < 1500)
    assert 0.5 < lm.rmse_before_ < 2.0  # published: about 1.0 m/s^2 with nominal scale and bias
    assert lm.rmse_after_ < loo < 2.0 * lm.rmse_after_
    assert np.all(np.abs(d) < 0.1)
    assert ts.rmse_after_ <= 1.2e-4 * XSENS_G


# --- 4. errors ----------------------------------------------------------------------------------


def _good_samples() -> FloatArray:
    rng = np.random.default_rng(1)
    return thesis_positions(G, rng, 3.0) + rng.normal(0, 1e-3, (36, 3))


def test_nan_is_refused() -> None:
    y = _good_samples()
    y[4, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ScalarFieldCalibrator(G).fit(y)


def test_too_few_samples() -> None:
    with pytest.raises(ValueError, match="at least 10"):
        ScalarFieldCalibrator(G).fit(_good_samples()[:9])
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        ScalarFieldCalibrator(G).fit(np.ones((36, 2)))


def test_coplanar_samples_are_refused() -> None:
    rng = np.random.default_rng(3)
    circle = thesis_positions(G)[:12] + rng.normal(0, 1e-4, (12, 3))  # rotations about x only
    ring = np.vstack([circle, circle[::-1] + rng.normal(0, 1e-4, (12, 3))])
    with pytest.raises(ValueError, match="one plane"):
        ScalarFieldCalibrator(G).fit(ring)


def test_two_axis_coverage_warns_ill_conditioned() -> None:
    rng = np.random.default_rng(4)
    y = thesis_positions(G)[:24] + rng.normal(0, 1e-3, (24, 3))  # about x and y only
    with pytest.warns(RuntimeWarning, match="condition number"):
        cal = ScalarFieldCalibrator(G).fit(y)
    assert cal.condition_number_ > 100


def test_bad_arguments() -> None:
    y = _good_samples()
    with pytest.raises(ValueError, match="method"):
        ScalarFieldCalibrator(G, method="newton").fit(y)
    with pytest.raises(ValueError, match="sigma"):
        ScalarFieldCalibrator(G).fit(y, sigma=-1.0)
    with pytest.raises(ValueError, match="sigma"):
        ScalarFieldCalibrator(G).fit(y, sigma=np.ones(5))
    with pytest.raises(ValueError, match="reference_magnitude"):
        ScalarFieldCalibrator(0.0).fit(y)
    with pytest.raises(RuntimeError, match="not fitted"):
        ScalarFieldCalibrator(G).transform(y)


def test_estimator_contract() -> None:
    cal = ScalarFieldCalibrator(G, method="thin-shell", max_iter=7)
    assert cal.get_params()["max_iter"] == 7
    assert cal.set_params(max_iter=50) is cal and cal.max_iter == 50
    y = _good_samples()
    assert cal.fit(y) is cal
    assert not hasattr(ScalarFieldCalibrator(), "params_")


def test_initial_guess_of_a_sphere() -> None:
    y = thesis_positions(4000.0) + np.array([32768.0, 32000.0, 33000.0])
    centre, radii = initial_guess(y)
    np.testing.assert_allclose(centre, [32768.0, 32000.0, 33000.0], atol=1e-6)
    np.testing.assert_allclose(radii, 4000.0, rtol=1e-9)


def test_as_triad_calibration_applies_the_same_model() -> None:
    y = _good_samples()
    cal = ScalarFieldCalibrator(G).fit(y)
    triad = cal.to_triad_calibration("m/s^2")
    np.testing.assert_allclose(triad.apply(y), cal.transform(y), atol=1e-12)
    np.testing.assert_allclose(triad.scale_sd, cal.params_sd_[3:6])
    assert triad.static_intervals == 36 and triad.method == "lm" and triad.reference == G
