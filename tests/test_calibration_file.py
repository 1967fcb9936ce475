"""The calibration file: round trip, clear errors, and applying a calibration."""

from __future__ import annotations

import datetime as dt
import re

import numpy as np
import pytest

from sweepmap.calibration.file import CalibrationFileError, read_calibration, write_calibration
from sweepmap.calibration.model import (
    Calibration,
    NoiseParameters,
    TriadCalibration,
    apply_calibration,
    triad_matrix,
)
from sweepmap.sim.sensors import TriadTruth
from sweepmap.types import ImuData


def _triad(rng, units="m/s^2"):
    return TriadCalibration(
        bias=rng.normal(0, 0.1, 3),
        scale=1 + rng.normal(0, 0.01, 3),
        misalignment=rng.normal(0, 1e-3, 3),
        units=units,
        bias_sd=np.full(3, 1e-3),
        scale_sd=np.full(3, 1e-4),
        misalignment_sd=np.full(3, 1e-5),
        static_intervals=36,
        rmse_before=0.3,
        rmse_after=0.002,
        method="lm",
        iterations=3,
        reference=9.81,
    )


def _calibration():
    rng = np.random.default_rng(0)
    noise = NoiseParameters(
        np.full(3, 5e-3), np.full(3, 2e-3), np.full(3, 9e-4), np.full(3, 1e-4), duration_s=600.0
    )
    return Calibration(
        "adis16405 #1",
        dt.datetime(2026, 12, 14, 19, 0, tzinfo=dt.UTC),
        "cal",
        "si",
        _triad(rng),
        _triad(rng, "rad/s"),
        _triad(rng, "uT"),
        noise,
    )


def test_round_trip(tmp_path):
    cal = _calibration()
    back = read_calibration(write_calibration(cal, tmp_path / "c.toml"))
    for name in ("accelerometer", "gyroscope", "magnetometer"):
        a, b = getattr(cal, name), getattr(back, name)
        np.testing.assert_allclose(b.bias, a.bias, rtol=0, atol=0)
        np.testing.assert_allclose(b.misalignment, a.misalignment, rtol=1e-15)
        np.testing.assert_allclose(b.matrix, a.matrix, rtol=1e-14)
        assert (b.static_intervals, b.rmse_after, b.units) == (
            a.static_intervals,
            a.rmse_after,
            a.units,
        )
    np.testing.assert_array_equal(back.noise.gyro_noise_density, cal.noise.gyro_noise_density)
    assert back.created == cal.created and back.sensor == cal.sensor


def test_the_model_inverts_the_simulators_error_model():
    """A TriadCalibration holding the simulator's drawn errors undoes them exactly."""
    truth = TriadTruth(
        np.array([0.1, -0.2, 0.05]), np.array([1.01, 0.99, 1.002]), np.array([1e-3, -2e-3, 5e-4])
    )
    cal = TriadCalibration(truth.bias, truth.scale, truth.misalignment, "m/s^2")
    y = np.random.default_rng(1).normal(size=(50, 3))
    measured = np.linalg.solve(truth.correction, y.T).T + truth.bias
    np.testing.assert_allclose(cal.apply(measured), y, atol=1e-12)
    np.testing.assert_allclose(triad_matrix(truth.scale, truth.misalignment), truth.correction)


def test_apply_calibration_to_imu_data():
    cal = _calibration()
    raw = np.random.default_rng(2).normal(size=(10, 3))
    imu = ImuData(np.arange(10.0), raw, raw * 0.1, raw * 40)
    out = apply_calibration(imu, cal)
    np.testing.assert_allclose(out.acc_i, cal.accelerometer.apply(raw))
    np.testing.assert_allclose(out.mag_i, cal.magnetometer.apply(raw * 40))
    counts = Calibration("x", cal.created, raw_units="counts", accelerometer=cal.accelerometer)
    with pytest.raises(ValueError, match="gyroscope"):
        apply_calibration(imu, counts)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda s: s.replace('format = "sweepmap-calibration/1"', 'format = "x"'), "format"),
        (lambda s: s.replace('raw_units = "si"', 'raw_units = "volts"'), "raw_units"),
        (lambda s: re.sub(r"\nscale = \[[^\]]*\]", "\nscale = [1, 2]", s, count=1), "scale"),
        (lambda s: s + "\n[extra]\na = 1\n", "extra"),
        (
            lambda s: s.replace("static_intervals = 36", 'static_intervals = "many"', 1),
            "static_intervals",
        ),
        (lambda s: s + "\nthis is not toml [", "TOML"),
    ],
)
def test_bad_files_name_the_key(tmp_path, edit, needle):
    path = write_calibration(_calibration(), tmp_path / "c.toml")
    path.write_text(edit(path.read_text()))
    with pytest.raises(CalibrationFileError, match=needle):
        read_calibration(path)


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationFileError, match="no such"):
        read_calibration(tmp_path / "none.toml")


def test_calibrators_follow_the_estimator_contract():
    """Parameters in __init__ stored unchanged, get_params/set_params round trip, unknown
    parameters refused (scikit-learn's contract)."""
    from sweepmap.calibration.gyro import GyroCalibrator
    from sweepmap.calibration.inclinometer import InclinometerCalibrator
    from sweepmap.calibration.magnetometer import MagnetometerCalibrator
    from sweepmap.calibration.scalar import ScalarFieldCalibrator

    for est in (ScalarFieldCalibrator(9.81, method="thin-shell"), GyroCalibrator(bias_from="all"),
                MagnetometerCalibrator(k_sigma=3.0), InclinometerCalibrator()):
        params = est.get_params()
        assert type(est)(**params).get_params() == params
        assert est.set_params(**params) is est
        with pytest.raises(ValueError, match="unknown parameter"):
            est.set_params(not_a_parameter=1)
        assert repr(est).startswith(type(est).__name__ + "(")
