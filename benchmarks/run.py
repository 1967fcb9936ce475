"""``make bench``: measure the benchmark figures and write BENCHMARKS.md.

Each figure says what was measured, how, and on what machine. Timings are medians of
repeated runs with a peer measured in the same run, because the machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB; Python {platform.python_version()}, "
        f"numpy {np.__version__}; {platform.platform()}"
    )


def _child(code: str) -> dict:
    """Run ``code`` in a fresh single-threaded interpreter; it prints one JSON line."""
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


SIM_CODE = """
import json, os, resource, time
os.sched_setaffinity(0, {{0}})
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
sc = load_scenario("pinpoint", seed={seed}, duration_s={duration}, count_targets={targets})
t0 = time.perf_counter(); s = simulate(sc); t1 = time.perf_counter()
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"seconds": t1 - t0, "peak_rss_mib": rss, "imu": len(s.imu.time),
                  "detector": len(s.detector.time), "targets": len(s.truth.targets)}}))
"""

PEER_CODE = """
import json, os, time
import numpy as np
os.sched_setaffinity(0, {0})
rng = np.random.default_rng(0); a = rng.normal(size=(400, 400))
t0 = time.perf_counter()
for _ in range(20): np.linalg.svd(a)
print(json.dumps({"seconds": time.perf_counter() - t0}))
"""


def bench_simulator(repeats: int) -> dict:
    runs, peers = [], []
    for k in range(repeats):
        peers.append(_child(PEER_CODE)["seconds"])
        runs.append(_child(SIM_CODE.format(seed=k, duration=600.0, targets=20 - 3)))
    seconds = [r["seconds"] for r in runs]
    return {
        "median_s": statistics.median(seconds),
        "min_s": min(seconds),
        "max_s": max(seconds),
        "peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
        "repeats": repeats,
        "imu": runs[0]["imu"],
        "detector": runs[0]["detector"],
        "targets": runs[0]["targets"],
        "peer_median_s": statistics.median(peers),
        "ratio_to_peer": statistics.median(seconds) / statistics.median(peers),
    }


FIELD_CODE = """
import json, os, time
import numpy as np
os.sched_setaffinity(0, {0})
from sweepmap.physics import head as hd, soil as sl
head = hd.build_head()
rng = np.random.default_rng(0)
pts = rng.uniform(-0.3, 0.3, (1_000_000, 3)); pts[:, 2] -= 0.35
hd.coil_fields_b(head, pts[:10])
runs = []
for _ in range(3):
    t0 = time.perf_counter(); hd.coil_fields_b(head, pts); runs.append(time.perf_counter() - t0)
table = sl.SoilResponseTable.build(head)
n = 100_000
args = (rng.uniform(0, 10, n), rng.uniform(0, 10, n), rng.uniform(0.03, 0.3, n),
        rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n))
soil = []
for _ in range(3):
    t0 = time.perf_counter(); sl.soil_signal(table, sl.SoilModel(), *args); soil.append(time.perf_counter() - t0)
print(json.dumps({"field_s": sorted(runs)[1], "soil_s": sorted(soil)[1]}))
"""

FIT_CODE = """
import json, os, time, warnings
import numpy as np
os.sched_setaffinity(0, {0})
from sweepmap.calibration.scalar import ScalarFieldCalibrator
from sweepmap.calibration.static import detect_static_intervals
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
s = simulate(load_scenario("calibration", seed=0))
means = detect_static_intervals(s.imu.time, s.imu.acc_i, initial_static_s=10.0).mean[1:]
out = {"positions": len(means)}
for method in ("lm", "thin-shell"):
    ScalarFieldCalibrator(9.81, method=method).fit(means)
    times = []
    for _ in range(30):
        t0 = time.perf_counter()
        c = ScalarFieldCalibrator(9.81, method=method, max_iter=300).fit(means)
        times.append(time.perf_counter() - t0)
    out[method] = float(np.median(times)); out[method + "_iter"] = int(c.n_iter_)
