"""Navigation benchmark (issue 4): accuracy, consistency, free-inertial drift, speed, faults.

``benchmark_navigation(seeds=20)`` returns a dict of figures; benchmarks/run.py reports them.
The marker fixes are simulated from truth (:func:`fixes_from_truth`) until the markers stage
lands.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import resource
import time
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.stats import chi2

from sweepmap.calibration.model import Calibration
from sweepmap.calibration.run import calibrate_session
from sweepmap.navigation import NavigationConfig, navigate
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
from sweepmap.types import ImuData, MarkerFixes, NavigationResult, RangeData, Session

NEES_BAND_3 = (float(chi2.ppf(0.025, 3)), float(chi2.ppf(0.975, 3)))


def fixes_from_truth(
    session: Session,
    rng: np.random.Generator,
    sd_along: float = 0.002,
    sd_across: float = 0.02,
    sd_speed: float = 0.02,
    sd_height: float = 0.01,
) -> MarkerFixes:
    """Marker fixes from the truth marker passes with Gaussian errors of the stated sds.

    The position is the marker centre moved by the true lateral offset (across) plus noise
    along (``sd_along``) and across (``sd_across``); speed and height get ``sd_speed``,
    ``sd_height`` noise; the sds written are exactly those of the noise added.
    """
    assert session.truth is not None and session.truth.marker_passes is not None
    mp = session.truth.marker_passes
    specs = {m.id: m for m in session.markers}
    n = len(mp.time)
    axis = np.array([specs[str(i)].axis for i in mp.marker_id])
    u = np.column_stack([np.cos(axis), np.sin(axis)])
    w = np.column_stack([-np.sin(axis), np.cos(axis)])
    centre = np.array([[specs[str(i)].easting, specs[str(i)].northing] for i in mp.marker_id])
    lateral = mp.lateral_offset + rng.normal(0, sd_across, n)
    pos = centre + u * rng.normal(0, sd_along, n)[:, None] + w * lateral[:, None]
    return MarkerFixes(
        time=mp.time.copy(),
        marker_id=mp.marker_id.copy(),
        position_n=pos,
        axis=axis,
        speed=mp.speed + rng.normal(0, sd_speed, n),
        lateral_offset=lateral,
        height=mp.height + rng.normal(0, sd_height, n),
        sd_time=np.zeros(n),
        sd_along=np.full(n, sd_along),
        sd_across=np.full(n, sd_across),
        sd_speed=np.full(n, sd_speed),
        score=np.ones(n),
    )


@lru_cache(maxsize=1)
def device_calibration(device_seed: int = 1) -> Calibration:
    """The calibration of the simulated ADIS16405 of ``device_seed`` (calibration preset)."""
    sc = load_scenario("calibration")
    sc = dataclasses.replace(sc, imu=dataclasses.replace(sc.imu, device_seed=device_seed))
    return calibrate_session(simulate(sc)).calibration


def survey(preset: str, seed: int, duration_s: float | None = None) -> Session:
    """A simulated survey session without the detector (navigation does not need it)."""
    sc = load_scenario(preset)
    sc = dataclasses.replace(
        sc, seed=seed, reference_passes=(), detector=dataclasses.replace(sc.detector, enabled=False)
    )
    if duration_s is not None:
        sc = dataclasses.replace(sc, duration_s=duration_s)
    return simulate(sc)


def errors(session: Session, result: NavigationResult, smoothed: bool = True) -> dict[str, Any]:
    """Error figures of one run against truth, after the initial static (t > 5 s)."""
    assert session.truth is not None
    traj = result.smoothed if smoothed and result.smoothed is not None else result.filtered
    tr = session.truth.trajectory
    # the trajectory may skip IMU samples the screening left out: truth at its own epochs
    truth_n = np.column_stack(
        [np.interp(traj.time, tr.time, tr.position_n[:, k]) for k in range(3)]
    )
    e = traj.position_n - truth_n
    m = traj.time > tr.time[0] + 5.0
    horiz = np.hypot(e[m, 0], e[m, 1])
    axis = session.markers[0].axis if session.markers else 0.0
    along = e[m, 0] * np.cos(axis) + e[m, 1] * np.sin(axis)
    nees = np.sum((e[m] / traj.position_sd_n[m]) ** 2, axis=1)
    return {
        "horizontal": horiz,
        "along": along,
        "vertical": e[m, 2],
        "nees": nees,
        "z": e[m] / traj.position_sd_n[m],
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def accuracy(
    preset: str, seeds: range, calibration: Calibration, config: NavigationConfig | None = None
) -> dict[str, Any]:
    """Monte Carlo of one preset: RMSEs, percentiles, NEES band fractions, NIS per source."""
    h, a, v, nf, ns = [], [], [], [], []
    nis: dict[str, list[float]] = {}
    for seed in seeds:
        s = survey(preset, seed)
        fx = fixes_from_truth(s, np.random.default_rng(1000 + seed))
        res = navigate(s, fx, calibration=calibration, config=config)
        es, ef = errors(s, res, True), errors(s, res, False)
        h.append(es["horizontal"])
        a.append(es["along"])
        v.append(es["vertical"])
        ns.append(es["nees"])
        nf.append(ef["nees"])
        for st in res.sources:
            nis.setdefault(st.source, []).append(st.nis_mean)
    hh, aa, vv = np.concatenate(h), np.concatenate(a), np.concatenate(v)
    lo, hi = NEES_BAND_3

    def band(x: list[np.ndarray]) -> float:
        c = np.concatenate(x)
        return float(np.mean((c > lo) & (c < hi)))

    return {
        "seeds": len(seeds),
        "horizontal_rmse_m": _rms(hh),
        "along_rmse_m": _rms(aa),
        "horizontal_p95_m": float(np.percentile(hh, 95)),
        "vertical_rmse_m": _rms(vv),
        "per_seed_horizontal_rmse_m": [_rms(x) for x in h],
        "nees_in_band_filtered": band(nf),
        "nees_in_band_smoothed": band(ns),
        "nees_mean_filtered": float(np.mean(np.concatenate(nf))),
        "nees_mean_smoothed": float(np.mean(np.concatenate(ns))),
        "nis_mean_per_source": {k: float(np.nanmean(x)) for k, x in nis.items()},
    }


def free_inertial(seeds: range, calibration: Calibration) -> dict[str, Any]:
    """Unaided drift (causal filter; only the initial static's ZUPT/ZARU) at 10, 30, 90 s
    after the end of the initial static: median and maximum over seeds."""
    cfg = NavigationConfig(
        use_markers=False, use_turn_zupt=False, use_range=False, use_magnetometer=False
    )
    drift: dict[int, list[float]] = {10: [], 30: [], 90: []}
    for seed in seeds:
        s = survey("pinpoint", seed, duration_s=100.0)
        assert s.truth is not None
        res = navigate(s, None, calibration=calibration, config=cfg, smooth=False)
        st = np.flatnonzero(res.static)
        t_start = s.imu.time[st[st < len(s.imu.time) // 2].max()]
        for dt in drift:
            k = int(np.searchsorted(s.imu.time, t_start + dt))
            e = res.filtered.position_n[k] - s.truth.trajectory.position_n[k]
            drift[dt].append(float(np.hypot(e[0], e[1])))
    return {f"drift_{dt}s_median_m": float(np.median(v)) for dt, v in drift.items()} | {
        f"drift_{dt}s_max_m": float(np.max(v)) for dt, v in drift.items()
    }


def _tile(session: Session, fixes: MarkerFixes, times: int) -> tuple[Session, MarkerFixes]:
    """A session ``times`` as long, by repeating the log (for timing only)."""
    imu = session.imu
    span = float(imu.time[-1] - imu.time[0]) + float(np.median(np.diff(imu.time)))
    off = np.repeat(np.arange(times) * span, len(imu.time))
    t = np.tile(imu.time, times) + off
    mag = None if imu.mag_i is None else np.tile(imu.mag_i, (times, 1))
    new_imu = ImuData(t, np.tile(imu.acc_i, (times, 1)), np.tile(imu.gyro_i, (times, 1)), mag)
    rng_data = None
    if session.range is not None:
        r = session.range
        rng_data = RangeData(
            np.tile(r.time, times) + np.repeat(np.arange(times) * span, len(r.time)),
            np.tile(r.ranges, (times, 1)),
        )
    f_off = np.repeat(np.arange(times) * span, len(fixes))

    def tiled(name: str) -> Any:
        v = getattr(fixes, name)
        if v is None:
            return None
        if name == "time":
            return np.tile(v, times) + f_off
        return np.tile(v, (times, 1) if v.ndim == 2 else times)

    fx = MarkerFixes(**{f.name: tiled(f.name) for f in dataclasses.fields(MarkerFixes)})
    return dataclasses.replace(session, imu=new_imu, range=rng_data, truth=None), fx


def _peak_rss_mb() -> float:
    """Peak resident set size of this process so far [MB]: VmHWM of /proc/self/status (Linux).
    Not ``getrusage``'s ru_maxrss, which Linux carries across exec from the parent, so a
    spawned child would report the benchmark's own peak."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cost_worker(minutes: int, repeats: int, conn: Any) -> None:
    """Child process of :func:`bench_cost`: warm up, then time ``repeats`` runs of one duration
    (a fresh process, so its peak RSS is this duration's)."""
    cal = device_calibration()
    base = survey("pinpoint", 1)
    fx = fixes_from_truth(base, np.random.default_rng(1))
    navigate(base, fx, calibration=cal)  # compile (or load numba's cache) and warm up
    s, f = _tile(base, fx, minutes)
    n = len(s.imu.time)
    rss_before = _peak_rss_mb()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        navigate(s, f, calibration=cal)
        times.append(time.perf_counter() - t0)
    conn.send((n, times, rss_before, _peak_rss_mb()))
    conn.close()


def bench_cost(durations_min: tuple[int, ...] = (1, 10, 60), repeats: int = 3) -> dict[str, Any]:
    """Filter + smoother cost of ``navigate`` per IMU sample (everything: preparation, filter,
    smoother, outputs) for pinpoint logs of ``durations_min`` minutes (the 60 s session
    tiled), after a warm-up; median, min and max of ``repeats`` runs [us], and the peak RSS of
    the process [MB] (each duration in its own process; ``peak_rss_input_mb`` is the peak
    before the timed runs, i.e. the simulated inputs and the warm-up). Run with
    ``NUMBA_NUM_THREADS=1`` for the single-thread figure."""
    ctx = mp.get_context("spawn")
    out: dict[str, Any] = {}
    for minutes in durations_min:
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_cost_worker, args=(minutes, repeats, child))
        proc.start()
        n, times, rss0, rss1 = parent.recv()
        proc.join()
        us = np.asarray(times) / n * 1e6
        out[f"{minutes}min"] = {
            "samples": n,
            "us_per_sample_median": float(np.median(us)),
            "us_per_sample_min": float(np.min(us)),
            "us_per_sample_max": float(np.max(us)),
            "peak_rss_mb": rss1,
            "peak_rss_input_mb": rss0,
        }
    return out


