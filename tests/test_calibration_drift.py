"""The in-run bias drift: its Allan-variance model and fit, and its share of the calibration's
uncertainties (the accelerometer parameters' errors against their reported sd, issue 3
acceptance 3)."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.noise import (
    FLICKER_FLOOR,
    GM_PEAK,
    GM_PEAK_TAU,
    allan_deviation,
    characterise_noise,
    fit_drift,
    gauss_markov_avar,
)
from sweepmap.calibration.run import calibrate_session
from sweepmap.calibration.scalar import ScalarFieldCalibrator
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.sensors import MG, gauss_markov
from sweepmap.sim.simulate import simulate

G = 9.81


def _white_plus_drift(seed: int, hours: float, rate: float, white: float, sd: float, tau: float):
    rng = np.random.default_rng(seed)
    n = int(hours * 3600 * rate)
    return gauss_markov(rng, n, 1.0 / rate, sd, tau) + rng.normal(
        0, white * math.sqrt(rate), (n, 3)
    )


def test_gauss_markov_allan_variance_identities():
    """GIVEN the closed form WHEN evaluated far below, far above and at its peak THEN it is a
    rate random walk of q = 2 sd^2 / tau_c, white noise of density sqrt(2 tau_c) sd, and peaks
    at 0.617 sd at 1.89 tau_c (IEEE Std 952 Annex C)."""
    sd, tc = 2e-3, 100.0
    short = np.array([1e-4, 1e-2, 0.5])
    np.testing.assert_allclose(
        gauss_markov_avar(short, sd, tc), sd**2 * 2 * short / (3 * tc), rtol=0.01
    )
    long = np.array([1e4, 1e5])
    np.testing.assert_allclose(gauss_markov_avar(long, sd, tc), 2 * sd**2 * tc / long, rtol=0.02)
    taus = np.geomspace(10, 2000, 4000)
    adev = np.sqrt(gauss_markov_avar(taus, sd, tc))
    assert adev.max() == pytest.approx(GM_PEAK * sd, rel=1e-3)
    assert taus[np.argmax(adev)] == pytest.approx(GM_PEAK_TAU * tc, rel=0.01)


def test_gauss_markov_allan_variance_matches_a_simulated_process():
    """The simulator's Gauss-Markov bias has the Allan deviation of the closed form (8 h at
    5 Hz, the Allan variance averaged over the three axes, up to 5 correlation times)."""
    rate, sd, tc = 5.0, 1e-3, 20.0
    x = gauss_markov(np.random.default_rng(3), int(8 * 3600 * rate), 1 / rate, sd, tc)
    curves = [allan_deviation(x[:, k], rate) for k in range(3)]
    taus = curves[0][0]
    adev = np.sqrt(np.mean([c[1] ** 2 for c in curves], axis=0))
    sel = (taus >= 1) & (taus <= 5 * tc)
    ratio = adev[sel] / np.sqrt(gauss_markov_avar(taus[sel], sd, tc))
    assert np.all(np.abs(ratio - 1) < 0.1), (taus[sel], ratio)


def test_fit_drift_recovers_the_process_from_two_hours():
    """GIVEN 2 h of white noise (0.5 mg/sqrt(Hz)) and a 0.2 mg, 100 s Gauss-Markov bias (the
    ADIS16405 of the simulator) WHEN characterised THEN each axis' drift is resolved within
    20 % in sd and 40 % in correlation time."""
    rate = 50.0
    x = _white_plus_drift(7, 2.0, rate, 0.5 * MG, 0.2 * MG, 100.0)
    report = characterise_noise(None, x, rate_hz=rate, unit="m/s^2")
    for axis in report.axes:
        assert axis.drift_resolved
        assert axis.drift_sd == pytest.approx(0.2 * MG, rel=0.2)
        assert axis.drift_tau == pytest.approx(100.0, rel=0.4)
        assert axis.white_noise == pytest.approx(0.5 * MG, rel=0.03)


def test_a_short_record_leaves_the_drift_unresolved():
    """Ten minutes cannot show a 100 s Gauss-Markov peak (at 190 s, needing ten clusters):
    the correlation time is NaN and the sd is the floor read as a peak, 0.664 B / 0.617."""
    rate = 50.0
    x = _white_plus_drift(8, 10 / 60, rate, 0.5 * MG, 0.2 * MG, 100.0)
    report = characterise_noise(None, x, rate_hz=rate)
    for axis in report.axes:
        assert not axis.drift_resolved and math.isnan(axis.drift_tau)
        assert axis.drift_sd == pytest.approx(FLICKER_FLOOR * axis.bias_instability / GM_PEAK)
    # the fit itself on a curve with no drift at all: white noise only is not a drift
    taus, adev, _ = allan_deviation(np.random.default_rng(9).normal(0, 1, int(3600 * rate)), rate)
    assert not fit_drift(taus, adev, 3600.0, rate, float(adev.min() / FLICKER_FLOOR))[2]


@pytest.fixture(scope="module")
def poses():
    """The 37 interval means and times of a simulated calibration routine, projected onto the
    exact sphere of its own fit: a noise-free geometry to add known errors to."""
    s = simulate(load_scenario("calibration", seed=0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = calibrate_session(s)
    iv = run.intervals
    fit = ScalarFieldCalibrator(run.gravity).fit(iv.mean)
    cal = fit.transform(iv.mean)
    clean = fit.inverse_transform(run.gravity * cal / np.linalg.norm(cal, axis=1, keepdims=True))
    sem = iv.std / np.sqrt(iv.count)[:, None]
    times = 0.5 * (iv.start_time + iv.end_time)
    return run.gravity, clean, sem, times


def test_sensitivity_matches_finite_differences(poses):
    g, clean, sem, _ = poses
    y = clean + np.random.default_rng(1).normal(0, 1, clean.shape) * sem
    for sigma in (None, float(np.median(sem))):
        fit = ScalarFieldCalibrator(g).fit(y, sigma=sigma)
        sens = fit.sensitivity(y)
        numeric = np.zeros_like(sens)
        for i in range(len(y)):
            for a in range(3):
                yy = y.copy()
                yy[i, a] += 1e-6
                numeric[:, i, a] = (
                    ScalarFieldCalibrator(g).fit(yy, sigma=sigma).params_ - fit.params_
                ) / 1e-6
        assert np.max(np.abs(sens - numeric)) < 0.01 * np.max(np.abs(numeric))
        if sigma is not None:
            # white noise alone reproduces the fit's own covariance
            cov = fit.parameter_covariance(y, np.full(len(y), sigma))
            np.testing.assert_allclose(np.sqrt(np.diag(cov)), fit.params_sd_, rtol=1e-6)


def test_drift_aware_uncertainties_are_consistent(poses):
    """GIVEN the routine's poses with white noise and a 0.2 mg, 100 s Gauss-Markov drift
    WHEN fitted 300 times THEN the errors over the drift-aware sd have sd within 0.85-1.15 for
    all nine parameters, the residual ratio averages 1, while white noise alone
    underestimates the offsets' sd by more than 1.4x."""
    g, clean, sem, times = poses
    rng = np.random.default_rng(2)
    dt = np.abs(times[:, None] - times[None, :])
    chol = np.linalg.cholesky((0.2 * MG) ** 2 * np.exp(-dt / 100.0))
    z_drift, z_white, ratios = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fits of noise-free data stop "far" from a zero sd
        truth = ScalarFieldCalibrator(g).fit(clean).params_
        for _ in range(300):
            y = clean + rng.normal(0, 1, clean.shape) * sem + chol @ rng.normal(0, 1, clean.shape)
            fit = ScalarFieldCalibrator(g).fit(y)
            args = (y, sem, times, 0.2 * MG, 100.0)
            err = fit.params_ - truth
            z_drift.append(err / np.sqrt(np.diag(fit.parameter_covariance(*args))))
            z_white.append(err / np.sqrt(np.diag(fit.parameter_covariance(y, sem))))
            ratios.append(fit.residual_ratio(*args))
    sd_drift = np.std(z_drift, axis=0)
    assert np.all((sd_drift > 0.85) & (sd_drift < 1.15)), sd_drift
    assert np.all(np.std(z_white, axis=0)[6:9] > 1.4)
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.1)