print(json.dumps(out))
"""


def bench_kernels() -> dict:
    return _child(FIELD_CODE) | _child(FIT_CODE)


def bench_xsens() -> dict | None:
    """The real Xsens recording through `calibrate_session` (imu_tk's settings)."""
    xsens = ROOT.parent / "shared" / "data" / "imu_tk-xsens"
    if not (xsens / "xsens_acc.mat").exists():
        return None
    import tempfile
    import warnings

    from sweepmap.calibration.run import calibrate_session
    from sweepmap.calibration.scalar import ScalarFieldCalibrator, leave_one_out_rmse
    from sweepmap.io.importer import import_tables
    from sweepmap.io.session import read_session

    g = 9.81744
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = Path(tmp) / "xsens"
        import_tables(
            [xsens / "xsens_acc.mat", xsens / "xsens_gyro.mat"],
            [["time", "acc_x", "acc_y", "acc_z"], ["time", "gyro_x", "gyro_y", "gyro_z"]],
            "counts",
            out,
        )
        session = read_session(out)
        t0 = time.perf_counter()
        run = calibrate_session(session, gravity=g, initial_static_s=50.0)
        seconds = time.perf_counter() - t0
        means = run.intervals.mean
        ts = ScalarFieldCalibrator(g, method="thin-shell", max_iter=300).fit(means)
        lm = ScalarFieldCalibrator(g, method="lm").fit(means)
        loo = leave_one_out_rmse(means, g)
    acc, gyro = run.calibration.accelerometer, run.calibration.gyroscope
    return {
        "intervals": len(means),
        "acc_rmse_g": acc.rmse_after / g,
        "acc_inv_sf": (1 / acc.scale).tolist(),
        "acc_bias_offset": (acc.bias - 32768).tolist(),
        "loo_rmse_g": loo / g,
        "lm_ts_max_sd": float(np.max(np.abs(ts.params_ - lm.params_) / lm.params_sd_)),
        "ts_rmse_g": ts.rmse_after_ / g,
        "ts_iter": int(ts.n_iter_),
        "lm_iter": int(lm.n_iter_),
        "gyro_inv_sf": (1 / gyro.scale).tolist(),
        "gyro_residual_deg": gyro.rmse_after,
        "gyro_residual_before_deg": gyro.rmse_before,
        "seconds": seconds,
    }


def _one_seed(seed: int, noise: object = None) -> dict:
    import warnings

    from sweepmap.calibration.run import calibrate_session
    from sweepmap.calibration.scalar import ScalarFieldCalibrator
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = simulate(load_scenario("calibration", seed=seed))
        run = calibrate_session(s, noise=noise)  # type: ignore[arg-type]
        ts = ScalarFieldCalibrator(run.gravity, method="thin-shell", max_iter=300)
        sigma = float(np.median(run.intervals.std / np.sqrt(run.intervals.count)[:, None]))
        ts.fit(run.intervals.mean, sigma=sigma)
    e = s.truth.sensor_errors
    acc = run.calibration.accelerometer
    z = np.concatenate(
        [
            (acc.misalignment - e["accelerometer_misalignment"]) / acc.misalignment_sd,
            (acc.scale - e["accelerometer_scale"]) / acc.scale_sd,
            (acc.bias - e["accelerometer_bias"]) / acc.bias_sd,
        ]
    )
    lm_params = np.concatenate([acc.misalignment, acc.scale, acc.bias])
    lm_sd = np.concatenate([acc.misalignment_sd, acc.scale_sd, acc.bias_sd])
    return {
        "z": z.tolist(),
        "rmse": acc.rmse_after,
        "floor": sigma,
        "ts_lm": (np.abs(ts.params_ - lm_params) / lm_sd).max().item(),
        "lm_iter": acc.iterations,
        "ts_iter": int(ts.n_iter_),
        "scaled": any("residuals are" in w for w in run.warnings),
    }


def _summarise_z(rows: list[dict], seeds: int) -> dict:
    from scipy import stats

    z = np.array([r["z"] for r in rows])
    ssq = np.sum(z**2, axis=0)
    lo, hi = stats.chi2.ppf([0.005, 0.995], seeds)
    return {
        "ssq": ssq.tolist(),
        "band": [float(lo), float(hi)],
        "pass": bool(np.all((ssq > lo) & (ssq < hi))),
        "z_sd": z.std(axis=0).tolist(),
        "z_mean": z.mean(axis=0).tolist(),
        "scaled": int(sum(r["scaled"] for r in rows)),
    }


def bench_consistency(seeds: int) -> dict:
    """End to end: simulate the calibration preset, calibrate, compare with the drawn truth.

    The device's noise figures come once from the `imu-static` preset (two hours of the same
    device lying still, through one calibration); every seed is then calibrated with them,
    and once more with the figures of its own 60 s static start, for comparison.
    """
    import functools
    import time
    import warnings
    from concurrent.futures import ProcessPoolExecutor

    from sweepmap.calibration.run import calibrate_session
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.sensors import ADIS16405, MG
    from sweepmap.sim.simulate import simulate

    t0 = time.perf_counter()
    static_scenario = load_scenario("imu-static", seed=1000)
    static = simulate(static_scenario)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = simulate(load_scenario("calibration", seed=10_000))
        noise = calibrate_session(first, noise_static=static).calibration.noise
    assert noise is not None
    noise_s = time.perf_counter() - t0
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = list(pool.map(functools.partial(_one_seed, noise=noise), range(seeds)))
        own = list(pool.map(_one_seed, range(seeds)))
    rmse_ratio = np.array([r["rmse"] / r["floor"] for r in rows])
    spec = ADIS16405.accelerometer
    return {
        "seeds": seeds,
        **_summarise_z(rows, seeds),
        "own_static": _summarise_z(own, seeds),
        "noise_duration_s": float(static_scenario.duration_s),
        "noise_seconds": noise_s,
        "drift_sd_mg": (np.asarray(noise.acc_bias_drift_sd) / MG).tolist(),
        "drift_tau_s": np.asarray(noise.acc_bias_drift_tau_s).tolist(),
        "drift_truth": [spec.bias_instability / MG, spec.bias_correlation_s],
        "rmse_ratio_median": float(np.median(rmse_ratio)),
        "rmse_ratio_max": float(rmse_ratio.max()),
        "ts_lm_max": float(max(r["ts_lm"] for r in rows)),
        "lm_iter": [int(min(r["lm_iter"] for r in rows)), int(max(r["lm_iter"] for r in rows))],
        "ts_iter": [int(min(r["ts_iter"] for r in rows)), int(max(r["ts_iter"] for r in rows))],
    }


def _xsens_rows(xs: dict | None) -> str:
    if xs is None:
        return "| Xsens recording | not run: ../shared/data/imu_tk-xsens is absent | |"
    f = ", ".join
    return "\n".join(
        [
            f"| Xsens (real, raw counts; g = 9.81744, 50 s initial static): static intervals | {xs['intervals']} | >= 35 |",
            f"| Xsens accelerometer: RMSE of |g| over the interval means | **{xs['acc_rmse_g']:.2e} g** | <= 1.2e-4 g |",
            f"| Xsens accelerometer: leave-one-interval-out cross-validated RMSE | {xs['loo_rmse_g']:.2e} g | reported |",
            f"| Xsens accelerometer 1/SF [counts/(m/s^2)] | {f(f'{v:.1f}' for v in xs['acc_inv_sf'])} | 405-425 |",
            f"| Xsens accelerometer bias - 32768 [counts] | {f(f'{v:+.0f}' for v in xs['acc_bias_offset'])} | within 1500 |",
            f"| Xsens LM vs Thin-Shell | max difference {xs['lm_ts_max_sd']:.4f} sd; Thin-Shell RMSE {xs['ts_rmse_g']:.2e} g after {xs['ts_iter']} sweeps, LM {xs['lm_iter']} Jacobians | agree |",
            f"| Xsens gyroscope 1/SF [counts/(rad/s)] | {f(f'{v:.0f}' for v in xs['gyro_inv_sf'])} | 4600-4950 |",
            f"| Xsens gyroscope gravity-direction residual | **{xs['gyro_residual_deg']:.3f} deg** (start {xs['gyro_residual_before_deg']:.2f} deg) | <= 0.55 deg |",
            f"| whole `calibrate_session` on the Xsens log (51175 samples) | {xs['seconds']:.1f} s | reported |",
        ]
    )


def _consistency_rows(c: dict) -> str:
    names = ["a_yx", "a_zx", "a_zy", "SF_x", "SF_y", "SF_z", "b_x", "b_y", "b_z"]
    band = f"{c['band'][0]:.0f}-{c['band'][1]:.0f}"

    def ssq(d: dict) -> str:
        return ", ".join(f"{n} {v:.0f}" for n, v in zip(names, d["ssq"], strict=True))

    own = c["own_static"]
    drift = ", ".join(
        f"{a} {sd:.3f} mg / {tau:.0f} s" for a, sd, tau in zip("xyz", c["drift_sd_mg"], c["drift_tau_s"], strict=True)
    )
    return "\n".join(
        [
            f"| the device's noise figures: `imu-static` preset ({c['noise_duration_s'] / 3600:.0f} h lying still, same device), in-run accelerometer bias drift fitted to the Allan deviation (Gauss-Markov sd / correlation time) | {drift} (simulated: {c['drift_truth'][0]:.2f} mg / {c['drift_truth'][1]:.0f} s); {c['noise_seconds']:.0f} s to simulate and characterise | reported |",
            f"| simulated `calibration` preset, {c['seeds']} seeds (ADIS16405), calibrated with those noise figures: sum of squared normalised accelerometer errors against truth/sensor_errors.toml | {ssq(c)} | each in the two-sided 1 % chi2({c['seeds']}) band {band}: {'pass' if c['pass'] else 'FAIL'} |",
            "| the same: sd of the normalised errors (1 = the reported uncertainties are right) | "
            + ", ".join(f"{n} {v:.2f}" for n, v in zip(names, c["z_sd"], strict=True))
            + " (mean " + ", ".join(f"{v:+.2f}" for v in c["z_mean"]) + f"); covariance scaled by the residual check in {c['scaled']} of {c['seeds']} | ~1 |",
            f"| the same seeds with the noise figures of their own 60 s static start (drift unresolved, taken as constant over the session: the cautious reading) | {ssq(own)} | {'pass' if own['pass'] else 'outside the band'} (reported: the offsets' sd are then upper bounds) |",
            f"| the same: RMSE after / averaged noise floor | median {c['rmse_ratio_median']:.2f}, max {c['rmse_ratio_max']:.2f} | <= 1.5 |",
            f"| the same: Thin-Shell vs LM | max {c['ts_lm_max']:.3f} sd | within their uncertainties |",
            f"| the same: iterations | LM {c['lm_iter'][0]}-{c['lm_iter'][1]} Jacobians; Thin-Shell {c['ts_iter'][0]}-{c['ts_iter'][1]} sweeps (from the ellipsoid start; from the nominal start as the thesis counts, see tests/test_calibration_scalar.py: LM 1-2, TS 5-7) | thesis Table IV: LM 1-2, TS 6-9 |",
        ]
    )


ACCEPTANCE_TESTS = (
    "tests/test_alignment.py::test_compass_acceptance_thesis_table_ii",
    "tests/test_inclinometer.py::test_levelling_acceptance_synthetic",
    "tests/test_inclinometer.py::test_simulated_tilt_table_calibration_and_levelling",
    "tests/test_imprint_realism.py::test_table1_vertical_gain_fit",
    "tests/test_imprint_realism.py::test_table1_lateral_profile",
    "tests/test_imaging_normalise.py::test_normalisation_makes_the_uneven_imprint_symmetric",
)


def acceptance_prints() -> str:
    """Run the acceptance tests that print their figures and keep what they print."""
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider",
                          *ACCEPTANCE_TESTS], capture_output=True, text=True, cwd=ROOT)
    lines = [ln for ln in out.stdout.splitlines() if ln.strip() and not ln.startswith("====")]
    return "\n".join(lines)


