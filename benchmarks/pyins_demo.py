"""pyins on a simulated pinpoint session: coil-centre horizontal RMSE and us per IMU sample.

    .venv/bin/python benchmarks/pyins_demo.py --seeds 1 2 3

Per seed: simulate ``pinpoint`` (60 s, ADIS16405-class IMU), build marker fixes from truth,
run :func:`pyins_compare.run_pyins`, print the horizontal RMSE of the coil centre against
truth (all IMU samples from the first fix on, and over the whole session) and the wall time.

Choices (the same inputs are meant for sweepmap's own filter in the side-by-side run):

* IMU: calibrated. The ``calibration`` preset (same ``device_seed`` as ``pinpoint``, so the
  same device) is simulated and calibrated once with
  ``sweepmap.calibration.run.calibrate_session``, and ``apply_calibration`` removes the
  constant bias, scale and misalignment from the pinpoint IMU. The raw IMU's 50 mg / 3 deg/s
  device biases are not what this benchmark is about; what remains is the session's turn-on
  bias, the in-run bias and the noise, which pyins estimates / models.
* Noise figures: from the calibration's ``NoiseParameters`` (white-noise densities and bias
  instability from its Allan analysis, per axis), with the simulator's Gauss-Markov
  correlation time (100 s). Initial bias sd (the random-constant part): the calibration's
  bias sd in quadrature with sqrt(2) x the ADIS16405 turn-on bias (calibration and survey
  sessions draw their own turn-on biases): 7.1 mg and 0.42 deg/s.
* Initial attitude: ``sweepmap.calibration.alignment.initial_alignment`` (levelling from the
  accelerometer, tilt-compensated compass yaw from the calibrated magnetometer) on the mean of
  the first 4 s of the static start, with its own covariance as the filter's initial sd.
* Initial position: the procedure's start point, the sweep line's centre at the nominal 0.1 m
  height (``[motion] centre_m``), sd 0.05 m; initial velocity zero (static start), sd 0.01 m/s.
* Fixes: one per truth marker pass (``truth.marker_passes``). The fix is the marker centre
  along the marker axis and the marker centre plus the pass's lateral offset across it,
  i.e. the coil-centre truth at that time, plus noise of sd 2 mm along and 20 mm across the
  axis (``--sd-along/--sd-across``); horizontal only (easting, northing), with the full
  along/across covariance rotated into site axes. ``--height-sd S`` adds the pass's coil
  height above the marker (+ noise S) as an upward component (off by default: sweepmap's
  ``MarkerFixes`` are 2-D). Range-sensor heights are not used.
* Zero-velocity updates: ``--zupt`` (on by default) adds pyins ``NedVelocity`` zero-velocity
  measurements every 0.1 s during the first 4.5 s (the preset's static start is 5 s); without
  them pyins coasts 6 s on the turn-on biases before the first marker fix.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from pyins_compare import NoiseParameters, run_pyins

from sweepmap import rotations
from sweepmap.calibration.alignment import initial_alignment
from sweepmap.calibration.model import apply_calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.sensors import ADIS16405
from sweepmap.sim.simulate import simulate


def marker_fixes(session, rng, sd_along, sd_across, height_sd=None):  # type: ignore[no-untyped-def]
    """Fixes from the truth marker passes: (time, position (N,2|3), cov (N,k,k), truth (N,3))."""
    mp = session.truth.marker_passes
    markers = {m.id: m for m in session.markers}
    tr = session.truth.trajectory
    rows, covs, truth = [], [], []
    for t, mid, lat, h in zip(mp.time, mp.marker_id, mp.lateral_offset, mp.height, strict=True):
        m = markers[str(mid)]
        u = np.array([math.cos(m.axis), math.sin(m.axis)])
        w = np.array([-u[1], u[0]])
        p = np.array([m.easting, m.northing]) + lat * w
        p = p + rng.normal(0, sd_along) * u + rng.normal(0, sd_across) * w
        rot = np.column_stack([u, w])
        cov = rot @ np.diag([sd_along**2, sd_across**2]) @ rot.T
        true_p = np.array([np.interp(t, tr.time, tr.position_n[:, j]) for j in range(3)])
        if height_sd is not None:
            up = h - m.depth_m + rng.normal(0, height_sd)
            p = np.append(p, up)
            c3 = np.zeros((3, 3))
            c3[:2, :2] = cov
            c3[2, 2] = height_sd**2
            cov = c3
        rows.append(p)
        covs.append(cov)
        truth.append(true_p)
    return mp.time.copy(), np.array(rows), np.array(covs), np.array(truth)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--sd-along", type=float, default=0.002)
    ap.add_argument("--sd-across", type=float, default=0.020)
    ap.add_argument("--height-sd", type=float, default=None)
    ap.add_argument("--no-zupt", dest="zupt", action="store_false")
    ap.add_argument("--raw", action="store_true", help="skip the calibration (raw SI IMU)")
    ap.add_argument("--datasheet-noise", action="store_true",
                    help="ADIS16405 datasheet noise figures instead of the calibration's")
    args = ap.parse_args(argv)

    cal = calibrate_session(simulate(load_scenario("calibration"))).calibration
    nz = cal.noise
    turn_on_acc = math.sqrt(2) * ADIS16405.accelerometer.bias_initial
    turn_on_gyro = math.sqrt(2) * ADIS16405.gyroscope.bias_initial
    if args.raw:
        acc_bias_sd = ADIS16405.accelerometer.bias_constant
        gyro_bias_sd = ADIS16405.gyroscope.bias_constant
    else:
        acc_bias_sd = np.hypot(cal.accelerometer.bias_sd, turn_on_acc)
        gyro_bias_sd = np.hypot(cal.gyroscope.bias_sd, turn_on_gyro)
    acc_spec, gyro_spec = ADIS16405.accelerometer, ADIS16405.gyroscope
    noise = NoiseParameters(
        acc_noise_density=acc_spec.noise_density if args.datasheet_noise else nz.acc_noise_density,
        gyro_noise_density=gyro_spec.noise_density if args.datasheet_noise else nz.gyro_noise_density,
        acc_bias_instability=acc_spec.bias_instability if args.datasheet_noise else nz.acc_bias_instability,
        gyro_bias_instability=gyro_spec.bias_instability if args.datasheet_noise else nz.gyro_bias_instability,
        acc_bias_sd=acc_bias_sd,
        gyro_bias_sd=gyro_bias_sd,
        bias_correlation_s=ADIS16405.accelerometer.bias_correlation_s,
    )

    print(f"{'seed':>4} {'fixes':>5} {'RMSE_h after 1st fix [mm]':>26} {'RMSE_h all [mm]':>16} "
          f"{'RMSE at fixes [mm]':>18} {'yaw0 err [deg]':>14} {'wall [s]':>8} {'us/sample':>9}")
    for seed in args.seeds:
        scen = dataclasses.replace(load_scenario("pinpoint"), seed=seed)
        session = simulate(scen)
        imu = session.imu if args.raw else apply_calibration(session.imu, cal)
        site = session.config.site
        t = imu.time
        static = t < t[0] + 4.0
        acc_mean = imu.acc_i[static].mean(axis=0)
        mag_mean = imu.mag_i[static].mean(axis=0)
        n_static = int(static.sum())
        # the IMU is mounted with quat_bi; the alignment works in body axes
        r_bi = rotations.as_matrix(session.config.imu.quat_bi)
        al = initial_alignment(
            r_bi @ acc_mean,
            r_bi @ mag_mean,
            site,
            acc_sd=np.hypot(np.asarray(nz.acc_noise_density) * math.sqrt(100.0) / math.sqrt(n_static), acc_bias_sd),
            mag_sd=0.05,
        )
        sd_ypr = np.sqrt(np.diag(al.covariance))

        rng = np.random.default_rng(1000 + seed)
        ft, fp, fcov, ftruth = marker_fixes(session, rng, args.sd_along, args.sd_across, args.height_sd)
        zupt = np.arange(t[0] + 0.1, t[0] + 4.5, 0.1) if args.zupt else None

        centre = np.array([*scen.motion.get("centre_m", [0.0, 0.0]), 0.1])
        out = run_pyins(
            imu,
            session.config.imu.lever_arm_b,
            session.config.imu.quat_bi,
            ft,
            fp,
            None,
            site.latitude,
            site.longitude,
            site.altitude_m,
            centre,
            np.zeros(3),
            noise,
            initial_quat_nb=al.quat_nb,
            site_azimuth_rad=site.azimuth,
            fix_cov=fcov,
            initial_position_sd=0.05,
            initial_velocity_sd=0.01,
            initial_level_sd_rad=float(max(sd_ypr[1], sd_ypr[2])),
            initial_yaw_sd_rad=float(sd_ypr[0]),
            zupt_time=zupt,
        )
        tr = session.truth.trajectory
        truth_p = np.column_stack([np.interp(out["time"], tr.time, tr.position_n[:, j]) for j in range(3)])
        err = out["position_n"][:, :2] - truth_p[:, :2]
        after = out["time"] >= ft[0]
        rmse_after = float(np.sqrt(np.mean(np.sum(err[after] ** 2, axis=1))))
        rmse_all = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
        fix_err = fp[:, :2] - ftruth[:, :2]
        rmse_fix = float(np.sqrt(np.mean(np.sum(fix_err**2, axis=1))))
        yaw_true = rotations.to_euler(tr.quat_nb[0])[0]
        yaw_err = math.degrees(float(np.angle(np.exp(1j * (al.yaw - yaw_true)))))
        print(f"{seed:>4} {len(ft):>5} {rmse_after * 1e3:>26.1f} {rmse_all * 1e3:>16.1f} "
              f"{rmse_fix * 1e3:>18.1f} {yaw_err:>14.2f} {out['wall_s']:>8.2f} {out['us_per_sample']:>9.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