def test_calibrate_session_takes_the_noise_of_a_long_static(tmp_path):
    """GIVEN a calibration session and 20 min of the same IMU lying still WHEN calibrated with
    it THEN the noise figures are that recording's, the offsets' sd hold the drift and the
    file keeps the drift model; a moving or too short recording is refused."""
    cal_s = simulate(load_scenario("calibration", seed=4))
    static = simulate(load_scenario("imu-static", seed=5, duration_s=1200.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = calibrate_session(cal_s)
        run = calibrate_session(cal_s, noise_static=static)
    noise = run.calibration.noise
    assert noise is not None and noise.duration_s == pytest.approx(1200.0, abs=1.0)
    assert np.all(noise.acc_bias_drift_sd > 0.1 * MG) and np.all(noise.acc_bias_drift_sd < 0.5 * MG)
    assert any("noise figures given" in w for w in run.warnings)
    acc = run.calibration.accelerometer
    assert np.all(
        acc.bias_sd
        > 1.3 * ScalarFieldCalibrator(plain.gravity).fit(plain.intervals.mean).params_sd_[6:9]
    )
    back = read_calibration(write_calibration(run.calibration, tmp_path / "c.toml"))
    np.testing.assert_array_equal(back.noise.acc_bias_drift_sd, noise.acc_bias_drift_sd)
    np.testing.assert_array_equal(back.noise.acc_bias_drift_tau_s, noise.acc_bias_drift_tau_s)
    # the same figures given as NoiseParameters give the same calibration uncertainties
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = calibrate_session(cal_s, noise=noise)
    np.testing.assert_allclose(again.calibration.accelerometer.bias_sd, acc.bias_sd)
    short = simulate(load_scenario("imu-static", seed=5, duration_s=10.0))
    with pytest.raises(ValueError, match="lasts"):
        calibrate_session(cal_s, noise_static=short)
    with pytest.raises(ValueError, match="not static"):
        calibrate_session(cal_s, noise_static=cal_s)


def test_noise_table_drift_keys_are_optional_and_checked(tmp_path):
    """A file from before the drift model reads with NaN drift; a zero correlation time is an
    error naming the key."""
    cal_s = simulate(load_scenario("calibration", seed=4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate_session(cal_s).calibration
    path = write_calibration(cal, tmp_path / "c.toml")
    text = path.read_text()
    lines = text.splitlines()
    kept, skip = [], False
    for line in lines:  # drop the four multi-line drift arrays
        if line.startswith(("acc_bias_drift", "gyro_bias_drift")):
            skip = not line.rstrip().endswith("]")
            continue
        if skip:
            skip = not line.strip().startswith("]")
            continue
        kept.append(line)
    old = tmp_path / "old.toml"
    old.write_text("\n".join(kept) + "\n")
    back = read_calibration(old)
    assert np.all(np.isnan(back.noise.acc_bias_drift_sd))
    assert np.allclose(back.noise.acc_noise_density, cal.noise.acc_noise_density)
    bad = dataclasses.replace(
        cal, noise=dataclasses.replace(cal.noise, acc_bias_drift_tau_s=np.zeros(3))
    )
    with pytest.raises(CalibrationFileError, match="acc_bias_drift_tau_s"):
        read_calibration(write_calibration(bad, tmp_path / "bad.toml"))


def test_cli_noise_from(tmp_path):
    """`sweepmap calibrate --noise-from`: a calibration file's [noise] is used and written;
    a path that is neither a session nor a calibration file, or a file without [noise], is a
    clear error and no calibration is written."""
    from typer.testing import CliRunner

    from sweepmap.cli import app
    from sweepmap.io.session import write_session

    runner = CliRunner()
    cal_dir = tmp_path / "cal"
    write_session(simulate(load_scenario("calibration", seed=4)), cal_dir)
    first = runner.invoke(
        app, ["calibrate", str(cal_dir), "-o", str(tmp_path / "a.toml"), "--no-plot"]
    )
    assert first.exit_code == 0, first.output
    source = read_calibration(tmp_path / "a.toml")
    ok = runner.invoke(
        app,
        [
            "calibrate",
            str(cal_dir),
            "-o",
            str(tmp_path / "b.toml"),
            "--no-plot",
            "--noise-from",
            str(tmp_path / "a.toml"),
        ],
    )
    assert ok.exit_code == 0, ok.output
    np.testing.assert_array_equal(
        read_calibration(tmp_path / "b.toml").noise.acc_bias_drift_sd,
        source.noise.acc_bias_drift_sd,
    )
    bad = runner.invoke(
        app,
        [
            "calibrate",
            str(cal_dir),
            "-o",
            str(tmp_path / "c.toml"),
            "--noise-from",
            str(tmp_path / "nope.toml"),
        ],
    )
    assert bad.exit_code != 0 and "--noise-from" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "c.toml").exists()
    no_noise = dataclasses.replace(source, noise=None)
    write_calibration(no_noise, tmp_path / "n.toml")
    bad = runner.invoke(
        app,
        [
            "calibrate",
            str(cal_dir),
            "-o",
            str(tmp_path / "d.toml"),
            "--noise-from",
            str(tmp_path / "n.toml"),
        ],
    )
    assert bad.exit_code != 0 and "no [noise]" in bad.output
    assert not (tmp_path / "d.toml").exists()