def faults(calibration: Calibration, seed: int = 1) -> dict[str, Any]:
    """A fix 0.5 m off (rejected?) and a 10 s gap without fixes (within 3 sigma?)."""
    s = survey("pinpoint", seed)
    assert s.truth is not None
    fx = fixes_from_truth(s, np.random.default_rng(seed))
    k_bad = len(fx) // 2
    pos = fx.position_n.copy()
    pos[k_bad, 0] += 0.5
    bad = dataclasses.replace(fx, position_n=pos)
    res = navigate(s, bad, calibration=calibration)
    tel = res.telemetry
    rows = np.flatnonzero(
        (tel.source == "marker_position") & (np.abs(tel.time - fx.time[k_bad]) < 0.006)
    )
    rejected = bool(len(rows) and np.all(tel.status[rows] == 0))
    # gap: drop the fixes in 25-35 s
    keep = (fx.time < 25.0) | (fx.time > 35.0)
    gap = fx.select(keep)
    res_gap = navigate(s, gap, calibration=calibration)
    tr = s.truth.trajectory
    out: dict[str, Any] = {
        "bad_fix_rejected": rejected,
        "bad_fix_test_ratio": float(np.max(tel.test_ratio[rows])) if len(rows) else float("nan"),
    }
    for name, traj in (("filtered", res_gap.filtered), ("smoothed", res_gap.smoothed)):
        assert traj is not None
        m = (tr.time > 25.0) & (tr.time < 35.0)
        e = traj.position_n[m] - tr.position_n[m]
        z = np.abs(e[:, :2]) / traj.position_sd_n[m, :2]
        out[f"gap_{name}_max_abs_z"] = float(z.max())
        out[f"gap_{name}_fraction_within_3sigma"] = float(np.mean(z < 3.0))
        out[f"gap_{name}_max_sd_m"] = float(traj.position_sd_n[m, :2].max())
        out[f"gap_{name}_max_error_m"] = float(np.abs(e[:, :2]).max())
    base = res_gap.filtered.position_sd_n[(tr.time > 15) & (tr.time < 20), :2].max()
    out["gap_filtered_sd_before_m"] = float(base)
    return out


def benchmark_navigation(seeds: int = 20, speed_repeats: int = 3) -> dict[str, Any]:
    """All navigation figures (acceptance 1-6 of issue 4)."""
    cal = device_calibration()
    return {
        "pinpoint": accuracy("pinpoint", range(1, seeds + 1), cal),
        "area_scan": accuracy("area-scan", range(1, seeds + 1), cal),
        "free_inertial": free_inertial(range(1, seeds + 1), cal),
        "cost": bench_cost(repeats=speed_repeats),
        "faults": faults(cal),
    }


if __name__ == "__main__":
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    print(json.dumps(benchmark_navigation(n), indent=1))
