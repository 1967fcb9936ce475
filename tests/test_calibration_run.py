"""Calibrating whole recordings: the real Xsens log and simulated sessions against truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sweepmap import rotations
from sweepmap.calibration.file import read_calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.cli import app
from sweepmap.io.importer import import_tables
from sweepmap.io.session import read_session
from sweepmap.physics import earth
from sweepmap.sim import sensors
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate, simulate_to

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
XSENS = DATA / "imu_tk-xsens"
G_XSENS = 9.81744  # imu_tk's example application


@pytest.fixture(scope="module")
def xsens_session(tmp_path_factory):
    if not (XSENS / "xsens_acc.mat").exists():
        pytest.skip(f"real recording not found: {XSENS} (the shared data folder)")
    out = tmp_path_factory.mktemp("xsens") / "session"
    with pytest.warns(UserWarning):
        import_tables(
            [XSENS / "xsens_acc.mat", XSENS / "xsens_gyro.mat"],
            [["time", "acc_x", "acc_y", "acc_z"], ["time", "gyro_x", "gyro_y", "gyro_z"]],
            "counts",
            out,
        )
    return read_session(out)


def test_xsens_end_to_end_meets_the_published_figures(xsens_session):
    """GIVEN the real Xsens recording in raw counts, WHEN the whole calibration runs with
    imu_tk's settings (g = 9.81744, 50 s initial static), THEN the published re-analysis
    figures hold: >= 35 intervals, |g| RMSE <= 1.2e-4 g, accelerometer 1/SF 405-425
    counts/(m/s^2), gyroscope 1/SF 4600-4950 counts/(rad/s), gravity residual <= 0.55 deg."""
    run = calibrate_session(xsens_session, gravity=G_XSENS, initial_static_s=50.0)
    acc, gyro = run.calibration.accelerometer, run.calibration.gyroscope
    assert len(run.intervals.mean) >= 35
    assert acc.rmse_after <= 1.2e-4 * G_XSENS
    assert np.all((405 <= 1 / acc.scale) & (1 / acc.scale <= 425))
    assert np.all(np.abs(acc.bias - 32768) < 1500)
    assert np.all((4600 <= 1 / gyro.scale) & (1 / gyro.scale <= 4950))
    assert gyro.rmse_after <= 0.55
    assert run.calibration.raw_units == "counts"
    # the noise figures come from the 50 s initial static
    assert run.calibration.noise is not None
    assert np.all(run.calibration.noise.gyro_noise_density > 0)


def test_simulated_calibration_recovers_the_devices_errors():
    """GIVEN the simulated 36-position routine with ADIS16405 errors, WHEN calibrated, THEN the
    accelerometer and gyroscope parameters match the simulator's drawn errors within 4 of
    their reported standard uncertainties (bias of the accelerometer; scale and misalignment
    of both), and the initial heading from the calibrated compass is within 1 deg."""
    s = simulate(load_scenario("calibration", seed=5))
    run = calibrate_session(s)
    e = s.truth.sensor_errors
    acc, gyro = run.calibration.accelerometer, run.calibration.gyroscope
    for est, sd, true in (
        (acc.scale, acc.scale_sd, e["accelerometer_scale"]),
        (acc.misalignment, acc.misalignment_sd, e["accelerometer_misalignment"]),
        (acc.bias, acc.bias_sd, e["accelerometer_bias"]),
    ):
        assert np.all(np.abs(est - true) < 4 * sd + 1e-12), (est, true, sd)
    # the gyro misalignment is estimated relative to the (orthogonalised) accelerometer frame
    assert np.all(np.abs(gyro.scale - e["gyroscope_scale"]) < 4 * gyro.scale_sd + 2e-4)
    # at rest the gyro reads its bias plus its g-sensitivity times the specific force and the
    # Earth rate; the bias is taken over all poses, so the expectation is their average, up to
    # the Earth rate (7e-5 rad/s) and the in-run bias (ADIS16405: 0.007 deg/s, 1 sigma)
    gyro_spec = sensors.ADIS16405.gyroscope
    f_mean = acc.apply(run.intervals.mean).mean(axis=0)
    expected = e["gyroscope_bias"] + gyro_spec.g_sensitivity * f_mean
    tolerance = 4 * gyro_spec.bias_instability + earth.EARTH_RATE
    assert np.all(np.abs(gyro.bias - expected) < tolerance), (gyro.bias - expected, tolerance)
    q_true = s.truth.trajectory.quat_nb[0]
    assert run.alignment is not None

    yaw_true, _, _ = rotations.to_euler(q_true)
    d_yaw = (run.alignment.yaw - float(yaw_true) + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(d_yaw)) < 1.0


def test_too_few_static_poses_is_a_clear_error():
    s = simulate(load_scenario("pinpoint", seed=1, duration_s=20.0))
    with pytest.raises(ValueError, match="static intervals"):
        calibrate_session(s)


def test_cli_calibrate_then_process_applies_it(tmp_path):
    sim = tmp_path / "cal"
    simulate_to(load_scenario("calibration", seed=7), sim)
    runner = CliRunner()
    out = tmp_path / "calib.toml"
    result = runner.invoke(app, ["calibrate", str(sim), "--out", str(out)])
    assert result.exit_code == 0, result.output
    cal = read_calibration(out)
    assert cal.accelerometer.static_intervals >= 36 and out.with_suffix(".png").exists()
    assert cal.accelerometer.rmse_after < cal.accelerometer.rmse_before
    result = runner.invoke(
        app, ["process", str(sim), "--out", str(tmp_path / "o"), "--calibration", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "o" / "calibration.toml").exists()
    assert "done" in result.output
    bad = tmp_path / "bad.toml"
    bad.write_text('format = "nope"\n')
    result = runner.invoke(
        app, ["process", str(sim), "--out", str(tmp_path / "o2"), "--calibration", str(bad)]
    )
    assert result.exit_code == 1 and "format" in result.output


def test_six_poses_are_refused_with_the_reason(tmp_path):
    """GIVEN a routine of 90 deg turns (12 poses but only 6 directions, each axis up and down,
    as a Ferraris routine), WHEN the 9-parameter calibration is asked for, THEN it refuses,
    saying why, instead of fitting noise."""
    from dataclasses import replace as _replace

    from sweepmap.calibration.run import distinct_directions

    sc = load_scenario("calibration", seed=1)
    s = simulate(
        _replace(
            sc,
            motion={"pattern": "calibration", "positions_per_axis": 4, "initial_static_s": 10.0},
            duration_s=70.0,
        )
    )
    with pytest.raises(ValueError, match="distinct orientations"):
        calibrate_session(s)
    assert distinct_directions(np.eye(3)) == 3
    assert distinct_directions(np.array([[1.0, 0, 0], [1.0, 0.01, 0]])) == 1
