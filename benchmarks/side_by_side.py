"""sweepmap's navigation beside pyins on the same IMU data and the same marker fixes (issue 4,
acceptance 5), in one run.

For each seed: simulate a ``pinpoint`` session of the calibrated device, run sweepmap's
markers and navigation (:func:`sweepmap.pipeline.markers_and_navigation`: the real marker
stage in the loop), then pyins' feedback filter (:func:`pyins_compare.run_pyins`) on the same
calibrated IMU samples with the same marker fixes (same positions, same along/across
covariances), the same noise figures and the same initial alignment; both get zero-velocity
updates over the static start. Reported: horizontal RMSE of the coil centre against truth
after the first fix, and microseconds per IMU sample (sweepmap: the aided filter plus
smoother, ``navigate``; pyins: its filter, as it has no smoother), each timed in the same
process on the same data.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from navigation_bench import NEES_BAND_3, errors
from pyins_compare import NoiseParameters, run_pyins

from sweepmap import rotations
from sweepmap.calibration.alignment import initial_alignment
from sweepmap.calibration.model import Calibration, apply_calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.navigation import navigate
from sweepmap.pipeline import markers_and_navigation
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.sensors import ADIS16405
from sweepmap.sim.simulate import simulate
from sweepmap.types import MarkerFixes, NavTrajectory, Session


def _horizontal_rmse(time_s: np.ndarray, pos: np.ndarray, session: Session, t_from: float) -> float:
    assert session.truth is not None
    tr = session.truth.trajectory
    truth = np.column_stack([np.interp(time_s, tr.time, tr.position_n[:, k]) for k in range(2)])
    sel = time_s >= t_from
    err = pos[sel, :2] - truth[sel]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _fix_covariances(fixes: MarkerFixes) -> np.ndarray:
    """(N, 2, 2) site-frame covariances of the fixes from their along/across sds."""
    c, s = np.cos(fixes.axis), np.sin(fixes.axis)
    u = np.stack([c, s], axis=1)
    w = np.stack([-s, c], axis=1)
    return (
        fixes.sd_along[:, None, None] ** 2 * u[:, :, None] * u[:, None, :]
        + fixes.sd_across[:, None, None] ** 2 * w[:, :, None] * w[:, None, :]
    )


def _pyins(session: Session, cal: Calibration, fixes: MarkerFixes, nav: NavTrajectory) -> dict:
    assert cal.noise is not None and cal.accelerometer is not None and cal.gyroscope is not None
    imu = apply_calibration(session.imu, cal)
    site = session.config.site
    assert site is not None and imu.mag_i is not None
    t = imu.time
    static = t < t[0] + 4.0
    r_bi = rotations.as_matrix(session.config.imu.quat_bi)
    # the datasheet's turn-on bias repeatability on top of the calibration's own uncertainty:
    # the same bias priors sweepmap's filter uses for a calibrated device
    acc_bias_sd = np.hypot(cal.accelerometer.bias_sd, math.sqrt(2) * ADIS16405.accelerometer.bias_initial)
    gyro_bias_sd = np.hypot(cal.gyroscope.bias_sd, math.sqrt(2) * ADIS16405.gyroscope.bias_initial)
    noise = NoiseParameters(
        acc_noise_density=cal.noise.acc_noise_density,
        gyro_noise_density=cal.noise.gyro_noise_density,
        acc_bias_instability=cal.noise.acc_bias_instability,
        gyro_bias_instability=cal.noise.gyro_bias_instability,
        acc_bias_sd=acc_bias_sd,
        gyro_bias_sd=gyro_bias_sd,
        bias_correlation_s=100.0,
    )
    n_static = int(static.sum())
    al = initial_alignment(
        r_bi @ imu.acc_i[static].mean(axis=0),
        r_bi @ imu.mag_i[static].mean(axis=0),
        site,
        acc_sd=np.hypot(cal.noise.acc_noise_density * 10.0 / math.sqrt(n_static), acc_bias_sd),
        mag_sd=0.05,
    )
    sd_ypr = np.sqrt(np.diag(al.covariance))
    out = run_pyins(
        imu,
        session.config.imu.lever_arm_b,
        session.config.imu.quat_bi,
        fixes.time,
        fixes.position_n,
        None,
        site.latitude,
        site.longitude,
        site.altitude_m,
        nav.position_n[0],  # the same start as sweepmap's (the static start's position)
        np.zeros(3),
        noise,
        initial_quat_nb=al.quat_nb,
        site_azimuth_rad=site.azimuth,
        fix_cov=_fix_covariances(fixes),
        initial_position_sd=0.05,
        initial_velocity_sd=0.01,
        initial_level_sd_rad=float(max(sd_ypr[1], sd_ypr[2])),
        initial_yaw_sd_rad=float(sd_ypr[0]),
        zupt_time=np.arange(t[0] + 0.1, t[0] + 4.5, 0.1),
    )
    return out


def side_by_side(
    seeds: list[int], calibration: Calibration | None = None, preset: str = "pinpoint"
) -> dict[str, Any]:
    """Both filters on the same data per seed; per-seed rows, pooled accuracy, medians.

    sweepmap's figures are those of acceptance 1 of issue 4 (smoothed coil centre after the
    initial static: horizontal RMSE, along-track RMSE along the marker axis, 95th percentile,
    vertical RMSE; NEES in the 95 % chi-square band, filtered and smoothed), with the fixes of
    the real marker stage; the marker stage's recall is given per seed.
    """
    cal = calibration or calibrate_session(simulate(load_scenario("calibration"))).calibration
    rows = []
    pooled: dict[str, list[np.ndarray]] = {k: [] for k in ("h", "a", "v", "nf", "ns")}
    for seed in seeds:
        session = simulate(replace(load_scenario(preset), seed=seed))
        det, _, _ = markers_and_navigation(session, cal)
        assert det is not None and session.truth is not None
        fixes = det.fixes
        t0 = time.perf_counter()
        nav = navigate(session, fixes, calibration=cal)  # timed: the aided filter + smoother
        sweep_s = time.perf_counter() - t0
        best = nav.best
        es, ef = errors(session, nav, True), errors(session, nav, False)
        for key, arr in (("h", es["horizontal"]), ("a", es["along"]), ("v", es["vertical"]),
                         ("nf", ef["nees"]), ("ns", es["nees"])):
            pooled[key].append(arr)
        py = _pyins(session, cal, fixes, best)
        t_from = float(fixes.time[0]) if len(fixes) else float(best.time[0])
        passes = session.truth.marker_passes
        rows.append(
            {
                "seed": seed,
                "fixes": len(fixes),
                "truth_passes": 0 if passes is None else len(passes.time),
                "sweepmap_rmse_m": _horizontal_rmse(best.time, best.position_n, session, t_from),
                "sweepmap_filter_rmse_m": _horizontal_rmse(
                    nav.filtered.time, nav.filtered.position_n, session, t_from
                ),
                "pyins_rmse_m": _horizontal_rmse(py["time"], py["position_n"], session, t_from),
                "sweepmap_us": sweep_s / len(best.time) * 1e6,
                "pyins_us": float(py["us_per_sample"]),
            }
        )
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "seed"}
    cat = {k: np.concatenate(v) for k, v in pooled.items()}
    lo, hi = NEES_BAND_3

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2)))

    return {
        "preset": preset,
        "seeds": list(seeds),
        "rows": rows,
        "median": med,
        "horizontal_rmse_m": rms(cat["h"]),
        "along_rmse_m": rms(cat["a"]),
        "horizontal_p95_m": float(np.percentile(cat["h"], 95)),
        "vertical_rmse_m": rms(cat["v"]),
        "nees_in_band_filtered": float(np.mean((cat["nf"] > lo) & (cat["nf"] < hi))),
        "nees_in_band_smoothed": float(np.mean((cat["ns"] > lo) & (cat["ns"] < hi))),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(side_by_side([int(a) for a in sys.argv[1:]] or [1]), indent=2))