def bench_markers(seeds: int, duration_s: float) -> dict:
    """Issue 5: the markers stage against truth, with the pipeline's prior (unaided
    navigation), on the pinpoint preset; and the 260 mm head with learned vs physics
    templates."""
    from sweepmap.markers.evaluate import benchmark_markers

    # the machine is shared: the peer workload before and after (median quoted)
    peers = [_child(PEER_CODE)["seconds"]]
    main = benchmark_markers(
        list(range(1, seeds + 1)), duration_s=duration_s, prior="navigation", learned=True
    )
    peers.append(_child(PEER_CODE)["seconds"])
    main["peer_median_s"] = statistics.median(peers)
    head = benchmark_markers(
        list(range(1, max(3, seeds // 4) + 1)),
        duration_s=duration_s,
        head_diameter_m=0.26,
        prior="navigation",
    )
    return {"main": main, "head260": head}


def bench_navigation(seeds: int) -> dict:
    """Issue 4: real marker fixes in the loop and pyins beside (side_by_side.py), and the
    navigation's own figures with truth-derived fixes (navigation_bench.py)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from navigation_bench import benchmark_navigation, device_calibration
    from side_by_side import side_by_side

    real = side_by_side(list(range(1, seeds + 1)), device_calibration())
    own = benchmark_navigation(seeds)
    return {"real": real, "truth_fixes": own}


def _mm(x: float) -> str:
    return f"{x * 1e3:.1f} mm"


def _markers_rows(m: dict) -> str:
    a = m["main"]["physics"]
    h = m["head260"]
    lines = [
        f"| recall of in-range marker passes ({m['main']['duration_s']:.0f} s x "
        f"{len(m['main']['seeds'])} seeds, prior = unaided navigation) | {a['recall'] * 100:.1f} % | >= 99.5 % |",
        f"| correct identification | {a['identification'] * 100:.1f} % | >= 99.5 % |",
        f"| false fixes per 10 min | {a['false_per_10min']:.1f} | <= 1 |",
        f"| along-track RMSE of the transit (time error x speed) | {_mm(a['along_rmse_m'])} (bias {_mm(a['along_bias_m'])}) | <= 3 mm |",
        f"| Cramer-Rao bound of the transit under the measured noise (RMS), marginal / given the lateral offset | {_mm(a['crb_along_m'])} / {_mm(a.get('crb_along_conditional_m', float('nan')))} | reported |",
        f"| RMSE / CRB (marginal) | {a['rmse_over_crb']:.2f} | <= 1.5 |",
        f"| speed error, RMS | {a['speed_rms_rel'] * 100:.1f} % | <= 3 % |",
        f"| detection time per 10 min of session (in the benchmark process, numba on 2 threads, the first session's compilation excluded) | {a['detect_seconds_per_10min']:.2f} s | <= 1 s |",
    ]
    if "peer_median_s" in m["main"]:
        peer = m["main"]["peer_median_s"]
        lines.append(
            f"| peer workload before and after (20 SVDs 400x400, one core; median) | {peer:.2f} s; "
            f"detection per 10 min / peer = {a['detect_seconds_per_10min'] / peer:.2f} | reported |"
        )
    if "learned" in m["main"]:
        r = m["main"]["learned"]
        lines.append(
            f"| the same sessions, templates learned from their reference passes (what `sweepmap "
            f"process` uses on this preset; they hold the detector's time-stamp latency, "
            f"{1e3 * statistics.median(m['main']['simulated_latency_s']):.1f} ms simulated, "
            f"fitted {1e3 * min(m['main']['learned_latency_s']):.1f}-"
            f"{1e3 * max(m['main']['learned_latency_s']):.1f} ms, which the physics templates "
            f"cannot know) | recall {r['recall'] * 100:.1f} %, "
            f"identification {r['identification'] * 100:.1f} %, false {r['false_per_10min']:.1f} "
            f"per 10 min, along RMSE {_mm(r['along_rmse_m'])} (bias {_mm(r['along_bias_m'])}), "
            f"CRB {_mm(r['crb_along_m'])}, RMSE/CRB {r['rmse_over_crb']:.2f}, speed "
            f"{r['speed_rms_rel'] * 100:.1f} % | item 2 |"
        )
    for kind in ("physics", "learned"):
        if kind in h:
            r = h[kind]
            lines.append(
                f"| 260 mm head (session.toml says 280 mm), {kind} templates, {len(h['seeds'])} seeds | "
                f"recall {r['recall'] * 100:.1f} %, along RMSE {_mm(r['along_rmse_m'])}, "
                f"RMSE/CRB {r['rmse_over_crb']:.2f}, speed {r['speed_rms_rel'] * 100:.1f} % | item 2 on the learned templates |"
            )
    return "\n".join(lines)


def markers_section(mk: dict) -> str:
    """The ``## Markers (issue 5)`` section from :func:`bench_markers`' figures."""
    return f"""## Markers (issue 5)

How: `sweepmap.markers.evaluate.benchmark_markers` simulates `pinpoint` sessions (targets and
soil), runs the pipeline's unaided navigation as the motion prior and `detect_markers`, and
matches the fixes to `truth/marker_passes` (in range: height <= 105 mm, |lateral| <= 90 mm;
a fix matches within 0.1 s). Physics templates unless stated.

| figure | value | goal |
|---|---|---|
{_markers_rows(mk)}
"""


def _navigation_rows(n: dict) -> str:
    r = n["real"]
    t = n["truth_fixes"]
    p, a = t["pinpoint"], t["area_scan"]
    fi, c, f = t["free_inertial"], t["cost"], t["faults"]
    med = r["median"]
    lines = [
        f"| **pinpoint, fixes from the marker stage**, {len(r['seeds'])} seeds: smoothed horizontal RMSE | **{_mm(r['horizontal_rmse_m'])}** | <= 10 mm |",
        f"| the same: along-track RMSE / 95th percentile horizontal / vertical RMSE | {_mm(r['along_rmse_m'])} / {_mm(r['horizontal_p95_m'])} / {_mm(r['vertical_rmse_m'])} | <= 5 / 20 / 5 mm |",
        f"| the same: NEES in the 95 % chi2(3) band, filtered / smoothed | {r['nees_in_band_filtered'] * 100:.1f} % / {r['nees_in_band_smoothed'] * 100:.1f} % | >= 90 % |",
        f"| side by side, same IMU data and the same marker fixes: horizontal RMSE after the first fix, median over seeds | sweepmap smoothed {_mm(med['sweepmap_rmse_m'])}, sweepmap filter {_mm(med['sweepmap_filter_rmse_m'])}, pyins filter {_mm(med['pyins_rmse_m'])} | reported |",
        f"| the same: microseconds per IMU sample, median over seeds (sweepmap: filter + smoother; pyins: its filter) | sweepmap {med['sweepmap_us']:.1f} us, pyins {med['pyins_us']:.0f} us (ratio {med['pyins_us'] / med['sweepmap_us']:.0f}) | <= 20 us |",
        f"| pinpoint, truth-derived fixes (2 mm along, 20 mm across), {p['seeds']} seeds: horizontal / along / p95 / vertical | {_mm(p['horizontal_rmse_m'])} / {_mm(p['along_rmse_m'])} / {_mm(p['horizontal_p95_m'])} / {_mm(p['vertical_rmse_m'])} | the filter's own limit |",
        f"| the same: NEES in band filtered / smoothed | {p['nees_in_band_filtered'] * 100:.1f} % / {p['nees_in_band_smoothed'] * 100:.1f} % | >= 90 % |",
        "| the same: mean NIS per source | " + ", ".join(f"{k} {v:.2f}" for k, v in p["nis_mean_per_source"].items()) + " | ~1 |",
        f"| area-scan, truth-derived fixes, {a['seeds']} seeds: smoothed horizontal RMSE | **{_mm(a['horizontal_rmse_m'])}** | <= 20 mm |",
        f"| free inertial after calibration (no aiding after the 5 s static), median (max) drift at 10 / 30 / 90 s | {fi['drift_10s_median_m']:.2f} ({fi['drift_10s_max_m']:.2f}) / {fi['drift_30s_median_m']:.1f} ({fi['drift_30s_max_m']:.1f}) / {fi['drift_90s_median_m']:.0f} ({fi['drift_90s_max_m']:.0f}) m | reported (thesis: up to 1 m at 90 s) |",
    ]
    for k, v in c.items():
        lines.append(
            f"| cost of `navigate` (filter + smoother), {k} log, one thread, median of 3 (min-max) | "
            f"{v['us_per_sample_median']:.1f} us per IMU sample ({v['us_per_sample_min']:.1f}-{v['us_per_sample_max']:.1f}), peak RSS {v['peak_rss_mb']:.0f} MB (inputs {v['peak_rss_input_mb']:.0f} MB) | <= 20 us, linear |"
        )
    lines.append(
        f"| fault: a fix 0.5 m off | rejected: {f['bad_fix_rejected']} (test ratio {f['bad_fix_test_ratio']:.0f}) | rejected, logged |"
    )
    lines.append(
        f"| fault: 10 s without fixes, smoothed / filtered | within 3 sigma {f['gap_smoothed_fraction_within_3sigma'] * 100:.0f} % / {f['gap_filtered_fraction_within_3sigma'] * 100:.0f} % (max abs z {f['gap_smoothed_max_abs_z']:.1f} / {f['gap_filtered_max_abs_z']:.1f}); filtered sd {_mm(f['gap_filtered_sd_before_m'])} -> {_mm(f['gap_filtered_max_sd_m'])} | graceful |"
    )
    return "\n".join(lines)


def navigation_section(nav: dict) -> str:
    """The ``## Navigation (issue 4)`` section from :func:`bench_navigation`'s figures."""
    return f"""## Navigation (issue 4)

How: `benchmarks/side_by_side.py` simulates `pinpoint` sessions of the calibrated device
(`calibration` preset, same `device_seed`), runs `sweepmap.pipeline.markers_and_navigation`
(the real marker stage in the loop) and pyins (`python-ins` 1.0.1, its feedback filter) on the
same calibrated IMU samples with the same fixes and noise figures; errors of the coil centre
after the 5 s static. `benchmarks/navigation_bench.py` gives the filter's own figures with
fixes made from truth with realistic noise, area-scan, free-inertial drift, cost and faults.

| figure | value | goal |
|---|---|---|
{_navigation_rows(nav)}
"""


#: the sections of the later issues: (module in benchmarks/, figures function, section function)
SECTIONS = (
    ("spectral_bench", "spectral_figures", "spectral_section", "spectral features (issue 7)"),
    ("multitone_bench", "multitone_figures", "multitone_section", "multi-tone sinc (issue 7)"),
    ("live_bench", "live_figures", "live_section", "live mode (issue 9)"),
    ("batch_bench", "batch_figures", "batch_section", "campaign batch (issue 9)"),
    ("memory_bench", "memory_figures", "memory_section", "1-hour session memory (issue 10)"),
    ("faults_bench", "faults_figures", "faults_section", "fault responses (issue 10)"),
)


def new_sections(only: str | None = None) -> list[tuple[str, str]]:
    """Measure and format the sections of :data:`SECTIONS` (``only``: one module name)."""
    import importlib

    sys.path.insert(0, str(ROOT / "benchmarks"))
    out = []
    for module, figures, section, title in SECTIONS:
        if only is not None and module != only:
            continue
        mod = importlib.import_module(module)
        f = getattr(mod, figures)()
        print(json.dumps(f, indent=2, default=float)[:3000], flush=True)
        out.append((title, getattr(mod, section)(f)))
    return out


def splice_section(text: str, section: str) -> str:
    """Replace the ``## `` section of ``text`` with the same heading by ``section`` (or
    append it)."""
    heading = section.splitlines()[0]
    lines = text.splitlines(keepends=True)
    start = next((i for i, line in enumerate(lines) if line.rstrip() == heading), None)
    if start is None:
        return text.rstrip("\n") + "\n\n" + section
    end = next(
        (i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines)
    )
    return "".join(lines[:start]) + section.rstrip("\n") + "\n\n" + "".join(lines[end:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="BENCHMARKS.md")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--mc-seeds", type=int, default=20)
    parser.add_argument("--marker-duration", type=float, default=120.0)
    parser.add_argument(
        "--only",
        choices=["markers", "navigation", "targets", *(m for m, *_ in SECTIONS)],
        help="measure one later section (or the markers, the navigation or the targets) and "
        "splice it into --out (the rest is kept)",
    )
    args = parser.parse_args()
    if args.only:
        path = Path(args.out)
        text = path.read_text() if path.exists() else "# Benchmarks\n"
        if args.only == "markers":
            mk = bench_markers(args.mc_seeds, args.marker_duration)
            print(json.dumps(mk, indent=2, default=float), flush=True)
            sections = [("markers (issue 5)", markers_section(mk))]
        elif args.only == "navigation":
            nav = bench_navigation(args.mc_seeds)
            print(json.dumps(nav, indent=2, default=float)[:4000], flush=True)
            sections = [("navigation (issue 4)", navigation_section(nav))]
        elif args.only == "targets":
            sys.path.insert(0, str(ROOT / "benchmarks"))
            from targets_bench import targets_figures, targets_section

            tgt = targets_figures()
            print(json.dumps(tgt, indent=2, default=float)[:4000], flush=True)
            sections = [("targets (issue 6)", targets_section(tgt))]
        else:
            sections = new_sections(args.only)
        for _, section in sections:
            text = splice_section(text, section)
        path.write_text(text)
        print(f"wrote {args.out} (section {args.only})")
        return
    print("benchmark: simulate a 10-minute pinpoint session with 20 targets ...", flush=True)
    sim = bench_simulator(args.repeats)
    print(json.dumps(sim, indent=2))
    print("benchmark: kernels (fields, soil, calibration fits) ...", flush=True)
    kern = bench_kernels()
    print(json.dumps(kern, indent=2))
    print("benchmark: the Xsens recording ...", flush=True)
    xs = bench_xsens()
    print(json.dumps(xs, indent=2))
    print(f"benchmark: {args.seeds} simulated calibrations against truth ...", flush=True)
    cons = bench_consistency(args.seeds)
    print(json.dumps(cons, indent=2))
    print(f"benchmark: markers over {args.mc_seeds} seeds ...", flush=True)
    mk = bench_markers(args.mc_seeds, args.marker_duration)
    print(json.dumps(mk, indent=2, default=float))
    print(f"benchmark: navigation over {args.mc_seeds} seeds (and pyins) ...", flush=True)
    nav = bench_navigation(args.mc_seeds)
    print(json.dumps(nav, indent=2, default=float))
    print("benchmark: imaging and targets (issue 6) ...", flush=True)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from targets_bench import targets_figures, targets_section

    tgt = targets_figures()
    print(json.dumps(tgt, indent=2, default=float)[:4000])
    verdict = "meets" if sim["median_s"] <= 30.0 else "MISSES"
    text = f"""# Benchmarks

Written by `make bench` ({dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC) on: {machine()}.

Timings run in a fresh interpreter pinned to one core (`sched_setaffinity`, BLAS and numba
threads = 1); each is the median of {sim["repeats"]} runs. The peer is a fixed numpy workload
(20 SVDs of a 400 x 400 matrix) timed in the same run, so a figure can be compared across
machines as a ratio.

## Simulator (issue 2, section 7)

| figure | value | goal |
|---|---|---|
| simulate a 10-minute `pinpoint` session, {sim["targets"]} targets (2 markers, 3 reference passes), full rates ({sim["imu"]} IMU + {sim["detector"]} detector + range samples), one core | median **{sim["median_s"]:.1f} s** (min {sim["min_s"]:.1f}, max {sim["max_s"]:.1f}) | <= 30 s: {verdict} |
| its peak memory (max RSS of the process) | {sim["peak_rss_mib"]:.0f} MiB | reported |
| peer workload in the same run | median {sim["peer_median_s"]:.2f} s; simulator / peer = {sim["ratio_to_peer"]:.1f} | |

How: `sweepmap.sim.simulate.simulate(load_scenario("pinpoint", seed=k, duration_s=600,
count_targets=17))` (the preset's 3 targets + 17 random ones), timed with `time.perf_counter`
around the call (scenario loading and Python start-up excluded; writing the files excluded).

## Physics kernels (one core, median of 3)

| figure | value |
|---|---|
| Biot-Savart fields of both D's at 1e6 points (`physics.head.coil_fields_b`, numba) | {kern["field_s"]:.2f} s ({1e6 / kern["field_s"]:.3g} points/s) |
| soil signal at 1e5 poses (`physics.soil.soil_signal`, table interpolation + random fields) | {kern["soil_s"]:.2f} s |

## Calibration (issue 3)

| figure | value | goal |
|---|---|---|
| Levenberg-Marquardt fit of the 36 positions of a simulated `calibration` session (`ScalarFieldCalibrator`, median of 30, one core) | **{kern["lm"] * 1e3:.2f} ms** ({kern["lm_iter"]} Jacobian evaluations) | <= 0.2 s: {"meets" if kern["lm"] <= 0.2 else "MISSES"} |
| Thin-Shell fit of the same 36 positions | {kern["thin-shell"] * 1e3:.1f} ms ({kern["thin-shell_iter"]} sweeps from the ellipsoid start) | reported |
{_xsens_rows(xs)}
{_consistency_rows(cons)}

How (simulated consistency): `benchmarks/run.py bench_consistency`. Each seed simulates the `calibration` preset (one device, `device_seed` 1; a new turn-on bias, in-run drift and noise per seed) and runs `calibrate_session` (LM). The accelerometer's uncertainties are propagated from a noise model of the pose averages: white noise (sd over root of count) and the in-run bias drift as a Gauss-Markov process correlated between poses (docs/calibration.md "Uncertainties"). Its figures come once per device from the `imu-static` recording through `calibrate_session(noise_static=...)`, then are given to every seed as `noise=`. The truth is the drawn turn-on bias, scale and misalignment, so the drift's session mean is an error the offsets' sd must hold.

{markers_section(mk)}
{navigation_section(nav)}
"""
    text += "\n" + targets_section(tgt)
    for title, section in new_sections():
        print(f"benchmark: {title} ...", flush=True)
        text += "\n" + section
    print("benchmark: figures printed by the acceptance tests ...", flush=True)
    text += (
        "\n## Figures printed by the acceptance tests\n\n"
        "`pytest -s` of " + ", ".join(f"`{t.split('::')[1]}`" for t in ACCEPTANCE_TESTS)
        + " (compass heading RMSE by tilt, levelling with the inclinometer, the imprint against "
        "Table I of Novacek et al. 2013, the symmetry of a height-normalised imprint, issue 6 "
        "item 3):\n\n```\n" + acceptance_prints() + "\n```\n"
    )
    Path(args.out).write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
